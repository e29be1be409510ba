"""Synthetic pixel-point correspondence sets for tests and benchmarks of the joint solve.

A set imitates what the correspondence network delivers over a drive: LiDAR points
(in the LiDAR frame) spread over the whole image at 2-60 m, gathered over several
"frames", each matched to a pixel observed with Gaussian noise; a fraction of the
matches are gross outliers whose pixel is drawn uniformly in the image.

Points are made by sampling a pixel and a depth and back-projecting through the true
camera, so the set covers the image evenly (as dense network flow does) and every
inlier lies inside the lens' valid radius. Frames differ in their depth profile (near
clutter vs. open road), which is what a real drive varies; the LiDAR-frame points of
the pooled set are all the joint solve sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from camlidar.data.calibration import Calibration
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert, make_pose, matrix_to_rotvec, rotvec_to_matrix, transform_points


@dataclass
class CorrespondenceSet:
    """Pooled correspondences with the truth that made them."""

    points_lidar: np.ndarray  # (N,3) metres, LiDAR frame
    pixels: np.ndarray  # (N,2) observed pixels
    frame: np.ndarray  # (N,) int frame index
    is_outlier: np.ndarray  # (N,) bool, True for gross outliers
    truth: Calibration
    noise_px: float


def kitti_like_calibration() -> Calibration:
    """KITTI raw camera 03 of 2011-09-26 (1392x512, strong barrel distortion) and its
    Velodyne extrinsic: X_cam3 = [R_03|T_03] [R|T]_velo->cam0 X_velo (KITTI devkit values)."""
    camera = Camera(
        903.7596,
        901.9653,
        695.7519,
        224.2509,
        (-0.3639558, 0.1788651, 6.029694e-04, -3.922424e-04, -0.0538246),
        width=1392,
        height=512,
    )
    r_velo = np.array(
        [
            [7.533745e-03, -9.999714e-01, -6.166020e-04],
            [1.480249e-02, 7.280733e-04, -9.998902e-01],
            [9.998621e-01, 7.523790e-03, 1.480755e-02],
        ]
    )
    t_velo = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])
    r_03 = np.array(
        [
            [9.995599e-01, 1.699522e-02, -2.431313e-02],
            [-1.704422e-02, 9.998531e-01, -1.809756e-03],
            [2.427880e-02, 2.223358e-03, 9.997028e-01],
        ]
    )
    t_03 = np.array([-4.731050e-01, 5.551470e-03, -5.250882e-03])
    t = make_pose(r_03, t_03) @ make_pose(r_velo, t_velo)
    # The devkit's matrices are rounded to 7 digits: snap to the nearest rotation.
    u, _, vt = np.linalg.svd(t[:3, :3])
    t[:3, :3] = u @ vt
    return Calibration(camera, t)


def _sample_depths(rng: np.random.Generator, n: int, depth_range: tuple[float, float], near_bias: float) -> np.ndarray:
    # Log-uniform mixed with uniform: real scans have many near points (road, cars)
    # and fewer far ones; near_bias in [0, 1] sets the mix of this frame.
    lo, hi = depth_range
    log_u = np.exp(rng.uniform(math.log(lo), math.log(hi), n))
    uni = rng.uniform(lo, hi, n)
    pick = rng.random(n) < near_bias
    return np.where(pick, log_u, uni)


def make_correspondences(
    truth: Calibration | None = None,
    *,
    n_points: int = 20_000,
    n_frames: int = 20,
    depth_range: tuple[float, float] = (2.0, 60.0),
    noise_px: float = 1.0,
    outlier_fraction: float = 0.3,
    region: tuple[float, float, float, float] | None = None,
    seed: int | np.random.Generator = 0,
) -> CorrespondenceSet:
    """A correspondence set for ``truth`` (default: :func:`kitti_like_calibration`).

    ``region`` = (u0, v0, u1, v1) in pixels restricts the inliers to a part of the image
    (for observability tests); outliers always fill the whole image.
    """
    truth = truth if truth is not None else kitti_like_calibration()
    cam = truth.camera
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    u0, v0, u1, v1 = region if region is not None else (-0.5, -0.5, cam.width - 0.5, cam.height - 0.5)
    frame = np.sort(rng.integers(0, n_frames, n_points))
    near_bias = rng.uniform(0.2, 0.8, n_frames)
    pts_cam = np.empty((n_points, 3))
    uv_true = np.empty((n_points, 2))
    filled = 0
    while filled < n_points:
        m = int((n_points - filled) * 1.3) + 16
        uv = np.stack([rng.uniform(u0, u1, m), rng.uniform(v0, v1, m)], axis=1)
        rays, ok = cam.unproject(uv, return_valid=True)
        # Pixels beyond the lens' fold have no ray (KITTI cam 03: the bottom corners).
        uv, rays = uv[ok], rays[ok]
        take = min(len(uv), n_points - filled)
        sl = slice(filled, filled + take)
        depth = _sample_depths(rng, take, depth_range, float(np.mean(near_bias[frame[sl]])))
        pts_cam[sl] = rays[:take] * depth[:, None]
        uv_true[sl] = uv[:take]
        filled += take
    # Re-project rather than keep the sampled pixel, so noise-free pixels are exactly Π(X).
    uv_true, _ = cam.project(pts_cam)
    pixels = uv_true + rng.normal(0.0, noise_px, uv_true.shape)
    is_outlier = rng.random(n_points) < outlier_fraction
    n_out = int(is_outlier.sum())
    pixels[is_outlier] = np.stack(
        [rng.uniform(-0.5, cam.width - 0.5, n_out), rng.uniform(-0.5, cam.height - 0.5, n_out)], axis=1
    )
    points_lidar = transform_points(invert(truth.T_cam_lidar), pts_cam)
    return CorrespondenceSet(points_lidar, pixels, frame, is_outlier, truth, float(noise_px))


def perturb_calibration(
    truth: Calibration,
    *,
    intrinsic_rel: float = 0.10,
    rotation_deg: float = 5.0,
    translation_m: float = 0.3,
    seed: int | np.random.Generator = 0,
) -> Calibration:
    """An initial guess: each intrinsic scaled by a uniform factor in [1 - rel, 1 + rel];
    the extrinsic rotated by exactly ``rotation_deg`` about a random axis (left, camera
    frame) and shifted by exactly ``translation_m`` in a random direction."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    p = truth.camera.params * (1.0 + rng.uniform(-intrinsic_rel, intrinsic_rel, 9))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    r = rotvec_to_matrix(axis * math.radians(rotation_deg)) @ truth.T_cam_lidar[:3, :3]
    t = truth.T_cam_lidar[:3, 3] + translation_m * direction
    return Calibration(truth.camera.with_params(p), make_pose(r, t))


def param_error(truth: Calibration, est: Calibration) -> np.ndarray:
    """15-vector est − truth in the solver's parameterisation (left rotation vector); the inverse of apply_delta."""
    d = np.empty(15)
    d[:9] = est.camera.params - truth.camera.params
    d[9:12] = matrix_to_rotvec(est.T_cam_lidar[:3, :3] @ truth.T_cam_lidar[:3, :3].T)
    d[12:] = est.T_cam_lidar[:3, 3] - truth.T_cam_lidar[:3, 3]
    return d


def apply_delta(calib: Calibration, delta: np.ndarray) -> Calibration:
    """The calibration moved by a 15-vector in the joint solve's parameterisation
    (intrinsics added; rotation exp(δθ) R on the left; translation added)."""
    delta = np.asarray(delta, dtype=np.float64)
    cam = calib.camera.with_params(calib.camera.params + delta[:9])
    r = rotvec_to_matrix(delta[9:12]) @ calib.T_cam_lidar[:3, :3]
    return Calibration(cam, make_pose(r, calib.T_cam_lidar[:3, 3] + delta[12:15]))


def cramer_rao_bound(
    cs: CorrespondenceSet,
    *,
    pp_prior_sigma_px: float | None = None,
    free_idx: np.ndarray | None = None,
) -> np.ndarray:
    """15×15 Cramér-Rao bound of the joint parameters for this set (zeros where fixed).

    Fisher information from the Jacobian at the truth over the true inliers with the
    known noise σ: Σ JᵀJ / σ² (+ 1/σ_pp² on cx, cy for the prior). Gross outliers carry
    no information about the parameters, so they are left out.
    """
    from camlidar.optimize.joint import _Problem, _State

    truth = cs.truth
    free_idx = np.arange(15) if free_idx is None else np.asarray(free_idx)
    prob = _Problem(cs.points_lidar, cs.pixels, np.ones(len(cs.pixels)), truth.camera.width, truth.camera.height)
    st = _State(truth.camera.params, truth.T_cam_lidar[:3, :3], truth.T_cam_lidar[:3, 3])
    idx = np.nonzero(~cs.is_outlier)[0]
    _, valid, jac = prob.linearize(st, idx, free_idx)
    j = jac[valid].reshape(-1, len(free_idx))
    info = j.T @ j / cs.noise_px**2
    if pp_prior_sigma_px is not None:
        for k, name_idx in enumerate(free_idx):
            if name_idx in (2, 3):
                info[k, k] += 1.0 / pp_prior_sigma_px**2
    d = np.sqrt(np.diag(info))
    cov_free = np.linalg.inv(info / d[:, None] / d[None, :]) / d[:, None] / d[None, :]
    cov = np.zeros((15, 15))
    cov[np.ix_(free_idx, free_idx)] = cov_free
    return cov


def metric_bounds(truth: Calibration, cov: np.ndarray, *, n_draws: int = 200, seed: int = 0) -> dict[str, float]:
    """RMS of the paper's error measures (cm, degrees, px) over draws from N(truth, cov):
    what an efficient estimator's errors look like in report units."""
    from camlidar.metrics import calibration_errors

    rng = np.random.default_rng(seed)
    vals = np.linalg.eigvalsh(0.5 * (cov + cov.T))
    if vals.min() < -1e-12 * max(vals.max(), 1e-300):
        raise ValueError("covariance is not positive semi-definite")
    chol = np.linalg.cholesky(cov + np.eye(15) * 1e-30)
    acc: dict[str, list[float]] = {}
    for _ in range(n_draws):
        est = apply_delta(truth, chol @ rng.normal(size=15))
        for k, v in calibration_errors(truth, est, step=16.0).items():
            acc.setdefault(k, []).append(v)
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in acc.items()}
