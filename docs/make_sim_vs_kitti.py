"""Write docs/sim_vs_kitti.png: a simulated frame and a real KITTI frame, each with its LiDAR overlay.

Usage: .venv/bin/python docs/make_sim_vs_kitti.py [--seed 1] [--moving 2] [--trajectory straight] [--frame 5]
                                                 [--kitti-drive DIR] [--kitti-frame 10] [--out PATH]

Top two rows: the simulator's kitti camera preset (KITTI raw camera 02's distorted lens,
cropped to 1242x375) and hdl64 LiDAR, the scan projected with the simulation's ground truth.
Bottom two rows: the real KITTI raw 2011-09-26 drive (rectified image_02) with its HDL-64E
scan projected with KITTI's calibration. Points are coloured by depth (red near, blue far).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from camlidar.data.calibration import Calibration, atomic_write_bytes
from camlidar.data.kitti import kitti_raw_calibration, open_kitti_raw
from camlidar.report.overlay import draw_lidar_overlay, project_scan
from camlidar.sim.drive import camera_preset, make_scene, render_frame
from camlidar.sim.lidar import lidar_preset

HERE = Path(__file__).resolve().parent
DEFAULT_DRIVE = HERE.parent.parent / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0000_sync"


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (14 + 11 * len(text), 30), (0, 0, 0), -1)
    cv2.putText(out, text, (7, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--moving", type=int, default=2, help="cars in traffic")
    ap.add_argument("--trajectory", default="straight")
    ap.add_argument("--frame", type=int, default=5)
    ap.add_argument("--kitti-drive", type=Path, default=DEFAULT_DRIVE)
    ap.add_argument("--kitti-frame", type=int, default=10)
    ap.add_argument("--max-depth", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=HERE / "sim_vs_kitti.png")
    args = ap.parse_args(argv)

    cam, lidar = camera_preset("kitti"), lidar_preset("hdl64")
    scene = make_scene(args.seed, args.frame + 1, args.trajectory, moving=args.moving)
    world, caster = scene.at_frame(args.frame)
    fr = render_frame(world, scene.lidar_pose(args.frame), cam, lidar, scene.T_cam_lidar,
                      np.random.default_rng([args.seed, 100, args.frame]), caster=caster)
    gt = Calibration(cam, scene.T_cam_lidar)
    uv, depth, mask = project_scan(gt, fr.scan[:, :3], in_image=True)
    sim_overlay = draw_lidar_overlay(fr.image, uv[mask], depth[mask], max_depth=args.max_depth, radius=1)
    rows = [_label(fr.image, f"simulated (seed {args.seed}, kitti lens, {args.trajectory}, {args.moving} moving cars)"),
            _label(sim_overlay, f"simulated hdl64 scan, ground truth: {int(mask.sum())} points in view")]

    if args.kitti_drive.is_dir():
        drive = open_kitti_raw(args.kitti_drive, camera="image_02")
        calib = kitti_raw_calibration(args.kitti_drive, "image_02", rectified=True)
        frame = drive[args.kitti_frame]
        image = frame.load_image()
        scan = frame.load_scan()
        uv, depth, mask = project_scan(calib, scan[:, :3], in_image=True)
        real_overlay = draw_lidar_overlay(image, uv[mask], depth[mask], max_depth=args.max_depth, radius=1)
        if image.shape[1] != fr.image.shape[1]:
            scale = fr.image.shape[1] / image.shape[1]
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            real_overlay = cv2.resize(real_overlay, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        rows += [_label(image, f"real KITTI raw 2011-09-26, frame {args.kitti_frame} (rectified image_02)"),
                 _label(real_overlay, f"real HDL-64E scan, KITTI calibration: {int(mask.sum())} points in view")]
    else:
        print(f"{args.kitti_drive}: not found, writing the simulated rows only", file=sys.stderr)
    sep = np.full((6, rows[0].shape[1], 3), 255, np.uint8)
    canvas = np.concatenate([x for r in rows for x in (r, sep)][:-1], axis=0)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    atomic_write_bytes(args.out, buf.tobytes())
    print(f"{args.out}: {canvas.shape[1]}x{canvas.shape[0]}, {args.out.stat().st_size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
