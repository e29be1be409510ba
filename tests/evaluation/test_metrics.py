"""The paper's error measures, and the pixel effect of a 1σ, on cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camlidar.data.calibration import Calibration
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import make_pose, pose_from_rotvec, rotvec_to_matrix
from camlidar.metrics import (
    calibration_errors,
    point_projection_error_px,
    reprojection_error_px,
    rotation_error_deg,
    sigma_pixel_effect,
    translation_error,
)

CAM = Camera(721.5, 721.5, 609.6, 172.9, (-0.05, 0.01, 1e-4, -2e-4, 0.0), 1242, 375)
GT = pose_from_rotvec(np.array([1.2, -1.2, 1.2]), np.array([0.06, -0.075, -0.27]))


def test_translation_error_known_offset():
    est = GT.copy()
    est[:3, 3] += [0.03, -0.04, 0.0]
    assert translation_error(GT, est) == pytest.approx(0.05, abs=1e-15)
    assert translation_error(GT, GT) == 0.0
    # A pure rotation about the camera origin leaves t(T_gt^-1 T_est) unchanged at zero.
    rot_only = make_pose(rotvec_to_matrix([0, 0.01, 0]) @ GT[:3, :3], GT[:3, 3])
    assert translation_error(GT, rot_only) == pytest.approx(0.0, abs=1e-15)


def test_rotation_error_known_offset():
    for deg in (0.0, 1e-6, 0.1, 1.0, 45.0, 179.0):
        axis = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
        d = rotvec_to_matrix(axis * math.radians(deg))
        est_right = make_pose(GT[:3, :3] @ d, GT[:3, 3])
        est_left = make_pose(d @ GT[:3, :3], GT[:3, 3])
        assert rotation_error_deg(GT, est_right) == pytest.approx(deg, abs=1e-9)
        assert rotation_error_deg(GT, est_left) == pytest.approx(deg, abs=1e-9)  # angles are conjugation-invariant
        assert rotation_error_deg(GT[:3, :3], est_right[:3, :3]) == pytest.approx(deg, abs=1e-9)
    # The shortest arc: 190 degrees one way is 170 the other.
    d = rotvec_to_matrix(np.array([0, 0, math.radians(190)]))
    assert rotation_error_deg(GT, make_pose(GT[:3, :3] @ d, GT[:3, 3])) == pytest.approx(170.0, abs=1e-9)


def test_reprojection_error_identical_and_shifted():
    assert reprojection_error_px(CAM, CAM) == pytest.approx(0.0, abs=1e-9)
    for shift in (0.5, 3.0, -7.25):
        est = Camera(CAM.fx, CAM.fy, CAM.cx + shift, CAM.cy, CAM.distortion, CAM.width, CAM.height)
        assert reprojection_error_px(CAM, est) == pytest.approx(abs(shift), abs=1e-9)
    # A focal-length error: the pixel error grows linearly from the principal point.
    est = Camera(CAM.fx * 1.01, CAM.fy * 1.01, CAM.cx, CAM.cy, CAM.distortion, CAM.width, CAM.height)
    uv = CAM.pixel_grid(4.0)
    rays = CAM.unproject(uv)
    ref = np.median(np.linalg.norm(est.project(rays)[0] - uv, axis=1))
    assert reprojection_error_px(CAM, est) == pytest.approx(ref, rel=1e-12)
    assert 0.005 * 200 < ref < 0.01 * 800


def test_reprojection_error_of_a_folding_estimate_is_inf():
    bad = Camera(CAM.fx, CAM.fy, CAM.cx, CAM.cy, (-2.0, 0.0, 0, 0, 0), CAM.width, CAM.height)
    assert math.isinf(reprojection_error_px(CAM, bad))


def test_calibration_errors_report_units():
    est_t = GT.copy()
    est_t[:3, 3] += [0.0, 0.0, 0.02]
    est_t[:3, :3] = rotvec_to_matrix([math.radians(0.5), 0, 0]) @ est_t[:3, :3]
    est_cam = Camera(CAM.fx, CAM.fy, CAM.cx, CAM.cy - 2.0, CAM.distortion, CAM.width, CAM.height)
    errs = calibration_errors(Calibration(CAM, GT), Calibration(est_cam, est_t))
    assert errs["translation_cm"] == pytest.approx(2.0, abs=1e-9)
    assert errs["rotation_deg"] == pytest.approx(0.5, abs=1e-9)
    assert errs["reprojection_px"] == pytest.approx(2.0, abs=1e-9)


def test_sigma_pixel_effect_matches_pinhole_geometry():
    cam = Camera(500.0, 500.0, 319.5, 239.5, width=640, height=480)
    eff = sigma_pixel_effect(cam, {"fx": 2.0, "cx": 0.7, "rx": 0.001, "tz": 0.05})
    # u = fx·x + cx: a σ of fx moves the border pixel farthest from cx by σ·|x|max = 2·319.5/500.
    assert eff["fx"] == pytest.approx(2.0 * 319.5 / 500.0, rel=1e-6)
    assert eff["cx"] == pytest.approx(0.7)
    assert eff["rx"] == pytest.approx(0.5)  # f·σ
    assert eff["tz"] == pytest.approx(500.0 * 0.05 / 10.0)


def test_point_projection_error_sees_the_overlay_not_the_parameters():
    rng = np.random.default_rng(0)
    depth = rng.uniform(5.0, 40.0, 4000)
    rays = CAM.unproject(np.c_[rng.uniform(0, 1241, 4000), rng.uniform(0, 374, 4000)])
    pts_cam = rays / rays[:, 2:3] * depth[:, None]
    gt = Calibration(CAM, GT)
    pts_lidar = (pts_cam - GT[:3, 3]) @ GT[:3, :3]  # X_lidar = R^T (X_cam - t)
    assert np.max(point_projection_error_px(gt, gt, pts_lidar)) == pytest.approx(0.0, abs=1e-6)
    # 10 cm along the camera's x moves a point at depth Z by fx * 0.1 / Z pixels (a pinhole).
    pinhole = Calibration(Camera(CAM.fx, CAM.fy, CAM.cx, CAM.cy, (0.0,) * 5, 1242, 375), GT)
    moved = GT.copy()
    moved[:3, 3] += [0.1, 0.0, 0.0]
    d = point_projection_error_px(pinhole, Calibration(pinhole.camera, moved), pts_lidar)
    inside = pinhole.camera.project(pts_cam, in_image=True)[1]
    assert d.size == inside.sum() > 3500
    assert np.allclose(d, CAM.fx * 0.1 / depth[inside], rtol=1e-6)
    # A yaw of the camera frame with cx and p2 moved to match (p2 takes the perspective's x^2
    # term): 0.5 deg and 7.5 px off in the paper's measures, a fifth of a pixel on the points.
    yaw = math.radians(0.5)
    turned = make_pose(rotvec_to_matrix([0.0, yaw, 0.0]) @ GT[:3, :3], GT[:3, 3])
    k1, k2, p1, p2, k3 = CAM.distortion
    shifted = Camera(CAM.fx, CAM.fy, CAM.cx - CAM.fx * yaw, CAM.cy, (k1, k2, p1, p2 - yaw / 3, k3), 1242, 375)
    assert rotation_error_deg(GT, turned) == pytest.approx(0.5, abs=1e-9)
    assert reprojection_error_px(CAM, shifted) > 7.0
    est = Calibration(shifted, turned)
    d = point_projection_error_px(gt, est, pts_lidar)
    assert np.median(d) < 0.3 and np.max(d) < 1.5
    # With the lens as it was, the same yaw moves them by 4 px.
    assert np.median(point_projection_error_px(gt, Calibration(CAM, turned), pts_lidar)) > 3.0
    # Points behind the camera or outside the true image are not counted.
    assert point_projection_error_px(gt, gt, -pts_lidar).size == 0
    # calibration_errors gives their median where it is given scans, and nothing where none land.
    halves = [pts_lidar[:1500], pts_lidar[1500:]]
    assert calibration_errors(gt, est, scans=halves)["points_px"] == pytest.approx(np.median(d), abs=1e-12)
    assert "points_px" not in calibration_errors(gt, est)
    assert "points_px" not in calibration_errors(gt, est, scans=[-pts_lidar])
