"""The road plane seen by each sensor: a RANSAC plane fit in LiDAR scans and in SfM points.

The road is told from walls by facts that hold for any rig on a vehicle: the road contains
the direction of travel, and almost everything the sensors see stands on it (few points lie
below it). A wall along a street passes both tests when nothing is seen beyond it, so an
``up_hint`` (the axis the vehicle turned about, or else the usual mounting: LiDAR +z up,
camera -y up) rejects planes more than 45 degrees from it.
"""

from __future__ import annotations

import numpy as np

from camlidar.init.handeye import GroundPlane


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (unit normal n, offset d with n·x + d = 0) through (N,3) points."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    return n, float(-n @ c)


def ransac_ground(
    points: np.ndarray,
    threshold: float,
    travel_dir: np.ndarray | None = None,
    sensor_origin: np.ndarray | None = None,
    iterations: int = 300,
    max_below_fraction: float = 0.05,
    max_travel_angle_deg: float = 10.0,
    rng: np.random.Generator | None = None,
    up_hint: np.ndarray | None = None,
    max_up_angle_deg: float = 45.0,
) -> GroundPlane | None:
    """The ground plane in the points' frame, normal oriented towards ``sensor_origin``.

    Candidates must contain the direction of travel (when given) and have at most
    ``max_below_fraction`` of the points more than ``5 * threshold`` below them. Returns
    None when no plane qualifies.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 30:
        return None
    rng = rng or np.random.default_rng(0)
    origin = np.zeros(3) if sensor_origin is None else np.asarray(sensor_origin, float)
    sin_max = np.sin(np.deg2rad(max_travel_angle_deg))
    cos_up = np.cos(np.deg2rad(max_up_angle_deg))
    if up_hint is not None:
        up_hint = np.asarray(up_hint, dtype=np.float64) / np.linalg.norm(up_hint)
    # One direction, or several (a turning drive): the road must contain (most of) them.
    travel = None if travel_dir is None else np.atleast_2d(np.asarray(travel_dir, dtype=np.float64))
    best, best_count = None, 0
    sample = pts if len(pts) <= 20000 else pts[rng.choice(len(pts), 20000, replace=False)]
    for _ in range(iterations):
        tri = sample[rng.choice(len(sample), 3, replace=False)]
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        if travel is not None and np.median(np.abs(travel @ n)) > sin_max:
            continue
        if up_hint is not None and abs(n @ up_hint) < cos_up:
            continue
        d = -n @ tri[0]
        if n @ origin + d < 0:  # orient the normal towards the sensor
            n, d = -n, -d
        dist = sample @ n + d
        count = int(np.sum(np.abs(dist) < threshold))
        if count <= best_count:
            continue
        if np.mean(dist < -5 * threshold) > max_below_fraction:
            continue
        best, best_count = (n, d), count
    if best is None:
        return None
    n, d = best
    inl = pts[np.abs(pts @ n + d) < threshold]
    n2, d2 = fit_plane(inl)
    if n2 @ n < 0:
        n2, d2 = -n2, -d2
    if travel is not None and np.median(np.abs(travel @ n2)) > sin_max:
        n2, d2 = n, d  # the refit drifted out of the travel constraint: keep the sample's plane
    height = float(n2 @ origin + d2)
    return GroundPlane(n2, height, inlier_ratio=len(inl) / len(pts))


def lidar_ground(
    scans: list[np.ndarray],
    travel_dir: np.ndarray | None = None,
    threshold: float = 0.08,
    min_range: float = 2.0,
    max_range: float = 30.0,
    up_hint: np.ndarray | None = (0.0, 0.0, 1.0),
) -> tuple[GroundPlane | None, dict]:
    """The road plane in the LiDAR frame: per-scan RANSAC, then the median over scans."""
    normals, heights, ratios = [], [], []
    rng = np.random.default_rng(0)
    for scan in scans:
        p = np.asarray(scan[:, :3], dtype=np.float64)
        r = np.linalg.norm(p, axis=1)
        p = p[(r > min_range) & (r < max_range)]
        g = ransac_ground(p, threshold, travel_dir, rng=rng, up_hint=up_hint)
        if g is not None:
            normals.append(g.normal)
            heights.append(g.height)
            ratios.append(g.inlier_ratio)
    info = {"scans": len(scans), "planes_found": len(normals)}
    if len(normals) < max(1, len(scans) // 3):
        return None, info
    n_arr = np.array(normals)
    n_med = np.median(n_arr, axis=0)
    n_med /= np.linalg.norm(n_med)
    spread = np.rad2deg(np.arccos(np.clip(n_arr @ n_med, -1, 1)))
    info.update(height_m=float(np.median(heights)), normal_spread_deg=float(np.median(spread)),
                height_spread_m=float(np.median(np.abs(np.array(heights) - np.median(heights)))))
    return GroundPlane(n_med, float(np.median(heights)), float(np.median(ratios))), info


def camera_ground(
    points_world: np.ndarray,
    cam_poses: np.ndarray,
    threshold: float,
    travel_dir_world: np.ndarray | None = None,
    up_hint_camera: np.ndarray | None = (0.0, -1.0, 0.0),
) -> tuple[GroundPlane | None, dict]:
    """The road plane in the camera frame (SfM units) from SfM points in the SfM world.

    ``cam_poses`` are camera-to-world poses; the plane is fitted once in the world and
    expressed in each camera, then the median over cameras is returned. ``travel_dir_world``
    may hold one direction per step (a turning drive).
    """
    centers = cam_poses[:, :3, 3]
    mid = centers.mean(axis=0)
    up_w = None
    if up_hint_camera is not None:
        # The hint in the world, through the median camera orientation.
        ups = np.array([p[:3, :3] @ np.asarray(up_hint_camera, float) for p in cam_poses])
        up_w = np.median(ups, axis=0)
    g = ransac_ground(points_world, threshold, travel_dir_world, sensor_origin=mid, iterations=500, up_hint=up_w)
    info = {"points": int(len(points_world))}
    if g is None:
        return None, info
    d_w = g.height - g.normal @ mid  # back to n·x + d = 0 in the world
    normals = np.array([p[:3, :3].T @ g.normal for p in cam_poses])
    heights = centers @ g.normal + d_w
    n_med = np.median(normals, axis=0)
    n_med /= np.linalg.norm(n_med)
    inliers = int(np.sum(np.abs(points_world @ g.normal + d_w) < threshold))
    info.update(inliers=inliers, inlier_ratio=float(g.inlier_ratio), height_sfm=float(np.median(heights)))
    if inliers < 30 or np.median(heights) <= 0:
        return None, info
    return GroundPlane(n_med, float(np.median(heights)), g.inlier_ratio), info
