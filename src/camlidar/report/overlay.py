"""LiDAR points drawn over a camera image, coloured by depth (used by docs/ and the HTML report).

Pure functions: nothing is read or written here.
"""

from __future__ import annotations

import cv2
import numpy as np

from camlidar.data.calibration import Calibration
from camlidar.geometry.transforms import transform_points

COLORMAP = "turbo"


def project_scan(
    calib: Calibration, points_lidar: np.ndarray, in_image: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project a scan (N,>=3, LiDAR frame) with a calibration.

    Returns pixels (N,2), camera depth Z (N,) and a mask (N,) of the points that are in front
    of the camera, inside the lens's valid radius and (with ``in_image``) inside the image.
    """
    if calib.camera is None or calib.T_cam_lidar is None:
        raise ValueError("project_scan needs a complete calibration (camera and lidar_to_camera)")
    pts = np.asarray(points_lidar, dtype=np.float64)
    pts = pts.reshape(-1, pts.shape[-1])[:, :3]
    p_cam = transform_points(calib.T_cam_lidar, pts)
    uv, mask = calib.camera.project(p_cam, in_image=in_image)
    return uv, p_cam[:, 2], mask


def depth_colors(depth: np.ndarray, max_depth: float = 60.0) -> np.ndarray:
    """uint8 RGB (N,3): near points red, far points (>= max_depth) blue (reversed turbo)."""
    from matplotlib import colormaps  # deferred: matplotlib costs ~0.5 s to import, only drawing needs it

    x = np.clip(np.asarray(depth, dtype=np.float64) / float(max_depth), 0.0, 1.0)
    rgba = colormaps[COLORMAP](1.0 - x)
    return np.round(rgba[:, :3] * 255.0).astype(np.uint8)


def draw_lidar_overlay(
    image_rgb: np.ndarray,
    uv: np.ndarray,
    depth: np.ndarray,
    max_depth: float = 60.0,
    radius: int = 1,
) -> np.ndarray:
    """A copy of ``image_rgb`` with a filled circle per point, coloured by depth.

    Far points are drawn first so that near ones stay on top; points with non-finite pixels
    or non-positive depth are skipped. ``radius`` 0 draws single pixels.
    """
    out = np.array(image_rgb, dtype=np.uint8, copy=True)
    if out.ndim == 2:
        out = np.repeat(out[:, :, None], 3, axis=2)
    out = np.ascontiguousarray(out[:, :, :3])
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    depth = np.asarray(depth, dtype=np.float64).ravel()
    if uv.shape[0] != depth.shape[0]:
        raise ValueError(f"uv has {uv.shape[0]} points but depth has {depth.shape[0]}")
    h, w = out.shape[:2]
    r = int(radius)
    keep = (
        np.isfinite(uv).all(axis=1)
        & np.isfinite(depth)
        & (depth > 0)
        & (uv[:, 0] > -0.5 - r)
        & (uv[:, 0] < w - 0.5 + r)
        & (uv[:, 1] > -0.5 - r)
        & (uv[:, 1] < h - 0.5 + r)
    )
    uv, depth = uv[keep], depth[keep]
    order = np.argsort(-depth, kind="stable")
    pix = np.round(uv[order]).astype(np.int64)
    cols = depth_colors(depth[order], max_depth)
    if r <= 0:
        inside = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
        # NumPy writes repeated indices in order (last wins in practice): the nearest point shows.
        out[pix[inside, 1], pix[inside, 0]] = cols[inside]
        return out
    for (u, v), c in zip(pix.tolist(), cols.tolist()):
        cv2.circle(out, (u, v), r, c, thickness=-1, lineType=cv2.LINE_8)
    return out
