"""Extrinsic refinement with the classical edge matcher (camlidar.matching.edges), against ground truth.

    .venv/bin/python benchmarks/eval_edges.py DATASET GT [--frames 12] [--trials 3] [--rot 1.0] [--trans 0.1]
        [--intr 0.0] [--intrinsic-iterations 0] [--distort k1,k2,p1,p2,k3] [--seed 7]

Run by hand. Per trial: the ground truth perturbed uniformly per axis (rotation degrees,
translation metres, intrinsics fraction), the coupled loop of :class:`camlidar.refinement.Refinement`
run on edge correspondences only (:func:`camlidar.predictors.edge_predictor`), and the errors before and after, one JSON line per trial.
GT is a calibration.yaml or ``kitti:DAY_DIR:image_02``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from camlidar.config import RefineConfig
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.kitti import load_ground_truth
from camlidar.evaluation.matches import Ranges, lens_camera, perturb_calibration
from camlidar.frames import spread_frames
from camlidar.geometry.remap import remap_image
from camlidar.metrics import calibration_errors
from camlidar.params import parse_distortion
from camlidar.predictors import edge_predictor
from camlidar.refinement import Refinement


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("gt")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--rot", type=float, default=1.0)
    ap.add_argument("--trans", type=float, default=0.1)
    ap.add_argument("--intr", type=float, default=0.0)
    ap.add_argument("--intrinsic-iterations", type=int, default=0)
    ap.add_argument("--distort", default=None)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--guard-tolerance", type=float, default=RefineConfig.guard_tolerance)
    a = ap.parse_args()
    gt = load_ground_truth(a.gt)
    drive = open_dataset(a.dataset)
    truth = gt
    if a.distort:
        truth = Calibration(lens_camera(gt.camera, parse_distortion(a.distort, "--distort")), gt.T_cam_lidar)
    images, scans = [], []
    for i in spread_frames(len(drive), a.frames):
        img = drive[i].load_image()
        if a.distort:
            img, _ = remap_image(img, gt.camera, truth.camera)
        images.append(img)
        scans.append(drive[i].load_points())
    for trial in range(a.trials):
        rng = np.random.default_rng([a.seed, trial])
        start, _ = perturb_calibration(rng, truth, Ranges(a.rot, a.trans, a.intr))
        t0 = time.perf_counter()
        config = RefineConfig(n_intr=a.intrinsic_iterations, guard_tolerance=a.guard_tolerance)
        res = Refinement(images, scans, start, edge_predictor(images, scans), config).run()
        row = {"trial": trial, "before": calibration_errors(truth, start),
               "after": calibration_errors(truth, res.calibration), "iterations": len(res.iterations),
               "accepted": sum(it.accepted for it in res.iterations), "seconds": time.perf_counter() - t0}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
