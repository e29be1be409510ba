"""`camlidar calibrate` with no guess on every real drive with ground truth, and on simulated
drives with large lever arms (issue #21, item 4).

Real (``../shared/data``; the day's calibration files are the ground truth, read here only):
KITTI 2011-09-26 drive 0000 (50 frames, 7 m in traffic), drive 0009 rectified (51 frames, 55 m
at 11 m/s) and drive 0009 re-imaged through KITTI's own raw lens (``camlidar reimage
--distortion`` with camera 02's D_02, the focal length chosen to fill the image). Simulated:
straight and turning drives with the ``roof`` (1.0 m) and ``van`` (1.48 m) rigs. Per run: the
errors, what SfM registered and the focal length it found, which translation components the
initialization claimed, what the edge search of the rest did (translation error before it
and at its move, the held-out frames' paired t, kept or undone), the verdict, wall time and
peak memory (the run's own ru_maxrss), and where the result draws the LiDAR points on the
images against the truth (median / 90th percentile over five scans' points in the image,
``_runs.points_error``): what a user overlaying the two sees. Rows go to
``benchmarks/results_real.md`` after every run (rows of drives not run again are kept; hand
notes below "## Notes" too).

Run (nothing else heavy at the same time; 5-12 min per drive on 2 cores):

    .venv/bin/python benchmarks/bench_real.py --work /tmp/real [--only k0000 k0009 ...] [--frames 30]

With ``--camera-given`` each drive's true camera is given alone (``--init CAMERA.yaml``, the
camera held, the extrinsic found for it): what a user with a target calibration of the camera
gets. Rows go to ``benchmarks/results_real_camera.md``.
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
from pathlib import Path

from _runs import CAMLIDAR, edge_cell, git_commit, keep_rows, notes, run_calibrate

from camlidar.data.calibration import Calibration
from camlidar.data.kitti import load_ground_truth

ROOT = Path(__file__).resolve().parents[1]
DAY = ROOT.parent / "shared/data/kitti_raw/2011_09_26"
KITTI_D02 = "-0.3691481,0.1968681,0.001353473,0.0005677587,-0.06770705"  # calib_cam_to_cam.txt, D_02
SIM = {  # name: (trajectory, rig, seed)
    "s41": ("straight", "roof", 41), "s42": ("turns", "roof", 42),
    "s43": ("straight", "van", 43), "s44": ("scurve", "van", 44),
}
NAMES = ("k0000", "k0009", "k0009-lens", *SIM)
HEADER = ("drive", "what", "translation [cm]", "rotation [°]", "lens [px]", "LiDAR points [px]", "SfM registered",
          "SfM fx / cx / cy [px]", "translation claimed (camera axes)", "edge search of the rest", "verdict",
          "wall [s]", "peak RSS [MB]")


def prepare(name: str, work: Path, frames: int) -> tuple[Path, Calibration, str]:
    """The drive folder, its ground truth and a description."""
    gt_kitti = f"kitti:{DAY}:image_02"
    if name == "k0000":
        return DAY / "2011_09_26_drive_0000_sync", load_ground_truth(gt_kitti), "KITTI 0000, rectified"
    if name == "k0009":
        return DAY / "2011_09_26_drive_0009_sync", load_ground_truth(gt_kitti), "KITTI 0009, rectified"
    if name == "k0009-lens":
        out = work / "k0009_lens"
        if not (out / "ground_truth.yaml").is_file():
            subprocess.run([CAMLIDAR, "reimage", str(DAY / "2011_09_26_drive_0009_sync"), "--ground-truth", gt_kitti,
                            "--distortion", KITTI_D02, "--out", str(out), "--force"], check=True)
        return out, Calibration.load(out / "ground_truth.yaml"), "KITTI 0009, re-imaged (KITTI raw lens D_02)"
    traj, rig, seed = SIM[name]
    out = work / name
    if not (out / "ground_truth.yaml").is_file():
        subprocess.run([CAMLIDAR, "simulate", str(out), "--frames", str(frames), "--seed", str(seed),
                        "--trajectory", traj, "--rig", rig, "--force"], check=True)
    gt = Calibration.load(out / "ground_truth.yaml")
    arm = float((gt.T_cam_lidar[:3, 3] ** 2).sum() ** 0.5)
    return out, gt, f"sim {traj}, {rig} rig ({arm:.2f} m), kitti lens, seed {seed}"


def diag_drives(doc: str, default: list[str], columns: list[str]):
    """What the diag_*.py scripts share: ``--work DIR --only NAME ...``, a Markdown table's head
    with ``columns``, then (name, drive folder, ground truth) for each drive asked for."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--work", required=True, help="bench_real.py's work folder")
    ap.add_argument("--only", nargs="+", default=default)
    a = ap.parse_args()
    print("| " + " | ".join(columns) + " |\n|" + "---|" * len(columns))
    for name in a.only:
        root, gt, _ = prepare(name, Path(a.work), 30)
        yield name, root, gt


def row(name: str, what: str, r: dict) -> str:
    init = r["log"]["initialization"]
    sfm = init.get("sfm", {})
    st = init.get("structure", {})
    claimed = st.get("translation_claimed")
    claim = "".join("xyz"[i] for i, c in enumerate(claimed) if c) if claimed is not None else "-"
    c = sfm.get("camera") or {}
    lens = "-" if "fx" not in c else f"{c['fx']:.0f} / {c['cx']:.0f} / {c['cy']:.0f}"
    return (f"| {name} | {what} | {r['translation_cm']:.2f} | {r['rotation_deg']:.3f} | {r['reprojection_px']:.2f} | "
            f"{r['points_px']:.2f} / {r['points_p90_px']:.2f} | {sfm.get('registered', '-')}/{sfm.get('input_frames', '-')} | "
            f"{lens} | {claim or 'none'} | {edge_cell(r['edge'])} | {r['verdict']} | {r['wall_s']:.0f} | "
            f"{r['peak_mb']:.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--only", nargs="*", default=list(NAMES), choices=NAMES)
    ap.add_argument("--frames", type=int, default=30, help="frames of the simulated drives")
    ap.add_argument("--camera-given", action="store_true", help="give each drive's true camera alone (--init)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.out is None:
        args.out = ROOT / ("benchmarks/results_real_camera.md" if args.camera_given else "benchmarks/results_real.md")
    rows = keep_rows(args.out, "| ", set(args.only) | {"drive", "---"}, cells=len(HEADER))
    for name in args.only:
        drive, gt, what = prepare(name, args.work, args.frames)
        extra, out = [], args.work / "runs" / name
        if args.camera_given:
            given = args.work / f"{name}_camera.yaml"
            Calibration(gt.camera, None).save(given)
            extra, out = ["--init", str(given)], args.work / "runs" / f"{name}-camera"
        r = run_calibrate(drive, out, gt, extra)
        rows.append(row(name, what, r))
        print(rows[-1], flush=True)  # before the sort, which puts rows kept from the file after it
        rows.sort(key=lambda x: NAMES.index(x.split("|")[1].strip()) if x.split("|")[1].strip() in NAMES else 99)
        write(args, rows)


def write(args, rows: list[str]) -> None:
    given = args.camera_given
    lines = [
        ("# calibrate with the true camera given alone" if given else
         "# calibrate with no guess") + " on real drives and on simulated drives with large lever arms",
        "",
        f"{datetime.date.today()}, commit {git_commit(ROOT)}, 2-core CPU box. Command: "
        f"`.venv/bin/python benchmarks/bench_real.py --work DIR --frames {args.frames}"
        + (" --camera-given" if given else "") + "`; each row is `camlidar calibrate DRIVE --out OUT"
        + (" --init CAMERA.yaml` (the true camera alone: held, the extrinsic found for it)" if given else
           "` (no --init)") + ", errors against the ground truth.",
        "",
        "| " + " | ".join(HEADER) + " |",
        "|" + "---|" * len(HEADER),
        *rows,
    ]
    args.out.write_text("\n".join(lines) + "\n" + notes(args.out))


if __name__ == "__main__":
    main()
