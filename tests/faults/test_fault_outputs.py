"""Fault injection, outputs: an existing or read-only --out, a full disk, ``camlidar check``'s
refusals, and SIGINT / SIGTERM while the results are written.

A refused or interrupted run writes nothing in --out (an earlier result stays byte for byte),
leaves no staging or temporary folder, and says so in one line.
"""

from __future__ import annotations

import errno
import os
import signal
from pathlib import Path

import numpy as np
import pytest
import yaml

import camlidar.data.calibration as calibration_mod
import camlidar.pipeline as pipeline_mod
from camlidar.data.calibration import Calibration
from camlidar.init.initialize import InitResult
from camlidar.outputs import staged_output
from fixtures.faults import (
    FAST_CALIBRATE,
    assert_interrupted,
    assert_refused,
    interrupt,
    listing,
    run_cli,
    start_cli,
    wait_for,
)


def _fake_initialize(drive4: Path):
    """initialize() replaced by the drive's ground truth at once: these cases are about the writing."""
    calib = Calibration.load(drive4 / "ground_truth.yaml")

    def fake(drive, config=None, progress=True, camera=None, hold_camera=False):
        return InitResult(calib, {"sfm": {"registered": 4, "input_frames": 4, "mean_reprojection_px": 0.5}})

    return fake


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p: (folder / p).read_bytes() for p in sorted(listing(folder)) if (folder / p).is_file()}


def _enospc_on(name: str, monkeypatch):
    """Every atomic write of a file called ``name`` fails as on a full disk."""
    real = calibration_mod.atomic_write_bytes

    def write(path, data):
        if Path(path).name == name:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(path, data)

    monkeypatch.setattr(calibration_mod, "atomic_write_bytes", write)


def test_existing_out_without_force_is_refused(drive4, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "calibration.yaml").write_text("an earlier result\n")
    before = _snapshot(out)
    res = run_cli(["calibrate", drive4, "--out", out], capsys)
    assert_refused(res, "already holds a result", "--force")
    assert _snapshot(out) == before


def test_full_disk_while_initialize_writes_keeps_the_earlier_result(drive4, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(pipeline_mod, "initialize", _fake_initialize(drive4))
    out = tmp_path / "out"
    assert run_cli(["initialize", drive4, "--out", out], capsys).rc == 0
    before = _snapshot(out)
    assert set(before) == {"initial.yaml", "initialize.json"}
    _enospc_on("initialize.json", monkeypatch)  # the second of the two files
    res = run_cli(["initialize", drive4, "--out", out, "--force"], capsys)
    assert_refused(res, "No space left on device")
    assert _snapshot(out) == before and listing(out) == set(before)


def test_full_disk_while_calibrate_writes_keeps_the_earlier_result(drive4, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    for name in ("calibration.yaml", "log.json", "report.html"):
        (out / name).write_text(f"earlier {name}\n")
    before = _snapshot(out)
    _enospc_on("log.json", monkeypatch)
    res = run_cli(["calibrate", drive4, "--out", out, "--init", drive4 / "ground_truth.yaml", "--force",
                   *FAST_CALIBRATE], capsys)
    assert "Traceback" not in res.err and res.rc == 2, res.err[-2000:]
    assert res.err.strip().splitlines()[-1].startswith("camlidar: error: ") and "No space left" in res.err
    assert _snapshot(out) == before and listing(out) == set(before)


def test_read_only_out_parent_is_refused(drive4, tmp_path, capsys, monkeypatch):
    parent = tmp_path / "read-only"
    parent.mkdir()
    out = parent / "out"
    real_mkdir = Path.mkdir

    def mkdir(self, *a, **k):
        # As root (CI containers) chmod does not stop a write: the kernel's answer is injected instead.
        if Path(self).is_relative_to(parent):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self))
        return real_mkdir(self, *a, **k)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    res = run_cli(["calibrate", drive4, "--out", out, "--init", drive4 / "ground_truth.yaml", *FAST_CALIBRATE],
                  capsys)
    assert_refused(res, "Permission denied", str(out), out=out)


def test_read_only_out_parent_is_refused_before_any_work(drive4, tmp_path, capsys, monkeypatch):
    parent = tmp_path / "read-only"
    parent.mkdir()
    real_access = os.access
    # As root os.access says yes to everything: the answer a user would get is injected.
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == parent else real_access(p, mode))
    monkeypatch.setattr(pipeline_mod, "open_dataset", lambda *a, **k: pytest.fail("the drive was loaded"))
    res = run_cli(["calibrate", drive4, "--out", parent / "out"], capsys)
    assert_refused(res, "cannot write there", f"{parent} is not writable", out=parent / "out")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_read_only_out_parent_is_refused_chmod(drive4, tmp_path, capsys):
    parent = tmp_path / "read-only"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        res = run_cli(["initialize", drive4, "--out", parent / "out"], capsys)
    finally:
        parent.chmod(0o755)
    assert_refused(res, "Permission denied", out=parent / "out")


def test_staged_output_interrupted_leaves_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt), staged_output(out) as stage:
        (stage / "calibration.yaml").write_text("half")
        raise KeyboardInterrupt
    assert not out.exists()


# ------------------------------------------------------------------------------- camlidar check
def test_check_bad_calibration_file_is_refused(drive4, tmp_path, capsys):
    bad = tmp_path / "calibration.yaml"
    bad.write_bytes(np.random.default_rng(7).bytes(400))
    out = tmp_path / "out"
    assert_refused(run_cli(["check", drive4, "--calibration", bad, "--out", out], capsys), "not a text file", out=out)


def test_check_wrong_image_size_is_refused(drive4, tmp_path, capsys):
    gt = yaml.safe_load((drive4 / "ground_truth.yaml").read_text())
    gt["camera"]["height"] = 480
    calib = tmp_path / "calibration.yaml"
    calib.write_text(yaml.safe_dump(gt))
    out = tmp_path / "out"
    assert_refused(run_cli(["check", drive4, "--calibration", calib, "--out", out], capsys), "1242x480", "1242x375",
                   out=out)


def test_check_existing_out_without_force_is_refused(drive4, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "check.yaml").write_text("an earlier check\n")
    before = _snapshot(out)
    res = run_cli(["check", drive4, "--calibration", drive4 / "ground_truth.yaml", "--out", out], capsys)
    assert_refused(res, "already holds a result")
    assert _snapshot(out) == before


# ------------------------------------------------------------------- signals while writing results
# The child replaces the stage before the writing (initialize) and makes the writing slow, touching
# MARKER once its first file is written: the signal then comes in the middle of the writing.
_WRITING = r"""
import pathlib, sys, time
import camlidar.data.calibration as dc
import camlidar.pipeline as pl
from camlidar.cli import main
from camlidar.data.calibration import Calibration
from camlidar.init.initialize import InitResult
marker, gt, args = pathlib.Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
calib = Calibration.load(gt)
pl.initialize = lambda *a, **k: InitResult(calib, {"sfm": {"registered": 4, "input_frames": 4,
                                                           "mean_reprojection_px": 0.5}})
real = dc.atomic_write_bytes
def slow(path, data):
    real(path, data)
    marker.touch()
    time.sleep(60)
dc.atomic_write_bytes = slow
sys.exit(main(args))
"""


@pytest.mark.parametrize("command,sig", [("initialize", signal.SIGINT), ("initialize", signal.SIGTERM),
                                         ("calibrate", signal.SIGTERM)],
                         ids=["initialize-SIGINT", "initialize-SIGTERM", "calibrate-SIGTERM"])
def test_signal_while_writing_leaves_no_partial_out(command, sig, drive4, tmp_path):
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    marker, out = tmp_path / "writing", tmp_path / "out"
    gt = drive4 / "ground_truth.yaml"
    extra = ["--init", gt, *FAST_CALIBRATE] if command == "calibrate" else []
    proc = start_cli([marker, gt, command, drive4, "--out", out, *extra], tmpdir, script=_WRITING)
    wait_for(marker.exists, 120, proc)
    assert any(".camlidar-partial-" in p for p in listing(out))  # it is writing, staged
    rc, seconds, err = interrupt(proc, sig)
    assert_interrupted(rc, err, sig)
    assert seconds < 5
    assert not out.exists(), listing(out)
    assert listing(tmpdir) == set()
