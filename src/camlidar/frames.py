"""Which frames of a drive a job uses: one spec syntax and one even spread, for every command.

The syntax is Python's slice, so ``0:40`` is frames 0..39 (as ``range``), ``0:40:4`` every
fourth, ``3,5,9`` a list; a bare number ``K`` (where a count is allowed) asks for K frames
spread evenly over the drive. The motion-based choice of SfM frames is a different job
(:func:`camlidar.init.frames.select_motion_frames`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from camlidar.errors import CamlidarError

SYNTAX = "'a:b[:step]' (b excluded) or 'i,j,k'"


def spread_frames(n_available: int, n: int) -> list[int]:
    """``n`` frames spread evenly over the whole drive: diversity of scene and of pose."""
    if n_available <= n:
        return list(range(n_available))
    return [int(round(v)) for v in np.linspace(0, n_available - 1, n)]


def spread_scans(drive, n: int) -> list[np.ndarray]:
    """The LiDAR points of ``n`` of ``drive``'s frames spread over it (:func:`spread_frames`):
    the scans the points figure (metrics.points_px) is taken on where a whole drive is at hand."""
    return [drive[i].load_points() for i in spread_frames(len(drive), n)]


def parse_frame_spec(spec: str | Sequence[int] | None) -> list[int] | None:
    """'a:b[:step]' or 'i,j,k' (or a list of ints) -> frame indices; None or '' -> None (choose)."""
    if spec is None:
        return None
    if not isinstance(spec, str):
        return [int(i) for i in spec]
    if not spec.strip():
        return None
    try:
        if ":" in spec:
            parts = [int(p) for p in spec.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            out = list(range(*parts))
        else:
            out = [int(p) for p in spec.split(",") if p.strip()]
    except ValueError:
        raise CamlidarError(f"--frames '{spec}': expected {SYNTAX} (frame numbers)") from None
    if not out:
        raise CamlidarError(f"--frames '{spec}' selects no frame")
    return out


def check_frames(indices: Sequence[int], n_available: int) -> list[int]:
    """The indices, or a CamlidarError naming the first one outside the drive."""
    idx = [int(i) for i in indices]
    if not idx:
        raise CamlidarError("--frames selects no frame")
    for i in idx:
        if not 0 <= i < n_available:
            raise CamlidarError(f"--frames: frame {i} is outside the drive (0..{n_available - 1})")
    return idx


def choose_frames(spec: str | int | Sequence[int] | None, n_available: int, default: int) -> list[int]:
    """A count K (frames spread over the drive), explicit frames in the spec syntax, or None
    (``default`` frames spread over the drive); checked against the drive's length."""
    if spec is None:
        return spread_frames(n_available, default)
    if isinstance(spec, int) or (isinstance(spec, str) and spec.strip().isdigit()):
        k = int(spec)
        if k < 1:
            raise CamlidarError(f"--frames {spec}: a frame count must be at least 1")
        return spread_frames(n_available, k)
    return check_frames(parse_frame_spec(spec) or [], n_available)
