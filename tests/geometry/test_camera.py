"""The camera model against OpenCV, finite differences, brute force and closed forms."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from camlidar.data.kitti import kitti_raw_calibration
from camlidar.geometry.camera import Camera, max_valid_radius
from camlidar.geometry.remap import remap_image, remap_maps, undistort_image

# KITTI 2011-09-26 raw camera 03 (reference.md §3, calib_cam_to_cam.txt K_03 / D_03 / S_03).
KITTI_03 = Camera(
    903.7596, 901.9653, 695.7519, 224.2509,
    (-3.639558e-01, 1.788651e-01, 6.029694e-04, -3.922424e-04, -5.382460e-02), 1392, 512,
)


def random_camera(rng: np.random.Generator) -> Camera:
    """A plausible-looking lens: barrel or pincushion, tangential terms, k3."""
    w = int(rng.integers(320, 2000))
    h = int(rng.integers(240, 1200))
    fx = rng.uniform(0.5, 1.5) * w
    return Camera(
        fx,
        fx * rng.uniform(0.95, 1.05),
        w / 2 + rng.uniform(-0.05, 0.05) * w,
        h / 2 + rng.uniform(-0.05, 0.05) * h,
        (
            rng.uniform(-0.45, 0.2),
            rng.uniform(-0.1, 0.25),
            rng.uniform(-3e-3, 3e-3),
            rng.uniform(-3e-3, 3e-3),
            rng.uniform(-0.1, 0.05),
        ),
        w,
        h,
    )


def random_points(rng: np.random.Generator, n: int, r_lim: float) -> np.ndarray:
    """Points in front of the camera with normalised radius below ``r_lim`` (and at most 1.5)."""
    r = min(r_lim, 1.5) * np.sqrt(rng.uniform(0.0, 1.0, n))
    a = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.3, 80.0, n)
    return np.stack([r * np.cos(a) * z, r * np.sin(a) * z, z], axis=1)


def jacobian_det(cam: Camera, xy: np.ndarray) -> np.ndarray:
    j = cam._distort_jacobian(xy[:, 0], xy[:, 1])
    return j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]


# ---------------------------------------------------------------------------- projection
def test_project_matches_opencv():
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(200):
        cam = random_camera(rng)
        pts = random_points(rng, 500, 0.98 * cam.r_max)
        uv, valid = cam.project(pts)
        ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.D)
        assert valid.all()
        worst = max(worst, float(np.abs(uv - ref[:, 0]).max()))
    print(f"max |project - cv2.projectPoints| = {worst:.3g} px")
    assert worst < 1e-9


def test_project_validity():
    cam = KITTI_03
    pts = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.3, 0.0, 1.0], [1.2, 0.0, 1.0], [0.1, 0.1, 2.0]])
    _, valid = cam.project(pts)
    assert valid.tolist() == [False, False, False, True, True]
    # y = 0.5 distorts to ~0.46, i.e. v ~ 638 > 511.5: in front and unfolded, but off the image.
    uv, valid = cam.project(np.array([[0.0, 0.0, 1.0], [0.0, 0.5, 1.0]]), in_image=True)
    assert valid.tolist() == [True, False]
    assert uv[1, 1] > cam.height - 0.5
    # The image border is at -0.5 and size - 0.5 (pixel centres at integers).
    assert cam.in_image(np.array([[-0.5, -0.5], [1391.5, 511.5], [-0.51, 0.0], [0.0, 511.51]])).tolist() == [
        True, True, False, False]


def test_jacobians_match_finite_differences_and_opencv():
    rng = np.random.default_rng(1)
    worst_point = worst_intr = worst_cv = 0.0
    for _ in range(30):
        cam = random_camera(rng)
        pts = random_points(rng, 200, 0.95 * cam.r_max)
        _, _, jp, ji = cam.project_with_jacobians(pts)
        # Central differences: O(h^2) truncation, steps scaled to each variable.
        fd_p = np.zeros_like(jp)
        for k in range(3):
            h = 1e-6 * np.abs(pts[:, 2])
            d = np.zeros_like(pts)
            d[:, k] = h
            fd_p[:, :, k] = (cam.project(pts + d)[0] - cam.project(pts - d)[0]) / (2 * h[:, None])
        fd_i = np.zeros_like(ji)
        p0 = cam.params
        for k in range(9):
            h = 1e-6 * max(abs(p0[k]), 1.0) if k < 4 else 1e-7
            dp = np.zeros(9)
            dp[k] = h
            fd_i[:, :, k] = (cam.with_params(p0 + dp).project(pts)[0] - cam.with_params(p0 - dp).project(pts)[0]) / (
                2 * h
            )
        # Relative error per point and per block, against the block's norm.
        # Relative to each entry's scale over the points (a p1 column is ~0 at the centre,
        # where any finite-difference noise would look infinitely large point by point).
        rel_p = np.abs(jp - fd_p).max(axis=0) / np.abs(jp).max(axis=0).clip(1e-12)
        rel_i = np.abs(ji - fd_i).max(axis=0) / np.abs(ji).max(axis=0).clip(1e-12)
        rel_i[np.abs(ji).max(axis=0) == 0] = np.abs(fd_i).max(axis=0)[np.abs(ji).max(axis=0) == 0]
        worst_point = max(worst_point, float(rel_p.max()))
        worst_intr = max(worst_intr, float(rel_i.max()))
        # OpenCV's own Jacobian: columns rvec(3) tvec(3) fx fy cx cy k1 k2 p1 p2 k3.
        _, jcv = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.D)
        jcv = jcv.reshape(-1, 2, 15)[:, :, 6:]
        worst_cv = max(worst_cv, float((np.abs(ji - jcv) / np.maximum(np.abs(ji), 1.0)).max()))
    print(f"max Jacobian vs FD relative error: point {worst_point:.3g}, intrinsics {worst_intr:.3g}; "
          f"vs cv2 {worst_cv:.3g}")
    assert worst_point < 1e-6
    assert worst_intr < 1e-6
    assert worst_cv < 1e-9


def test_jacobian_translation_block_matches_opencv():
    """d uv / d X equals OpenCV's d uv / d tvec at a zero rotation (X = X0 + tvec)."""
    rng = np.random.default_rng(11)
    cam = random_camera(rng)
    pts = random_points(rng, 300, 0.9 * cam.r_max)
    _, _, jp, _ = cam.project_with_jacobians(pts)
    _, jcv = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.D)
    jt = jcv.reshape(-1, 2, 15)[:, :, 3:6]
    assert np.abs(jp - jt).max() < 1e-6 * np.abs(jp).max()


# ---------------------------------------------------------------------------- unprojection
def test_unproject_project_round_trip():
    rng = np.random.default_rng(2)
    worst_px = worst_ray = 0.0
    for _ in range(100):
        cam = random_camera(rng)
        pts = random_points(rng, 1000, 0.999 * cam.r_max)
        xy = pts[:, :2] / pts[:, 2:]
        # Invertible here: inside r_max and where the 2-D map keeps its orientation (tangential
        # terms fold it a little before r_max in some directions).
        keep = jacobian_det(cam, xy) > 1e-3
        uv, valid = cam.project(pts[keep])
        rays, ok = cam.unproject(uv, return_valid=True)
        assert valid.all() and ok.all()
        uv2, _ = cam.project(rays)
        worst_px = max(worst_px, float(np.abs(uv2 - uv).max()))
        # The ray itself: as accurate as the pixel where the lens is well conditioned; near the
        # fold d r_d / d r -> 0 amplifies the pixel's rounding into the ray.
        inner = np.hypot(xy[keep, 0], xy[keep, 1]) < 0.95 * cam.r_max
        worst_ray = max(worst_ray, float(np.abs(rays[inner, :2] - xy[keep][inner]).max() * cam.fx))
        assert np.allclose(rays[:, 2], 1.0)
    print(f"unproject/project round trip: {worst_px:.3g} px (pixels), {worst_ray:.3g} px (rays x fx)")
    assert worst_px < 1e-9
    assert worst_ray < 1e-9


def test_unproject_pixel_grid_round_trip():
    cam = Camera(800, 790, 330, 245, (-0.3, 0.12, 1e-3, -5e-4, -0.02), 640, 480)
    assert cam.is_plausible()
    uv = cam.pixel_grid(4.0)
    rays, ok = cam.unproject(uv, return_valid=True)
    assert ok.all()
    uv2, valid = cam.project(rays)
    assert valid.all()
    assert np.abs(uv2 - uv).max() < 1e-9


def test_unproject_flags_pixels_beyond_the_fold():
    cam = KITTI_03
    k1, k2, _, _, k3 = cam.distortion
    s = cam.r_max**2
    rd_max = cam.r_max * (1 + k1 * s + k2 * s * s + k3 * s**3)
    a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    # Distorted radii beyond the largest one the lens produces: no preimage at all.
    for factor in (1.01, 1.1, 1.5):
        xyd = factor * rd_max * np.stack([np.cos(a), np.sin(a)], axis=1)
        _, ok = cam.undistort_normalized(xyd)
        assert not ok.any()
    # Points beyond the fold project to pixels that do have a preimage, inside r_max: the
    # inverse returns that one (never the folded point) and project() flags the folded point.
    r = 1.2 * cam.r_max
    pts = np.stack([r * np.cos(a), r * np.sin(a), np.ones_like(a)], axis=1)
    uv, valid = cam.project(pts)
    assert not valid.any()
    rays, ok = cam.unproject(uv, return_valid=True)
    assert ok.all()
    assert np.hypot(rays[:, 0], rays[:, 1]).max() < cam.r_max
    assert np.abs(cam.project(rays)[0] - uv).max() < 1e-9


# ---------------------------------------------------------------------------- r_max
def brute_force_fold(k1: float, k2: float, k3: float, r_hi: float = 10.0, n: int = 1_000_001) -> float:
    """First r where d r_d / d r <= 0 on a grid of step r_hi/(n-1), then on a 1e-4 finer grid."""

    def first_bad(r: np.ndarray) -> int | None:
        s = r * r
        bad = np.nonzero(1 + 3 * k1 * s + 5 * k2 * s * s + 7 * k3 * s**3 <= 0)[0]
        return int(bad[0]) if bad.size else None

    r = np.linspace(0.0, r_hi, n)
    i = first_bad(r)
    if i is None:
        return math.inf
    fine = np.linspace(r[i - 1], r[i], 10_001)
    return float(fine[first_bad(fine)])


def test_r_max_matches_brute_force():
    rng = np.random.default_rng(3)
    step = 10.0 / 1_000_000 / 10_000
    worst = 0.0
    n_inf = n_fin = 0
    cases = [tuple(rng.uniform([-0.6, -0.3, -0.2], [0.3, 0.4, 0.2])) for _ in range(60)]
    cases += [(0.0, 0.0, 0.0), (0.1, 0.05, 0.01), (-0.3691481, 0.1968681, -0.06770705), (-0.3, 0.0, 0.05)]
    for k1, k2, k3 in cases:
        r = max_valid_radius(k1, k2, k3)
        bf = brute_force_fold(k1, k2, k3)
        if math.isinf(bf):
            # No fold up to r = 10: the analytic fold (if any) must lie beyond the grid.
            assert r > 10.0
            n_inf += math.isinf(r)
        else:
            n_fin += 1
            # The grid's first bad sample lies at most one step after the true root.
            assert r <= bf + 1e-12 and bf - r <= step + 1e-12, (k1, k2, k3, r, bf)
            worst = max(worst, bf - r)
    print(f"r_max vs brute force: max difference {worst:.3g} (grid step {step:.3g}); {n_fin} folds, {n_inf} inf")
    assert n_fin > 10 and n_inf > 3


def test_r_max_closed_forms():
    # k2 = k3 = 0, k1 < 0: s = -1 / (3 k1)
    for k1 in (-0.05, -0.3, -1.0):
        assert max_valid_radius(k1, 0.0, 0.0) == pytest.approx(math.sqrt(-1 / (3 * k1)), rel=1e-12)
    # k3 = 0, k2 != 0: s = 2 / (sqrt(9 k1^2 - 20 k2) - 3 k1) when real and positive
    for k1, k2 in ((-0.3, 0.01), (-0.4, 0.05), (0.1, -0.02), (-0.2, -0.05)):
        disc = 9 * k1 * k1 - 20 * k2
        s = 2 / (math.sqrt(disc) - 3 * k1)
        assert s > 0
        assert max_valid_radius(k1, k2, 0.0) == pytest.approx(math.sqrt(s), rel=1e-12)
    # k3 = 0, complex roots (9 k1^2 < 20 k2): never folds
    assert math.isinf(max_valid_radius(-0.3, 0.2, 0.0))
    # All k >= 0: never folds
    assert math.isinf(max_valid_radius(0.1, 0.0, 0.0))
    assert math.isinf(max_valid_radius(0.0, 0.0, 0.0))
    assert math.isinf(Camera(500, 500, 320, 240, (0.2, 0.1, 0, 0, 0.05), 640, 480).r_max)


def test_kitti_camera_03_folds_inside_the_image():
    cam = KITTI_03
    assert cam.r_max == pytest.approx(1.265, abs=5e-4)
    assert math.degrees(math.atan(cam.r_max)) == pytest.approx(51.7, abs=0.05)
    problems = cam.plausibility()
    assert problems and "folds inside the image" in problems[0]
    assert not cam.is_plausible()
    # Which corners lie beyond the fold: the two bottom ones.
    k1, k2, _, _, k3 = cam.distortion
    s = cam.r_max**2
    rd_max = cam.r_max * (1 + k1 * s + k2 * s * s + k3 * s**3)
    c = cam.corner_pixels()
    rd = np.hypot((c[:, 0] - cam.cx) / cam.fx, (c[:, 1] - cam.cy) / cam.fy)
    assert (rd > rd_max).tolist() == [False, False, True, True]


def test_kitti_camera_03_from_the_real_calibration_file(kitti_day):
    cam = kitti_raw_calibration(kitti_day, "image_03", rectified=False).camera
    assert cam == KITTI_03
    assert cam.r_max == pytest.approx(1.265, abs=5e-4)
    assert not cam.is_plausible()
    # The day's other raw lenses fold too, but outside their images.
    for other in ("image_00", "image_01", "image_02"):
        cam = kitti_raw_calibration(kitti_day, other, rectified=False).camera
        assert 1.1 < cam.r_max < 1.3 and cam.is_plausible(), other


def test_plausibility_of_ordinary_lenses():
    assert Camera(700, 700, 620, 187, width=1242, height=375).is_plausible()
    assert Camera(800, 790, 330, 245, (-0.3, 0.12, 1e-3, -5e-4, -0.02), 640, 480).is_plausible()
    assert "focal" in Camera(-1, 700, 620, 187, width=1242, height=375).plausibility()[0]
    # A strong barrel lens that folds well inside a wide image.
    assert not Camera(300, 300, 620, 187, (-0.5, 0.0, 0, 0, 0), 1242, 375).is_plausible()


# ---------------------------------------------------------------------------- params / scaled
def test_params_round_trip():
    rng = np.random.default_rng(4)
    cam = random_camera(rng)
    again = Camera.from_params(cam.params, cam.width, cam.height)
    assert again == cam
    assert np.array_equal(cam.with_params(cam.params).params, cam.params)
    assert np.array_equal(cam.K, np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]]))
    with pytest.raises(ValueError):
        Camera.from_params(np.zeros(8), 10, 10)
    with pytest.raises(ValueError):
        Camera(1, 1, 0, 0, (0, 0, 0, 0))


def test_scaled():
    rng = np.random.default_rng(5)
    cam = Camera(900, 880, 640, 360, (-0.2, 0.05, 1e-3, 2e-4, -0.01), 1280, 720)
    for factor in (0.5, 0.25, 2.0):
        small = cam.scaled(factor)
        assert (small.width, small.height) == (round(1280 * factor), round(720 * factor))
        pts = random_points(rng, 500, 0.9)
        uv, _ = cam.project(pts)
        uv_s, _ = small.project(pts)
        # Pixel centres are integers: a pixel's extent [u-0.5, u+0.5] scales about -0.5.
        assert np.abs(uv_s - ((uv + 0.5) * factor - 0.5)).max() < 1e-9
        # The image corners map onto the scaled image's corners.
        assert np.allclose((cam.corner_pixels() + 0.5) * factor - 0.5, small.corner_pixels())


# ---------------------------------------------------------------------------- remap
def smooth_texture(h: int, w: int, seed: int = 6) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, (h // 16 + 2, w // 16 + 2)).astype(np.float32)
    img = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (0, 0), 3.0)


def test_remap_maps_are_the_projection_chain():
    target = Camera(500, 500, 319.5, 239.5, width=640, height=480)
    source = Camera(520, 515, 322, 241, (-0.28, 0.09, 8e-4, -4e-4, -0.01), 640, 480)
    mx, my, valid = remap_maps(source, target)
    uv = target.pixel_grid()
    ref, _ = source.project(target.unproject(uv))
    got = np.stack([mx.ravel(), my.ravel()], axis=1)
    v = valid.ravel()
    assert v.mean() > 0.8
    assert np.abs(got[v] - ref[v]).max() < 1e-3  # float32 maps
    # With a rotation: target rays are rotated into the source frame before projecting.
    c, s = math.cos(0.03), math.sin(0.03)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    mx, my, valid = remap_maps(source, target, rotation=rot)
    ref, ok_ref = source.project(target.unproject(uv) @ rot.T)
    got = np.stack([mx.ravel(), my.ravel()], axis=1)
    v = valid.ravel()
    assert v.mean() > 0.7 and np.abs(got[v] - ref[v]).max() < 1e-3
    # Valid exactly where the source pixel is a real one inside the source image.
    assert np.array_equal(v, ok_ref & source.in_image(ref))


def test_undistort_image_keeps_k():
    lens = Camera(520, 515, 322, 241, (-0.28, 0.09, 8e-4, -4e-4, -0.01), 640, 480)
    img = smooth_texture(480, 640)
    out, valid, pinhole = undistort_image(img, lens)
    assert pinhole.distortion == (0.0,) * 5 and np.array_equal(pinhole.K, lens.K)
    assert out.shape == img.shape and valid.shape == (480, 640)
    # The principal point is a fixed point of the undistortion.
    assert abs(float(out[241, 322]) - float(img[241, 322])) < 0.5


def test_remap_round_trip_recovers_the_image():
    pinhole = Camera(500, 500, 319.5, 239.5, width=640, height=480)
    lens = Camera(520, 515, 322, 241, (-0.28, 0.09, 8e-4, -4e-4, -0.01), 640, 480)
    img = smooth_texture(480, 640)
    distorted, v1 = remap_image(img, pinhole, lens)  # what the lens would see
    back, v2 = remap_image(distorted, lens, pinhole)  # undistort again
    assert 0.5 < v1.mean() < 1.0  # the barrel lens sees beyond the pinhole's corners
    # Interior: pixels whose whole interpolation footprint came from valid distorted pixels.
    v1_back, _ = remap_image(v1.astype(np.float32), lens, pinhole)
    ok = v2 & (v1_back > 0.999)
    ok = cv2.erode(ok.astype(np.uint8), np.ones((9, 9), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    ok = ok.astype(bool)
    assert ok.mean() > 0.7
    err = np.abs(back - img)[ok]
    print(f"remap round trip: mean {err.mean():.3f}, max {err.max():.3f} grey levels (range {np.ptp(img):.0f})")
    assert err.mean() < 0.5 and err.max() < 3.0
    # A rotation moves the content: rotating about the optical axis changes the image.
    c, s = math.cos(0.05), math.sin(0.05)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    rotated, _ = remap_image(img, pinhole, pinhole, rotation=rot)
    assert np.abs(rotated - img)[ok].mean() > 5 * err.mean()
