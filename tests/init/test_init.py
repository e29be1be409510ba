"""Initialization stages other than the hand-eye: frame selection, ground planes, time alignment, outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.drive import Drive, Frame
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert, make_pose, rotation_angle, rotvec_to_matrix
from camlidar.init.frames import frame_motion, select_motion_frames
from camlidar.init.ground import camera_ground, ransac_ground
from camlidar.init.initialize import InitResult, write_outputs
from camlidar.init.odometry import lidar_odometry, poses_at_image_times, refine_poses
from camlidar.init.sfm_checks import plausibility_problems


def _path(speeds, yaw_rates=None):
    poses, t = [], np.eye(4)
    yaw_rates = np.zeros(len(speeds)) if yaw_rates is None else yaw_rates
    for v, w in zip(speeds, yaw_rates):
        poses.append(t.copy())
        t = t @ make_pose(rotvec_to_matrix([0, 0, w]), [v, 0, 0])
    return np.array(poses)


def test_selection_spreads_frames_evenly_in_motion():
    # Slowing down: frames must crowd where the car moves slowly, not in index space.
    speeds = np.linspace(0.5, 0.05, 100)
    sel = select_motion_frames(_path(speeds), n_init=10, rot_weight=0.0, max_step=5.0)
    assert len(sel.indices) == 10 and sel.indices[0] == 0 and sel.indices[-1] == 99
    cum = np.concatenate([[0], np.cumsum(speeds[:-1])])
    gaps = np.diff(cum[sel.indices])
    assert gaps.max() / gaps.min() < 1.6
    assert np.diff(sel.indices)[-1] > 3 * np.diff(sel.indices)[0]


def test_selection_on_a_long_drive_takes_the_window_that_turns():
    speeds = np.full(300, 1.0)
    yaw = np.zeros(300)
    yaw[200:240] = np.deg2rad(2.0)  # one turn late in the drive
    sel = select_motion_frames(_path(speeds, yaw), n_init=15, max_step=2.0)
    lo, hi = sel.window
    assert 195 <= lo and hi <= 245  # inside the turn
    trans, rot = frame_motion(_path(speeds, yaw)[sel.indices])
    assert trans.max() < 3.0  # steps capped: consecutive images still overlap
    assert rot.sum() > 35.0


def test_short_drive_uses_every_frame_with_a_warning():
    sel = select_motion_frames(_path(np.full(8, 1.0)), n_init=15)
    assert sel.indices == list(range(8))
    assert sel.warnings


def _street(rng, n_ground=3000, n_wall=3000, height=1.7):
    """A LiDAR-like street: road at z = -height, walls at y = 4 m and y = -8 m, clutter above the road."""
    g = np.c_[rng.uniform(-30, 30, n_ground), rng.uniform(-8, 4, n_ground), np.full(n_ground, -height)]
    w = np.c_[rng.uniform(-30, 30, n_wall), np.full(n_wall, 4.0), rng.uniform(-height, 8, n_wall)]
    w2 = np.c_[rng.uniform(-30, 30, n_wall // 2), np.full(n_wall // 2, -8.0), rng.uniform(-height, 8, n_wall // 2)]
    c = np.c_[rng.uniform(-30, 30, 500), rng.uniform(-8, 4, 500), rng.uniform(-height, 3, 500)]
    pts = np.vstack([g, w, w2, c])
    return pts + rng.normal(scale=0.01, size=pts.shape)


def test_ransac_ground_finds_the_road_not_the_bigger_wall():
    rng = np.random.default_rng(0)
    r = rotvec_to_matrix([0.03, -0.02, 0.5])  # a tilted sensor
    pts = _street(rng, n_ground=2000, n_wall=4000) @ r.T
    g = ransac_ground(pts, 0.05, travel_dir=r @ np.array([1.0, 0, 0]), rng=rng)
    # Without a hint a wall bounding the street is as good a "ground" as the road...
    assert g is not None
    g = ransac_ground(pts, 0.05, travel_dir=r @ np.array([1.0, 0, 0]), rng=rng, up_hint=np.array([0, 0, 1.0]))
    assert g is not None
    assert np.rad2deg(np.arccos(g.normal @ (r @ np.array([0, 0, 1.0])))) < 0.5
    assert g.height == pytest.approx(1.7, abs=0.02)


def test_camera_ground_is_expressed_in_each_camera():
    rng = np.random.default_rng(1)
    # Camera: y down; world z up; road at z = 0, cameras 1.5 units above it, driving along world x.
    r_wc = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    poses = np.array([make_pose(r_wc, [k * 1.0, 0, 1.5]) for k in range(10)])
    road = np.c_[rng.uniform(0, 30, 800), rng.uniform(-5, 5, 800), rng.normal(scale=0.005, size=800)]
    house = np.c_[rng.uniform(0, 30, 400), np.full(400, 6.0), rng.uniform(0, 5, 400)]
    g, info = camera_ground(np.vstack([road, house]), poses, 0.03, np.tile([1.0, 0, 0], (9, 1)))
    assert g is not None
    assert g.normal @ np.array([0, -1.0, 0]) > np.cos(np.deg2rad(0.5))  # up is -y in the camera
    assert g.height == pytest.approx(1.5, abs=0.01)


def _drive(tmp_path, times):
    frames = [Frame(k, tmp_path / f"{k}.png", tmp_path / f"{k}.bin", ti, ts) for k, (ti, ts) in enumerate(times)]
    return Drive("t", tmp_path, frames)


def test_lidar_poses_interpolated_to_image_times(tmp_path):
    poses = _path(np.full(5, 1.0), np.full(5, 0.1))
    drive = _drive(tmp_path, [(0.1 * k + 0.05, 0.1 * k) for k in range(5)])
    out, shift = poses_at_image_times(drive, poses)
    assert shift == pytest.approx(0.05)
    mid = out[1]
    assert np.allclose(mid[:3, 3], 0.5 * (poses[1, :3, 3] + poses[2, :3, 3]), atol=0.05)
    ang = np.arctan2(mid[1, 0], mid[0, 0])
    assert ang == pytest.approx(0.15, abs=1e-6)
    same, shift0 = poses_at_image_times(_drive(tmp_path, [(None, None)] * 5), poses)
    assert shift0 == 0.0 and np.allclose(same, poses)


def test_plausibility_rejects_non_square_pixels_and_off_centre_points():
    good = Camera(720, 722, 610, 180, (0, 0, 0, 0, 0), width=1242, height=375)
    assert plausibility_problems(good) == []
    assert any("fx/fy" in p for p in plausibility_problems(Camera(1419, 1597, 620, 187, width=1242, height=375)))
    assert any("principal point" in p for p in plausibility_problems(Camera(720, 720, 50, 180, width=1242, height=375)))


def test_outputs_are_written_and_not_overwritten(tmp_path):
    cam = Camera(700, 700, 600, 180, (0.01, 0, 0, 0, 0), width=1242, height=375)
    res = InitResult(Calibration(cam, np.eye(4)), {"x": np.float64(1.5), "ok": np.bool_(True)}, [])
    y, j = write_outputs(res, tmp_path / "o")
    assert Calibration.load(y).camera.fx == pytest.approx(700)
    assert json.loads(j.read_text()) == {"x": 1.5, "ok": True}
    with pytest.raises(CamlidarError, match="--force"):
        write_outputs(res, tmp_path / "o")
    write_outputs(res, tmp_path / "o", force=True)


@pytest.mark.slow
def test_pose_refinement_onto_previous_scans_keeps_a_32_beam_lidar_level(tmp_path):
    from camlidar.sim.drive import camera_preset, read_poses, simulate_drive  # deferred: trimesh, ~1-3 s

    path = simulate_drive(tmp_path / "sim", frames=24, seed=20, camera=camera_preset("pinhole").scaled(0.25),
                          lidar="vlp32", trajectory="scurve", progress=False, sweep="instant")
    drive = open_dataset(path)
    truth = read_poses(path / "poses.txt")
    raw = lidar_odometry(drive)

    def drift(poses):
        e = invert(invert(truth[0]) @ truth[-1]) @ (invert(poses[0]) @ poses[-1])
        return np.rad2deg(rotation_angle(e[:3, :3])), np.linalg.norm(e[:3, 3])

    # Registering each scan onto the one before drifted in pitch on these sparse rings (1.1 deg
    # and 17 cm over 40 frames of this street; here 0.8 deg, 25 cm); onto the 15 before, 0.05 deg, 2 cm.
    one_rot, one_t = drift(refine_poses(drive, raw, 0, len(drive) - 1, window=1)[0])
    rot, t = drift(refine_poses(drive, raw, 0, len(drive) - 1)[0])
    assert rot < 0.25 and t < 0.04, (rot, t)
    assert rot < 0.5 * one_rot, (rot, one_rot, one_t)


def test_warnings_the_surface_adjustment_made_untrue_are_taken_back():
    from camlidar.init.handeye import TRANSLATION_RESET, TRANSLATION_UNOBSERVED
    from camlidar.init.initialize import (
        SFM_CAMERA_ADVICE,
        SFM_CAMERA_IMPLAUSIBLE,
        STRAIGHT_HEIGHT_ZEROED,
        superseded_warnings,
    )

    unobserved = f"{TRANSLATION_UNOBSERVED} along x (LiDAR forward) (+-205 cm): those components are set to zero"
    height = f"{STRAIGHT_HEIGHT_ZEROED} the motion cannot check: the translation is set to zero"
    reset = f"{TRANSLATION_RESET} 6.1 m from the LiDAR, which no rig does: the translation is reset to zero"
    sfm = (SFM_CAMERA_IMPLAUSIBLE + "the motion does not determine the intrinsics: SfM kept them at its starting guess"
           + SFM_CAMERA_ADVICE)
    other = "the drive is nearly straight: hand-eye rotation comes from the direction of travel"
    warnings = [sfm, other, unobserved, height, reset]
    # A straight drive: the surfaces gave all of the translation and the camera.
    kept, gone = superseded_warnings(warnings, {"used": True, "translation_from": "surfaces"}, hold_camera=False)
    assert gone == [sfm, unobserved, height, reset]
    assert kept[1:] == [other] and "set to zero" not in " ".join(kept)
    assert kept[0].startswith("structure-from-motion alone did not determine the camera (the motion does not")
    assert "starting guess): the intrinsics come" in kept[0]  # SfM's advice goes with its camera
    assert kept[0].endswith("the intrinsics come from the surface adjustment (SfM tracks on the LiDAR surfaces)")
    # Claimed only in part: the motion's zeros stand where the surfaces did not replace them.
    part = {"used": True, "translation_from": "surfaces where claimed, the motion elsewhere"}
    kept, _ = superseded_warnings(warnings, part, hold_camera=False)
    assert kept[1:] == [other, unobserved, height, reset]
    # A camera the user gave and held: SfM's camera warning is about the user's camera, kept.
    kept, _ = superseded_warnings(warnings, {"used": True, "translation_from": "surfaces"}, hold_camera=True)
    assert kept == [sfm, other]
    # The adjustment not used: everything stands, unless the user gave the extrinsic.
    assert superseded_warnings(warnings, {"used": False}, hold_camera=False) == (warnings, [])
    kept, _ = superseded_warnings(warnings, {"used": False}, hold_camera=False, extrinsic_given=True)
    assert kept == [sfm, other]
