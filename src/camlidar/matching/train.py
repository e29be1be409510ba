"""Training loop for one cascade stage: CPU or CUDA, one process or DDP under torchrun.

``camlidar train CONFIG --out DIR`` runs :func:`train`. Under ``torchrun --nproc_per_node=N``
(WORLD_SIZE > 1 in the environment) every rank draws its own samples (seed + rank) and
DistributedDataParallel averages the gradients (gloo on CPU, NCCL on CUDA); rank 0
validates, logs ``train.csv`` / ``val.csv`` / ``curves.png`` and writes the checkpoints
``last.pt`` (every ``checkpoint_every`` steps) and ``best.pt`` (lowest validation EPE).
"""

from __future__ import annotations

import csv
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F  # noqa: N812 - the usual alias
import yaml
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, IterableDataset

from camlidar.errors import CamlidarError
from camlidar.matching.checkpoint import load_checkpoint, save_checkpoint
from camlidar.matching.config import TrainConfig
from camlidar.matching.datasets import CachedFrame, load_sources
from camlidar.matching.model import FlowNet, count_parameters, load_widening, sample_at
from camlidar.matching.samples import Augment, Perturbation, Sample, make_sample


# ---------------------------------------------------------------------------- data
class SampleStream(IterableDataset):
    """Endless random samples from cached frames (each worker/rank with its own seed)."""

    def __init__(self, frames: list[CachedFrame], probs: np.ndarray, pert: Perturbation, aug: Augment,
                 fourier_levels: int, seed: int):
        self.frames, self.probs, self.pert, self.aug = frames, probs, pert, aug
        self.fourier_levels, self.seed = fourier_levels, seed

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        wid = info.id if info is not None else 0
        rng = np.random.default_rng([self.seed, wid])
        while True:
            f = self.frames[int(rng.choice(len(self.frames), p=self.probs))]
            yield make_sample(rng, f.image, f.points_cam, f.camera, self.pert, self.aug, self.fourier_levels)


def collate(samples: list[Sample], multiple: int = 16) -> dict[str, torch.Tensor]:
    """Stack samples, zero-padding images to a common size that is a multiple of 16."""
    h = max(s.rgb.shape[1] for s in samples)
    w = max(s.rgb.shape[2] for s in samples)
    h, w = -(-h // multiple) * multiple, -(-w // multiple) * multiple
    b = len(samples)
    rgb = torch.zeros(b, 3, h, w)
    lid = torch.zeros(b, samples[0].lidar.shape[0], h, w)
    for i, s in enumerate(samples):
        rgb[i, :, : s.rgb.shape[1], : s.rgb.shape[2]] = torch.from_numpy(s.rgb)
        lid[i, :, : s.lidar.shape[1], : s.lidar.shape[2]] = torch.from_numpy(s.lidar)
    return {
        "rgb": rgb,
        "lidar": lid,
        "uv": torch.from_numpy(np.stack([s.uv for s in samples])),
        "flow": torch.from_numpy(np.stack([s.flow for s in samples])),
        "mask": torch.from_numpy(np.stack([s.mask for s in samples])),
    }


# ---------------------------------------------------------------------------- loss
def match_loss(corr0: torch.Tensor, batch, stride: int = 8, max_points: int = 1000) -> torch.Tensor:
    """Mean cross-entropy of the LiDAR cells' correlation rows against the true RGB cells.

    ``corr0`` (B*h*w, 1, h, w): the finest all-pairs volume (LiDAR cell -> RGB cells).
    """
    hh, ww = corr0.shape[-2:]
    b = batch["uv"].shape[0]
    vol = corr0.reshape(b, hh * ww, hh * ww)
    uv, gt, mask = batch["uv"][:, :max_points], batch["flow"][:, :max_points], batch["mask"][:, :max_points]
    qx = torch.floor((uv[..., 0] + 0.5) / stride).long().clamp(0, ww - 1)
    qy = torch.floor((uv[..., 1] + 0.5) / stride).long().clamp(0, hh - 1)
    tgt = uv + gt
    tx = torch.floor((tgt[..., 0] + 0.5) / stride).long()
    ty = torch.floor((tgt[..., 1] + 0.5) / stride).long()
    ok = mask & (tx >= 0) & (tx < ww) & (ty >= 0) & (ty < hh)
    rows = torch.gather(vol, 1, (qy * ww + qx)[..., None].expand(-1, -1, hh * ww))  # (B,M,hw)
    target = (ty.clamp(0, hh - 1) * ww + tx.clamp(0, ww - 1))
    ce = F.cross_entropy(rows.reshape(-1, hh * ww), target.reshape(-1), reduction="none").reshape(b, -1)
    m = ok.float()
    return (ce * m).sum() / m.sum().clamp(min=1.0)


def flow_loss(flows, log_b, batch, gamma: float, conf_weight: float, max_flow: float):
    """Sequence L1 loss (weights gamma^(N-1-i)) on valid points + Laplace NLL for the scale b.

    Returns (loss, metrics dict with epe etc. of the last iteration).
    """
    h, w = batch["rgb"].shape[-2:]
    uv, gt = batch["uv"], batch["flow"]
    mask = batch["mask"] & (gt.norm(dim=-1) < max_flow)
    m = mask.float()
    denom = m.sum().clamp(min=1.0)
    n = len(flows)
    loss = torch.zeros((), device=gt.device)
    pred = None
    for i, f in enumerate(flows):
        pred = sample_at(f, uv, w, h)
        l1 = (pred - gt).abs().sum(-1)
        loss = loss + gamma ** (n - 1 - i) * (l1 * m).sum() / denom
    epe = (pred - gt).norm(dim=-1)
    lb = sample_at(log_b, uv, w, h)[..., 0].clamp(-4.0, 6.0)
    nll = epe.detach() / torch.exp(lb) + lb
    loss = loss + conf_weight * (nll * m).sum() / denom
    with torch.no_grad():
        e = epe[mask]
        metrics = {
            "loss": float(loss),
            "epe": float(e.mean()) if e.numel() else math.nan,
            "epe_median": float(e.median()) if e.numel() else math.nan,
            "px1": float((e < 1).float().mean()) if e.numel() else math.nan,
            "px3": float((e < 3).float().mean()) if e.numel() else math.nan,
            "init_epe": float(gt.norm(dim=-1)[mask].mean()) if e.numel() else math.nan,
        }
    return loss, metrics


# ---------------------------------------------------------------------------- logging
def _append_csv(path: Path, row: dict) -> None:
    new = not path.is_file()
    with path.open("a", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(row))
        if new:
            wr.writeheader()
        wr.writerow(row)


def plot_curves(out: Path) -> None:
    """curves.png from train.csv and val.csv (loss and EPE against steps)."""
    import matplotlib  # deferred: ~0.5 s to import, for this one figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def read(p: Path) -> dict[str, np.ndarray]:
        if not p.is_file():
            return {}
        with p.open() as fh:
            rows = list(csv.DictReader(fh))
        if not rows:
            return {}
        return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}

    tr, va = read(out / "train.csv"), read(out / "val.csv")
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    if tr:
        ax[0].plot(tr["step"], tr["loss"], label="train loss")
        ax[1].plot(tr["step"], tr["epe"], label="train EPE", alpha=0.7)
        ax[1].plot(tr["step"], tr["init_epe"], label="train initial error", alpha=0.4, ls=":")
    if va:
        ax[1].plot(va["step"], va["epe"], "o-", label="val EPE")
        ax[1].plot(va["step"], va["epe_median"], "s--", label="val median EPE")
        ax[1].plot(va["step"], va["init_epe"], "k:", label="val initial error")
    ax[0].set_yscale("log")
    ax[1].set_yscale("log")
    for a in ax:
        a.set_xlabel("step")
        a.grid(alpha=0.3)
        a.legend()
    ax[0].set_ylabel("loss")
    ax[1].set_ylabel("end-point error (px)")
    fig.suptitle(out.name)
    fig.tight_layout()
    tmp = out / ".curves.tmp.png"
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, out / "curves.png")


# ---------------------------------------------------------------------------- validation
def make_val_batches(cfg: TrainConfig, frames: list[CachedFrame]) -> list[dict]:
    """A fixed validation set (fixed seed), one frame per batch (full frames differ in size)."""
    if not frames:
        return []
    rng = np.random.default_rng([cfg.seed, 999])
    aug = Augment(**{**cfg.augment.__dict__, "crop": cfg.val_crop, "mirror_prob": 0.0, "color_jitter": 0.0,
                     "gray_prob": 0.0, "max_points": 5000})
    out = []
    for i in range(cfg.val_samples):
        f = frames[(i * len(frames)) // cfg.val_samples]  # spread over all validation sources
        s = make_sample(rng, f.image, f.points_cam, f.camera, cfg.perturbation, aug, cfg.model.fourier_levels)
        out.append(collate([s]))
    return out


@torch.no_grad()
def validate(model: FlowNet, batches: list[dict], cfg: TrainConfig, device) -> dict:
    model.eval()
    errs, inits = [], []
    for b in batches:
        b = {k: v.to(device) for k, v in b.items()}
        flows, _ = model(b["rgb"], b["lidar"])
        h, w = b["rgb"].shape[-2:]
        pred = sample_at(flows[-1], b["uv"], w, h)
        e = (pred - b["flow"]).norm(dim=-1)[b["mask"]]
        errs.append(e.cpu())
        inits.append(b["flow"].norm(dim=-1)[b["mask"]].cpu())
    model.train()
    e = torch.cat(errs)
    return {"epe": float(e.mean()), "epe_median": float(e.median()), "px1": float((e < 1).float().mean()),
            "px3": float((e < 3).float().mean()), "init_epe": float(torch.cat(inits).mean())}


# ---------------------------------------------------------------------------- training
@dataclass
class _Ranks:
    """This process's place in a torchrun job (one process: world 1, rank 0)."""

    world: int
    rank: int
    local: int
    device: torch.device

    @property
    def distributed(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _start_process(device: str, threads: int) -> _Ranks:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device == "cuda" and not torch.cuda.is_available():
        raise CamlidarError("--device cuda: no CUDA device is available")
    if world > 1:
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    dev = torch.device(f"cuda:{local}" if device == "cuda" else "cpu")
    if device == "cuda":
        torch.cuda.set_device(dev)
    torch.set_num_threads(max(1, threads))
    return _Ranks(world, rank, local, dev)


def _prepare_output(out: Path, cfg: TrainConfig, resume: str | Path | None, force: bool) -> None:
    if out.exists() and any(out.iterdir()) and resume is None and not force:
        raise CamlidarError(f"{out}: output folder is not empty (use --force, or --resume a checkpoint)")
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    if resume is None:
        for name in ("train.csv", "val.csv"):
            (out / name).unlink(missing_ok=True)


def _model_and_optimizer(cfg: TrainConfig, resume: str | Path | None, dev: torch.device):
    """(model, optimizer, schedule, first step, best validation EPE so far), resumed or fresh."""
    model = FlowNet(cfg.model)
    start = 0
    best = math.inf
    ck = None
    if resume is not None:
        ck = load_checkpoint(resume)
        model.load_state_dict(ck["state_dict"])
        start = int(ck.get("step", 0))
        best = float(ck.get("best_val", math.inf))
    elif cfg.init_from:
        init = load_checkpoint(cfg.init_from)
        load_widening(model, init["state_dict"])
    model.to(dev)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps + 1,
                                                pct_start=cfg.pct_start, anneal_strategy="cos")
    if ck is not None and "optimizer" in ck:
        opt.load_state_dict(ck["optimizer"])
        if int(ck.get("train_config", {}).get("steps", -1)) == cfg.steps:
            sched.load_state_dict(ck["scheduler"])
        else:  # the run was extended or shortened: follow the new schedule from the resume step
            with warnings.catch_warnings():  # stepping the schedule alone is intended here
                warnings.simplefilter("ignore", UserWarning)
                for _ in range(min(start, cfg.steps)):
                    sched.step()
    return model, opt, sched, start, best


def _progress_bar(cfg: TrainConfig, start: int, end: int) -> tuple[Progress, int]:
    progress = Progress(TextColumn(f"[{cfg.name}]"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                        TextColumn("{task.fields[info]}"), TimeRemainingColumn())
    progress.start()
    return progress, progress.add_task("train", total=end, completed=start, info="")


def _train_step(net, model: FlowNet, batch: dict, cfg: TrainConfig, opt, sched, dev: torch.device) -> dict:
    """One optimisation step on a batch; its metrics (loss, EPE, ..., seconds)."""
    batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
    ts = time.time()
    flows, log_b = net(batch["rgb"], batch["lidar"], iters=cfg.train_iters)
    loss, met = flow_loss(flows, log_b, batch, cfg.gamma, cfg.conf_weight, cfg.max_flow_loss)
    if cfg.match_weight > 0:
        ml = match_loss(model.corr0, batch)
        loss = loss + cfg.match_weight * ml
        met["match"] = float(ml.detach())
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
    opt.step()
    sched.step()
    met["step_s"] = time.time() - ts
    return met


def _log_train(out: Path, cfg: TrainConfig, step: int, elapsed: float, lr: float, acc: list[dict],
               echo: bool) -> None:
    """train.csv's row: the mean of each metric over the steps since the last row."""
    row = {"step": step, "elapsed_s": round(elapsed, 1), "lr": lr}
    for k in ("loss", "epe", "epe_median", "px1", "px3", "init_epe", "step_s", "match"):
        if k in acc[0]:
            row[k] = float(np.nanmean([a[k] for a in acc]))
    _append_csv(out / "train.csv", row)
    if echo:
        print(f"[{cfg.name}] step {step} loss {row['loss']:.4f} epe {row['epe']:.3f}px "
              f"(init {row['init_epe']:.3f}px" + (f", match {row['match']:.3f}" if "match" in row else "")
              + f", {row['step_s']:.2f} s/step)", flush=True)


def _validate_and_keep_best(model: FlowNet, batches: list[dict], cfg: TrainConfig, dev: torch.device, out: Path,
                            step: int, best: float, say) -> float:
    """val.csv's row; best.pt when the validation EPE is the lowest so far. Returns the best EPE."""
    v = validate(model, batches, cfg, dev)
    _append_csv(out / "val.csv", {"step": step, **v})
    if say is not None:
        say(f"[{cfg.name}] step {step} val epe {v['epe']:.3f}px median {v['epe_median']:.3f}px")
    if v["epe"] < best:
        best = v["epe"]
        save_checkpoint(out / "best.pt", model, cfg, step, {"best_val": best, "val": v})
    return best


def train(cfg: TrainConfig, out: str | Path, resume: str | Path | None = None, device: str = "cpu",
          force: bool = False, max_steps: int | None = None, quiet: bool = False) -> dict:
    """Train one stage; returns the final metrics. ``max_steps`` stops early (tests)."""
    out = Path(out)
    ranks = _start_process(device, cfg.threads)
    main, dev = ranks.main, ranks.device
    if main:
        _prepare_output(out, cfg, resume, force)
    frames, probs = load_sources(cfg.train_sources)
    val_frames, _ = load_sources(cfg.val_sources) if (cfg.val_sources and main) else ([], None)
    model, opt, sched, start, best = _model_and_optimizer(cfg, resume, dev)
    net = model
    if ranks.distributed:
        net = DistributedDataParallel(model, device_ids=[ranks.local] if device == "cuda" else None)

    # Each rank (and resume point) gets its own sample stream.
    stream = SampleStream(frames, probs, cfg.perturbation, cfg.augment, cfg.model.fourier_levels,
                          seed=cfg.seed * 1_000_003 + ranks.rank * 7919 + start)
    loader = DataLoader(stream, batch_size=cfg.batch_size, collate_fn=collate, num_workers=cfg.num_workers,
                        persistent_workers=cfg.num_workers > 0, prefetch_factor=2 if cfg.num_workers > 0 else None)
    val_batches = make_val_batches(cfg, val_frames) if main else []
    if main and not quiet:
        print(f"[{cfg.name}] {len(frames)} training frames, {len(val_frames)} validation frames, "
              f"{count_parameters(model)} parameters, world size {ranks.world}, device {dev}", flush=True)

    end = min(cfg.steps, max_steps if max_steps is not None else cfg.steps)
    t0 = time.time()
    last_metrics: dict = {}
    acc: list[dict] = []
    progress, task = _progress_bar(cfg, start, end) if main and not quiet and sys.stdout.isatty() else (None, 0)
    say = None if quiet else (progress.console.print if progress else print)
    it = iter(loader)
    step = start
    try:
        while step < end:
            met = _train_step(net, model, next(it), cfg, opt, sched, dev)
            step += 1
            acc.append(met)
            last_metrics = met
            if progress is not None:
                progress.update(task, completed=step, info=f"loss {met['loss']:.3f} epe {met['epe']:.2f}px")
            if main and (step % cfg.log_every == 0 or step == end):
                _log_train(out, cfg, step, time.time() - t0, sched.get_last_lr()[0], acc,
                           echo=progress is None and not quiet)
                acc = []
            if main and val_batches and (step % cfg.val_every == 0 or step == end):
                best = _validate_and_keep_best(model, val_batches, cfg, dev, out, step, best, say)
            if main and (step % cfg.checkpoint_every == 0 or step == end):
                save_checkpoint(out / "last.pt", model, cfg, step,
                                {"step": step, "best_val": best, "optimizer": opt.state_dict(),
                                 "scheduler": sched.state_dict()})
                plot_curves(out)
            if ranks.distributed and val_batches is not None and step % cfg.val_every == 0:
                dist.barrier()
    finally:
        if progress is not None:
            progress.stop()
        if ranks.distributed:
            dist.destroy_process_group()
    if main and not (out / "best.pt").exists():
        save_checkpoint(out / "best.pt", model, cfg, step, {"best_val": best})
    return {"step": step, "best_val": best, **last_metrics}
