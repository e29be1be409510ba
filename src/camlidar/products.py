"""What ``calibrate`` writes: the calibration in every format users load, its log and its report."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.data.formats import (
    IMU_TO_VELO,
    imu_to_velo_placeholder,
    to_kitti_text,
    to_opencv_yaml,
    to_ros2_launch,
    to_ros_camera_info,
    to_urdf_joint,
)
from camlidar.errors import POORLY_DETERMINED
from camlidar.frames import spread_frames
from camlidar.outputs import write_json
from camlidar.refinement import RefineResult
from camlidar.report import ReportData, ReportFrame, ReportWarning, write_report
from camlidar.report.model import fields_from_joint_result, normalize_warnings

PRODUCTS = (
    "calibration.yaml",
    "calibration_opencv.yaml",
    "camera_info.yaml",
    "static_transform.launch.py",
    "lidar_joint.urdf",
    "kitti",
    "log.json",
    "report.html",
)

REPORT_FRAMES = 4  # overlays in the report, spread over the refinement frames


def write_products(folder: Path, final: Calibration, log: dict[str, Any], camera: str, *, report: bool,
                   initial: Calibration, refined: RefineResult, images: Sequence[np.ndarray],
                   scans: Sequence[np.ndarray], frames: Sequence[int], dataset: str, warnings: Sequence[str],
                   ground_truth: Calibration | None = None, assessment=None) -> None:
    """Every product into ``folder`` (a staging folder: the caller moves it into place)."""
    final.save(folder / "calibration.yaml")
    atomic_write_text(folder / "calibration_opencv.yaml", to_opencv_yaml(final))
    atomic_write_text(folder / "camera_info.yaml", to_ros_camera_info(final))
    cam_txt, velo_txt = to_kitti_text(final, camera=camera if camera.startswith("image_0") else "image_02")
    atomic_write_text(folder / "kitti" / "calib_cam_to_cam.txt", cam_txt)
    atomic_write_text(folder / "kitti" / "calib_velo_to_cam.txt", velo_txt)
    atomic_write_text(folder / "kitti" / IMU_TO_VELO, imu_to_velo_placeholder())
    atomic_write_text(folder / "static_transform.launch.py", to_ros2_launch(final))
    atomic_write_text(folder / "lidar_joint.urdf", to_urdf_joint(final))
    write_json(folder / "log.json", log)
    if report:
        write_report(folder / "report.html", report_data(dataset, initial, final, refined, images, scans, frames,
                                                         warnings, log, ground_truth, assessment))


def report_warnings(warnings: Sequence[str], solve_warnings: Sequence[ReportWarning],
                    held_out_sigma: bool) -> list[ReportWarning]:
    """The run's warnings, then the final solve's (the report shows a text given twice once).

    With ``held_out_sigma`` the report's cards show the uncertainty measured on the held-out
    frames, and its own "poorly determined" check judges those; the solve's "poorly determined"
    judged its formal sigma, so it no longer stands for that check (KITTI 0009's page showed the
    solve's k2, k3, twice, and left out the report's own: fx ±2.9 px, rx and ry ±1.6°, ty ±7.1 cm,
    tz ±5.2 cm)."""
    merged = normalize_warnings([*warnings, *solve_warnings])
    if held_out_sigma:
        merged = [replace(w, code="") if w.code == POORLY_DETERMINED else w for w in merged]
    return merged


def report_data(dataset: str, initial: Calibration, final: Calibration, refined: RefineResult,
                images: Sequence[np.ndarray], scans: Sequence[np.ndarray], frames: Sequence[int],
                warnings: Sequence[str], log: dict[str, Any], ground_truth: Calibration | None,
                assessment=None) -> ReportData:
    """The report's inputs: the statistics of the calibration written (the last accepted solve's;
    with every step refused, the last correspondences at the calibration kept), a few overlays,
    the run's metadata."""
    fields = fields_from_joint_result(refined.joint)
    fields["warnings"] = report_warnings(warnings, fields["warnings"], held_out_sigma=assessment is not None)
    verdict = None
    if assessment is not None:
        # The cards show the uncertainty from the held-out frames, not the solve's formal one.
        fields["std"] = {k: (float("nan") if v is None else v) for k, v in assessment.uncertainty.items()}
        fields["covariance"] = None
        verdict = {**assessment.verdict.to_dict(), "estimated_error": assessment.estimated_error,
                   "not_determined": assessment.not_determined, "frames": assessment.frames}
    picks = spread_frames(len(images), min(REPORT_FRAMES, len(images)))
    shown = [ReportFrame(f"frame {frames[i]}", images[i], scans[i]) for i in picks]
    before, after = refined.edge_alignment
    return ReportData(
        dataset=dataset,
        initial=initial,
        final=final,
        iterations=refined.iterations,
        frames=shown,
        metadata={
            "frames_used": list(frames),
            "stage_seconds": {k: round(v, 2) for k, v in log["seconds"].items()},
            "seed": log["config"]["refine"]["seed"],
            "command": log["command"],
            "edge alignment (initial → final)": f"{before:.4f} → {after:.4f}",
            "LiDAR motion": log.get("initialization", {}).get("lidar_odometry", {}),
        },
        ground_truth=ground_truth,
        verdict=verdict,
        **fields,
    )
