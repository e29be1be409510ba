"""Edge alignment: an independent, correspondence-free check of a calibration.

Depth discontinuities of a LiDAR scan should project onto intensity edges of the image
(Levinson & Thrun, RSS 2013). The score is the mean edge strength, smoothed so that it
falls off over a few pixels, at the projections of the scan's foreground edge points. It
needs no network and no ground truth, so the coupled refinement uses it to refuse an update
that makes the overlay worse, and the report shows it before and after.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from camlidar.data.calibration import Calibration
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import transform_points


def image_edge_map(image_rgb: np.ndarray, sigma_px: float = 2.0) -> np.ndarray:
    """Gradient magnitude, blurred to reach a few pixels and normalised to [0, 1]."""
    grey = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.sqrt(gx * gx + gy * gy)
    mag = cv2.GaussianBlur(mag, (0, 0), sigma_px)
    scale = float(np.percentile(mag, 99)) or 1.0
    return np.clip(mag / scale, 0.0, 1.0)


def lidar_edge_points(points: np.ndarray, jump_m: float = 0.5, az_bins: int = 1800, el_bins: int = 128,
                      vertical: bool = False) -> np.ndarray:
    """Foreground points at depth discontinuities, (M,3).

    The scan is binned into a range image by azimuth and elevation (no ring index needed);
    a point is an edge when a horizontal neighbour lies at least ``jump_m`` farther, i.e. it
    is the near side of an occluding contour, where image edges are expected. With
    ``vertical`` the neighbours above and below count too (the tops of cars and walls, which
    give the shift along the vertical contours): the nearest filled bin within three, and
    only where the other side continues the surface (a small change), because on the ground
    every next ring up is much farther without any contour.
    """
    p = np.asarray(points, dtype=np.float64)[:, :3]
    rng = np.linalg.norm(p, axis=1)
    keep = rng > 1.0
    p, rng = p[keep], rng[keep]
    az = np.arctan2(p[:, 1], p[:, 0])
    el = np.arcsin(np.clip(p[:, 2] / rng, -1.0, 1.0))
    ai = ((az + np.pi) / (2 * np.pi) * az_bins).astype(int) % az_bins
    lo, hi = el.min(), el.max() + 1e-9
    ei = ((el - lo) / (hi - lo) * el_bins).astype(int).clip(0, el_bins - 1)
    img = np.full((el_bins, az_bins), np.inf)
    idx = np.full((el_bins, az_bins), -1, dtype=np.int64)
    order = np.argsort(-rng)  # nearest written last: a z-buffer per bin
    img[ei[order], ai[order]] = rng[order]
    idx[ei[order], ai[order]] = order
    left = np.roll(img, 1, axis=1)
    right = np.roll(img, -1, axis=1)
    finite = np.isfinite(img)
    # An empty neighbouring bin is a gap in the sampling, not a contour.
    with np.errstate(invalid="ignore"):
        jump_l = np.isfinite(left) & ((left - img) > jump_m)
        jump_r = np.isfinite(right) & ((right - img) > jump_m)
    edge = finite & (jump_l | jump_r)
    if vertical:
        def nearest_filled(direction: int) -> np.ndarray:
            out = np.full_like(img, np.inf)
            for k in (3, 2, 1):  # nearest written last
                sh = np.roll(img, direction * k, axis=0)
                if direction > 0:
                    sh[:k] = np.inf
                else:
                    sh[-k:] = np.inf
                out = np.where(np.isfinite(sh), sh, out)
            return out

        below, above = nearest_filled(1), nearest_filled(-1)
        with np.errstate(invalid="ignore"):
            for far, near in ((above, below), (below, above)):
                step = far - img
                edge |= finite & np.isfinite(far) & np.isfinite(near) & (step > jump_m) & (
                    step > 4.0 * np.abs(img - near))
    return p[idx[edge]]


# Hidden contours (seen_by_camera): the window over which the nearest scan point in front is
# taken, as an angle (~0.4 deg, a 64-beam LiDAR's ring spacing, so that a nearer surface's rings
# cover the gaps between them), and how much nearer than the contour point that surface must be.
OCCLUSION_WINDOW_RAD = 0.007
OCCLUSION_MARGIN = (0.05, 0.3)  # relative to the surface's depth, and metres


def seen_by_camera(points_cam: np.ndarray, scan_cam: np.ndarray, camera: Camera) -> np.ndarray:
    """Whether each of ``points_cam`` (camera frame) projects into the image and is not hidden
    from the camera by a clearly nearer part of ``scan_cam`` (the whole scan, camera frame).

    Why: the contours are found in the LiDAR's range image, from the LiDAR's viewpoint. With the
    LiDAR on the roof 1-1.5 m behind and above the camera, some of them (cars behind a car, seen
    over its roof) are hidden from the camera, and then meet the occluder's edges by chance. On
    the simulated van rig (lever arm 1.48 m, 18 % of the contours hidden) the edge search of the
    translation, started 35 cm off, climbed with them to a maximum 1.97 m off that 18 held-out
    frames confirmed (paired t 13.4), and without them ended 9 cm off. On KITTI drive 0009
    (0.27 m; 3.7 % left out, most far behind trees) the same search ended where it did with them
    (within 0.1 cm), and the probe's maximum at the ground truth moved by about one contour
    pixel either way (its forward offset on three sets of 17 frames 4.9 -> 7.2, 3.6 -> 2.4,
    2.4 -> 4.8 cm; on 26 frames 3.6 -> 3.5, 5.0 -> 4.9 cm).

    Tried, not kept: leaving out only what the same test from the LiDAR's viewpoint calls seen
    (to keep the contours the LiDAR saw through gaps in foliage). Near the occluder's outline
    the window calls a point hidden from both viewpoints, so that kept most of the cars behind
    a car: on a 12-frame van drive one start 35 cm off ended 21 cm off (4 cm with this test, 31
    without any).

    The test is a z-buffer of the scan: the nearest depth in each pixel, its minimum over a
    window of OCCLUSION_WINDOW_RAD (the scan is sparse), against each point's own depth.
    """
    p = np.asarray(points_cam, dtype=np.float64)
    uv, ok = camera.project(p, in_image=True)
    if not ok.any():
        return ok
    s = np.asarray(scan_cam, dtype=np.float64)
    s = s[s[:, 2] > 0.1]
    suv, sok = camera.project(s, in_image=True)
    w, h = camera.width, camera.height
    zbuf = np.full((h, w), np.inf, dtype=np.float32)
    si = np.round(suv[sok]).astype(np.int64)
    np.minimum.at(zbuf, (si[:, 1].clip(0, h - 1), si[:, 0].clip(0, w - 1)), s[sok, 2].astype(np.float32))
    k = max(3, int(round(OCCLUSION_WINDOW_RAD * camera.fx)) | 1)
    front = cv2.erode(zbuf, np.ones((k, k), np.uint8))
    qi = np.round(uv[ok]).astype(np.int64)
    z_front = front[qi[:, 1].clip(0, h - 1), qi[:, 0].clip(0, w - 1)].astype(np.float64)
    rel, margin = OCCLUSION_MARGIN
    seen = ok.copy()
    seen[np.flatnonzero(ok)] = p[ok, 2] <= z_front * (1.0 + rel) + margin
    return seen


@dataclass
class AlignmentFrame:
    """One frame's edge map, its scan's contour points (LiDAR frame) and the scan itself (float32
    xyz, None: every contour point counts), which tells the contours hidden from the camera."""

    edge_map: np.ndarray
    edge_points: np.ndarray
    scan: np.ndarray | None = None


def prepare_frames(images, scans) -> list[AlignmentFrame]:
    return [AlignmentFrame(image_edge_map(im), lidar_edge_points(sc), np.asarray(sc)[:, :3].astype(np.float32))
            for im, sc in zip(images, scans)]


def contours_seen(frames: list[AlignmentFrame], calib: Calibration) -> list[np.ndarray | None]:
    """Per frame: which of its contour points the camera sees at ``calib`` (:func:`seen_by_camera`;
    None for a frame without its scan: every point counts)."""
    return [None if f.scan is None or not len(f.edge_points) else
            seen_by_camera(transform_points(calib.T_cam_lidar, f.edge_points),
                           transform_points(calib.T_cam_lidar, f.scan), calib.camera) for f in frames]


def edge_scores(frames: list[AlignmentFrame], calib: Calibration,
                seen: list[np.ndarray | None] | None = None) -> np.ndarray:
    """Per frame: the summed edge strength at the projected LiDAR edge points and their count, (n, 2).

    The points are those ``seen`` marks (:func:`contours_seen`; default: those the camera sees
    at ``calib``), so that two calibrations scored with one ``seen`` compare the same points. Why for the
    refinement's guard too: on the simulated van rig (lever arm 1.48 m) the guard scored all
    contours and accepted four steps of the untrained cascade (paired t 4.8, 4.3, 2.2, 2.2) that
    took the initialization from 3.05 cm / 0.094 deg to 5.65 cm / 0.191 deg; on the contours
    the camera sees, the same steps scored t 0.1, 0.1, -3.3, -2.3.
    """
    out = np.zeros((len(frames), 2))
    cam = calib.camera
    for i, (f, keep) in enumerate(zip(frames, seen if seen is not None else contours_seen(frames, calib))):
        pts = f.edge_points if keep is None else f.edge_points[keep]
        if len(pts) == 0:
            continue
        uv, ok = cam.project(transform_points(calib.T_cam_lidar, pts), in_image=True)
        if not ok.any():
            continue
        uv = uv[ok].astype(np.float32)
        vals = cv2.remap(f.edge_map, uv[:, 0:1], uv[:, 1:2], cv2.INTER_LINEAR)[:, 0]
        out[i] = float(vals.sum()), int(vals.size)
    return out


def pooled_score(scores: np.ndarray) -> float:
    """Mean edge strength over all frames' points (:func:`edge_scores` rows)."""
    count = scores[:, 1].sum()
    return float(scores[:, 0].sum() / count) if count else 0.0


def edge_alignment(frames: list[AlignmentFrame], calib: Calibration) -> float:
    """Mean edge strength at the projected LiDAR edge points over all frames, in [0, 1]."""
    return pooled_score(edge_scores(frames, calib))


def paired_gain_t(before: np.ndarray, after: np.ndarray) -> float:
    """Paired t statistic of the per-frame score gains of ``after`` over ``before`` (:func:`edge_scores`).

    NaN where it cannot be told (fewer than three frames seen by both, or no spread): the
    pooled score is then all there is. A gain that one frame's noise could make is not an
    improvement: the untrained cascade's accepted steps had pooled gains of 0.03-0.1 % at
    t = -0.2 to 0.7, and each made the extrinsic worse; steps back from a calibration
    0.2 deg / 2 cm off gave t = 4-22 on the same frames (benchmarks/results_calibrate.md,
    session 9).
    """
    ok = (before[:, 1] > 0) & (after[:, 1] > 0)
    if ok.sum() < 3:
        return float("nan")
    d = after[ok, 0] / after[ok, 1] - before[ok, 0] / before[ok, 1]
    sd = float(d.std(ddof=1))
    if sd == 0.0:
        return float("nan")
    return float(d.mean() / (sd / np.sqrt(len(d))))
