"""End to end: `camlidar initialize` on a small simulated drive (SfM included, so slow)."""

from __future__ import annotations

import json

import pytest

from camlidar import params
from camlidar.data.calibration import Calibration
from camlidar.metrics import rotation_error_deg, translation_error


@pytest.fixture(scope="module")
def turning_drive(tmp_path_factory):
    # Deferred: the simulator's imports (trimesh, ~1-3 s).
    from camlidar.sim.drive import camera_preset, simulate_drive

    cam = camera_preset("pinhole").scaled(0.6)
    return simulate_drive(tmp_path_factory.mktemp("turning") / "sim", frames=24, seed=0, camera=cam, lidar="vlp32",
                          trajectory="turns", progress=False)


@pytest.mark.slow
def test_initialize_cli_on_a_small_simulated_turning_drive(turning_drive, tmp_path):
    # Deferred: the CLI's imports (typer, ~0.3 s).
    from camlidar.cli import main

    drive = turning_drive
    out = tmp_path / "init"
    assert main(["initialize", str(drive), "--out", str(out), "--n-frames", "16"]) == 0
    est = Calibration.load(out / "initial.yaml")
    gt = Calibration.load(drive / "ground_truth.yaml")
    report = json.loads((out / "initialize.json").read_text())
    assert report["sfm"]["registered"] >= 12
    assert set(report["stage_times_s"]) >= {"LiDAR odometry", "structure-from-motion", "hand-eye"}
    assert "features_wait_s" in report["sfm"]["timings_s"]  # SIFT ran beside the LiDAR pose refinement
    # ... started after the odometry's first pass on the frames its poses chose, and taken only
    # if those are the frames chosen at the end (here one near-tie differs: 13 for 12).
    sel = report["frame_selection"]
    assert sel["features_from_first_pass"] == (sel["first_pass_indices"] == sel["indices"])
    assert len(sel["first_pass_indices"]) == len(sel["indices"])
    # The focal length from the LiDAR's turns starts SfM; the surface bundle adjustment then
    # fixes focal length, rotation and translation (a hand-eye alone was 61 cm off here).
    assert abs(report["focal_from_turns"]["focal_px"] / gt.camera.fx - 1) < 0.05
    assert report["structure"]["used"], report["structure"]["warnings"]
    assert report["structure"]["dense_tracks"]["features_ahead"]  # extracted during the hand-eye and registration
    assert abs(est.camera.fx / gt.camera.fx - 1) < 0.02
    assert rotation_error_deg(gt.T_cam_lidar, est.T_cam_lidar) < 2.0
    assert translation_error(gt.T_cam_lidar, est.T_cam_lidar) < 0.25
    # A second run without --force must refuse to overwrite.
    assert main(["initialize", str(drive), "--out", str(out)]) == 2


@pytest.mark.slow
def test_calibrate_holds_a_camera_given_alone_and_finds_the_extrinsic_for_it(turning_drive, tmp_path):
    # A camera given without an extrinsic is known (a target calibration, a CameraInfo): SfM maps
    # with it held, the surface adjustment frees only the extrinsic, the refinement keeps it. It
    # used to seed SfM only, whose camera the extrinsic was then found for and paired with the
    # given one (KITTI 0009 re-imaged, its true lens given: 65 cm and 1.4 deg off).
    from camlidar.cli import main

    drive = turning_drive
    gt = Calibration.load(drive / "ground_truth.yaml")
    given, cfg, out = tmp_path / "camera.yaml", tmp_path / "config.yaml", tmp_path / "cal"
    Calibration(gt.camera, None).save(given)
    cfg.write_text("init:\n  n_frames: 16\n")
    rc = main(["calibrate", str(drive), "--out", str(out), "--init", str(given), "--config", str(cfg),
               "--iterations", "1", "--matcher", "edges", "--n-frames", "4"])
    assert rc == 0
    est = Calibration.load(out / "calibration.yaml")
    assert est.camera.params.tolist() == gt.camera.params.tolist()
    log = json.loads((out / "log.json").read_text())
    assert log["initialization"]["camera_held"] and log["initialization"]["sfm"]["strategy"] == "held"
    assert all(a["wall_s"] > 0 for a in log["initialization"]["sfm"]["attempts"])  # each try's time, held too
    assert log["initialization"]["structure"]["used"], log["initialization"]["structure"]["warnings"]
    assert rotation_error_deg(gt.T_cam_lidar, est.T_cam_lidar) < 0.3
    assert translation_error(gt.T_cam_lidar, est.T_cam_lidar) < 0.05
    # Not estimated here, so not given an uncertainty of its own, nor called undetermined.
    assert set(log["assessment"]["held"]) == set(params.INTRINSICS)
    assert not set(log["assessment"]["not_determined"]) & set(params.INTRINSICS)
