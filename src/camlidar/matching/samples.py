"""Training samples built on the fly from any frame with a ground-truth calibration.

One sample = (RGB crop, LiDAR image projected with a *perturbed* calibration, the kept
points' projected pixels, their ground-truth flow). Steps, all with one numpy Generator:

1. optionally re-image the frame through a new, randomly drawn plausible lens (paper
   Eq. 8, via the remap maps of :mod:`camlidar.geometry.remap`); that lens is then the
   ground truth;
2. optionally mirror image and scene (x -> -x in the camera frame; cx -> W-1-cx, p2 -> -p2);
3. perturb the extrinsic (uniform per axis) and the intrinsics (uniform +-frac on each of
   the nine parameters, distortion redrawn until the lens is plausible);
4. crop (the crop's camera is the same lens with cx, cy shifted);
5. project the scan with the perturbed model (z-buffer), and with the true one:
   flow = true pixel - perturbed pixel, for points valid under both;
6. photometric jitter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from camlidar.geometry.camera import Camera
from camlidar.geometry.remap import remap_maps
from camlidar.geometry.transforms import rotvec_to_matrix
from camlidar.matching.encoding import fourier_depth, normalize_rgb, project_scan

# Distortion perturbation floors, as a displacement at the farthest corner relative to its
# radius: a true coefficient of 0 still gets perturbed by +-frac * floor.
_FLOOR_K1, _FLOOR_K2, _FLOOR_K3, _FLOOR_P = 0.10, 0.05, 0.02, 0.004


@dataclass
class Perturbation:
    """Uniform perturbation ranges of one cascade stage (radians, metres, fraction)."""

    rotation_deg: float = 10.0
    translation_m: float = 0.5
    intrinsics_frac: float = 0.10

    def to_dict(self) -> dict:
        return {"rotation_deg": self.rotation_deg, "translation_m": self.translation_m,
                "intrinsics_frac": self.intrinsics_frac}


@dataclass
class Augment:
    """Augmentation switches and strengths."""

    remap_prob: float = 0.5  # draw a synthetic lens and re-image the frame through it
    max_radial: float = 0.25  # synthetic lens: |r_d / r - 1| at the farthest corner
    max_tangential: float = 0.002
    mirror_prob: float = 0.5
    color_jitter: float = 0.2
    gray_prob: float = 0.1
    crop: tuple[int, int] = (384, 192)  # (width, height); 0 = full image (padded by the loader)
    max_points: int = 3000  # kept points with ground truth per sample (the loss needs no more)
    extra: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------- lenses
def corner_radius(camera: Camera) -> float:
    """Largest *pinhole* normalised radius of the image corners (no distortion applied)."""
    c = camera.corner_pixels()
    return float(np.hypot((c[:, 0] - camera.cx) / camera.fx, (c[:, 1] - camera.cy) / camera.fy).max())


def lens_problems(camera: Camera, r_margin: float = 1.15, max_radial: float = 0.35) -> list[str]:
    """Why a lens is not physically plausible for its image (empty: plausible).

    Beyond :meth:`Camera.plausibility` (monotonic to the farthest corner): r_max must lie
    beyond that corner by ``r_margin``; the radial factor f(r) - 1 must keep one sign over
    the image (barrel or pincushion, a mild moustache tolerated: sign consistency) and stay
    within ``max_radial`` (scale consistency).
    """
    problems = camera.plausibility()
    if problems:
        return problems
    corners = camera.corner_pixels()
    xyd = np.stack([(corners[:, 0] - camera.cx) / camera.fx, (corners[:, 1] - camera.cy) / camera.fy], 1)
    xy, _ = camera.undistort_normalized(xyd)
    r_c = float(np.hypot(xy[:, 0], xy[:, 1]).max())
    if math.isfinite(camera.r_max) and camera.r_max < r_margin * r_c:
        problems.append(f"r_max {camera.r_max:.3f} is not beyond the farthest corner ({r_c:.3f}) by {r_margin}x")
    k1, k2, _, _, k3 = camera.distortion
    s = np.linspace(0.0, r_c, 64) ** 2
    g = s * (k1 + s * (k2 + s * k3))  # f(r) - 1
    span = float(np.abs(g).max())
    if span > max_radial:
        problems.append(f"radial distortion {span:.3f} at the corner exceeds {max_radial}")
    if span > 1e-4 and min(g.max(), -g.min()) > 0.2 * span:
        problems.append("radial distortion changes sign inside the image (strong moustache)")
    return problems


def sample_plausible_distortion(
    rng: np.random.Generator, camera: Camera, max_radial: float = 0.25, max_tangential: float = 0.002,
    tries: int = 100,
) -> tuple[float, float, float, float, float]:
    """A random radial-tangential lens that is plausible for ``camera``'s image.

    The radial part is drawn as a total corner distortion delta (barrel more often than
    pincushion, as in real lenses) split between k1, k2 and k3 terms of the same sign
    (sign consistency), scaled by the image's corner radius (scale consistency); rejected
    until :func:`lens_problems` is empty. Falls back to no distortion.
    """
    r2 = corner_radius(camera) ** 2
    for _ in range(tries):
        delta = rng.uniform(-max_radial, 0.6 * max_radial)
        w = rng.dirichlet([3.0, 1.5, 0.7])
        k1 = delta * w[0] / r2
        k2 = delta * w[1] / r2**2
        k3 = delta * w[2] / r2**3 * (1.0 if rng.random() < 0.5 else 0.0)
        if rng.random() < 0.3:  # many real lenses have a small opposite-sign k2
            k2 = -0.3 * k2
        p1, p2 = rng.uniform(-max_tangential, max_tangential, 2)
        cand = camera.with_distortion((k1, k2, p1, p2, k3))
        if not lens_problems(cand, max_radial=max_radial + 0.05):
            return cand.distortion
    return (0.0, 0.0, 0.0, 0.0, 0.0)


def perturb_intrinsics(rng: np.random.Generator, camera: Camera, frac: float, tries: int = 50) -> Camera:
    """Uniform +-frac on each of fx, fy, cx, cy, k1, k2, p1, p2, k3; the result is plausible.

    A distortion coefficient moves by +-frac times max(|k|, floor), the floor being the
    coefficient that displaces the farthest corner by a fixed fraction of its radius, so a
    zero coefficient is perturbed too and the perturbation means the same on any image.
    """
    r2 = corner_radius(camera) ** 2
    floors = np.array([_FLOOR_K1 / r2, _FLOOR_K2 / r2**2, _FLOOR_P / math.sqrt(r2), _FLOOR_P / math.sqrt(r2),
                       _FLOOR_K3 / r2**3])
    p = camera.params
    for _ in range(tries):
        q = p.copy()
        q[:4] = p[:4] * (1.0 + rng.uniform(-frac, frac, 4))
        q[4:] = p[4:] + rng.uniform(-frac, frac, 5) * np.maximum(np.abs(p[4:]), floors)
        cand = camera.with_params(q)
        if not lens_problems(cand, max_radial=1.0):
            return cand
    q = p.copy()
    q[:4] = p[:4] * (1.0 + rng.uniform(-frac, frac, 4))
    return camera.with_params(q)


def fast_remap(image: np.ndarray, source: Camera, target: Camera, factor: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Re-image ``image`` from ``source`` into ``target`` (paper Eq. 8), maps on a coarse grid.

    The maps are smooth, so they are computed for ``target`` scaled by 1/factor (the lens
    is the same, pixel centres stay consistent) and resized; for lenses within
    :func:`lens_problems` the interpolation error is far below 0.01 px.
    """
    small = target.scaled(1.0 / factor)
    mx, my, valid = remap_maps(source, small)
    size = (target.width, target.height)
    mx = cv2.resize(mx, size, interpolation=cv2.INTER_LINEAR)
    my = cv2.resize(my, size, interpolation=cv2.INTER_LINEAR)
    ok = cv2.resize(valid.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out[~ok] = 0
    return out, ok


def mirror_camera(camera: Camera) -> Camera:
    """The lens of a horizontally flipped image (scene mirrored x -> -x in the camera frame)."""
    k1, k2, p1, p2, k3 = camera.distortion
    return Camera(camera.fx, camera.fy, camera.width - 1 - camera.cx, camera.cy, (k1, k2, p1, -p2, k3),
                  width=camera.width, height=camera.height)


def crop_camera(camera: Camera, x0: int, y0: int, width: int, height: int) -> Camera:
    return Camera(camera.fx, camera.fy, camera.cx - x0, camera.cy - y0, camera.distortion, width=width, height=height)


def random_extrinsic_error(rng: np.random.Generator, rotation_deg: float, translation_m: float) -> np.ndarray:
    """4x4 error transform: rotations uniform per axis (composed x, y, z), translation uniform per axis."""
    a = np.radians(rotation_deg) * rng.uniform(-1.0, 1.0, 3)
    r = rotvec_to_matrix(np.array([0, 0, a[2]])) @ rotvec_to_matrix(np.array([0, a[1], 0])) @ \
        rotvec_to_matrix(np.array([a[0], 0, 0]))
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = translation_m * rng.uniform(-1.0, 1.0, 3)
    return t


def ground_truth_flow(
    points_cam: np.ndarray, true_cam: Camera, est_cam: Camera, t_err: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For camera-frame points: (perturbed pixel, flow to the true pixel, valid under both).

    The perturbed calibration sees the point at T_err X; the true one at X.
    """
    x_est = points_cam @ t_err[:3, :3].T + t_err[:3, 3]
    uv_est, ok_est = est_cam.project(x_est, in_image=True)
    uv_true, ok_true = true_cam.project(points_cam, in_image=True)
    return uv_est, uv_true - uv_est, ok_est & ok_true


def photometric(rng: np.random.Generator, image: np.ndarray, strength: float, gray_prob: float) -> np.ndarray:
    """Brightness, contrast, saturation, per-channel gain and gamma jitter (uint8 in/out)."""
    x = image.astype(np.float32) / 255.0
    if strength > 0:
        s = strength
        x = x * rng.uniform(1 - s, 1 + s)  # brightness
        m = x.mean()
        x = (x - m) * rng.uniform(1 - s, 1 + s) + m  # contrast
        g = x.mean(axis=2, keepdims=True)
        x = (x - g) * rng.uniform(1 - s, 1 + s) + g  # saturation
        x = x * rng.uniform(1 - s / 4, 1 + s / 4, 3)  # white balance
        x = np.clip(x, 0, 1) ** rng.uniform(1 - s, 1 + s)  # gamma
    if rng.random() < gray_prob:
        x = np.repeat(x.mean(axis=2, keepdims=True), 3, axis=2)
    return (np.clip(x, 0, 1) * 255).astype(np.uint8)


# ---------------------------------------------------------------------------- samples
@dataclass
class Sample:
    rgb: np.ndarray  # (3,H,W) float32 normalised
    lidar: np.ndarray  # (C,H,W) float32
    uv: np.ndarray  # (M,2) float32: perturbed projections of kept points (LiDAR image pixels)
    flow: np.ndarray  # (M,2) float32: ground-truth flow
    mask: np.ndarray  # (M,) bool: padding is False
    index: np.ndarray | None = None  # (M,) int64: row of each point in the input scan (-1: padding)
    meta: dict | None = None  # the cameras and error transform this sample was made with


def make_sample(
    rng: np.random.Generator,
    image: np.ndarray,
    points_cam: np.ndarray,
    camera: Camera,
    pert: Perturbation,
    aug: Augment,
    fourier_levels: int = 6,
) -> Sample:
    """One training sample from an image, its scan in the *true camera frame*, and the true lens."""
    img = image
    cam = camera
    pts = np.asarray(points_cam, dtype=np.float64)
    if aug.remap_prob > 0 and rng.random() < aug.remap_prob:
        lens = sample_plausible_distortion(rng, cam, aug.max_radial, aug.max_tangential)
        new = cam.with_distortion(lens)
        img, _ = fast_remap(img, cam, new)
        cam = new
    if aug.mirror_prob > 0 and rng.random() < aug.mirror_prob:
        img = np.ascontiguousarray(img[:, ::-1])
        pts = pts * np.array([-1.0, 1.0, 1.0])
        cam = mirror_camera(cam)
    est = perturb_intrinsics(rng, cam, pert.intrinsics_frac)
    t_err = random_extrinsic_error(rng, pert.rotation_deg, pert.translation_m)
    cw, ch = aug.crop
    h, w = img.shape[:2]
    cw = w if cw <= 0 else min(cw, w)
    ch = h if ch <= 0 else min(ch, h)
    x0 = int(rng.integers(0, w - cw + 1))
    y0 = int(rng.integers(0, h - ch + 1))
    img = img[y0:y0 + ch, x0:x0 + cw]
    cam_c = crop_camera(cam, x0, y0, cw, ch)
    est_c = crop_camera(est, x0, y0, cw, ch)
    x_est = pts @ t_err[:3, :3].T + t_err[:3, 3]
    proj = project_scan(x_est, est_c)
    uv_true, ok_true = cam_c.project(pts[proj.kept], in_image=True)
    flow = uv_true - proj.kept_uv
    sel = np.nonzero(ok_true)[0]
    if sel.size > aug.max_points:
        sel = rng.choice(sel, aug.max_points, replace=False)
    m = aug.max_points
    uv = np.zeros((m, 2), np.float32)
    fl = np.zeros((m, 2), np.float32)
    mask = np.zeros(m, bool)
    index = np.full(m, -1, np.int64)
    index[: sel.size] = proj.kept[sel]
    uv[: sel.size] = proj.kept_uv[sel]
    fl[: sel.size] = flow[sel]
    mask[: sel.size] = True
    img = photometric(rng, img, aug.color_jitter, aug.gray_prob)
    meta = {"true_camera": cam_c, "est_camera": est_c, "t_err": t_err, "points_cam": pts}
    return Sample(normalize_rgb(img), fourier_depth(proj.depth, fourier_levels), uv, fl, mask, index, meta)
