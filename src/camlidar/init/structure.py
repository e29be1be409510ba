"""Extrinsic and visual scale from the structure both sensors see: SfM points against LiDAR scans.

Hand-eye calibration fixes the translation only through the rig's turns: a relative motion
of angle theta constrains it with the odometry errors of both sensors divided by
2 sin(theta / 2), and straight driving constrains it not at all. Structure-from-motion,
while it estimates the intrinsics, also triangulates thousands of scene points: a model
of the scene that is metric up to one scale. The LiDAR measures the same surfaces in
metres. Registering, frame by frame, the SfM points seen in a frame (in that camera's
coordinates, times the scale) to the LiDAR scans around that frame determines rotation,
translation and scale at once from the geometry of single frames: no odometry drift enters,
and a straight drive is enough as long as the scene has surfaces facing several ways.

The registration is point-to-plane ICP with a Cauchy loss over all frames at once. It
inherits the SfM model's distortion by wrong intrinsics; :mod:`camlidar.init.surface_ba`
then refines intrinsics and extrinsic together and measures the uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from camlidar.geometry.pointcloud import estimate_normals, voxel_downsample
from camlidar.geometry.transforms import invert, make_pose, matrix_to_rotvec, rotvec_to_matrix
from camlidar.params import MAX_LEVER_ARM_M

MIN_POINTS = 200
ICP_DISTANCES = (1.0, 0.5, 0.3, 0.2, 0.1)  # association gates, metres
# The focal-length scan of align_structure: SfM under forward motion gets the depths right (the
# motion's scale) but the sideways extent in proportion to the focal length it assumed, so a
# model built with f0 instead of f is the true scene with x and y times f / f0. The
# registration is redone with x, y times m for each m below (f = f0 / m: 0.7-1.4) and the m
# that puts most points on a surface wins, if by this margin over m = 1. Cached inputs of four
# straight drives (SfM focal length held at a guess 22 % short on two simulated ones, 6-7 % long
# on KITTI 0009 rectified and re-imaged): peaks at m 0.77, 0.74, 1.04, 1.04 for true m 0.776,
# 0.776, 1.060, 1.067.
FOCAL_SCAN = tuple(float(v) for v in np.exp(np.arange(np.log(0.7), np.log(1.41), 0.05)))
FOCAL_SCAN_MIN_GAIN = 0.1  # relative gain of the share of points on a surface over m = 1
# The registration's starts along each translation axis the motion did not fix (hand-eye on a
# straight drive: the direction of travel and across it), metres from the motion's translation.
# From one start the ICP slides along the road and the walls: on the simulated van rig (lever
# arm 1.48 m) with its true camera, started at the motion's zero forward offset, it stopped 65 cm
# short and the surface adjustment 31 cm short; the starts -1.75 ... -0.5 m all reached it within
# 4 cm, with 23 % more points on a surface. A start replaces the first only by that margin: with
# SfM's own intrinsics the share is flat within a few % over the starts (KITTI 0009, the roof and
# van rigs), and the surface adjustment, not the registration, finds the translation there.
# Only axes the motion leaves this uncertain get starts: one start reaches 1 m. On turning drives
# the hand-eye's unclaimed axes are within 0.08-0.14 m (simulated roof and van rigs), and the 8
# starts there cost the demo 51 s of its 151 s structure stage and changed nothing.
START_OFFSETS_M = (-2.0, -1.0, 1.0, 2.0)
START_MIN_GAIN = 0.1
START_MIN_STD_M = 0.5


@dataclass
class LocalMap:
    """LiDAR points around one frame, in that frame's LiDAR coordinates, with plane normals."""

    points: np.ndarray  # (N,3)
    normals: np.ndarray  # (N,3)
    tree: cKDTree


def local_map(scans: list[np.ndarray], poses: list[np.ndarray], ref_pose: np.ndarray, voxel: float = 0.1,
              max_range: float = 50.0, view_dir: np.ndarray | None = None) -> LocalMap:
    """Merge scans (each in its own LiDAR frame, world poses ``poses``) into ``ref_pose``'s frame.

    ``view_dir`` (the camera's optical axis in the LiDAR frame) keeps only the half space
    in front of the camera, where its points can lie.
    """
    inv_ref = invert(ref_pose)
    parts = []
    for pts, pose in zip(scans, poses):
        p = np.asarray(pts, dtype=np.float64)[:, :3]
        rel = inv_ref @ pose
        p = p @ rel[:3, :3].T + rel[:3, 3]
        r = np.linalg.norm(p, axis=1)
        keep = (r > 1.0) & (r < max_range)
        if view_dir is not None:
            keep &= p @ view_dir > -2.0
        parts.append(p[keep])
    merged = voxel_downsample(np.concatenate(parts), voxel)
    normals, flat = estimate_normals(merged)
    pts, nrm = merged[flat], normals[flat]
    return LocalMap(pts, nrm, cKDTree(pts))


def camera_points(sfm, frame: int, max_error_px: float = 2.0) -> np.ndarray:
    """The SfM points observed in ``frame``, in that camera's coordinates (SfM units)."""
    idx, _ = sfm.observations[frame]
    if sfm.point_errors is not None and len(idx):
        idx = idx[sfm.point_errors[idx] < max_error_px]
    pose = sfm.poses[frame]  # camera-to-world
    pw = sfm.points[idx]
    pc = (pw - pose[:3, 3]) @ pose[:3, :3]
    return pc[pc[:, 2] > 0]


def _transform(p: np.ndarray, r0: np.ndarray, s0: float, pts_cam: np.ndarray) -> np.ndarray:
    """Camera points (SfM units) -> LiDAR frame for parameters p = [rotvec, t_x, log scale]."""
    r = rotvec_to_matrix(p[:3]) @ r0
    s = s0 * np.exp(p[6])
    return (s * pts_cam - p[3:6]) @ r  # R^T (s x - t), row vectors


def _solve(frames: list[tuple[np.ndarray, LocalMap]], r0: np.ndarray, t0: np.ndarray, s0: float,
           f_scale: float = 0.05) -> tuple[np.ndarray, dict]:
    """ICP: re-associate, then one robust least-squares solve on the fixed associations."""
    p = np.concatenate([np.zeros(3), t0, [0.0]])
    stats: dict = {}
    for gate in ICP_DISTANCES:
        pc_all, q_all, n_all = [], [], []
        n_total = 0
        for pc, lm in frames:
            y = _transform(p, r0, s0, pc)
            d, j = lm.tree.query(y, distance_upper_bound=gate)
            ok = np.isfinite(d)
            n_total += len(pc)
            pc_all.append(pc[ok])
            q_all.append(lm.points[j[ok]])
            n_all.append(lm.normals[j[ok]])
        pc_c, q_c, n_c = np.concatenate(pc_all), np.concatenate(q_all), np.concatenate(n_all)
        if len(pc_c) < MIN_POINTS:
            stats.update(n_points=int(len(pc_c)), n_total=n_total, failed=True)
            return p, stats

        def fun(x, pc_c=pc_c, q_c=q_c, n_c=n_c):
            return np.einsum("ij,ij->i", _transform(x, r0, s0, pc_c) - q_c, n_c)

        # Bounded: shrinking the model towards one point on a plane zeroes every residual, so the
        # scale may move only by 20 % from the motion's, the rotation 6 deg, the translation 1 m
        # (and stays within MAX_LEVER_ARM_M of the LiDAR, unless it starts beyond).
        t_lo = np.minimum(np.maximum(t0 - 1.0, -MAX_LEVER_ARM_M), t0)
        t_hi = np.maximum(np.minimum(t0 + 1.0, MAX_LEVER_ARM_M), t0)
        lo = np.concatenate([np.full(3, -0.1), t_lo, [-0.2]])
        hi = np.concatenate([np.full(3, 0.1), t_hi, [0.2]])
        sol = least_squares(fun, np.clip(p, lo + 1e-9, hi - 1e-9), loss="cauchy", f_scale=f_scale,
                            x_scale=[0.01] * 3 + [0.05] * 3 + [0.01], max_nfev=50, bounds=(lo, hi))
        p = sol.x
        res = fun(p)
        stats.update(n_points=int(len(pc_c)), n_total=n_total, gate_m=gate,
                     median_residual_m=float(np.median(np.abs(res))),
                     inlier_fraction=float(np.mean(np.abs(res) < 3 * f_scale) * len(pc_c) / max(n_total, 1)))
    stats["failed"] = False
    return p, stats


def _pose_from(p: np.ndarray, r0: np.ndarray, s0: float) -> tuple[np.ndarray, float]:
    return make_pose(rotvec_to_matrix(p[:3]) @ r0, p[3:6]), float(s0 * np.exp(p[6]))


def build_local_maps(frames: list[int], lidar_poses: np.ndarray, load_scan, neighbours: int = 2,
                     view_dir: np.ndarray | None = None, progress=None) -> dict[int, LocalMap]:
    """A local map (frame k and ``neighbours`` scans either side, merged by the odometry) per frame."""
    n = len(lidar_poses)
    cache: dict[int, np.ndarray] = {}

    def scan(k: int) -> np.ndarray:
        if k not in cache:
            cache[k] = load_scan(k)
        return cache[k]

    maps = {}
    for k in frames:
        ks = [j for j in range(k - neighbours, k + neighbours + 1) if 0 <= j < n]
        maps[k] = local_map([scan(j) for j in ks], [lidar_poses[j] for j in ks], lidar_poses[k], view_dir=view_dir)
        for j in [j for j in cache if j < k - neighbours]:
            del cache[j]
        if progress:
            progress()
    return maps


def _share(stats: dict) -> float:
    """The share of all SfM points that ended on a surface (0 for a failed solve)."""
    return 0.0 if stats.get("failed") else stats["inlier_fraction"]


def translation_starts(t0: np.ndarray, free_axes: np.ndarray) -> list[np.ndarray]:
    """Starts t0 + a u for each unit axis u of ``free_axes`` (K,3) and a in START_OFFSETS_M, within
    MAX_LEVER_ARM_M of the LiDAR in every axis."""
    starts = [t0 + a * np.asarray(u, dtype=np.float64) for u in free_axes for a in START_OFFSETS_M]
    return [t for t in starts if np.abs(t).max() <= MAX_LEVER_ARM_M]


def align_structure(sfm, maps: dict[int, LocalMap], T_start: np.ndarray, scale_start: float,  # noqa: N803
                    max_depth_m: float = 40.0, lateral_scales: tuple[float, ...] = (),
                    free_axes: np.ndarray | None = None) -> tuple[np.ndarray, float, dict]:
    """Rotation, translation and scale registering every frame's SfM points to its local map.

    Returns (T_cam_lidar, metres per SfM unit, statistics); ``stats["failed"]`` when too few
    points lie near the surfaces. The SfM model carries the error of its intrinsics (a focal
    length 1 % off stretches depth against width by 1 %), which the bundle adjustment
    (:func:`lidar_bundle_adjust`) removes. ``lateral_scales``: the focal-length scan (see
    FOCAL_SCAN); ``stats["lateral_scale"]`` is the m chosen (1.0 without a scan).
    ``free_axes`` (K,3): translation directions (camera frame, unit) the motion left free; the
    registration is started again along each (:func:`translation_starts`, at the chosen m) and
    the start with the most points on a surface wins by START_MIN_GAIN (``stats["starts"]``).
    """
    frames = []
    for k in sorted(sfm.poses):
        if k not in maps:
            continue
        pc = camera_points(sfm, k)
        pc = pc[pc[:, 2] * scale_start < max_depth_m]
        if len(pc) >= 20:
            frames.append((pc, maps[k]))
    r0 = np.asarray(T_start, dtype=np.float64)[:3, :3]
    t0 = np.asarray(T_start, dtype=np.float64)[:3, 3]
    if len(frames) < 2:
        return (np.asarray(T_start, dtype=np.float64), scale_start,
                {"failed": True, "n_points": 0, "n_total": 0, "lateral_scale": 1.0})
    p, stats = _solve(frames, r0, t0, scale_start)
    m_best, info = 1.0, {}
    if lateral_scales:
        share = {}
        for m in lateral_scales:
            fr = [(pc * np.array([m, m, 1.0]), lm) for pc, lm in frames]
            p_m, st_m = _solve(fr, r0, t0, scale_start)
            share[m] = (_share(st_m), p_m, st_m)
        m_top = max(share, key=lambda m: share[m][0])
        base = _share(stats)
        # Best at an end of the scan is no located maximum (a simulated roof rig: still rising
        # at 0.7 where the truth was 0.78).
        inside = m_top not in (min(share), max(share))
        if inside and share[m_top][0] > (1.0 + FOCAL_SCAN_MIN_GAIN) * base:
            m_best, (_, p, stats) = m_top, share[m_top]
        info["focal_scan"] = {"lateral_scales": list(share), "on_surface": [v[0] for v in share.values()],
                              "at_1": base, "chosen": m_best}
    if free_axes is not None and len(free_axes):
        fr = [(pc * np.array([m_best, m_best, 1.0]), lm) for pc, lm in frames]
        tried = [(t, *_solve(fr, r0, t, scale_start)) for t in translation_starts(t0, free_axes)]
        first = _share(stats)
        shares = [_share(st) for _, _, st in tried]
        top = int(np.argmax(shares)) if shares else -1
        won = top >= 0 and shares[top] > (1.0 + START_MIN_GAIN) * first
        info["starts"] = {"starts_m": [t.tolist() for t, _, _ in tried], "on_surface": shares, "first": first,
                          "chosen": top if won else None}
        if won:
            _, p, stats = tried[top]
    stats = {**stats, **info}
    T, s = _pose_from(p, r0, scale_start)  # noqa: N806
    stats["lateral_scale"] = m_best
    stats["rotation_change_deg"] = float(np.rad2deg(np.linalg.norm(matrix_to_rotvec(r0.T @ T[:3, :3]))))
    stats["translation_change_m"] = float(np.linalg.norm(T[:3, 3] - t0))
    stats["scale_change"] = s / scale_start - 1.0
    return T, s, stats
