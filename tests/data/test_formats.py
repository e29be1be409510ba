"""Export to OpenCV, ROS camera_info and KITTI, read back; the `camlidar convert` command."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml

from camlidar.data.calibration import Calibration
from camlidar.data.formats import (
    export_calibration,
    read_opencv_yaml,
    read_ros_camera_info,
    to_ros_camera_info,
)
from camlidar.data.kitti import kitti_raw_calibration
from camlidar.errors import CamlidarError, InputError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import matrix_to_quat, pose_from_rotvec, quat_to_matrix

CAM = Camera(959.791, 956.9251, 696.0217, 224.1806, (-0.3691481, 0.1968681, 0.001353473, 0.0005677587, -0.06770705),
             1392, 512)
T = pose_from_rotvec(np.array([1.2, -1.2, 1.2]), np.array([0.057, -0.075, -0.269]))
CALIB = Calibration(CAM, T)


def test_opencv_round_trip_with_cv2_filestorage(tmp_path):
    p = export_calibration(CALIB, "opencv", tmp_path / "cam.yaml")[0]
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    assert np.array_equal(fs.getNode("camera_matrix").mat(), CAM.K)
    assert np.array_equal(fs.getNode("distortion_coefficients").mat().ravel(), CAM.D)
    assert int(fs.getNode("image_width").real()) == 1392 and int(fs.getNode("image_height").real()) == 512
    assert np.array_equal(fs.getNode("T_cam_lidar").mat(), T)
    fs.release()
    back = read_opencv_yaml(p)
    assert back.camera == CAM and np.array_equal(back.T_cam_lidar, T)
    # A camera-only calibration omits the extrinsic.
    p2 = export_calibration(Calibration(CAM, None), "opencv", tmp_path / "cam_only.yaml")[0]
    assert read_opencv_yaml(p2).T_cam_lidar is None


def test_ros_camera_info(tmp_path):
    p = export_calibration(CALIB, "ros", tmp_path / "camera_info.yaml", camera="cam02")[0]
    data = yaml.safe_load(p.read_text())
    assert list(data) == ["image_width", "image_height", "camera_name", "camera_matrix", "distortion_model",
                          "distortion_coefficients", "rectification_matrix", "projection_matrix"]
    assert data["distortion_model"] == "plumb_bob" and data["camera_name"] == "cam02"
    assert data["camera_matrix"]["rows"] == 3 and data["projection_matrix"]["cols"] == 4
    assert np.array_equal(np.reshape(data["rectification_matrix"]["data"], (3, 3)), np.eye(3))
    p_mat = np.reshape(data["projection_matrix"]["data"], (3, 4))
    assert np.array_equal(p_mat[:, :3], CAM.K) and np.array_equal(p_mat[:, 3], np.zeros(3))
    assert read_ros_camera_info(p).camera == CAM
    # The extrinsic as static_transform_publisher arguments: x y z qx qy qz qw camera lidar.
    line = [ln for ln in p.read_text().splitlines() if "static_transform_publisher" in ln][0]
    vals = [float(v) for v in line.split("static_transform_publisher")[1].split()[:7]]
    assert np.abs(np.array(vals[:3]) - T[:3, 3]).max() < 1e-9
    r = quat_to_matrix(np.array([vals[6], *vals[3:6]]))
    assert np.abs(r - T[:3, :3]).max() < 1e-8
    assert matrix_to_quat(r)[0] >= 0
    with pytest.raises(CamlidarError, match="no camera section"):
        to_ros_camera_info(Calibration(None, T))


@pytest.mark.parametrize("camera", ["image_00", "image_02", "image_03"])
def test_kitti_round_trip(tmp_path, camera):
    paths = export_calibration(CALIB, "kitti", tmp_path, camera=camera)
    assert [p.name for p in paths] == ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"]
    raw = kitti_raw_calibration(tmp_path, camera, rectified=False)
    assert np.abs(raw.camera.params - CAM.params).max() < 1e-9
    assert (raw.camera.width, raw.camera.height) == (1392, 512)
    assert np.abs(raw.T_cam_lidar - T).max() < 1e-11
    # The rectified entries describe the undistorted image with the same K.
    rect = kitti_raw_calibration(tmp_path, camera, rectified=True)
    assert np.abs(rect.camera.params[:4] - CAM.params[:4]).max() < 1e-9 and rect.camera.distortion == (0.0,) * 5
    assert np.abs(rect.T_cam_lidar - T).max() < 1e-11


def test_no_overwrite_without_force(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text("keep me\n")
    with pytest.raises(CamlidarError, match="already exists"):
        export_calibration(CALIB, "opencv", p)
    assert p.read_text() == "keep me\n"
    export_calibration(CALIB, "opencv", p, force=True)
    assert read_opencv_yaml(p).camera == CAM
    export_calibration(CALIB, "kitti", tmp_path / "k")
    with pytest.raises(CamlidarError, match="already exists"):
        export_calibration(CALIB, "kitti", tmp_path / "k")
    with pytest.raises(CamlidarError, match="unknown format"):
        export_calibration(CALIB, "xml", tmp_path / "x")
    with pytest.raises(CamlidarError, match="no lidar_to_camera"):
        export_calibration(Calibration(CAM, None), "kitti", tmp_path / "k2")


def test_bad_inputs_to_readers(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("image_width: 640\n")
    with pytest.raises(InputError, match="missing field 'image_height'"):
        read_ros_camera_info(p)
    with pytest.raises(InputError, match="file not found"):
        read_opencv_yaml(tmp_path / "nope.yaml")


def test_cli_convert(tmp_path):
    from camlidar.cli import main

    src = tmp_path / "calibration.yaml"
    CALIB.save(src)
    out = tmp_path / "out.yaml"
    assert main(["convert", str(src), "--to", "opencv", "--out", str(out)]) == 0
    assert read_opencv_yaml(out).camera == CAM
    assert main(["convert", str(src), "--to", "opencv", "--out", str(out)]) == 2  # refuses to overwrite
    assert main(["convert", str(src), "--to", "ros", "--out", str(out), "--force"]) == 0
    assert read_ros_camera_info(out).camera == CAM
    assert main(["convert", str(src), "--to", "kitti", "--out", str(tmp_path / "kitti")]) == 0
    assert np.abs(kitti_raw_calibration(tmp_path / "kitti", "image_02", rectified=False).T_cam_lidar - T).max() < 1e-11
    assert main(["convert", str(tmp_path / "missing.yaml"), "--to", "ros", "--out", str(out), "--force"]) == 2


def test_kitti_export_loads_in_pykitti(tmp_path):
    """pykitti.raw(basedir, date, drive) reads the exported day folder (it needs all four cameras
    and an IMU file): its T_cam2_velo and K_cam2 are the calibration's."""
    import pykitti  # a dev dependency (pyproject): missing, this fails rather than skips
    day = tmp_path / "2011_09_26"
    export_calibration(CALIB, "kitti", day, camera="image_02")
    oxts = day / "2011_09_26_drive_0001_sync" / "oxts"
    (oxts / "data").mkdir(parents=True)
    (oxts / "timestamps.txt").write_text("2011-09-26 13:02:25.964389445\n")
    data = pykitti.raw(str(tmp_path), "2011_09_26", "0001")
    assert np.abs(data.calib.T_cam2_velo - T).max() < 1e-11
    assert np.abs(data.calib.K_cam2 - CAM.K).max() < 1e-9


def test_ros2_launch_and_urdf_give_back_the_extrinsic(tmp_path):
    import ast
    import xml.etree.ElementTree as ET

    from camlidar.geometry.transforms import rotvec_to_matrix

    launch = export_calibration(CALIB, "ros2-launch", tmp_path / "tf.launch.py", camera="cam_front")[0]
    tree = ast.parse(launch.read_text())  # valid Python
    args = next(n for n in ast.walk(tree) if isinstance(n, ast.keyword) and n.arg == "arguments")
    vals = [c.value for c in args.value.elts]
    kv = dict(zip(vals[0::2], vals[1::2]))
    assert kv["--frame-id"] == "cam_front" and kv["--child-frame-id"] == "lidar"
    assert np.abs(np.array([float(kv[k]) for k in ("--x", "--y", "--z")]) - T[:3, 3]).max() < 1e-8
    q = np.array([float(kv[k]) for k in ("--qw", "--qx", "--qy", "--qz")])
    assert np.abs(quat_to_matrix(q) - T[:3, :3]).max() < 1e-8

    urdf = export_calibration(CALIB, "urdf", tmp_path / "joint.urdf", camera="cam_front")[0]
    joint = ET.parse(urdf).getroot().find("joint")
    assert joint.get("type") == "fixed" and joint.find("parent").get("link") == "cam_front"
    origin = joint.find("origin")
    xyz = np.array([float(v) for v in origin.get("xyz").split()])
    roll, pitch, yaw = (float(v) for v in origin.get("rpy").split())
    r = (rotvec_to_matrix(np.array([0, 0, yaw])) @ rotvec_to_matrix(np.array([0, pitch, 0]))
         @ rotvec_to_matrix(np.array([roll, 0, 0])))
    assert np.abs(xyz - T[:3, 3]).max() < 1e-8 and np.abs(r - T[:3, :3]).max() < 1e-8
    with pytest.raises(CamlidarError, match="already exists"):
        export_calibration(CALIB, "urdf", urdf)
