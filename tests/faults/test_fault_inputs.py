"""Fault injection, inputs: every loader fed random bytes, truncated or inconsistent files.

Each case breaks one thing in a copy of a 4-frame simulated drive and runs ``camlidar
calibrate`` (or the loader) on it: a clean one-line refusal with nothing in --out, or, where
the data is still usable, a finished result that says what it dropped.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from camlidar.data.drive import open_folder, read_image, read_scan
from fixtures.faults import FAST_CALIBRATE, assert_refused, copy_drive, listing, run_cli

RNG = np.random.default_rng(26)


def _random(p: Path, n: int) -> None:
    p.write_bytes(RNG.bytes(n))


def _truncate(p: Path, n: int) -> None:
    p.write_bytes(p.read_bytes()[:n])


def _points(p: Path, pts: np.ndarray) -> None:
    np.ascontiguousarray(pts, dtype=np.float32).tofile(p)


def _timestamps(p: Path, text: str) -> None:
    p.write_text(text)


def _mixed_size(p: Path) -> None:
    img = cv2.imread(str(p))
    cv2.imwrite(str(p), cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2)))


# (case id, file under the drive, how it is broken, words the one-line error must hold)
REFUSALS = [
    ("image-random-bytes", "images/000001.png", lambda p: _random(p, 5000), "cannot read the image"),
    ("image-truncated", "images/000001.png", lambda p: _truncate(p, 2000), "cannot read the image"),
    ("image-empty", "images/000002.png", lambda p: _truncate(p, 0), "cannot read the image"),
    ("images-mixed-sizes", "images/000002.png", _mixed_size, "621x187"),
    ("scan-random-bytes", "scans/000001.bin", lambda p: _random(p, 10001), "not a multiple"),
    ("scan-truncated", "scans/000001.bin", lambda p: _truncate(p, 16 * 1000 + 5), "not a multiple"),
    ("scan-empty", "scans/000001.bin", lambda p: _truncate(p, 0), "the scan is empty"),
    ("scan-one-point", "scans/000001.bin", lambda p: _truncate(p, 16), "too few for LiDAR odometry"),
    ("scan-all-nan", "scans/000001.bin", lambda p: _points(p, np.full((500, 4), np.nan)), "no finite points"),
    ("scan-all-inf", "scans/000001.bin", lambda p: _points(p, np.full((500, 4), np.inf)), "no finite points"),
    ("lidar-yaml-random-bytes", "lidar.yaml", lambda p: _random(p, 300), "not a text file"),
    ("lidar-yaml-truncated", "lidar.yaml", lambda p: p.write_text("fields: [x, y, z, inten"), "malformed YAML"),
    ("lidar-yaml-wrong-fields", "lidar.yaml", lambda p: p.write_text("fields: [intensity, x, y, z]\n"),
     "must list distinct column names"),
    ("lidar-yaml-unknown-key", "lidar.yaml", lambda p: p.write_text("colums: [x, y, z, intensity]\n"),
     "unknown key(s) colums"),
    ("timestamps-random-bytes", "timestamps.txt", lambda p: _random(p, 300), "not a text file"),
    ("timestamps-truncated", "timestamps.txt", lambda p: _truncate(p, 20), "has 2 timestamps for 4 frames"),
    ("timestamps-out-of-order", "timestamps.txt", lambda p: _timestamps(p, "0.3 0.3\n0.1 0.1\n0.2 0.2\n0 0\n"),
     "not strictly increasing"),
    ("timestamps-duplicated", "timestamps.txt", lambda p: _timestamps(p, "0.1 0.1\n0.1 0.1\n0.2 0.2\n0.3 0.3\n"),
     "not strictly increasing"),
    ("timestamps-nan", "timestamps.txt", lambda p: _timestamps(p, "0 0\nnan nan\n0.2 0.2\n0.3 0.3\n"),
     "line 2: times must be finite"),
]


@pytest.mark.parametrize("case,rel,breaker,needle", REFUSALS, ids=[c[0] for c in REFUSALS])
def test_broken_drive_is_refused(case, rel, breaker, needle, drive4, tmp_path, capsys):
    d = copy_drive(drive4, tmp_path / "drive")
    breaker(d / rel)
    out = tmp_path / "out"
    assert_refused(run_cli(["calibrate", d, "--out", out], capsys), needle, out=out)


def _init_file(drive4: Path, tmp_path: Path, edit=None, raw: bytes | None = None) -> Path:
    p = tmp_path / "init.yaml"
    if raw is not None:
        p.write_bytes(raw)
    else:
        gt = yaml.safe_load((drive4 / "ground_truth.yaml").read_text())
        edit(gt)
        p.write_text(yaml.safe_dump(gt))
    return p


INIT_REFUSALS = [
    ("init-random-bytes", dict(raw=RNG.bytes(500)), "not a text file"),
    ("init-truncated", dict(raw=b"camera:\n  model: pinhole-radtan\n  width: 1242\n  fx: [1"), "malformed YAML"),
    ("init-nan", dict(edit=lambda g: g["camera"].__setitem__("fx", float("nan"))), "'camera.fx' must be finite"),
    ("init-inf-translation", dict(edit=lambda g: g["lidar_to_camera"]["translation"].__setitem__(0, float("inf"))),
     "finite"),
    ("init-wrong-model", dict(edit=lambda g: g["camera"].__setitem__("model", "fisheye-kb")),
     "only 'pinhole-radtan' is supported"),
    ("init-missing-key", dict(edit=lambda g: g["camera"].pop("fy")), "missing field 'camera.fy'"),
    ("init-wrong-image-size", dict(edit=lambda g: g["camera"].__setitem__("width", 640)), "640x375"),
]


@pytest.mark.parametrize("case,spec,needle", INIT_REFUSALS, ids=[c[0] for c in INIT_REFUSALS])
def test_broken_init_is_refused(case, spec, needle, drive4, tmp_path, capsys):
    init = _init_file(drive4, tmp_path, **spec)
    out = tmp_path / "out"
    assert_refused(run_cli(["calibrate", drive4, "--out", out, "--init", init], capsys), needle, out=out)


def test_holding_a_camera_that_is_not_given_is_refused(drive4, tmp_path, capsys):
    out = tmp_path / "out"
    res = run_cli(["initialize", drive4, "--out", out, "--hold-camera"], capsys)
    assert_refused(res, "--hold-camera", "a camera to hold is needed", out=out)
    extrinsic_only = tmp_path / "extrinsic.yaml"
    extrinsic_only.write_text(yaml.safe_dump({"lidar_to_camera": yaml.safe_load(
        (drive4 / "ground_truth.yaml").read_text())["lidar_to_camera"]}))
    res = run_cli(["initialize", drive4, "--out", out, "--camera", extrinsic_only, "--hold-camera"], capsys)
    assert_refused(res, str(extrinsic_only), "a camera to hold is needed", out=out)


@pytest.mark.parametrize("spec,needle", [("0:40", "outside the drive"), ("3:1", "selects no frame"),
                                         ("a:b", "--frames")], ids=["out-of-range", "empty", "not-a-spec"])
def test_frames_spec_is_refused_before_any_work(spec, needle, drive4, tmp_path, capsys):
    out = tmp_path / "out"
    assert_refused(run_cli(["calibrate", drive4, "--out", out, "--frames", spec], capsys), needle, out=out)


def test_refusal_names_a_path_with_spaces_and_non_ascii(drive4, tmp_path, capsys):
    d = copy_drive(drive4, tmp_path / "my drives" / "fahrt ü 東京")
    _truncate(d / "scans" / "000002.bin", 7)
    out = tmp_path / "résultat ü"
    assert_refused(run_cli(["calibrate", d, "--out", out], capsys), str(d / "scans" / "000002.bin"), out=out)


@pytest.mark.parametrize("kind", ["identical-points", "frame-0-repeated"])
def test_drive_without_motion_is_refused_after_the_odometry(kind, drive4, tmp_path, capsys):
    d = copy_drive(drive4, tmp_path / "drive")
    for k in range(4):
        if kind == "identical-points":  # every point of every scan at one spot
            _points(d / "scans" / f"{k:06d}.bin", np.tile([5.0, 1.0, 0.5, 0.3], (5000, 1)))
        elif k > 0:  # the car standing still: the same scan and image four times
            (d / "scans" / f"{k:06d}.bin").write_bytes((d / "scans" / "000000.bin").read_bytes())
            (d / "images" / f"{k:06d}.png").write_bytes((d / "images" / "000000.png").read_bytes())
    out = tmp_path / "out"
    assert_refused(run_cli(["initialize", d, "--out", out], capsys), "needs a drive that moves", out=out)


# ------------------------------------------------------------------ usable data: loaded, and said
def test_scan_of_random_floats_keeps_the_finite_rows_and_says_so(tmp_path):
    p = tmp_path / "scan.bin"
    _random(p, 16 * 4000)  # random float32 bit patterns: some NaN / Inf, many absurd
    raw = np.fromfile(p, dtype=np.float32).reshape(-1, 4)
    n_bad = int((~np.isfinite(raw[:, :3]).all(axis=1)).sum())
    assert n_bad > 0
    with pytest.warns(UserWarning, match=f"{n_bad} of 4000 points with a non-finite coordinate dropped"):
        pts = read_scan(p)
    assert len(pts) == 4000 - n_bad and np.isfinite(pts[:, :3]).all()


def test_grayscale_8_and_16_bit_images_load_as_rgb(drive4, tmp_path):
    src = cv2.imread(str(drive4 / "images" / "000000.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(tmp_path / "g8.png"), src)
    cv2.imwrite(str(tmp_path / "g16.png"), src.astype(np.uint16) * 257)
    g8, g16 = read_image(tmp_path / "g8.png"), read_image(tmp_path / "g16.png")
    assert g8.shape == g16.shape == (*src.shape, 3) and g8.dtype == g16.dtype == np.uint8
    assert np.array_equal(g8[:, :, 0], src) and np.array_equal(g16[:, :, 1], src)


def _fast_calibrate(drive: Path, out: Path, init: Path, capsys, *extra) -> object:
    return run_cli(["calibrate", drive, "--out", out, "--init", init, *FAST_CALIBRATE, *extra], capsys)


def test_nan_and_inf_points_are_dropped_and_said_in_a_finished_calibration(drive4, tmp_path, capsys):
    d = copy_drive(drive4, tmp_path / "drive")
    for k in range(4):
        p = d / "scans" / f"{k:06d}.bin"
        pts = np.fromfile(p, dtype=np.float32).reshape(-1, 4)
        pts[::50, 0], pts[1::50, 2] = np.nan, np.inf
        _points(p, pts)
    out = tmp_path / "out"
    res = _fast_calibrate(d, out, drive4 / "ground_truth.yaml", capsys)
    assert res.rc == 0, res.err[-2000:]
    assert "points with a non-finite coordinate dropped" in res.err and "Traceback" not in res.err
    assert (out / "calibration.yaml").is_file() and not [p for p in listing(out) if "partial" in p]


def test_16_bit_grayscale_drive_at_a_non_ascii_path_calibrates(drive4, tmp_path, capsys):
    d = copy_drive(drive4, tmp_path / "Fahrten mit Leerzeichen" / "drïve é 東京")
    for p in sorted((d / "images").iterdir()):
        gray = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(p), gray.astype(np.uint16) * 257)
    assert open_folder(d).check_image_sizes() == (1242, 375)
    out = tmp_path / "résultat ü"
    res = _fast_calibrate(d, out, drive4 / "ground_truth.yaml", capsys)
    assert res.rc == 0, res.err[-2000:]
    assert (out / "calibration.yaml").is_file() and (out / "report.html").is_file()


def test_init_lens_folding_inside_the_image_finishes_and_says_so(drive4, tmp_path, capsys):
    # k2 = -2: the radial map turns back at a distorted radius of 0.45, the image corner is at 0.69
    init = _init_file(drive4, tmp_path, edit=lambda g: g["camera"].__setitem__("distortion", [0.0, -2.0, 0, 0, 0]))
    out = tmp_path / "out"
    res = _fast_calibrate(drive4, out, init, capsys)
    assert res.rc in (0, 3), res.err[-2000:]  # 3: judged failed, files written all the same
    assert "the initial lens is implausible: the lens folds inside the image" in res.out
    log = yaml.safe_load((out / "log.json").read_text())
    assert any("folds inside the image" in w for w in log["warnings"])
    # The warning doubts the result, and the log says so for a later assessment (trust.assess_result).
    assert [w for w in log["concerns"] if "the initial lens is implausible" in w]
    assert set(log["concerns"]) <= set(log["warnings"])
    assert log["assessment"]["verdict"]["status"] != "good"
