"""Inference: pixel-point correspondences for one frame (or a batch) and a current calibration.

For the current estimate (K, D, T): project the scan through the distorted model with a
z-buffer, run one cascade stage, and read the predicted flow at every kept point. Each
correspondence is (3-D point in the LiDAR frame, pixel where the network sees it in the
image, confidence in (0, 1]); matches that leave the image are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from camlidar.data.calibration import Calibration
from camlidar.errors import CamlidarError
from camlidar.geometry.transforms import transform_points
from camlidar.matching.checkpoint import load_checkpoint, model_from_checkpoint
from camlidar.matching.encoding import fourier_depth, normalize_rgb, pad_chw, padded_size, project_scan
from camlidar.matching.model import FlowNet, sample_at

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"


@dataclass
class Stage:
    """One loaded cascade stage."""

    model: FlowNet
    stage: int
    perturbation: dict
    path: Path
    info: dict


def load_stage(path: str | Path, device: str | torch.device = "cpu") -> Stage:
    ck = load_checkpoint(path)
    model = model_from_checkpoint(ck).to(device).eval()
    info = {k: ck.get(k) for k in ("name", "provenance", "val", "best_val")}
    return Stage(model, int(ck.get("stage", 0)), dict(ck.get("perturbation", {})), Path(path), info)


def load_cascade(paths: list[str | Path] | None = None, device: str | torch.device = "cpu") -> list[Stage]:
    """The cascade's stages, coarse to fine; by default src/camlidar/weights/stage*.pt."""
    if paths is None:
        paths = sorted(WEIGHTS_DIR.glob("stage*.pt"))
        if not paths:
            raise CamlidarError(f"{WEIGHTS_DIR}: no shipped weights (stage1.pt ...); train them with `camlidar train`")
    stages = [load_stage(p, device) for p in paths]
    return sorted(stages, key=lambda s: s.stage)


def _encode(image: np.ndarray, points_lidar: np.ndarray, calib: Calibration, fourier_levels: int):
    cam = calib.camera
    if image.shape[0] != cam.height or image.shape[1] != cam.width:
        raise CamlidarError(
            f"image is {image.shape[1]}x{image.shape[0]} but the calibration's camera is {cam.width}x{cam.height}"
        )
    pts = np.asarray(points_lidar, dtype=np.float64)[:, :3]
    proj = project_scan(transform_points(calib.T_cam_lidar, pts), cam)
    return normalize_rgb(image), fourier_depth(proj.depth, fourier_levels), proj


@torch.no_grad()
def predict_correspondences_batch(
    model: FlowNet | Stage,
    images: list[np.ndarray],
    scans: list[np.ndarray],
    calibs: list[Calibration],
    device: str | torch.device = "cpu",
    iters: int | None = None,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Correspondences for several frames in one forward pass (frames padded to a common size).

    Returns one (points_lidar (M,3), pixels (M,2), confidence (M,)) per frame.
    """
    net = model.model if isinstance(model, Stage) else model
    net.eval()
    if not (len(images) == len(scans) == len(calibs)) or not images:
        raise ValueError("images, scans and calibs must be non-empty lists of the same length")
    enc = [_encode(im, sc, ca, net.cfg.fourier_levels) for im, sc, ca in zip(images, scans, calibs)]
    w = max(e[0].shape[2] for e in enc)
    h = max(e[0].shape[1] for e in enc)
    pw, ph = padded_size(w, h, 16)
    rgb = torch.from_numpy(np.stack([pad_chw(e[0], pw, ph) for e in enc])).to(device)
    lid = torch.from_numpy(np.stack([pad_chw(e[1], pw, ph) for e in enc])).to(device)
    m = max(1, max(e[2].kept.size for e in enc))
    uv = np.zeros((len(enc), m, 2), np.float32)
    for i, e in enumerate(enc):
        uv[i, : e[2].kept.size] = e[2].kept_uv
    flows, log_b = net(rgb, lid, iters=iters)
    uv_t = torch.from_numpy(uv).to(device)
    flow = sample_at(flows[-1], uv_t, pw, ph).cpu().numpy().astype(np.float64)
    scale = torch.exp(sample_at(log_b, uv_t, pw, ph)[..., 0]).cpu().numpy()
    out = []
    for i, (e, sc, ca) in enumerate(zip(enc, scans, calibs)):
        k = e[2].kept.size
        pix = e[2].kept_uv + flow[i, :k]
        conf = 1.0 / (1.0 + scale[i, :k])
        inside = ca.camera.in_image(pix)
        pts = np.asarray(sc, dtype=np.float64)[e[2].kept, :3]
        out.append((pts[inside], pix[inside], conf[inside].astype(np.float64)))
    return out


def predict_correspondences(
    model: FlowNet | Stage,
    image: np.ndarray,
    points_lidar: np.ndarray,
    calib: Calibration,
    device: str | torch.device = "cpu",
    iters: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points_lidar (M,3), pixels (M,2), confidence (M,)) for one frame and the current calibration.

    ``image`` is (H,W,3) uint8 RGB of the calibration's camera size; ``points_lidar`` (N,>=3)
    in the LiDAR frame. Confidence is 1/(1+b) with b the predicted Laplace scale (px) of
    the point's end-point error: it ranks matches, it is not a probability.
    """
    return predict_correspondences_batch(model, [image], [points_lidar], [calib], device, iters)[0]
