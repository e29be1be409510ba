"""A drive: synchronised camera images and LiDAR scans, read lazily frame by frame.

Readers for each on-disk layout return a :class:`Drive`; :func:`open_dataset` picks the
reader from the folder's layout. The generic folder format is::

    DATASET/images/000000.png …      camera images (png or jpg)
    DATASET/scans/000000.bin …       float32 x, y, z, intensity (KITTI layout), LiDAR frame
    DATASET/timestamps.txt           optional: "image_time scan_time" per frame, seconds
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from camlidar.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def read_image(path: str | os.PathLike) -> np.ndarray:
    """An image as (H,W,3) uint8 RGB (grey images are repeated to 3 channels)."""
    path = Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(path, "cannot read the image (missing, empty or not an image)")
    if img.dtype == np.uint16:
        img = (img / 257.0).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def read_scan(path: str | os.PathLike, columns: int = 4) -> np.ndarray:
    """A KITTI-layout scan as (N, columns) float32; at least x, y, z."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "scan file not found")
    size = path.stat().st_size
    if size == 0:
        raise InputError(path, "the scan is empty")
    if size % (4 * columns) != 0:
        raise InputError(path, f"corrupt scan: {size} bytes is not a multiple of {columns} float32 values")
    pts = np.fromfile(path, dtype=np.float32).reshape(-1, columns)
    finite = np.isfinite(pts[:, :3]).all(axis=1)
    if not finite.any():
        raise InputError(path, "corrupt scan: no finite points")
    return pts[finite]


def write_scan(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write (N,4) x, y, z, intensity as float32 (KITTI layout)."""
    np.ascontiguousarray(points, dtype=np.float32).tofile(path)


@dataclass
class Frame:
    """One image with its scan. Times are seconds; None when the drive has none."""

    index: int
    image_path: Path
    scan_path: Path
    image_time: float | None = None
    scan_time: float | None = None
    scan_columns: int = 4

    def load_image(self) -> np.ndarray:
        return read_image(self.image_path)

    def load_scan(self) -> np.ndarray:
        """(N,4) float32: x, y, z, intensity in the LiDAR frame."""
        pts = read_scan(self.scan_path, self.scan_columns)
        return pts[:, :4] if pts.shape[1] >= 4 else np.concatenate([pts, np.zeros((len(pts), 1), np.float32)], 1)

    def load_points(self) -> np.ndarray:
        """(N,3) float64 x, y, z in the LiDAR frame: what every geometric step works on."""
        return self.load_scan()[:, :3].astype(np.float64)


@dataclass
class Drive:
    """An ordered list of frames from one camera and one LiDAR."""

    name: str
    root: Path
    frames: list[Frame] = field(default_factory=list)
    layout: str = "folder"

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> Frame:
        return self.frames[i]

    def __iter__(self):
        return iter(self.frames)

    def image_size(self) -> tuple[int, int]:
        """(width, height) of the first image."""
        img = cv2.imread(str(self.frames[0].image_path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(self.frames[0].image_path, "cannot read the image")
        return int(img.shape[1]), int(img.shape[0])

    def subset(self, indices) -> Drive:
        return Drive(self.name, self.root, [self.frames[i] for i in indices], self.layout)


def list_files(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in suffixes and not p.name.startswith("."))


def read_timestamps(path: Path, n: int) -> list[tuple[float | None, float | None]]:
    """``timestamps.txt``: one line per frame, "image_time [scan_time]"."""
    rows: list[tuple[float | None, float | None]] = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or line.lstrip().startswith("#"):
            continue
        try:
            vals = [float(p) for p in parts[:2]]
        except ValueError:
            raise InputError(path, f"line {lineno}: expected 'image_time scan_time' in seconds") from None
        rows.append((vals[0], vals[1] if len(vals) > 1 else vals[0]))
    if len(rows) != n:
        raise InputError(path, f"has {len(rows)} timestamps for {n} frames")
    return rows


def open_folder(root: str | os.PathLike) -> Drive:
    """Read the generic folder format (see the module docstring)."""
    root = Path(root)
    images_dir, scans_dir = root / "images", root / "scans"
    for d in (images_dir, scans_dir):
        if not d.is_dir():
            raise InputError(d, "folder not found (the generic format needs images/ and scans/)")
    images = list_files(images_dir, IMAGE_SUFFIXES)
    scans = list_files(scans_dir, (".bin",))
    if not images:
        raise InputError(images_dir, "no images found")
    if len(images) != len(scans):
        raise InputError(root, f"{len(images)} images but {len(scans)} scans: counts must match")
    for img, scan in zip(images, scans):
        if img.stem != scan.stem:
            raise InputError(scan, f"does not match image {img.name}: names must pair up")
    times: list[tuple[float | None, float | None]] = [(None, None)] * len(images)
    ts = root / "timestamps.txt"
    if ts.is_file():
        times = read_timestamps(ts, len(images))
    frames = [
        Frame(i, img, scan, t[0], t[1]) for i, (img, scan, t) in enumerate(zip(images, scans, times))
    ]
    return Drive(root.name, root, frames, "folder")
