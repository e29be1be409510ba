"""The generic drive folder format and the image / scan readers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from camlidar.data.dataset import open_dataset
from camlidar.data.drive import open_folder, read_image, read_scan, write_scan
from camlidar.errors import InputError


def make_folder(root, n=3, times=None):
    (root / "images").mkdir(parents=True)
    (root / "scans").mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        img = rng.integers(0, 255, (8, 12, 3), dtype=np.uint8)
        cv2.imwrite(str(root / "images" / f"{i:06d}.png"), img)
        write_scan(root / "scans" / f"{i:06d}.bin", rng.normal(size=(20, 4)).astype(np.float32))
    if times is not None:
        (root / "timestamps.txt").write_text(times)
    return root


def test_open_folder(tmp_path):
    root = make_folder(tmp_path / "d", times="# image scan\n0.0 0.01\n0.1 0.11\n\n0.2 0.21\n")
    drive = open_folder(root)
    assert len(drive) == 3 and drive.layout == "folder" and drive.name == "d"
    assert [f.image_time for f in drive] == [0.0, 0.1, 0.2]
    assert [f.scan_time for f in drive] == [0.01, 0.11, 0.21]
    assert drive.image_size() == (12, 8)
    assert drive[1].load_image().shape == (8, 12, 3)
    assert drive[1].load_scan().shape == (20, 4)
    sub = drive.subset([2, 0])
    assert [f.image_path.stem for f in sub] == ["000002", "000000"]
    assert open_dataset(root).frames[0].image_path == drive.frames[0].image_path
    # One column: the scan time is the image time.
    (root / "timestamps.txt").write_text("1\n2\n3\n")
    assert [f.scan_time for f in open_folder(root)] == [1.0, 2.0, 3.0]
    assert open_folder(make_folder(tmp_path / "e"))[0].image_time is None


def test_folder_errors(tmp_path):
    root = make_folder(tmp_path / "d", times="0 0\n0.1 0.1\n")
    with pytest.raises(InputError, match="has 2 timestamps for 3 frames"):
        open_folder(root)
    (root / "timestamps.txt").write_text("0 0\nx y\n0.2 0.2\n")
    with pytest.raises(InputError, match="timestamps.txt: line 2"):
        open_folder(root)
    (root / "timestamps.txt").unlink()
    (root / "scans" / "000002.bin").rename(root / "scans" / "000009.bin")
    with pytest.raises(InputError, match="000009.bin: does not match image 000002.png"):
        open_folder(root)
    (root / "scans" / "000009.bin").unlink()
    with pytest.raises(InputError, match="3 images but 2 scans"):
        open_folder(root)
    with pytest.raises(InputError, match="images/ and scans/"):
        open_folder(tmp_path / "nothing")
    (tmp_path / "empty" / "images").mkdir(parents=True)
    (tmp_path / "empty" / "scans").mkdir()
    with pytest.raises(InputError, match="no images found"):
        open_folder(tmp_path / "empty")
    with pytest.raises(InputError, match="dataset not found"):
        open_dataset(tmp_path / "missing")
    (tmp_path / "odd").mkdir()
    with pytest.raises(InputError, match="unknown dataset layout"):
        open_dataset(tmp_path / "odd")
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(InputError, match="must be a folder"):
        open_dataset(tmp_path / "file.txt")


def test_read_image_formats(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    cv2.imwrite(str(tmp_path / "c.png"), rgb[:, :, ::-1])
    assert read_image(tmp_path / "c.png")[0, 0].tolist() == [200, 0, 0]
    cv2.imwrite(str(tmp_path / "g.png"), np.full((4, 5), 77, np.uint8))
    g = read_image(tmp_path / "g.png")
    assert g.shape == (4, 5, 3) and g[0, 0].tolist() == [77, 77, 77]
    cv2.imwrite(str(tmp_path / "g16.png"), np.full((4, 5), 257 * 100, np.uint16))
    assert read_image(tmp_path / "g16.png")[0, 0].tolist() == [100, 100, 100]
    bgra = np.zeros((4, 5, 4), np.uint8)
    bgra[..., 2] = 50  # red in BGRA
    bgra[..., 3] = 255
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    assert read_image(tmp_path / "a.png")[0, 0].tolist() == [50, 0, 0]
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(InputError, match="bad.png: cannot read the image"):
        read_image(tmp_path / "bad.png")


def test_read_scan(tmp_path):
    pts = np.arange(40, dtype=np.float32).reshape(10, 4)
    pts[3, 1] = np.nan
    write_scan(tmp_path / "s.bin", pts)
    with pytest.warns(UserWarning, match=r"s\.bin: 1 of 10 points with a non-finite coordinate dropped"):
        back = read_scan(tmp_path / "s.bin")
    assert back.shape == (9, 4) and back.dtype == np.float32
    assert np.array_equal(back, np.delete(pts, 3, axis=0))
    # nuScenes-style 5 columns
    write_scan(tmp_path / "s5.bin", np.ones((6, 5), np.float32))
    assert read_scan(tmp_path / "s5.bin", columns=5).shape == (6, 5)
    (tmp_path / "odd.bin").write_bytes(b"\0" * 18)
    with pytest.raises(InputError, match="odd.bin: corrupt scan: 18 bytes"):
        read_scan(tmp_path / "odd.bin")
    (tmp_path / "empty.bin").write_bytes(b"")
    with pytest.raises(InputError, match="empty.bin: the scan is empty"):
        read_scan(tmp_path / "empty.bin")
    write_scan(tmp_path / "nan.bin", np.full((3, 4), np.nan, np.float32))
    with pytest.raises(InputError, match="no finite points"):
        read_scan(tmp_path / "nan.bin")
    with pytest.raises(InputError, match="scan file not found"):
        read_scan(tmp_path / "missing.bin")


def test_deskewed_scan_is_cached_and_returned_as_a_copy(tmp_path):
    from dataclasses import replace

    from camlidar.data.drive import Compensation, Frame, _deskewed
    from camlidar.geometry.transforms import make_pose

    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-20, 20, (500, 3)), rng.uniform(-0.05, 0.05, 500), rng.uniform(0, 1, 500)])
    path = tmp_path / "t.bin"
    np.column_stack([pts[:, :3], pts[:, 4], pts[:, 3]]).astype(np.float32).tofile(path)
    times = np.array([0.0, 0.1, 0.2])
    poses = np.stack([make_pose(np.eye(3), [10.0 * t, 0.0, 0.0]) for t in times])
    plain = Frame(1, tmp_path / "i.png", path, scan_time=0.1, scan_fields=("x", "y", "z", "intensity", "time"))
    comp = replace(plain, compensation=Compensation(times, poses, 1, 0.15))
    first = comp.load_scan()
    assert id(comp) in _deskewed
    # 10 m/s along x: a point measured at +dt is 10 * (0.15 - 0.1 - dt) m further back at t_ref.
    expected = pts[:, 0] - 10.0 * (0.05 - pts[:, 3])
    np.testing.assert_allclose(first[:, 0], expected, atol=1e-4)
    first[:] = 0.0  # the caller's copy, not the cache's
    np.testing.assert_allclose(comp.load_scan()[:, 0], expected, atol=1e-4)
    # Another compensation of the same file is another frame object: not the cached scan.
    other = replace(plain, compensation=Compensation(times, poses, 1, 0.1))
    np.testing.assert_allclose(other.load_scan()[:, 0], pts[:, 0] - 10.0 * (0.0 - pts[:, 3]), atol=1e-4)
    plain.load_scan()
    assert id(plain) not in _deskewed  # raw scans are read, not kept
