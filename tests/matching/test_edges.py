"""The classical edge matcher: patch shifts on synthetic edge maps, and refinement on a simulated drive."""

from __future__ import annotations

import numpy as np
import pytest

from camlidar.alignment import edge_scores, paired_gain_t, prepare_frames
from camlidar.config import RefineConfig
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.geometry.transforms import make_pose, rotvec_to_matrix
from camlidar.matching.edges import EdgeMatcherConfig, patch_shift
from camlidar.metrics import rotation_error_deg
from camlidar.predictors import edge_predictor
from camlidar.refinement import Refinement
from camlidar.sim.drive import simulate_drive


def _blurred_lines(shape, rows=(), cols=(), sigma=2.0):
    """An edge map with bright lines at the given (float) rows and columns."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    m = np.zeros(shape)
    for r in rows:
        m = np.maximum(m, np.exp(-0.5 * ((y - r) / sigma) ** 2))
    for c in cols:
        m = np.maximum(m, np.exp(-0.5 * ((x - c) / sigma) ** 2))
    return m.astype(np.float32)


def _corner_points(r0, c0, n=20):
    """Points along a horizontal and a vertical contour meeting at (r0, c0)."""
    t = np.linspace(0, 30, n)
    return np.concatenate([np.stack([c0 + t, np.full(n, r0)], 1), np.stack([np.full(n, c0), r0 + t], 1)])


def test_patch_shift_finds_a_corner_to_a_fraction_of_a_pixel():
    edge = _blurred_lines((200, 200), rows=[80.0], cols=[90.0])
    true_shift = np.array([4.3, -3.6])
    uv = _corner_points(80.0, 90.0) - true_shift  # projected points, off by -true_shift
    shift, contrast = patch_shift(edge, uv, EdgeMatcherConfig(search_px=10))
    assert np.allclose(shift, true_shift, atol=0.35)
    assert contrast > 0.3


def test_patch_shift_reports_only_the_determined_part_of_a_straight_contour():
    edge = _blurred_lines((200, 200), cols=[90.0])
    uv = np.stack([np.full(25, 90.0 - 5.2), np.linspace(60, 120, 25)], 1)
    shift, _ = patch_shift(edge, uv, EdgeMatcherConfig(search_px=10))
    assert shift[0] == pytest.approx(5.2, abs=0.35)
    assert abs(shift[1]) < 0.5  # along the contour: no information, so no shift


def test_patch_shift_refuses_a_shift_beyond_its_window_and_an_empty_patch():
    edge = _blurred_lines((200, 200), rows=[80.0], cols=[90.0])
    uv = _corner_points(80.0, 90.0) - np.array([15.0, 12.0])
    assert patch_shift(edge, uv, EdgeMatcherConfig(search_px=8)) is None
    flat = np.zeros((200, 200), np.float32)
    assert patch_shift(flat, _corner_points(80.0, 90.0), EdgeMatcherConfig(search_px=8)) is None


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("edges") / "drive"
    simulate_drive(root, frames=6, seed=3, trajectory="turns", progress=False, sweep="instant")
    return open_dataset(root)


def test_edge_refinement_cuts_a_one_degree_rotation_error(sim_drive):
    """Extrinsic refinement with true intrinsics: the coupled loop on edge matches only."""
    gt = Calibration.load(sim_drive.root / "ground_truth.yaml")
    images = [f.load_image() for f in sim_drive]
    scans = [f.load_points() for f in sim_drive]
    err = make_pose(rotvec_to_matrix(np.radians([0.6, -0.6, 0.4])), np.zeros(3))
    start = Calibration(gt.camera, err @ gt.T_cam_lidar)
    before = rotation_error_deg(gt.T_cam_lidar, start.T_cam_lidar)
    res = Refinement(images, scans, start, edge_predictor(images, scans), RefineConfig(n_intr=0)).run()
    after = rotation_error_deg(gt.T_cam_lidar, res.calibration.T_cam_lidar)
    assert before > 0.9
    assert after < 0.4 * before, (before, after)


def test_the_guard_sees_a_step_back_from_a_small_error_as_significant(sim_drive):
    """The refinement's noise test (paired t >= 2 over the frames) must let a real 0.2 deg / 2 cm gain through."""
    gt = Calibration.load(sim_drive.root / "ground_truth.yaml")
    frames = prepare_frames([f.load_image() for f in sim_drive], [f.load_scan() for f in sim_drive])
    at_gt = edge_scores(frames, gt)
    rng = np.random.default_rng(1)
    for _ in range(3):
        axis, move = rng.normal(size=3), rng.normal(size=3)
        rot = rotvec_to_matrix(np.radians(0.2) * axis / np.linalg.norm(axis))
        err = make_pose(rot, 0.02 * move / np.linalg.norm(move))
        off = edge_scores(frames, Calibration(gt.camera, err @ gt.T_cam_lidar))
        assert paired_gain_t(off, at_gt) >= RefineConfig().guard_min_t
