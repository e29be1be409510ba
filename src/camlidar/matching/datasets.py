"""Sources of frames with a ground-truth calibration, cached in memory for training.

A source is a mapping (from the training YAML)::

    {type: folder,   path: DRIVE}                         # images/ + scans/ + ground_truth.yaml
    {type: kitti_raw, path: DAY/DAY_drive_NNNN_sync, camera: image_02}   # calib from the day folder
    {type: kitti_odometry, path: dataset/sequences/05, camera: 2}       # image_2/, velodyne/, calib.txt
    optional on each: frames: "0:40" | [0, 3, 7],  every: N,  ground_truth: SPEC (any
    camlidar.data.kitti.load_ground_truth spec or a calibration.yaml), weight: sampling weight per frame

Frames are held as (image, points in the *true camera frame*, true lens): the scan is cut
to a generous frustum around the image, which makes a 120k-point Velodyne scan ~25k
points and sample generation cheap. Memory: ~2 MB per KITTI frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from camlidar.data.calibration import Calibration
from camlidar.data.drive import Drive, Frame, list_files, open_folder, read_image
from camlidar.data.kitti import load_ground_truth, open_kitti_raw
from camlidar.errors import CamlidarError, InputError
from camlidar.frames import SYNTAX as FRAME_SYNTAX
from camlidar.frames import parse_frame_spec
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import transform_points
from camlidar.init.motion import compensated


@dataclass
class CachedFrame:
    name: str
    image: np.ndarray  # (H,W,3) uint8 RGB
    points_cam: np.ndarray  # (N,3) float32, true camera frame
    camera: Camera  # true lens


def source_frames(src: dict, n_available: int) -> list[int]:
    """The frames a source selects: ``frames`` in :mod:`camlidar.frames`' syntax ('a:b[:step]', b
    excluded, or 'i,j,k'), a list of ints or one int (all frames when absent), those inside the
    drive, then every ``every``-th."""
    spec = src.get("frames")
    if isinstance(spec, int) and not isinstance(spec, bool):
        spec = [spec]
    try:
        idx = parse_frame_spec(spec)
    except CamlidarError:
        hint = " (the old inclusive 'a-b' is now 'a:b+1')" if isinstance(spec, str) and "-" in spec else ""
        raise InputError(src.get("path", "training source"),
                         f"frames '{spec}': expected {FRAME_SYNTAX}{hint}") from None
    idx = list(range(n_available)) if idx is None else idx
    return [i for i in idx if 0 <= i < n_available][:: int(src.get("every", 1))]


def frustum_filter(points_cam: np.ndarray, camera: Camera, margin: float = 0.45, min_depth: float = 0.5) -> np.ndarray:
    """Points in front of the camera within the image's field of view widened by ``margin`` (normalised)."""
    c = camera.corner_pixels()
    xy = np.stack([(c[:, 0] - camera.cx) / camera.fx, (c[:, 1] - camera.cy) / camera.fy], 1)
    xmin, xmax = xy[:, 0].min() - margin, xy[:, 0].max() + margin
    ymin, ymax = xy[:, 1].min() - margin, xy[:, 1].max() + margin
    z = points_cam[:, 2]
    zs = np.maximum(z, 1e-6)
    x = points_cam[:, 0] / zs
    y = points_cam[:, 1] / zs
    return (z > min_depth) & (x > xmin) & (x < xmax) & (y > ymin) & (y < ymax)


def cache_frame(name: str, image: np.ndarray, scan: np.ndarray, calib: Calibration) -> CachedFrame:
    cam = calib.camera
    if cam.width != image.shape[1] or cam.height != image.shape[0]:
        raise CamlidarError(
            f"{name}: image is {image.shape[1]}x{image.shape[0]} but the ground truth says {cam.width}x{cam.height}"
        )
    pts = transform_points(calib.T_cam_lidar, scan[:, :3].astype(np.float64))
    keep = frustum_filter(pts, cam)
    return CachedFrame(name, image, pts[keep].astype(np.float32), cam)


def _drive_and_calib(src: dict) -> tuple[Drive, Calibration]:
    kind = src.get("type", "folder")
    path = Path(src["path"])
    gt = src.get("ground_truth")
    if kind == "folder":
        drive = open_folder(path)
        gt_path = Path(gt) if gt else path / "ground_truth.yaml"
        if not str(gt_path).startswith("kitti") and not gt_path.is_file():
            raise InputError(gt_path, "ground truth not found (a training folder needs ground_truth.yaml)")
    elif kind == "kitti_raw":
        cam = src.get("camera", "image_02")
        drive = open_kitti_raw(path, camera=cam)
        gt_path = gt or f"kitti:{path}:{cam}"
    elif kind == "kitti_odometry":
        drive, gt_path = _open_odometry(path, src.get("camera", 2))
        gt_path = gt or gt_path
    else:
        raise CamlidarError(f"unknown training source type '{kind}' (folder, kitti_raw, kitti_odometry)")
    return drive, load_ground_truth(str(gt_path))


def _open_odometry(seq: Path, camera) -> tuple[Drive, str]:
    """KITTI odometry sequence folder: image_N/*.png, velodyne/*.bin, calib.txt."""
    cam = int(str(camera).replace("image_", ""))
    img_dir, velo_dir = seq / f"image_{cam}", seq / "velodyne"
    for d in (img_dir, velo_dir):
        if not d.is_dir():
            raise InputError(d, "folder not found (a KITTI odometry sequence needs image_N/ and velodyne/)")
    images = {p.stem: p for p in list_files(img_dir, (".png", ".jpg"))}
    scans = {p.stem: p for p in list_files(velo_dir, (".bin",))}
    stems = sorted(set(images) & set(scans))
    if not stems:
        raise InputError(seq, "no image/scan pairs with matching names")
    frames = [Frame(i, images[s], scans[s]) for i, s in enumerate(stems)]
    return Drive(seq.name, seq, frames, "kitti_odometry"), f"kitti-odometry:{seq / 'calib.txt'}:{cam}"


def load_source(src: dict, progress=None) -> list[CachedFrame]:
    """Read and cache the frames of one source."""
    drive, calib = _drive_and_calib(src)
    if calib.camera is None or calib.T_cam_lidar is None:
        raise CamlidarError(f"{src['path']}: the ground truth needs both a camera and lidar_to_camera")
    drive = compensated(drive)  # rolling sweeps at the image's time, as calibrate sees them
    out = []
    for i in source_frames(src, len(drive)):
        f = drive[i]
        image = read_image(f.image_path)
        scan = f.load_scan()
        out.append(cache_frame(f"{drive.name}/{f.image_path.stem}", image, scan, calib))
        if progress is not None:
            progress()
    return out


def load_sources(sources: list[dict]) -> tuple[list[CachedFrame], np.ndarray]:
    """All frames of all sources and their sampling probabilities (a source's ``weight`` applies per frame)."""
    frames: list[CachedFrame] = []
    weights: list[float] = []
    for src in sources:
        fr = load_source(src)
        if not fr:
            raise CamlidarError(f"{src.get('path')}: no frames selected")
        frames.extend(fr)
        weights.extend([float(src.get("weight", 1.0))] * len(fr))
    w = np.asarray(weights)
    return frames, w / w.sum()
