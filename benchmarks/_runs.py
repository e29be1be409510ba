"""What the calibrate benchmarks share: one `camlidar calibrate` run in a child process, its
errors against a ground truth (read here only, never by calibrate), wall time and peak memory."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from camlidar.data.calibration import Calibration
from camlidar.metrics import calibration_errors

CAMLIDAR = str(Path(sys.executable).with_name("camlidar"))
# A wrapper whose own children's ru_maxrss is the one calibrate's: the peak of that run alone.
_PEAK = ("import resource, subprocess, sys; p = subprocess.run(sys.argv[1:]); "
         "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr); sys.exit(p.returncode)")


def run_calibrate(drive: Path, out: Path, ground_truth: Calibration, extra: list[str] = ()) -> dict:
    """Errors (translation_cm, rotation_deg, reprojection_px), wall_s, peak_mb and the run's log."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _PEAK, CAMLIDAR, "calibrate", str(drive), "--out", str(out),
                           "--force", *extra], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"calibrate {drive} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    peak_kib = int(proc.stderr.strip().splitlines()[-1])
    errors = calibration_errors(ground_truth, Calibration.load(out / "calibration.yaml"))
    log = json.loads((out / "log.json").read_text())
    return {**errors, "wall_s": wall, "peak_mb": peak_kib / 1024, "log": log}


def git_commit(root: Path) -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=root).stdout.strip()


def keep_rows(path: Path, prefix: str, rerun: set[str]) -> list[str]:
    """Table rows of an earlier results file (starting with ``prefix``) whose first cell is not run again."""
    if not path.is_file():
        return []
    return [r for r in path.read_text().splitlines() if r.startswith(prefix)
            and r.split("|")[1].strip() not in rerun]


def notes(path: Path) -> str:
    """What was written by hand below '## Notes' in an earlier results file."""
    old = path.read_text() if path.is_file() else ""
    return old[old.index("\n## Notes"):] if "\n## Notes" in old else ""
