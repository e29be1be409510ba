"""The edge agreement's chance level: ground truths against calibrate's results (issue #22).

Per drive: the frames ``camlidar check`` probes (20 spread over the drive, scans
motion-compensated where they have point times), and per calibration (the drive's ground
truth, then any results given) :func:`camlidar.trust.edge_probe.chance_agreement`: the mean
edge strength per LiDAR contour point at the calibration, the same with the calibration
turned 3-10 deg away (the chance level), and the paired t of the difference over the frames.
The verdict fails a calibration below ``CHANCE_MIN_T``. Rows go to
``benchmarks/results_chance.md``.

    .venv/bin/python benchmarks/bench_chance.py NAME=DRIVE,GROUND_TRUTH[,RESULT ...] ...

DRIVE may end in ``@CAMERA`` (e.g. ``@images_right``); GROUND_TRUTH: a calibration.yaml /
ground_truth.yaml, or ``kitti:DAY_FOLDER:image_02``.
"""

from __future__ import annotations

import argparse
import datetime
import time
from pathlib import Path

import numpy as np
from _runs import git_commit, notes

from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.kitti import load_ground_truth
from camlidar.frames import spread_frames
from camlidar.init.motion import compensate
from camlidar.metrics import calibration_errors
from camlidar.trust.assess import CHANCE_MIN_T
from camlidar.trust.check import N_FRAMES
from camlidar.trust.edge_probe import chance_agreement, prepare

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks/results_chance.md"


def _load(spec: str) -> Calibration:
    return load_ground_truth(spec) if spec.startswith("kitti:") else Calibration.load(spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("drives", nargs="+", help="NAME=DRIVE,GROUND_TRUTH[,RESULT ...]")
    args = ap.parse_args()
    rows = []
    for spec in args.drives:
        name, rest = spec.split("=", 1)
        drive_path, gt_spec, *results = rest.split(",")
        gt = _load(gt_spec)
        drive_path, _, camera = drive_path.partition("@")
        drive = open_dataset(drive_path, camera=camera or "image_02")
        if drive[0].point_times_from != "none":
            drive = compensate(drive).drive
        idx = spread_frames(len(drive), N_FRAMES)
        frames = prepare([drive[i].load_image() for i in idx], [drive[i].load_points() for i in idx])
        for label, path in [("ground truth", gt_spec)] + [("result", r) for r in results]:
            calib = gt if label == "ground truth" else _load(path)
            t0 = time.perf_counter()
            ch = chance_agreement(frames, calib)
            wall = time.perf_counter() - t0
            err = calibration_errors(gt, calib)
            rows.append(f"| {name} | {label} | {err['translation_cm']:.1f} | {err['rotation_deg']:.2f} | "
                        f"{err['reprojection_px']:.1f} | {ch['frames']} | {ch['score']:.4f} | {ch['chance']:.4f} | "
                        f"{ch['score'] / ch['chance']:.2f} | {ch['t']:.1f} | "
                        f"{'failed' if ch['t'] < CHANCE_MIN_T else '-'} | {wall:.1f} |")
            print(rows[-1], flush=True)
    head = (f"# The edge agreement's chance level: ground truths and results\n\n"
            f"{datetime.date.today()}, commit {git_commit(ROOT)}, 2-core CPU box. Command: "
            f"`.venv/bin/python benchmarks/bench_chance.py " + " ".join(args.drives) + "`\n\n"
            f"Per drive the {N_FRAMES} frames `camlidar check` probes; `failed`: paired t below "
            f"CHANCE_MIN_T = {CHANCE_MIN_T:g} (the verdict's rule; it applies on 6 frames or more).\n\n"
            "| drive | calibration | translation err [cm] | rotation err [deg] | lens err [px] | frames | "
            "edge strength | by chance (turned 3-10 deg) | ratio | paired t | chance rule | wall [s] |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    RESULTS.write_text(head + "\n".join(rows) + "\n" + notes(RESULTS))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
