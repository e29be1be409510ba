"""Classical correspondences: LiDAR depth edges matched to image edges, patch by patch.

A correspondence source that needs no training, for where the learned cascade does not (yet)
generalise. The scan's occluding contours (:func:`camlidar.alignment.lidar_edge_points`) are
projected with the current calibration; the image is cut into square patches, and in every
patch holding enough contour points the integer shift that maximises the mean image edge
strength under the shifted points is searched (Levinson & Thrun's edge objective, made local),
then refined to a sub-pixel shift by a quadratic fit of the score around the peak.

Every contour point of an accepted patch becomes one correspondence (its 3-D point, its
projection + the patch's shift). A patch is refused when its peak lies on the search border
(the true shift may lie beyond), or when it is not distinct (the best score barely above the
patch's typical score: no structure, or repeated structure). Where the score is a ridge (a
straight contour determines the shift only across itself: the aperture problem), only the
component across the ridge is kept and the other is set to zero, i.e. "no information"
rather than a guess; the iterations of the coupled loop then converge from the patches that
do see corners.

The patch shift is uniform, which is right for the rotation part of an extrinsic error and for
distant points; near points at different depths in one patch move by different parallax, an
error that shrinks as the loop converges (the remaining shift goes to zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from camlidar.alignment import image_edge_map, lidar_edge_points
from camlidar.data.calibration import Calibration
from camlidar.geometry.transforms import transform_points


@dataclass
class EdgeMatcherConfig:
    """One search level (a "stage" of the classical matcher)."""

    search_px: int = 12  # half-width of the searched shift window (pixels)
    patch_px: int = 64  # patch side; one shift per patch
    edge_sigma_px: float = 2.0  # blur of the image gradient magnitude (basin of the score)
    min_points: int = 12  # contour points a patch needs
    min_contrast: float = 0.15  # peak score minus the patch's median score, on the [0,1] edge map
    plateau: float = 0.25  # shifts scoring within this fraction of the contrast below the peak
    max_spread_px: float = 3.0  # refuse a patch whose plateau is this wide across its best direction
    ridge_ratio: float = 2.5  # plateau longer than this times its width: a ridge, keep the across part
    depth_bands_m: tuple[float, ...] = (7.0, 14.0, 28.0)  # one shift per patch and depth band
    # (rotation deg, translation m) this level can correct: the pipeline's step limit per stage.
    rotation_deg: float = 2.0
    translation_m: float = 0.2
    # What this level's matches determine (None: whatever the loop frees). Contours alone pin
    # the intrinsics poorly: freed, the principal point trades against the rotation (measured on
    # simulated drives: 0.85 -> 1.45 deg), so no level frees them.
    free: tuple[str, ...] | None = ("rotation", "translation")


# Coarse to fine, as the cascade's stages are: a wide basin and window first, then a sharp one.
# The first level's large patches sum many contours, so their score has one clear peak where
# small patches would lock onto a wrong edge; it solves the rotation only (no parallax in such
# patches). The finer levels then find the remainder (roll, translation parallax) patch by patch.
DEFAULT_LEVELS = (
    EdgeMatcherConfig(search_px=32, patch_px=256, edge_sigma_px=3.0, min_contrast=0.05, min_points=40,
                      rotation_deg=2.0, translation_m=0.2, free=("rotation",)),
    EdgeMatcherConfig(search_px=10, patch_px=128, edge_sigma_px=2.0, rotation_deg=1.0, translation_m=0.1),
    EdgeMatcherConfig(search_px=4, patch_px=64, edge_sigma_px=1.5, rotation_deg=0.5, translation_m=0.05),
)


@dataclass
class PreparedFrame:
    """A frame's scan contour points and its edge maps per level (computed once per run)."""

    edge_points: np.ndarray  # (M,3) LiDAR frame
    edge_maps: dict[float, np.ndarray]


def prepare_frame(image: np.ndarray, scan: np.ndarray, levels=DEFAULT_LEVELS, jump_m: float = 0.5) -> PreparedFrame:
    """Contour points (depth jumps of at least ``jump_m``) and one edge map per level's blur."""
    pts = lidar_edge_points(np.asarray(scan, dtype=np.float64)[:, :3], jump_m=jump_m, vertical=True)
    maps = {lv.edge_sigma_px: image_edge_map(image, lv.edge_sigma_px) for lv in levels}
    return PreparedFrame(pts, maps)


def _sample(edge: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear edge strength at (N,2) pixels (zero outside the image)."""
    n = len(uv)
    cols = 1024  # remap maps must stay under 32767 rows
    rows = -(-n // cols)
    m = np.zeros((rows * cols, 2), np.float32)
    m[:n] = uv
    m = m.reshape(rows, cols, 2)
    out = cv2.remap(edge, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return out.reshape(-1)[:n]


def patch_shift(edge: np.ndarray, uv: np.ndarray, cfg: EdgeMatcherConfig) -> tuple[np.ndarray, float] | None:
    """The shift (2,) that best lays the points ``uv`` onto the edge map, and its contrast; None if refused."""
    r = cfg.search_px
    s = np.arange(-r, r + 1, dtype=np.float64)
    dx, dy = np.meshgrid(s, s, indexing="xy")
    shifts = np.stack([dx.ravel(), dy.ravel()], axis=1)  # (K,2), row-major over (dy, dx)
    q = (uv[None, :, :] + shifts[:, None, :]).reshape(-1, 2)
    score = _sample(edge, q).reshape(len(shifts), len(uv)).mean(axis=1).reshape(2 * r + 1, 2 * r + 1)
    iy, ix = np.unravel_index(int(np.argmax(score)), score.shape)
    peak = float(score[iy, ix])
    contrast = peak - float(np.median(score))
    if contrast < cfg.min_contrast:
        return None
    # The plateau of near-best shifts says how well the shift is determined: a compact blob
    # (a corner), a line (a straight contour: only the shift across it is known), or a wide
    # or split region (no structure, or repeated structure) -> refused.
    level = peak - cfg.plateau * contrast
    wgt = np.clip(score - level, 0.0, None).ravel()
    mean = (wgt[:, None] * shifts).sum(0) / wgt.sum()
    d = shifts - mean
    cov = (wgt[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / wgt.sum()
    evals, evecs = np.linalg.eigh(cov)
    sd_minor, sd_major = np.sqrt(np.maximum(evals, 0.0))
    if sd_minor > cfg.max_spread_px:
        return None
    base = np.array([s[ix], s[iy]])
    ridge = sd_major > cfg.ridge_ratio * max(sd_minor, 0.5)
    # A peak on the window's border may have its true shift beyond it (along a ridge only the
    # across direction counts: there the peak's position along it is arbitrary).
    if ridge:
        if abs(float(evecs[:, 0] @ base)) > r - 1:
            return None
        iy, ix = int(np.clip(iy, 1, 2 * r - 1)), int(np.clip(ix, 1, 2 * r - 1))
    elif iy in (0, 2 * r) or ix in (0, 2 * r):
        return None
    # Sub-pixel peak from a parabola through the 3 scores along each axis.
    for axis, (lo, mid, hi) in enumerate(((score[iy, ix - 1], score[iy, ix], score[iy, ix + 1]),
                                          (score[iy - 1, ix], score[iy, ix], score[iy + 1, ix]))):
        den = lo - 2 * mid + hi
        if den < 0:
            base[axis] += float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5))
    if ridge:
        minor = evecs[:, 0]
        return minor * float(minor @ base), contrast  # along the ridge: no information, no shift
    return base, contrast


def edge_correspondences(frame: PreparedFrame, calib: Calibration, cfg: EdgeMatcherConfig
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points_lidar (M,3), pixels (M,2), confidence (M,)) for one frame and the current calibration."""
    cam = calib.camera
    empty = (np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0))
    if len(frame.edge_points) == 0:
        return empty
    pc = transform_points(calib.T_cam_lidar, frame.edge_points)
    uv, ok = cam.project(pc, in_image=True)
    pts, uv, depth = frame.edge_points[ok], uv[ok], pc[ok, 2]
    if len(pts) == 0:
        return empty
    edge = frame.edge_maps[cfg.edge_sigma_px]
    cell = np.floor(uv / cfg.patch_px).astype(np.int64)
    key = cell[:, 1] * (cam.width // cfg.patch_px + 2) + cell[:, 0]
    # Points at different depths move differently under a translation error (parallax): one
    # shift per patch and depth band keeps that information.
    key = key * (len(cfg.depth_bands_m) + 1) + np.searchsorted(np.asarray(cfg.depth_bands_m), depth)
    order = np.argsort(key, kind="stable")
    bounds = np.flatnonzero(np.diff(key[order])) + 1
    out_p, out_u, out_c = [], [], []
    for group in np.split(order, bounds):
        if len(group) < cfg.min_points:
            continue
        found = patch_shift(edge, uv[group], cfg)
        if found is None:
            continue
        shift, contrast = found
        target = uv[group] + shift
        inside = cam.in_image(target)
        out_p.append(pts[group][inside])
        out_u.append(target[inside])
        out_c.append(np.full(int(inside.sum()), min(1.0, contrast / 0.5)))
    if not out_p:
        return empty
    return np.concatenate(out_p), np.concatenate(out_u), np.concatenate(out_c)
