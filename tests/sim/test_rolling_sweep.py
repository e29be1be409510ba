"""Rolling LiDAR sweeps: the continuous trajectory, speed scaling, per-firing poses and times, drive folders."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from camlidar.cli import main
from camlidar.data.calibration import Calibration
from camlidar.data.drive import open_folder
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import Camera
from camlidar.geometry.sweep import SWEEPS
from camlidar.geometry.transforms import invert, matrix_to_rotvec
from camlidar.sim.check import depth_consistency
from camlidar.sim.drive import make_scene, read_poses, simulate_drive
from camlidar.sim.lidar import LidarModel, firing_times, lidar_preset, simulate_scan
from camlidar.sim.trajectory import DT, KINDS, POST_ROAD, make_trajectory

# A small sensor keeps each scan at ~10k rays: 16 beams, 0.5° azimuth steps, KITTI's sweep.
TINY = LidarModel("tiny", tuple(np.linspace(2.0, -20.0, 16)), 720, sweep=SWEEPS["hdl64"])
SMALL_CAM = Camera(150.0, 150.0, 99.5, 49.5, width=200, height=100)

# (last position, last arc length) of make_trajectory(kind, 30, default_rng(7)) before speed
# scaling existed: speed=None must keep the random draws and the poses.
PINNED_TRAJECTORIES = {
    "straight": ([-21.763406, 60.553748, 0.112052], 64.32459),
    "turns": ([34.698874, -40.02366, 0.147933], 56.711813),
    "scurve": ([28.241985, 49.551432, 0.177292], 59.611813),
    "stop-and-go": ([-42.594782, 43.512312, -0.134469], 60.864635),
    "random": ([-25.816308, 10.348018, 0.146083], 52.26384),
}

# sha256 of the instant 2-frame drive of _pinned_drive, written by the code before rolling
# sweeps existed (embreex on x86-64). The images and timestamps are the same for a rolling drive.
PINNED_BYTES = {
    "images/000000.png": "7abcffa1f1d132a6f06596026001519bc63faeefed15ec5bdc0a70e35b7f7239",
    "images/000001.png": "78995ad161e909c62ac0d9f138897d70493814dd1fac292e707e30152724685a",
    "scans/000000.bin": "b46a07a417fb4776f3ff01cf713e20be38a4a0dae622978a60357842da01da7d",
    "scans/000001.bin": "7a15baaeed170c864f4771263304e0c9584a0907369805d3d311e1fd5fdd0f6f",
    "timestamps.txt": "56f5cc400b5b2a4e21af25cbe369f99c26be3a3f8664c79c2d39ad75d394b368",
}

LIDAR_YAML = """# written by camlidar simulate
fields: [x, y, z, intensity, time]   # float32 columns of scans/*.bin, in this order
# time: seconds relative to the scan's timestamp (timestamps.txt, 2nd column); negative = before
sweep: {period_s: 0.1, spin: -1, start_azimuth_deg: 180.0, stamp_fraction: 0.5}
"""


def _digest(folder) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _to_world(scan: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Points (N,>=3) in the LiDAR frames ``poses`` (N,4,4) or (4,4) -> world."""
    p = scan[:, :3].astype(np.float64)
    if poses.ndim == 2:
        return p @ poses[:3, :3].T + poses[:3, 3]
    return np.einsum("nij,nj->ni", poses[:, :3, :3], p) + poses[:, :3, 3]


# ---------------------------------------------------------------------------- continuous pose
@pytest.mark.parametrize("kind", KINDS)
def test_pose_at_is_the_frames_exactly_and_smooth_between_them(kind):
    traj = make_trajectory(kind, 30, np.random.default_rng(7))
    assert np.array_equal(traj.pose_at(traj.times), traj.poses)
    # C1 at every frame (a piecewise-linear pose jumps in velocity there by ~0.1-0.5 m/s on a
    # bend): one-sided velocities and angular rates agree, inside the span and at its ends.
    h = 1e-4
    for t in traj.times:
        p = traj.pose_at(np.array([t - h, t, t + h]))
        v_minus, v_plus = (p[1, :3, 3] - p[0, :3, 3]) / h, (p[2, :3, 3] - p[1, :3, 3]) / h
        assert np.linalg.norm(v_plus - v_minus) < 2e-3
        w_minus = matrix_to_rotvec(p[0, :3, :3].T @ p[1, :3, :3]) / h
        w_plus = matrix_to_rotvec(p[1, :3, :3].T @ p[2, :3, :3]) / h
        assert np.linalg.norm(w_plus - w_minus) < 2e-3
    dense = traj.pose_at(np.linspace(-0.05, traj.times[-1] + 0.05, 601))
    r = dense[:, :3, :3]
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    assert np.abs(dense[:, 3] - [0, 0, 0, 1]).max() == 0.0
    # Not a straight line between frames on a bend: half-way, the spline leaves the chord.
    if kind == "turns":
        mid = traj.pose_at(traj.times[:-1] + DT / 2)[:, :3, 3]
        chord = 0.5 * (traj.poses[:-1, :3, 3] + traj.poses[1:, :3, 3])
        assert np.linalg.norm(mid - chord, axis=1).max() > 1e-3


def test_pose_at_extrapolates_with_constant_velocity():
    traj = make_trajectory("turns", 20, np.random.default_rng(1))
    for t_end, sign in ((traj.times[0], -1.0), (traj.times[-1], 1.0)):
        dt = sign * np.array([0.0, 0.025, 0.05])
        p = traj.pose_at(t_end + dt)
        step1, step2 = p[1, :3, 3] - p[0, :3, 3], p[2, :3, 3] - p[1, :3, 3]
        np.testing.assert_allclose(step1, step2, atol=1e-12)  # a straight line at constant speed
        r1, r2 = p[0, :3, :3].T @ p[1, :3, :3], p[1, :3, :3].T @ p[2, :3, :3]
        np.testing.assert_allclose(r1, r2, atol=1e-12)  # a constant angular rate in the body frame
        assert np.linalg.norm(step1) / 0.025 == pytest.approx(traj.speeds[0 if sign < 0 else -1], rel=0.1)
    one = make_trajectory("straight", 1, np.random.default_rng(1))
    p = one.pose_at(np.array([-0.05, 0.0, 0.05]))
    assert np.array_equal(p[1], one.poses[0])
    np.testing.assert_allclose(p[2, :3, 3] - p[1, :3, 3], 0.05 * one.speeds[0] * one.poses[0, :3, 0], atol=1e-12)


# ---------------------------------------------------------------------------- speed
@pytest.mark.parametrize("kind", KINDS)
def test_without_a_speed_the_trajectories_are_unchanged(kind):
    traj = make_trajectory(kind, 30, np.random.default_rng(7))
    pos, s_end = PINNED_TRAJECTORIES[kind]
    np.testing.assert_allclose(traj.poses[-1, :3, 3], pos, atol=2e-6)
    assert traj.ego_s[-1] == pytest.approx(s_end, abs=2e-6)
    assert np.array_equal(traj.poses, make_trajectory(kind, 30, np.random.default_rng(7), None).poses)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("speed", [3.0, 12.0, 20.0])
def test_a_speed_scales_the_profile_to_that_mean_while_moving(kind, speed):
    base = make_trajectory(kind, 120, np.random.default_rng(2))
    fast = make_trajectory(kind, 120, np.random.default_rng(2), speed=speed)
    moving = fast.speeds > 0.5
    assert fast.mean_speed == pytest.approx(speed, rel=1e-9)
    assert fast.speeds[moving].mean() == pytest.approx(speed, rel=1e-9)
    # The same profile, scaled: stop-and-go keeps its stops where they were.
    ratio = fast.speeds[base.speeds > 0] / base.speeds[base.speeds > 0]
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
    assert np.array_equal(fast.speeds == 0, base.speeds == 0)
    # The road grows with the travel, and the poses move at that speed.
    assert fast.road.length >= fast.ego_s[-1] + POST_ROAD - 0.5
    assert fast.ego_s[-1] - fast.ego_s[0] == pytest.approx(np.sum(0.5 * (fast.speeds[1:] + fast.speeds[:-1])) * DT)
    step = np.linalg.norm(np.diff(fast.poses[:, :2, 3], axis=0), axis=1) / DT
    if kind == "straight":
        assert np.median(step) == pytest.approx(speed, rel=0.05)


def test_speed_zero_stands_still_and_a_negative_speed_is_an_error():
    still = make_trajectory("turns", 10, np.random.default_rng(0), speed=0.0)
    assert still.mean_speed == 0.0 and np.all(still.ego_s == still.ego_s[0])
    with pytest.raises(CamlidarError, match=r"--speed must be 0 or more m/s, got -1"):
        make_trajectory("turns", 10, np.random.default_rng(0), speed=-1.0)


# ---------------------------------------------------------------------------- rolling scans
@pytest.fixture(scope="module")
def fast_scene():
    """A straight drive at 12 m/s: 0.6 m of travel from a sweep's middle to either end."""
    return make_scene(2, 3, "straight", speed=12.0)


def test_firing_times_follow_a_clockwise_sweep_from_behind():
    ft = firing_times(TINY)
    assert ft.shape == (720,) and ft[0] == 0.0  # forward: the timestamp
    assert ft.min() == pytest.approx(-0.05) and ft.max() < 0.05
    assert ft[180] == pytest.approx(-0.025) and ft[540] == pytest.approx(0.025)  # left before, right after
    az = np.arange(4000) * 2 * np.pi / 4000
    np.testing.assert_allclose(firing_times(lidar_preset("hdl64")),
                               SWEEPS["hdl64"].point_times(np.stack([np.cos(az), np.sin(az)], 1)), atol=1e-12)


def test_a_rolling_scan_from_a_standing_lidar_is_the_instant_scan_with_times(fast_scene):
    pose = fast_scene.lidar_pose(1)
    instant = simulate_scan(fast_scene.world, fast_scene.caster, pose, TINY, np.random.default_rng(4))
    rolling = simulate_scan(fast_scene.world, fast_scene.caster, lambda dt: np.broadcast_to(pose, (len(dt), 4, 4)),
                            TINY, np.random.default_rng(4))
    assert instant.shape[1] == 4 and rolling.shape[1] == 5 and rolling.dtype == np.float32
    assert np.array_equal(rolling[:, :4], instant)


def test_each_firing_is_measured_from_the_pose_at_its_own_time(fast_scene):
    """Every firing of a rolling scan equals that firing of an instant scan from the pose at its time."""
    t1 = float(fast_scene.trajectory.times[1])
    rolling = simulate_scan(fast_scene.world, fast_scene.caster, fast_scene.lidar_motion(1), TINY,
                            np.random.default_rng(0), noise=False)
    ft = firing_times(TINY)
    for k in (0, 90, 180, 359, 360, 361, 540, 719):
        pose_k = fast_scene.lidar_pose_at(np.array([t1 + ft[k]]))[0]
        ref = simulate_scan(fast_scene.world, fast_scene.caster, pose_k, TINY, np.random.default_rng(0), noise=False)
        az = np.arctan2(ref[:, 1], ref[:, 0])
        of_k = np.abs(np.angle(np.exp(1j * (az - 2 * np.pi * k / 720)))) < 1e-4
        mine = rolling[:, 4] == np.float32(ft[k])
        assert of_k.sum() >= 8 and np.array_equal(rolling[mine, :4], ref[of_k])


def test_rolling_points_are_on_the_world_at_their_own_times_and_off_by_the_motion_if_taken_as_instant(fast_scene):
    scene = fast_scene
    t1 = float(scene.trajectory.times[1])
    scan = simulate_scan(scene.world, scene.caster, scene.lidar_motion(1), TINY, np.random.default_rng(0),
                         noise=False)
    tau = scan[:, 4].astype(np.float64)
    assert tau.min() >= -0.05 - 1e-7 and tau.max() <= 0.05
    # A reader without the time column gets the same times from the azimuths (the sweep model).
    np.testing.assert_allclose(SWEEPS["hdl64"].point_times(scan), tau, atol=1e-6)
    # In time order the head turns clockwise: the azimuth falls monotonically from behind.
    order = np.argsort(tau, kind="stable")
    turned = (-(np.degrees(np.arctan2(scan[order, 1], scan[order, 0])) - 180.0)) % 360.0
    assert np.all(np.diff(turned) >= -1e-3)
    true_world = _to_world(scan, scene.lidar_pose_at(t1 + tau))
    # With the true pose at each point's time, each ray meets the world where the point is:
    # recast from the LiDAR's position at the timestamp (a different origin, so not the same
    # ray) towards the point; only occlusion between the two origins can make them disagree.
    origin = scene.lidar_pose(1)[:3, 3]
    near = np.linalg.norm(true_world - origin, axis=1) < 40.0

    def on_surface(world_pts):
        d = world_pts[near] - origin
        rng = np.linalg.norm(d, axis=1)
        hits = scene.caster.cast(origin, d / rng[:, None])
        return np.abs(hits.t - rng) < 0.01

    assert on_surface(true_world).mean() > 0.97
    # Taken as instantaneous (all at the timestamp's pose), the points are off by the car's
    # travel, 12 m/s x |t|: 0.6 m at the ends of the sweep, and many leave their surfaces.
    as_instant = _to_world(scan, scene.lidar_pose(1))
    off = np.linalg.norm(as_instant - true_world, axis=1)
    np.testing.assert_allclose(off[near], 12.0 * np.abs(tau[near]), atol=0.03)
    assert off.max() == pytest.approx(0.6, abs=0.03)
    assert on_surface(as_instant).mean() < on_surface(true_world).mean() - 0.1


# ---------------------------------------------------------------------------- drive folders
def _pinned_drive(out, **kw):
    return simulate_drive(out, frames=2, seed=3, camera=SMALL_CAM,
                          lidar=LidarModel("tiny", tuple(np.linspace(2.0, -20.0, 16)), 720), trajectory="turns",
                          progress=False, moving=1, **kw)


def test_instant_drives_keep_their_bytes_and_rolling_changes_only_the_scans(tmp_path):
    inst_a, inst_b, roll = tmp_path / "a", tmp_path / "b", tmp_path / "r"
    _pinned_drive(inst_a, sweep="instant")
    _pinned_drive(inst_b, sweep="instant")
    _pinned_drive(roll)
    da, db, dr = _digest(inst_a), _digest(inst_b), _digest(roll)
    assert da == db
    assert {k: da[k] for k in PINNED_BYTES} == PINNED_BYTES
    assert "lidar.yaml" not in da and (roll / "lidar.yaml").read_text() == LIDAR_YAML
    assert all(dr[k] == v for k, v in PINNED_BYTES.items() if not k.startswith("scans/"))
    assert all(dr[k] != v for k, v in PINNED_BYTES.items() if k.startswith("scans/"))
    assert (inst_a / "scans/000000.bin").stat().st_size % 16 == 0
    assert (roll / "scans/000000.bin").stat().st_size % 20 == 0
    # poses.txt: the same poses, after a comment line that np.loadtxt skips.
    assert (inst_a / "poses.txt").read_text().startswith("# the LiDAR pose in the world at each scan's timestamp")
    assert np.array_equal(read_poses(inst_a / "poses.txt"), read_poses(roll / "poses.txt"))


def test_a_rolling_drive_folder(tmp_path):
    out = tmp_path / "roll"
    simulate_drive(out, frames=2, seed=2, camera=SMALL_CAM, lidar=TINY, trajectory="straight", depth=True,
                   progress=False, speed=12.0, time_offset=0.02)
    sim = Calibration.load(out / "ground_truth.yaml").extras["simulation"]
    assert sim["sweep"] == "rolling" and sim["speed_mps"] == pytest.approx(12.0) and sim["time_offset_s"] == 0.02
    assert "poses.txt" in sim["poses"] and "true image exposure" in sim["poses"]
    scene = make_scene(2, 2, "straight", speed=12.0)
    poses = read_poses(out / "poses.txt")
    np.testing.assert_allclose(poses, np.array([scene.lidar_pose(i) for i in range(2)]), rtol=1e-8, atol=1e-8)
    drive = open_folder(out)
    assert drive[1].scan_time == pytest.approx(0.1) and drive[1].image_time == pytest.approx(0.12)
    raw = np.fromfile(out / "scans" / "000001.bin", np.float32).reshape(-1, 5)
    pts, times = drive[1].load_raw()
    assert np.array_equal(pts, raw[:, :4]) and np.array_equal(times, raw[:, 4].astype(np.float64))
    # The image is the world at the timestamp: points brought there with the true motion land
    # on pixels of their depth (at this low resolution, more points fall on depth edges).
    gt = Calibration.load(out / "ground_truth.yaml")
    at_stamp = invert(poses[1]) @ scene.lidar_pose_at(0.1 + raw[:, 4].astype(np.float64))
    deskewed = _to_world(raw, at_stamp)
    c = depth_consistency(deskewed, np.load(out / "depth" / "000001.npy"), gt.camera, gt.T_cam_lidar)
    assert c.n_points > 300 and c.agree_share >= 0.85
    # Taken as instantaneous, the points inside the view (|t| < 10 ms, 12 cm of travel) agree less.
    c_raw = depth_consistency(raw, np.load(out / "depth" / "000001.npy"), gt.camera, gt.T_cam_lidar)
    assert c_raw.agree_share < c.agree_share - 0.03


def test_cli_sweep_speed_and_time_offset(tmp_path):
    out = tmp_path / "cli"
    args = ["--frames", "1", "--lidar", "vlp32", "--camera", "pinhole", "--width", "160", "--height", "80",
            "--cx", "79.5", "--cy", "39.5", "--fx", "120", "--fy", "120", "--no-progress"]
    assert main(["simulate", str(out), "--sweep", "instant", "--speed", "15", "--time-offset", "-0.01", *args]) == 0
    assert not (out / "lidar.yaml").exists()
    sim = Calibration.load(out / "ground_truth.yaml").extras["simulation"]
    assert sim["sweep"] == "instant" and sim["speed_mps"] == pytest.approx(15.0) and sim["time_offset_s"] == -0.01
    assert (out / "timestamps.txt").read_text() == "-0.010000 0.000000\n"
    assert main(["simulate", str(tmp_path / "a"), "--sweep", "sideways", *args]) == 2
    assert main(["simulate", str(tmp_path / "b"), "--speed", "-3", *args]) == 2
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_rig_presets_and_lever_arms_place_the_lidar(tmp_path):
    from camlidar.sim.drive import RIGS, default_mounting, parse_lever_arm

    kitti = default_mounting(5)
    assert np.allclose(default_mounting(5, "kitti")[0], kitti[0])
    for rig in RIGS:
        t_cl, t_vl = default_mounting(5, rig)
        assert np.allclose(t_cl[:3, :3], kitti[0][:3, :3])  # the same rotation for every rig
        assert np.linalg.norm(t_cl[:3, 3] - np.asarray(RIGS[rig])) < 0.1
    t_cl, _ = default_mounting(5, lever_arm=(0.1, -0.5, -1.2))
    np.testing.assert_allclose(t_cl[:3, 3], [0.1, -0.5, -1.2])
    assert parse_lever_arm("0,-0.5,-1.2") == (0.0, -0.5, -1.2)
    for bad in ("1,2", "a,b,c", "0,0,5"):
        with pytest.raises(CamlidarError, match="--lever-arm"):
            parse_lever_arm(bad)
    with pytest.raises(CamlidarError, match="unknown rig"):
        default_mounting(5, "bus")
    out = tmp_path / "d"
    assert main(["simulate", str(out), "--frames", "1", "--camera-yaml", "none", "--no-progress"]) == 2
    rc = main(["simulate", str(out), "--frames", "1", "--camera", "pinhole", "--lidar", "vlp32", "--rig", "van",
               "--no-progress", "--width", "160", "--height", "60", "--fx", "100", "--fy", "100", "--cx", "79.5",
               "--cy", "29.5"])
    assert rc == 0
    gt = Calibration.load(out / "ground_truth.yaml")
    assert 1.35 < np.linalg.norm(gt.T_cam_lidar[:3, 3]) < 1.6
    assert gt.extras["simulation"]["rig"] == "van"


def test_an_azimuth_offset_turns_every_firing_and_its_time_with_it():
    from dataclasses import replace as _replace

    from camlidar.sim.lidar import beam_directions, firing_times, lidar_preset

    base = lidar_preset("vlp32")
    moved = _replace(base, azimuth_offset_deg=base.azimuth_step_deg / 2)
    az0 = np.arctan2(beam_directions(base)[:, 1], beam_directions(base)[:, 0])
    az1 = np.arctan2(beam_directions(moved)[:, 1], beam_directions(moved)[:, 0])
    turn = np.rad2deg(np.angle(np.exp(1j * (az1 - az0))))
    assert np.allclose(turn, base.azimuth_step_deg / 2, atol=1e-9)
    assert np.allclose(beam_directions(moved)[:, 2], beam_directions(base)[:, 2])  # same beams
    # a clockwise head reaches the later azimuths earlier: each firing's time moves by half a step's time
    dt = firing_times(moved) - firing_times(base)
    inside = np.abs(dt) < 0.5 * base.sweep.period_s
    assert inside.mean() > 0.99
    assert np.allclose(np.abs(dt[inside]), base.sweep.period_s / base.azimuth_steps / 2, rtol=1e-3)
