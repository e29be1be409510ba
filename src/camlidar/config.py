"""One settings tree for ``camlidar calibrate``: every choice the job makes, saved with its results.

``CalibrateConfig`` holds one sub-config per component (initialization, matcher, refinement);
the pipeline reads nothing else, so ``log.json``'s ``config`` section is a complete record of
a run and ``calibrate --config FILE`` (YAML or JSON, any subset of keys) repeats it. Defaults
carry the measured reasons they were chosen.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import yaml

from camlidar.errors import InputError

MATCHERS = ("network", "edges")
FEATURES = ("auto", "xfeat", "sift")  # InitConfig.features (camlidar.init.learned.FEATURES)


@dataclass
class InitConfig:
    """The initialization without a guess (:func:`camlidar.init.initialize.initialize`)."""

    # On the simulated drives 20 is better on average than 15; on the real KITTI drive its SfM
    # model agrees with the LiDAR's motion over no run of frames, which initialize detects and
    # answers with SfM on 15 (benchmarks/results_calibrate.md, session 7).
    n_frames: int = 20
    # The surface adjustment on tracks over every frame between the SfM frames, with sliding
    # tracks left out: principal point within 5 px on 6 of 6 simulated drives instead of 4
    # (benchmarks/results_init.md, session 10); ~110 s more per drive.
    dense_tracks: bool = True
    max_image_size: int = 1600
    max_range: float = 100.0  # m, LiDAR points farther away are dropped for the odometry
    # Bring every scan to its image's time along the LiDAR odometry (camlidar.init.motion),
    # where the points' times are known; False: use the scans as recorded (for comparison).
    motion_compensation: bool = True
    verbose: bool = False  # COLMAP's own log on the terminal
    # The SfM's image features: "sift" (COLMAP's), "xfeat" (XFeat + LighterGlue,
    # camlidar.init.learned; a learned run that registers too few frames is redone with SIFT)
    # or "auto": XFeat when its package is installed, else SIFT. SIFT by default: on the real
    # KITTI drives both register 20 of 20 frames and neither finds the intrinsics better on
    # both (focal length +6 / -25 % with SIFT, +10 / +3 % with XFeat, drives 0009 / 0000:
    # benchmarks/results_sfm_features.md), and XFeat's keypoints are 3x less precise (median
    # epipolar residual 0.64 px vs 0.20 px).
    features: str = "sift"

    def validate(self, source: str = "config") -> None:
        if self.features not in FEATURES:
            raise InputError(source, f"init.features (--features) must be one of {', '.join(FEATURES)}, "
                             f"got '{self.features}'")
        if self.n_frames < 3:
            raise InputError(source, "init.n_frames must be >= 3")


@dataclass
class MatcherConfig:
    """Where the refinement's correspondences come from (:func:`camlidar.predictors.get_predictor`)."""

    # "network": the learned cascade; "edges": LiDAR contours matched to image edges
    # (camlidar.matching.edges), no weights needed.
    kind: str = "network"
    weights: str | None = None  # folder of cascade checkpoints (stage*.pt); None: the shipped ones
    device: str = "cpu"


@dataclass
class RefineConfig:
    """The coupled refinement (:class:`camlidar.refinement.Refinement`)."""

    n_total: int = 11
    n_intr: int = 5
    pp_prior_sigma_px: float | None = 20.0
    loss_scale_px: float = 2.0
    max_points_per_frame: int = 3000
    seed: int = 0
    # Early stop once the extrinsic stops moving (after the intrinsics are fixed).
    converge_rot_deg: float = 0.005
    converge_trans_m: float = 0.001
    # Refuse updates that lower the edge alignment by more than this fraction. Not 0.5 % as
    # before session 7: from initializations within 0.2-0.4 deg the untrained cascade's steps
    # that lowered it by 0.25-0.3 % made the extrinsic worse (simulated kitti12 0.155 -> 0.200
    # deg, a 40-frame turns drive 1.80 -> 2.61 cm; benchmarks/results_calibrate.md).
    guard: bool = True
    guard_tolerance: float = 0.0
    # ... and the per-frame gains must stand out of their noise: paired t over the frames at
    # least this (alignment.paired_gain_t; None: the pooled score alone, as before session 9).
    guard_min_t: float | None = 2.0
    # On a drive without turns neither the motion nor the surfaces give the translation
    # (initialize leaves it at zero, unclaimed): search those components on the edges of the
    # refinement frames after the refinement (camlidar.trust.edge_probe.search_translation;
    # KITTI 0009 31 -> 0.9 cm re-imaged, 29 -> 8.7 cm rectified: benchmarks/results_trust.md).
    edge_translation: bool = True


@dataclass
class CalibrateConfig:
    """The whole ``calibrate`` job."""

    camera: str = "image_02"  # KITTI raw camera folder (ignored by the generic format)
    image_topic: str | None = None  # ROS bag: the image topic (None: the bag's only one)
    lidar_topic: str | None = None  # ROS bag: the PointCloud2 topic (None: the bag's only one)
    frames: str | None = None  # refinement frames in camlidar.frames' syntax; None: n_frames spread
    n_frames: int = 12
    report: bool = True  # write report.html
    init: InitConfig = field(default_factory=InitConfig)
    matcher: MatcherConfig = field(default_factory=MatcherConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def source(self) -> dict[str, str | None]:
        """What picks the camera and the LiDAR out of a recording (open_dataset's keywords)."""
        return {"camera": self.camera, "image_topic": self.image_topic, "lidar_topic": self.lidar_topic}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> CalibrateConfig:
        cfg = _build(cls, data, source, "")
        cfg.validate(source)
        return cfg

    @classmethod
    def load(cls, path: str | Path) -> CalibrateConfig:
        """A YAML or JSON file with any subset of the tree; a ``config`` key (as in log.json) is
        taken as the tree itself, so a run's log.json repeats that run."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise InputError(path, f"cannot be read ({exc.strerror or exc})") from None
        try:
            data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
        except (json.JSONDecodeError, yaml.YAMLError) as exc:
            raise InputError(path, f"is not valid {'JSON' if path.suffix == '.json' else 'YAML'} "
                             f"({str(exc).splitlines()[0]})") from None
        data = data or {}
        if not isinstance(data, dict):
            raise InputError(path, "must hold a mapping of settings")
        if "config" in data and isinstance(data["config"], dict):
            data = data["config"]
        return cls.from_dict(data, str(path))

    def validate(self, source: str = "config") -> None:
        if self.matcher.kind not in MATCHERS:
            raise InputError(source, f"matcher.kind (--matcher) must be one of {', '.join(MATCHERS)}, "
                             f"got '{self.matcher.kind}'")
        if self.matcher.device not in ("cpu", "cuda") and not self.matcher.device.startswith("cuda:"):
            raise InputError(source, f"matcher.device (--device) must be cpu or cuda, got '{self.matcher.device}'")
        if self.refine.n_total < 1 or self.refine.n_intr < 0:
            raise InputError(source, "refine.n_total must be at least 1 and refine.n_intr at least 0")
        self.init.validate(source)
        if self.n_frames < 1 or self.init.n_frames < 3:
            raise InputError(source, "n_frames must be >= 1 and init.n_frames >= 3")


def _build(cls: type, data: Any, source: str, prefix: str):
    if not isinstance(data, dict):
        raise InputError(source, f"'{prefix.rstrip('.') or 'config'}' must be a mapping")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise InputError(source, f"unknown setting '{prefix}{unknown[0]}' (known: {', '.join(known)})")
    defaults = cls()
    kwargs = {}
    for name in known:
        if name not in data:
            continue
        current = getattr(defaults, name)
        value = data[name]
        if is_dataclass(current):
            kwargs[name] = _build(type(current), value, source, f"{prefix}{name}.")
        else:
            kwargs[name] = _coerce(value, current, source, prefix + name)
    return cls(**kwargs)


def _coerce(value: Any, default: Any, source: str, key: str) -> Any:
    if value is None or default is None:
        return value
    kind = type(default)
    if kind is bool:
        if not isinstance(value, bool):
            raise InputError(source, f"'{key}' must be true or false, got {value!r}")
        return value
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and value != int(value)):
            raise InputError(source, f"'{key}' must be a{'n integer' if kind is int else ' number'}, got {value!r}")
        return kind(value)
    return str(value)
