"""Fault injection, slow cases: SIGINT / SIGTERM while structure-from-motion runs, and a scan of
5 million points.

SfM's incremental mapping is one long native call: before it ran in a worker process
(camlidar.init.worker) a Ctrl-C waited for it (the process had to be killed 30 s later) and its
``camlidar_sfm_*`` folder stayed behind. Here the signal must end the run within seconds, with
no --out, no temporary folder and no worker left running.
"""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from camlidar.sim.drive import simulate_drive
from fixtures.faults import (
    assert_interrupted,
    copy_drive,
    interrupt,
    listing,
    processes_mentioning,
    start_cli,
    wait_for,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def drive6(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """6 frames (~20 s to build): the initialization reaches SfM after ~20 s of LiDAR odometry."""
    return simulate_drive(tmp_path_factory.mktemp("faults_slow") / "drive6", frames=6, seed=3, progress=False,
                          sweep="instant")


def _in_sfm(tmpdir: Path) -> bool:
    """SfM's worker has started on its database (features, matching or mapping under way)."""
    return any(p.name == "database.db" for d in tmpdir.glob("camlidar_sfm_*") for p in d.rglob("*"))


@pytest.mark.parametrize("command,sig", [("initialize", signal.SIGINT), ("calibrate", signal.SIGTERM)],
                         ids=["initialize-SIGINT", "calibrate-SIGTERM"])
def test_signal_during_sfm_stops_at_once_and_cleans_up(command, sig, drive6, tmp_path):
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    out = tmp_path / "out"
    proc = start_cli([command, drive6, "--out", out], tmpdir)
    wait_for(lambda: _in_sfm(tmpdir), 240, proc)
    time.sleep(1.5)  # well inside COLMAP's native calls
    assert processes_mentioning(str(tmpdir)), "no SfM worker running"
    rc, seconds, err = interrupt(proc, sig)
    assert_interrupted(rc, err, sig)
    assert seconds < 5, seconds
    assert not out.exists(), listing(out)
    assert listing(tmpdir) == set()  # camlidar_sfm_* removed
    assert processes_mentioning(str(tmpdir)) == []  # the worker ended with it


_PEAK = r"""
import resource, sys
from camlidar.cli import main
rc = main(sys.argv[1:])
usage = [resource.getrusage(w).ru_maxrss for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
print(f"PEAK_RSS_KB {max(usage)}", file=sys.stderr)
sys.exit(rc)
"""


def test_scan_of_5_million_points_keeps_memory_bounded(drive4, tmp_path):
    d = copy_drive(drive4, tmp_path / "drive")
    scan = d / "scans" / "000000.bin"
    pts = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)
    reps = int(np.ceil(5_000_000 / len(pts)))
    big = np.tile(pts, (reps, 1))[:5_000_000]
    big[:, :3] += np.random.default_rng(5).normal(0, 0.01, (len(big), 3)).astype(np.float32)
    big.tofile(scan)
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    out = tmp_path / "out"
    # odometry on (the 5 M points go through KISS-ICP too), then the fast refinement from the truth
    proc = start_cli(["calibrate", d, "--out", out, "--init", d / "ground_truth.yaml", "--iterations", "1",
                      "--matcher", "edges", "--n-frames", "3"], tmpdir, script=_PEAK)
    _, err = proc.communicate(timeout=400)
    assert proc.returncode in (0, 3) and "Traceback" not in err, err[-3000:]
    peak_gb = int(re.search(r"PEAK_RSS_KB (\d+)", err).group(1)) / 1024**2
    assert peak_gb < 8.0, peak_gb
    assert (out / "calibration.yaml").is_file()
    print(f"peak RSS {peak_gb:.2f} GB")
