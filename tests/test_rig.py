"""One LiDAR, three cameras: the simulated surround rig, a calibration per camera with one shared
odometry, the camera-to-camera transforms and their epipolar consistency."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from camlidar.config import CalibrateConfig, InitConfig, MatcherConfig, RefineConfig
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.errors import InputError
from camlidar.geometry.transforms import make_pose, rotvec_to_matrix
from camlidar.rig import calibrate_rig, epipolar_consistency, relative_transform
from camlidar.sim.drive import simulate_drive

CAMS = ["images", "images_left", "images_right"]


@pytest.fixture(scope="module")
def rig3(tmp_path_factory) -> tuple[Path, dict[str, Calibration]]:
    d = simulate_drive(tmp_path_factory.mktemp("rig") / "d", frames=3, seed=4, progress=False,
                       cameras=("front", "left", "right"))
    gts = {"images": Calibration.load(d / "ground_truth.yaml"),
           "images_left": Calibration.load(d / "ground_truth_left.yaml"),
           "images_right": Calibration.load(d / "ground_truth_right.yaml")}
    return d, gts


def test_the_surround_rig_simulates_three_cameras_around_one_lidar(rig3):
    d, gts = rig3
    for c in CAMS:
        drive = open_dataset(d, camera=c)
        assert len(drive) == 3 and drive[0].image_path.parent.name == c
    # The side cameras look 45 deg to each side of the front one.
    t = relative_transform(gts["images"].T_cam_lidar, gts["images_left"].T_cam_lidar)
    assert np.degrees(np.linalg.norm(np.arccos((np.trace(t[:3, :3]) - 1) / 2))) == pytest.approx(45.0, abs=1e-6)
    with pytest.raises(InputError, match="camera folder not found"):
        open_dataset(d, camera="images_rear")


@pytest.mark.slow
def test_epipolar_consistency_sees_a_wrong_transform(rig3):
    d, gts = rig3
    front, left = gts["images"], gts["images_left"]
    ims = {c: [f.load_image() for f in open_dataset(d, camera=c)] for c in ("images", "images_left")}
    gt = relative_transform(front.T_cam_lidar, left.T_cam_lidar)
    at_gt = epipolar_consistency(ims["images"], ims["images_left"], front.camera, left.camera, gt)
    pitched = make_pose(rotvec_to_matrix(np.radians([1.0, 0.0, 0.0])), np.zeros(3)) @ gt
    off = epipolar_consistency(ims["images"], ims["images_left"], front.camera, left.camera, pitched)
    assert sum(at_gt["matches"]) >= 50
    assert at_gt["median_sampson_px"] < 0.5 < 2.0 < off["median_sampson_px"]


@pytest.mark.slow
def test_calibrate_rig_shares_the_odometry_and_writes_every_camera(rig3, tmp_path):
    d, gts = rig3
    cfg = CalibrateConfig(n_frames=3, matcher=MatcherConfig(kind="edges"), refine=RefineConfig(n_total=1, n_intr=0),
                          init=InitConfig(motion_compensation=True))
    out = tmp_path / "out"
    res = calibrate_rig(d, out, cfg, CAMS, inits=gts, ground_truths=gts, progress=False)
    for c in CAMS:
        assert (out / c / "calibration.yaml").is_file() and (out / c / "report.html").is_file()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    # One odometry: the second and third cameras reuse the first's.
    shared = [res.cameras[c].log["initialization"]["lidar_odometry"].get("shared_odometry", False) for c in CAMS]
    assert shared == [False, True, True]
    rig = yaml.safe_load((out / "rig.yaml").read_text())
    pair = rig["camera_to_camera"]["images -> images_left"]
    a = Calibration.load(out / "images" / "calibration.yaml")
    b = Calibration.load(out / "images_left" / "calibration.yaml")
    assert np.allclose(pair["T_B_A"], relative_transform(a.T_cam_lidar, b.T_cam_lidar), atol=1e-9)
    assert pair["epipolar"]["median_sampson_px"] is not None
    assert rig["consistency"]["status"] == res.consistency["status"]
    # One camera given a rotation 3 deg off: the front -> left pair contradicts the images.
    from dataclasses import replace as dc_replace

    bad = dict(res.cameras)
    left = bad["images_left"]
    tilt = make_pose(rotvec_to_matrix(np.radians([3.0, 0.0, 0.0])), np.zeros(3))
    turned = Calibration(left.calibration.camera, tilt @ left.calibration.T_cam_lidar)
    bad["images_left"] = dc_replace(left, calibration=turned)
    from camlidar.rig import RigOutcome, camera_to_camera

    rel = camera_to_camera({c: open_dataset(d, camera=c) for c in CAMS}, CAMS, bad)
    off = RigOutcome(bad, rel, out, {}).consistency
    assert off["status"] == "inconsistent" and "images -> images_left" in off["pairs"]
    # The side cameras do not share a view: no figure, and it says why.
    assert rig["camera_to_camera"]["images_left -> images_right"]["epipolar"]["median_sampson_px"] is None
    assert "images -&gt; images_left" in (out / "rig.html").read_text()  # the pair, escaped
    with pytest.raises(Exception, match="already holds a result"):
        calibrate_rig(d, out, cfg, CAMS, inits=gts, progress=False)
