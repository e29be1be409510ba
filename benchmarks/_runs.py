"""What the calibrate benchmarks share: one `camlidar calibrate` run in a child process, its
errors against a ground truth (read here only, never by calibrate), wall time and peak memory."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from camlidar import frames
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.metrics import POINT_SCANS, calibration_errors, point_projection_error_px

CAMLIDAR = str(Path(sys.executable).with_name("camlidar"))
# A wrapper whose own children's ru_maxrss is the one calibrate's: the peak of that run alone.
_PEAK = ("import resource, subprocess, sys; p = subprocess.run(sys.argv[1:]); "
         "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr); sys.exit(p.returncode)")


def run_camlidar(args: list[str]) -> tuple[float, float]:
    """``camlidar ARGS`` in a child process: (wall s, peak MB). Exit 3 (the run finished and its
    verdict is "failed": its products are written, as for 0) counts as finished."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _PEAK, CAMLIDAR, *map(str, args)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 3):
        raise RuntimeError(f"camlidar {' '.join(map(str, args[:2]))} failed ({proc.returncode}): "
                           f"{proc.stderr[-2000:]}")
    return wall, int(proc.stderr.strip().splitlines()[-1]) / 1024


def run_calibrate(drive: Path, out: Path, ground_truth: Calibration, extra: list[str] = ()) -> dict:
    """Errors (translation_cm, rotation_deg, reprojection_px; points_px, points_p90_px: see
    points_error), wall_s, peak_mb and the run's log."""
    wall, peak_mb = run_camlidar(["calibrate", drive, "--out", out, "--force", *extra])
    result = Calibration.load(out / "calibration.yaml")
    errors = {**calibration_errors(ground_truth, result), **points_error(spread_scans(drive), ground_truth, result)}
    log = json.loads((out / "log.json").read_text())
    verdict = (log.get("assessment") or {}).get("verdict", {}).get("status", "-")
    return {**errors, "wall_s": wall, "peak_mb": peak_mb, "log": log, "verdict": verdict,
            "edge": edge_search(log, ground_truth, result)}


def spread_scans(drive: Path) -> list[np.ndarray]:
    """The scans of the points figure on the drive folder (camlidar.frames.spread_scans)."""
    return frames.spread_scans(open_dataset(drive), POINT_SCANS)


def points_error(scans: list[np.ndarray], ground_truth: Calibration, result: Calibration) -> dict:
    """Where the result draws the LiDAR points on the images, against the ground truth
    (metrics.point_projection_error_px): median and 90th percentile in px over every point of
    ``scans`` the true calibration puts in the image."""
    px = np.concatenate([point_projection_error_px(ground_truth, result, p) for p in scans])
    return {"points_px": float(np.median(px)), "points_p90_px": float(np.percentile(px, 90))}


def edge_search(log: dict, ground_truth: Calibration, final: Calibration) -> dict | None:
    """What the edge search of an unclaimed translation did in a run (None: not run): the
    translation error before it, at the move it proposed and in the result (cm), the held-out
    frames' paired t, and whether the move was kept."""
    info = log.get("edge_translation")
    if not info or "change_m" not in info:
        return None
    change = np.asarray(info["change_m"], dtype=float)
    kept = bool(info.get("searched"))
    t, t_gt = final.T_cam_lidar[:3, 3], ground_truth.T_cam_lidar[:3, 3]
    before = t - change if kept else t
    return {"before_cm": 100 * float(np.linalg.norm(before - t_gt)),
            "proposed_cm": 100 * float(np.linalg.norm(before + change - t_gt)),
            "final_cm": 100 * float(np.linalg.norm(t - t_gt)),
            "held_out_t": (info.get("held_out") or {}).get("t"), "kept": kept}


def edge_cell(edge: dict | None) -> str:
    """A table cell: before -> proposed cm, the held-out t, kept or undone."""
    if edge is None:
        return "not run"
    t = edge["held_out_t"]
    return (f"{edge['before_cm']:.1f} -> {edge['proposed_cm']:.1f} cm, held-out t "
            f"{'-' if t is None else f'{t:.1f}'}, {'kept' if edge['kept'] else 'undone'}")


def git_commit(root: Path) -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=root).stdout.strip()


def keep_rows(path: Path, prefix: str, rerun: set[str], cells: int | None = None) -> list[str]:
    """Table rows of an earlier results file (starting with ``prefix``) whose first cell is not run
    again; with ``cells``, only rows of that many cells (a row of an older table, before a column
    was added, would not fit the new one)."""
    if not path.is_file():
        return []
    return [r for r in path.read_text().splitlines() if r.startswith(prefix)
            and r.split("|")[1].strip() not in rerun and (cells is None or r.count("|") - 1 == cells)]


def notes(path: Path) -> str:
    """What was written by hand below '## Notes' in an earlier results file."""
    old = path.read_text() if path.is_file() else ""
    return old[old.index("\n## Notes"):] if "\n## Notes" in old else ""
