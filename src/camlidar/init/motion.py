"""The LiDAR's motion over a drive, and every scan brought to its image's exposure time.

A spinning LiDAR's scan is not a snapshot (:mod:`camlidar.geometry.sweep`): at 11 m/s the
points in front of the camera were measured up to ±14 cm apart, and a camera triggered
10 ms after the scan's timestamp (KITTI drive 0009) sees the world from 11 cm further on.
:func:`compensate` runs the LiDAR odometry (KISS-ICP) twice: on the scans as recorded,
then on the scans deskewed to their own timestamps with the first pass's trajectory
(interpolated linearly between neighbouring scans' poses); each point is then moved along the
second pass's trajectory from the instant it was measured to the image's. The first pass is
biased little, because consecutive scans at a steady speed are distorted alike (KITTI drive
0009: steps of 1.09-1.16 m against 1.1 m). Everything after (SfM's LiDAR checks, the hand-eye, the surface
adjustment, the refinement) sees scans and images of the same instant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from camlidar.data.drive import Compensation, Drive
from camlidar.geometry.sweep import relative_motion
from camlidar.init.odometry import lidar_odometry, scan_times


@dataclass
class MotionResult:
    """``drive``: the scans to use (compensated or as recorded); ``poses``: the LiDAR's world
    poses (N,4,4) at those scans' times (the image times once compensated; None when no
    odometry was run)."""

    drive: Drive
    poses: np.ndarray | None
    report: dict = field(default_factory=dict)


def compensate(drive: Drive, *, enabled: bool = True, max_range: float = 100.0,
               on_frame: Callable[[int], None] | None = None) -> MotionResult:
    """The LiDAR odometry of ``drive`` and, when ``enabled`` and the points' times are known,
    the drive with every scan in the LiDAR frame at its image's time."""
    source = drive[0].point_times_from
    active = enabled and source != "none"
    times = scan_times(drive)
    raw = lidar_odometry(drive, max_range=max_range, on_frame=on_frame)
    report: dict = {"motion_compensation": active, "point_times": source,
                    "path_length_m": float(np.sum(np.linalg.norm(np.diff(raw[:, :3, 3], axis=0), axis=1)))}
    if not enabled:
        report["reason"] = "turned off (--no-motion-compensation)"
    elif source == "none":
        report["reason"] = "the scans carry no per-point times and no sweep model: taken as compensated"
    if not active:
        return MotionResult(drive, raw, report)
    first = raw
    at_scans = Drive(drive.name, drive.root, [replace(f, compensation=Compensation(times, first, k, float(times[k])))
                                              for k, f in enumerate(drive)], drive.layout)
    raw = lidar_odometry(at_scans, max_range=max_range, on_frame=on_frame)
    report["second_pass_change_m"] = _span(list(np.linalg.norm(
        np.diff(raw[:, :3, 3], axis=0), axis=1) - np.linalg.norm(np.diff(first[:, :3, 3], axis=0), axis=1)))
    frames, poses, sweep_motion = [], np.empty_like(raw), []
    for k, f in enumerate(drive):
        t_ref = f.image_time if f.image_time is not None and f.scan_time is not None else float(times[k])
        frames.append(replace(f, scan_time=t_ref, compensation=Compensation(times, raw, k, t_ref)))
        rot, trans = relative_motion(times, raw, k, np.array([t_ref - times[k]]))
        poses[k] = raw[k]
        poses[k][:3, :3] = raw[k][:3, :3] @ rot[0]
        poses[k][:3, 3] = raw[k][:3, :3] @ trans[0] + raw[k][:3, 3]
        period = f.sweep.period_s if f.sweep is not None else 0.1
        sweep_motion.append(float(np.linalg.norm(relative_motion(times, raw, k, np.array([period]))[1][0])))
    report["image_minus_scan_time_s"] = _span([f.image_time - f.scan_time for f in drive
                                               if f.image_time is not None and f.scan_time is not None])
    report["motion_per_sweep_m"] = _span(sweep_motion)
    return MotionResult(Drive(drive.name, drive.root, frames, drive.layout), poses, report)


def _span(values: list[float]) -> dict | None:
    if not values:
        return None
    v = np.asarray(values, dtype=np.float64)
    return {"min": float(v.min()), "median": float(np.median(v)), "max": float(v.max())}
