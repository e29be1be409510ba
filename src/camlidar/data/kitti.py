"""KITTI readers: raw drives, raw / odometry / object calibration files, ground-truth specs.

KITTI raw calibration (one day, all drives of that day)::

    calib_cam_to_cam.txt   S_xx, K_xx, D_xx (k1 k2 p1 p2 k3), R_xx, T_xx (camera 00 -> camera xx,
                           unrectified), S_rect_xx, R_rect_xx, P_rect_xx (from rectified camera 00)
    calib_velo_to_cam.txt  R, T: Velodyne -> unrectified camera 00

Two ground-truth chains per camera xx:

- raw:        X_xx = [R_xx|T_xx] [R|T] X_velo, pixel = K_xx distort_Dxx(X/Z, Y/Z), size S_xx;
- rectified:  pixel ~ P_rect_xx R_rect_00 [R|T] X_velo, size S_rect_xx, no distortion.

For the rectified chain P_rect_xx = K_rect [I | t_b] is split exactly, t_b = K_rect^-1 P_rect_xx[:, 3],
so that the Calibration reproduces P_rect_xx's pixels to machine precision. (The shortcut
t_b = (P03/fx, P13/fy, P23) ignores the cx*t_z and cy*t_z terms of P: on 2011-09-26 it moves camera
02 by 2.4 mm, and the two chains then agree to 2.8 mm instead of 0.4 mm.)

Rotations read from the text files (7 significant digits) are re-orthonormalised.
"""

from __future__ import annotations

import calendar
import os
import re
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np

from camlidar.data.calibration import Calibration
from camlidar.data.drive import Drive, Frame, list_files
from camlidar.errors import InputError
from camlidar.geometry.camera import Camera
from camlidar.geometry.sweep import SWEEPS
from camlidar.geometry.transforms import make_pose, orthonormalize

CAM_TO_CAM = "calib_cam_to_cam.txt"
VELO_TO_CAM = "calib_velo_to_cam.txt"
CAMERA_NAMES = ("image_00", "image_01", "image_02", "image_03")


# ---------------------------------------------------------------------------- text files
def read_calib_file(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``KEY: v1 v2 …`` lines as float64 arrays; non-numeric entries (calib_time) are skipped."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "calibration file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(path, "not a text file") from None
    out: dict[str, np.ndarray] = {}
    for line in text.splitlines():
        if ":" not in line:
            continue
        key, _, value = line.partition(":")
        try:
            out[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            continue  # e.g. "calib_time: 09-Jan-2012 13:57:47"
    if not out:
        raise InputError(path, "no 'KEY: numbers' lines found (not a KITTI calibration file)")
    return out


def _get(path: Path, data: dict[str, np.ndarray], key: str, size: int) -> np.ndarray:
    if key not in data:
        raise InputError(path, f"missing field '{key}'")
    v = data[key]
    if v.size != size:
        raise InputError(path, f"field '{key}' must have {size} numbers, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise InputError(path, f"field '{key}' must be finite")
    return v


def _rotation(path: Path, data: dict[str, np.ndarray], key: str) -> np.ndarray:
    r = _get(path, data, key, 9).reshape(3, 3)
    if abs(np.linalg.det(r) - 1.0) > 1e-3 or np.abs(r @ r.T - np.eye(3)).max() > 1e-3:
        raise InputError(path, f"field '{key}' is not a rotation matrix")
    return orthonormalize(r)


def _pose_3x4(path: Path, data: dict[str, np.ndarray], key: str) -> np.ndarray:
    m = _get(path, data, key, 12).reshape(3, 4)
    r = m[:, :3]
    if abs(np.linalg.det(r) - 1.0) > 1e-3 or np.abs(r @ r.T - np.eye(3)).max() > 1e-3:
        raise InputError(path, f"field '{key}' is not a rigid transform [R|t]")
    return make_pose(orthonormalize(r), m[:, 3])


def camera_index(camera: str | int) -> int:
    """'image_02', '02', '2', 'P2', 'cam2' or 2 -> 2."""
    m = re.fullmatch(r"(?:image_?|cam|p)?0?([0-3])", str(camera).strip().lower())
    if m is None:
        raise ValueError(f"not a KITTI camera name: {camera!r} (expected image_00 … image_03)")
    return int(m.group(1))


def split_projection(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P (3,4) = K [I | t] -> (K, t), exactly (t = K^-1 P[:, 3])."""
    k = p[:, :3]
    return k, np.linalg.solve(k, p[:, 3])


def _camera_from_projection(path: Path, p: np.ndarray, key: str, width: int, height: int) -> Camera:
    k = p[:, :3]
    if abs(k[0, 1]) > 1e-9 or abs(k[1, 0]) > 1e-9 or np.abs(k[2] - [0, 0, 1]).max() > 1e-9:
        raise InputError(path, f"field '{key}' is not of the form K [I | t] with a skew-free K")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise InputError(path, f"field '{key}' has non-positive focal lengths")
    return Camera(k[0, 0], k[1, 1], k[0, 2], k[1, 2], width=width, height=height)


# ---------------------------------------------------------------------------- raw calibration
def find_calib_dir(path: str | os.PathLike) -> Path:
    """The folder holding calib_cam_to_cam.txt: the day folder, its calibration/, or a drive's parent."""
    path = Path(path)
    for cand in (path, path / "calibration", path.parent, path.parent / "calibration"):
        if (cand / CAM_TO_CAM).is_file():
            return cand
    raise InputError(path, f"no {CAM_TO_CAM} here, in calibration/ or in the parent folder")


def read_velo_to_cam(path: str | os.PathLike) -> np.ndarray:
    """calib_velo_to_cam.txt -> 4x4 Velodyne -> unrectified camera 00."""
    path = Path(path)
    data = read_calib_file(path)
    return make_pose(_rotation(path, data, "R"), _get(path, data, "T", 3))


def read_cam_to_cam(path: str | os.PathLike) -> dict[int, dict[str, np.ndarray]]:
    """calib_cam_to_cam.txt -> {camera index: {S, K, D, R, T, S_rect, R_rect, P_rect}}.

    Cameras with no K_xx entry are left out; camera 00 must have R_rect_00 (every rectified
    camera uses it).
    """
    path = Path(path)
    data = read_calib_file(path)
    cams: dict[int, dict[str, np.ndarray]] = {}
    for i in range(4):
        s = f"{i:02d}"
        if f"K_{s}" not in data and f"P_rect_{s}" not in data:
            continue
        entry: dict[str, np.ndarray] = {}
        if f"K_{s}" in data:
            entry["S"] = _get(path, data, f"S_{s}", 2)
            entry["K"] = _get(path, data, f"K_{s}", 9).reshape(3, 3)
            entry["D"] = _get(path, data, f"D_{s}", 5)
            entry["R"] = _rotation(path, data, f"R_{s}")
            entry["T"] = _get(path, data, f"T_{s}", 3)
        if f"P_rect_{s}" in data:
            entry["S_rect"] = _get(path, data, f"S_rect_{s}", 2)
            entry["R_rect"] = _rotation(path, data, f"R_rect_{s}")
            entry["P_rect"] = _get(path, data, f"P_rect_{s}", 12).reshape(3, 4)
        cams[i] = entry
    if not cams:
        raise InputError(path, "no camera entries (K_xx or P_rect_xx) found")
    return cams


def _size(path: Path, s: np.ndarray, key: str) -> tuple[int, int]:
    w, h = float(s[0]), float(s[1])
    if w <= 0 or h <= 0 or w != int(w) or h != int(h):
        raise InputError(path, f"field '{key}' must be two positive integers, got {s.tolist()}")
    return int(w), int(h)


def kitti_raw_calibration(
    calib_dir: str | os.PathLike, camera: str | int = "image_02", rectified: bool = True
) -> Calibration:
    """Ground-truth :class:`Calibration` of KITTI raw camera 00–03 (see the module docstring)."""
    calib_dir = find_calib_dir(calib_dir)
    c2c_path = calib_dir / CAM_TO_CAM
    v2c_path = calib_dir / VELO_TO_CAM
    idx = camera_index(camera)
    cams = read_cam_to_cam(c2c_path)
    t_cam0_velo = read_velo_to_cam(v2c_path)
    if idx not in cams:
        raise InputError(c2c_path, f"has no camera {idx:02d} (cameras present: {sorted(cams)})")
    c = cams[idx]
    name = f"image_{idx:02d}"
    extras = {"source": {"format": "kitti_raw", "dir": str(calib_dir), "camera": name, "rectified": rectified}}
    if rectified:
        if "P_rect" not in c:
            raise InputError(c2c_path, f"missing field 'P_rect_{idx:02d}'")
        if 0 not in cams or "R_rect" not in cams[0]:
            raise InputError(c2c_path, "missing field 'R_rect_00'")
        w, h = _size(c2c_path, c["S_rect"], f"S_rect_{idx:02d}")
        cam = _camera_from_projection(c2c_path, c["P_rect"], f"P_rect_{idx:02d}", w, h)
        _, t_b = split_projection(c["P_rect"])
        t = make_pose(np.eye(3), t_b) @ make_pose(cams[0]["R_rect"], np.zeros(3)) @ t_cam0_velo
    else:
        if "K" not in c:
            raise InputError(c2c_path, f"missing field 'K_{idx:02d}'")
        w, h = _size(c2c_path, c["S"], f"S_{idx:02d}")
        k = c["K"]
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise InputError(c2c_path, f"field 'K_{idx:02d}' has non-positive focal lengths")
        cam = Camera(k[0, 0], k[1, 1], k[0, 2], k[1, 2], tuple(c["D"]), width=w, height=h)
        t = make_pose(c["R"], c["T"]) @ t_cam0_velo
    return Calibration(cam, t, extras)


# ---------------------------------------------------------------------------- odometry / object
def _sibling_image_size(path: Path, folders: tuple[str, ...], stem: str) -> tuple[int, int]:
    """Size of the image that goes with a calibration file, (0, 0) when none is found."""
    for folder in folders:
        d = path.parent / folder if path.parent.name != "calib" else path.parent.parent / folder
        for suffix in (".png", ".jpg"):
            img = d / f"{stem}{suffix}"
            if img.is_file():
                im = cv2.imread(str(img), cv2.IMREAD_UNCHANGED)
                if im is not None:
                    return int(im.shape[1]), int(im.shape[0])
    return 0, 0


def read_odometry_calib(
    path: str | os.PathLike, camera: str | int = 2, image_size: tuple[int, int] | None = None
) -> Calibration:
    """KITTI odometry ``calib.txt`` (P0…P3, Tr: Velodyne -> rectified camera 0).

    X_camxx = [I | t_b(Pxx)] Tr X_velo. Without ``image_size`` the size is read from the
    sequence's first image (image_0X/000000.png) when present, else left 0.
    """
    path = Path(path)
    data = read_calib_file(path)
    idx = camera_index(camera)
    p = _get(path, data, f"P{idx}", 12).reshape(3, 4)
    tr = _pose_3x4(path, data, "Tr")
    w, h = image_size or _sibling_image_size(path, (f"image_{idx}", f"image_{idx:02d}"), "000000")
    cam = _camera_from_projection(path, p, f"P{idx}", w, h)
    _, t_b = split_projection(p)
    extras = {"source": {"format": "kitti_odometry", "file": str(path), "camera": f"P{idx}"}}
    return Calibration(cam, make_pose(np.eye(3), t_b) @ tr, extras)


def read_object_calib(path: str | os.PathLike, image_size: tuple[int, int] | None = None) -> Calibration:
    """KITTI object-detection calib (P2, R0_rect, Tr_velo_to_cam): X = P2 R0_rect Tr_velo_to_cam X_velo.

    Without ``image_size`` the size comes from ``../image_2/<same name>.png`` when present, else 0.
    """
    path = Path(path)
    data = read_calib_file(path)
    p = _get(path, data, "P2", 12).reshape(3, 4)
    r0 = _rotation(path, data, "R0_rect")
    tr = _pose_3x4(path, data, "Tr_velo_to_cam")
    w, h = image_size or _sibling_image_size(path, ("image_2",), path.stem)
    cam = _camera_from_projection(path, p, "P2", w, h)
    _, t_b = split_projection(p)
    t = make_pose(np.eye(3), t_b) @ make_pose(r0, np.zeros(3)) @ tr
    extras = {"source": {"format": "kitti_object", "file": str(path), "camera": "P2"}}
    return Calibration(cam, t, extras)


# ---------------------------------------------------------------------------- drives
_KITTI_TIME = re.compile(r"(\d{4})-(\d{2})-(\d{2})[ T](\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?")


def parse_kitti_time(text: str) -> float:
    """'2011-09-26 13:02:25.964389546' -> POSIX seconds (UTC-naive), float64 (~0.2 µs resolution)."""
    m = _KITTI_TIME.fullmatch(text.strip())
    if m is None:
        raise ValueError(f"not a KITTI timestamp: {text!r}")
    y, mo, d, hh, mm, ss = (int(g) for g in m.groups()[:6])
    frac = m.group(7) or "0"
    whole = calendar.timegm(datetime(y, mo, d, hh, mm, ss).timetuple())
    return float(whole) + int(frac) / 10 ** len(frac)


def read_kitti_timestamps(path: Path) -> list[float]:
    times: list[float] = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            times.append(parse_kitti_time(line))
        except ValueError:
            raise InputError(path, f"line {lineno}: expected a time like '2011-09-26 13:02:25.964389546'") from None
    return times


def open_kitti_raw(drive_dir: str | os.PathLike, camera: str = "image_02") -> Drive:
    """A KITTI raw drive ``DAY/DAY_drive_NNNN_sync``: image_0X/data/*.png + velodyne_points/data/*.bin.

    Frames pair images and scans by file name; times come from each folder's timestamps.txt
    (None when absent). The raw Velodyne scans are not motion-compensated and carry no
    per-point time: the HDL-64's sweep model times the points from their azimuth, between the
    sweep's start and end (``velodyne_points/timestamps_start.txt``/``_end.txt``) where given
    (KITTI raw's readme: "untwist the points linearly with respect to the velodyne scanner
    location at the beginning and end of the scan").

    KITTI's cameras are triggered by the Velodyne when it faces forward (Geiger et al., IJRR
    2013), so each image's exposure is taken at its scan's timestamp (the "camera-facing"
    time of ``velodyne_points/timestamps.txt``), not at the image's own timestamp, which on
    drive 0009 comes 10.5 ms later (11.5 cm of travel at 11 m/s). Measured at the day's
    ground truth over drive 0009's 51 frames (``benchmarks/bench_sweep_kitti.py``), the edge
    agreement of compensated scans is 0.3684 at the trigger time and 0.3519 at the image
    timestamps (0.3562 for the scans as recorded); the edge score's yaw optimum is -0.1° off
    the ground truth at the trigger time and +0.1° at the image timestamps. The image
    timestamps are used where the scans have none.
    """
    root = Path(drive_dir)
    if not root.is_dir():
        raise InputError(root, "KITTI drive folder not found")
    present = sorted(p.name for p in root.iterdir() if re.fullmatch(r"image_\d\d", p.name) and (p / "data").is_dir())
    try:
        name = f"image_{camera_index(camera):02d}"
    except ValueError:
        name = str(camera)
    if name not in present:
        raise InputError(root, f"no camera '{camera}'; cameras present: {', '.join(present) or 'none'}")
    img_dir, velo_dir = root / name / "data", root / "velodyne_points" / "data"
    if not velo_dir.is_dir():
        raise InputError(velo_dir, "folder not found (a KITTI raw drive needs velodyne_points/data)")
    images = {p.stem: p for p in list_files(img_dir, (".png", ".jpg"))}
    scans = {p.stem: p for p in list_files(velo_dir, (".bin",))}
    stems = sorted(set(images) & set(scans))
    if not stems:
        raise InputError(root, f"no image/scan pairs with matching names in {name}/data and velodyne_points/data")
    all_img = sorted(images)
    all_scan = sorted(scans)
    times_img = _times_for(root / name / "timestamps.txt", all_img)
    times_scan = _times_for(root / "velodyne_points" / "timestamps.txt", all_scan)
    starts = _times_for(root / "velodyne_points" / "timestamps_start.txt", all_scan)
    ends = _times_for(root / "velodyne_points" / "timestamps_end.txt", all_scan)
    if not times_scan and not times_img and all(s.isdigit() for s in stems):
        # No timestamps: KITTI raw runs at 10 Hz and its file names are frame indices, so the
        # nominal times keep the gaps of an excerpt (kitti_raw_0928: frames 1, 6, 19, ...).
        times_scan = {s: 0.1 * int(s) for s in stems}
    frames = [
        Frame(i, images[s], scans[s], times_scan.get(s, times_img.get(s)), times_scan.get(s), sweep=SWEEPS["hdl64"],
              sweep_span=(starts[s], ends[s]) if s in starts and s in ends else None)
        for i, s in enumerate(stems)
    ]
    return Drive(root.name, root, frames, "kitti_raw")


def _times_for(path: Path, stems: list[str]) -> dict[str, float]:
    """KITTI timestamps.txt has one line per frame index; file names are the zero-padded index."""
    if not path.is_file():
        return {}
    times = read_kitti_timestamps(path)
    out: dict[str, float] = {}
    for s in stems:
        if not s.isdigit():
            return {}
        i = int(s)
        if i >= len(times):
            raise InputError(path, f"has {len(times)} timestamps but there is a frame {s}")
        out[s] = times[i]
    return out


# ---------------------------------------------------------------------------- ground-truth specs
def load_ground_truth(spec: str | os.PathLike) -> Calibration:
    """A ground-truth calibration from a spec.

    - ``kitti:DAY_DIR[:image_02][:raw]``: KITTI raw calibration of that day (the day folder,
      a drive inside it, or a folder with calibration/); rectified unless ``:raw`` is given;
    - ``kitti-odometry:calib.txt[:2]``, ``kitti-object:calib/000000.txt``;
    - anything else: a calibration.yaml path.
    """
    text = str(spec)
    if text.startswith("kitti:"):
        parts = text[len("kitti:"):].split(":")
        rectified = True
        cam = "image_02"
        if len(parts) > 1 and parts[-1].lower() in ("raw", "rect", "rectified"):
            rectified = parts.pop().lower() != "raw"
        if len(parts) > 1 and re.fullmatch(r"(?i)image_?\d+|\d{1,2}", parts[-1]):
            cam = parts.pop()
        path = ":".join(parts)
        if not path:
            raise InputError(text, "expected 'kitti:DAY_DIR[:image_0X][:raw]'")
        try:
            return kitti_raw_calibration(path, cam, rectified=rectified)
        except ValueError as exc:
            raise InputError(text, str(exc)) from None
    if text.startswith("kitti-odometry:"):
        parts = text[len("kitti-odometry:"):].split(":")
        cam = parts.pop() if len(parts) > 1 else "2"
        try:
            return read_odometry_calib(":".join(parts), cam)
        except ValueError as exc:
            raise InputError(text, str(exc)) from None
    if text.startswith("kitti-object:"):
        return read_object_calib(text[len("kitti-object:"):])
    return Calibration.load(text)
