"""The HTML report of ``camlidar calibrate``: one self-contained page a user can check.

Usage (as :func:`camlidar.products.report_data` does after a refinement)::

    from camlidar.report import ReportData, ReportFrame, ReportWarning, fields_from_joint_result, write_report

    result = Refinement(images, scans, initial_calib, predictor, config.refine).run()   # RefineResult
    data = ReportData(
        dataset="kitti 2011_09_26_drive_0005",
        initial=initial_calib,                 # complete Calibration (camera + T_cam_lidar)
        final=result.calibration,
        iterations=result.iterations,          # list[camlidar.refinement.IterationRecord]
        frames=[ReportFrame("frame 42", image_rgb, scan_xyz), ...],
        metadata={"command": "camlidar calibrate ...", "frames_used": [0, 5, ...], "seed": 0,
                  "stage_seconds": {"initialization": 3.2, "refinement": 41.0, "total": 50.1}},
        ground_truth=None,        # or a Calibration (demo / evaluation): truth columns, initial errors
        **fields_from_joint_result(result.joint),   # std, covariance, residuals_px, inliers, warnings
    )
    data.warnings += [ReportWarning("The drive is almost straight: ...", "warning", "weak_motion"), "plain text"]
    write_report("out/report.html", data)    # atomic; render_report(data) returns the string

``fields_from_joint_result`` fills std, covariance, residuals_px, inliers and the solver's
observability warnings from a ``camlidar.optimize.joint.JointResult`` (append the pipeline's
own warnings to that list). Conventions are the solver's and :mod:`camlidar.params`': σ of
the rotation is a left perturbation about the camera axes in rad, translation in m,
covariance 15x15 in ``params.ALL`` order, σ = 0 for parameters held fixed (shown as
"fixed"). Without them the page still renders (a failed or partial run).

The page, top to bottom: a verdict (colour coded by the worst warning), the warnings
(red "problem", amber "warning", blue "note"), cards with the final parameters ± 1σ,
frame and correspondence counts, residuals, run time and — with ground truth — errors;
LiDAR-on-image overlays coloured by depth, initial vs final, per frame (at most
``images.MAX_OVERLAY_FRAMES``, thinned evenly; a script-free switch shows them side by side,
stacked, or "blink": both in one place, the initial one under the pointer); small multiples of every
parameter over the iterations (iterations with fixed intrinsics shaded); the residual
histogram (inliers vs outliers), cost and correspondences per iteration; the errors
table (ground truth only); the parameter table (final ± σ, initial, change, the pixel
effect of 1σ); the per-iteration table; run metadata and the final calibration.yaml.

Besides the pipeline's warnings the report runs its own checks (``auto_checks=True``;
see :func:`camlidar.report.model.automatic_warnings`): lens folding inside the image,
few inliers, many outliers, poorly determined parameters (1σ moving image points by more
than :data:`camlidar.metrics.POOR_PX`), no uncertainties, not converged. A check is skipped
when the pipeline already gave a warning with the same ``code``. Units on the page: px,
deg, cm; the rotation is shown as the correction δ = log(R R_initial^T) about the camera axes.

matplotlib is imported only inside the functions that draw (:mod:`camlidar.report.plots`,
:func:`camlidar.report.overlay.depth_colors`): ``import camlidar.report`` does not import it.
"""

from __future__ import annotations

from camlidar.report.html import render_report, write_report
from camlidar.report.model import (
    ReportData,
    ReportFrame,
    ReportWarning,
    automatic_warnings,
    fields_from_joint_result,
)

__all__ = [
    "ReportData",
    "ReportFrame",
    "ReportWarning",
    "automatic_warnings",
    "fields_from_joint_result",
    "render_report",
    "write_report",
]
