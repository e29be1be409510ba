"""`camlidar check` against known errors: the ground truth, and the ground truth perturbed (issue #22).

Per drive: one timed ``camlidar check DRIVE --calibration GT --out OUT`` (the verdict on the
ground truth and the wall time of the whole command, LiDAR odometry included), then the same
assessment (:func:`camlidar.trust.assess.assess`, what ``check`` calls) on the same 20 frames
for random perturbations of the ground truth: "big" = a rotation of 0.5 deg about a random
axis, a translation of 5 cm in a random direction and the focal length +-3 %; "small" =
0.1 deg, 1 cm, +-0.5 %. A big one should be flagged (not ``good``) in >= 90 % of trials.
Rows go to ``benchmarks/results_check.md``.

    .venv/bin/python benchmarks/bench_check.py --work /tmp/trust [--only k0009 t50] [--trials 10]

Drives are those of bench_trust.py (its --work folder holds the simulated ones).
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml
from _runs import CAMLIDAR, git_commit, notes

sys.path.insert(0, str(Path(__file__).parent))
from bench_trust import prepare  # noqa: E402

from camlidar.data.dataset import open_dataset  # noqa: E402
from camlidar.frames import spread_frames  # noqa: E402
from camlidar.init.motion import compensated  # noqa: E402
from camlidar.trust.assess import assess  # noqa: E402
from camlidar.trust.check import N_FRAMES  # noqa: E402
from camlidar.trust.edge_probe import perturbed  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks/results_check.md"
DRIVES = ("k0009", "k0000", "k0009-lens", "t50", "t51", "t52", "t53")
SIZES = {"big": (0.5, 0.05, 0.03), "small": (0.1, 0.01, 0.005)}


def random_delta(rng: np.random.Generator, rot_deg: float, trans_m: float, focal: float) -> np.ndarray:
    def unit() -> np.ndarray:
        v = rng.standard_normal(3)
        return v / np.linalg.norm(v)
    return np.r_[unit() * np.deg2rad(rot_deg), unit() * trans_m, focal * rng.choice([-1.0, 1.0])]


def estimate_cells(e: dict) -> str:
    """check.yaml's estimated error as "cm / deg / px", "-" for a figure it did not measure."""
    def cell(v, scale: float, nd: int) -> str:
        return "-" if v is None else f"{scale * v:.{nd}f}"
    return f"{cell(e['translation_m'], 100, 1)} / {cell(e['rotation_deg'], 1, 2)} / {cell(e['reprojection_px'], 1, 1)}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--only", nargs="*", default=list(DRIVES))
    ap.add_argument("--trials", type=int, default=10)
    args = ap.parse_args()
    rows, totals = [], {k: [0, 0, 0] for k in SIZES}  # flagged, failed, trials
    for name in args.only:
        drive_dir, gt = prepare(name, args.work)
        gt.extras = {}
        gt_path = args.work / f"{name}_gt.yaml"
        gt.save(gt_path)
        out = args.work / f"{name}_check"
        t0 = time.perf_counter()
        proc = subprocess.run([CAMLIDAR, "check", str(drive_dir), "--calibration", str(gt_path), "--out", str(out),
                               "--force"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        doc = yaml.safe_load((out / "check.yaml").read_text())
        v, e = doc["verdict"], doc["estimated_error"]
        drive = compensated(open_dataset(drive_dir))
        frames = spread_frames(len(drive), N_FRAMES)
        images = [drive[i].load_image() for i in frames]
        scans = [drive[i].load_points() for i in frames]
        rng = np.random.default_rng(0)
        said: dict[str, list[str]] = {k: [] for k in SIZES}
        probe_s = []
        for size, spec in SIZES.items():
            for _ in range(args.trials):
                t1 = time.perf_counter()
                a = assess(images, scans, perturbed(gt, random_delta(rng, *spec)), frames=frames,
                           frames_are="of this drive")
                probe_s.append(time.perf_counter() - t1)
                said[size].append(a.verdict.status)
                totals[size][0] += a.verdict.status != "good"
                totals[size][1] += a.verdict.status == "failed"
                totals[size][2] += 1
        counts = {k: {s: said[k].count(s) for s in ("good", "uncertain", "failed")} for k in SIZES}
        rows.append(f"| {name} | {v['status']} (exit {proc.returncode}) | {estimate_cells(e)} | "
                    + " | ".join(f"{c['good']} / {c['uncertain']} / {c['failed']}" for c in counts.values())
                    + f" | {wall:.0f} | {np.median(probe_s):.0f} |")
        print(rows[-1], flush=True)
    summary = [f"| {k} | {t[2]} | {100 * t[0] / max(t[2], 1):.0f} % | {100 * t[1] / max(t[2], 1):.0f} % |"
               for k, t in totals.items()]
    text = "\n".join([
        "# `camlidar check` on the ground truth and on perturbed calibrations (issue #22)", "",
        f"{datetime.date.today().isoformat()}, commit {git_commit(ROOT)}, 2-core CPU box. Command: "
        f"`.venv/bin/python benchmarks/bench_check.py --work DIR --trials {args.trials}`. Big: 0.5 deg about a random "
        "axis, 5 cm in a random direction, focal +-3 %; small: 0.1 deg, 1 cm, +-0.5 %. 20 frames spread over "
        "each drive (check's default).", "",
        "| perturbation | trials | flagged (not good) | failed |", "|---|---|---|---|", *summary, "",
        "| drive | ground truth: verdict | its estimated error (cm / deg / px) | big: good / uncertain / failed | "
        "small: good / uncertain / failed | check wall [s] | probe per trial [s] |",
        "|---|---|---|---|---|---|---|", *rows, "", notes(RESULTS).lstrip("\n") or "## Notes\n",
    ])
    RESULTS.write_text(text.rstrip() + "\n")


if __name__ == "__main__":
    main()
