"""Open a drive in any supported layout: the generic folder format, a KITTI raw drive or a
ROS 1 / ROS 2 bag.

Apart from both readers so that each imports only what it reads (``data.kitti`` builds on
``data.drive``'s Frame and Drive; choosing between them is this module's job).
"""

from __future__ import annotations

import os
from pathlib import Path

from camlidar.data.bag import is_bag, open_bag
from camlidar.data.drive import Drive, open_folder
from camlidar.data.kitti import open_kitti_raw
from camlidar.errors import InputError


def open_dataset(path: str | os.PathLike, camera: str = "image_02", *, image_topic: str | None = None,
                 lidar_topic: str | None = None) -> Drive:
    """Open a drive, choosing the reader from the folder's layout (``camera``: the KITTI camera
    folder; ``image_topic``, ``lidar_topic``: a bag's topics, each optional where the bag has
    only one of its kind)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "dataset not found")
    if is_bag(path):
        return open_bag(path, image_topic=image_topic, lidar_topic=lidar_topic)
    if image_topic is not None or lidar_topic is not None:
        raise InputError(path, "--image-topic and --lidar-topic apply to ROS bags only")
    if not path.is_dir():
        raise InputError(path, "a dataset must be a folder or a ROS bag (.bag, or a ROS 2 bag folder)")
    if (path / "images").is_dir() and (path / "scans").is_dir():
        if camera in ("image_02", "images"):  # the KITTI default names no folder here
            return open_folder(path)
        if not (path / camera).is_dir():
            found = sorted(p.name for p in path.iterdir() if p.is_dir() and p.name.startswith("images"))
            raise InputError(path / camera, f"camera folder not found (this drive has: {', '.join(found)})")
        return open_folder(path, images=camera)
    if (path / "velodyne_points").is_dir():
        return open_kitti_raw(path, camera=camera)
    raise InputError(
        path,
        "unknown dataset layout: expected images/ + scans/ (generic format), a KITTI raw drive "
        "(…_sync folder with image_0X/ and velodyne_points/) or a ROS 2 bag folder (metadata.yaml)",
    )
