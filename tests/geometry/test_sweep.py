"""Sweep timing and deskewing (camlidar.geometry.sweep) against poses interpolated directly."""

import numpy as np
import pytest

from camlidar.geometry.sweep import SWEEPS, SweepModel, deskew, poses_at
from camlidar.geometry.transforms import interpolate_poses, invert, make_pose, rotvec_to_matrix


def _drive(n: int = 4, speed: float = 11.0, yaw_rate: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    times = 100.0 + np.arange(n) * 0.1
    poses = np.array([make_pose(rotvec_to_matrix([0.0, 0.0, yaw_rate * 0.1 * i]), [speed * 0.1 * i, 0.02 * i, 0.0])
                      for i in range(n)])
    return times, poses


def test_fraction_follows_a_clockwise_sweep_from_behind():
    m = SWEEPS["hdl64"]
    pts = np.array([[-1.0, 1e-6, 0], [0, 1, 0], [1, 0, 0], [0, -1, 0], [-1, -1e-6, 0]])
    np.testing.assert_allclose(m.fraction(pts), [0.0, 0.25, 0.5, 0.75, 1.0], atol=1e-5)
    # Counter-clockwise: the left side comes last.
    np.testing.assert_allclose(SweepModel(spin=1).fraction(pts[1:4]), [0.75, 0.5, 0.25], atol=1e-6)


def test_point_times_use_the_measured_sweep_and_stamp():
    m = SWEEPS["hdl64"]
    pts = np.array([[-1.0, 1e-6, 0], [1, 0, 0], [0, -1, 0]], np.float32)
    start, end, stamp = 1.3e9, 1.3e9 + 0.104, 1.3e9 + 0.05
    np.testing.assert_allclose(m.point_times(pts, start, end, stamp), [-0.05, 0.002, 0.028], atol=1e-6)
    np.testing.assert_allclose(m.point_times(pts), [-0.05, 0.0, 0.025], atol=1e-6)


@pytest.mark.parametrize("k", [0, 1, 3])
def test_deskew_matches_direct_interpolation(k):
    times, poses = _drive()
    rng = np.random.default_rng(k)
    x = rng.normal(size=(50, 3)) * 10
    dt = rng.uniform(-0.05, 0.05, 50)
    t_ref = times[k] + 0.013
    got = deskew(x, dt, times, poses, k, t_ref)
    # Ground truth: each point to the world at its own time, back at t_ref (exact poses: the
    # drive is linear in time, so extrapolation past the ends is exact too).
    def pose(t):
        return make_pose(rotvec_to_matrix([0.0, 0.0, 0.3 * (t - 100.0)]), [11.0 * (t - 100.0), 0.2 * (t - 100.0), 0.0])
    want = np.array([(invert(pose(t_ref)) @ pose(times[k] + d) @ np.r_[p, 1.0])[:3] for p, d in zip(x, dt)])
    np.testing.assert_allclose(got, want, atol=1e-6)
    # Sign and reference: without deskewing the points are off by up to the motion of 63 ms.
    assert np.abs(x - want).max() > 0.3


def test_poses_at_extrapolates_where_interpolate_poses_clamps():
    times, poses = _drive()
    q = np.array([times[1] + 0.04, times[-1] + 0.0105])
    got = poses_at(times, poses, q)
    np.testing.assert_allclose(got[0], interpolate_poses(times, poses, q[:1])[0], atol=1e-4)
    assert got[1][0, 3] == pytest.approx(11.0 * (q[1] - 100.0), abs=1e-6)


def test_deskew_follows_a_turn_at_speed_to_a_tenth_of_a_millimetre():
    # 12 m/s in a 12 m turn (1 rad/s), scans at 10 Hz, points up to 20 m away: the spline
    # through the poses is within 3e-5 m of the arc; a parabola through the three nearest
    # poses (the deskew before session 16) was 7.5e-4 m off, a line cuts the corner by more.
    def pose(t):
        a = 1.0 * t
        return make_pose(rotvec_to_matrix([0.0, 0.0, a]), [12.0 * np.sin(a), 12.0 * (1 - np.cos(a)), 0.0])

    times = np.arange(0.0, 2.01, 0.1) + 100.0
    poses = np.array([pose(t - 100.0) for t in times])
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(-20, 20, 200), rng.uniform(-20, 20, 200), rng.uniform(-2, 2, 200)])
    dt = rng.uniform(-0.05, 0.05, 200)
    for k in (0, 1, 10, 19, 20):
        got = deskew(x, dt, times, poses, k, times[k])
        want = np.array([(invert(pose(times[k] - 100.0)) @ pose(times[k] - 100.0 + d) @ np.r_[p, 1.0])[:3]
                         for p, d in zip(x, dt)])
        # Past the first and last pose the end's velocity and rate continue: half the turn's
        # 12 m/s^2 times (50 ms)^2 off, 1.5 cm.
        tol = 1e-4 if 0 < k < len(times) - 1 else 0.02
        assert np.abs(got - want).max() < tol, (k, np.abs(got - want).max())
