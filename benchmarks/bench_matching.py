"""Speed of the correspondence network on this machine: inference per frame, training steps per second.

    .venv/bin/python benchmarks/bench_matching.py [--threads 2] [--weights src/camlidar/weights/stage1.pt]

Prints a table: parameter count, inference seconds per 1242x375 frame (encoding + network,
6 iterations), training seconds per step (batch 4 of 384x192 crops, 4 iterations, forward +
backward + Adam) and sample-generation seconds per sample. Uses the shared KITTI frames
when present, else a synthetic frame of the same size. Timings on a shared machine vary
with its load: the load average is printed with them, and so is the CPU time the process
used (with one thread, about the wall time the same work takes on an idle core).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch

from camlidar.data.calibration import Calibration
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import make_pose
from camlidar.matching.checkpoint import load_checkpoint, model_from_checkpoint
from camlidar.matching.config import TrainConfig
from camlidar.matching.datasets import load_source
from camlidar.matching.infer import predict_correspondences
from camlidar.matching.model import FlowNet, ModelConfig, count_parameters
from camlidar.matching.samples import Augment, Perturbation, make_sample
from camlidar.matching.train import collate, flow_loss

KITTI = Path(__file__).resolve().parents[1].parent / "shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync"


def frame():
    if KITTI.is_dir():
        f = load_source({"type": "kitti_raw", "path": str(KITTI), "frames": "0"})[0]
        return f.image, f.points_cam, f.camera, "KITTI frame 0"
    rng = np.random.default_rng(0)
    cam = Camera(721.5, 721.5, 609.6, 172.9, width=1242, height=375)
    pts = rng.uniform([-20, -3, 3], [20, 2, 60], (25000, 3))
    img = rng.integers(0, 255, (375, 1242, 3)).astype(np.uint8)
    return img, pts, cam, "synthetic frame"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights", type=str, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.weights:
        model = model_from_checkpoint(load_checkpoint(args.weights))
    else:
        model = FlowNet(ModelConfig())
    img, pts, cam, what = frame()
    calib = Calibration(cam, make_pose(np.eye(3), np.zeros(3)))
    rows = [("parameters", f"{count_parameters(model):,}"), ("data", what), ("torch threads", str(args.threads))]

    predict_correspondences(model, img, pts, calib)  # warm-up
    t, c = time.perf_counter(), time.process_time()
    for _ in range(args.repeats):
        p3, uv, conf = predict_correspondences(model, img, pts, calib)
    it = model.cfg.iters
    rows.append((f"inference s/frame (1242x375, {it} it.), wall", f"{(time.perf_counter() - t) / args.repeats:.3f}"))
    rows.append((f"inference s/frame (1242x375, {it} it.), CPU", f"{(time.process_time() - c) / args.repeats:.3f}"))
    rows.append(("correspondences per frame", str(len(p3))))

    cfg = TrainConfig()
    rng = np.random.default_rng(0)
    aug = Augment(crop=(384, 192))
    t = time.perf_counter()
    samples = [make_sample(rng, img, pts, cam, Perturbation(), aug) for _ in range(8)]
    rows.append(("sample generation s/sample", f"{(time.perf_counter() - t) / 8:.3f}"))
    batch = collate(samples[:4])
    model.train()
    opt = torch.optim.AdamW(model.parameters(), 1e-4)

    def step():
        flows, log_b = model(batch["rgb"], batch["lidar"], iters=cfg.train_iters)
        loss, _ = flow_loss(flows, log_b, batch, cfg.gamma, cfg.conf_weight, cfg.max_flow_loss)
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()
    t, c = time.perf_counter(), time.process_time()
    n = max(3, args.repeats)
    for _ in range(n):
        step()
    dt = (time.perf_counter() - t) / n
    rows.append(("training s/step (batch 4, 384x192, 4 it.), wall", f"{dt:.3f}"))
    rows.append(("training s/step, CPU", f"{(time.process_time() - c) / n:.3f}"))
    rows.append(("training steps/s (wall)", f"{1.0 / dt:.2f}"))
    rows.append(("load average (1 min)", f"{os.getloadavg()[0]:.2f}"))
    w = max(len(r[0]) for r in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")


if __name__ == "__main__":
    main()
