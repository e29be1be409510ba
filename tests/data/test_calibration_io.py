"""calibration.yaml: round trips, partial files, and one-line errors for bad files."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import numpy as np
import pytest
import yaml

from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.errors import InputError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import pose_from_rotvec

CAM = Camera(721.5377, 721.5377, 609.5593, 172.854, (-0.1, 0.02, 1e-4, -2e-4, 0.003), 1242, 375)
T = pose_from_rotvec(np.array([1.2, -1.2, 1.2]), np.array([0.06, -0.075, -0.27]))


def write(path, text: str):
    path.write_text(text)
    return path


def test_round_trip(tmp_path):
    calib = Calibration(CAM, T, {"note": "hello", "sigma": {"fx": 0.5}})
    p = tmp_path / "calibration.yaml"
    calib.save(p)
    back = Calibration.load(p)
    assert back.camera == CAM  # exact: floats are written with full precision
    assert np.abs(back.T_cam_lidar - T).max() < 1e-15
    assert back.extras == {"note": "hello", "sigma": {"fx": 0.5}}
    assert Calibration.from_dict(calib.to_dict()).camera == CAM
    # An ordinary file mode, not the private mode of the temporary file.
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".")]  # no temporary left over


def test_partial_files(tmp_path):
    cam_only = tmp_path / "cam.yaml"
    Calibration(CAM, None).save(cam_only)
    back = Calibration.load(cam_only)
    assert back.camera == CAM and back.T_cam_lidar is None
    assert "lidar_to_camera" not in yaml.safe_load(cam_only.read_text())
    with pytest.raises(InputError, match="missing section 'lidar_to_camera'"):
        back.require_complete(str(cam_only))

    ext_only = tmp_path / "ext.yaml"
    Calibration(None, T).save(ext_only)
    back = Calibration.load(ext_only)
    assert back.camera is None and np.abs(back.T_cam_lidar - T).max() < 1e-15
    with pytest.raises(InputError, match="missing section 'camera'"):
        back.require_complete(str(ext_only))
    # Distortion may be left out (a pinhole guess).
    p = write(tmp_path / "pinhole.yaml", "camera: {width: 640, height: 480, fx: 500, fy: 500, cx: 320, cy: 240}\n")
    assert Calibration.load(p).camera.distortion == (0.0,) * 5


GOOD_CAMERA = "camera: {width: 640, height: 480, fx: 500, fy: 500, cx: 320, cy: 240, distortion: [0, 0, 0, 0, 0]}\n"


@pytest.mark.parametrize(
    "text, field",
    [
        ("camera: {width: 640, height: 480, fx: 500, cx: 320, cy: 240}\n", "camera.fy"),
        ("camera: {width: 640, height: 480, fx: 500, fy: abc, cx: 320, cy: 240}\n", "camera.fy"),
        ("camera: {width: 640.5, height: 480, fx: 500, fy: 500, cx: 320, cy: 240}\n", "camera.width"),
        ("camera: {width: 640, height: 480, fx: 500, fy: 500, cx: .nan, cy: 240}\n", "camera.cx"),
        ("camera: {width: 640, height: 480, fx: 500, fy: 500, cx: 320, cy: 240, distortion: [0, 0]}\n",
         "camera.distortion"),
        ("camera: {width: 640, height: 480, fx: -5, fy: 500, cx: 320, cy: 240}\n", "camera.fx"),
        ("camera: {model: fisheye, width: 640, height: 480, fx: 5, fy: 5, cx: 3, cy: 2}\n", "camera.model"),
        ("camera: [1, 2]\n", "camera"),
        (GOOD_CAMERA + "lidar_to_camera: {rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}\n",
         "lidar_to_camera.translation"),
        (GOOD_CAMERA + "lidar_to_camera: {rotation: [[1, 0], [0, 1]], translation: [0, 0, 0]}\n",
         "lidar_to_camera.rotation"),
        (GOOD_CAMERA + "lidar_to_camera: {rotation: [[2, 0, 0], [0, 1, 0], [0, 0, 1]], translation: [0, 0, 0]}\n",
         "lidar_to_camera.rotation"),
        (GOOD_CAMERA + "lidar_to_camera: {rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], translation: [0, x, 0]}\n",
         "lidar_to_camera.translation"),
        ("camera: {width: 640\n", "malformed YAML at line"),
        ("- just\n- a list\n", "expected a YAML mapping"),
        ("", "expected a YAML mapping"),
        ("other: 1\n", "neither a 'camera' nor a 'lidar_to_camera'"),
        ("camera: null\nlidar_to_camera: null\n", "neither a 'camera' nor a 'lidar_to_camera'"),
    ],
)
def test_bad_files_name_the_file_and_the_field(tmp_path, text, field):
    p = write(tmp_path / "bad.yaml", text)
    with pytest.raises(InputError) as info:
        Calibration.load(p)
    msg = str(info.value)
    assert msg.startswith(str(p) + ":")
    assert field in msg
    assert "\n" not in msg


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        Calibration.load(tmp_path / "nope.yaml")
    p = tmp_path / "bin.yaml"
    p.write_bytes(b"\xff\xfe\x00\x81" * 10)
    with pytest.raises(InputError, match="bin.yaml"):
        Calibration.load(p)


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path, monkeypatch):
    p = tmp_path / "out.yaml"
    atomic_write_text(p, "old\n")

    def boom(*_a, **_k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        atomic_write_text(p, "new\n")
    assert p.read_text() == "old\n"
    assert [f.name for f in tmp_path.iterdir()] == ["out.yaml"]


def test_cli_inspect_bad_file_one_line_no_traceback(tmp_path):
    bad = write(tmp_path / "bad.yaml", "camera: {width: 640, height: 480, fx: 500, cx: 320, cy: 240}\n")
    r = subprocess.run([sys.executable, "-m", "camlidar.cli", "inspect", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "bad.yaml" in lines[0] and "camera.fy" in lines[0]
    assert "Traceback" not in r.stderr + r.stdout


def test_cli_inspect_good_file(tmp_path, capsys):
    from camlidar.cli import main

    p = tmp_path / "calibration.yaml"
    Calibration(CAM, T).save(p)
    assert main(["inspect", str(p)]) == 0
    out = capsys.readouterr().out
    assert "fx=721.538" in out and "plausible" in out and "lidar_to_camera" in out


@pytest.mark.parametrize("args", [["bogus"], ["convert", "x.yaml"], ["inspect"]])
def test_cli_usage_errors_exit_2_without_traceback(args, capsys):
    from camlidar.cli import main

    assert main(args) == 2
    err = capsys.readouterr().err
    assert "Error" in err and "Traceback" not in err
