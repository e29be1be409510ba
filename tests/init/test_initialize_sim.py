"""End to end: `camlidar initialize` on a small simulated drive (SfM included, so slow)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from camlidar import params
from camlidar.config import InitConfig
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.kitti import load_ground_truth
from camlidar.data.reimage import filling_lens, reimage_drive
from camlidar.init.initialize import initialize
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
    # The focal length from the LiDAR's turns starts SfM; the surface bundle adjustment then
    # fixes focal length, rotation and translation (a hand-eye alone was 61 cm off here).
    assert abs(report["focal_from_turns"]["focal_px"] / gt.camera.fx - 1) < 0.05
    assert report["structure"]["used"], report["structure"]["warnings"]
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
    assert log["initialization"]["structure"]["used"], log["initialization"]["structure"]["warnings"]
    assert rotation_error_deg(gt.T_cam_lidar, est.T_cam_lidar) < 0.3
    assert translation_error(gt.T_cam_lidar, est.T_cam_lidar) < 0.05
    # Not estimated here, so not given an uncertainty of its own, nor called undetermined.
    assert set(log["assessment"]["held"]) == set(params.INTRINSICS)
    assert not set(log["assessment"]["not_determined"]) & set(params.INTRINSICS)


@pytest.mark.slow
@pytest.mark.shared
def test_real_drive_sfm_model_that_no_rig_fits_is_retried_on_fewer_frames(kitti_day, tmp_path):
    # The real KITTI drive 0000 (7 m, nearly straight, in traffic) re-imaged through a known
    # lens, with that camera given 2.5-8 % off: on 20 frames SfM builds a model whose motion
    # agrees with the LiDAR's over no 3 frames (its extrinsic was 117 deg off); on 15 it holds
    # for frames 0-6, and the extrinsic comes out 2.8 deg off (benchmarks/results_calibrate.md).
    gt0 = load_ground_truth(f"kitti:{kitti_day}:image_02")
    lens = filling_lens(gt0.camera, (-0.28, 0.09, 0.0008, -0.0006, -0.015))
    path = reimage_drive(kitti_day / "2011_09_26_drive_0000_sync", gt0, lens, tmp_path / "kr", progress=False)
    gt = Calibration.load(path / "ground_truth.yaml")
    c = gt.camera
    d = list(c.distortion)
    given = replace(c, fx=c.fx * 1.025, fy=c.fy * 1.079, cx=c.cx * 1.055, cy=c.cy * 0.945,
                    distortion=(d[0] * 0.96, d[1] * 1.07, *d[2:]))
    # The scans as recorded: the path measured here (both SfM selections, their failure and
    # retry) predates motion compensation; with this slow drive's scans compensated (0.1-0.28 m
    # per sweep) SfM took another path, where the 15-frame retry failed as well.
    res = initialize(open_dataset(path), InitConfig(n_frames=20, motion_compensation=False), progress=False,
                     camera=given)
    retry = res.report["sfm_retry"]
    assert retry["first_failure"] is not None and retry["retry_n_init"] == 15
    assert retry["retry_failure"] is None
    assert any(w.startswith("SfM on 20 frames failed") for w in res.warnings)
    assert rotation_error_deg(gt.T_cam_lidar, res.calibration.T_cam_lidar) < 5.0
