"""The paper's error measures (§III).

- translation error: ||t(T_gt^-1 T_est)|| in metres;
- rotation error: the shortest-arc angle of T_gt^-1 T_est, in degrees;
- intrinsic re-projection error: rays sampled uniformly over the image (a dense pixel
  grid unprojected with the ground-truth camera), projected with the estimated camera,
  the median pixel distance.

And, beside them, what a user of the calibration sees when drawing LiDAR points on the images
(:func:`point_projection_error_px`): the same points projected with the true and the estimated
calibration. A rotation of the camera frame with the principal point and the decentering
distortion re-fit moves these by a fraction of a pixel (geometry.lens.coupling_warning), so a
calibration can be a degree and 20 px off in the paper's measures and still overlay well
(re-imaged KITTI 0009 with no guess: 1.28 deg and 21 px off, its points 1.6 px median;
benchmarks/results_real.md, session 32).

And, without ground truth, how far a parameter's 1σ moves image points
(:func:`sigma_pixel_effect`): the one measure of "poorly determined" (above
:data:`POOR_PX`) for the report's checks and tables and the solver's observability analysis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from camlidar import params
from camlidar.data.calibration import Calibration
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert, rotation_angle

# A parameter is "poorly determined" when moving it by 1σ moves image points by more than
# POOR_PX pixels: intrinsics measured at the image border, rotation as f·σ, translation at
# REFERENCE_DEPTH_M (see sigma_pixel_effect).
POOR_PX = 2.0
REFERENCE_DEPTH_M = 10.0
# Scans spread over a drive for points_px where a whole drive is at hand (the demo, the
# benchmarks): tens of thousands of points in the image, the median to 0.01 px.
POINT_SCANS = 5


def translation_error(t_gt: np.ndarray, t_est: np.ndarray) -> float:
    """Metres."""
    d = invert(t_gt) @ t_est
    return float(np.linalg.norm(d[:3, 3]))


def rotation_error_deg(t_gt: np.ndarray, t_est: np.ndarray) -> float:
    """Degrees, shortest arc; accepts 4x4 poses or 3x3 rotations."""
    r_gt = t_gt[:3, :3]
    r_est = t_est[:3, :3]
    return math.degrees(rotation_angle(r_gt.T @ r_est))


def reprojection_error_px(camera_gt: Camera, camera_est: Camera, step: float = 4.0) -> float:
    """Median pixel distance between the two cameras' projections of the same rays."""
    uv = camera_gt.pixel_grid(step)
    rays, ok = camera_gt.unproject(uv, return_valid=True)
    uv_est, ok_est = camera_est.project(rays[ok])
    d = np.linalg.norm(uv_est[ok_est] - uv[ok][ok_est], axis=1)
    if d.size == 0 or ok_est.mean() < 0.5:
        # Most rays fold under the estimate: the estimate is not a usable lens here.
        return math.inf
    return float(np.median(d))


def calibration_errors(gt: Calibration, est: Calibration, step: float = 4.0,
                       scans: Sequence[np.ndarray] = ()) -> dict[str, float]:
    """Errors of a :class:`~camlidar.Calibration` against ground truth, in report units; with
    ``scans`` (LiDAR points, (N,3+) each) also ``points_px``, the median of
    :func:`point_projection_error_px` over their points in the image."""
    out = {
        "translation_cm": 100.0 * translation_error(gt.T_cam_lidar, est.T_cam_lidar),
        "rotation_deg": rotation_error_deg(gt.T_cam_lidar, est.T_cam_lidar),
        "reprojection_px": reprojection_error_px(gt.camera, est.camera, step),
    }
    px = [point_projection_error_px(gt, est, p) for p in scans]
    if px and sum(d.size for d in px):
        out["points_px"] = float(np.median(np.concatenate(px)))
    return out


def point_projection_error_px(gt: Calibration, est: Calibration, points_lidar: np.ndarray,
                              min_depth_m: float = 1.0) -> np.ndarray:
    """Pixel distance, per LiDAR point (N,3) the true calibration puts in its image (and at least
    ``min_depth_m`` in front of the camera), between its projections with ``gt`` and with ``est``
    (inf where the estimate cannot project it)."""
    p = np.asarray(points_lidar, dtype=np.float64)[:, :3]
    cam = p @ gt.R.T + gt.t
    uv, ok = gt.camera.project(cam, in_image=True)
    ok &= cam[:, 2] >= min_depth_m
    uv_est, ok_est = est.camera.project(p[ok] @ est.R.T + est.t)
    d = np.linalg.norm(uv_est - uv[ok], axis=1)
    d[~ok_est] = np.inf
    return d


def border_rays(camera: Camera) -> np.ndarray:
    """Rays (z = 1) through the image corners and edge midpoints, those the lens can invert."""
    w, h = camera.width - 1.0, camera.height - 1.0
    uv = np.array([[0, 0], [w, 0], [0, h], [w, h], [w / 2, 0], [w / 2, h], [0, h / 2], [w, h / 2]], dtype=float)
    centre = np.array([camera.cx, camera.cy])
    for shrink in (1.0, 0.75, 0.5, 0.25):
        # Where the lens folds before the border, measure closer to the centre instead.
        rays, ok = camera.unproject(centre + shrink * (uv - centre), return_valid=True)
        if ok.any():
            return rays[ok]
    return np.zeros((0, 3))


def sigma_pixel_effect(camera: Camera, std: dict[str, float], covariance: np.ndarray | None = None) -> dict[str, float]:
    """How far (px) moving each parameter by 1σ moves image points.

    Intrinsics: the largest displacement over the image border (first order, from the
    projection Jacobian). Rotation: f·σ. Translation: f·σ / REFERENCE_DEPTH_M. These are
    marginal σ, so strongly correlated parameters (k1, k2, k3) can each look poor while
    their joint effect is small. With ``covariance`` (15x15, :data:`camlidar.params.ALL`
    order) the result also has "distortion": the largest 1σ pixel displacement over the
    border due to the five distortion coefficients together (the square root of the largest
    eigenvalue of J Σ J^T), which accounts for those correlations. Compare with
    :data:`POOR_PX`.
    """
    out: dict[str, float] = {}
    f = 0.5 * (camera.fx + camera.fy)
    rays = border_rays(camera)
    if rays.size:
        _, _, _, j_intr = camera.project_with_jacobians(rays)
        col_norm = np.linalg.norm(j_intr, axis=1).max(axis=0)  # (9,)
    else:
        col_norm = np.full(len(params.INTRINSICS), np.nan)
    for j, n in enumerate(params.INTRINSICS):
        if _known(std, n):
            out[n] = float(col_norm[j] * abs(std[n]))
    if covariance is not None and rays.size:
        dist = slice(len(params.PINHOLE), len(params.INTRINSICS))
        jd = j_intr[:, :, dist]  # (N,2,5)
        cov_px = np.einsum("nij,jk,nlk->nil", jd, np.asarray(covariance)[dist, dist], jd)  # (N,2,2)
        lam = np.linalg.eigvalsh(cov_px)[:, -1]
        if np.all(np.isfinite(lam)):
            out["distortion"] = float(np.sqrt(max(float(lam.max()), 0.0)))
    for n in params.ROTATION:
        if _known(std, n):
            out[n] = float(f * abs(std[n]))
    for n in params.TRANSLATION:
        if _known(std, n):
            out[n] = float(f * abs(std[n]) / REFERENCE_DEPTH_M)
    return out


def _known(std: dict[str, float], name: str) -> bool:
    return name in std and std[name] is not None and bool(np.isfinite(std[name]))
