"""Motion compensation on a real drive: KITTI 2011-09-26 drive 0009 (11 m/s, raw scans).

At the day's ground-truth calibration (read here for evaluation only; ``calibrate`` never
reads it), compares the scans as recorded with the scans brought to their image's time
(:func:`camlidar.init.motion.compensate`):

- edge agreement per frame (:func:`camlidar.alignment.edge_scores`: the image's edge strength
  at the projected LiDAR depth edges), with and without compensation, and the paired t of
  the per-frame gains; and the same score at the ground truth turned by -0.3 … +0.3° in yaw
  (where it peaks says which scans agree with the ground truth; compensation's main effect in
  the camera's view is a yaw-like shift, because the points left of the car were measured
  ~25 ms before those on the right);
- a third variant brings the scans to the images' own timestamps instead of the Velodyne's
  camera-facing time (KITTI's camera trigger), to show why the reader uses the latter;
- depth consistency of a local map: the scans of frames k-5..k+5 (±5.5 m of road), moved to
  frame k's image time along the odometry, against frame k's own scan: the median |Δz| over
  the pixels both hit (a map that is not compensated disagrees with itself, because each
  scan was distorted by the motion of its own sweep and seen from another place);
- a picture: frame 25's local map on its image, as recorded (left) and compensated (right),
  written to ``docs/sweep_kitti_0009.jpg``.

Run:  .venv/bin/python benchmarks/bench_sweep_kitti.py [--out benchmarks/results_sweep_kitti.md]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from camlidar.alignment import edge_scores, paired_gain_t, pooled_score, prepare_frames
from camlidar.data.calibration import Calibration
from camlidar.data.drive import Drive
from camlidar.data.kitti import load_ground_truth, open_kitti_raw, read_kitti_timestamps
from camlidar.geometry.transforms import invert, make_pose, rotvec_to_matrix, transform_points
from camlidar.init.motion import compensate
from camlidar.report.overlay import draw_lidar_overlay, project_scan

ROOT = Path(__file__).resolve().parents[1]
DRIVE = ROOT.parent / "shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0009_sync"
DAY = DRIVE.parent
HALF = 5  # frames each side in a local map
ZOOMS = ((270, 90, 120, 150), (640, 150, 120, 100))  # x, y, w, h: the flag poles and the parked van
YAWS = (-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3)


def turned(gt: Calibration, deg: float) -> Calibration:
    """The ground truth turned by ``deg`` about the camera's y axis (down): a yaw."""
    return Calibration(gt.camera, make_pose(rotvec_to_matrix(np.radians([0.0, deg, 0.0])), np.zeros(3))
                       @ gt.T_cam_lidar)


def image_stamps(drive) -> list[float]:
    """The images' own timestamps (image_02/timestamps.txt)."""
    return read_kitti_timestamps(DRIVE / "image_02" / "timestamps.txt")[:len(drive)]


def local_map(motion, k: int) -> np.ndarray:
    """Frames k-HALF..k+HALF (without k) in the LiDAR frame of frame k's scan."""
    back = invert(motion.poses[k])
    parts = []
    for j in range(max(0, k - HALF), min(len(motion.drive), k + HALF + 1)):
        if j != k:
            parts.append(transform_points(back @ motion.poses[j], motion.drive[j].load_points()))
    return np.concatenate(parts)


def depth_image(calib: Calibration, pts: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Nearest camera depth per pixel (0: no point)."""
    uv, z, ok = project_scan(calib, pts)
    h, w = shape
    img = np.full(h * w, np.inf)
    pix = np.round(uv[ok]).astype(int)
    inside = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
    idx = pix[inside, 1] * w + pix[inside, 0]
    np.minimum.at(img, idx, z[ok][inside])
    img[~np.isfinite(img)] = 0.0
    return img.reshape(h, w)


def depth_consistency(calib: Calibration, motion, k: int, shape: tuple[int, int]) -> float:
    own = depth_image(calib, motion.drive[k].load_points(), shape)
    other = depth_image(calib, local_map(motion, k), shape)
    both = (own > 0) & (other > 0) & (own < 40)
    # Relative, so that near and far pixels weigh alike; occlusion outliers do not move a median.
    return float(np.median(np.abs(other[both] - own[both]) / own[both]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results_sweep_kitti.md")
    ap.add_argument("--figure", type=Path, default=ROOT / "docs/sweep_kitti_0009.jpg")
    args = ap.parse_args()
    gt = load_ground_truth(f"kitti:{DAY}:image_02")
    drive = open_kitti_raw(DRIVE)
    t0 = time.perf_counter()
    raw = compensate(drive, enabled=False)
    t1 = time.perf_counter()
    comp = compensate(drive)
    t2 = time.perf_counter()
    stamped = Drive(drive.name, drive.root, [replace(f, image_time=t) for f, t in zip(drive, image_stamps(drive))],
                    drive.layout)
    comp_stamps = compensate(stamped)
    images = [f.load_image() for f in drive]
    shape = images[0].shape[:2]
    rows = {}
    for name, m in (("as recorded", raw), ("compensated to the trigger (default)", comp),
                    ("compensated to the image timestamps", comp_stamps)):
        frames = prepare_frames(images, [f.load_points() for f in m.drive])
        sc = edge_scores(frames, gt)
        yaw = {d: pooled_score(edge_scores(frames, turned(gt, d))) for d in YAWS}
        rows[name] = {"scores": sc, "pooled": pooled_score(sc), "yaw": yaw,
                      "depth": [depth_consistency(gt, m, k, shape) for k in range(HALF, len(drive) - HALF, 5)]}
    names = list(rows)
    t_gain = paired_gain_t(rows[names[0]]["scores"], rows[names[1]]["scores"])
    per_frame = rows[names[1]]["scores"][:, 0] / np.maximum(rows[names[1]]["scores"][:, 1], 1) - \
        rows[names[0]]["scores"][:, 0] / np.maximum(rows[names[0]]["scores"][:, 1], 1)

    k = 25
    panels = []
    for name, m in (("as recorded", raw), ("compensated", comp)):
        pts = np.concatenate([m.drive[k].load_points(), local_map(m, k)])
        uv, z, ok = project_scan(gt, pts)
        img = draw_lidar_overlay(images[k], uv[ok], z[ok], max_depth=40.0, radius=0)
        zooms = [cv2.resize(img[y:y + h, x:x + w], None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
                 for x, y, w, h in ZOOMS]
        row = np.concatenate([cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)]
                             + [cv2.resize(zm, (zm.shape[1] * 188 // zm.shape[0], 188)) for zm in zooms], axis=1)
        cv2.putText(row, name, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
        panels.append(row)
    fig = np.concatenate(panels, axis=0)
    args.figure.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.figure), cv2.cvtColor(fig, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])

    rep = comp_stamps.report
    lines = [
        "# Motion compensation on KITTI 2011-09-26 drive 0009 (real, raw scans, 11 m/s)",
        "",
        f"Command: `.venv/bin/python benchmarks/bench_sweep_kitti.py` ({len(drive)} frames; odometry "
        f"{t1 - t0:.0f} s as recorded, {t2 - t1:.0f} s compensated with its two passes, 2-core box).",
        f"Ground truth: the day's calibration (`kitti:{DAY.name}:image_02`, rectified), for evaluation only.",
        f"Motion per sweep (odometry): median {rep['motion_per_sweep_m']['median']:.2f} m; image minus scan "
        f"timestamp: {1000 * rep['image_minus_scan_time_s']['median']:.1f} ms (median).",
        "",
        "| scans | edge score at GT | " + " | ".join(f"GT {d:+.1f}° yaw" for d in YAWS)
        + f" | best yaw | map depth disagreement (median of maps at frames {HALF}, {HALF + 5}, …) |",
        "|---|---|" + "---|" * len(YAWS) + "---|---|",
    ]
    for name, r in rows.items():
        best = max(r["yaw"], key=r["yaw"].get)
        lines.append(f"| {name} | {r['pooled']:.4f} | " + " | ".join(f"{r['yaw'][d]:.4f}" for d in YAWS)
                     + f" | {best:+.1f}° | {100 * np.median(r['depth']):.2f} % |")
    lines += [
        "",
        f"Per-frame edge-score gain of the default compensation over the scans as recorded: mean "
        f"{per_frame.mean():+.4f}, better on {int((per_frame > 0).sum())} of {len(per_frame)} frames, "
        f"paired t = {t_gain:.1f}.",
        "",
        f"Picture: `{args.figure.relative_to(ROOT)}` (top: as recorded; bottom: compensated; frame {k}'s local map "
        f"of frames {k - HALF}-{k + HALF}, coloured by depth, at the ground-truth calibration, with two regions "
        f"enlarged 3x).",
    ]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
