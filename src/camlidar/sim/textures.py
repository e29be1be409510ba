"""Material textures: photographs shipped with scikit-image mixed with procedural noise.

Every texture is a seamless (tileable) float32 (S,S,3) albedo in [0, 1] plus its mip
pyramid, so that the renderer can sample it at the level that matches a pixel's footprint
(no shimmering on distant asphalt). Photographs (brick, grass, gravel, the moon's craters,
coins, …) give the irregular, non-repeating detail that SIFT and learned matchers need;
procedural layers (FFT noise, paving grids, planks, stains) break the photographs'
repetition and add the structures a street has. Nothing is downloaded: only the images that
scikit-image ships inside its wheel are used.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np
import skimage.data

TEX_SIZE = 512


@dataclass
class Material:
    """How a surface looks to the camera and to the LiDAR."""

    name: str
    texture: np.ndarray  # (S,S,3) float32 albedo, tileable
    scale: float = 2.0  # metres covered by one texture tile
    reflectivity: float = 0.3  # LiDAR reflectance at normal incidence, 0..1
    dropout: float = 0.0  # extra probability that a LiDAR return is lost (glass, black paint)
    glass: bool = False  # mirror-like: reflects the scene
    decal: bool = False  # UV in [0,1] over the face (posters, signs) instead of metres
    lidar_roughness: float = 0.0  # extra LiDAR range noise (metres, 1 sigma): vegetation
    mips: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.mips:
            self.mips = build_mips(self.texture)


def build_mips(tex: np.ndarray) -> list[np.ndarray]:
    levels = [np.ascontiguousarray(tex, dtype=np.float32)]
    while min(levels[-1].shape[:2]) > 4:
        levels.append(cv2.resize(levels[-1], None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    return levels


# ---------------------------------------------------------------------------- sources
@functools.cache
def _photo(name: str) -> np.ndarray:
    """A scikit-image sample image as float32 grey or RGB in [0,1] (cached per process)."""
    img = getattr(skimage.data, name)()
    if isinstance(img, tuple):  # stereo pairs: keep the left image
        img = img[0]
    if img.dtype == bool:
        img = img.astype(np.float32)
    img = np.asarray(img, dtype=np.float32)
    if img.max() > 1.5:
        img = img / 255.0
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    return img


def photo_grey(name: str, size: int = TEX_SIZE) -> np.ndarray:
    img = _photo(name)
    if img.ndim == 3:
        img = img @ np.array([0.299, 0.587, 0.114], np.float32)
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)


def photo_rgb(name: str, size: int | tuple[int, int] = TEX_SIZE) -> np.ndarray:
    img = _photo(name)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    wh = (size, size) if isinstance(size, int) else size
    return cv2.resize(img, wh, interpolation=cv2.INTER_AREA)


def make_tileable(img: np.ndarray) -> np.ndarray:
    """Blend an image with its half-period roll: the result wraps around without a seam."""
    h, w = img.shape[:2]
    wy = np.sin(np.pi * (np.arange(h) + 0.5) / h) ** 2
    wx = np.sin(np.pi * (np.arange(w) + 0.5) / w) ** 2
    wgt = (wy[:, None] * wx[None, :]).astype(np.float32)
    # Normalise so the blend keeps the contrast of the original instead of washing it out.
    rolled = np.roll(img, (h // 2, w // 2), axis=(0, 1))
    if img.ndim == 3:
        wgt = wgt[:, :, None]
    mean = img.mean()
    a = wgt / np.sqrt(wgt**2 + (1 - wgt) ** 2)
    b = (1 - wgt) / np.sqrt(wgt**2 + (1 - wgt) ** 2)
    return (mean + a * (img - mean) + b * (rolled - mean)).astype(np.float32)


def fft_noise(size: int, beta: float, rng: np.random.Generator, channels: int = 1) -> np.ndarray:
    """Periodic 1/f^beta noise with zero mean and unit standard deviation (tileable by construction)."""
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = 1.0
    amp = f ** (-beta / 2.0)  # power spectrum ~ f^-beta
    amp[0, 0] = 0.0
    out = []
    for _ in range(channels):
        spec = (rng.standard_normal(amp.shape) + 1j * rng.standard_normal(amp.shape)) * amp
        n = np.fft.irfft2(spec, s=(size, size))
        n = (n - n.mean()) / (n.std() + 1e-12)
        out.append(n.astype(np.float32))
    return out[0] if channels == 1 else np.stack(out, axis=2)


def remap_points(tex: np.ndarray, x: np.ndarray, y: np.ndarray, border: int) -> np.ndarray:
    """Bilinear samples of ``tex`` at (x, y) pixel coordinates, via cv2.remap on a 2-D layout of the points."""
    n = len(x)
    cols = 1024
    rows = max((n + cols - 1) // cols, 1)
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = x
    my[:n] = y
    out = cv2.remap(tex, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=border)
    ch = 1 if out.ndim == 2 else out.shape[2]
    return out.reshape(rows * cols, ch)[:n] if ch > 1 else out.reshape(-1)[:n]


def _tint(grey: np.ndarray, rgb) -> np.ndarray:
    return np.clip(grey[:, :, None] * np.asarray(rgb, np.float32)[None, None, :], 0.0, 1.0).astype(np.float32)


def _norm(img: np.ndarray) -> np.ndarray:
    return (img - img.mean()) / (img.std() + 1e-6)


# ---------------------------------------------------------------------------- generators
def asphalt(rng: np.random.Generator, s: int = TEX_SIZE) -> np.ndarray:
    g = _norm(make_tileable(photo_grey("gravel", s)))
    stains = fft_noise(s, 2.2, rng)
    fine = fft_noise(s, 0.6, rng)
    base = rng.uniform(0.16, 0.26)
    v = base * (1 + 0.12 * g + 0.14 * stains + 0.12 * fine)
    # Sparse dark tar-sealed cracks: thresholded ridges of a noise field.
    ridge = np.abs(fft_noise(s, 2.6, rng))
    v *= np.where(ridge < 0.03, 0.6, 1.0)
    return _tint(np.clip(v, 0.02, 1), (1.0, 1.0, 1.03))


def paint(rng: np.random.Generator, s: int = 256) -> np.ndarray:
    wear = fft_noise(s, 1.6, rng)
    grit = _norm(make_tileable(photo_grey("gravel", s)))
    v = 0.78 + 0.05 * grit
    v = np.where(wear < -1.1, 0.3, v)  # worn patches show the asphalt
    return _tint(np.clip(v, 0, 1), (1.0, 0.99, 0.95))


def paving(rng: np.random.Generator, s: int = TEX_SIZE, slabs: int = 5) -> np.ndarray:
    """Concrete slabs with grout lines; each slab a slightly different shade."""
    detail = _norm(make_tileable(photo_grey("gravel", s)))
    n = fft_noise(s, 1.8, rng)
    cell = s // slabs
    ii, jj = np.mgrid[0:s, 0:s]
    shade = rng.uniform(-0.08, 0.08, (slabs, slabs)).astype(np.float32)
    v = 0.5 + shade[ii // cell % slabs, jj // cell % slabs] + 0.06 * detail + 0.05 * n
    grout = (ii % cell < 3) | (jj % cell < 3)
    v = np.where(grout, v * 0.55, v)
    return _tint(np.clip(v, 0, 1), rng.uniform(0.9, 1.05, 3))


def concrete(rng: np.random.Generator, s: int = TEX_SIZE) -> np.ndarray:
    moon = _norm(make_tileable(photo_grey("moon", s)))
    n = fft_noise(s, 1.4, rng)
    v = rng.uniform(0.5, 0.65) * (1 + 0.12 * moon + 0.08 * n)
    return _tint(np.clip(v, 0, 1), (1.0, 0.99, 0.96))


def grass(rng: np.random.Generator, s: int = TEX_SIZE) -> np.ndarray:
    g = _norm(make_tileable(photo_grey("grass", s)))
    patches = fft_noise(s, 2.4, rng, 1)
    v = 0.28 * (1 + 0.35 * g)
    rgb = np.stack([v * (0.55 + 0.1 * patches), v * 1.0, v * (0.35 + 0.05 * patches)], 2)
    return np.clip(rgb, 0, 1).astype(np.float32)


def foliage(rng: np.random.Generator, s: int = TEX_SIZE) -> np.ndarray:
    g = _norm(make_tileable(photo_grey("grass", s)))
    leaves = fft_noise(s, 0.9, rng)
    v = 0.2 * (1 + 0.45 * g + 0.25 * leaves)
    hue = rng.uniform(0.35, 0.6)
    rgb = np.stack([v * hue, v * 1.0, v * 0.3], 2)
    return np.clip(rgb, 0, 1).astype(np.float32)


def brick(rng: np.random.Generator, s: int = TEX_SIZE) -> np.ndarray:
    b = _norm(make_tileable(photo_grey("brick", s)))
    n = fft_noise(s, 2.0, rng)
    colours = [(0.55, 0.25, 0.18), (0.62, 0.42, 0.3), (0.45, 0.22, 0.2), (0.7, 0.6, 0.45), (0.4, 0.38, 0.36)]
    c = np.asarray(colours[rng.integers(len(colours))], np.float32) * rng.uniform(0.85, 1.1)
    v = 1 + 0.3 * b + 0.08 * n
    return np.clip(v[:, :, None] * c, 0, 1).astype(np.float32)


def plaster(rng: np.random.Generator, s: int = TEX_SIZE) -> np.ndarray:
    rough = _norm(make_tileable(photo_grey("moon", s)))
    n = fft_noise(s, 2.0, rng)
    fine = fft_noise(s, 0.5, rng)
    dirt = np.clip(fft_noise(s, 2.8, rng), 0, None)
    colours = [(0.85, 0.8, 0.7), (0.8, 0.72, 0.55), (0.7, 0.75, 0.78), (0.85, 0.65, 0.55), (0.9, 0.88, 0.85),
               (0.6, 0.62, 0.6), (0.75, 0.8, 0.65)]
    c = np.asarray(colours[rng.integers(len(colours))], np.float32)
    v = 1 + 0.06 * rough + 0.05 * n + 0.04 * fine - 0.12 * dirt
    return np.clip(v[:, :, None] * c * rng.uniform(0.8, 1.0), 0, 1).astype(np.float32)


def stone(rng: np.random.Generator, s: int = TEX_SIZE) -> np.ndarray:
    """Ashlar blocks: rows of cut stones of random lengths, photographic grain inside."""
    grain = _norm(make_tileable(photo_grey("coins", s)))
    moon = _norm(make_tileable(photo_grey("moon", s)))
    rows = 6
    rh = s // rows
    v = np.zeros((s, s), np.float32)
    for r in range(rows):
        edges = np.sort(rng.integers(0, s, rng.integers(2, 5)))
        edges = np.concatenate([[0], edges, [s]])
        for a, b in zip(edges[:-1], edges[1:]):
            v[r * rh:(r + 1) * rh, a:b] = rng.uniform(-0.1, 0.1)
        v[r * rh:r * rh + 3, :] = -0.35
        for e in edges[1:-1]:
            v[r * rh:(r + 1) * rh, max(e - 2, 0):e + 1] = -0.35
    c = np.asarray((0.75, 0.7, 0.62), np.float32) * rng.uniform(0.8, 1.05)
    out = (1 + v + 0.05 * grain + 0.07 * moon)[:, :, None] * c
    return np.clip(out, 0, 1).astype(np.float32)


def planks(rng: np.random.Generator, s: int = TEX_SIZE, n_planks: int = 8, vertical: bool = True) -> np.ndarray:
    """Wooden boards: streaky grain, a shade per board, dark gaps between them."""
    streak = cv2.resize(rng.standard_normal((s, 16)).astype(np.float32), (s, s), interpolation=cv2.INTER_CUBIC)
    streak = cv2.GaussianBlur(streak, (0, 0), 1.0)
    n = fft_noise(s, 1.5, rng)
    jj = np.arange(s)[None, :].repeat(s, 0)
    w = s // n_planks
    shade = rng.uniform(-0.12, 0.12, n_planks).astype(np.float32)
    v = 1 + shade[(jj // w) % n_planks] + 0.12 * streak.T + 0.05 * n
    v = np.where(jj % w < 3, 0.4, v)
    c = np.asarray([(0.5, 0.33, 0.2), (0.62, 0.5, 0.36), (0.35, 0.25, 0.18), (0.55, 0.55, 0.5)][rng.integers(4)],
                   np.float32)
    out = np.clip(v[:, :, None] * c, 0, 1).astype(np.float32)
    return out if vertical else np.ascontiguousarray(out.transpose(1, 0, 2))


def metal(rng: np.random.Generator, s: int = 256, colour=(0.5, 0.5, 0.52)) -> np.ndarray:
    n = fft_noise(s, 1.2, rng)
    rust = np.clip(fft_noise(s, 2.5, rng) - 1.0, 0, None)
    v = 1 + 0.06 * n
    out = v[:, :, None] * np.asarray(colour, np.float32)
    out = out * (1 - 0.4 * rust[:, :, None]) + 0.4 * rust[:, :, None] * np.array([0.45, 0.25, 0.12], np.float32)
    return np.clip(out, 0, 1).astype(np.float32)


def car_paint(rng: np.random.Generator, colour, s: int = 128) -> np.ndarray:
    n = fft_noise(s, 2.0, rng)
    return np.clip((1 + 0.03 * n)[:, :, None] * np.asarray(colour, np.float32), 0, 1).astype(np.float32)


def glass(rng: np.random.Generator, s: int = 256) -> np.ndarray:
    """What is seen through a window: a dark interior with curtains and shapes."""
    interior = _norm(make_tileable(photo_grey("camera", s)))
    n = fft_noise(s, 2.2, rng)
    v = 0.09 * (1 + 0.35 * interior + 0.3 * n)
    return _tint(np.clip(v, 0, 1), (0.9, 0.95, 1.0))


def roof(rng: np.random.Generator, s: int = 256) -> np.ndarray:
    g = _norm(make_tileable(photo_grey("gravel", s)))
    return _tint(np.clip(0.25 * (1 + 0.2 * g), 0, 1), (0.9, 0.85, 0.85))


def bark(rng: np.random.Generator, s: int = 256) -> np.ndarray:
    streak = cv2.resize(rng.standard_normal((8, s)).astype(np.float32), (s, s), interpolation=cv2.INTER_CUBIC)
    g = _norm(make_tileable(photo_grey("brick", s)))
    v = 0.22 * (1 + 0.3 * streak + 0.2 * g)
    return _tint(np.clip(v, 0, 1), (1.0, 0.8, 0.6))


def rubber(rng: np.random.Generator, s: int = 64) -> np.ndarray:
    return _tint(np.clip(0.06 * (1 + 0.2 * fft_noise(s, 1.0, rng)), 0, 1), (1, 1, 1))


POSTERS = ("astronaut", "coffee", "chelsea", "rocket", "stereo_motorcycle", "immunohistochemistry", "colorwheel",
           "camera", "text", "page", "clock", "logo")


def poster(name: str, rng: np.random.Generator) -> np.ndarray:
    """A billboard, shop sign or poster: a photograph with a frame, not tiled (a decal)."""
    img = photo_rgb(name, (384, 256))
    img = np.clip(img * rng.uniform(0.7, 1.0), 0, 1)
    img[:8, :] = img[-8:, :] = 0.15
    img[:, :8] = img[:, -8:] = 0.15
    return img.astype(np.float32)


def sign_face(rng: np.random.Generator, kind: int, s: int = 128) -> np.ndarray:
    """A traffic sign: red disc with a white centre, blue square, or a yellow diamond."""
    yy, xx = np.mgrid[0:s, 0:s].astype(np.float32)
    c = (s - 1) / 2
    r = np.hypot(xx - c, yy - c) / c
    out = np.ones((s, s, 3), np.float32) * 0.85
    if kind == 0:
        out[r < 1.0] = (0.75, 0.08, 0.08)
        out[r < 0.72] = (0.92, 0.92, 0.9)
        txt = photo_grey("text", s)
        m = (r < 0.6) & (txt < 0.4)
        out[m] = (0.05, 0.05, 0.05)
    elif kind == 1:
        out[:] = (0.08, 0.25, 0.65)
        out[(np.abs(xx - c) < 0.12 * s) & (yy > 0.2 * s) & (yy < 0.8 * s)] = (0.95, 0.95, 0.95)
        out[(np.abs(yy - 0.35 * s) < 0.12 * s) & (np.abs(xx - c) < 0.3 * s)] = (0.95, 0.95, 0.95)
    else:
        d = (np.abs(xx - c) + np.abs(yy - c)) / c
        out[:] = (0.9, 0.9, 0.9)
        out[d < 1.0] = (0.9, 0.75, 0.1)
        out[d < 0.85] = (0.95, 0.85, 0.2)
        out[(d < 0.5) & (np.abs(xx - c) < 0.06 * s)] = (0.05, 0.05, 0.05)
    return out
