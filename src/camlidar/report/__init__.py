"""The HTML report of ``camlidar calibrate``: one self-contained page a user can check.

Usage (the calibration pipeline)::

    from camlidar.report import ReportData, ReportFrame, ReportWarning, write_report

    data = ReportData(
        dataset="kitti 2011_09_26_drive_0005",
        initial=initial_calib,                 # complete Calibration (camera + T_cam_lidar)
        final=final_calib,
        std={"fx": 1.2, ..., "rx": 4e-4, ..., "tz": 0.01},   # 1σ, internal units (rad, m)
        iterations=[{"iteration": 1, "stage": "extrinsic", "free": "extrinsic",
                     "params": {"fx": ..., ..., "k3": ...}, "T_cam_lidar": T.tolist(),
                     "cost_initial": 812.0, "cost_final": 240.5,
                     "correspondences": 5210, "inliers": 4123, "seconds": 12.4}, ...],
        residuals_px=res_norms, inliers=inlier_mask, inlier_threshold_px=3.0,
        frames=[ReportFrame("000042", image_rgb, scan_xyz), ...],
        warnings=[ReportWarning("The drive is almost straight: ...", "warning", "weak_motion"), "plain text"],
        metadata={"command": "camlidar calibrate ...", "frames_used": [0, 5, ...], "seed": 0,
                  "stage_seconds": {"init": 3.2, "matching": 41.0, "joint": 9.8}, "versions": {...}},
        errors=None,              # or {"translation_cm", "rotation_deg", "reprojection_px"}
        ground_truth=None,        # or a Calibration (demo / evaluation): truth columns, initial errors
    )
    write_report("out/report.html", data)    # atomic; render_report(data) returns the string

With a ``camlidar.optimize.joint.JointResult`` ``res`` of the final solve,
``ReportData(..., **fields_from_joint_result(res))`` fills std, covariance, residuals_px,
inliers and the solver's observability warnings (append the pipeline's own warnings to
that list). Conventions are the solver's: σ of the rotation is a left perturbation about
the camera axes in rad, translation in m, covariance 15x15 in ALL_NAMES order, σ = 0 for
parameters held fixed (shown as "fixed").

The page, top to bottom: a verdict (colour coded by the worst warning), the warnings
(red "problem", amber "warning", blue "note"), cards with the final parameters ± 1σ,
frame and correspondence counts, residuals, run time and — with ground truth — errors;
LiDAR-on-image overlays coloured by depth, initial vs final, per frame (at most
``html.MAX_OVERLAY_FRAMES``, thinned evenly; a script-free switch shows them side by side,
stacked, or "blink": both in one place, the initial one under the pointer); small multiples of every
parameter over the iterations (iterations with fixed intrinsics shaded); the residual
histogram (inliers vs outliers), cost and correspondences per iteration; the errors
table (ground truth only); the parameter table (final ± σ, initial, change, the pixel
effect of 1σ); the per-iteration table; run metadata and the final calibration.yaml.

Besides the pipeline's warnings the report runs its own checks (``auto_checks=True``;
see :func:`camlidar.report.model.automatic_warnings`): lens folding inside the image,
few inliers, many outliers, poorly determined parameters, no uncertainties, not
converged. A check is skipped when the pipeline already gave a warning with the same
``code``. Units on the page: px, deg, cm; the rotation is shown as the correction
δ = log(R R_initial^T) about the camera axes.

Everything is imported lazily so that ``import camlidar.report`` does not import matplotlib.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ReportData",
    "ReportFrame",
    "ReportWarning",
    "automatic_warnings",
    "fields_from_joint_result",
    "render_report",
    "write_report",
]

_MODEL = ("ReportData", "ReportFrame", "ReportWarning", "automatic_warnings", "fields_from_joint_result")
_HTML = ("render_report", "write_report")


def __getattr__(name: str) -> Any:
    if name in _MODEL:
        from camlidar.report import model

        return getattr(model, name)
    if name in _HTML:
        from camlidar.report import html

        return getattr(html, name)
    raise AttributeError(f"module 'camlidar.report' has no attribute {name!r}")
