"""Rolling sweeps on simulated drives at 12 m/s: calibrate with and without motion compensation,
and the same seeds with instant sweeps (issue #20).

For each drive spec, ``camlidar simulate`` writes the rolling and the instant drive (same seed,
world, trajectory and rig; only the scans differ), then ``camlidar calibrate`` runs with no
guess on: the rolling drive (compensated, the default), the rolling drive with
``--no-motion-compensation``, and the instant drive. Errors against ``ground_truth.yaml``
(read here only), wall time and peak memory (the run's own ru_maxrss) go to
``benchmarks/results_sweep_sim.md``, one row per run, written after every run so that an
interrupted benchmark keeps what it measured (rows of drives not run again are kept).

Run (nothing else heavy at the same time; ~10 min per run on 2 cores):

    .venv/bin/python benchmarks/bench_sweep_sim.py --work /tmp/sweep_sim [--frames 30] [--only r31]
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
from dataclasses import replace
from pathlib import Path

from _runs import CAMLIDAR, notes, run_calibrate

from camlidar.data.calibration import Calibration
from camlidar.sim.drive import simulate_drive
from camlidar.sim.lidar import lidar_preset

ROOT = Path(__file__).resolve().parents[1]
# name: (camera preset, trajectory, seed); all hdl64 at 12 m/s
DRIVES = {"r31": ("kitti", "scurve", 31), "r32": ("wide", "scurve", 32), "r33": ("kitti", "turns", 33)}
VARIANTS = (("rolling", "rolling", []), ("rolling, --no-motion-compensation", "rolling", ["--no-motion-compensation"]),
            ("instant", "instant", []), ("instant, firings half a step later", "instant-offset", []),
            ("instant, firings a quarter step later", "instant-offset-0.25", []),
            ("instant, firings three quarters of a step later", "instant-offset-0.75", []))
# The instant drive with the LiDAR's firings this share of an azimuth step later (same world,
# trajectory and images, other points on the same surfaces): what the sampling alone changes in
# a calibrate result, against which the rolling-instant difference is read.
FIRING_OFFSETS = {"instant-offset": 0.5, "instant-offset-0.25": 0.25, "instant-offset-0.75": 0.75}


def simulate(work: Path, name: str, sweep: str, frames: int) -> Path:
    cam, traj, seed = DRIVES[name]
    out = work / "drives" / f"{name}_{sweep}"
    if (out / "ground_truth.yaml").is_file():
        return out
    if sweep in FIRING_OFFSETS:
        lidar = lidar_preset("hdl64")
        lidar = replace(lidar, azimuth_offset_deg=lidar.azimuth_step_deg * FIRING_OFFSETS[sweep])
        simulate_drive(out, frames=frames, seed=seed, camera=cam, lidar=lidar, trajectory=traj, speed=12.0,
                       sweep="instant", progress=False, force=True)
    else:
        subprocess.run([CAMLIDAR, "simulate", str(out), "--frames", str(frames), "--seed", str(seed), "--camera", cam,
                        "--trajectory", traj, "--speed", "12", "--sweep", sweep, "--force"], check=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--only", nargs="*", default=list(DRIVES))
    ap.add_argument("--variants", nargs="*", default=[v[0] for v in VARIANTS], help="labels of VARIANTS to run")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results_sweep_sim.md")
    args = ap.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout
    # Rows of earlier invocations (other drives) are kept; a drive run again replaces its rows.
    rows = [r for r in (args.out.read_text().splitlines() if args.out.is_file() else [])
            if r.startswith("| r") and not (r.split()[1] in args.only and r.split("|")[2].strip() in args.variants)]
    for name in args.only:
        for label, sweep, extra in [v for v in VARIANTS if v[0] in args.variants]:
            drive = simulate(args.work, name, sweep, args.frames)
            out = args.work / "runs" / f"{name}_{sweep}{'_nomc' if extra else ''}"
            r = run_calibrate(drive, out, Calibration.load(drive / "ground_truth.yaml"), extra)
            err, wall, rss = r, r["wall_s"], r["peak_mb"]
            odo = r["log"]["initialization"].get("lidar_odometry", {})
            row = (f"| {name} ({DRIVES[name][0]}, {DRIVES[name][1]}, seed {DRIVES[name][2]}) | {label} | "
                   f"{err['translation_cm']:.2f} | {err['rotation_deg']:.3f} | {err['reprojection_px']:.2f} | "
                   f"{odo.get('path_length_m', float('nan')):.1f} m, {odo.get('passes', 1)} passes | "
                   f"{wall:.0f} | {rss:.0f} |")
            rows.append(row)
            rows.sort(key=lambda x: (x.split()[1], [v[0] for v in VARIANTS].index(x.split("|")[2].strip())))
            write(args, rows, commit.strip())
            print(row, flush=True)


def write(args, rows: list[str], commit: str) -> None:
    cams = ", ".join(f"{k}: `--camera {c} --trajectory {t} --seed {s}`" for k, (c, t, s) in DRIVES.items())
    lines = [
        "# Rolling LiDAR sweeps at 12 m/s: calibrate with and without motion compensation",
        "",
        f"{datetime.date.today()}, commit {commit}, 2-core CPU box. Command: "
        f"`.venv/bin/python benchmarks/bench_sweep_sim.py --work DIR --frames {args.frames}`.",
        f"Drives: `camlidar simulate D --frames {args.frames} --speed 12 --sweep rolling|instant` with {cams} "
        "(hdl64). `camlidar calibrate D --out OUT` with no guess; errors vs ground_truth.yaml.",
        "",
        "| drive | scans | translation [cm] | rotation [°] | lens [px] | LiDAR odometry | wall [s] | peak RSS [MB] |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    args.out.write_text("\n".join(lines) + "\n" + notes(args.out))


if __name__ == "__main__":
    main()
