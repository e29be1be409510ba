"""The paper's error measures (§III).

- translation error: ||t(T_gt^-1 T_est)|| in metres;
- rotation error: the shortest-arc angle of T_gt^-1 T_est, in degrees;
- intrinsic re-projection error: rays sampled uniformly over the image (a dense pixel
  grid unprojected with the ground-truth camera), projected with the estimated camera,
  the median pixel distance.
"""

from __future__ import annotations

import math

import numpy as np

from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert, rotation_angle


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


def calibration_errors(gt, est, step: float = 4.0) -> dict[str, float]:
    """Errors of a :class:`~camlidar.Calibration` against ground truth, in report units."""
    return {
        "translation_cm": 100.0 * translation_error(gt.T_cam_lidar, est.T_cam_lidar),
        "rotation_deg": rotation_error_deg(gt.T_cam_lidar, est.T_cam_lidar),
        "reprojection_px": reprojection_error_px(gt.camera, est.camera, step),
    }
