"""Choose the N_init frames for SfM and hand-eye: enough parallax and rotation between them.

Motion is measured on the LiDAR odometry (metric, needs no camera model). Translation
gives SfM its parallax; rotation is what makes the hand-eye problem observable, so it
counts too (``rot_weight`` metres per degree). Steps are capped so consecutive selected
images still overlap; when the whole drive does not fit in the cap, the window with the
most rotation is taken. (The even spread over a whole drive that the other commands use is
:func:`camlidar.frames.spread_frames`.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from camlidar.geometry.transforms import invert, rotation_angle


@dataclass
class FrameSelection:
    indices: list[int]
    step_m: float  # motion units between consecutive selected frames
    total_motion: float
    window: tuple[int, int]
    warnings: list[str] = field(default_factory=list)


def frame_motion(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation (deg) between consecutive poses, (N-1,) each."""
    rel = [invert(poses[k]) @ poses[k + 1] for k in range(len(poses) - 1)]
    trans = np.array([np.linalg.norm(r[:3, 3]) for r in rel])
    rot = np.array([np.rad2deg(rotation_angle(r[:3, :3])) for r in rel])
    return trans, rot


def select_motion_frames(
    poses: np.ndarray,
    n_init: int = 18,
    rot_weight: float = 0.15,
    max_step: float = 2.5,
    min_step: float = 0.25,
) -> FrameSelection:
    """Indices of ``n_init`` frames spread evenly in motion over (a window of) the drive."""
    n = len(poses)
    warnings: list[str] = []
    if n <= n_init:
        return FrameSelection(list(range(n)), 0.0, 0.0, (0, n - 1),
                              [f"the drive has only {n} frames; all are used"] if n < n_init else [])
    trans, rot = frame_motion(poses)
    motion = trans + rot_weight * rot
    cum = np.concatenate([[0.0], np.cumsum(motion)])
    total = float(cum[-1])
    step = total / (n_init - 1)
    lo, hi = 0, n - 1
    if step > max_step:
        # The drive is longer than n_init overlapping steps: take the window that turns most.
        span = max_step * (n_init - 1)
        cum_rot = np.concatenate([[0.0], np.cumsum(rot)])
        best, best_rot = (0, n - 1), -1.0
        for i in range(n):
            j = int(np.searchsorted(cum, cum[i] + span))
            j = min(j, n - 1)
            if cum[j] - cum[i] < 0.9 * span and j == n - 1 and i > 0:
                break
            if cum_rot[j] - cum_rot[i] > best_rot:
                best, best_rot = (i, j), cum_rot[j] - cum_rot[i]
        lo, hi = best
        step = (cum[hi] - cum[lo]) / (n_init - 1)
    if step < min_step:
        warnings.append(
            f"little motion: {total:.2f} m (rotation counted as {rot_weight} m/deg) over the drive, "
            f"{step:.2f} between selected frames; SfM needs parallax (a longer or faster drive helps)"
        )
    targets = cum[lo] + step * np.arange(n_init)
    chosen: list[int] = []
    for t in targets:
        k = int(np.clip(np.searchsorted(cum, t), lo, hi))
        if k > lo and abs(cum[k - 1] - t) < abs(cum[k] - t):
            k -= 1
        if not chosen or k > chosen[-1]:
            chosen.append(k)
    return FrameSelection(chosen, float(step), total, (lo, hi), warnings)
