"""A spinning LiDAR's sweep: when each point was measured, and motion compensation (deskewing).

A spinning LiDAR does not take a snapshot: it turns once per sweep (0.1 s at 10 Hz) while the
car moves, and its driver writes every point in the sensor's frame *at the instant it was
measured*. At 11 m/s (KITTI drive 0009) the car moves 1.1 m per sweep; the points inside a
90° camera view span ~25 ms, ±14 cm of motion. Bringing a scan to one instant (its image's
exposure) needs each point's time and the sensor's motion over the sweep:

    X_ref = T(t_ref)^-1 · T(t_i) · X_i

with ``T(t)`` the LiDAR's world pose, here a cubic spline through the poses of the scans (see
:func:`relative_motion`) and extrapolated at the ends of a drive.

Times are seconds relative to the scan's own timestamp. A :class:`SweepModel` gives them from
the azimuth when the data has no per-point times (KITTI raw's velodyne scans: the sweep's
start and end timestamps and the spin direction are known, the points' times are not).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from camlidar.geometry.transforms import invert, matrix_to_rotvec


@dataclass(frozen=True)
class SweepModel:
    """How a spinning LiDAR turns through one sweep.

    ``spin = -1``: clockwise seen from above (azimuth ``atan2(y, x)`` decreasing with time), as
    Velodyne and Ouster sensors turn. ``start_azimuth_deg``: where a sweep begins (KITTI's
    HDL-64: 180°, behind the car, so that the sensor faces forward, where the camera looks
    and is triggered, half-way through the sweep). ``stamp_fraction``: where in the sweep the
    scan's timestamp falls (0.5 for KITTI's "camera-facing" time; 0 for drivers that stamp the
    sweep's start).
    """

    period_s: float = 0.1
    spin: int = -1
    start_azimuth_deg: float = 180.0
    stamp_fraction: float = 0.5

    def fraction(self, points: np.ndarray) -> np.ndarray:
        """Where in the sweep (0 at its start, 1 at its end) each point (N,>=2) was measured."""
        pts = np.asarray(points, dtype=np.float64)  # float32 times an epoch in seconds loses the sweep
        az = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
        turned = (self.spin * (az - self.start_azimuth_deg)) % 360.0
        return turned / 360.0

    def point_times(self, points: np.ndarray, start: float | None = None, end: float | None = None,
                    stamp: float | None = None) -> np.ndarray:
        """Per-point times relative to the scan's timestamp, seconds.

        ``start``/``end``/``stamp`` (absolute seconds, optional): the sweep's measured start
        and end and the scan's timestamp (KITTI's timestamps_start/_end/timestamps.txt); the
        nominal period and ``stamp_fraction`` stand in for what is missing.
        """
        f = self.fraction(points)
        if start is not None and end is not None and end > start:
            t_abs = start + f * (end - start)
            ref = stamp if stamp is not None else start + self.stamp_fraction * (end - start)
            return (t_abs - ref).astype(np.float64)
        return ((f - self.stamp_fraction) * self.period_s).astype(np.float64)


# The sensors camlidar knows; a preset names one (KITTI raw uses "hdl64").
SWEEPS = {
    "hdl64": SweepModel(0.1, -1, 180.0, 0.5),
    "vlp32": SweepModel(0.1, -1, 180.0, 0.5),
    "os128": SweepModel(0.1, -1, 180.0, 0.5),
}


def _rodrigues(rv: np.ndarray) -> np.ndarray:
    """Rotation matrices (N,3,3) of rotation vectors (N,3)."""
    theta = np.linalg.norm(rv, axis=1)
    small = theta < 1e-12
    k = rv / np.where(small, 1.0, theta)[:, None]
    c, s = np.cos(theta), np.sin(theta)
    kx, ky, kz = k[:, 0], k[:, 1], k[:, 2]
    out = np.empty((len(rv), 3, 3))
    oc = 1.0 - c
    out[:, 0, 0] = c + kx * kx * oc
    out[:, 0, 1] = kx * ky * oc - kz * s
    out[:, 0, 2] = kx * kz * oc + ky * s
    out[:, 1, 0] = ky * kx * oc + kz * s
    out[:, 1, 1] = c + ky * ky * oc
    out[:, 1, 2] = ky * kz * oc - kx * s
    out[:, 2, 0] = kz * kx * oc - ky * s
    out[:, 2, 1] = kz * ky * oc + kx * s
    out[:, 2, 2] = c + kz * kz * oc
    out[small] = np.eye(3)
    return out


# Samples of the trajectory per sweep: each point's motion is interpolated linearly between
# them (0.4 ms apart over a 0.1 s sweep: under 1e-6 m off the spline at 12 m/s in a 12 m turn).
SPLINE_SAMPLES = 257


class PoseSpline:
    """A C2 trajectory through poses (M>=2,4,4) at ``times``: a cubic spline of the positions and
    scipy's RotationSpline of the rotations, continued past the first and last time with their
    velocity and angular rate. The simulator's continuous trajectory and the deskew share it."""

    def __init__(self, times: np.ndarray, poses: np.ndarray):
        self.times = np.asarray(times, dtype=np.float64)
        poses = np.asarray(poses, dtype=np.float64)
        self.pos = CubicSpline(self.times, poses[:, :3, 3])
        self.rot = RotationSpline(self.times, Rotation.from_matrix(poses[:, :3, :3]))

    def rotation_position(self, t: np.ndarray) -> tuple[Rotation, np.ndarray]:
        """Rotations and positions (K,3) at times ``t`` (K,)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        inside = np.clip(t, self.times[0], self.times[-1])
        beyond = t - inside  # 0 inside the span, signed distance past its end outside
        p = self.pos(inside) + beyond[:, None] * self.pos(inside, 1)
        # RotationSpline's angular rate is in the body frame: R(t + h) = R(t) exp(h w).
        return self.rot(inside) * Rotation.from_rotvec(beyond[:, None] * self.rot(inside, 1)), p

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Poses (K,4,4) at times ``t`` (K,)."""
        r, p = self.rotation_position(t)
        out = np.tile(np.eye(4), (len(p), 1, 1))
        out[:, :3, :3], out[:, :3, 3] = r.as_matrix(), p
        return out


def relative_motion(times: np.ndarray, poses: np.ndarray, k: int, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``T_k^-1 · T(times[k] + dt)`` for offsets ``dt`` (N,): rotations (N,3,3) and translations (N,3).

    With three scans or more, ``T(t)`` is a C2 cubic spline through all the poses (positions,
    and scipy's RotationSpline for the rotations), continued past the first and last with
    their velocity and angular rate. A car's motion is smooth, and a straight line between
    scans cuts the corner of a turn (simulated turns at 12 m/s: poses deskewed linearly between
    the true ones refined to 0.56 cm over 3 frames, against 0.12 cm for instant scans); a
    parabola through the three nearest poses, which it replaced, still left `calibrate` 1.40
    cm / 0.091 deg / 1.52 px off on a simulated turning drive with the true poses, where the
    spline gave 0.88 / 0.036 / 0.52 and instant scans 0.99 / 0.027 / 0.53
    (benchmarks/results_sweep_sim.md, session 16). With two scans, linear, extrapolated.
    """
    dt = np.asarray(dt, dtype=np.float64).ravel()
    n = len(poses)
    rot = np.empty((len(dt), 3, 3))
    trans = np.empty((len(dt), 3))
    if n < 2 or len(dt) == 0:
        rot[:] = np.eye(3)
        trans[:] = 0.0
        return rot, trans
    times = np.asarray(times, dtype=np.float64)
    back = invert(poses[k])
    if n == 2:
        j = 1 - k
        rel = back @ poses[j]
        f = dt / float(times[j] - times[k])
        rot[:] = _rodrigues(f[:, None] * matrix_to_rotvec(rel[:3, :3])[None, :])
        trans[:] = f[:, None] * rel[:3, 3][None, :]
        return rot, trans
    lo, hi = float(dt.min()), float(dt.max())
    grid = np.linspace(lo, hi, SPLINE_SAMPLES) if hi > lo else np.array([lo])
    r, p = PoseSpline(times, poses).rotation_position(times[k] + grid)
    rv = (Rotation.from_matrix(back[:3, :3]) * r).as_rotvec()  # in scan k's frame, small over a sweep
    tr = (p - poses[k][:3, 3]) @ back[:3, :3].T
    if len(grid) == 1:
        rv_i, tr_i = np.repeat(rv, len(dt), axis=0), np.repeat(tr, len(dt), axis=0)
    else:
        rv_i = np.stack([np.interp(dt, grid, rv[:, c]) for c in range(3)], axis=1)
        tr_i = np.stack([np.interp(dt, grid, tr[:, c]) for c in range(3)], axis=1)
    rot[:] = _rodrigues(rv_i)
    trans[:] = tr_i
    return rot, trans


def poses_at(times: np.ndarray, poses: np.ndarray, query: np.ndarray) -> np.ndarray:
    """World poses (K,4,4) at ``query`` times, on the spline through the scans' poses and
    extrapolated beyond the first and last (see :func:`relative_motion`)."""
    query = np.asarray(query, dtype=np.float64)
    if len(poses) >= 3:
        return PoseSpline(times, poses)(query)
    times = np.asarray(times, dtype=np.float64)
    out = np.empty((len(query), 4, 4))
    for i, tq in enumerate(query):
        k = int(np.argmin(np.abs(times - tq)))
        rot, trans = relative_motion(times, poses, k, np.array([tq - times[k]]))
        rel = np.eye(4)
        rel[:3, :3], rel[:3, 3] = rot[0], trans[0]
        out[i] = poses[k] @ rel
    return out


def deskew(points: np.ndarray, dt: np.ndarray, times: np.ndarray, poses: np.ndarray, k: int,
           t_ref: float) -> np.ndarray:
    """Scan k's points (N,3), each measured at ``times[k] + dt``, in the LiDAR frame at ``t_ref``.

    ``times``/``poses``: the scans' timestamps (M,) and LiDAR world poses (M,4,4) (odometry);
    ``t_ref``: absolute time of the target frame (the image's exposure).
    """
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    rot, trans = relative_motion(times, poses, k, dt)
    at_k = np.einsum("nij,nj->ni", rot, pts) + trans  # in the LiDAR frame at times[k]
    r_ref, t_ref_k = relative_motion(times, poses, k, np.array([t_ref - times[k]]))
    # X_ref = (T_k^-1 T_ref)^-1 · X_k
    return (at_k - t_ref_k[0]) @ r_ref[0]
