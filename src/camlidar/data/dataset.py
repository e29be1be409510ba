"""Open a drive in any supported layout: the generic folder format or a KITTI raw drive.

Apart from both readers so that each imports only what it reads (``data.kitti`` builds on
``data.drive``'s Frame and Drive; choosing between them is this module's job).
"""

from __future__ import annotations

import os
from pathlib import Path

from camlidar.data.drive import Drive, open_folder
from camlidar.data.kitti import open_kitti_raw
from camlidar.errors import InputError


def open_dataset(path: str | os.PathLike, camera: str = "image_02") -> Drive:
    """Open a drive, choosing the reader from the folder's layout."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "dataset not found")
    if not path.is_dir():
        raise InputError(path, "a dataset must be a folder")
    if (path / "images").is_dir() and (path / "scans").is_dir():
        return open_folder(path)
    if (path / "velodyne_points").is_dir():
        return open_kitti_raw(path, camera=camera)
    raise InputError(
        path,
        "unknown dataset layout: expected images/ + scans/ (generic format) or a KITTI raw drive "
        "(…_sync folder with image_0X/ and velodyne_points/)",
    )
