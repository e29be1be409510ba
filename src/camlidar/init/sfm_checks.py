"""Checks of an SfM model that need no calibration: a believable camera, turns that match the LiDAR's."""

from __future__ import annotations

import numpy as np

from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import rotation_angle
from camlidar.init.handeye import hand_eye

MAX_ROTATION_DISAGREEMENT_DEG = 1.0
MAX_HAND_EYE_FIT_DEG = 0.5  # median hand-eye rotation residual of an acceptable model


def plausibility_problems(cam: Camera) -> list[str]:
    """Reasons why an SfM camera is not believable, in words (empty: believable)."""
    problems = list(cam.plausibility())
    size = max(cam.width, cam.height)
    aspect = cam.fx / cam.fy if cam.fy > 0 else np.inf
    if not 0.93 < aspect < 1.07:
        problems.append(f"fx/fy = {aspect:.3f}: real pixels are nearly square")
    f = 0.5 * (cam.fx + cam.fy)
    if not 0.15 * size < f < 6.0 * size:
        problems.append(f"focal length {f:.0f} px is implausible for a {cam.width}x{cam.height} image")
    if not (0.2 * cam.width < cam.cx < 0.8 * cam.width and 0.2 * cam.height < cam.cy < 0.8 * cam.height):
        problems.append(f"principal point ({cam.cx:.0f}, {cam.cy:.0f}) is far from the image centre")
    return problems


def rotation_disagreement_deg(cam_poses: dict[int, np.ndarray], lidar_poses: dict[int, np.ndarray] | None,
                              max_gap: int = 10, min_angle_deg: float = 2.0) -> float | None:
    """Median |angle(camera rotation) - angle(LiDAR rotation)| over frame pairs that turned,
    or the hand-eye rotation residual where that is larger (degrees).

    A rigid rig turns both sensors by the same angle whatever the extrinsic, so this needs no
    calibration; a wrong focal length scales the rotations SfM recovers. None when fewer than
    three pairs turned by ``min_angle_deg`` (on a straight drive every model of a wrong focal
    length shows spurious rotations of several degrees, so the measure cannot rank them; the
    surface bundle adjustment fixes the focal length there).
    """
    if not lidar_poses:
        return None
    ks = [k for k in sorted(cam_poses) if k in lidar_poses]
    diffs = []
    for a, i in enumerate(ks):
        for j in ks[a + 1:a + 1 + max_gap]:
            ang_a = np.rad2deg(rotation_angle(cam_poses[i][:3, :3].T @ cam_poses[j][:3, :3]))
            ang_b = np.rad2deg(rotation_angle(lidar_poses[i][:3, :3].T @ lidar_poses[j][:3, :3]))
            if ang_b >= min_angle_deg:
                diffs.append(abs(ang_a - ang_b))
    if len(diffs) < 3:
        return None
    # Right angles about the wrong axes also happen: a model bent by a wrong lens turned by
    # the LiDAR's angles (0.7 deg median) while no rigid mounting fitted its motion (seen on
    # simulated turns seed 1: hand-eye rotation residual 4.8 deg, the extrinsic 32 deg off; a
    # good model fits to 0.05 deg). The hand-eye's own residual (what initialize checks
    # later, without the ground plane) counts too.
    try:
        he = hand_eye(np.array([cam_poses[k] for k in ks]), np.array([lidar_poses[k] for k in ks]))
        fit = float(he.diagnostics["rotation_residual_deg_median"])
    except (ValueError, np.linalg.LinAlgError):
        fit = 0.0
    # Scaled so that one limit serves both: a good model fits to ~0.05 deg, bent ones from 1 deg.
    return max(float(np.median(diffs)), fit * MAX_ROTATION_DISAGREEMENT_DEG / MAX_HAND_EYE_FIT_DEG)
