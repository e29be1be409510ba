"""Where the refinement's correspondences come from: one interface, chosen by config.

A :class:`Predictor` maps (images, scans, current calibration, stage) to each frame's
(points in the LiDAR frame, pixels, confidences) and says, per stage coarse to fine, what
it was built for: the extrinsic error it can correct (``ranges``, degrees and metres), the
parameters its matches determine (``free``) and the lens error it was trained on
(``intrinsics``). :func:`get_predictor` chooses the implementation from
:class:`~camlidar.config.MatcherConfig`, as kiss-icp's ``get_threshold_estimator`` does:

- ``network``: the learned cascade (:mod:`camlidar.matching.infer`), one stage per checkpoint;
- ``edges``: LiDAR depth contours matched to image edges (:mod:`camlidar.matching.edges`),
  no weights, one stage per pyramid level.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from camlidar.config import MatcherConfig
from camlidar.data.calibration import Calibration
from camlidar.errors import CamlidarError
from camlidar.matching import edges

Correspondences = list[tuple[np.ndarray, np.ndarray, np.ndarray]]
PredictFn = Callable[[Sequence[np.ndarray], Sequence[np.ndarray], Calibration, int], Correspondences]

# The network's all-pairs correlation grows with the square of the image area (a 1920x1200
# frame needs ~5 GB per frame): larger images are downscaled for matching, and the matched
# pixels scaled back. The KITTI size (1242x375) runs at full resolution.
MAX_NETWORK_PIXELS = 520_000


@dataclass
class Predictor:
    """Correspondences for the refinement, and what each stage of them is good for."""

    predict: PredictFn
    ranges: list[tuple[float, float]]  # (rotation deg, translation m) each stage can correct
    free: list[tuple[str, ...] | None] | None = None  # parameters each stage determines (None: all)
    intrinsics: list[float] | None = None  # +-fraction of every intrinsic each stage was trained on
    name: str = ""
    stage_names: list[str] = field(default_factory=list)

    @property
    def n_stages(self) -> int:
        return len(self.ranges)

    def __call__(self, images: Sequence[np.ndarray], scans: Sequence[np.ndarray], calib: Calibration,
                 stage: int) -> Correspondences:
        return self.predict(images, scans, calib, stage)


def get_predictor(config: MatcherConfig, images: Sequence[np.ndarray], scans: Sequence[np.ndarray]) -> Predictor:
    """The predictor the config names, prepared for these frames."""
    if config.kind == "network":
        return network_predictor(load_stages(config.weights, config.device), device=config.device)
    if config.kind == "edges":
        return edge_predictor(images, scans)
    raise CamlidarError(f"matcher must be one of network, edges; got '{config.kind}'")


def weight_paths(weights: str | Path | None) -> list[Path] | None:
    """The cascade checkpoints (stage*.pt) in a folder; None: the shipped ones."""
    if weights is None:
        return None
    paths = sorted(Path(weights).glob("stage*.pt"))
    if not paths:
        raise CamlidarError(f"{weights}: no cascade checkpoints (stage*.pt) found")
    return paths


def load_stages(weights: str | Path | None = None, device: str = "cpu") -> list:
    """The cascade's stages, coarse to fine (torch is imported only here: calibrating with the
    edge matcher, or reading a result, does not need it)."""
    from camlidar.matching.infer import load_cascade

    return load_cascade(weight_paths(weights), device=device)


def network_scale(width: int, height: int, max_pixels: int = MAX_NETWORK_PIXELS) -> float:
    return min(1.0, math.sqrt(max_pixels / float(width * height)))


def network_predictor(stages: Sequence, device: str = "cpu", batch: int = 4,
                      max_pixels: int = MAX_NETWORK_PIXELS) -> Predictor:
    """The loaded cascade as a predictor, batching frames through the network."""
    from camlidar.matching.infer import predict_correspondences_batch

    def predict(images, scans, calib, stage):
        s = network_scale(calib.camera.width, calib.camera.height, max_pixels)
        net_calib = calib if s == 1.0 else Calibration(calib.camera.scaled(s), calib.T_cam_lidar)
        size = (net_calib.camera.width, net_calib.camera.height)
        out = []
        for i in range(0, len(images), batch):
            ims = list(images[i:i + batch])
            if s != 1.0:
                ims = [cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in ims]
            scs = list(scans[i:i + batch])
            for pts, pix, conf in predict_correspondences_batch(stages[stage], ims, scs, [net_calib] * len(ims),
                                                                device=device):
                if s != 1.0:
                    pix = (pix + 0.5) / s - 0.5  # back to full-resolution pixel centres
                out.append((pts, pix, conf))
        return out

    ranges = [(float(s.perturbation.get("rotation_deg", 10.0)), float(s.perturbation.get("translation_m", 0.5)))
              for s in stages]
    intrinsics = [float(s.perturbation.get("intrinsics_frac", 0.10)) for s in stages]
    return Predictor(predict, ranges, None, intrinsics, "network", [str(s.path.name) for s in stages])


def edge_predictor(images: Sequence[np.ndarray], scans: Sequence[np.ndarray],
                   levels: Sequence[edges.EdgeMatcherConfig] = edges.DEFAULT_LEVELS) -> Predictor:
    """LiDAR contours matched to image edges, one pyramid level per stage.

    The frames' contours and edge maps are computed once here; the predictor must be called
    with the same images and scans, in the same order.
    """
    prepared = [edges.prepare_frame(im, sc, levels) for im, sc in zip(images, scans)]

    def predict(images_, scans_, calib, stage):
        if len(images_) != len(prepared):
            raise ValueError("the edge predictor was prepared for other frames")
        return [edges.edge_correspondences(f, calib, levels[stage]) for f in prepared]

    return Predictor(predict, [(lv.rotation_deg, lv.translation_m) for lv in levels], [lv.free for lv in levels],
                     None, "edges", [f"edge level {i + 1}" for i in range(len(levels))])
