"""Re-image a drive through another lens (paper Eq. 8), as a new generic-folder dataset.

Real drives with distorted images and exact ground truth are rare; KITTI's shared frames are
rectified. Remapping each image from its ground-truth camera to a chosen distorted lens (same
extrinsic, same scans) gives a drive whose true lens is known exactly, so ``calibrate`` can
be evaluated on real content with unknown distortion.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
from rich.progress import Progress

from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.drive import write_scan
from camlidar.data.kitti import load_ground_truth
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import Camera
from camlidar.geometry.remap import remap_maps
from camlidar.outputs import staged_output
from camlidar.params import parse_distortion


def filling_lens(source: Camera, distortion: tuple[float, ...]) -> Camera:
    """The lens with ``distortion`` and the source's principal point whose focal length is the
    smallest that still fills the whole image with source pixels (no black border).

    Barrel distortion with the source's focal length would squeeze the picture and leave
    black corners, which no real raw camera has.
    """
    def fills(factor: float) -> bool:
        cam = Camera(source.fx * factor, source.fy * factor, source.cx, source.cy, tuple(distortion),
                     width=source.width, height=source.height)
        if not cam.is_plausible():
            return False
        w, h = source.width, source.height
        edge = np.concatenate([
            np.stack([np.linspace(0, w - 1, 64), np.zeros(64)], 1),
            np.stack([np.linspace(0, w - 1, 64), np.full(64, h - 1.0)], 1),
            np.stack([np.zeros(32), np.linspace(0, h - 1, 32)], 1),
            np.stack([np.full(32, w - 1.0), np.linspace(0, h - 1, 32)], 1),
        ])
        rays, ok = cam.unproject(edge, return_valid=True)
        uv, ok2 = source.project(rays, in_image=True)
        return bool(ok.all() and ok2.all())

    lo, hi = 0.3, 4.0
    if not fills(hi):
        raise CamlidarError("no focal length makes this lens fill the image; choose a milder distortion")
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if fills(mid) else (mid, hi)
    f = hi * 1.0005
    return Camera(source.fx * f, source.fy * f, source.cx, source.cy, tuple(distortion),
                  width=source.width, height=source.height)


def reimage_drive(
    dataset: str | os.PathLike,
    ground_truth: Calibration,
    lens: Camera,
    out: str | os.PathLike,
    *,
    camera: str = "image_02",
    frames: list[int] | None = None,
    force: bool = False,
    progress: bool = True,
) -> Path:
    """Write ``out`` (images/, scans/, timestamps.txt, ground_truth.yaml with ``lens``; scans whose
    points have times are written with a time column and ``lidar.yaml``)."""
    src = ground_truth.camera
    if src is None or ground_truth.T_cam_lidar is None:
        raise CamlidarError("re-imaging needs a complete ground truth (camera and lidar_to_camera)")
    if (lens.width, lens.height) != (src.width, src.height):
        raise CamlidarError(f"the lens is {lens.width}x{lens.height} but the images are {src.width}x{src.height}")
    problems = lens.plausibility()
    if problems:
        raise CamlidarError("the re-imaging lens is implausible: " + "; ".join(problems))
    drive = open_dataset(dataset, camera=camera)
    idx = list(range(len(drive))) if frames is None else frames
    mx, my, valid = remap_maps(src, lens)
    out = Path(out)
    with staged_output(out, force=force, products=("images", "scans", "ground_truth.yaml", "lidar.yaml",
                                                   "timestamps.txt")) as stage:
        (stage / "images").mkdir()
        (stage / "scans").mkdir()
        times, timed = [], False
        with Progress(transient=True, disable=not progress) as bar:
            task = bar.add_task("re-imaging", total=len(idx))
            for k, i in enumerate(idx):
                f = drive[i]
                img = f.load_image()
                warped = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                warped[~valid] = 0
                cv2.imwrite(str(stage / "images" / f"{k:06d}.png"), cv2.cvtColor(warped, cv2.COLOR_RGB2BGR))
                pts, point_times = f.load_raw()
                if point_times is None:
                    shutil.copyfile(f.scan_path, stage / "scans" / f"{k:06d}.bin")
                else:  # the points' times go along (KITTI raw's come from the sweep's azimuth model)
                    write_scan(stage / "scans" / f"{k:06d}.bin", np.column_stack([pts, point_times]))
                    timed = True
                times.append((f.image_time, f.scan_time))
                bar.advance(task)
        if all(t[0] is not None for t in times):
            t0 = float(times[0][0])
            lines = [f"{a - t0:.6f} {(b if b is not None else a) - t0:.6f}" for a, b in times]
            (stage / "timestamps.txt").write_text("\n".join(lines) + "\n")
        if not timed and (out / "lidar.yaml").is_file():
            (out / "lidar.yaml").unlink()  # an earlier result's (with --force): these scans have no times
        if timed:
            (stage / "lidar.yaml").write_text(
                "# written by camlidar reimage: the source's per-point times\n"
                "fields: [x, y, z, intensity, time]   # time: seconds relative to the scan's timestamp\n")
        gt = Calibration(lens, np.asarray(ground_truth.T_cam_lidar).copy(),
                         {"reimaged": {"source": str(dataset), "frames": idx,
                                       "note": "ground truth for evaluation only"}})
        gt.save(stage / "ground_truth.yaml")
    return out


def reimage_with_distortion(dataset: str | os.PathLike, ground_truth: str, distortion: str, out: str | os.PathLike,
                            camera: str = "image_02", frames: list[int] | None = None, force: bool = False) -> Path:
    """``camlidar reimage``: the drive re-imaged through ``distortion`` ('k1,k2,p1,p2,k3') with the
    focal length that fills the image (:func:`filling_lens`); ``ground_truth`` is a calibration.yaml
    or a KITTI spec (:func:`camlidar.data.kitti.load_ground_truth`)."""
    gt = load_ground_truth(ground_truth)
    lens = filling_lens(gt.camera, parse_distortion(distortion))
    return reimage_drive(dataset, gt, lens, out, camera=camera, frames=frames, force=force)
