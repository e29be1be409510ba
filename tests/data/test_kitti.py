"""KITTI readers: calibration chains, drives, odometry/object files, ground-truth specs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camlidar.data.calibration import Calibration
from camlidar.data.kitti import (
    camera_index,
    kitti_raw_calibration,
    load_ground_truth,
    open_kitti_raw,
    parse_kitti_time,
    read_object_calib,
    read_odometry_calib,
)
from camlidar.errors import InputError
from camlidar.geometry.transforms import invert, transform_points

DRIVE = "2011_09_26_drive_0000_sync"


def _calib_text(path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        k, _, v = line.partition(":")
        try:
            out[k] = np.array([float(x) for x in v.split()])
        except ValueError:
            pass
    return out


def test_raw_and_rectified_chains_agree(kitti_day):
    raw = kitti_raw_calibration(kitti_day, "image_02", rectified=False)
    rect = kitti_raw_calibration(kitti_day, "image_02", rectified=True)
    # The same physical camera: its optical centre in the LiDAR frame from both chains.
    c_raw = invert(raw.T_cam_lidar)[:3, 3]
    c_rect = invert(rect.T_cam_lidar)[:3, 3]
    d_centre = np.linalg.norm(c_raw - c_rect)
    # Points in a common frame: the two camera frames differ by a rotation only (rectification),
    # so rays from the camera to points 5-50 m away should coincide once both are in the LiDAR frame.
    rng = np.random.default_rng(0)
    pts = rng.uniform([5, -10, -2], [50, 10, 2], (1000, 3))
    x_raw = transform_points(raw.T_cam_lidar, pts)
    x_rect = transform_points(rect.T_cam_lidar, pts)
    depth_diff = np.abs(np.linalg.norm(x_raw, axis=1) - np.linalg.norm(x_rect, axis=1)).max()
    print(f"KITTI camera 02 raw vs rectified chain: camera centres {1000 * d_centre:.3f} mm apart, "
          f"range to points differs by at most {1000 * depth_diff:.3f} mm")
    assert d_centre < 3e-3
    assert depth_diff <= d_centre + 1e-12
    # The exact split of P_rect (t_b = K^-1 P[:, 3]) is what makes them agree this well; the
    # shortcut t_b = (P03/fx, P13/fy, P23) drops the cx*tz, cy*tz terms and moves the camera.
    c2c = _calib_text(kitti_day / "calib_cam_to_cam.txt")
    p = c2c["P_rect_02"].reshape(3, 4)
    shortcut = rect.T_cam_lidar.copy()
    exact_tb = np.linalg.solve(p[:, :3], p[:, 3])
    shortcut[:3, 3] += np.array([p[0, 3] / p[0, 0], p[1, 3] / p[1, 1], p[2, 3]]) - exact_tb
    d_short = np.linalg.norm(c_raw - invert(shortcut)[:3, 3])
    print(f"  (with the shortcut t_b the centres would be {1000 * d_short:.3f} mm apart)")
    assert d_centre < 1e-3 < 2e-3 < d_short
    # Rectification rotates the camera by a small angle (R_rect_00 R_02^T): about 1 degree here.
    r_rel = rect.T_cam_lidar[:3, :3] @ raw.T_cam_lidar[:3, :3].T
    angle = math.degrees(math.acos(np.clip((np.trace(r_rel) - 1) / 2, -1, 1)))
    assert 0.1 < angle < 2.0


def test_rectified_calibration_reproduces_p_rect(kitti_day):
    """pixel ~ P_rect_02 R_rect_00 [R|T] X_velo, exactly (the exact split of P_rect into K [I|t])."""
    c2c = _calib_text(kitti_day / "calib_cam_to_cam.txt")
    v2c = _calib_text(kitti_day / "calib_velo_to_cam.txt")
    tr = np.eye(4)
    tr[:3, :3] = v2c["R"].reshape(3, 3)
    tr[:3, 3] = v2c["T"]
    r_rect = np.eye(4)
    r_rect[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    rng = np.random.default_rng(1)
    pts = rng.uniform([5, -10, -2], [60, 10, 2], (500, 3))
    for cam in ("image_00", "image_01", "image_02", "image_03"):
        s = cam[-2:]
        proj = (c2c[f"P_rect_{s}"].reshape(3, 4) @ r_rect @ tr @ np.c_[pts, np.ones(len(pts))].T).T
        ref = proj[:, :2] / proj[:, 2:]
        calib = kitti_raw_calibration(kitti_day, cam)
        uv, valid = calib.camera.project(transform_points(calib.T_cam_lidar, pts))
        # Only the re-orthonormalisation of the 7-digit rotations separates the two.
        assert valid.all() and np.abs(uv - ref).max() < 1e-3, cam
        assert (calib.camera.width, calib.camera.height) == (1242, 375)


def test_raw_calibration_fields(kitti_day):
    calib = kitti_raw_calibration(kitti_day, "image_02", rectified=False)
    cam = calib.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (959.791, 956.9251, 696.0217, 224.1806)
    assert cam.distortion == (-0.3691481, 0.1968681, 0.001353473, 0.0005677587, -0.06770705)
    assert (cam.width, cam.height) == (1392, 512)
    r = calib.T_cam_lidar[:3, :3]
    assert np.abs(r @ r.T - np.eye(3)).max() < 1e-14
    # Camera 00 raw is the velo-to-cam transform itself.
    c0 = kitti_raw_calibration(kitti_day, 0, rectified=False)
    v2c = _calib_text(kitti_day / "calib_velo_to_cam.txt")
    assert np.abs(c0.T_cam_lidar[:3, 3] - v2c["T"]).max() < 1e-15
    assert np.abs(c0.T_cam_lidar[:3, :3] - v2c["R"].reshape(3, 3)).max() < 1e-6


def test_drive_reads_50_frames_in_time_order(kitti_day):
    drive = open_kitti_raw(kitti_day / DRIVE)
    assert len(drive) == 50 and drive.layout == "kitti_raw"
    t_img = np.array([f.image_time for f in drive])
    t_scan = np.array([f.scan_time for f in drive])
    assert np.all(np.diff(t_img) > 0) and np.all(np.diff(t_scan) > 0)
    assert np.abs(np.diff(t_img) - 0.1).max() < 1e-6  # nominal 10 Hz
    assert [f.image_path.stem for f in drive] == [f.scan_path.stem for f in drive]
    assert drive.image_size() == (1242, 375)
    scan = drive[0].load_scan()
    assert scan.shape[1] == 4 and len(scan) > 100_000
    assert drive[0].load_image().shape == (375, 1242, 3)
    # The generic entry point dispatches here.
    from camlidar.data.dataset import open_dataset

    assert len(open_dataset(kitti_day / DRIVE, camera="image_02")) == 50


def test_wrong_camera_name_lists_the_cameras(kitti_day):
    for bad in ("image_03", "image_7", "left"):
        with pytest.raises(InputError) as info:
            open_kitti_raw(kitti_day / DRIVE, camera=bad)
        msg = str(info.value)
        assert "cameras present: image_02" in msg and bad in msg and "\n" not in msg


def test_other_day_and_object_calibrations(shared_data):
    day = shared_data / "kitti_raw_0928"
    if not day.is_dir():
        pytest.skip("kitti_raw_0928 not present")
    c = kitti_raw_calibration(day, "image_00")  # calibration/ subfolder
    assert c.camera.fx > 0 and c.camera.distortion == (0.0,) * 5
    obj = shared_data / "kitti_single" / "object" / "training" / "calib" / "000000.txt"
    calib = read_object_calib(obj)
    assert (calib.camera.width, calib.camera.height) == (1224, 370)  # from ../image_2/000000.png
    # Reproduces P2 R0_rect Tr_velo_to_cam.
    d = _calib_text(obj)
    tr = np.eye(4)
    tr[:3] = d["Tr_velo_to_cam"].reshape(3, 4)
    r0 = np.eye(4)
    r0[:3, :3] = d["R0_rect"].reshape(3, 3)
    pts = np.random.default_rng(2).uniform([5, -10, -2], [60, 10, 2], (300, 3))
    proj = (d["P2"].reshape(3, 4) @ r0 @ tr @ np.c_[pts, np.ones(300)].T).T
    uv, _ = calib.camera.project(transform_points(calib.T_cam_lidar, pts))
    assert np.abs(uv - proj[:, :2] / proj[:, 2:]).max() < 1e-3


def test_odometry_calib(tmp_path):
    # An odometry calib.txt (sequence 00's values), with a sibling image_2 folder.
    p_rows = {
        "P0": [718.856, 0, 607.1928, 0, 0, 718.856, 185.2157, 0, 0, 0, 1, 0],
        "P1": [718.856, 0, 607.1928, -386.1448, 0, 718.856, 185.2157, 0, 0, 0, 1, 0],
        "P2": [718.856, 0, 607.1928, 45.38225, 0, 718.856, 185.2157, -0.1130887, 0, 0, 1, 0.003779761],
        "P3": [718.856, 0, 607.1928, -337.2877, 0, 718.856, 185.2157, 2.369057, 0, 0, 1, 0.004915215],
        "Tr": [4.276802e-04, -9.999672e-01, -8.084491e-03, -1.198459e-02, -7.210626e-03, 8.081198e-03,
               -9.999413e-01, -5.403984e-02, 9.999738e-01, 4.859485e-04, -7.206933e-03, -2.921968e-01],
    }
    seq = tmp_path / "sequences" / "00"
    (seq / "image_2").mkdir(parents=True)
    import cv2

    cv2.imwrite(str(seq / "image_2" / "000000.png"), np.zeros((376, 1241, 3), np.uint8))
    (seq / "calib.txt").write_text("".join(f"{k}: {' '.join(map(str, v))}\n" for k, v in p_rows.items()))
    calib = read_odometry_calib(seq / "calib.txt", camera=2)
    assert (calib.camera.width, calib.camera.height) == (1241, 376)
    tr = np.eye(4)
    tr[:3] = np.array(p_rows["Tr"]).reshape(3, 4)
    pts = np.random.default_rng(3).uniform([5, -10, -2], [60, 10, 2], (300, 3))
    proj = (np.array(p_rows["P2"]).reshape(3, 4) @ tr @ np.c_[pts, np.ones(300)].T).T
    uv, _ = calib.camera.project(transform_points(calib.T_cam_lidar, pts))
    assert np.abs(uv - proj[:, :2] / proj[:, 2:]).max() < 1e-3
    spec = load_ground_truth(f"kitti-odometry:{seq / 'calib.txt'}:0")
    assert spec.camera.fx == 718.856 and np.abs(spec.T_cam_lidar[:3, 3] - tr[:3, 3]).max() < 1e-6
    # A missing field names the file and the key.
    (seq / "calib.txt").write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(InputError, match="calib.txt: missing field 'P2'"):
        read_odometry_calib(seq / "calib.txt", camera=2)


def test_ground_truth_specs(kitti_day, tmp_path):
    rect = load_ground_truth(f"kitti:{kitti_day}:image_02")
    assert rect.camera.fx == 721.5377 and rect.camera.distortion == (0.0,) * 5
    assert np.array_equal(load_ground_truth(f"kitti:{kitti_day}").T_cam_lidar, rect.T_cam_lidar)
    # A drive folder works too (its parent holds the calibration).
    assert np.array_equal(load_ground_truth(f"kitti:{kitti_day / DRIVE}:image_02").T_cam_lidar, rect.T_cam_lidar)
    raw = load_ground_truth(f"kitti:{kitti_day}:image_03:raw")
    assert raw.camera.width == 1392 and not raw.camera.is_plausible()
    p = tmp_path / "gt.yaml"
    rect.save(p)
    again = load_ground_truth(p)
    assert again.camera == rect.camera and np.abs(again.T_cam_lidar - rect.T_cam_lidar).max() < 1e-15
    with pytest.raises(InputError, match="calib_cam_to_cam.txt"):
        load_ground_truth(f"kitti:{tmp_path}:image_02")
    with pytest.raises(InputError, match="not a KITTI camera name|no camera"):
        load_ground_truth(f"kitti:{kitti_day}:image_07")


def test_malformed_kitti_files(tmp_path):
    (tmp_path / "calib_cam_to_cam.txt").write_text("calib_time: today\nK_02: 1 2 3\n")
    (tmp_path / "calib_velo_to_cam.txt").write_text("R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n")
    with pytest.raises(InputError, match="calib_cam_to_cam.txt: missing field 'S_02'"):
        kitti_raw_calibration(tmp_path, "image_02", rectified=False)
    (tmp_path / "calib_cam_to_cam.txt").write_text("S_02: 10 10\nK_02: 1 2 3\n")
    with pytest.raises(InputError, match="calib_cam_to_cam.txt: field 'K_02' must have 9 numbers, got 3"):
        kitti_raw_calibration(tmp_path, "image_02", rectified=False)
    from camlidar.data.formats import to_kitti_text
    from camlidar.geometry.camera import Camera

    c2c, _ = to_kitti_text(Calibration(Camera(500, 500, 320, 240, width=640, height=480), np.eye(4)))
    (tmp_path / "calib_cam_to_cam.txt").write_text(c2c)
    (tmp_path / "calib_velo_to_cam.txt").write_text("R: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(InputError, match="calib_velo_to_cam.txt: missing field 'T'"):
        kitti_raw_calibration(tmp_path, "image_02")
    (tmp_path / "calib_velo_to_cam.txt").write_text("R: 2 0 0 0 1 0 0 0 1\nT: 0 0 0\n")
    with pytest.raises(InputError, match="calib_velo_to_cam.txt: field 'R' is not a rotation matrix"):
        kitti_raw_calibration(tmp_path, "image_02")
    (tmp_path / "calib_velo_to_cam.txt").write_text("R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n")
    # The export holds cameras 00-03 (pykitti needs them): a file without camera 03's lines.
    (tmp_path / "calib_cam_to_cam.txt").write_text("".join(ln + "\n" for ln in c2c.splitlines() if "_03:" not in ln))
    with pytest.raises(InputError, match="has no camera 03"):
        kitti_raw_calibration(tmp_path, "image_03")


def test_names_and_times():
    assert [camera_index(c) for c in ("image_02", "02", "2", 3, "P1", "cam0")] == [2, 2, 2, 3, 1, 0]
    with pytest.raises(ValueError):
        camera_index("image_04")
    t0 = parse_kitti_time("2011-09-26 13:02:25.964389546")
    t1 = parse_kitti_time("2011-09-26 13:02:26.068751456")
    assert t1 - t0 == pytest.approx(0.10436191, abs=1e-6)
    assert parse_kitti_time("1970-01-01 00:00:01") == 1.0
    with pytest.raises(ValueError):
        parse_kitti_time("13:02:25")


def test_synthetic_drive_and_timestamp_errors(tmp_path):
    drive = tmp_path / "2011_01_01" / "2011_01_01_drive_0001_sync"
    for sub in ("image_00/data", "image_02/data", "velodyne_points/data"):
        (drive / sub).mkdir(parents=True)
    import cv2

    from camlidar.data.drive import write_scan

    for i in range(3):
        cv2.imwrite(str(drive / "image_02" / "data" / f"{i:010d}.png"), np.zeros((4, 6, 3), np.uint8))
        write_scan(drive / "velodyne_points" / "data" / f"{i:010d}.bin", np.ones((5, 4), np.float32))
    drv = open_kitti_raw(drive, "image_02")
    assert len(drv) == 3 and [f.image_time for f in drv] == [0.0, 0.1, 0.2]  # nominal 10 Hz from the names
    (drive / "image_02" / "timestamps.txt").write_text("2011-01-01 10:00:00.5\n2011-01-01 10:00:00.6\nbad\n")
    with pytest.raises(InputError, match="timestamps.txt: line 3"):
        open_kitti_raw(drive, "image_02")
    with pytest.raises(InputError, match="no image/scan pairs"):
        open_kitti_raw(drive, "image_00")  # present, but its data/ is empty


def test_drive_0009_times_its_points_between_sweep_start_and_end(kitti_day):
    drive_dir = kitti_day / "2011_09_26_drive_0009_sync"
    if not drive_dir.is_dir():
        pytest.skip("drive 0009 is not in ../shared")
    drive = open_kitti_raw(drive_dir)
    f = drive[5]
    start, end = f.sweep_span
    assert 0.100 < end - start < 0.106 and start < f.scan_time < end
    # The camera is triggered by the Velodyne facing forward: exposure at the scan's timestamp.
    assert f.image_time == f.scan_time
    pts, t = f.load_raw()
    assert t.min() == pytest.approx(start - f.scan_time, abs=2e-3)
    assert t.max() == pytest.approx(end - f.scan_time, abs=2e-3)
    ahead = (pts[:, 0] > 5) & (np.abs(pts[:, 1]) < 0.2)
    assert np.abs(t[ahead]).max() < 0.002  # facing forward at the timestamp
