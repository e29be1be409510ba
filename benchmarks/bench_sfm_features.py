"""SfM alone on the real KITTI drives with SIFT and with XFeat + LighterGlue (run by hand, one at a time).

    .venv/bin/python benchmarks/bench_sfm_features.py [--drives 0009,0000] [--n-init 20]
        [--configs sift,xfeat:6:4096] [--out benchmarks/results_sfm_features.md]

Each config is ``sift`` or ``xfeat:WINDOW:TOPK`` (each frame matched with the next WINDOW,
TOPK keypoints an image). The frames are the initialization's: the LiDAR odometry, its
frame selection (:func:`camlidar.init.frames.select_motion_frames`), the refined LiDAR
poses at the image times and the focal length from the turns, all as
:func:`camlidar.init.initialize.initialize` computes them (cached under /tmp between runs);
then :func:`camlidar.init.sfm.run_sfm` on those frames, as the initialization calls it. The
ground-truth intrinsics (rectified image_02 of 2011-09-26, no distortion) are read only here,
to report errors.
"""

from __future__ import annotations

import argparse
import pickle
import time
import traceback
from pathlib import Path

from camlidar.config import InitConfig
from camlidar.data.dataset import open_dataset
from camlidar.init.initialize import _focal_hint, _lidar_motion, _Run
from camlidar.init.progress import Stages
from camlidar.init.sfm import run_sfm

DAY = Path("/work/shared/data/kitti_raw/2011_09_26")
GT = {"fx": 721.5377, "fy": 721.5377, "cx": 609.5593, "cy": 172.854}
CACHE = Path("/tmp/camlidar_bench_sfm_features")


def frames_of(drive_id: str, n_init: int) -> dict:
    """The initialization's SfM inputs for a drive: frames, LiDAR poses at them, focal hint."""
    CACHE.mkdir(exist_ok=True)
    cache = CACHE / f"{drive_id}_{n_init}.pkl"
    if cache.is_file():
        return pickle.loads(cache.read_bytes())
    drive = open_dataset(DAY / f"2011_09_26_drive_{drive_id}_sync")
    cfg = InitConfig(n_frames=n_init)
    t0 = time.perf_counter()
    with Stages(False) as st:
        run = _Run(drive, cfg, st, {"n_init": n_init})
        _lidar_motion(run, None)
        hint = _focal_hint(run)
    idx = run.sel.indices
    out = {"indices": idx, "lidar_poses": {k: run.lidar_at_images[k] for k in idx}, "focal_hint": hint,
           "lidar_s": time.perf_counter() - t0}
    cache.write_bytes(pickle.dumps(out))
    return out


def evaluate(drive_id: str, inputs: dict, config: str) -> dict:
    drive = open_dataset(DAY / f"2011_09_26_drive_{drive_id}_sync")
    parts = config.split(":")
    kw = {"features": parts[0]}
    if parts[0] == "xfeat" and len(parts) == 3:
        kw.update(xfeat_window=int(parts[1]), xfeat_keypoints=int(parts[2]))
    t0 = time.perf_counter()
    try:
        res = run_sfm(drive, inputs["indices"], lidar_poses=inputs["lidar_poses"], focal_hint=inputs["focal_hint"],
                      **kw)
    except Exception as exc:  # a failure is a row of the table
        return {"drive": drive_id, "config": config, "error": f"{type(exc).__name__}: {exc}",
                "wall_s": time.perf_counter() - t0, "trace": traceback.format_exc(limit=3)}
    c = res.camera
    return {"drive": drive_id, "config": config, "registered": res.n_registered, "given": res.n_input,
            "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "k1": c.distortion[0],
            "reproj_px": res.mean_reprojection_px, "points": len(res.points), "strategy": res.strategy,
            "features": res.features, "fallback": res.features_fallback, "stats": res.match_stats,
            "timings": res.timings, "attempts": res.attempts, "wall_s": time.perf_counter() - t0}


def row(r: dict) -> str:
    if "error" in r:
        return f"| {r['drive']} | {r['config']} | failed: {r['error'][:120]} | | | | | | | | {r['wall_s']:.0f} |"
    fx_e = 100 * (r["fx"] / GT["fx"] - 1)
    fy_e = 100 * (r["fy"] / GT["fy"] - 1)
    st = r["stats"]
    pairs = f"{st['verified_pairs']}/{st['pairs']}, {st['inlier_matches']}" if st else ""
    used = r["features"] + (" (fallback)" if r["fallback"] else "")
    return (f"| {r['drive']} | {r['config']} | {r['registered']}/{r['given']} | {r['fx']:.1f} ({fx_e:+.1f} %) | "
            f"{r['fy']:.1f} ({fy_e:+.1f} %) | {r['cx']:.1f} ({r['cx'] - GT['cx']:+.1f}) | "
            f"{r['cy']:.1f} ({r['cy'] - GT['cy']:+.1f}) | {r['k1']:+.3f} | {r['reproj_px']:.2f} | "
            f"{r['strategy']}, {used} | {pairs} | {r['timings'].get('features_s', 0):.0f} + "
            f"{r['timings'].get('matching_s', 0):.0f} + {r['timings'].get('mapping_s', 0):.0f} = {r['wall_s']:.0f} |")


HEADER = ("| drive | features | registered | fx (err) | fy (err) | cx (err px) | cy (err px) | k1 | reproj px | "
          "strategy, used | verified pairs, inliers | features + matching + mapping = wall s |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--drives", default="0009,0000")
    ap.add_argument("--n-init", type=int, default=20)
    ap.add_argument("--configs", default="sift,xfeat:6:4096")
    ap.add_argument("--out", type=Path, default=None, help="append the rows to this Markdown file")
    args = ap.parse_args()
    rows = []
    for d in args.drives.split(","):
        inputs = frames_of(d, args.n_init)
        print(f"drive {d}: frames {inputs['indices']}, focal hint {inputs['focal_hint']}", flush=True)
        for config in args.configs.split(","):
            r = evaluate(d, inputs, config)
            print(r, flush=True)
            print(HEADER.splitlines()[0])
            print(row(r), flush=True)
            rows.append(row(r))
    table = HEADER + "\n" + "\n".join(rows) + "\n"
    print(table)
    if args.out is not None:
        with args.out.open("a") as f:
            f.write(table + "\n")


if __name__ == "__main__":
    main()
