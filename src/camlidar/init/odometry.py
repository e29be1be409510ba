"""LiDAR odometry over a drive with KISS-ICP, and LiDAR poses interpolated to image times."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from camlidar.data.drive import Drive
from camlidar.errors import CamlidarError
from camlidar.geometry.transforms import interpolate_poses


def kiss_icp_config(max_range: float = 100.0, min_range: float = 1.0, voxel_size: float | None = None):
    """KISS-ICP settings: deskewing off (scans carry no per-point times here)."""
    from kiss_icp.config import load_config

    cfg = load_config(None)
    cfg.data.deskew = False
    cfg.data.max_range = float(max_range)
    cfg.data.min_range = float(min_range)
    # load_config derived the voxel from the default range; derive it again from ours, finer
    # than KISS-ICP's max_range/100: on simulated 64-beam streets that halves the error of
    # the 1-3 m relative motions the hand-eye uses (5 cm -> 2 cm), at about twice the time.
    cfg.mapping.voxel_size = float(voxel_size) if voxel_size else float(max_range / 200.0)
    return cfg


def lidar_odometry(
    drive: Drive,
    max_range: float = 100.0,
    min_range: float = 1.0,
    voxel_size: float | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> np.ndarray:
    """World poses of the LiDAR for every frame, (N,4,4), with the first pose the identity.

    ``X_world = T_k · X_lidar,k``. Raises CamlidarError when a scan is too sparse to register.
    """
    from kiss_icp.kiss_icp import KissICP

    icp = KissICP(kiss_icp_config(max_range, min_range, voxel_size))
    poses = np.empty((len(drive), 4, 4))
    for k, frame in enumerate(drive):
        pts = frame.load_scan()[:, :3].astype(np.float64)
        if len(pts) < 100:
            raise CamlidarError(f"{frame.scan_path}: only {len(pts)} points, too few for LiDAR odometry")
        icp.register_frame(pts, np.zeros(len(pts)))
        poses[k] = icp.last_pose
        if on_frame is not None:
            on_frame(k)
    return poses


def poses_at_image_times(drive: Drive, lidar_poses: np.ndarray) -> tuple[np.ndarray, float]:
    """LiDAR poses at each frame's image time (slerp/lerp between scans), and the largest shift.

    Frames without timestamps are taken as synchronised (the scan's pose is used as is).
    """
    scan_t = [f.scan_time for f in drive]
    img_t = [f.image_time for f in drive]
    if any(t is None for t in scan_t) or any(t is None for t in img_t):
        return np.asarray(lidar_poses).copy(), 0.0
    st, it = np.asarray(scan_t, float), np.asarray(img_t, float)
    if np.any(np.diff(st) <= 0):
        raise CamlidarError(f"{drive.root}: scan timestamps are not strictly increasing")
    return interpolate_poses(st, lidar_poses, it), float(np.max(np.abs(it - st)))
