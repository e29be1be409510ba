"""The result as plain text, for the terminal: parameters with their 1σ, and errors when known."""

from __future__ import annotations

import math

import numpy as np

from camlidar import params
from camlidar.data.calibration import Calibration
from camlidar.geometry.transforms import matrix_to_rotvec
from camlidar.trust.assess import Assessment


def summary_table(calib: Calibration, std: dict[str, float], errors: dict[str, dict[str, float]] | None = None) -> str:
    """Plain-text table of the result (and of the errors, when ground truth is known)."""
    cam = calib.camera
    lines = [f"camera {cam.width}x{cam.height}"]
    for name, value in zip(params.INTRINSICS, cam.params):
        s = std.get(name, 0.0)
        fmt = "{:10.3f}" if name in params.PINHOLE else "{:10.5f}"
        sigma = ("(not determined)" if s is None or math.isnan(s) else
                 f"± {fmt.format(s).strip()}" if s > 0 else "(held fixed in the final solve)")
        lines.append(f"  {name:>3} = {fmt.format(value)}  {sigma}")
    rv = np.degrees(matrix_to_rotvec(calib.T_cam_lidar[:3, :3]))
    t = calib.T_cam_lidar[:3, 3]
    lines.append(f"lidar_to_camera rotation vector [deg] = [{rv[0]:.3f}, {rv[1]:.3f}, {rv[2]:.3f}]  "
                 f"(1σ {', '.join(_sigma(std, k, math.degrees, '.3f') for k in params.ROTATION)})")
    lines.append(f"lidar_to_camera translation [m] = [{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}]  "
                 f"(1σ {', '.join(_sigma(std, k, float, '.4f') for k in params.TRANSLATION)})")
    if errors:
        lines.append("")
        points = all("points_px" in e for e in errors.values())
        lines.append(f"{'error vs ground truth':<24}{'translation [cm]':>18}{'rotation [deg]':>16}{'reproj. [px]':>14}"
                     + (f"{'LiDAR points [px]':>19}" if points else ""))
        for key, e in errors.items():
            lines.append(f"{key:<24}{e['translation_cm']:>18.2f}{e['rotation_deg']:>16.3f}{e['reprojection_px']:>14.2f}"
                         + (f"{e['points_px']:>19.2f}" if points else ""))
    return "\n".join(lines)


def _sigma(std: dict, key: str, unit, fmt: str) -> str:
    s = std.get(key, 0.0)
    return "not determined" if s is None or math.isnan(s) else format(unit(s), fmt)


def estimate_leaves_out(not_determined: dict[str, str] | None, estimate: dict | None = None) -> str:
    """What the estimated error does not contain: the rotation traded against a principal point
    that is not determined. The estimate is where the held-out edges would move the image, and
    a rotation with a principal-point shift that undoes it moves them nowhere (re-imaged KITTI
    0009: estimated 0.04 deg, 0.7 px; the result was 1.28 deg and 21 px off, cx 21 px and the
    yaw 1.27 deg the other way). Empty where both are determined, and where ``estimate`` has no
    figure at all to leave anything out of."""
    if estimate is not None and all(v is None for v in estimate.values()):
        return ""
    pairs = [(pp, rot) for pp, rot in params.PP_ROTATION.items() if pp in (not_determined or {})]
    if not pairs:
        return ""
    rots, pps = ", ".join(r for _, r in pairs), ", ".join(p for p, _ in pairs)
    return f"without the rotation {rots} traded against {pps}, which the edges do not see"


def estimate_text(e: dict) -> str:
    """An estimated error in words: "2.1 cm, 0.04 deg, contours 0.7 px off", each figure the
    held-out edges do not see said to be not measured (never a 0 for it)."""
    t, r, px = e.get("translation_m"), e.get("rotation_deg"), e.get("reprojection_px")
    if t is None and r is None and px is None:
        return "not measured: the held-out edges see no direction"
    return ", ".join(("translation not measured" if t is None else f"{100 * t:.1f} cm",
                      "rotation not measured" if r is None else f"{r:.2f} deg",
                      "contour shift not measured" if px is None else f"contours {px:.1f} px off"))


def verdict_line(assessment: Assessment) -> str:
    """The CLI's last line: the verdict, the estimated error (and what it leaves out) and the first reasons."""
    verdict, e = assessment.verdict, assessment.estimated_error or {}
    left_out = estimate_leaves_out(assessment.not_determined, e)
    est = (f" (estimated error {estimate_text(e)}" + (f", {left_out}" if left_out else "") + ")" if e else "")
    more = len(verdict.reasons) - 3
    reasons = "; ".join(verdict.reasons[:3]) + (f"; +{more} more" if more > 0 else "")
    return f"verdict: {verdict.status}{est}" + (f": {reasons}" if reasons else "")


def inspect_lines(calib: Calibration) -> list[str]:
    """``camlidar inspect``: what a calibration file holds, the lens's valid radius and plausibility."""
    lines = []
    if calib.camera is not None:
        cam = calib.camera
        lines.append(f"camera {cam.width}x{cam.height}: fx={cam.fx:.3f} fy={cam.fy:.3f} "
                     f"cx={cam.cx:.3f} cy={cam.cy:.3f}")
        lines.append(f"  distortion [k1 k2 p1 p2 k3] = {list(cam.distortion)}")
        lines.append(f"  r_max = {cam.r_max:.4f}")
        problems = cam.plausibility()
        lines.append("  lens: plausible" if not problems else "  lens: " + "; ".join(problems))
    if calib.T_cam_lidar is not None:
        angle = math.degrees(float(np.linalg.norm(matrix_to_rotvec(calib.T_cam_lidar[:3, :3]))))
        lines.append(f"lidar_to_camera: rotation {angle:.3f} deg, "
                     f"translation {[round(float(v), 4) for v in calib.T_cam_lidar[:3, 3]]} m")
    return lines
