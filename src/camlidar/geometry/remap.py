"""Dense remapping of images between two camera models (paper Eq. 8).

For each pixel of the target camera 2: unproject with camera 2, optionally rotate the
ray, project with camera 1. A pixel is valid only where the ray lies within r_max of
both lenses (beyond it a lens folds and the mapping is not one-to-one).
"""

from __future__ import annotations

import cv2
import numpy as np

from camlidar.geometry.camera import Camera


def remap_maps(
    source: Camera, target: Camera, rotation: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maps (H2,W2) float32 x, y into the source image, and a validity mask (H2,W2).

    ``rotation`` maps target-camera rays into the source camera frame (identity when None).
    """
    uv2 = target.pixel_grid()
    rays, ok = target.unproject(uv2, return_valid=True)
    r2 = np.hypot(rays[:, 0], rays[:, 1])
    ok &= r2 < target.r_max
    if rotation is not None:
        rays = rays @ np.asarray(rotation, dtype=np.float64).T
    uv1, ok1 = source.project(rays)
    ok &= ok1
    uv1[~ok] = -1e6  # far outside: cv2.remap fills it with the border value
    h, w = target.height, target.width
    mx = uv1[:, 0].reshape(h, w).astype(np.float32)
    my = uv1[:, 1].reshape(h, w).astype(np.float32)
    valid = ok.reshape(h, w) & source.in_image(uv1).reshape(h, w)
    return mx, my, valid


def remap_image(
    image: np.ndarray,
    source: Camera,
    target: Camera,
    rotation: np.ndarray | None = None,
    interpolation: int = cv2.INTER_LINEAR,
    border_value: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Re-image ``image`` taken by ``source`` as ``target`` would see it; returns (image, valid)."""
    mx, my, valid = remap_maps(source, target, rotation)
    out = cv2.remap(image, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)
    return out, valid


def undistort_image(image: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray, Camera]:
    """Remove the distortion: the same K without distortion, same image size."""
    target = camera.with_distortion((0.0, 0.0, 0.0, 0.0, 0.0))
    out, valid = remap_image(image, camera, target)
    return out, valid, target
