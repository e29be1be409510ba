"""Write docs/kitti_overlay.png: a real KITTI scan projected with the ground truth, coloured by depth.

Usage: .venv/bin/python docs/make_kitti_overlay.py [DRIVE_DIR] [--frame N] [--out PATH]
Default drive: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync (not part of the repo).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from camlidar.data.calibration import atomic_write_bytes
from camlidar.data.kitti import kitti_raw_calibration, open_kitti_raw
from camlidar.report.overlay import draw_lidar_overlay, project_scan

HERE = Path(__file__).resolve().parent
DEFAULT_DRIVE = HERE.parent.parent / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0000_sync"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("drive", nargs="?", type=Path, default=DEFAULT_DRIVE)
    ap.add_argument("--camera", default="image_02")
    ap.add_argument("--frame", type=int, default=0)
    # Most of this street scene lies within 30 m: a shorter colour range shows its depth better.
    ap.add_argument("--max-depth", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=HERE / "kitti_overlay.png")
    args = ap.parse_args(argv)

    drive = open_kitti_raw(args.drive, camera=args.camera)
    calib = kitti_raw_calibration(args.drive, args.camera, rectified=True)  # the images are rectified
    frame = drive[args.frame]
    image = frame.load_image()
    scan = frame.load_scan()
    uv, depth, mask = project_scan(calib, scan[:, :3], in_image=True)
    overlay = draw_lidar_overlay(image, uv[mask], depth[mask], max_depth=args.max_depth, radius=1)
    ok, buf = cv2.imencode(".png", overlay[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    atomic_write_bytes(args.out, buf.tobytes())
    print(f"{args.out}: {int(mask.sum())} of {len(scan)} points in the image, "
          f"depth {np.min(depth[mask]):.1f}-{np.max(depth[mask]):.1f} m, {args.out.stat().st_size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
