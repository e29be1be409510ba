"""A drive: synchronised camera images and LiDAR scans, read lazily frame by frame.

Readers for each on-disk layout return a :class:`Drive`; :func:`open_dataset` picks the
reader from the folder's layout. The generic folder format is::

    DATASET/images/000000.png …      camera images (png or jpg)
    DATASET/scans/000000.bin …       float32 x, y, z, intensity (KITTI layout), LiDAR frame
                                     (or .pcd / .ply with any fields: camlidar.data.clouds)
    DATASET/timestamps.txt           optional: "image_time scan_time" per frame, seconds
    DATASET/images_NAME/ …           optional: more cameras beside the same LiDAR (``--camera
                                     images_NAME``), with images_NAME_timestamps.txt where their
                                     times differ
    DATASET/lidar.yaml               optional: the scans' columns and the LiDAR's sweep

``lidar.yaml`` declares scans with per-point times (what ``camlidar simulate`` writes for a
rolling sweep)::

    fields: [x, y, z, intensity, time]   # float32 columns of scans/*.bin, in this order
    # time: seconds relative to the scan's timestamp (timestamps.txt, 2nd column)
    sweep: {period_s: 0.1, spin: -1, start_azimuth_deg: 180.0, stamp_fraction: 0.5}

``fields`` must start with x, y, z; ``intensity`` and a time (``time``, ``t`` or
``timestamp``, seconds) are optional, other columns are read and ignored. PCD and PLY scans
name their fields in their own headers (times in the drivers' units, see
:mod:`camlidar.data.clouds`); ``lidar.yaml`` then gives the sweep only. ``sweep`` (optional)
is the azimuth model that gives scans without a time column their points' times
(:class:`camlidar.geometry.sweep.SweepModel`). Without either, the scans are taken as
motion-compensated already (each one at a single instant).
"""

from __future__ import annotations

import math
import os
import warnings
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from camlidar.data.clouds import CLOUD_SUFFIXES, read_cloud, scan_from_columns, time_field
from camlidar.data.yamlfile import read_yaml_mapping
from camlidar.errors import InputError
from camlidar.geometry.sweep import SweepModel, deskew

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
# Motion-compensated scans kept in memory (see Frame.load_scan): the initialization and the
# refinement read the same deskewed scans several times (KITTI 0009: 241 deskews of 51 scans,
# 19 s), and 64 scans of a 64-beam LiDAR are ~120 MB.
DESKEWED_CACHE_SCANS = 64
_deskewed: OrderedDict[int, tuple[weakref.ref, np.ndarray]] = OrderedDict()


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


TIME_FIELDS = ("time", "t", "timestamp")
KITTI_FIELDS = ("x", "y", "z", "intensity")


def read_scan(path: str | os.PathLike, columns: int = 4) -> np.ndarray:
    """A KITTI-layout scan as (N, columns) float32; at least x, y, z. Rows with a non-finite
    coordinate are dropped."""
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
    if not finite.all():
        # Dropped, and said (once per file: warnings repeat per message): a scan half NaN is a broken driver.
        warnings.warn(f"{path}: {int((~finite).sum())} of {len(pts)} points with a non-finite coordinate dropped",
                      stacklevel=2)
    return pts[finite]


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of an image: from a PNG's header when it is one (~1000x faster than
    decoding), otherwise by reading it."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
    except OSError:
        raise InputError(path, "cannot read the image (missing or unreadable)") from None
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(path, "cannot read the image (missing, empty or not an image)")
    return int(img.shape[1]), int(img.shape[0])


def write_scan(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write (N,4) x, y, z, intensity as float32 (KITTI layout)."""
    np.ascontiguousarray(points, dtype=np.float32).tofile(path)


@dataclass(frozen=True)
class Compensation:
    """What motion-compensates one scan: the drive's LiDAR odometry and the target instant.

    ``times``/``poses``: every scan's timestamp (M,) and LiDAR world pose (M,4,4) (shared by all
    frames of a drive); ``k``: this scan; ``t_ref``: the absolute time the points are brought
    to (the image's exposure).
    """

    times: np.ndarray
    poses: np.ndarray
    k: int
    t_ref: float


@dataclass
class Frame:
    """One image with its scan. Times are seconds; None when the drive has none.

    ``scan_fields``: the float32 columns of the scan file. ``sweep``: the azimuth model that
    times the points of scans without a time column (``sweep_span``: the sweep's measured
    start and end, absolute seconds, where the data has them). ``compensation``: set by
    :func:`camlidar.init.motion.compensate`; :meth:`load_scan` then returns the points in the
    LiDAR frame at the image's time, and ``scan_time`` is that time.
    """

    index: int
    image_path: Path
    scan_path: Path
    image_time: float | None = None
    scan_time: float | None = None
    scan_fields: tuple[str, ...] = KITTI_FIELDS
    sweep: SweepModel | None = None
    sweep_span: tuple[float, float] | None = None
    compensation: Compensation | None = None

    def load_image(self) -> np.ndarray:
        return read_image(self.image_path)

    @property
    def point_times_from(self) -> str:
        """Where the points' own times come from: 'time column', 'azimuth model' or 'none' (also
        once compensated: the points are then all at ``scan_time``)."""
        if self.compensation is not None:
            return "none"
        if self.is_cloud_file:
            if time_field(self.scan_fields) is not None:
                return "time column"
        elif _time_column(self.scan_fields) is not None:
            return "time column"
        return "azimuth model" if self.sweep is not None else "none"

    @property
    def is_cloud_file(self) -> bool:
        """A PCD or PLY scan (its own header names its fields) rather than a float32 .bin."""
        return self.scan_path.suffix.lower() in CLOUD_SUFFIXES

    def load_raw(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(N,4) float32 x, y, z, intensity as recorded, and per-point times relative to
        ``scan_time`` in seconds (None: not known)."""
        if self.is_cloud_file:
            pts, times = scan_from_columns(read_cloud(self.scan_path), self.scan_time, self.scan_path)
            if times is None and self.sweep is not None:
                start, end = self.sweep_span if self.sweep_span is not None else (None, None)
                times = self.sweep.point_times(pts[:, :3], start, end, self.scan_time)
            return pts, times
        pts = read_scan(self.scan_path, len(self.scan_fields))
        xyz = pts[:, :3]
        if "intensity" in self.scan_fields:
            inten = pts[:, self.scan_fields.index("intensity")][:, None]
        else:
            inten = np.zeros((len(pts), 1), np.float32)
        col = _time_column(self.scan_fields)
        if col is not None:
            times = pts[:, col].astype(np.float64)
        elif self.sweep is not None:
            start, end = self.sweep_span if self.sweep_span is not None else (None, None)
            times = self.sweep.point_times(xyz, start, end, self.scan_time)
        else:
            times = None
        return np.concatenate([xyz, inten], axis=1), times

    def load_scan(self) -> np.ndarray:
        """(N,4) float32: x, y, z, intensity in the LiDAR frame (at the image's time once
        motion-compensated)."""
        if self.compensation is not None and (hit := _deskewed.get(id(self))) is not None and hit[0]() is self:
            _deskewed.move_to_end(id(self))
            return hit[1].copy()  # a copy: callers may change theirs in place
        pts, times = self.load_raw()
        c = self.compensation
        if c is None or times is None:
            return pts
        xyz = deskew(pts[:, :3], times, c.times, c.poses, c.k, c.t_ref)
        out = np.concatenate([xyz.astype(np.float32), pts[:, 3:]], axis=1)
        # Keyed by the frame object (a compensated frame is never changed, only replaced), held
        # by a weak reference so that an id reused after the frame is gone is not a hit.
        _deskewed[id(self)] = (weakref.ref(self), out.copy())
        while len(_deskewed) > DESKEWED_CACHE_SCANS:
            _deskewed.popitem(last=False)
        return out

    def load_points(self) -> np.ndarray:
        """(N,3) float64 x, y, z in the LiDAR frame: what every geometric step works on."""
        return self.load_scan()[:, :3].astype(np.float64)


def _time_column(fields: tuple[str, ...]) -> int | None:
    for name in TIME_FIELDS:
        if name in fields:
            return fields.index(name)
    return None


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
        return image_size(self.frames[0].image_path)

    def check_image_sizes(self) -> tuple[int, int]:
        """(width, height) shared by every image; one clear error naming the first that differs
        (a half-size frame once reached the surface adjustment as a KeyError)."""
        size = self.image_size()
        for f in self.frames[1:]:
            other = image_size(f.image_path)
            if other != size:
                raise InputError(f.image_path, f"image is {other[0]}x{other[1]} but the drive's first image "
                                               f"({self.frames[0].image_path.name}) is {size[0]}x{size[1]}")
        return size

    def subset(self, indices) -> Drive:
        return Drive(self.name, self.root, [self.frames[i] for i in indices], self.layout)


def list_files(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in suffixes and not p.name.startswith("."))


def read_timestamps(path: Path, n: int) -> list[tuple[float | None, float | None]]:
    """``timestamps.txt``: one line per frame, "image_time [scan_time]"."""
    rows: list[tuple[float | None, float | None]] = []
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:  # random bytes were a traceback
        raise InputError(path, "not a text file") from None
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or line.lstrip().startswith("#"):
            continue
        try:
            vals = [float(p) for p in parts[:2]]
        except ValueError:
            raise InputError(path, f"line {lineno}: expected 'image_time scan_time' in seconds") from None
        if not all(math.isfinite(v) for v in vals):
            # "nan" parses as a float, and reached the odometry's SVD as a LinAlgError
            raise InputError(path, f"line {lineno}: times must be finite numbers")
        rows.append((vals[0], vals[1] if len(vals) > 1 else vals[0]))
    if len(rows) != n:
        raise InputError(path, f"has {len(rows)} timestamps for {n} frames")
    return rows


def open_folder(root: str | os.PathLike, images: str = "images") -> Drive:
    """Read the generic folder format (see the module docstring); ``images``: the camera's
    images folder (several cameras beside one LiDAR: ``images``, ``images_left``, ...)."""
    root, camera = Path(root), images
    images_dir, scans_dir = root / camera, root / "scans"
    for d in (images_dir, scans_dir):
        if not d.is_dir():
            raise InputError(d, "folder not found (the generic format needs images/ and scans/)")
    images = list_files(images_dir, IMAGE_SUFFIXES)
    scans = list_files(scans_dir, (".bin", *CLOUD_SUFFIXES))
    if not images:
        raise InputError(images_dir, "no images found")
    if len(images) != len(scans):
        raise InputError(root, f"{len(images)} images but {len(scans)} scans: counts must match")
    for img, scan in zip(images, scans):
        if img.stem != scan.stem:
            raise InputError(scan, f"does not match image {img.name}: names must pair up")
    times: list[tuple[float | None, float | None]] = [(None, None)] * len(images)
    ts = root / "timestamps.txt"
    if camera != "images" and (root / f"{camera}_timestamps.txt").is_file():
        ts = root / f"{camera}_timestamps.txt"
    if ts.is_file():
        times = read_timestamps(ts, len(images))
    fields, sweep = read_lidar_yaml(root / "lidar.yaml")
    if scans[0].suffix.lower() in CLOUD_SUFFIXES:
        fields = tuple(n.lower() for n in read_cloud(scans[0]).dtype.names or ())
    frames = [
        Frame(i, img, scan, t[0], t[1], fields, sweep) for i, (img, scan, t) in enumerate(zip(images, scans, times))
    ]
    return Drive(root.name if camera == "images" else f"{root.name}/{camera}", root, frames, "folder")


def read_lidar_yaml(path: Path) -> tuple[tuple[str, ...], SweepModel | None]:
    """``lidar.yaml`` (see the module docstring): the scans' fields and the sweep model, or the
    KITTI layout and None when the file is absent."""
    if not path.is_file():
        return KITTI_FIELDS, None
    data = read_yaml_mapping(path, "a lidar.yaml with 'fields' and optionally 'sweep'")
    unknown = set(data) - {"fields", "sweep"}
    if unknown:
        raise InputError(path, f"unknown key(s) {', '.join(sorted(map(str, unknown)))}: expected 'fields' and 'sweep'")
    fields = data.get("fields", list(KITTI_FIELDS))
    if (not isinstance(fields, list) or not all(isinstance(f, str) for f in fields)
            or [f.lower() for f in fields[:3]] != ["x", "y", "z"] or len(set(fields)) != len(fields)):
        raise InputError(path, "'fields' must list distinct column names starting with x, y, z")
    fields = tuple(f.lower() for f in fields)
    sweep = None
    if data.get("sweep") is not None:
        spec = data["sweep"]
        names = {"period_s", "spin", "start_azimuth_deg", "stamp_fraction"}
        if not isinstance(spec, dict) or set(spec) - names:
            raise InputError(path, f"'sweep' must be a mapping of {', '.join(sorted(names))}")
        try:
            sweep = SweepModel(**{k: float(v) if k != "spin" else int(v) for k, v in spec.items()})
        except (TypeError, ValueError):
            raise InputError(path, "'sweep' values must be numbers") from None
        if sweep.period_s <= 0 or sweep.spin not in (-1, 1) or not 0.0 <= sweep.stamp_fraction <= 1.0:
            raise InputError(path, "'sweep' needs period_s > 0, spin -1 or 1 and stamp_fraction in [0, 1]")
    return fields, sweep
