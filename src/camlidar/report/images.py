"""The report's raster images: LiDAR-on-image overlays and the depth colour bar, encoded for the page.

Overlays are JPEG (photographs compress ~10x better than as PNG), the colour bar PNG; both
are embedded as base64 ``data:`` URIs so that the page needs no other file.
"""

from __future__ import annotations

import base64
import html

import cv2
import numpy as np

from camlidar.report.model import ReportData
from camlidar.report.overlay import draw_lidar_overlay, project_scan

JPEG_QUALITY = 85
OVERLAY_MAX_WIDTH = 1280  # wider images are downscaled after drawing to keep the page small
MAX_OVERLAY_FRAMES = 6  # more frames are thinned evenly: each pair of overlays adds ~0.5 MB to the page
MAX_OVERLAY_POINTS = 120_000  # per frame; a random subset beyond this (a dense scan adds nothing visible)


def img_tag(data: bytes, mime: str, alt: str, cls: str = "") -> str:
    """An ``<img>`` element holding the encoded image itself."""
    b64 = base64.b64encode(data).decode("ascii")
    cls_attr = f' class="{cls}"' if cls else ""
    return f'<img{cls_attr} alt="{html.escape(alt)}" src="data:{mime};base64,{b64}">'


def encode_jpeg(image_rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image_rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def encode_png(image_rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image_rgb[:, :, ::-1]))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def resize_for_page(image: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    if w <= OVERLAY_MAX_WIDTH:
        return image
    s = OVERLAY_MAX_WIDTH / w
    return cv2.resize(image, (OVERLAY_MAX_WIDTH, max(1, int(round(h * s)))), interpolation=cv2.INTER_AREA)


def overlay_images(data: ReportData, seed: int = 0) -> list[tuple[str, np.ndarray, np.ndarray, int, int]]:
    """Per frame: (name, initial overlay, final overlay, points shown initial, points shown final)."""
    rng = np.random.default_rng(seed)
    out = []
    frames = data.frames
    if len(frames) > MAX_OVERLAY_FRAMES:
        frames = [frames[int(round(i))] for i in np.linspace(0, len(frames) - 1, MAX_OVERLAY_FRAMES)]
    for fr in frames:
        img = np.asarray(fr.image)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        img = img[:, :, :3].astype(np.uint8, copy=False)
        pts = np.asarray(fr.points_lidar, dtype=np.float64).reshape(-1, np.asarray(fr.points_lidar).shape[-1])[:, :3]
        if pts.shape[0] > MAX_OVERLAY_POINTS:
            pts = pts[rng.choice(pts.shape[0], MAX_OVERLAY_POINTS, replace=False)]
        radius = 1 if img.shape[1] <= 1600 else 2
        views = []
        for calib in (data.initial, data.final):
            uv, depth, shown = project_scan(calib, pts, in_image=True)
            uv, depth = uv[shown], depth[shown]
            drawn = draw_lidar_overlay(img, uv, depth, max_depth=data.max_depth, radius=radius)
            views.append((resize_for_page(drawn), int(len(depth))))
        out.append((fr.name, views[0][0], views[1][0], views[0][1], views[1][1]))
    return out


def depth_legend(max_depth: float) -> np.ndarray:
    """A colour bar drawn with the same drawing function as the overlays (so it always matches)."""
    w, h = 360, 14
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    depth = np.maximum(uv[:, 0] / (w - 1) * max_depth, 1e-3)
    return draw_lidar_overlay(np.full((h, w, 3), 255, np.uint8), uv, depth, max_depth=max_depth, radius=0)
