"""Export a :class:`Calibration` to other tools' formats (and read those back).

- OpenCV FileStorage YAML: ``image_width``, ``image_height``, ``camera_matrix`` (3x3),
  ``distortion_coefficients`` (1x5, k1 k2 p1 p2 k3), ``T_cam_lidar`` (4x4, X_cam = T X_lidar);
- ROS ``camera_info`` YAML (camera_calibration_parsers, ``plumb_bob``): the intrinsics only, with
  ``rectification_matrix`` = I and ``projection_matrix`` = [K | 0] (the undistorted image keeps K,
  as :func:`camlidar.geometry.remap.undistort_image` makes it); the extrinsic is added as a comment
  with the matching ``static_transform_publisher`` arguments;
- KITTI raw ``calib_cam_to_cam.txt`` + ``calib_velo_to_cam.txt``: the camera is written as each of
  cameras 00-03 (R_xx = I, T_xx = 0: pykitti reads all four, and fails on a file without them),
  the extrinsic as velo-to-cam, so that :func:`camlidar.data.kitti.kitti_raw_calibration` (raw)
  and ``pykitti.raw`` (``calib.T_camX_velo``, ``calib.K_camX``) read back the same calibration;
  the rectified entries describe the undistorted image with the same K (R_rect = I,
  P_rect = [K | 0]). ``calib_imu_to_velo.txt`` is an identity marked as a placeholder (camlidar
  knows no IMU; pykitti needs the file);
- ROS 2 launch file (``static_transform.launch.py``): a tf2 ``static_transform_publisher`` of
  the LiDAR frame in the camera frame; URDF (``lidar_joint.urdf``): the same as a fixed joint
  (``origin`` xyz + roll-pitch-yaw, child = lidar, parent = the camera).

All files are written atomically and never over an existing file unless ``force``.
"""

from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
import yaml

from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.data.kitti import CAM_TO_CAM, VELO_TO_CAM, camera_index
from camlidar.data.yamlfile import read_yaml_mapping
from camlidar.errors import CamlidarError, InputError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import matrix_to_quat

FORMATS = ("opencv", "ros", "kitti", "ros2-launch", "urdf")
IMU_TO_VELO = "calib_imu_to_velo.txt"


def _need_camera(calib: Calibration, what: str) -> Camera:
    if calib.camera is None:
        raise CamlidarError(f"the calibration has no camera section: cannot write {what}")
    return calib.camera


def _need_extrinsic(calib: Calibration, what: str) -> np.ndarray:
    if calib.T_cam_lidar is None:
        raise CamlidarError(f"the calibration has no lidar_to_camera section: cannot write {what}")
    return calib.T_cam_lidar


# ---------------------------------------------------------------------------- OpenCV
def to_opencv_yaml(calib: Calibration) -> str:
    """OpenCV FileStorage YAML text (written by cv2.FileStorage itself)."""
    fs = cv2.FileStorage("calibration.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    if calib.camera is not None:
        cam = calib.camera
        fs.write("image_width", int(cam.width))
        fs.write("image_height", int(cam.height))
        fs.write("camera_matrix", cam.K)
        fs.write("distortion_coefficients", cam.D.reshape(1, 5))
        fs.write("distortion_model", "plumb_bob")
    if calib.T_cam_lidar is not None:
        fs.writeComment("T_cam_lidar: LiDAR -> camera, X_cam = T_cam_lidar * X_lidar (metres)")
        fs.write("T_cam_lidar", np.asarray(calib.T_cam_lidar, dtype=np.float64))
    return fs.releaseAndGetString()


def read_opencv_yaml(path: str | os.PathLike) -> Calibration:
    """Read what :func:`to_opencv_yaml` writes (camera and/or T_cam_lidar)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error:
        raise InputError(path, "not an OpenCV FileStorage file") from None
    try:
        camera = None
        if not fs.getNode("camera_matrix").empty():
            k = fs.getNode("camera_matrix").mat()
            d_node = fs.getNode("distortion_coefficients")
            d = np.zeros(5) if d_node.empty() else np.asarray(d_node.mat(), dtype=np.float64).ravel()
            if k is None or k.shape != (3, 3):
                raise InputError(path, "field 'camera_matrix' must be a 3x3 matrix")
            if d.size not in (4, 5, 8, 12, 14) or np.any(d[5:] != 0):
                raise InputError(path, f"field 'distortion_coefficients' must be k1 k2 p1 p2 [k3], got {d.size}")
            d = np.concatenate([d[:5], np.zeros(5 - min(d.size, 5))])
            w, h = fs.getNode("image_width"), fs.getNode("image_height")
            if w.empty() or h.empty():
                raise InputError(path, "missing field 'image_width' or 'image_height'")
            camera = Camera(k[0, 0], k[1, 1], k[0, 2], k[1, 2], tuple(d), int(w.real()), int(h.real()))
        t = None
        if not fs.getNode("T_cam_lidar").empty():
            t = fs.getNode("T_cam_lidar").mat()
            if t is None or t.shape != (4, 4):
                raise InputError(path, "field 'T_cam_lidar' must be a 4x4 matrix")
    finally:
        fs.release()
    if camera is None and t is None:
        raise InputError(path, "has neither 'camera_matrix' nor 'T_cam_lidar'")
    return Calibration(camera, t)


# ---------------------------------------------------------------------------- ROS camera_info
def _ros_matrix(rows: int, cols: int, values: np.ndarray) -> dict:
    return {"rows": rows, "cols": cols, "data": [float(v) for v in np.asarray(values).ravel()]}


def to_ros_camera_info(calib: Calibration, camera_name: str = "camera") -> str:
    """ROS camera_info YAML (as camera_calibration_parsers reads and writes it)."""
    cam = _need_camera(calib, "a ROS camera_info file")
    p = np.zeros((3, 4))
    p[:, :3] = cam.K
    data = {
        "image_width": int(cam.width),
        "image_height": int(cam.height),
        "camera_name": str(camera_name),
        "camera_matrix": _ros_matrix(3, 3, cam.K),
        "distortion_model": "plumb_bob",
        "distortion_coefficients": _ros_matrix(1, 5, cam.D),
        "rectification_matrix": _ros_matrix(3, 3, np.eye(3)),
        "projection_matrix": _ros_matrix(3, 4, p),
    }
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=1000)
    if calib.T_cam_lidar is not None:
        t = calib.T_cam_lidar
        q = matrix_to_quat(t[:3, :3])  # w, x, y, z
        args = [*t[:3, 3], q[1], q[2], q[3], q[0]]
        text += (
            "# lidar_to_camera (X_cam = R X_lidar + t), as the pose of the LiDAR frame in the camera frame:\n"
            "# rosrun tf2_ros static_transform_publisher "
            + " ".join(f"{v:.9f}" for v in args)
            + f" {camera_name} lidar\n"
        )
    return text


def read_ros_camera_info(path: str | os.PathLike) -> Calibration:
    """The camera of a ROS camera_info YAML (plumb_bob); no extrinsic."""
    path = Path(path)
    data = read_yaml_mapping(path, "a camera_info file")
    for key in ("image_width", "image_height", "camera_matrix"):
        if key not in data:
            raise InputError(path, f"missing field '{key}'")
    model = data.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise InputError(path, f"field 'distortion_model' is '{model}'; only plumb_bob is supported")
    try:
        k = np.asarray(data["camera_matrix"]["data"], dtype=np.float64).reshape(3, 3)
        d = np.asarray(data.get("distortion_coefficients", {"data": [0] * 5})["data"], dtype=np.float64).ravel()
    except (KeyError, TypeError, ValueError):
        raise InputError(path, "field 'camera_matrix' or 'distortion_coefficients' is malformed") from None
    if d.size > 5 and np.any(d[5:] != 0):
        raise InputError(path, "rational_polynomial terms beyond k3 are not supported")
    d = np.concatenate([d[:5], np.zeros(max(0, 5 - d.size))])
    cam = Camera(k[0, 0], k[1, 1], k[0, 2], k[1, 2], tuple(d), int(data["image_width"]), int(data["image_height"]))
    return Calibration(cam, None)


# ---------------------------------------------------------------------------- KITTI
def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{float(v):.12e}" for v in np.asarray(values, dtype=np.float64).ravel())


def to_kitti_text(calib: Calibration, camera: str | int = "image_02") -> tuple[str, str]:
    """(calib_cam_to_cam.txt, calib_velo_to_cam.txt) texts; see the module docstring."""
    cam = _need_camera(calib, "KITTI calibration files")
    t = _need_extrinsic(calib, "KITTI calibration files")
    idx = camera_index(camera)
    stamp = datetime.now(timezone.utc).strftime("%d-%b-%Y %H:%M:%S")
    p = np.zeros((3, 4))
    p[:, :3] = cam.K
    lines = [f"calib_time: {stamp}", "corner_dist: 0.000000e+00",
             f"note: camlidar calibrated camera {idx:02d}; the other slots repeat it for readers that need all four"]
    for i in range(4):
        s = f"{i:02d}"
        lines += [
            f"S_{s}: {_fmt([cam.width, cam.height])}",
            f"K_{s}: {_fmt(cam.K)}",
            f"D_{s}: {_fmt(cam.D)}",
            f"R_{s}: {_fmt(np.eye(3))}",
            f"T_{s}: {_fmt(np.zeros(3))}",
            f"S_rect_{s}: {_fmt([cam.width, cam.height])}",
            f"R_rect_{s}: {_fmt(np.eye(3))}",
            f"P_rect_{s}: {_fmt(p)}",
        ]
    c2c = "\n".join(lines) + "\n"
    v2c = (
        f"calib_time: {stamp}\nR: {_fmt(t[:3, :3])}\nT: {_fmt(t[:3, 3])}\n"
        f"delta_f: {_fmt([0, 0])}\ndelta_c: {_fmt([0, 0])}\n"
    )
    return c2c, v2c


def imu_to_velo_placeholder() -> str:
    """``calib_imu_to_velo.txt``: identity, said to be a placeholder (pykitti requires the file)."""
    return ("note: placeholder written by camlidar, which does not calibrate an IMU (identity)\n"
            f"R: {_fmt(np.eye(3))}\nT: {_fmt(np.zeros(3))}\n")


# ---------------------------------------------------------------------------- ROS 2 launch, URDF
def rpy_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """URDF's roll, pitch, yaw (fixed axes X, Y, Z: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    r = np.asarray(r, dtype=np.float64)
    pitch = float(np.arcsin(-np.clip(r[2, 0], -1.0, 1.0)))
    if abs(r[2, 0]) < 1.0 - 1e-9:
        roll, yaw = float(np.arctan2(r[2, 1], r[2, 2])), float(np.arctan2(r[1, 0], r[0, 0]))
    else:  # gimbal lock: yaw carries the whole rotation about the vertical
        roll, yaw = 0.0, float(np.arctan2(-r[0, 1], r[1, 1]))
    return roll, pitch, yaw


def to_ros2_launch(calib: Calibration, camera_frame: str = "camera", lidar_frame: str = "lidar") -> str:
    """A ROS 2 Python launch file publishing the LiDAR frame's pose in the camera frame."""
    t = _need_extrinsic(calib, "a ROS 2 launch file")
    q = matrix_to_quat(t[:3, :3])  # w, x, y, z
    args = {"--x": t[0, 3], "--y": t[1, 3], "--z": t[2, 3], "--qx": q[1], "--qy": q[2], "--qz": q[3], "--qw": q[0]}
    arg_lines = "".join(f"                '{k}', '{v:.9f}',\n" for k, v in args.items())
    return (
        "# Written by camlidar: the LiDAR-to-camera calibration (X_cam = R X_lidar + t) as a static transform.\n"
        "from launch import LaunchDescription\n"
        "from launch_ros.actions import Node\n\n\n"
        "def generate_launch_description():\n"
        "    return LaunchDescription([\n"
        "        Node(\n"
        "            package='tf2_ros',\n"
        "            executable='static_transform_publisher',\n"
        "            name='camlidar_lidar_to_camera',\n"
        "            arguments=[\n"
        f"{arg_lines}"
        f"                '--frame-id', '{camera_frame}', '--child-frame-id', '{lidar_frame}',\n"
        "            ],\n"
        "        ),\n"
        "    ])\n"
    )


def to_urdf_joint(calib: Calibration, camera_frame: str = "camera", lidar_frame: str = "lidar") -> str:
    """A URDF fixed joint placing the LiDAR link in the camera link."""
    t = _need_extrinsic(calib, "a URDF joint")
    roll, pitch, yaw = rpy_from_matrix(t[:3, :3])
    xyz = " ".join(f"{v:.9f}" for v in t[:3, 3])
    return (
        "<?xml version=\"1.0\"?>\n"
        "<!-- Written by camlidar: the LiDAR-to-camera calibration (X_cam = R X_lidar + t). -->\n"
        f"<robot name=\"camlidar_calibration\">\n"
        f"  <link name=\"{camera_frame}\"/>\n"
        f"  <link name=\"{lidar_frame}\"/>\n"
        f"  <joint name=\"{camera_frame}_to_{lidar_frame}\" type=\"fixed\">\n"
        f"    <parent link=\"{camera_frame}\"/>\n"
        f"    <child link=\"{lidar_frame}\"/>\n"
        f"    <origin xyz=\"{xyz}\" rpy=\"{roll:.9f} {pitch:.9f} {yaw:.9f}\"/>\n"
        "  </joint>\n"
        "</robot>\n"
    )


# ---------------------------------------------------------------------------- export
def _check_free(paths: list[Path], force: bool) -> None:
    for p in paths:
        if p.exists() and not force:
            raise CamlidarError(f"{p}: already exists (use --force to overwrite)")
        if p.exists() and p.is_dir():
            raise CamlidarError(f"{p}: is a folder, not a file")


def export_calibration(
    calib: Calibration, fmt: str, out: str | os.PathLike, force: bool = False, camera: str = "image_02"
) -> list[Path]:
    """Write ``calib`` as ``fmt`` (opencv | ros | kitti) to ``out``; returns the files written.

    For ``kitti``, ``out`` is a folder that receives calib_cam_to_cam.txt and calib_velo_to_cam.txt.
    """
    fmt = fmt.lower()
    out = Path(out)
    if fmt == "opencv":
        text = to_opencv_yaml(calib)
        _check_free([out], force)
        atomic_write_text(out, text)
        return [out]
    if fmt == "ros":
        text = to_ros_camera_info(calib, camera_name=camera)
        _check_free([out], force)
        atomic_write_text(out, text)
        return [out]
    if fmt == "kitti":
        if out.exists() and not out.is_dir():
            raise CamlidarError(f"{out}: must be a folder for the KITTI format (gets {CAM_TO_CAM}, {VELO_TO_CAM})")
        c2c, v2c = to_kitti_text(calib, camera)
        paths = [out / CAM_TO_CAM, out / VELO_TO_CAM, out / IMU_TO_VELO]
        _check_free(paths, force)
        atomic_write_text(paths[0], c2c)
        atomic_write_text(paths[1], v2c)
        atomic_write_text(paths[2], imu_to_velo_placeholder())
        return paths
    if fmt in ("ros2-launch", "urdf"):
        text = to_ros2_launch(calib, camera) if fmt == "ros2-launch" else to_urdf_joint(calib, camera)
        _check_free([out], force)
        atomic_write_text(out, text)
        return [out]
    raise CamlidarError(f"unknown format '{fmt}' (choose one of: {', '.join(FORMATS)})")

