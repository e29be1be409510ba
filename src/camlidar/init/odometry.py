"""LiDAR odometry over a drive with KISS-ICP, and LiDAR poses interpolated to image times."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from camlidar.data.drive import Drive
from camlidar.errors import CamlidarError
from camlidar.geometry.pointcloud import estimate_normals, point_to_plane_icp, voxel_downsample
from camlidar.geometry.sweep import poses_at
from camlidar.geometry.transforms import invert


def kiss_icp_config(max_range: float = 100.0, min_range: float = 1.0, voxel_size: float | None = None):
    """KISS-ICP settings: its deskewing off (see :func:`lidar_odometry`)."""
    from kiss_icp.config import load_config

    cfg = load_config(None)
    cfg.data.deskew = False
    cfg.data.max_range = float(max_range)
    cfg.data.min_range = float(min_range)
    # load_config derived the voxel from the default range; derive it again from ours, finer
    # than KISS-ICP's max_range/100: on simulated 64-beam streets that halves the error of
    # the 1-3 m relative motions the hand-eye uses (5 cm -> 2 cm), at about twice the time.
    cfg.mapping.voxel_size = float(voxel_size) if voxel_size else float(max_range / 200.0)
    # One thread: the parallel reduction's sums change with the scheduling, and through SfM's
    # LiDAR checks the whole initialization changed from run to run (kitti preset, seed 11:
    # 0.24 deg in one run, 0.28 deg in the next).
    cfg.registration.max_num_threads = 1
    return cfg


def lidar_odometry(
    drive: Drive,
    max_range: float = 100.0,
    min_range: float = 1.0,
    voxel_size: float | None = None,
    on_frame: Callable[[int], None] | None = None,
    initial_motion: np.ndarray | None = None,
) -> np.ndarray:
    """World poses of the LiDAR at every scan's timestamp, (N,4,4), with the first the identity.

    ``initial_motion`` (4,4): the relative pose KISS-ICP's constant-velocity model starts from
    at the second scan (default: none). From a standstill guess the first steps of a fast
    drive can fall short: a simulated 32-beam straight street at 12 m/s gave steps of 0.03,
    0.23, 1.27, 1.22 … m for 1.2 m each; started at a previous pass's typical step, 1.23,
    1.26, 1.25 ….

    ``X_world = T_k · X_lidar,k``; the scans are registered as ``Frame.load_scan`` gives them
    (motion-compensated ones by :func:`camlidar.init.motion.compensate`). KISS-ICP's own
    deskewing stays off: it starts from no motion, so its map mixes raw and compensated
    scans over the first frames (KITTI drive 0009: steps of 1.09, 1.77, 1.52, 0.99, 0.87 m
    for a steady 1.1 m, settling after ~8 frames). Raises CamlidarError when a scan is too
    sparse to register.
    """
    from kiss_icp.kiss_icp import KissICP

    icp = KissICP(kiss_icp_config(max_range, min_range, voxel_size))
    poses = np.empty((len(drive), 4, 4))
    for k, frame in enumerate(drive):
        pts = frame.load_points()
        if len(pts) < 100:
            raise CamlidarError(f"{frame.scan_path}: only {len(pts)} points, too few for LiDAR odometry")
        icp.register_frame(pts, np.zeros(len(pts)))
        poses[k] = icp.last_pose
        if k == 0 and initial_motion is not None:
            icp.last_delta = np.asarray(initial_motion, dtype=np.float64).copy()
        if on_frame is not None:
            on_frame(k)
    return poses


def refine_poses(
    drive: Drive,
    poses: np.ndarray,
    first: int,
    last: int,
    voxel: float = 0.15,
    map_voxel: float = 0.2,
    window: int = 15,
    max_range: float = 50.0,
    on_frame: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, dict]:
    """Re-estimate the poses of frames first..last by point-to-plane ICP onto the previous scans.

    KISS-ICP (point-to-point on a 0.5 m voxel map) tracks the drive well but its frame-to-
    frame steps scatter by several per cent along a street (measured on simulated drives:
    step lengths 0.89-1.14 x the truth), which the structure registration would inherit.
    Each scan is registered, point to plane and started from KISS-ICP's relative pose, onto
    the ``window`` scans before it, merged by their refined poses on a ``map_voxel`` grid.
    One previous scan is not enough: a 32-beam LiDAR's rings are too sparse for its planes,
    and scan-to-scan steps drifted 1.1 deg in pitch and 17 cm over 40 frames of a simulated
    street, which put the surface adjustment's camera 27 cm low. Onto 15 scans on a 0.2 m
    grid: 0.06 deg and 7 mm; a 0.1 m grid is too fine for the normals between sparse rings
    (0.10 deg and 2.5 cm there, and worse than one scan on a sparser drive;
    benchmarks/results_calibrate.md, session 8). Frames after ``last`` keep their
    KISS-ICP motion relative to ``last``.
    Returns the poses and statistics.
    """
    out = np.asarray(poses, dtype=np.float64).copy()
    first, last = max(0, first), min(len(poses) - 1, last)

    def scan(k: int) -> np.ndarray:
        p = drive[k].load_scan()[:, :3].astype(np.float64)
        r = np.linalg.norm(p, axis=1)
        return p[(r > 1.0) & (r < max_range)]

    def to_world(k: int, pts: np.ndarray) -> np.ndarray:
        return voxel_downsample(pts, map_voxel) @ out[k][:3, :3].T + out[k][:3, 3]

    world = {first: to_world(first, scan(first))}  # map-voxel clouds of refined frames, world coordinates
    failed, change = 0, []
    for k in range(first + 1, last + 1):
        cur = scan(k)
        for j in [j for j in world if j < k - window]:
            del world[j]
        merged = voxel_downsample(np.concatenate(list(world.values())), map_voxel)
        tree = cKDTree(merged)
        init = invert(poses[k - 1]) @ poses[k]
        src = voxel_downsample(cur, voxel)[::2]
        start = out[k - 1] @ init
        guess = src @ start[:3, :3].T + start[:3, 3]
        # Normals only where the scan can meet the map: the merged map is 10x the scan.
        d, j = tree.query(guess, k=8, distance_upper_bound=1.0, workers=-1)
        near = np.unique(j[np.isfinite(d)])
        rel, st = init, {"failed": True}
        if len(near) >= 50:
            normals, flat = estimate_normals(merged, at=near, tree=tree)
            back = invert(out[k - 1])  # ICP in frame k-1, where the rotation is well conditioned
            tgt = merged[near[flat]] @ back[:3, :3].T + back[:3, 3]
            rel, st = point_to_plane_icp(src, tgt, normals[flat] @ back[:3, :3].T, init)
        if st.get("failed"):
            rel = init
            failed += 1
        change.append(float(np.linalg.norm(rel[:3, 3] - init[:3, 3])))
        out[k] = out[k - 1] @ rel
        world[k] = to_world(k, cur)
        if on_frame is not None:
            on_frame(k)
    if last + 1 < len(poses):
        out[last + 1:] = out[last] @ invert(poses[last]) @ poses[last + 1:]
    return out, {"frames": [first, last], "failed_pairs": failed, "window": window,
                 "median_step_change_m": float(np.median(change)) if change else 0.0,
                 "max_step_change_m": float(np.max(change)) if change else 0.0}


def scan_times(drive: Drive, period: float = 0.1) -> np.ndarray:
    """Every scan's timestamp, seconds; a nominal ``period`` apart when the drive has none."""
    t = [f.scan_time for f in drive]
    if any(v is None for v in t):
        return np.arange(len(drive)) * period
    st = np.asarray(t, dtype=np.float64)
    if np.any(np.diff(st) <= 0):
        raise CamlidarError(f"{drive.root}: scan timestamps are not strictly increasing")
    return st


def poses_at_image_times(drive: Drive, lidar_poses: np.ndarray) -> tuple[np.ndarray, float]:
    """LiDAR poses at each frame's image time (:func:`camlidar.geometry.sweep.poses_at`), and the
    largest shift.

    Past the first or last scan the neighbouring segment's velocity is extrapolated (a clamped
    pose would put the last image of KITTI drive 0009, 10.5 ms after its scan, 11 cm behind).
    Frames without timestamps are taken as synchronised (the scan's pose is used as is).
    """
    img_t = [f.image_time for f in drive]
    if any(f.scan_time is None for f in drive) or any(t is None for t in img_t):
        return np.asarray(lidar_poses).copy(), 0.0
    st, it = scan_times(drive), np.asarray(img_t, float)
    return poses_at(st, np.asarray(lidar_poses), it), float(np.max(np.abs(it - st)))
