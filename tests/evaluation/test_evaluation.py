"""camlidar evaluate matches / protocol on a tiny simulated drive, with the shipped weights."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from camlidar.cli import main
from camlidar.config import CalibrateConfig, RefineConfig
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.errors import CamlidarError
from camlidar.evaluation.matches import Ranges, evaluate_matches, input_flow, perturb_calibration
from camlidar.evaluation.protocol import run_protocol
from camlidar.evaluation.results import csv_columns
from camlidar.geometry.transforms import transform_points
from camlidar.matching.infer import WEIGHTS_DIR, load_cascade, predict_correspondences_batch
from camlidar.metrics import rotation_error_deg
from camlidar.sim.drive import camera_preset, simulate_drive


@pytest.fixture(scope="module")
def shipped_weights() -> list[Path]:
    paths = sorted(WEIGHTS_DIR.glob("stage*.pt"))
    if not paths:  # not a skip: the package ships its weights, their absence is a defect
        pytest.fail(f"{WEIGHTS_DIR} holds no stage*.pt: the shipped cascade weights are missing")
    return paths


@pytest.fixture(scope="module")
def tiny_drive(tmp_path_factory) -> Path:
    """2 frames at half the KITTI resolution (fast to render and to run the network on)."""
    cam = camera_preset("kitti").scaled(0.5)
    return simulate_drive(tmp_path_factory.mktemp("eval") / "drive", frames=2, seed=4242, camera=cam, progress=False,
                          sweep="instant")


def test_zero_noise_gives_zero_input_flow(tiny_drive: Path):
    gt = Calibration.load(tiny_drive / "ground_truth.yaml")
    scan = open_dataset(tiny_drive)[0].load_points()
    est, t_err = perturb_calibration(np.random.default_rng(0), gt, Ranges(0.0, 0.0, 0.0))
    np.testing.assert_array_equal(t_err, np.eye(4))
    flow, ok = input_flow(scan, gt, est)
    assert ok.sum() > 1000
    assert np.abs(flow[ok]).max() == 0.0
    # With noise: the flow is there, and the extrinsic error respects the per-axis bound.
    est, _ = perturb_calibration(np.random.default_rng(1), gt, Ranges(2.0, 0.1, 0.05))
    flow, ok = input_flow(scan, gt, est)
    assert np.median(np.linalg.norm(flow[ok], axis=1)) > 1.0
    assert 0 < rotation_error_deg(gt.T_cam_lidar, est.T_cam_lidar) <= 2.0 * math.sqrt(3) + 1e-9
    assert np.abs(est.T_cam_lidar[:3, 3] - gt.T_cam_lidar[:3, 3]).max() < 0.1 + 0.2  # rotation moves t a little


def test_evaluate_matches_schema_and_direct_epe(tiny_drive: Path, shipped_weights, tmp_path: Path):
    gt_path = tiny_drive / "ground_truth.yaml"
    res = evaluate_matches(tiny_drive, gt_path, frames="0:1", seed=5, rot_noise=2.0, trans_noise=0.1,
                           intr_noise=0.02, progress=False)
    stages = res["stages"]
    assert [s["stage"] for s in stages] == sorted(s["stage"] for s in stages) and len(stages) == len(shipped_weights)
    for s in stages:
        assert set(s) >= {"stage", "median_epe_px", "within_1px", "within_3px", "within_5px", "points_per_frame",
                          "seconds_per_frame"}
        for k in ("within_1px", "within_3px", "within_5px"):
            assert 0.0 <= s[k] <= 1.0
        assert s["within_1px"] <= s["within_3px"] <= s["within_5px"]
        assert s["points_per_frame"] > 100 and s["seconds_per_frame"] > 0 and s["median_epe_px"] >= 0

    # Direct computation for the first stage: same perturbation, same network, own projection.
    gt = Calibration.load(gt_path)
    drive = open_dataset(tiny_drive)
    images = [drive[0].load_image()]
    scans = [drive[0].load_points()]
    st = load_cascade()[0]
    est, _ = perturb_calibration(np.random.default_rng([5, st.stage, 0]), gt, Ranges(2.0, 0.1, 0.02))
    epe = []
    for pts, pix, _ in predict_correspondences_batch(st, images, scans, [est]):
        uv, ok = gt.camera.project(transform_points(gt.T_cam_lidar, pts), in_image=True)
        epe.append(np.linalg.norm(pix[ok] - uv[ok], axis=1))
    epe = np.concatenate(epe)
    assert stages[0]["median_epe_px"] == pytest.approx(float(np.median(epe)), rel=1e-6, abs=1e-6)
    assert stages[0]["within_3px"] == pytest.approx(float(np.mean(epe <= 3.0)), abs=1e-9)
    assert stages[0]["points_per_frame"] == pytest.approx(len(epe))

    # The CLI: same numbers in the JSON it writes; an existing --out is not overwritten.
    out = tmp_path / "m.json"
    args = ["evaluate", "matches", str(tiny_drive), "--ground-truth", str(gt_path), "--frames", "0:1", "--seed", "5",
            "--rot-noise", "2", "--trans-noise", "0.1", "--intr-noise", "0.02", "--stage", str(st.stage),
            "--out", str(out)]
    assert main(args) == 0
    data = json.loads(out.read_text())
    assert data["stages"][0]["median_epe_px"] == pytest.approx(stages[0]["median_epe_px"], rel=1e-9)
    assert main(args) == 2


def test_evaluate_matches_through_a_new_lens_with_solve(tiny_drive: Path, shipped_weights):
    lens = (-0.25, 0.08, 0.001, -0.001, 0.0)
    res = evaluate_matches(tiny_drive, tiny_drive / "ground_truth.yaml", stage=1, frames="1:2", lens=lens, solve=True,
                           rot_noise=1.0, trans_noise=0.05, intr_noise=0.0, progress=False)
    assert res["lens"]["distortion"] == pytest.approx(list(lens))
    assert res["stages"][0]["points_per_frame"] > 100
    sol = res["solve"]
    assert sol["trials"][0]["correspondences"] > 100
    assert 0 < sol["before"]["rotation_deg"] <= math.sqrt(3) + 1e-9
    assert math.isfinite(sol["after"]["rotation_deg"]) and math.isfinite(sol["after"]["translation_cm"])
    with pytest.raises(CamlidarError, match="implausible"):
        evaluate_matches(tiny_drive, tiny_drive / "ground_truth.yaml", frames="1:2", lens=(-3.0, 0, 0, 0, 0),
                         progress=False)


def test_protocol_writes_csv_table_and_resumes(tiny_drive: Path, shipped_weights, tmp_path: Path):
    gt_path = str(tiny_drive / "ground_truth.yaml")
    out = tmp_path / "protocol"
    config = CalibrateConfig(frames="0:2", refine=RefineConfig(n_total=1))
    res = run_protocol(tiny_drive, gt_path, out, config, runs=2, extrinsic="noise:1,0.05", progress=False)
    assert res["new"] == [1, 2] and res["done"] == []
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
        header = rows[0].keys() if rows else []
    assert list(header) == csv_columns()
    assert {"run", "seed", "translation_cm", "rotation_deg", "reprojection_px", "seconds"} <= set(header)
    assert [int(r["run"]) for r in rows] == [1, 2] and rows[0]["seed"] != rows[1]["seed"]
    assert rows[0]["init_fx"] != rows[1]["init_fx"]  # each run its own noisy intrinsics
    for r in rows:
        assert float(r["translation_cm"]) >= 0 and float(r["rotation_deg"]) >= 0 and float(r["seconds"]) > 0
        # Where the guess and the result draw the LiDAR points: ~1 deg and 5 cm of noise is pixels off.
        assert float(r["init_points_px"]) > 1.0 and 0 <= float(r["points_px"]) < 100
    table = (out / "table.md").read_text()
    assert "draw the LiDAR points against the truth" in table
    assert "2.27 ± 0.09" in table and "| **this run: full, GT init** (2 runs)" in table
    assert (out / "errors.png").stat().st_size > 1000
    first = (out / "runs" / "001" / "calibration.yaml").stat().st_mtime_ns

    # Resume: only the third run is done; the first two are untouched.
    args = ["evaluate", "protocol", str(tiny_drive), "--ground-truth", gt_path, "--out", str(out), "--runs", "3",
            "--iterations", "1", "--frames", "0,1", "--extrinsic", "noise:1,0.05"]
    assert main(args) == 0
    assert (out / "runs" / "001" / "calibration.yaml").stat().st_mtime_ns == first
    with open(out / "runs.csv", newline="") as f:
        assert [int(r["run"]) for r in csv.DictReader(f)] == [1, 2, 3]
    assert "(3 runs)" in (out / "table.md").read_text()
    # Other settings on the same folder: refused, nothing is mixed.
    no_prior = replace(config, refine=replace(config.refine, pp_prior_sigma_px=None))
    with pytest.raises(CamlidarError, match=r"other settings \(config\.refine\.pp_prior_sigma_px\)"):
        run_protocol(tiny_drive, gt_path, out, no_prior, runs=3, extrinsic="noise:1,0.05", progress=False)
