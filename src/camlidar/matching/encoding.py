"""Network inputs: the RGB image and the LiDAR scan projected into it (CMRNext-style).

The LiDAR image is a z-buffered sparse depth image: every point in front of the camera
and inside the lens's valid radius r_max is projected through the *distorted* model
(:meth:`Camera.project`); where several land in the same pixel the nearest wins. Depth is
normalised by ``MAX_DEPTH`` and Fourier-encoded (sin, cos of pi 2^l d, plus d), zero where
no point landed. The index of the LiDAR point kept at each pixel is returned so that the
network's per-pixel flow can be read back at exactly the kept points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from camlidar.geometry.camera import Camera

MAX_DEPTH = 160.0  # metres; CMRNext's normalisation
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


@dataclass
class ProjectedScan:
    """The scan as seen through one camera model.

    ``index`` (H,W) holds the index of the point kept at each pixel (-1: none);
    ``kept`` lists the indices of kept points, ``kept_uv`` their exact sub-pixel
    projections and ``kept_depth`` their camera depth (metres).
    """

    depth: np.ndarray  # (H,W) float32, 0 where empty
    index: np.ndarray  # (H,W) int64
    kept: np.ndarray  # (M,) int64
    kept_uv: np.ndarray  # (M,2) float64
    kept_depth: np.ndarray  # (M,) float64


def project_scan(points_cam: np.ndarray, camera: Camera, min_depth: float = 0.5) -> ProjectedScan:
    """Z-buffered projection of camera-frame points (N,3) into ``camera``'s image grid."""
    h, w = camera.height, camera.width
    pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    uv, valid = camera.project(pts, in_image=True)
    valid &= pts[:, 2] > min_depth
    idx = np.nonzero(valid)[0]
    # Pixel centres are integers, so the pixel a point falls into is round(uv).
    px = np.clip(np.rint(uv[idx, 0]).astype(np.int64), 0, w - 1)
    py = np.clip(np.rint(uv[idx, 1]).astype(np.int64), 0, h - 1)
    lin = py * w + px
    z = pts[idx, 2]
    # Nearest point per pixel: sort by (pixel, depth) and keep the first of each pixel.
    order = np.lexsort((z, lin))
    lin_s = lin[order]
    first = np.ones(lin_s.shape[0], dtype=bool)
    first[1:] = lin_s[1:] != lin_s[:-1]
    sel = order[first]
    kept = idx[sel]
    depth = np.zeros(h * w, dtype=np.float32)
    index = np.full(h * w, -1, dtype=np.int64)
    depth[lin[sel]] = z[sel]
    index[lin[sel]] = kept
    return ProjectedScan(depth.reshape(h, w), index.reshape(h, w), kept, uv[kept], z[sel])


def fourier_depth(depth: np.ndarray, levels: int = 6) -> np.ndarray:
    """(H,W) depth in metres -> (2*levels+1, H, W) float32 Fourier features, zero where empty.

    CMRNext uses 12 levels; on a 2-core CPU the first convolution's cost scales with the
    channel count, and 6 levels still resolve 160 m / 2^6 = 2.5 m depth periods, plenty
    for telling foreground from background edges.
    """
    d = (np.asarray(depth, dtype=np.float32) / MAX_DEPTH)[None]
    mask = d > 0
    freqs = (np.pi * 2.0 ** np.arange(levels, dtype=np.float32))[:, None, None]
    ang = d * freqs
    feats = np.concatenate([np.sin(ang), np.cos(ang), d], axis=0)
    return np.where(mask, feats, 0.0).astype(np.float32)


def normalize_rgb(image: np.ndarray) -> np.ndarray:
    """(H,W,3) uint8 RGB -> (3,H,W) float32, ImageNet mean/std."""
    x = image.astype(np.float32) / 255.0
    x = (x - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def padded_size(width: int, height: int, multiple: int = 16) -> tuple[int, int]:
    """Size rounded up to a multiple (the encoders downsample by 8)."""
    return (-(-width // multiple) * multiple, -(-height // multiple) * multiple)


def pad_chw(x: np.ndarray, width: int, height: int) -> np.ndarray:
    """Zero-pad a (C,H,W) array at the bottom/right to (C,height,width)."""
    c, h, w = x.shape
    out = np.zeros((c, height, width), dtype=x.dtype)
    out[:, :h, :w] = x
    return out
