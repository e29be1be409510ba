"""Time and peak memory of each stage of the calibrate job, and end to end (issue #9).

Run by hand, nothing else heavy at the same time:

    .venv/bin/python benchmarks/bench_stages.py [--sim-frames 50] [--sim DIR] [--kitti DRIVE]
        [--e2e-frames 12] [--e2e-iterations 11] [--only sim|kitti]

Stages, in the order the job runs them: frame loading (every image and scan of the drive),
LiDAR odometry (KISS-ICP over the drive), SfM (COLMAP on the N_init selected frames),
hand-eye (time alignment, ground planes, motion alignment), the network (one cascade stage,
per frame, batches of 4 as in the job), one joint solve (3000 matches per frame), and the
whole ``calibrate`` job end to end (it repeats every stage). Memory: tracemalloc's peak of
Python-level allocations during the stage (numpy buffers included; torch's and COLMAP's C++
allocations are not seen) and the process's resident-set peak (ru_maxrss) at the end of the
stage; ru_maxrss never goes down, so it shows the highest RSS reached so far.

Writes benchmarks/results_stages.md (date, machine, git commit, the tables).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import torch

from camlidar.config import CalibrateConfig, InitConfig, RefineConfig
from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.data.dataset import open_dataset
from camlidar.data.kitti import load_ground_truth
from camlidar.evaluation.matches import Ranges, perturb_calibration
from camlidar.frames import spread_frames
from camlidar.init.frames import select_motion_frames as select_init_frames
from camlidar.init.handeye import hand_eye
from camlidar.init.odometry import lidar_odometry, poses_at_image_times
from camlidar.init.sfm import run_sfm
from camlidar.matching.infer import WEIGHTS_DIR, load_cascade
from camlidar.metrics import rotation_error_deg
from camlidar.optimize.joint import joint_optimize
from camlidar.pipeline import calibrate
from camlidar.predictors import network_predictor
from camlidar.sim.drive import simulate_drive

REPO = Path(__file__).resolve().parents[1]
KITTI_DAY = REPO.parent / "shared" / "data" / "kitti_raw" / "2011_09_26"
KITTI_DRIVE = KITTI_DAY / "2011_09_26_drive_0000_sync"


class Meter:
    """Wall time, CPU time, tracemalloc peak and ru_maxrss of one stage."""

    def __init__(self, rows: list[dict], name: str, per: int | None = None, note: str = ""):
        self.rows, self.name, self.per, self.note = rows, name, per, note

    def __enter__(self):
        tracemalloc.start()
        self.t0 = time.perf_counter()
        self.c0 = time.process_time()
        return self

    def __exit__(self, exc_type, exc, tb):
        wall = time.perf_counter() - self.t0
        cpu = time.process_time() - self.c0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
        note = self.note
        if exc is not None:  # a stage that fails (e.g. SfM registers too few frames) is reported, not fatal
            note = f"**failed**: {str(exc).splitlines()[0][:160]}"
        self.rows.append({"stage": self.name, "wall": wall, "cpu": cpu, "per": self.per,
                          "py_peak_mb": peak / 2**20, "rss_mb": rss, "note": note, "failed": exc is not None})
        print(f"  {self.name:<28} {wall:8.2f} s wall {cpu:8.2f} s CPU  py peak {peak / 2**20:7.1f} MB  "
              f"maxrss {rss:7.0f} MB", flush=True)
        # Swallow ordinary errors: the caller checks the row; Ctrl-C still stops the benchmark.
        return exc is not None and isinstance(exc, Exception)


def bench_drive(dataset: Path, label: str, gt, e2e_frames: int, e2e_iterations: int, n_init: int = 15,
                net_frames: int = 8) -> list[dict]:
    rows: list[dict] = []
    drive = open_dataset(dataset)
    n = len(drive)
    print(f"{label}: {dataset} ({n} frames, {drive.image_size()[0]}x{drive.image_size()[1]})", flush=True)

    with Meter(rows, "frame loading", per=n, note=f"all {n} images + scans"):
        images = [drive[i].load_image() for i in range(n)]
        scans = [drive[i].load_points() for i in range(n)]
    with Meter(rows, "LiDAR odometry (KISS-ICP)", per=n, note=f"{n} scans"):
        lidar_poses = lidar_odometry(drive)
    sel = select_init_frames(lidar_poses, n_init)
    sfm = he = None
    with Meter(rows, "SfM (COLMAP)", per=len(sel.indices), note=f"{len(sel.indices)} selected frames"):
        sfm = run_sfm(drive, sel.indices)
    # Motion alignment only: the ground-plane constraint's code is still changing; its time is in the
    # end-to-end row's initialization breakdown.
    if sfm is not None:
        with Meter(rows, "hand-eye (motion alignment)",
                   note=f"{len(sfm.poses)} registered frames, time alignment included, no ground planes"):
            lidar_at_images, _ = poses_at_image_times(drive, lidar_poses)
            reg = sorted(sfm.poses)
            he = hand_eye(np.array([sfm.poses[k] for k in reg]), lidar_at_images[reg])
    else:
        rows.append({"stage": "hand-eye (motion alignment)", "wall": 0.0, "cpu": 0.0, "per": None,
                     "py_peak_mb": 0.0, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                     "note": "not run: no SfM poses", "failed": True})

    with Meter(rows, "load cascade"):
        stages = load_cascade()
    # The network and the solve start from the initialization just computed, as in the job's first
    # iteration; where it failed or is outside stage 1's range, from the ground truth (timing only).
    init, init_note = None, "from the motion initialization"
    if sfm is not None and he is not None:
        init = Calibration(sfm.camera, he.T_cam_lidar)
    if gt is not None:
        if init is None or rotation_error_deg(gt.T_cam_lidar, init.T_cam_lidar) > \
                stages[0].perturbation.get("rotation_deg", 10):
            init, init_note = gt, "from the ground truth (the initialization failed or is out of range)"
    idx = spread_frames(n, net_frames)
    pred = network_predictor(stages, batch=4)
    ims = [images[i] for i in idx]
    scs = [scans[i] for i in idx]
    per_frame = None
    with Meter(rows, "network (stage 1)", per=len(idx), note=f"{len(idx)} frames, batches of 4, {init_note}"):
        per_frame = pred(ims, scs, init, 0)
    if per_frame is not None:
        rng = np.random.default_rng(0)
        pts, pix, conf = [], [], []
        for p, u, c in per_frame:
            k = rng.choice(len(p), min(3000, len(p)), replace=False)
            pts.append(p[k])
            pix.append(u[k])
            conf.append(c[k])
        m = sum(len(p) for p in pts)
        with Meter(rows, "joint solve (all free)", note=f"{m} matches"):
            joint_optimize(np.concatenate(pts), np.concatenate(pix), init, weights=np.concatenate(conf),
                           free="all", pp_prior_center=init.camera.params[2:4])
    del images, scans

    cfg = CalibrateConfig(n_frames=e2e_frames, report=False, init=InitConfig(n_frames=n_init),
                          refine=RefineConfig(n_total=e2e_iterations, n_intr=min(5, e2e_iterations)))
    res = None
    with tempfile.TemporaryDirectory() as tmp:
        with Meter(rows, "end to end (calibrate)", note=f"{e2e_frames} frames, {e2e_iterations} iterations, "
                   "no HTML report"):
            res = calibrate(dataset, Path(tmp) / "out", cfg, progress=False, ground_truth=gt)
    if res is None and gt is not None:
        # The target-less initialization failed on this drive: time the rest of the job from a given
        # initial calibration instead (ground truth, ±5 % intrinsics, 2° / 0.1 m off), as `calibrate --init`.
        given, _ = perturb_calibration(np.random.default_rng(0), gt, Ranges(2.0, 0.1, 0.05))
        with tempfile.TemporaryDirectory() as tmp:
            with Meter(rows, "end to end, given --init", note=f"{e2e_frames} frames, {e2e_iterations} iterations, "
                       "no initialization (it failed), no HTML report"):
                res = calibrate(dataset, Path(tmp) / "out", cfg, init=given, progress=False, ground_truth=gt)
    if res is None:
        return rows
    secs = res.log["seconds"]
    rows[-1]["note"] += "; inside: " + ", ".join(f"{k} {v:.0f} s" for k, v in secs.items() if k != "total")
    init_times = res.log.get("initialization", {}).get("stage_times_s") or {}
    if init_times:
        rows[-1]["note"] += " (initialization: " + ", ".join(f"{k} {v:.1f} s" for k, v in init_times.items()) + ")"
    if gt is not None:
        e = res.log["errors_vs_ground_truth"]["final"]
        rows[-1]["note"] += (f"; final error {e['translation_cm']:.1f} cm / {e['rotation_deg']:.2f}° / "
                             f"{e['reprojection_px']:.1f} px")
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| stage | wall [s] | per frame [s] | CPU [s] | Python peak [MB] | max RSS so far [MB] | notes |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        per = f"{r['wall'] / r['per']:.2f}" if r["per"] else ""
        lines.append(f"| {r['stage']} | {r['wall']:.2f} | {per} | {r['cpu']:.2f} | {r['py_peak_mb']:.1f} | "
                     f"{r['rss_mb']:.0f} | {r['note']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", type=Path, default=None, help="An existing simulated drive (else one is simulated).")
    ap.add_argument("--sim-frames", type=int, default=50)
    ap.add_argument("--sim-seed", type=int, default=9001)
    ap.add_argument("--kitti", type=Path, default=KITTI_DRIVE)
    ap.add_argument("--e2e-frames", type=int, default=12)
    ap.add_argument("--e2e-iterations", type=int, default=11)
    ap.add_argument("--only", choices=("sim", "kitti"), default=None)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results_stages.md")
    args = ap.parse_args(argv)
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    load = os.getloadavg()
    sections = []
    if args.only in (None, "sim"):
        sim = args.sim
        sim_note = ""
        if sim is None:
            sim = Path(tempfile.mkdtemp(prefix="bench-sim-")) / "drive"
            t0 = time.perf_counter()
            simulate_drive(sim, frames=args.sim_frames, seed=args.sim_seed, progress=False)
            sim_note = f" (simulated here in {time.perf_counter() - t0:.0f} s)"
        gt = Calibration.load(sim / "ground_truth.yaml")
        rows = bench_drive(sim, "simulated", gt, args.e2e_frames, args.e2e_iterations)
        n = len(list((sim / "images").glob("*.png")))
        sections.append(f"## Simulated drive: {n} frames, `camlidar simulate` defaults (KITTI lens, HDL-64, "
                        f"turns){sim_note}\n\n{table(rows)}")
    if args.only in (None, "kitti") and args.kitti.is_dir():
        gt = load_ground_truth(f"kitti:{args.kitti.parent}:image_02")
        rows = bench_drive(args.kitti, "KITTI", gt, args.e2e_frames, args.e2e_iterations)
        sections.append(f"## Real drive: `{args.kitti.relative_to(args.kitti.parents[2])}` (50 frames, 1242x375)"
                        f"\n\n{table(rows)}")
    header = [
        "# Pipeline stages: time and peak memory (benchmarks/bench_stages.py)",
        "",
        f"Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; git commit {commit}; "
        f"machine: {platform.machine()}, {os.cpu_count()} cores **shared with other jobs** "
        f"(load average {load[0]:.1f} at the start), torch {torch.__version__} CPU with "
        f"{torch.get_num_threads()} threads, python {platform.python_version()}.",
        f"Command: `{' '.join([Path(sys.executable).name, 'benchmarks/bench_stages.py', *(argv or sys.argv[1:])])}`",
        "",
        "Python peak = tracemalloc's peak of Python-level allocations during the stage (numpy included; torch "
        "and COLMAP C++ heaps not seen). Max RSS = the process's resident-set high-water mark at the end of the "
        "stage (never decreases). Timings on a shared 2-core machine are upper bounds.",
        f"Weights: {', '.join(p.name for p in sorted(WEIGHTS_DIR.glob('stage*.pt')))} from src/camlidar/weights.",
        "",
    ]
    text = "\n".join(header) + "\n" + "\n\n".join(sections) + "\n"
    atomic_write_text(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
