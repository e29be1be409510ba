"""The calibrate job's plumbing: frame choice, stage schedule, outputs, bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from camlidar import params
from camlidar.data.drive import write_scan
from camlidar.errors import CamlidarError
from camlidar.frames import choose_frames, parse_frame_spec, spread_frames
from camlidar.outputs import staged_output
from camlidar.refinement import choose_stage


def test_spread_frames_spreads_over_drive():
    assert spread_frames(5, 10) == [0, 1, 2, 3, 4]
    idx = spread_frames(100, 5)
    assert idx[0] == 0 and idx[-1] == 99 and len(set(idx)) == 5
    assert np.all(np.diff(idx) > 20)


def test_one_frame_spec_syntax():
    assert parse_frame_spec(None) is None
    assert parse_frame_spec("0:6:2") == [0, 2, 4]
    assert parse_frame_spec("0:3") == [0, 1, 2]  # as range(): the end is excluded
    assert parse_frame_spec("3,5,9") == [3, 5, 9]
    with pytest.raises(CamlidarError, match="--frames"):
        parse_frame_spec("a:b")
    with pytest.raises(CamlidarError, match="--frames"):
        parse_frame_spec("0-39")  # the old training syntax is gone, and says so
    assert choose_frames("3", 100, 12) == [0, 50, 99]  # a bare number is a count
    assert choose_frames(None, 100, 2) == [0, 99]
    with pytest.raises(CamlidarError, match="outside the drive"):
        choose_frames("98:101", 100, 12)


def test_choose_stage_moves_to_finer_stage_as_steps_shrink():
    ranges = [(10.0, 0.5), (2.0, 0.2), (0.5, 0.05)]
    assert choose_stage(3, None, ranges) == 0
    assert choose_stage(3, (3.0, 0.3), ranges) == 0  # a 3° step: still coarse
    assert choose_stage(3, (0.5, 0.05), ranges) == 1
    assert choose_stage(3, (0.1, 0.01), ranges) == 2


def test_staged_output_is_all_or_nothing(tmp_path: Path):
    out = tmp_path / "res"
    with pytest.raises(RuntimeError):
        with staged_output(out, products=["calibration.yaml"]) as st:
            (st / "calibration.yaml").write_text("x")
            raise RuntimeError("interrupted")
    assert not out.exists()  # no staging folder, and no --out folder the failed run made
    with staged_output(out, products=["calibration.yaml"]) as st:
        (st / "calibration.yaml").write_text("first")
    assert (out / "calibration.yaml").read_text() == "first"
    with pytest.raises(CamlidarError, match="--force"):
        with staged_output(out, products=["calibration.yaml"]):
            pass
    with staged_output(out, force=True, products=["calibration.yaml"]) as st:
        (st / "calibration.yaml").write_text("second")
    assert (out / "calibration.yaml").read_text() == "second"


def _fake_drive(root: Path, n_images: int, n_scans: int) -> Path:
    import cv2

    (root / "images").mkdir(parents=True)
    (root / "scans").mkdir()
    rng = np.random.default_rng(0)
    for i in range(n_images):
        cv2.imwrite(str(root / "images" / f"{i:06d}.png"), rng.integers(0, 255, (60, 80, 3), dtype=np.uint8))
    for i in range(n_scans):
        write_scan(root / "scans" / f"{i:06d}.bin", rng.normal(size=(500, 4)).astype(np.float32) * 10)
    return root


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "camlidar.cli", *args], capture_output=True, text=True, timeout=120)


def _assert_one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_calibrate_rejects_count_mismatch(tmp_path: Path):
    drive = _fake_drive(tmp_path / "d", 4, 3)
    proc = _cli("calibrate", str(drive), "--out", str(tmp_path / "out"))
    _assert_one_line_error(proc, str(drive), "4 images but 3 scans")
    assert not (tmp_path / "out").exists()


def test_calibrate_rejects_corrupt_and_empty_scans(tmp_path: Path):
    drive = _fake_drive(tmp_path / "d", 4, 4)
    (drive / "scans" / "000002.bin").write_bytes(b"")
    proc = _cli("calibrate", str(drive), "--out", str(tmp_path / "out"))
    _assert_one_line_error(proc, "000002.bin", "empty")
    (drive / "scans" / "000002.bin").write_bytes(b"\x00" * 7)
    proc = _cli("calibrate", str(drive), "--out", str(tmp_path / "out"))
    _assert_one_line_error(proc, "000002.bin", "corrupt")
    assert not (tmp_path / "out" / "calibration.yaml").exists()


def test_calibrate_rejects_unreadable_image_and_too_few_frames(tmp_path: Path):
    drive = _fake_drive(tmp_path / "d", 4, 4)
    (drive / "images" / "000000.png").write_bytes(b"not a png")
    proc = _cli("calibrate", str(drive), "--out", str(tmp_path / "out"))
    _assert_one_line_error(proc, "000000.png", "cannot read")
    small = _fake_drive(tmp_path / "s", 2, 2)
    proc = _cli("calibrate", str(small), "--out", str(tmp_path / "out2"))
    _assert_one_line_error(proc, "only 2 frames")


def test_calibrate_refuses_to_overwrite(tmp_path: Path):
    drive = _fake_drive(tmp_path / "d", 4, 4)
    out = tmp_path / "out"
    out.mkdir()
    (out / "calibration.yaml").write_text("earlier result\n")
    proc = _cli("calibrate", str(drive), "--out", str(out))
    _assert_one_line_error(proc, "--force")
    assert (out / "calibration.yaml").read_text() == "earlier result\n"


def test_calibrate_wrong_kitti_camera(kitti_day: Path, tmp_path: Path):
    drive = next(kitti_day.glob("*_sync"))
    proc = _cli("calibrate", str(drive), "--camera", "image_07", "--out", str(tmp_path / "o"))
    _assert_one_line_error(proc, "image_07")


def test_calibrate_rejects_an_unknown_matcher(tmp_path: Path):
    drive = _fake_drive(tmp_path / "d", 4, 4)
    proc = _cli("calibrate", str(drive), "--out", str(tmp_path / "out"), "--matcher", "sift")
    _assert_one_line_error(proc, "--matcher", "sift")
    assert not (tmp_path / "out").exists()


def test_missing_dataset(tmp_path: Path):
    proc = _cli("calibrate", str(tmp_path / "nope"), "--out", str(tmp_path / "o"))
    _assert_one_line_error(proc, "nope", "not found")


@pytest.mark.slow
def test_calibrate_end_to_end_with_shipped_weights(tmp_path: Path):
    """A whole calibrate run on a small simulated drive: every output, and the guard's promise."""
    from html import escape

    from camlidar.config import CalibrateConfig, RefineConfig
    from camlidar.data.calibration import Calibration
    from camlidar.data.formats import read_opencv_yaml
    from camlidar.geometry.transforms import perturb_pose
    from camlidar.pipeline import calibrate
    from camlidar.sim.drive import simulate_drive

    drive = simulate_drive(tmp_path / "drive", frames=3, seed=21, progress=False)
    gt = Calibration.load(drive / "ground_truth.yaml")
    rng = np.random.default_rng(5)
    init = Calibration(gt.camera.with_params(gt.camera.params * (1 + rng.uniform(-0.02, 0.02, 9))),
                       perturb_pose(gt.T_cam_lidar, np.radians(1.0), 0.05, rng))
    cfg = CalibrateConfig(n_frames=2, refine=RefineConfig(n_total=3, n_intr=1))
    res = calibrate(drive, tmp_path / "out", cfg, init=init, progress=False, ground_truth=gt)
    out = tmp_path / "out"
    for name in ("calibration.yaml", "calibration_opencv.yaml", "camera_info.yaml", "log.json", "report.html",
                 "kitti/calib_cam_to_cam.txt", "kitti/calib_velo_to_cam.txt", "static_transform.launch.py",
                 "lidar_joint.urdf"):
        assert (out / name).is_file(), name
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no staging left
    saved = Calibration.load(out / "calibration.yaml")
    assert np.allclose(saved.T_cam_lidar, res.calibration.T_cam_lidar, atol=1e-9)
    assert "uncertainty_1sigma" in saved.extras
    # The trust blocks: a verdict with reasons, the estimated error, what is not determined; the
    # refinement used 2 of the 3 frames: too few are left out, so all are checked, and it says so.
    v = saved.extras["verdict"]
    assert v["status"] in ("good", "uncertain", "failed") and isinstance(v["reasons"], list)
    assert v["status"] == res.assessment.verdict.status == res.log["assessment"]["verdict"]["status"]
    assert set(saved.extras["estimated_error"]) == {"translation_m", "rotation_deg", "reprojection_px"}
    assert isinstance(saved.extras["not_determined"], dict)
    assert res.assessment.frames == [0, 1, 2] and v["status"] != "good"
    assert any("fewer than 3 frames were left out" in r for r in v["reasons"])
    assert all(saved.extras["uncertainty_1sigma"][k] is None for k in saved.extras["not_determined"])
    # The lens held in the final solve still has the sigma the evidence gives, never 0.
    assert all(saved.extras["uncertainty_1sigma"][k] > 0 for k in ("fx", "fy", "cx", "cy", "rx", "tx"))
    assert "Verdict: " in (out / "report.html").read_text()
    assert np.allclose(read_opencv_yaml(out / "calibration_opencv.yaml").camera.K, saved.camera.K, atol=1e-6)
    before, after = res.refine.edge_alignment
    assert after >= before * (1 - 0.005)  # the guard never accepts a worse overlay
    assert 1 <= len(res.log["iterations"]) <= 3
    for rec in res.log["iterations"]:  # each iteration says whether its step was kept, and why not
        assert rec["accepted"] == (rec["verdict"] == "accepted"), rec["verdict"]
        assert rec["accepted"] or rec["verdict"].startswith("refused: ")
    html = (out / "report.html").read_text()
    assert all(escape(rec["verdict"]) in html for rec in res.log["iterations"])
    assert "errors_vs_ground_truth" in res.log
    # the settings tree in log.json repeats the run
    assert CalibrateConfig.load(out / "log.json") == cfg


def test_network_scale_and_pixel_mapping_round_trip():
    from camlidar.geometry.camera import Camera
    from camlidar.predictors import MAX_NETWORK_PIXELS, network_scale

    assert network_scale(1242, 375) == 1.0
    s = network_scale(1920, 1200)
    assert s < 1.0 and 1920 * 1200 * s * s <= MAX_NETWORK_PIXELS * 1.0001
    cam = Camera(1100, 1100, 960, 600, (-0.3, 0.1, 0.001, -0.001, -0.02), width=1920, height=1200)
    pts = np.random.default_rng(0).uniform([-5, -3, 4], [5, 3, 30], (500, 3))
    uv_full, _ = cam.project(pts)
    uv_small, _ = cam.scaled(s).project(pts)
    # the pipeline maps network pixels back with (u + 0.5) / s - 0.5
    assert np.abs((uv_small + 0.5) / s - 0.5 - uv_full).max() < 1e-9


def _refinement_rig():
    """A KITTI-like camera and extrinsic for the refinement's tests on exact matches."""
    from camlidar.geometry.camera import Camera
    from camlidar.geometry.transforms import make_pose

    cam = Camera(900.0, 900.0, 620.0, 190.0, (-0.2, 0.05, 0.0, 0.0, 0.0), width=1242, height=375)
    return cam, make_pose(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), [0.0, -0.08, -0.27])


def _exact_matches(camera, T_cam_lidar):  # noqa: N803
    """Points 5-40 m ahead with their pixels through ``camera``, in the LiDAR frame through
    ``T_cam_lidar`` (the calibration the matches are exact for), and a predictor's function
    that gives them at every iteration."""
    from camlidar.geometry.transforms import invert

    rng = np.random.default_rng(0)
    pts_c = np.stack([rng.uniform(-15, 15, 4000), rng.uniform(-2, 2, 4000), rng.uniform(5, 40, 4000)], 1)
    uv, ok = camera.project(pts_c, in_image=True)
    back = invert(T_cam_lidar)
    pts_l, uv = pts_c[ok] @ back[:3, :3].T + back[:3, 3], uv[ok]

    def exact(images, scans, calib, stage):
        return [(pts_l, uv, np.ones(len(uv)))]

    return pts_l, exact


def test_a_lens_step_beyond_the_stage_range_is_not_taken():
    """Exact matches to a lens 30 % off in fy: a stage trained on +-10 % lenses may not take it."""
    from camlidar.config import RefineConfig
    from camlidar.data.calibration import Calibration
    from camlidar.predictors import Predictor
    from camlidar.refinement import Refinement

    cam, t = _refinement_rig()
    far = cam.with_params(np.r_[900.0, 1170.0, cam.params[2:]])
    pts_l, exact = _exact_matches(far, t)
    images, scans = [np.zeros((375, 1242, 3), np.uint8)], [pts_l]
    cfg = RefineConfig(n_total=1, n_intr=1)
    narrow = Predictor(exact, [(10.0, 0.5)], intrinsics=[0.10])
    held = Refinement(images, scans, Calibration(cam, t), narrow, cfg).run()
    assert held.calibration.camera.fy == pytest.approx(900.0)
    assert any("beyond 1.5x" in w for w in held.warnings)
    assert held.iterations[0].free == tuple(params.EXTRINSICS)  # the lens was held for that iteration
    wide = Predictor(exact, [(10.0, 0.5)], intrinsics=[0.25])
    taken = Refinement(images, scans, Calibration(cam, t), wide, cfg).run()
    assert taken.calibration.camera.fy == pytest.approx(1170.0, rel=0.01)


def test_the_lenses_the_refinement_did_not_take_are_said_in_one_line():
    from camlidar.refinement import LensProblem, lens_kept_warnings

    fold = "the lens folds inside the image"
    kept = [(1, LensProblem("implausible", fold)), (2, LensProblem("step", "3 %", "+-1 %")),
            (3, LensProblem("step", "2 %", "+-1 %")), (4, LensProblem("implausible", fold))]
    (line,) = lens_kept_warnings(kept)
    assert line == ("the joint solve's lens was not taken (iterations 1, 4: an implausible lens (the lens folds "
                    "inside the image); iterations 2, 3: a step of 3 %, 2 % in fx, fy, cx or cy, beyond 1.5x the "
                    "stage's +-1 % training range): those iterations moved the extrinsic alone")
    assert lens_kept_warnings([]) == []
    (one,) = lens_kept_warnings(kept[1:2])
    assert one.startswith("the joint solve's lens was not taken (iteration 2: a step") and one.endswith(
        "range): that iteration moved the extrinsic alone")


def test_an_initialization_that_puts_the_scans_outside_the_images_ends_failed_not_in_an_error(tmp_path: Path):
    """No correspondences under the initialization's own extrinsic (KITTI 0000 with XFeat's SfM
    ended so): the run goes on to a `failed` verdict and writes its products; under a user's
    --init it stays a one-line input error."""
    from camlidar.config import CalibrateConfig, RefineConfig
    from camlidar.data.calibration import Calibration
    from camlidar.geometry.transforms import make_pose, rotvec_to_matrix
    from camlidar.pipeline import CalibrationPipeline, _Initial, calibrate
    from camlidar.refinement import NoOverlapError
    from camlidar.sim.drive import simulate_drive

    drive = simulate_drive(tmp_path / "drive", frames=3, seed=21, progress=False)
    gt = Calibration.load(drive / "ground_truth.yaml")
    up = Calibration(gt.camera, make_pose(rotvec_to_matrix(np.radians([90.0, 0.0, 0.0])), np.zeros(3))
                     @ gt.T_cam_lidar)  # the camera turned to the sky
    cfg = CalibrateConfig(n_frames=2, refine=RefineConfig(n_total=2, n_intr=1))
    with pytest.raises(NoOverlapError, match="do not project into the images"):
        calibrate(drive, tmp_path / "given", cfg, init=up, progress=False)
    assert not (tmp_path / "given").exists()

    class WrongInitialization(CalibrationPipeline):
        # Stands for an SfM + hand-eye that went wrong this way (the real one needs minutes).
        def initialize(self, motion):
            return _Initial(Calibration(up.camera, up.T_cam_lidar.copy()), {"structure": {}}, drive=motion.drive)

    out = tmp_path / "out"
    res = WrongInitialization(drive, out, cfg, progress=False).run()
    assert res.assessment.verdict.status == "failed"
    assert "does a LiDAR contour fall inside the image" in res.assessment.verdict.reasons[0]
    assert res.assessment.estimated_error == {}  # nothing measured, so no estimate of 0
    assert any("put the scans outside the images" in w for w in res.warnings)
    assert np.allclose(res.calibration.T_cam_lidar, up.T_cam_lidar) and res.log["iterations"] == []
    saved = Calibration.load(out / "calibration.yaml")
    assert saved.extras["verdict"]["status"] == "failed"
    # No solve and no contours: nothing gets a sigma of 0, the rest is said not determined.
    sigma = {k: v for k, v in saved.extras["uncertainty_1sigma"].items() if k != "units"}
    assert all(v is None or v > 0 for v in sigma.values()), sigma
    assert {"rz", "fx", "tz"} <= set(saved.extras["not_determined"])
    assert "Verdict: failed" in (out / "report.html").read_text()


def test_with_every_step_refused_the_statistics_are_those_of_the_calibration_kept():
    """A refused step's solve sits elsewhere: its sigma and residuals are not the output's. Exact
    matches to an extrinsic 3 deg off, a stage whose range is 1 deg: refused, and the residuals
    and the sigma written are those of the initialization kept, under the same matches."""
    from camlidar.config import RefineConfig
    from camlidar.data.calibration import Calibration
    from camlidar.geometry.transforms import make_pose, rotvec_to_matrix
    from camlidar.predictors import Predictor
    from camlidar.refinement import Refinement

    cam, t = _refinement_rig()
    far = make_pose(rotvec_to_matrix(np.deg2rad([0.0, 3.0, 0.0])) @ t[:3, :3], t[:3, 3])
    pts_l, exact = _exact_matches(cam, far)
    images, scans = [np.zeros((375, 1242, 3), np.uint8)], [pts_l]
    res = Refinement(images, scans, Calibration(cam, t), Predictor(exact, [(1.0, 0.05)]),
                     RefineConfig(n_total=1, n_intr=0)).run()
    assert res.iterations[0].verdict == "refused: step beyond the stage's range"
    assert np.allclose(res.calibration.T_cam_lidar, t)
    assert np.allclose(res.joint.calibration.T_cam_lidar, t)  # not the refused solve's, 3 deg away
    assert np.nanmedian(res.residuals_px) > 20.0  # 3 deg at 900 px: ~47 px; the refused solve's are ~0
    assert res.joint.summary.iterations == 0 and set(res.std) == set(params.ALL)
