"""A simulated 3-camera drive written as a ROS 2 and a ROS 1 bag, calibrated from the bag with no
guess (issue #24): per-camera errors, camera-to-camera errors and epipolar consistency, walls.

    camlidar simulate DRIVE --frames 24 --seed 70 --trajectory turns --cameras front,left,right
    camlidar write-bag DRIVE BAG --ros 2|1 --camera images --camera images_left --camera images_right
    camlidar calibrate BAG --image-topic /front/image_raw --image-topic /left/image_raw \\
        --image-topic /right/image_raw --out OUT

The ground truths (``ground_truth*.yaml`` of the simulated drive) are read here only.

Run (nothing else heavy at the same time; ~15-25 min per bag on 2 cores):

    .venv/bin/python benchmarks/bench_rig.py --work /tmp/rig [--only ros2 ros1]
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import time
from pathlib import Path

import numpy as np
import yaml
from _runs import CAMLIDAR, git_commit, notes, run_camlidar

from camlidar.data.calibration import Calibration
from camlidar.metrics import calibration_errors
from camlidar.rig import relative_transform

ROOT = Path(__file__).resolve().parents[1]
CAMS = {"front": ("images", "ground_truth.yaml"), "left": ("images_left", "ground_truth_left.yaml"),
        "right": ("images_right", "ground_truth_right.yaml")}


def run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([CAMLIDAR, *map(str, args)], capture_output=True, text=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--only", nargs="*", default=["ros2", "ros1"], choices=["ros2", "ros1"])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results_rig.md")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    drive = args.work / "m3"
    if not (drive / "ground_truth_right.yaml").is_file():
        p = run(["simulate", drive, "--frames", args.frames, "--seed", 70, "--trajectory", "turns",
                 "--cameras", "front,left,right", "--force"])
        assert p.returncode == 0, p.stderr
    gts = {c: Calibration.load(drive / gt) for c, (_, gt) in CAMS.items()}
    lines, topics_out = [], ""
    for kind in args.only:
        bag = args.work / ("m3.bag" if kind == "ros1" else "m3_ros2")
        if not bag.exists():
            t = time.perf_counter()
            p = run(["write-bag", drive, bag, "--ros", kind[-1], *sum((["--camera", f] for f, _ in CAMS.values()), [])])
            assert p.returncode == 0, p.stderr
            print(f"{kind}: bag written in {time.perf_counter() - t:.0f} s", flush=True)
        topics_out = run(["topics", bag]).stdout
        out = args.work / f"out_{kind}"
        wall, peak = run_camlidar(["calibrate", bag, "--out", out, "--force",
                                   *sum((["--image-topic", f"/{c}/image_raw"] for c in CAMS), [])])
        rig = yaml.safe_load((out / "rig.yaml").read_text())
        est = {c: Calibration.load(out / f"{c}_image_raw" / "calibration.yaml") for c in CAMS}
        for c in CAMS:
            e = calibration_errors(gts[c], est[c])
            lines.append(f"| {kind} | camera {c} | {e['translation_cm']:.2f} | {e['rotation_deg']:.3f} | "
                         f"{e['reprojection_px']:.2f} | {rig['cameras'][f'/{c}/image_raw']['verdict']} | "
                         f"{rig['seconds'][f'{c}_image_raw']:.0f} |")
        for key, r in rig["camera_to_camera"].items():
            a, b = (k.strip().strip("/").split("/")[0] for k in key.split("->"))
            gt = relative_transform(gts[a].T_cam_lidar, gts[b].T_cam_lidar)
            d = np.asarray(r["T_B_A"]) @ np.linalg.inv(gt)
            rot = float(np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1))))
            tr = 100 * float(np.linalg.norm(np.asarray(r["T_B_A"])[:3, 3] - gt[:3, 3]))
            ep = r["epipolar"]["median_sampson_px"]
            lines.append(f"| {kind} | {a} -> {b} | {tr:.2f} | {rot:.3f} | epipolar "
                         f"{'-' if ep is None else f'{ep:.2f} px'} ({sum(r['epipolar']['matches'])} matches) | - | - |")
        lines.append(f"| {kind} | whole rig | | | | wall {wall:.0f} s, peak {peak:.0f} MB | {wall:.0f} |")
        print("\n".join(lines[-7:]), flush=True)
        text = "\n".join([
            "# One LiDAR, three cameras, from ROS bags (issue #24)", "",
            f"{datetime.date.today()}, commit {git_commit(ROOT)}, 2-core CPU box. Command: "
            f"`.venv/bin/python benchmarks/bench_rig.py --work DIR --frames {args.frames}` (the commands in its "
            "docstring); no guess, errors against the simulated ground truth.", "",
            "| bag | what | translation [cm] | rotation [°] | lens [px] / consistency | verdict | wall [s] |",
            "|---|---|---|---|---|---|---|", *lines, "", "`camlidar topics` on the bag:", "", "```",
            topics_out.rstrip(), "```", "", notes(args.out).lstrip("\n") or "## Notes\n"])
        args.out.write_text(text.rstrip() + "\n")


if __name__ == "__main__":
    main()
