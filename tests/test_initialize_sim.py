"""End to end: `camlidar initialize` on a small simulated drive (SfM included, so slow)."""

from __future__ import annotations

import json

import pytest

from camlidar.data.calibration import Calibration
from camlidar.metrics import rotation_error_deg, translation_error


@pytest.mark.slow
def test_initialize_cli_on_a_small_simulated_turning_drive(tmp_path):
    from camlidar.cli import main
    from camlidar.sim.drive import camera_preset, simulate_drive

    cam = camera_preset("pinhole").scaled(0.6)
    drive = simulate_drive(tmp_path / "sim", frames=24, seed=0, camera=cam, lidar="vlp32", trajectory="turns",
                           progress=False)
    out = tmp_path / "init"
    assert main(["initialize", str(drive), "--out", str(out), "--frames", "16"]) == 0
    est = Calibration.load(out / "initial.yaml")
    gt = Calibration.load(drive / "ground_truth.yaml")
    report = json.loads((out / "initialize.json").read_text())
    assert report["sfm"]["registered"] >= 12
    assert set(report["stage_times_s"]) >= {"LiDAR odometry", "structure-from-motion", "hand-eye"}
    # The focal length from the LiDAR's turns starts SfM; the surface bundle adjustment then
    # fixes focal length, rotation and translation (a hand-eye alone was 61 cm off here).
    assert abs(report["focal_from_turns"]["focal_px"] / gt.camera.fx - 1) < 0.05
    assert report["structure"]["used"], report["structure"]["warnings"]
    assert abs(est.camera.fx / gt.camera.fx - 1) < 0.02
    assert rotation_error_deg(gt.T_cam_lidar, est.T_cam_lidar) < 2.0
    assert translation_error(gt.T_cam_lidar, est.T_cam_lidar) < 0.25
    # A second run without --force must refuse to overwrite.
    assert main(["initialize", str(drive), "--out", str(out)]) == 2
