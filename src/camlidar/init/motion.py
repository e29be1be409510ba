"""The LiDAR's motion over a drive, and every scan brought to its image's exposure time.

A spinning LiDAR's scan is not a snapshot (:mod:`camlidar.geometry.sweep`): at 11 m/s the
points in front of the camera were measured up to ±14 cm apart, and a camera triggered
10 ms after the scan's timestamp (KITTI drive 0009) sees the world from 11 cm further on.
:func:`compensate` runs the LiDAR odometry (KISS-ICP) on the scans as recorded, then again
on the scans deskewed to their own timestamps with the previous pass's trajectory
(a cubic spline through the scans' poses: see :func:`camlidar.geometry.sweep.relative_motion`;
and ``MAX_PASSES``); each point is
then moved along the last pass's trajectory from the instant it was measured to the image's. The first pass is
biased little, because consecutive scans at a steady speed are distorted alike (KITTI drive
0009: steps of 1.09-1.16 m against 1.1 m). Everything after (SfM's LiDAR checks, the hand-eye, the surface
adjustment, the refinement) sees scans and images of the same instant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from camlidar.data.drive import Compensation, Drive
from camlidar.geometry.sweep import poses_at, relative_motion
from camlidar.geometry.transforms import invert
from camlidar.init.odometry import lidar_odometry, scan_times

# Odometry passes at most. Every pass after the first starts KISS-ICP at the previous pass's
# typical step (its first steps from a standstill guess fall short at speed: see
# odometry.lidar_odometry) and registers the scans deskewed with the previous pass's motion,
# until no step changes by more than PASS_TOLERANCE_M; without per-point times, two passes.
MAX_PASSES = 3
PASS_TOLERANCE_M = 0.05


# A scan interval's travel above which scans without times are worth a warning: 0.3 m is 3 m/s,
# ±4 cm across a 90° camera view (KITTI drive 0009, 1.1 m: ±14 cm).
FAST_M_PER_SWEEP = 0.3


@dataclass
class MotionResult:
    """``drive``: the scans to use (compensated or as recorded); ``poses``: the LiDAR's world
    poses (N,4,4) at those scans' times (the image times once compensated; None when no
    odometry was run)."""

    drive: Drive
    poses: np.ndarray | None
    report: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    source: Drive | None = None  # the drive as recorded, when ``drive`` is compensated
    odometry: np.ndarray | None = None  # the last pass's LiDAR poses at the scans' own times (N,4,4)

    def redeskewed(self, poses: np.ndarray) -> MotionResult:
        """The recorded scans deskewed again, along better ``poses`` (N,4,4) at ``drive``'s
        scan times (the image times): the refined ones of :func:`camlidar.init.odometry.refine_poses`.

        The first deskew follows KISS-ICP, whose steps are off by 1-3 cm; LiDAR poses refined
        on scans deskewed along the refined poses are as good as a deskew along the true ones
        (simulated turns at 12 m/s, over 3 frames: 0.67 cm / 0.021 deg -> 0.33 cm / 0.016 deg;
        with the true poses 0.29 cm / 0.012 deg; instant scans 0.12 cm / 0.002 deg).
        """
        if self.source is None:
            return self
        t_ref = np.array([f.scan_time for f in self.drive], dtype=np.float64)
        times = scan_times(self.source)
        at_scans = poses_at(t_ref, np.asarray(poses, dtype=np.float64), times)
        frames = [replace(f, scan_time=float(t_ref[k]), compensation=Compensation(times, at_scans, k, float(t_ref[k])))
                  for k, f in enumerate(self.source)]
        src = self.source
        return MotionResult(Drive(src.name, src.root, frames, src.layout), np.asarray(poses, dtype=np.float64).copy(),
                            {**self.report, "redeskewed": True}, list(self.warnings), src)


def compensate(drive: Drive, *, enabled: bool = True, max_range: float = 100.0,
               on_frame: Callable[[int], None] | None = None, odometry: np.ndarray | None = None,
               on_first_pass: Callable[[np.ndarray], None] | None = None) -> MotionResult:
    """The LiDAR odometry of ``drive`` and, when ``enabled`` and the points' times are known,
    the drive with every scan in the LiDAR frame at its image's time. ``odometry``: the poses
    of an earlier run on the same scans (:attr:`MotionResult.odometry`; another camera of the
    same rig), used instead of running the odometry again. ``on_first_pass(poses)``: called
    with the first pass's poses when more passes follow (each pass is one thread: the caller
    may start work on the other core that a near-final odometry lets it guess)."""
    source = drive[0].point_times_from
    active = enabled and source != "none"
    times = scan_times(drive)
    report: dict = {"motion_compensation": active, "point_times": source}
    if not enabled:
        report["reason"] = "turned off (--no-motion-compensation)"
    elif source == "none":
        report["reason"] = "the scans carry no per-point times and no sweep model: taken as compensated"
    changes: list[float] = []
    if odometry is not None:
        raw = np.asarray(odometry, dtype=np.float64)
        report["shared_odometry"] = True
    else:
        raw = lidar_odometry(drive, max_range=max_range, on_frame=on_frame)
        if on_first_pass is not None:
            on_first_pass(raw)
    for _ in range(0 if odometry is not None else MAX_PASSES - 1 if active else 1):
        scans = drive if not active else Drive(drive.name, drive.root, [
            replace(f, compensation=Compensation(times, raw, k, float(times[k]))) for k, f in enumerate(drive)],
            drive.layout)
        before = raw
        raw = lidar_odometry(scans, max_range=max_range, on_frame=on_frame, initial_motion=typical_step(before))
        changes.append(float(np.abs(_steps(raw) - _steps(before)).max()) if len(raw) > 1 else 0.0)
        if changes[-1] < PASS_TOLERANCE_M:
            break
    report["passes"] = 1 + len(changes)
    report["step_change_per_pass_m"] = changes
    report["path_length_m"] = _path_length(raw)
    if not active:
        warnings = []
        per_sweep = float(np.median(_steps(raw))) if len(raw) > 1 else 0.0
        if source == "none" and per_sweep > FAST_M_PER_SWEEP:
            warnings.append(f"the scans carry no per-point times, so they are used as recorded, but the LiDAR moved "
                            f"{per_sweep:.2f} m per scan: if they are not motion-compensated, declare their times "
                            "(a time column or a sweep in lidar.yaml; README: Drive formats)")
        return MotionResult(drive, raw, report, warnings, odometry=raw)
    t_refs = [f.image_time if f.image_time is not None and f.scan_time is not None else float(times[k])
              for k, f in enumerate(drive)]
    poses = poses_at(times, raw, np.asarray(t_refs, dtype=np.float64))
    frames, sweep_motion = [], []
    for k, (f, t_ref) in enumerate(zip(drive, t_refs)):
        frames.append(replace(f, scan_time=t_ref, compensation=Compensation(times, raw, k, t_ref)))
        period = f.sweep.period_s if f.sweep is not None else 0.1
        sweep_motion.append(float(np.linalg.norm(relative_motion(times, raw, k, np.array([period]))[1][0])))
    report["image_minus_scan_time_s"] = _span([f.image_time - f.scan_time for f in drive
                                               if f.image_time is not None and f.scan_time is not None])
    report["motion_per_sweep_m"] = _span(sweep_motion)
    return MotionResult(Drive(drive.name, drive.root, frames, drive.layout), poses, report, source=drive, odometry=raw)


def compensated(drive: Drive, enabled: bool = True, max_range: float = 100.0) -> Drive:
    """``drive`` with its scans at their images' times where the points' times are known (the
    drive itself otherwise, without running the odometry): for the jobs that only read frames
    (evaluation, training caches), so that they see what ``calibrate`` sees."""
    if not enabled or drive[0].point_times_from == "none":
        return drive
    return compensate(drive, max_range=max_range).drive


def typical_step(poses: np.ndarray) -> np.ndarray | None:
    """The relative pose of the median-length step of a drive (None for a single scan)."""
    if len(poses) < 2:
        return None
    k = int(np.argsort(_steps(poses))[(len(poses) - 1) // 2])
    return invert(poses[k]) @ poses[k + 1]


def _steps(poses: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)


def _path_length(poses: np.ndarray) -> float:
    return float(np.sum(_steps(poses)))


def _span(values: list[float]) -> dict | None:
    if not values:
        return None
    v = np.asarray(values, dtype=np.float64)
    return {"min": float(v.min()), "median": float(np.median(v)), "max": float(v.max())}
