"""Copy trained cascade checkpoints into the package and their logs into docs/training/.

    .venv/bin/python scripts/ship_weights.py [RUNS_DIR=runs/cascade]

For each RUNS_DIR/stageN/ with a best.pt (lowest validation EPE): writes
src/camlidar/weights/stageN.pt (weights, configuration, perturbation range, provenance; no
optimizer state) and docs/training/stageN_{train.csv,val.csv,curves.png}, and prints each
stage's last training and validation EPE.
"""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

import torch

from camlidar.matching.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[1]


def last_row(path: Path) -> dict:
    if not path.is_file():
        return {}
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return rows[-1] if rows else {}


def main() -> None:
    runs = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "runs" / "cascade"
    wdir = REPO / "src" / "camlidar" / "weights"
    ddir = REPO / "docs" / "training"
    wdir.mkdir(parents=True, exist_ok=True)
    ddir.mkdir(parents=True, exist_ok=True)
    for stage_dir in sorted(runs.glob("stage*")):
        best = stage_dir / "best.pt"
        if not best.is_file():
            continue
        ck = load_checkpoint(best)
        for key in ("optimizer", "scheduler"):
            ck.pop(key, None)
        last = load_checkpoint(stage_dir / "last.pt") if (stage_dir / "last.pt").is_file() else {}
        ck["provenance"]["steps_trained_in_run"] = int(last.get("step", ck["provenance"]["steps"]))
        tmp = wdir / f".{stage_dir.name}.pt.tmp"
        torch.save(ck, tmp)
        tmp.replace(wdir / f"{stage_dir.name}.pt")
        for name in ("train.csv", "val.csv", "curves.png"):
            if (stage_dir / name).is_file():
                shutil.copyfile(stage_dir / name, ddir / f"{stage_dir.name}_{name}")
        tr, va = last_row(stage_dir / "train.csv"), last_row(stage_dir / "val.csv")
        best_val = float(ck.get("best_val", float("nan")))
        print(f"{stage_dir.name}: best.pt from step {ck['provenance']['steps']} (val EPE {best_val:.3f} px); "
              f"last train EPE {float(tr.get('epe', 'nan')):.3f} px at step {tr.get('step')}; "
              f"last val EPE {float(va.get('epe', 'nan')):.3f} px (median {float(va.get('epe_median', 'nan')):.3f}, "
              f"initial {float(va.get('init_epe', 'nan')):.3f}) at step {va.get('step')}")


if __name__ == "__main__":
    main()
