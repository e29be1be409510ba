"""Whether the surface adjustment's error along the optical axis comes with the LiDAR's sweep or
the car's speed (a diagnosis for issue #21, run by hand; simulated drives only).

With the true camera held, the simulated lever-arm drives end +1.2 to +2.3 cm off along camera
z (results_real_camera.md), +0.6 to +1.0 cm of it with the true poses too (diag_tz_poses.py).
A sweep not brought to the image time, or a clock offset, would move the LiDAR's points along
the direction of travel, which the optical axis nearly is, by speed x time. Here one simulated
drive (``bench_real.py``'s s44: s-curve, van rig, seed 44) is made again with every scan from one
pose (``simulate --sweep instant``: nothing to deskew) and at half and twice its speed, and
``initialize`` runs on each with the true camera held, as ``calibrate --init CAMERA`` runs it.
On the drive with nothing to deskew, its last surface adjustment is solved again started at the
truth with the simulator's true poses (which then fit its scans exactly), its local maps built
along them with voxels of 5, 10 (as in calibrate) and 20 cm. The truth is read here only. About
1.5 min to simulate and 1-1.5 min to initialize each:

    .venv/bin/python benchmarks/diag_tz_sweep.py --work DIR
"""

from __future__ import annotations

import argparse
import functools
import subprocess
import time
from pathlib import Path

from _runs import CAMLIDAR
from bench_real import SIM, prepare
from diag_tz_poses import held_capture, true_poses

import camlidar.init.structure as stc
import camlidar.init.surface_ba as sba
from camlidar.data.calibration import Calibration
from camlidar.metrics import rotation_error_deg

BASE = "s44"
VARIANTS = (  # label, simulate options beside the base drive's
    ("as in bench_real (rolling sweep)", ()),
    ("every scan from one pose (--sweep instant)", ("--sweep", "instant")),
    ("half the speed (--speed 3.3)", ("--speed", "3.3")),
    ("twice the speed (--speed 13.2)", ("--speed", "13.2")),
)
INSTANT = 1  # the variant whose scans need no deskew


def map_rows(root, gt, args: tuple, kw: dict, drive) -> list[tuple[str, object]]:
    """The camera-held ``initialize``'s last surface adjustment (its ``args``, ``kw``), started at
    the truth with the true poses, its maps built from ``drive``'s scans with other voxels."""
    sfm, maps, poses, camera, T, scale = args  # noqa: N806
    truth = true_poses(root, len(poses))
    rows, real = [], stc.local_map
    for voxel in (0.05, 0.1, 0.2):
        stc.local_map = functools.partial(real, voxel=voxel)
        try:
            m = stc.build_local_maps(sorted(maps), truth, lambda j: drive[j].load_scan(), view_dir=T[2, :3])
        finally:
            stc.local_map = real
        rows.append((f"  its adjustment: true poses, from the truth, map voxel {100 * voxel:.0f} cm",
                     sba.lidar_bundle_adjust(sfm, m, truth, camera, gt.T_cam_lidar, scale, **kw)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", required=True, help="bench_real.py's work folder")
    ap.add_argument("--frames", type=int, default=30)
    a = ap.parse_args()
    work = Path(a.work)
    traj, rig, seed = SIM[BASE]
    print("| drive | speed [m/s] | translation error x, y, z [cm] | rotation [deg] | claimed | initialize [s] |")
    print("|---|---|---|---|---|---|")
    for i, (label, opts) in enumerate(VARIANTS):
        if not opts:
            root, gt, _ = prepare(BASE, work, a.frames)
        else:
            root = work / f"{BASE}_v{i}"
            if not (root / "ground_truth.yaml").is_file():
                subprocess.run([CAMLIDAR, "simulate", str(root), "--frames", str(a.frames), "--seed", str(seed),
                                "--trajectory", traj, "--rig", rig, "--no-progress", "--force", *opts], check=True,
                               capture_output=True)
            gt = Calibration.load(root / "ground_truth.yaml")
        t0 = time.perf_counter()
        args, kw, res = held_capture(root, gt.camera)
        T = res.calibration.T_cam_lidar  # noqa: N806
        dt = 100 * (T[:3, 3] - gt.T_cam_lidar[:3, 3])
        speed = gt.extras.get("simulation", {}).get("speed_mps", float("nan"))
        claimed = (res.report.get("structure") or {}).get("translation_claimed")
        axes = "".join(k for k, c in zip("xyz", claimed or ()) if c) or "none"
        print(f"| {label} | {speed:.1f} | {dt[0]:+.2f}, {dt[1]:+.2f}, {dt[2]:+.2f} | "
              f"{rotation_error_deg(gt.T_cam_lidar, T):.3f} | {axes} | {time.perf_counter() - t0:.0f} |", flush=True)
        if i == INSTANT:
            for tag, r in map_rows(root, gt, args, kw, res.drive):
                d = 100 * (r.T_cam_lidar[:3, 3] - gt.T_cam_lidar[:3, 3])
                print(f"| {tag} | {speed:.1f} | {d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f} | "
                      f"{rotation_error_deg(gt.T_cam_lidar, r.T_cam_lidar):.3f} | | |", flush=True)


if __name__ == "__main__":
    main()
