"""Does the held-out gate keep the edge search of an unclaimed translation from hurting? (issue #21)

The runs where the search ran in results_trust.md (session 13, no gate): it helped the
straight drives whose rotation was close (KITTI 0009 re-imaged 30.8 -> 0.9 cm, seed 53 32 ->
10 cm) and hurt three already-wrong results (seeds 59, 62, 66: 106 -> 181, 159 -> 257, 92 ->
105 cm). Each run here is ``camlidar calibrate`` at the checkout with no guess on one of
bench_trust's drives (same simulate options); from its log.json: the translation error before
the search, at the move it proposed and in the result, the held-out frames' paired t, and
whether the move was kept.

Run (nothing else heavy at the same time; 4-10 min per run on 2 cores):

    .venv/bin/python benchmarks/bench_edge_translation.py --work /tmp/edge [--only t53 t59 ...]
"""

from __future__ import annotations

import argparse
import datetime
from pathlib import Path

from _runs import edge_cell, git_commit, keep_rows, notes, run_calibrate
from bench_trust import NAMES, SIM, SIM_FRAMES, prepare

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ("t53", "t59", "t62", "t66")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--only", nargs="*", default=list(DEFAULT), choices=NAMES)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results_edge_translation.md")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    rows = keep_rows(args.out, "| ", set(args.only) | {"run", "---"})
    for name in args.only:
        drive, gt = prepare(name, args.work)
        r = run_calibrate(drive, args.work / f"{name}_out", gt)
        what = " ".join(SIM.get(name, ["real drive"]))
        rows.append(f"| {name} | {what} | {r['translation_cm']:.2f} | {r['rotation_deg']:.3f} | "
                    f"{r['reprojection_px']:.2f} | {edge_cell(r['edge'])} | {r['verdict']} | {r['wall_s']:.0f} |")
        rows.sort(key=lambda x: NAMES.index(x.split("|")[1].strip()) if x.split("|")[1].strip() in NAMES else 99)
        lines = [
            "# The edge search of an unclaimed translation, with the held-out gate", "",
            f"{datetime.date.today()}, commit {git_commit(ROOT)}, 2-core CPU box. Command: "
            "`.venv/bin/python benchmarks/bench_edge_translation.py --work DIR`; each row is `camlidar calibrate "
            f"DRIVE --out OUT` (no --init) on bench_trust's drive (simulated: --frames {SIM_FRAMES} and the options "
            "shown).", "",
            "| run | simulate options | translation [cm] | rotation [°] | lens [px] | edge search: before -> proposed, "
            "held-out t, kept | verdict | wall [s] |", "|---|---|---|---|---|---|---|---|", *rows]
        args.out.write_text("\n".join(lines) + "\n" + (notes(args.out) or "\n## Notes\n"))
        print(rows[-1], flush=True)


if __name__ == "__main__":
    main()
