"""SfM on a real drive whose first model no rig fits: retried on fewer frames (slow: SfM twice).

Its own file, apart from the simulated end-to-end runs, so that the test runners share the
two slowest files of the suite between them (pytest-xdist, ``--dist loadfile``).
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from camlidar.config import InitConfig
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.kitti import load_ground_truth
from camlidar.data.reimage import filling_lens, reimage_drive
from camlidar.init.initialize import initialize
from camlidar.metrics import rotation_error_deg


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
