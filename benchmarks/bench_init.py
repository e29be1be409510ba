"""Benchmark of the target-less initialization (run by hand, one heavy job at a time).

    .venv/bin/python benchmarks/bench_init.py [--sim-root /tmp/sim] [--frames 60] [--n-init 20]
        [--drives turns:0,turns:1,...] [--kitti /work/shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync]
        [--out benchmarks/results_init.md]

Simulated drives are made with ``camlidar simulate`` into --sim-root when missing (minutes each).
For every drive it runs :func:`camlidar.init.initialize.initialize` and compares with ground
truth: focal length (%), principal point (px), extrinsic rotation (deg) and translation (cm);
beside it the MDPCalib-style fallback (hand-eye rotation without the ground plane, translation
reset to zero) so that "never worse than the fallback" can be read off. Ground truth is only
read here, never inside the algorithm.
"""

from __future__ import annotations

import argparse
import json
import pickle
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from camlidar.config import InitConfig
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.kitti import load_ground_truth
from camlidar.geometry.transforms import make_pose
from camlidar.init.handeye import hand_eye
from camlidar.init.initialize import initialize
from camlidar.metrics import reprojection_error_px, rotation_error_deg, translation_error

DEFAULT_DRIVES = "turns:0,turns:1,turns:2,scurve:0,scurve:1,scurve:2,straight:0"
KITTI = "/work/shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync"


def ensure_sim(root: Path, kind: str, seed: int, frames: int) -> Path:
    out = root / f"{kind}{seed}"
    if not (out / "ground_truth.yaml").is_file():
        cmd = [str(Path(sys.executable).parent / "camlidar"), "simulate", str(out), "--frames", str(frames),
               "--seed", str(seed), "--trajectory", kind, "--no-progress", "--force"]
        subprocess.run(cmd, check=True)
    return out


def evaluate(name: str, path: Path, gt: Calibration, n_init: int, save_dir: Path | None = None) -> dict:
    drive = open_dataset(path)
    t0 = time.perf_counter()
    try:
        res = initialize(drive, InitConfig(n_frames=n_init), progress=False)
    except Exception as exc:  # report the failure as a row, keep going
        return {"drive": name, "error": f"{type(exc).__name__}: {exc}", "total_s": time.perf_counter() - t0,
                "trace": traceback.format_exc(limit=3)}
    total = time.perf_counter() - t0
    if save_dir is not None:
        # The intermediate results, to re-run the hand-eye offline without SfM and odometry.
        save_dir.mkdir(parents=True, exist_ok=True)
        (save_dir / (name.replace(" ", "_") + ".pkl")).write_bytes(pickle.dumps(res))
    cam, g = res.calibration.camera, gt.camera
    T, Tg = res.calibration.T_cam_lidar, gt.T_cam_lidar  # noqa: N806
    # The rotation-only fallback of MDPCalib: hand-eye without ground, translation reset to zero.
    reg = sorted(res.sfm.poses)
    he0 = hand_eye(np.array([res.sfm.poses[k] for k in reg]), res.lidar_poses[reg])
    fb = make_pose(he0.T_cam_lidar[:3, :3], np.zeros(3))
    row = {
        "drive": name,
        "registered": f"{res.report['sfm']['registered']}/{res.report['sfm']['input_frames']}",
        "reproj_px": res.report["sfm"]["mean_reprojection_px"],
        "fx_pct": 100 * (cam.fx - g.fx) / g.fx,
        "fy_pct": 100 * (cam.fy - g.fy) / g.fy,
        "cx_px": cam.cx - g.cx,
        "cy_px": cam.cy - g.cy,
        "rot_deg": rotation_error_deg(Tg, T),
        "trans_cm": 100 * translation_error(Tg, T),
        "fallback_rot_deg": rotation_error_deg(Tg, fb),
        "fallback_trans_cm": 100 * translation_error(Tg, fb),
        "t_claimed": "".join("1" if c else "0" for c in res.report["hand_eye"]["translation_claimed"]),
        "structure_used": bool(res.report.get("structure", {}).get("used", False)),
        "structure_claimed": "".join("1" if c else "0"
                                     for c in res.report.get("structure", {}).get("translation_claimed", [])) or "-",
        "unobservable_warning": any("not observable" in w for w in res.warnings),
        "straight_warning": any("nearly straight" in w for w in res.warnings),
        "ground": f"{int(res.report['ground']['lidar_found'])}{int(res.report['ground']['camera_found'])}",
        "rot_div_deg": res.report["hand_eye"]["diversity"]["axis_singular_values_deg"][:2],
        "stage_s": res.report["stage_times_s"],
        "total_s": total,
        "warnings": res.warnings,
        "lens_px": reprojection_error_px(g, cam),
        "camera": [cam.fx, cam.fy, cam.cx, cam.cy, *cam.distortion],
        "camera_gt": [g.fx, g.fy, g.cx, g.cy, *g.distortion],
        "t_est": T[:3, 3].tolist(),
        "t_gt": Tg[:3, 3].tolist(),
    }
    return row


def to_markdown(rows: list[dict]) -> str:
    head = ("| drive | reg | reproj px | fx % | fy % | cx px | cy px | lens px | rot ° | trans cm | fallback rot ° / cm "
            "| hand-eye t claimed | surface BA used / t claimed | unobs. warn | straight warn | ground L/C | total s |")
    lines = [head, "|" + "---|" * 17]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['drive']} | failed: {r['error']} |" + " |" * 15 + f" {r['total_s']:.0f} |")
            continue
        lines.append(
            f"| {r['drive']} | {r['registered']} | {r['reproj_px']:.2f} | {r['fx_pct']:+.2f} | {r['fy_pct']:+.2f} "
            f"| {r['cx_px']:+.1f} | {r['cy_px']:+.1f} | {r['lens_px']:.2f} | {r['rot_deg']:.2f} "
            f"| {r['trans_cm']:.1f} "
            f"| {r['fallback_rot_deg']:.2f} / {r['fallback_trans_cm']:.1f} | {r['t_claimed']} "
            f"| {'yes' if r['structure_used'] else 'no'} / {r['structure_claimed']} "
            f"| {'yes' if r['unobservable_warning'] else 'no'} | {'yes' if r['straight_warning'] else 'no'} "
            f"| {r['ground']} | {r['total_s']:.0f} |")
    lines.append("")
    lines.append("Stage times (s):")
    lines.append("")
    for r in rows:
        if "stage_s" in r:
            lines.append(f"- {r['drive']}: " + ", ".join(f"{k} {v:.1f}" for k, v in r["stage_s"].items()))
    lines.append("")
    lines.append("Warnings:")
    lines.append("")
    for r in rows:
        for w in r.get("warnings", []):
            lines.append(f"- {r['drive']}: {w}")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-root", type=Path, default=Path("/tmp/sim"))
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--n-init", type=int, default=20)
    ap.add_argument("--drives", default=DEFAULT_DRIVES, help="comma list of kind:seed; empty for none")
    ap.add_argument("--kitti", default=KITTI, help="a KITTI raw drive folder; empty to skip")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_init.md"))
    ap.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    ap.add_argument("--save-dir", type=Path, default=None, help="pickle each InitResult here")
    args = ap.parse_args()
    rows = []
    for spec in [s for s in args.drives.split(",") if s]:
        kind, seed = spec.split(":")
        path = ensure_sim(args.sim_root, kind, int(seed), args.frames)
        row = evaluate(f"{kind} seed {seed}", path, Calibration.load(path / "ground_truth.yaml"), args.n_init,
                       args.save_dir)
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k not in ("warnings", "trace")}, default=float), flush=True)
    if args.kitti and Path(args.kitti).is_dir():
        gt = load_ground_truth(f"kitti:{args.kitti}:image_02")
        row = evaluate("KITTI 2011_09_26 (50 frames)", Path(args.kitti), gt, args.n_init, args.save_dir)
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k not in ("warnings", "trace")}, default=float), flush=True)
    md = to_markdown(rows)
    print(md)
    args.out.write_text("# Initialization benchmark\n\n" + " ".join(sys.argv) + "\n\n" + md)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2, default=float))


if __name__ == "__main__":
    main()
