"""Where bench_real.py's results draw the LiDAR points, and which part of each result moves them (issue #21).

The paper's measures take the rotation and the camera one at a time; a user overlaying the
scans on the images sees them together. On a lens like KITTI's a yaw of the camera frame with
cx and p2 re-fit (a pitch with cy and p1) moves no ray by more than ~0.3 px per degree
(geometry.lens.coupling_warning), so a result can be far off in both and still draw the points
where they belong. Per drive, the points the true calibration puts in the image on five scans
spread over the drive (``_runs.points_error``), median / 90th percentile [px] of their distance
to where they are drawn by: the result; the true calibration with the result's translation;
with the result's rotation and camera; with the result's camera alone. The ground truth
(``bench_real.prepare``) is read here only; nothing is recomputed but the projections:

    .venv/bin/python benchmarks/diag_points.py --work DIR [--only k0009 s44 ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from _runs import points_error, spread_scans
from bench_real import NAMES, prepare

from camlidar.data.calibration import Calibration

COLUMNS = ["drive", "the result", "its translation alone", "its rotation and camera", "its camera alone"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="bench_real.py's work folder")
    ap.add_argument("--only", nargs="+", default=list(NAMES), choices=NAMES)
    a = ap.parse_args()
    print("| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS))
    for name in a.only:
        root, gt, _ = prepare(name, a.work, 30)
        est = Calibration.load(a.work / "runs" / name / "calibration.yaml")
        scans = spread_scans(root)
        t_only, rc_only = gt.T_cam_lidar.copy(), est.T_cam_lidar.copy()
        t_only[:3, 3], rc_only[:3, 3] = est.t, gt.t
        errs = [points_error(scans, gt, c) for c in (est, Calibration(gt.camera, t_only),
                                                     Calibration(est.camera, rc_only), Calibration(est.camera, gt.T_cam_lidar))]
        cells = [f"{e['points_px']:.2f} / {e['points_p90_px']:.2f}" for e in errs]
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
