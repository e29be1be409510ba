"""Does the edge agreement see the principal-point / rotation valley? (issue #21, session 21)

The mean edge strength at the scans' contour points (the edge probe's frames: every frame of
the drive, motion-compensated, edge maps blurred 2 and 4 px; contours the camera does not see
at either calibration left out) along the straight path in parameter space from a
``calibrate`` result to the ground truth: ``all`` moves every parameter, ``valley`` only cx,
cy, p1, p2 and the rotation (the result's translation, focal length and radial terms kept).
t: the paired t over frames of the change from the result (positive: better than the result).

    .venv/bin/python benchmarks/diag_valley_edges.py DRIVE RESULT.yaml TRUTH CACHE.pkl

TRUTH: a calibration file or ``kitti:DAY_DIR:image_02``; CACHE: where the prepared frames are
kept between runs. Results: ``benchmarks/results_valley.md``.
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

import cv2
import numpy as np

from camlidar.alignment import seen_by_camera
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.kitti import load_ground_truth
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import make_pose, matrix_to_rotvec, rotvec_to_matrix, transform_points
from camlidar.init.motion import compensated
from camlidar.trust import edge_probe

STEPS = (-0.5, 0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5)
MOVED = {"all": range(9), "valley": (2, 3, 6, 7)}  # indices into Camera.params


def frames_of(drive: str, cache: Path) -> list[edge_probe.ProbeFrame]:
    if cache.exists():
        return pickle.loads(cache.read_bytes())
    d = compensated(open_dataset(drive))
    frames = edge_probe.prepare([d[i].load_image() for i in range(len(d))], [d[i].load_points() for i in range(len(d))])
    cache.write_bytes(pickle.dumps(frames))
    return frames


def seen(frames, calib: Calibration) -> list[np.ndarray]:
    return [seen_by_camera(transform_points(calib.T_cam_lidar, f.points), transform_points(calib.T_cam_lidar, f.scan),
                           calib.camera) for f in frames]


def score(frames, masks, calib: Calibration, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    sums, counts = np.zeros(len(frames)), np.zeros(len(frames))
    for i, (f, m) in enumerate(zip(frames, masks)):
        uv, ok = calib.camera.project(transform_points(calib.T_cam_lidar, f.points[m]), in_image=True)
        if ok.any():
            q = uv[ok].astype(np.float32)
            sums[i] = cv2.remap(f.edge_maps[sigma], q[:, 0:1], q[:, 1:2], cv2.INTER_LINEAR).sum()
            counts[i] = m.sum()
    return sums, counts


def between(a: Calibration, b: Calibration, s: float, which: str) -> Calibration:
    pa, pb = np.array(a.camera.params, float), np.array(b.camera.params, float)
    p = pa.copy()
    for k in MOVED[which]:
        p[k] = pa[k] + s * (pb[k] - pa[k])
    ra, rb = a.T_cam_lidar[:3, :3], b.T_cam_lidar[:3, :3]
    rot = rotvec_to_matrix(s * matrix_to_rotvec(rb @ ra.T)) @ ra
    ta, tb = a.T_cam_lidar[:3, 3], b.T_cam_lidar[:3, 3]
    t = ta + s * (tb - ta) if which == "all" else ta
    return Calibration(Camera(*p[:4], p[4:9], width=a.camera.width, height=a.camera.height), make_pose(rot, t))


def main() -> None:
    drive, result, truth, cache = sys.argv[1:5]
    frames = frames_of(drive, Path(cache))
    res = Calibration.load(result)
    gt = load_ground_truth(truth) if truth.startswith("kitti:") else Calibration.load(truth)
    masks = [a & b for a, b in zip(seen(frames, res), seen(frames, gt))]
    print("result params", np.round(res.camera.params, 4))
    print("truth params ", np.round(gt.camera.params, 4))
    for which in MOVED:
        for sigma in edge_probe.LEVELS_SIGMA_PX[::-1]:
            s0, n0 = score(frames, masks, res, sigma)
            cells = []
            for s in STEPS:
                s1, n1 = score(frames, masks, between(res, gt, s, which), sigma)
                ok = n1 > 0
                d = s1[ok] / n1[ok] - s0[ok] / n0[ok]
                t = d.mean() / (d.std(ddof=1) / np.sqrt(ok.sum())) if s != 0.0 else 0.0
                cells.append(f"{s:+.2f}: {s1.sum() / n1.sum():.4f} (t {t:+.1f})")
            print(f"{which}, blur {sigma:g} px | " + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
