"""Point-cloud folders: PCD (ASCII, binary, compressed) and PLY scans with the drivers' time fields."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from camlidar.data.clouds import point_times, read_cloud, scan_from_columns
from camlidar.data.drive import open_folder
from camlidar.errors import InputError
from camlidar.sim.drive import simulate_drive


@pytest.fixture(scope="module")
def sim2(tmp_path_factory) -> Path:
    return simulate_drive(tmp_path_factory.mktemp("clouds") / "d", frames=2, seed=8, progress=False)


def _write_ply(path: Path, rec: np.ndarray, ascii_: bool = False) -> None:
    kinds = {"f4": "float", "f8": "double", "u4": "uint", "u1": "uchar"}
    props = "".join(f"property {kinds[rec.dtype[n].str[1:]]} {n}\n" for n in rec.dtype.names)
    fmt = "ascii" if ascii_ else "binary_little_endian"
    head = f"ply\nformat {fmt} 1.0\nelement vertex {len(rec)}\n{props}end_header\n".encode()
    body = ("\n".join(" ".join(repr(float(v)) for v in row) for row in rec.tolist()) + "\n").encode() if ascii_ \
        else rec.tobytes()
    path.write_bytes(head + body)


def _as_cloud_folder(src: Path, dst: Path, writer) -> Path:
    """A copy of the drive with its scans rewritten by ``writer(points, times, scan_time, path_without_suffix)``."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("scans", "lidar.yaml"))
    (dst / "scans").mkdir()
    for f in open_folder(src):
        pts, times = f.load_raw()
        writer(pts, times, f.scan_time, dst / "scans" / f.scan_path.stem)
    return dst


@pytest.mark.parametrize("style", ["pcd-binary-ouster", "pcd-ascii-velodyne", "pcd-compressed-hesai", "ply-livox",
                                   "ply-ascii-none"])
def test_cloud_folders_read_as_the_bin_folder(sim2, tmp_path, style):
    from pypcd4 import Encoding, PointCloud

    def writer(pts, times, scan_time, stem):
        cols = [pts[:, i] for i in range(4)]
        names, types = ["x", "y", "z", "intensity"], [np.float32] * 4
        if "ouster" in style:
            names[3] = "reflectivity"
            names.append("t")
            types.append(np.uint32)
            cols.append(np.round((times - times.min()) * 1e9).astype(np.uint32))
            # Ouster stamps the sweep's start: the folder's scan time must say so.
        elif "velodyne" in style:
            names.append("time")
            types.append(np.float32)
            cols.append(times.astype(np.float32))
        elif "hesai" in style:
            names.append("timestamp")
            types.append(np.float64)
            cols.append(1.7e9 + scan_time + times)  # absolute; the folder's scan times are then 1.7e9 + those
        elif "livox" in style:
            names.append("offset_time")
            types.append(np.uint32)
            cols.append(np.round((times - times.min()) * 1e9).astype(np.uint32))
        if style.startswith("pcd"):
            enc = {"binary": Encoding.BINARY, "ascii": Encoding.ASCII, "compressed": Encoding.BINARY_COMPRESSED}
            pc = PointCloud.from_points([c.astype(t) for c, t in zip(cols, types)], names, types)
            pc.save(str(stem) + ".pcd", encoding=enc[style.split("-")[1]])
        else:
            rec = np.empty(len(pts), dtype=[(n, np.dtype(t).newbyteorder("<")) for n, t in zip(names, types)])
            for n, c in zip(names, cols):
                rec[n] = c
            _write_ply(Path(str(stem) + ".ply"), rec, ascii_="ascii" in style)

    dst = _as_cloud_folder(sim2, tmp_path / "d", writer)
    src = open_folder(sim2)
    # The time fields that count from the sweep's start need the scan stamped there, as their
    # drivers do; absolute ones need absolute scan times.
    rows = []
    for f in src:
        _, times = f.load_raw()
        shift = times.min() if ("ouster" in style or "livox" in style) else 0.0
        rows.append(f"{f.image_time + (1.7e9 if 'hesai' in style else 0):.9f} "
                    f"{f.scan_time + shift + (1.7e9 if 'hesai' in style else 0):.9f}")
    (dst / "timestamps.txt").write_text("\n".join(rows) + "\n")
    drive = open_folder(dst)
    assert drive[0].scan_path.suffix in (".pcd", ".ply")
    for f, g in zip(drive, src):
        (pa, ta), (pb, tb) = f.load_raw(), g.load_raw()
        tol = 1e-5 if "ascii" in style else 0.0
        assert pa.shape == pb.shape and np.abs(pa - pb).max() <= tol
        if style.endswith("none"):
            assert ta is None and f.point_times_from == "none"
        else:
            assert f.point_times_from == "time column"
            assert np.abs((ta + f.scan_time) - (tb + g.scan_time + (1.7e9 if "hesai" in style else 0))).max() < 1e-5


def test_time_units_follow_the_rule():
    assert np.allclose(point_times(np.array([0, 50_000_000], np.uint32), 10.0), [0.0, 0.05])
    assert np.allclose(point_times(np.array([-0.05, 0.05], np.float32), 10.0), [-0.05, 0.05])
    assert np.allclose(point_times(np.array([1.7e9, 1.7e9 + 0.1]), 1.7e9), [0.0, 0.1])
    rec = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    rec["x"][1] = np.nan
    pts, times = scan_from_columns(rec, None, "here")
    assert pts.shape == (2, 4) and times is None


def test_broken_cloud_files_name_the_file(tmp_path):
    bad = tmp_path / "a.pcd"
    bad.write_text("VERSION 0.7\nFIELDS x y\nnonsense\n")
    with pytest.raises(InputError, match="a.pcd"):
        read_cloud(bad)
    empty = tmp_path / "b.ply"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="the scan is empty"):
        read_cloud(empty)
    from pypcd4 import PointCloud

    rec = np.zeros(2, dtype=[("a", "<f4"), ("b", "<f4"), ("c", "<f4")])
    _write_ply(tmp_path / "c.ply", rec)
    with pytest.raises(InputError, match="c.ply: cannot read the point cloud"):
        read_cloud(tmp_path / "c.ply")
    PointCloud.from_points(np.zeros((2, 3), np.float32), ("a", "b", "c"), (np.float32,) * 3).save(tmp_path / "d.pcd")
    with pytest.raises(InputError, match="d.pcd: the point cloud has no x, y, z field"):
        scan_from_columns(read_cloud(tmp_path / "d.pcd"), None, tmp_path / "d.pcd")
