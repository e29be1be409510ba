"""Trajectories: each kind's speed and turning, the car following its lane, body motion, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from camlidar.errors import CamlidarError
from camlidar.sim.trajectory import DT, KINDS, POST_ROAD, PRE_ROAD, RoadPath, Trajectory, make_trajectory

SEEDS = range(5)
N = 200  # 20 s: 80-200 m of road, several turns or S-bends


def _drive(kind: str, seed: int, n: int = N) -> Trajectory:
    return make_trajectory(kind, n, np.random.default_rng(seed))


def _yaw(poses: np.ndarray) -> np.ndarray:
    return np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))


def _roll(poses: np.ndarray) -> np.ndarray:
    return np.arctan2(poses[:, 2, 1], poses[:, 2, 2])


def _pitch(poses: np.ndarray) -> np.ndarray:
    return -np.arcsin(poses[:, 2, 0])


def _speed(traj: Trajectory) -> np.ndarray:
    return np.gradient(traj.ego_s, DT)


def _road_heading(traj: Trajectory) -> np.ndarray:
    _, tan, _ = traj.road.at(traj.ego_s)
    return np.unwrap(np.arctan2(tan[:, 1], tan[:, 0]))


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of y = a x + b."""
    return float(np.linalg.lstsq(np.stack([x, np.ones_like(x)], 1), y, rcond=None)[0][0])


@pytest.mark.parametrize("kind", KINDS)
def test_frames_at_10_hz_on_a_road_that_covers_the_view(kind):
    traj = _drive(kind, 0)
    assert traj.kind == kind and traj.poses.shape == (N, 4, 4)
    np.testing.assert_allclose(traj.times, np.arange(N) * 0.1)
    r = traj.poses[:, :3, :3]
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    # Road behind the first frame and far enough ahead of the last for the camera.
    assert traj.ego_s[0] == PRE_ROAD
    assert traj.road.length >= traj.ego_s[-1] + POST_ROAD - 0.5
    # Heights are relative to the road under the first frame.
    assert traj.road.height(np.array([traj.ego_s[0]]))[0] == pytest.approx(0.0, abs=1e-12)
    # The vehicle origin is on the road surface, up to a bounce of a few mm.
    z_road = traj.road.height(traj.ego_s) + traj.road.camber(traj.road.locate(traj.poses[:, :2, 3])[1])
    assert np.abs(traj.poses[:, 2, 3] - z_road).max() < 0.04


def test_at_least_one_frame():
    assert _drive("straight", 0, n=0).poses.shape == (1, 4, 4)


@pytest.mark.parametrize(("kind", "lo", "hi"), [("straight", 7.0, 10.0), ("turns", 5.0, 7.0), ("scurve", 6.0, 8.0)])
@pytest.mark.parametrize("seed", SEEDS)
def test_cruising_speed_is_the_kinds(kind, lo, hi, seed):
    """The speed is a base drawn from the kind's range plus ±0.3 m/s of smooth noise."""
    traj = _drive(kind, seed)
    v = _speed(traj)
    assert lo - 0.3 <= np.median(v) <= hi + 0.3
    assert np.ptp(v) < 2.0  # a cruise, not stop-and-go
    # The poses move as fast as the progress along the road (the lane is off centre: a few % on bends).
    step = np.linalg.norm(np.diff(traj.poses[:, :2, 3], axis=0), axis=1) / DT
    assert np.median(step) == pytest.approx(np.median(v), rel=0.05)


@pytest.mark.parametrize("kind", ["straight", "turns", "scurve"])
@pytest.mark.parametrize("seed", SEEDS)
def test_the_car_keeps_to_its_lane_and_points_along_the_road(kind, seed):
    traj = _drive(kind, seed)
    assert -1.75 <= traj.lane_offset <= -1.5  # centre of a right-hand lane 3-3.5 m wide
    _, lat = traj.road.locate(traj.poses[:, :2, 3])
    assert np.abs(lat - traj.lane_offset).max() < 0.5  # a little wander, never out of the lane
    assert np.degrees(np.abs(_yaw(traj.poses) - _road_heading(traj))).max() < 2.0


@pytest.mark.parametrize("seed", SEEDS)
def test_straight_barely_turns(seed):
    traj = _drive("straight", seed)
    assert np.abs(traj.road.curvature).max() < 1e-3  # radius over 1 km
    assert np.degrees(np.ptp(_yaw(traj.poses))) < 5.0
    assert np.degrees(np.ptp(_yaw(_drive("turns", seed).poses))) > 30.0


@pytest.mark.parametrize("seed", SEEDS)
def test_turns_bend_by_their_radius_and_angle_both_ways(seed):
    """Turns of radius 12-22 m and 45-90°, of which the clothoid-like ramps (up to 6 m or a third
    of the turn at each end, at half curvature on average) take off up to a third: 30-90° turned."""
    traj = _drive("turns", seed)
    k, ds = traj.road.curvature, traj.road.s[1] - traj.road.s[0]
    bent = k != 0
    starts = np.flatnonzero(bent & ~np.r_[False, bent[:-1]])
    ends = np.flatnonzero(bent & ~np.r_[bent[1:], False])
    complete = ends < len(k) - 1  # the last turn may run off the end of the road
    assert complete.sum() >= 5
    angles = []
    for a, b in zip(starts[complete], ends[complete]):
        seg = k[a:b + 1]
        assert 12.0 - 1e-9 <= 1.0 / np.abs(seg).max() <= 22.0 + 1e-9
        assert np.all(np.sign(seg) == np.sign(seg[0]))  # one direction per turn
        angles.append(np.degrees(seg.sum() * ds))
    assert np.all((np.abs(angles) >= 30.0) & (np.abs(angles) <= 90.0)), angles
    assert min(angles) < 0 < max(angles)
    # The first turn starts 2-8 m before the first frame: even a short drive is already turning.
    assert PRE_ROAD - 8.0 <= traj.road.s[starts[0]] <= PRE_ROAD - 2.0
    short = _drive("turns", seed, n=3)
    assert abs(short.road.at(short.ego_s)[2][0]) > 0.01
    # The car turns with the road.
    turned = np.degrees(_yaw(traj.poses)[-1] - _yaw(traj.poses)[0])
    road_turned = np.degrees(_road_heading(traj)[-1] - _road_heading(traj)[0])
    assert turned == pytest.approx(road_turned, abs=2.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_scurve_bends_left_and_right(seed):
    traj = _drive("scurve", seed)
    assert 22.0 - 1e-6 <= 1.0 / np.abs(traj.road.curvature).max() <= 35.0 + 1e-6
    # 50-80 m wavelength over the drive's 120+ m: the yaw rate changes sign at least twice.
    yaw_rate = np.diff(_yaw(traj.poses))
    assert (np.diff(np.sign(yaw_rate[np.abs(yaw_rate) > 1e-3])) != 0).sum() >= 2
    assert np.degrees(np.ptp(_yaw(traj.poses))) > 20.0


@pytest.mark.parametrize("seed", SEEDS)
def test_stop_and_go_halts_and_drives_on(seed):
    traj = _drive("stop-and-go", seed)
    v = _speed(traj)
    progress = np.diff(traj.ego_s)
    stopped = progress == 0.0
    # Stops of 20 % of a 6-9 s cycle: 1.2-1.8 s, so a 20 s drive has several of 10+ frames.
    assert stopped.sum() >= 20
    assert np.flatnonzero(stopped)[0] < np.flatnonzero(~stopped)[-1]  # it drives on after a stop
    assert v.max() <= 8.0 + 1e-9
    # Standing, the car only creeps sideways with the lane wander (mm per frame).
    step = np.linalg.norm(np.diff(traj.poses[:, :2, 3], axis=0), axis=1)
    assert step[stopped].max() < 0.02
    # It pitches about 0.4° per m/s² (nose down when braking) on top of the road's grade.
    pitch_on_springs = np.degrees(_pitch(traj.poses) + np.arctan(traj.road.grade(traj.ego_s)))
    assert _slope(np.gradient(v, DT), pitch_on_springs) == pytest.approx(-0.4, abs=0.05)


@pytest.mark.parametrize("kind", ["turns", "scurve"])
@pytest.mark.parametrize("seed", SEEDS)
def test_body_rolls_in_curves(kind, seed):
    """About 0.4° of roll per m/s² of lateral acceleration, like a passenger car (0.3-0.5°)."""
    traj = _drive(kind, seed)
    v = _speed(traj)
    lateral_acc = v * v * traj.road.at(traj.ego_s)[2]
    assert np.abs(lateral_acc).max() > 1.0
    assert _slope(lateral_acc, np.degrees(_roll(traj.poses))) == pytest.approx(0.4, abs=0.05)


@pytest.mark.parametrize("seed", SEEDS)
def test_random_stays_within_its_limits(seed):
    traj = _drive("random", seed)
    v = _speed(traj)
    assert 1.0 - 1e-9 <= v.min() and v.max() <= 12.0 + 1e-9
    assert np.abs(traj.road.curvature).max() <= 1.0 / 15.0 + 1e-12  # no bend tighter than 15 m


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_same_drive_and_seeds_differ(kind):
    a, b, c = _drive(kind, 3, 50), _drive(kind, 3, 50), _drive(kind, 4, 50)
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.road.xy, b.road.xy)
    assert np.array_equal(a.road.elevation, b.road.elevation) and a.parking == b.parking
    assert not np.allclose(a.poses[:, :3, 3] - a.poses[0, :3, 3], c.poses[:, :3, 3] - c.poses[0, :3, 3], atol=1e-3)


def test_unknown_kind_is_a_one_line_error():
    with pytest.raises(CamlidarError, match=r"unknown trajectory 'loop': choose one of straight, turns"):
        make_trajectory("loop", 10, np.random.default_rng(0))


def test_road_from_constant_curvature_is_a_circle_and_locate_inverts_point():
    radius, ds = 20.0, 0.5
    s = np.arange(0.0, np.pi * radius, ds)  # half a circle, turning left
    road = RoadPath.from_curvature(np.full(len(s), 1.0 / radius), ds)
    centre = np.array([0.0, radius])  # left of the start, heading east
    np.testing.assert_allclose(np.linalg.norm(road.xy - centre, axis=1), radius, rtol=1e-3)
    assert np.degrees(np.arctan2(road.tangent[-1, 1], road.tangent[-1, 0])) == pytest.approx(180.0, abs=1.0)
    for s_q, lat_q in ((10.0, -1.6), (30.25, 2.0), (55.0, 0.0)):
        s_got, lat_got = road.locate(road.point(s_q, lat_q)[None, :])
        assert s_got[0] == pytest.approx(s_q, abs=0.05) and lat_got[0] == pytest.approx(lat_q, abs=0.01)
    road.crown, road.road_half = 0.05, 4.0
    np.testing.assert_allclose(road.camber(np.array([0.0, 2.0, -2.0, 4.0, 6.0])), [0.05, 0.025, 0.025, 0.0, 0.0])
