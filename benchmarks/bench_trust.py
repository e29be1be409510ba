"""Does the reported uncertainty cover the real error, and does the verdict match it? (issue #22)

Runs ``camlidar calibrate`` with no guess on the real drives with ground truth and on
simulated drives of different seeds, presets, trajectories, rigs and sweeps, then compares
each run's ``calibration.yaml`` (``uncertainty_1sigma``, ``not_determined``, ``verdict``)
with its actual error against the ground truth (read here only, never by calibrate):
per run the errors, the reported 1-sigma of the translation, rotation and lens, whether the
error lies within 2 sigma, and the verdict. Summary: the coverage (fraction within 2 sigma,
target 85-99 %) and median sigma / median error (target <= 3) per group.

Run (nothing else heavy at the same time; 2-7 min per run on 2 cores):

    .venv/bin/python benchmarks/bench_trust.py --work /tmp/trust [--only k0009 t50 ...] [--assess-only]

``--assess-only`` re-reads the runs' outputs in DIR and recomputes their verdict and
uncertainty with :func:`camlidar.trust.assess.assess_result` (what calibrate's stages after the
refinement do: the edge search of an unclaimed translation, then the assessment), for runs
made by code that had neither yet; the table then gives the translation error before that
search too.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import time
from pathlib import Path

import numpy as np
from _runs import CAMLIDAR, git_commit, notes, run_calibrate

from camlidar.data.calibration import Calibration
from camlidar.data.kitti import load_ground_truth
from camlidar.metrics import calibration_errors

ROOT = Path(__file__).resolve().parents[1]
DAY = ROOT.parent / "shared/data/kitti_raw/2011_09_26"
KITTI_D02 = "-0.3691481,0.1968681,0.001353473,0.0005677587,-0.06770705"  # calib_cam_to_cam.txt, D_02
SIM_FRAMES = 24
# name: simulate options (each run its own seed: a different world, rig noise and trajectory)
SIM: dict[str, list[str]] = {
    "t50": ["--seed", "50", "--trajectory", "turns"],
    "t51": ["--seed", "51", "--trajectory", "scurve", "--camera", "wide"],
    "t52": ["--seed", "52", "--trajectory", "turns", "--camera", "pinhole", "--lidar", "vlp32"],
    "t53": ["--seed", "53", "--trajectory", "straight"],
    "t54": ["--seed", "54", "--trajectory", "scurve", "--lidar", "os128"],
    "t55": ["--seed", "55", "--trajectory", "turns", "--sweep", "instant"],
    "t56": ["--seed", "56", "--trajectory", "scurve", "--sweep", "instant", "--camera", "wide"],
    "t57": ["--seed", "57", "--trajectory", "turns", "--speed", "12"],
    "t58": ["--seed", "58", "--trajectory", "scurve", "--speed", "12", "--camera", "wide"],
    "t59": ["--seed", "59", "--trajectory", "turns", "--rig", "roof"],
    "t60": ["--seed", "60", "--trajectory", "straight", "--rig", "roof"],
    "t61": ["--seed", "61", "--trajectory", "scurve", "--rig", "van"],
    "t62": ["--seed", "62", "--trajectory", "straight", "--rig", "van"],
    "t63": ["--seed", "63", "--trajectory", "stop-and-go"],
    "t64": ["--seed", "64", "--trajectory", "random", "--camera", "pinhole"],
    "t65": ["--seed", "65", "--trajectory", "turns", "--moving", "3"],
    "t66": ["--seed", "66", "--trajectory", "scurve", "--lidar", "vlp32", "--rig", "roof"],
}
REAL = ("k0000", "k0009", "k0009-lens")
NAMES = (*REAL, *SIM)
RESULTS = ROOT / "benchmarks/results_trust.md"
CODE = Path(__import__("camlidar").__file__).resolve().parents[2]  # the checkout calibrate runs (PYTHONPATH may pin one)


def prepare(name: str, work: Path) -> tuple[Path, Calibration]:
    gt_kitti = f"kitti:{DAY}:image_02"
    if name == "k0000":
        return DAY / "2011_09_26_drive_0000_sync", load_ground_truth(gt_kitti)
    if name == "k0009":
        return DAY / "2011_09_26_drive_0009_sync", load_ground_truth(gt_kitti)
    if name == "k0009-lens":
        out = work / "k0009_lens"
        if not (out / "ground_truth.yaml").is_file():
            subprocess.run([CAMLIDAR, "reimage", str(DAY / "2011_09_26_drive_0009_sync"), "--ground-truth", gt_kitti,
                            "--distortion", KITTI_D02, "--out", str(out), "--force"], check=True,
                           capture_output=True)
        return out, Calibration.load(out / "ground_truth.yaml")
    out = work / name
    if not (out / "ground_truth.yaml").is_file():
        subprocess.run([CAMLIDAR, "simulate", str(out), "--frames", str(SIM_FRAMES), *SIM[name], "--force"],
                       check=True, capture_output=True)
    return out, Calibration.load(out / "ground_truth.yaml")


def calibrate(name: str, work: Path) -> dict:
    """The run's record (errors, wall, peak), from DIR/NAME.json when it was run already."""
    rec_path = work / f"{name}.json"
    if rec_path.is_file():
        return json.loads(rec_path.read_text())
    drive, gt = prepare(name, work)
    r = run_calibrate(drive, work / f"{name}_out", gt)
    rec = {"name": name, "drive": str(drive), "wall_s": r["wall_s"], "peak_mb": r["peak_mb"],
           "commit": git_commit(CODE), "date": datetime.date.today().isoformat()}
    rec_path.write_text(json.dumps(rec, indent=1))
    return rec


def component_errors(gt: Calibration, est: Calibration) -> dict[str, np.ndarray]:
    """Signed per-component errors in the units of uncertainty_1sigma (rad, m, px)."""
    from camlidar.geometry.transforms import invert, matrix_to_rotvec

    d = est.T_cam_lidar @ invert(gt.T_cam_lidar)  # left: est = d . gt
    return {
        "rotation": matrix_to_rotvec(d[:3, :3]),
        "translation": est.T_cam_lidar[:3, 3] - gt.T_cam_lidar[:3, 3],
        "lens": est.camera.params[:4] - gt.camera.params[:4],
    }


def assess_row(name: str, work: Path, rec: dict, recompute: bool) -> dict:
    drive, gt = prepare(name, work)
    out = work / f"{name}_out"
    calib_path = out / "calibration.yaml"
    if recompute:
        from camlidar.trust.assess import assess_result

        t0 = time.perf_counter()
        est, trust = assess_result(drive, out, probe_cache=work / f"{name}_probe.json")
        rec["assess_s"] = time.perf_counter() - t0
        extras = trust.calibration_extras()
        (work / f"{name}_assessed.yaml").write_text(est.to_yaml())
    else:
        est = Calibration.load(calib_path)
        extras = est.extras
    err_before = calibration_errors(gt, Calibration.load(calib_path))
    err = calibration_errors(gt, est)
    comp = component_errors(gt, est)
    sig = extras.get("uncertainty_1sigma", {})
    groups = {"rotation": ("rx", "ry", "rz"), "translation": ("tx", "ty", "tz"), "lens": ("fx", "fy", "cx", "cy")}
    cover = {}
    for g, names in groups.items():
        s = np.array([np.nan if sig.get(n) is None else float(sig[n]) for n in names])
        e = np.abs(comp[g])
        known = np.isfinite(s)
        cover[g] = {"sigma": s.tolist(), "error": e.tolist(),
                    "within_2sigma": [bool(v) for v in (e[known] <= 2 * s[known])],
                    "not_determined": [n for n, k in zip(names, known) if not k]}
    return {"name": name, "errors": err, "errors_before": err_before, "cover": cover, "verdict": extras.get("verdict", {}),
            "wall_s": rec["wall_s"], "peak_mb": rec["peak_mb"], "assess_s": rec.get("assess_s")}


def summary(rows: list[dict]) -> list[str]:
    """Per run and group, the error's norm against the norm of the reported 1-sigma (translation
    m over tx, ty, tz; rotation rad over rx, ry, rz; lens px over fx, fy, cx, cy): within 2 sigma
    or not, and the medians' ratio. A run with a group component not determined makes no claim."""
    lines = ["| group | runs with a sigma | error within 2 sigma | median sigma / median error | runs not determined |",
             "|---|---|---|---|---|"]
    for g in ("translation", "rotation", "lens"):
        within, sig, err, nd = [], [], [], 0
        for r in rows:
            s = np.array(r["cover"][g]["sigma"], dtype=float)
            e = np.array(r["cover"][g]["error"], dtype=float)
            if not np.isfinite(s).all():
                nd += 1
                continue
            sig.append(float(np.linalg.norm(s)))
            err.append(float(np.linalg.norm(e)))
            within.append(err[-1] <= 2 * sig[-1])
        ratio = np.median(sig) / np.median(err) if err and np.median(err) > 0 else float("nan")
        lines.append(f"| {g} | {len(within)} | {100 * np.mean(within):.0f} % ({sum(within)}/{len(within)}) | "
                     f"{ratio:.2f} | {nd} |" if within else f"| {g} | 0 | - | - | {nd} |")
    return lines


def table(rows: list[dict]) -> list[str]:
    lines = ["| run | translation [cm] | rotation [°] | lens [px] | translation before the edge search [cm] | verdict "
             "| reasons | within 2σ (t / r / lens) | wall [s] |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        e, v, c = r["errors"], r["verdict"], r["cover"]
        before = r.get("errors_before", e)["translation_cm"]
        within = " / ".join(f"{sum(c[g]['within_2sigma'])}/{len(c[g]['within_2sigma'])}"
                            for g in ("translation", "rotation", "lens"))
        lines.append(f"| {r['name']} | {e['translation_cm']:.2f} | {e['rotation_deg']:.3f} | {e['reprojection_px']:.2f} "
                     f"| {before:.2f} | {v.get('status', '-')} | {'; '.join(v.get('reasons', []))[:300]} | {within} | "
                     f"{r['wall_s']:.0f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--only", nargs="*", default=list(NAMES), choices=NAMES)
    ap.add_argument("--assess-only", action="store_true", help="recompute the verdicts of runs already in --work")
    ap.add_argument("--recompute", action="store_true", help="recompute verdict and uncertainty from the outputs "
                    "(--assess-only keeps those already computed in --work)")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.only:
        if args.assess_only and not (args.work / f"{name}.json").is_file():
            continue
        try:
            rec = calibrate(name, args.work)
        except RuntimeError as exc:
            print(f"{name}: {exc}", flush=True)
            continue
        if args.assess_only or args.recompute:
            cached = args.work / f"{name}_assess.json"  # an assessment is ~1 min: kept for the next table
            if cached.is_file() and not args.recompute:
                rows.append(json.loads(cached.read_text()))
            else:
                rows.append(assess_row(name, args.work, rec, recompute=True))
                cached.write_text(json.dumps(rows[-1], default=float))
            print(table(rows[-1:])[-1], flush=True)
        else:
            print(f"{name}: done in {rec['wall_s']:.0f} s", flush=True)
    if not rows:
        return
    text = "\n".join([
        "# Uncertainty coverage and verdicts against the actual error (issue #22)", "",
        f"{datetime.date.today().isoformat()}, commit {git_commit(ROOT)}, 2-core CPU box. Command: "
        f"`.venv/bin/python benchmarks/bench_trust.py --work DIR`. Simulated drives: "
        f"`camlidar simulate D --frames {SIM_FRAMES} OPTIONS` (options in the script's SIM table); "
        "every run `camlidar calibrate DRIVE --out OUT` with no guess.", "",
        *summary(rows), "", *table(rows), "", notes(RESULTS).lstrip("\n") or "## Notes\n",
    ])
    RESULTS.write_text(text.rstrip() + "\n")


if __name__ == "__main__":
    main()
