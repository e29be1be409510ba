"""Training configuration: a dataclass read from YAML (``camlidar train CONFIG --out DIR``).

Example (configs/stage1.yaml in the repository)::

    name: stage1
    seed: 0
    perturbation: {rotation_deg: 10, translation_m: 0.5, intrinsics_frac: 0.10}
    train_sources:
      - {type: kitti_raw, path: /data/kitti/2011_09_26/2011_09_26_drive_0001_sync, camera: image_02}
    val_sources:
      - {type: kitti_raw, path: ..., frames: "40:50"}   # camlidar.frames' syntax: 40..49
    steps: 4000
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from camlidar.data.yamlfile import read_yaml_mapping
from camlidar.errors import InputError
from camlidar.matching.model import ModelConfig
from camlidar.matching.samples import Augment, Perturbation


@dataclass
class TrainConfig:
    name: str = "stage"
    stage: int = 1
    seed: int = 0
    model: ModelConfig = field(default_factory=ModelConfig)
    perturbation: Perturbation = field(default_factory=Perturbation)
    augment: Augment = field(default_factory=Augment)
    train_sources: list = field(default_factory=list)
    val_sources: list = field(default_factory=list)
    steps: int = 4000
    batch_size: int = 4
    lr: float = 4e-4
    weight_decay: float = 1e-5
    pct_start: float = 0.05
    train_iters: int = 4  # recurrent iterations while training (inference uses model.iters)
    gamma: float = 0.8  # sequence-loss weight gamma^(N - i)
    conf_weight: float = 0.1
    # Cross-entropy of each point's row of the finest correlation volume against the cell it
    # truly falls into: a direct signal that makes the RGB and LiDAR features agree, which the
    # flow loss alone gives only weakly while the features of the two modalities are unrelated.
    match_weight: float = 0.0
    max_flow_loss: float = 400.0  # px: points with a larger error are ignored by the loss (outliers)
    grad_clip: float = 1.0
    log_every: int = 20
    val_every: int = 250
    val_samples: int = 8
    val_crop: tuple[int, int] = (0, 0)  # (0, 0): full frames
    checkpoint_every: int = 250
    num_workers: int = 1
    threads: int = 1
    init_from: str | None = None  # checkpoint starting this stage (fine-tuning); relative to the config

    def to_dict(self) -> dict:
        d = asdict(self)
        d["model"] = self.model.to_dict()
        d["augment"]["crop"] = list(self.augment.crop)
        d["val_crop"] = list(self.val_crop)
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str = "config") -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(where, f"unknown keys {unknown}")
        kw = dict(d)
        if "model" in kw:
            kw["model"] = ModelConfig.from_dict(kw["model"] or {})
        if "perturbation" in kw:
            kw["perturbation"] = _sub(Perturbation, kw["perturbation"], where, "perturbation")
        if "augment" in kw:
            a = dict(kw["augment"] or {})
            if "crop" in a:
                a["crop"] = tuple(int(v) for v in a["crop"])
            kw["augment"] = _sub(Augment, a, where, "augment")
        if "val_crop" in kw:
            kw["val_crop"] = tuple(int(v) for v in kw["val_crop"])
        return cls(**kw)

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        path = Path(path)
        d = read_yaml_mapping(path, "a training config", missing="training config not found")
        cfg = cls.from_dict(d, where=str(path))
        # Relative data paths are relative to the config file, so configs travel with their data.
        for src in cfg.train_sources + cfg.val_sources:
            if not isinstance(src, dict) or "path" not in src:
                raise InputError(path, "every source needs a 'path'")
            p = Path(src["path"])
            if not p.is_absolute():
                src["path"] = str((path.parent / p).resolve())
        if cfg.init_from and not Path(cfg.init_from).is_absolute():
            cfg.init_from = str((path.parent / cfg.init_from).resolve())
        if not cfg.train_sources:
            raise InputError(path, "no train_sources")
        return cfg


def _sub(cls, d, where: str, key: str):
    d = d or {}
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise InputError(where, f"unknown keys in '{key}': {unknown}")
    return cls(**d)
