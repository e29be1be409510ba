"""Hand-eye AX = XB with a monocular scale on exact synthetic motions (with noise)."""

from __future__ import annotations

import numpy as np
import pytest

from camlidar.geometry.transforms import invert, make_pose, rotvec_to_matrix
from camlidar.init.handeye import TRANSLATION_RESET, TRANSLATION_UNOBSERVED, GroundPlane, consistent_frames, hand_eye
from camlidar.metrics import rotation_error_deg, translation_error

# A KITTI-like extrinsic: LiDAR x forward / z up, camera z forward / y down.
R_CL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
X_TRUE = make_pose(rotvec_to_matrix([0.02, -0.03, 0.01]) @ R_CL, [0.05, -0.08, -0.27])
LIDAR_HEIGHT = 1.73


def _camera_poses(lidar_poses, x, scale, rng, rot_noise=0.0, trans_noise=0.0):
    """Camera poses in an SfM world: an arbitrary similarity of the metric world, 1/scale units."""
    g = make_pose(rotvec_to_matrix(rng.normal(size=3)), rng.normal(size=3) * 5)
    out = []
    for t in lidar_poses:
        tc = g @ t @ invert(x)
        tc[:3, :3] = rotvec_to_matrix(rng.normal(scale=rot_noise, size=3)) @ tc[:3, :3]
        tc[:3, 3] = (tc[:3, 3] + rng.normal(scale=trans_noise, size=3)) / scale
        out.append(tc)
    return np.array(out)


def _drive(n, rng, kind):
    """LiDAR world poses: 'diverse' (full 3-D rotations), 'planar' turns, or 'straight'."""
    poses, t = [], np.eye(4)
    for k in range(n):
        if kind == "diverse":
            step = make_pose(rotvec_to_matrix(rng.normal(scale=0.25, size=3)), rng.normal(scale=1.0, size=3))
        elif kind == "planar":
            step = make_pose(rotvec_to_matrix([0, 0, 0.15 * np.sin(k / 3.0)]), [1.0, 0, 0])
        else:
            step = make_pose(rotvec_to_matrix(rng.normal(scale=2e-4, size=3)), [1.0, rng.normal(scale=0.01), 0])
        t = t @ step
        poses.append(t.copy())
    return np.array(poses)


def _ground(x, scale, rng, noise_deg=0.3, noise_h=0.02):
    gl = GroundPlane(np.array([0.0, 0.0, 1.0]), LIDAR_HEIGHT)
    n_c = x[:3, :3] @ gl.normal
    h_c = gl.height - n_c @ x[:3, 3]
    n_c = rotvec_to_matrix(rng.normal(scale=np.deg2rad(noise_deg), size=3)) @ n_c
    return GroundPlane(n_c, (h_c + rng.normal(scale=noise_h)) / scale), gl


@pytest.mark.parametrize("seed", [0, 1])
def test_diverse_motion_recovers_everything(seed):
    rng = np.random.default_rng(seed)
    lidar = _drive(30, rng, "diverse")
    cam = _camera_poses(lidar, X_TRUE, 0.37, rng, rot_noise=np.deg2rad(0.05), trans_noise=0.005)
    res = hand_eye(cam, lidar)
    assert rotation_error_deg(X_TRUE, res.T_cam_lidar) < 0.2
    assert translation_error(X_TRUE, res.T_cam_lidar) < 0.02
    assert res.scale == pytest.approx(0.37, rel=0.01)
    assert res.translation_observable
    assert not any("not observable" in w for w in res.warnings)


def test_outlier_motions_are_down_weighted():
    rng = np.random.default_rng(3)
    lidar = _drive(30, rng, "diverse")
    cam = _camera_poses(lidar, X_TRUE, 2.0, rng, rot_noise=np.deg2rad(0.05), trans_noise=0.005)
    # Two grossly wrong camera poses (a failed registration).
    for k in (7, 19):
        cam[k] = make_pose(rotvec_to_matrix([0.5, -0.4, 0.3]) @ cam[k][:3, :3], cam[k][:3, 3] + 3.0)
    res = hand_eye(cam, lidar)
    assert rotation_error_deg(X_TRUE, res.T_cam_lidar) < 0.5
    assert translation_error(X_TRUE, res.T_cam_lidar) < 0.05


def test_planar_turns_need_the_ground_plane_for_the_height():
    rng = np.random.default_rng(4)
    lidar = _drive(40, rng, "planar")
    cam = _camera_poses(lidar, X_TRUE, 0.5, rng, rot_noise=np.deg2rad(0.03), trans_noise=0.003)
    res = hand_eye(cam, lidar)
    assert rotation_error_deg(X_TRUE, res.T_cam_lidar) < 0.5
    # Planar turns leave the offset along the turning axis (the LiDAR's up) open: not claimed.
    assert not res.translation_observable
    assert any("not observable" in w for w in res.warnings)
    up_c = res.T_cam_lidar[:3, :3] @ np.array([0, 0, 1.0])
    assert abs(res.T_cam_lidar[:3, 3] @ up_c) < 0.01
    gc, gl = _ground(X_TRUE, 0.5, rng)
    res_g = hand_eye(cam, lidar, gc, gl)
    assert rotation_error_deg(X_TRUE, res_g.T_cam_lidar) < 0.5
    assert translation_error(X_TRUE, res_g.T_cam_lidar) < 0.05
    assert res_g.translation_observable


def test_straight_drive_warns_and_keeps_only_what_is_determined():
    rng = np.random.default_rng(5)
    lidar = _drive(30, rng, "straight")
    cam = _camera_poses(lidar, X_TRUE, 0.8, rng, rot_noise=np.deg2rad(0.02), trans_noise=0.003)
    gc, gl = _ground(X_TRUE, 0.8, rng)
    res = hand_eye(cam, lidar, gc, gl)
    assert any("nearly straight" in w for w in res.warnings)
    # initialize takes this warning back by its start where the LiDAR surfaces give the translation.
    assert any(w.startswith(TRANSLATION_UNOBSERVED) for w in res.warnings)
    assert not res.translation_observable
    # Travel direction + ground normal pin the whole rotation.
    assert rotation_error_deg(X_TRUE, res.T_cam_lidar) < 1.0
    # Never worse than MDPCalib's zero translation; the height above the ground is kept.
    assert translation_error(X_TRUE, res.T_cam_lidar) <= np.linalg.norm(X_TRUE[:3, 3]) + 1e-9
    n_c = res.T_cam_lidar[:3, :3] @ gl.normal
    assert res.T_cam_lidar[:3, 3] @ n_c == pytest.approx(X_TRUE[:3, 3] @ (X_TRUE[:3, :3] @ gl.normal), abs=0.05)


def test_straight_drive_without_ground_does_not_claim_translation():
    rng = np.random.default_rng(6)
    lidar = _drive(30, rng, "straight")
    cam = _camera_poses(lidar, X_TRUE, 0.8, rng, rot_noise=np.deg2rad(0.02), trans_noise=0.003)
    res = hand_eye(cam, lidar)
    assert any("nearly straight" in w for w in res.warnings)
    assert np.allclose(res.T_cam_lidar[:3, 3], 0.0, atol=1e-6) or not res.translation_observable
    assert translation_error(X_TRUE, res.T_cam_lidar) <= np.linalg.norm(X_TRUE[:3, 3]) + 0.02
    # The driving direction is still seen by both sensors: forward maps to forward.
    fwd_c = res.T_cam_lidar[:3, :3] @ np.array([1.0, 0, 0])
    assert np.rad2deg(np.arccos(fwd_c @ (X_TRUE[:3, :3] @ np.array([1.0, 0, 0])))) < 1.0
    assert any("weakly determined" in w for w in res.warnings)


def test_inconsistent_motions_are_flagged():
    rng = np.random.default_rng(8)
    lidar = _drive(30, rng, "diverse")
    cam = _camera_poses(lidar, X_TRUE, 1.0, rng)
    # A camera trajectory unrelated to the LiDAR's (a failed SfM): independent random rotations.
    for k in range(len(cam)):
        cam[k][:3, :3] = rotvec_to_matrix(rng.normal(scale=1.0, size=3))
    res = hand_eye(cam, lidar)
    assert any("do not agree" in w for w in res.warnings)


def test_absurd_translation_is_reset_to_zero():
    rng = np.random.default_rng(9)
    lidar = _drive(30, rng, "straight")
    x_far = make_pose(X_TRUE[:3, :3], [0.0, 0.0, 0.0])
    cam = _camera_poses(lidar, x_far, 0.8, rng, trans_noise=0.002)
    gc, gl = _ground(x_far, 0.8, rng, noise_h=0.0)
    gc = GroundPlane(gc.normal, gc.height + 6.0 / 0.8)  # a road plane 6 m off: wrong SfM points
    res = hand_eye(cam, lidar, gc, gl)
    assert np.linalg.norm(res.T_cam_lidar[:3, 3]) < 1e-9
    assert any("no rig" in w and w.startswith(TRANSLATION_RESET) for w in res.warnings)


def test_straight_drive_without_ground_takes_the_roll_from_the_mounting():
    rng = np.random.default_rng(12)
    lidar = _drive(30, rng, "straight")
    cam = _camera_poses(lidar, X_TRUE, 0.8, rng, rot_noise=np.deg2rad(0.02), trans_noise=0.003)
    res = hand_eye(cam, lidar, level_rows_up=np.array([0.0, 0.0, 1.0]))
    assert any("usual mounting" in w for w in res.warnings)
    # X_TRUE's rows are 0.6 deg off level; the travel direction pins the other two axes.
    assert rotation_error_deg(X_TRUE, res.T_cam_lidar) < 1.5
    # From a start rolled the wrong way up too: the up side is chosen, not the nearest root.
    flipped = [make_pose(c[:3, :3] @ rotvec_to_matrix([0, 0, np.pi * 0.9]), c[:3, 3]) for c in cam]
    res_f = hand_eye(np.array(flipped), lidar, level_rows_up=np.array([0.0, 0.0, 1.0]))
    up_c = res_f.T_cam_lidar[:3, :3] @ np.array([0.0, 0.0, 1.0])
    assert up_c[1] < -0.95  # the LiDAR's up is the camera's -y: image rows level, right way up
    # With the road plane seen by both, the data decide and the assumption is not made.
    gc, gl = _ground(X_TRUE, 0.8, rng)
    res_g = hand_eye(cam, lidar, gc, gl, level_rows_up=np.array([0.0, 0.0, 1.0]))
    assert not any("usual mounting" in w for w in res_g.warnings)


def test_consistent_frames_cut_a_reconstruction_that_breaks():
    rng = np.random.default_rng(13)
    lidar = _drive(20, rng, "straight")
    cam = _camera_poses(lidar, X_TRUE, 0.3, rng, rot_noise=np.deg2rad(0.02), trans_noise=0.003)
    assert len(consistent_frames(cam, lidar)) == 20
    broken = cam.copy()
    for k in range(7, 20):  # from frame 7 on the camera turns 3 deg a step (the LiDAR does not)
        broken[k] = make_pose(broken[k][:3, :3] @ rotvec_to_matrix([0, np.deg2rad(3.0) * (k - 6), 0]), broken[k][:3, 3])
    assert consistent_frames(broken, lidar).tolist() == list(range(7))
    # A model whose steps change length against the LiDAR's (a wrong scale part-way) is cut too.
    stretched = cam.copy()
    stretched[12:, :3, 3] = stretched[11, :3, 3] + 2.0 * (stretched[12:, :3, 3] - stretched[11, :3, 3])
    assert consistent_frames(stretched, lidar).tolist() == list(range(12))


def test_a_model_whose_scale_jumps_is_cut_though_its_rotations_agree():
    from camlidar.init.initialize import judge_cut

    rng = np.random.default_rng(14)
    lidar = _drive(20, rng, "turns")
    cam = _camera_poses(lidar, X_TRUE, 0.3, rng, rot_noise=np.deg2rad(0.02), trans_noise=0.003)
    # From frame 6 on the model's steps are half as long (a scale jump, as SfM left on the
    # simulated roof-rig drives): every rotation still agrees.
    jumped = cam.copy()
    jumped[6:, :3, 3] = jumped[5, :3, 3] + 0.5 * (jumped[6:, :3, 3] - jumped[5, :3, 3])
    run = consistent_frames(jumped, lidar)
    assert run.tolist() == list(range(5, 20))
    first, keep, rep = judge_cut(jumped, lidar, len(run))
    assert first.diagnostics["rotation_residual_deg_median"] < 1.0  # the rotations do not show it
    assert rep["scale_break"] and not keep
    # A model bent a little everywhere (a wrong lens: every step turned 0.4 deg too far), whose
    # longest agreeing run is short, is kept whole as before.
    bent = cam.copy()
    for k in range(1, 20):
        bent[k] = make_pose(bent[k][:3, :3] @ rotvec_to_matrix([0, np.deg2rad(0.4) * k, 0]), bent[k][:3, 3])
    run_b = consistent_frames(bent, lidar)
    assert len(run_b) < 20
    _, keep_b, rep_b = judge_cut(bent, lidar, len(run_b))
    assert keep_b and not rep_b["scale_break"]
