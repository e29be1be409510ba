"""Reading pixel-point correspondence files for ``camlidar joint-solve``.

Two formats:
- ``.npz`` with arrays ``points`` (N,3, LiDAR frame, metres; ``points_lidar`` also
  accepted), ``pixels`` (N,2) and optionally ``weights`` (N,);
- text (``.txt``, ``.csv``): one correspondence per line, ``x y z u v [w]`` separated by
  spaces or commas, ``#`` starts a comment.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from camlidar.errors import InputError


def load_correspondences(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(points (N,3), pixels (N,2), weights (N,) or None), checked for shape and finiteness."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                keys = set(data.files)
                pk = "points" if "points" in keys else "points_lidar" if "points_lidar" in keys else None
                if pk is None or "pixels" not in keys:
                    raise InputError(path, f"needs arrays 'points' and 'pixels', has {sorted(keys)}")
                points = np.asarray(data[pk], dtype=np.float64)
                pixels = np.asarray(data["pixels"], dtype=np.float64)
                weights = np.asarray(data["weights"], dtype=np.float64) if "weights" in keys else None
        except (zipfile.BadZipFile, ValueError, OSError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(path, "not a readable .npz archive") from None
    else:
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise InputError(path, "not a text file") from None
        rows = []
        for lineno, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].replace(",", " ").strip()
            if not line:
                continue
            try:
                vals = [float(v) for v in line.split()]
            except ValueError:
                raise InputError(path, f"line {lineno}: expected numbers 'x y z u v [w]'") from None
            if len(vals) not in (5, 6):
                raise InputError(path, f"line {lineno}: expected 5 or 6 columns (x y z u v [w]), got {len(vals)}")
            rows.append(vals)
        if not rows:
            raise InputError(path, "has no correspondences")
        if len({len(r) for r in rows}) != 1:
            raise InputError(path, "lines have different numbers of columns")
        arr = np.array(rows)
        points, pixels = arr[:, :3], arr[:, 3:5]
        weights = arr[:, 5] if arr.shape[1] == 6 else None
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(path, f"points must have shape (N, 3), got {points.shape}")
    if pixels.shape != (points.shape[0], 2):
        raise InputError(path, f"pixels must have shape ({points.shape[0]}, 2), got {pixels.shape}")
    if weights is not None and weights.shape != (points.shape[0],):
        raise InputError(path, f"weights must have shape ({points.shape[0]},), got {weights.shape}")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(pixels))):
        raise InputError(path, "contains non-finite points or pixels")
    if weights is not None and (not np.all(np.isfinite(weights)) or np.any(weights < 0)):
        raise InputError(path, "weights must be finite and non-negative")
    if points.shape[0] == 0:
        raise InputError(path, "has no correspondences")
    return points, pixels, weights
