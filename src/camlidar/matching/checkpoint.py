"""The cascade's checkpoint files: writing, reading and building the network from one.

Apart from training so that inference (every ``calibrate`` run with the network matcher)
imports only the model: not the data loaders, the samplers or ``torch.distributed``. A
checkpoint is self-contained: the model config, the weights, the perturbation range the
stage was trained on (the refinement's stage ranges) and its provenance.
"""

from __future__ import annotations

import datetime as _dt
import os
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from camlidar.errors import CamlidarError
from camlidar.matching.model import FlowNet, ModelConfig

if TYPE_CHECKING:
    from camlidar.matching.config import TrainConfig

CKPT_FORMAT = "camlidar-matching-v1"


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except Exception:  # noqa: BLE001 - provenance only
        return "unknown"


def save_checkpoint(path: Path, model: FlowNet, cfg: TrainConfig, step: int, extra: dict[str, Any]) -> None:
    """Atomic write of a self-contained checkpoint (config, weights, range, provenance)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "format": CKPT_FORMAT,
        "name": cfg.name,
        "stage": cfg.stage,
        "model_config": model.cfg.to_dict(),
        "state_dict": model.state_dict(),
        "perturbation": cfg.perturbation.to_dict(),
        "train_config": cfg.to_dict(),
        "provenance": {
            "train_sources": cfg.train_sources,
            "val_sources": cfg.val_sources,
            "steps": step,
            "seed": cfg.seed,
            "commit": git_commit(),
            "torch": torch.__version__,
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "init_from": cfg.init_from,
        },
        **extra,
    }
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The checkpoint's dict, or a CamlidarError saying why the file is not one."""
    path = Path(path)
    if not path.is_file():
        raise CamlidarError(f"{path}: checkpoint not found")
    try:
        ck = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's input
        raise CamlidarError(f"{path}: not a readable checkpoint ({exc.__class__.__name__})") from None
    if not isinstance(ck, dict) or ck.get("format") != CKPT_FORMAT:
        raise CamlidarError(f"{path}: not a camlidar matching checkpoint")
    return ck


def model_from_checkpoint(ck: dict[str, Any]) -> FlowNet:
    """The network a loaded checkpoint describes, with its weights."""
    model = FlowNet(ModelConfig.from_dict(ck["model_config"]))
    model.load_state_dict(ck["state_dict"])
    return model
