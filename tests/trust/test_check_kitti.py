"""`camlidar check` on the real KITTI drive 0009 with its ground truth, and with it perturbed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from camlidar.cli import main
from camlidar.data.kitti import load_ground_truth
from camlidar.geometry.camera import Camera
from camlidar.trust.edge_probe import perturbed

pytestmark = [pytest.mark.slow, pytest.mark.shared]


@pytest.fixture(scope="module")
def drive_0009(kitti_day: Path) -> Path:
    d = kitti_day / "2011_09_26_drive_0009_sync"
    if not d.is_dir():
        pytest.skip("drive 0009 is not in ../shared")
    return d


def test_check_says_good_for_the_ground_truth_and_failed_for_half_a_degree_5_cm_3_percent(
        kitti_day: Path, drive_0009: Path, tmp_path: Path, capsys):
    gt = load_ground_truth(f"kitti:{kitti_day}:image_02")
    gt.extras = {}
    gt.save(tmp_path / "gt.yaml")
    # 26 frames: on 17 (0:51:3, 1:51:3, 2:51:3) the probe's maximum at the truth moves by about
    # a contour pixel with the frame set and with the hidden contours left out or not (forward
    # 2.4-7.2 cm), and on one of those six the verdict with it (2-sigma bound 5.2 cm, limit 5).
    assert main(["check", str(drive_0009), "--calibration", str(tmp_path / "gt.yaml"), "--out",
                 str(tmp_path / "a"), "--frames", "0:51:2"]) == 0
    doc = yaml.safe_load((tmp_path / "a" / "check.yaml").read_text())
    assert doc["verdict"]["status"] == "good", doc["verdict"]
    assert doc["estimated_error"]["reprojection_px"] < 3.0
    assert doc["estimated_error"]["rotation_deg"] < 0.3
    assert (tmp_path / "a" / "check.jpg").stat().st_size > 10_000
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("verdict: good")

    delta = np.r_[np.deg2rad([0.3, -0.3, 0.24]), [0.03, -0.03, 0.03], 0.03]  # 0.49 deg, 5.2 cm, 3 %
    perturbed(gt, delta).save(tmp_path / "moved.yaml")
    assert main(["check", str(drive_0009), "--calibration", str(tmp_path / "moved.yaml"), "--out",
                 str(tmp_path / "b"), "--frames", "0:51:3"]) == 3
    doc = yaml.safe_load((tmp_path / "b" / "check.yaml").read_text())
    assert doc["verdict"]["status"] == "failed"
    assert doc["estimated_error"]["reprojection_px"] > 8.0
    assert abs(doc["offset_to_edge_optimum"]["focal_percent"] - 3.0) < 1.0
    # An existing check is not overwritten without --force, and the refusal is one line.
    capsys.readouterr()
    assert main(["check", str(drive_0009), "--calibration", str(tmp_path / "moved.yaml"), "--out",
                 str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0]


def test_check_refuses_a_calibration_of_another_image_size_in_one_line(kitti_day: Path, drive_0009: Path,
                                                                      tmp_path: Path, capsys):
    gt = load_ground_truth(f"kitti:{kitti_day}:image_02")
    gt.extras = {}
    gt.camera = Camera(700.0, 700.0, 640.0, 360.0, width=1280, height=720)
    gt.save(tmp_path / "other.yaml")
    assert main(["check", str(drive_0009), "--calibration", str(tmp_path / "other.yaml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "1280x720" in err[0] and "1242x375" in err[0]


def test_the_translation_a_straight_drive_cannot_give_is_found_on_the_edges(kitti_day: Path, drive_0009: Path):
    from camlidar.data.calibration import Calibration
    from camlidar.data.kitti import open_kitti_raw
    from camlidar.geometry.transforms import make_pose
    from camlidar.trust.edge_probe import prepare, search_translation

    gt = load_ground_truth(f"kitti:{kitti_day}:image_02")
    drive = open_kitti_raw(drive_0009)
    idx = range(0, 51, 5)
    frames = prepare([drive[i].load_image() for i in idx], [drive[i].load_points() for i in idx])
    zero = Calibration(gt.camera, make_pose(gt.T_cam_lidar[:3, :3], np.zeros(3)))  # 29 cm off
    moved, info = search_translation(frames, zero, ["tx", "ty", "tz"])
    assert np.linalg.norm(moved.T_cam_lidar[:3, 3] - gt.T_cam_lidar[:3, 3]) < 0.08, info
    assert np.allclose(moved.T_cam_lidar[:3, :3], gt.T_cam_lidar[:3, :3]) and moved.camera == gt.camera
    assert info["score_after"] > info["score_before"]
    # Only the components asked for move.
    only_y, _ = search_translation(frames, zero, ["ty"])
    assert only_y.T_cam_lidar[0, 3] == 0.0 and only_y.T_cam_lidar[2, 3] == 0.0 and only_y.T_cam_lidar[1, 3] != 0.0
