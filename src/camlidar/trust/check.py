"""``camlidar check``: is an existing calibration still right for this drive?

The use case is "did the camera move since last month's calibration?": a user's calibration
(or another tool's) is probed on a new drive's frames (:mod:`camlidar.trust.edge_probe`),
with no estimation of its own besides the LiDAR odometry that brings the scans to the image
times. The result is ``DIR/check.yaml`` (the same ``verdict`` block as ``calibrate`` writes,
``estimated_error`` and the per-direction offsets) and ``DIR/check.jpg``: frames with the
LiDAR contours drawn where the calibration puts them (red) and where the image edges want
them (green).

A calibration that says what its own run could not determine (``calibrate`` writes a
``not_determined`` block) keeps what the edges cannot split either, the principal point apart
from the rotation: its verdict is then at best `uncertain`, as calibrate's was (see
:func:`camlidar.trust.assess.assess`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from rich.console import Console
from rich.progress import Progress

from camlidar import params
from camlidar.alignment import lidar_edge_points, seen_by_camera
from camlidar.data.calibration import Calibration, atomic_write_bytes, atomic_write_text
from camlidar.data.dataset import open_dataset
from camlidar.errors import CamlidarError, Concern
from camlidar.frames import check_frames, parse_frame_spec, spread_frames
from camlidar.geometry.transforms import transform_points
from camlidar.init.motion import compensate
from camlidar.outputs import check_output_dir, staged_output
from camlidar.report.images import encode_jpeg
from camlidar.trust.assess import Assessment, assess, plain_estimate
from camlidar.trust.edge_probe import DIRECTIONS

PRODUCTS = ("check.yaml", "check.jpg")
N_FRAMES = 20  # frames probed by default: ~10 s of probing on one core
OVERLAY_FRAMES = 3


@dataclass
class CheckOutcome:
    assessment: Assessment
    out_dir: Path | None
    frames: list[int]
    seconds: dict[str, float]
    warnings: list[str]


def offsets_in_units(assessment: Assessment) -> dict[str, float]:
    """The probe's offsets in report units: rotation deg, translation m, focal length %."""
    o = assessment.probe.offset
    out = {f"{k}_deg": math.degrees(o[k]) for k in ("rx", "ry", "rz")}
    out.update({f"{k}_m": o[k] for k in ("tx", "ty", "tz")})
    out["focal_percent"] = 100.0 * o["f"]
    return {k: float(v) for k, v in out.items()}


def check_document(assessment: Assessment, calibration: str, dataset: str, frames: list[int],
                   seconds: dict[str, float], warnings: list[str]) -> dict:
    p = assessment.probe
    return {
        "calibration": calibration,
        "dataset": dataset,
        "verdict": assessment.verdict.to_dict(),
        "estimated_error": plain_estimate(assessment.estimated_error),
        # The distortion has no sigma anywhere (the edges do not resolve it): not this check's to say.
        "not_determined": {k: v for k, v in assessment.not_determined.items() if k not in params.DISTORTION},
        "offset_to_edge_optimum": offsets_in_units(assessment),
        "seen": {k: bool(p.seen[k]) for k in DIRECTIONS},
        "edge_score": {"given": p.score_given, "edge_optimum": p.score_best,
                       "paired_t": None if not math.isfinite(p.gain_t) else p.gain_t},
        "frames": frames,
        "seconds": {k: round(v, 2) for k, v in seconds.items()},
        "warnings": warnings,
    }


def contour_overlay(image: np.ndarray, scan: np.ndarray, given: Calibration, best: Calibration) -> np.ndarray:
    """The image darkened, with the scan's depth contours as ``given`` (red) and ``best`` (green) project them."""
    out = (np.asarray(image, dtype=np.float32) * 0.6).astype(np.uint8)
    if out.ndim == 2:
        out = np.repeat(out[:, :, None], 3, axis=2)
    out = np.ascontiguousarray(out[:, :, :3])
    xyz = np.asarray(scan, dtype=np.float64)[:, :3]
    pts = lidar_edge_points(xyz, vertical=True)
    # The contours the probe scores: those the camera sees at the given calibration.
    pts = pts[seen_by_camera(transform_points(given.T_cam_lidar, pts), transform_points(given.T_cam_lidar, xyz),
                             given.camera)]
    for calib, colour in ((best, (60, 255, 60)), (given, (255, 60, 60))):
        uv, ok = calib.camera.project(transform_points(calib.T_cam_lidar, pts), in_image=True)
        for u, v in np.round(uv[ok]).astype(int):
            cv2.circle(out, (int(u), int(v)), 1, colour, -1)
    return out


def declared_not_determined(calib: Calibration) -> dict[str, str]:
    """The calibration file's own ``not_determined`` block (calibrate writes one), as text per component."""
    block = calib.extras.get("not_determined")
    return {str(k): str(v) for k, v in block.items()} if isinstance(block, dict) else {}


def check(dataset: str | Path, calibration: str | Path, out: str | Path | None = None, *,
          camera: str | None = None, frames: str | None = None, n_frames: int = N_FRAMES,
          motion_compensation: bool = True, force: bool = False, progress: bool = True,
          image_topic: str | None = None, lidar_topic: str | None = None) -> CheckOutcome:
    """The verdict on ``calibration`` for ``dataset`` (see the module's text)."""
    t_start = time.perf_counter()
    seconds: dict[str, float] = {}
    calib = Calibration.load(calibration).require_complete(str(calibration))
    out_dir = Path(out) if out is not None else None
    if out_dir is not None and not force:
        check_output_dir(out_dir, PRODUCTS, force)  # before any work
    drive = open_dataset(dataset, camera=camera or "image_02", image_topic=image_topic, lidar_topic=lidar_topic)
    width, height = drive.check_image_sizes()
    if (calib.camera.width, calib.camera.height) != (width, height):
        raise CamlidarError(f"{calibration}: its camera is {calib.camera.width}x{calib.camera.height} but the images "
                            f"of {drive.root} are {width}x{height}")
    spec = parse_frame_spec(frames)
    chosen = check_frames(spec, len(drive)) if spec is not None else spread_frames(len(drive), n_frames)
    console = Console(stderr=True, quiet=not progress)
    warnings: list[str] = []
    src = drive
    if motion_compensation and drive[0].point_times_from != "none":
        # The scans at the image times, as calibrate sees them (scans without point times as they are).
        t0 = time.perf_counter()
        with Progress(console=console, transient=True) as bar:
            task = bar.add_task("LiDAR odometry", total=2 * len(drive))
            motion = compensate(drive, on_frame=lambda _: bar.advance(task))
        warnings += motion.warnings
        src = motion.drive
        seconds["motion_compensation"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    images = [src[i].load_image() for i in chosen]
    scans = [src[i].load_points() for i in chosen]
    seconds["load_frames"] = time.perf_counter() - t0
    problems = calib.camera.plausibility()
    concerns = [Concern("the calibration's lens is implausible: " + "; ".join(problems))] if problems else []
    t0 = time.perf_counter()
    with console.status("probing the edge agreement"):
        result = assess(images, scans, calib, frames=chosen, concerns=concerns, frames_are="of this drive",
                        declared_not_determined=declared_not_determined(calib))
    seconds["probe"] = time.perf_counter() - t0
    seconds["total"] = time.perf_counter() - t_start
    if out_dir is not None:
        doc = check_document(result, str(calibration), str(drive.root), chosen, seconds, warnings)
        picks = spread_frames(len(chosen), min(OVERLAY_FRAMES, len(chosen)))
        panels = [contour_overlay(images[i], scans[i], calib, result.probe.best or calib) for i in picks]
        with staged_output(out_dir, force=True, products=PRODUCTS) as stage:
            atomic_write_text(stage / "check.yaml", yaml.safe_dump(doc, sort_keys=False))
            atomic_write_bytes(stage / "check.jpg", encode_jpeg(np.concatenate(panels, axis=0)))
    return CheckOutcome(result, out_dir, chosen, seconds, warnings)
