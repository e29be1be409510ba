"""Ground-truth consistency of a simulated frame: do LiDAR points land where the camera sees them?

Each point is projected with the ground-truth calibration (points at or beyond the lens's
valid radius are dropped, never folded back) and compared with the rendered depth image at
its pixel. Depth is compared as inverse depth interpolated bilinearly between the four
surrounding pixel centres: on a plane, 1/Z is an affine function of the undistorted image
coordinates, which is nearly affine in pixels over a pixel, so the interpolation is exact to
well below 1 % except across depth edges, where a point cannot be judged and counts as
disagreeing (as do points the camera cannot see from its own viewpoint).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from camlidar.geometry.camera import Camera


@dataclass
class Consistency:
    n_points: int  # points in front of the camera, inside the valid radius and inside the image
    n_agree: int  # of those, points whose depth matches the rendered depth within tolerance

    @property
    def agree_share(self) -> float:
        return self.n_agree / max(self.n_points, 1)


def depth_consistency(points_lidar: np.ndarray, depth: np.ndarray, camera: Camera, T_cam_lidar: np.ndarray,  # noqa: N803
                      tol: float = 0.01) -> Consistency:
    """Share of LiDAR points whose camera-frame Z matches the depth image within ``tol`` (relative)."""
    p = np.asarray(points_lidar, np.float64)[:, :3]
    pc = p @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]
    uv, valid = camera.project(pc, in_image=True)
    h, w = depth.shape
    # Need all four neighbours inside the image for bilinear interpolation.
    valid &= (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    uv, z = uv[valid], pc[valid, 2]
    if len(z) == 0:
        return Consistency(0, 0)
    x0 = np.clip(np.floor(uv[:, 0]).astype(np.int64), 0, w - 2)
    y0 = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, h - 2)
    fx, fy = uv[:, 0] - x0, uv[:, 1] - y0
    d = np.stack([depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]], 1).astype(np.float64)
    ok = (d > 0).all(axis=1)
    inv = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    inv_i = (inv * wts).sum(axis=1)
    agree = ok & (np.abs(inv_i * z - 1.0) <= tol)
    return Consistency(int(len(z)), int(agree.sum()))
