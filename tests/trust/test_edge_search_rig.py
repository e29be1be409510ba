"""The edge search of the translation on a rig whose LiDAR sits far from the camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from camlidar.data.calibration import Calibration
from camlidar.data.drive import open_folder
from camlidar.geometry.transforms import make_pose
from camlidar.metrics import translation_error
from camlidar.sim.drive import simulate_drive
from camlidar.trust.edge_probe import prepare, translation_from_edges


@pytest.mark.slow
def test_the_translation_search_on_a_van_rig_ends_near_the_truth_from_30_cm_off(tmp_path: Path):
    # The LiDAR 1.48 m behind and above the camera sees contours the camera does not (cars
    # behind a car, over its roof); scored, they pulled the search of the start
    # (0, 0, 0.35) to 31 cm off here, and on the 30-frame van drive of bench_real to 1.97 m off.
    out = simulate_drive(tmp_path / "van", frames=12, seed=43, progress=False, sweep="instant",
                         trajectory="straight", rig="van")
    drive = open_folder(out)
    gt = Calibration.load(Path(out) / "ground_truth.yaml")
    images, scans = [f.load_image() for f in drive], [f.load_points() for f in drive]
    search, held = prepare(images[0::2], scans[0::2]), prepare(images[1::2], scans[1::2])
    # Measured: 4.3, 2.9, 2.8, 3.9 cm (without the hidden contours left out: 30.7, 3.8, 4.4, 3.2).
    for off in ((0.0, 0.0, 0.35), (0.0, 0.1, 0.3), (0.1, 0.0, -0.3), (0.0, -0.2, 0.2)):
        start = Calibration(gt.camera, make_pose(np.eye(3), np.array(off)) @ gt.T_cam_lidar)
        moved, info = translation_from_edges(search, held, start, ["tx", "ty", "tz"])
        assert info["searched"], info
        assert translation_error(gt.T_cam_lidar, moved.T_cam_lidar) < 0.08, (off, info)
