"""Accuracy of the shipped cascade stages on held-out real frames.

    .venv/bin/python benchmarks/eval_matching.py [--samples 16] [--crop 0 0]

For each stage in src/camlidar/weights/: a fixed set of samples (seed 999) from the
validation sources of configs/stageN.yaml, perturbed with the stage's own range (synthetic
lenses included), full frames by default. Prints per stage the initial error, the EPE after
the network (mean, median, share < 1 px / < 3 px) and the mean EPE of the half of the
matches the network is most confident about (does the confidence rank matches?).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from camlidar.matching.config import TrainConfig
from camlidar.matching.datasets import load_sources
from camlidar.matching.infer import load_cascade
from camlidar.matching.model import sample_at
from camlidar.matching.train import make_val_batches

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--crop", type=int, nargs=2, default=(0, 0))
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"{'stage':<7}{'range':<26}{'init px':>9}{'EPE':>8}{'median':>8}{'<1px':>7}{'<3px':>7}{'top50% EPE':>12}")
    for st in load_cascade():
        cfg = TrainConfig.load(REPO / "configs" / f"stage{st.stage}.yaml")
        cfg.val_samples, cfg.val_crop = args.samples, tuple(args.crop)
        frames, _ = load_sources(cfg.val_sources)
        errs, inits, confs = [], [], []
        with torch.no_grad():
            for b in make_val_batches(cfg, frames):
                flows, log_b = st.model(b["rgb"], b["lidar"])
                h, w = b["rgb"].shape[-2:]
                m = b["mask"][0]
                errs.append((sample_at(flows[-1], b["uv"], w, h) - b["flow"]).norm(dim=-1)[0][m].numpy())
                inits.append(b["flow"].norm(dim=-1)[0][m].numpy())
                confs.append(-sample_at(log_b, b["uv"], w, h)[0, :, 0][m].numpy())
        e, i0, c = np.concatenate(errs), np.concatenate(inits), np.concatenate(confs)
        top = e[c >= np.median(c)]
        p = st.perturbation
        rng = f"{p['rotation_deg']}deg/{p['translation_m']}m/{100 * p['intrinsics_frac']:.0f}%"
        print(f"{st.stage:<7}{rng:<26}{i0.mean():>9.2f}{e.mean():>8.2f}{np.median(e):>8.2f}"
              f"{(e < 1).mean():>7.3f}{(e < 3).mean():>7.3f}{top.mean():>12.2f}")


if __name__ == "__main__":
    main()
