"""Camera rendering by ray casting through the project's lens model.

Each pixel's ray is ``Camera.unproject`` of its coordinates, so the distortion of the
rendered image is exactly the ground-truth lens. Anti-aliasing samples the pixel centre and
the four pixel corners (shared with the neighbours: ~2 rays per pixel, weights 1/2 and 1/8
each); the centre ray alone gives the depth image, so depth stays exact at the pixel centre.

Shading is texture × (sun · Lambert · cast shadow + sky ambient + ground bounce), with
mirror reflections on glass, a sky with a horizon gradient, clouds and the sun's glow.
Image formation then applies auto-exposure, vignetting, lens blur, photon and read noise,
a Bayer mosaic with demosaicing and 8-bit quantisation — the chain a real camera has.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from camlidar.geometry.camera import Camera
from camlidar.sim.mesh import World
from camlidar.sim.raycast import Hits, RayCaster
from camlidar.sim.textures import fft_noise, remap_points


@dataclass(frozen=True)
class RenderSettings:
    antialias: bool = True
    shadows: bool = True
    reflections: bool = True
    noise: bool = True
    bayer: bool = True
    vignetting: float = 0.8  # 0: none, 1: cos^4 falloff
    blur_sigma: float = 0.5  # lens/optics blur in pixels
    key: float = 0.3  # target mean linear brightness of the auto-exposure


@dataclass
class Shaded:
    rgb: np.ndarray  # (N,3) linear radiance
    hits: Hits


# ---------------------------------------------------------------------------- camera rays
@functools.lru_cache(maxsize=8)
def _camera_rays_cached(params: tuple, width: int, height: int, antialias: bool):
    cam = Camera.from_params(np.array(params), width, height)
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    centre, ok_c = cam.unproject(np.stack([uu.ravel(), vv.ravel()], 1), return_valid=True)
    corners = ok_k = None
    if antialias:
        uc, vc = np.meshgrid(np.arange(width + 1) - 0.5, np.arange(height + 1) - 0.5)
        corners, ok_k = cam.unproject(np.stack([uc.ravel(), vc.ravel()], 1), return_valid=True)
    centre_unit = centre / np.linalg.norm(centre, axis=1, keepdims=True)
    corners_unit = None if corners is None else corners / np.linalg.norm(corners, axis=1, keepdims=True)
    for arr in (centre, corners, ok_c, ok_k, centre_unit, corners_unit):
        if arr is not None:
            arr.setflags(write=False)
    return centre, ok_c, corners, ok_k, centre_unit, corners_unit


def camera_rays(camera: Camera, antialias: bool = True):
    """Rays through pixel centres (H*W,3) and, with antialias, pixel corners ((H+1)*(W+1),3).

    Returns (centre z=1, centre valid, corners z=1, corners valid, centre unit, corners unit).
    """
    return _camera_rays_cached(tuple(float(x) for x in camera.params), camera.width, camera.height, antialias)


# ---------------------------------------------------------------------------- texturing
def sample_albedo(world: World, hits: Hits, idx: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Bilinear texture lookups at the mip level that matches each hit's footprint (metres per sample)."""
    out = np.zeros((len(idx), 3), np.float32)
    face = hits.face[idx]
    u, v = hits.u[idx], hits.v[idx]
    w0 = 1.0 - u - v
    uv = world.uvs[face]
    tu = w0 * uv[:, 0, 0] + u * uv[:, 1, 0] + v * uv[:, 2, 0]
    tv = w0 * uv[:, 0, 1] + u * uv[:, 1, 1] + v * uv[:, 2, 1]
    mat = world.material_ids[face]
    for m in np.unique(mat):
        sel = np.nonzero(mat == m)[0]
        material = world.materials[m]
        size = material.texture.shape[0]
        scale = 1.0 if material.decal else material.scale
        texel = scale / size
        level = np.clip(np.log2(np.maximum(footprint[sel] / texel, 1e-6)), 0, len(material.mips) - 1)
        level = np.floor(level + 0.5).astype(np.int64)
        for lv in np.unique(level):
            s2 = sel[level == lv]
            tex = material.mips[lv]
            h, w = tex.shape[:2]
            # Texel j of a level covers [j, j + 1) / w of the texture and cv2.remap puts its centre
            # at x = j, hence the -0.5: without it each level sat half of its own texel off (a
            # decal was stretched by (w - 1) / w), so the texture slid over its surface as the
            # mip level changed with distance, and image features were not fixed surface points.
            if material.decal:
                x = np.clip(tu[s2], 0, 1) * w - 0.5
                y = np.clip(tv[s2], 0, 1) * h - 0.5
                border = cv2.BORDER_REPLICATE
            else:
                x = np.mod(tu[s2] / scale * w - 0.5, w)
                y = np.mod(-tv[s2] / scale * h - 0.5, h)
                border = cv2.BORDER_WRAP
            out[s2] = remap_points(tex, x, y, border)
    return out


# ---------------------------------------------------------------------------- sky
@functools.lru_cache(maxsize=16)
def _cloud_texture(seed: int) -> np.ndarray:
    n = fft_noise(256, 3.0, np.random.default_rng([seed, 11]))
    return n.astype(np.float32)


def sky_radiance(world: World, d: np.ndarray) -> np.ndarray:
    light = world.lighting
    dz = np.clip(d[:, 2], -1.0, 1.0)
    a = np.sqrt(np.clip(dz, 0.0, 1.0))[:, None]
    col = light.horizon[None, :] * (1 - a) + light.zenith[None, :] * a
    if light.clouds > 0:
        # Clouds on a plane 1 km up, seen in perspective: thin towards the horizon.
        zz = np.maximum(dz, 0.03)
        px = d[:, 0] / zz * 0.25
        py = d[:, 1] / zz * 0.25
        tex = _cloud_texture(world.seed)
        c = remap_points(tex, np.mod(px * 256, 256), np.mod(py * 256, 256), cv2.BORDER_WRAP)
        cover = np.clip((c + 1.6 * (light.clouds - 0.5)) * 0.8, 0.0, 1.0)[:, None]
        col = col * (1 - cover) + cover * np.array([0.95, 0.95, 0.97])[None, :] * (0.85 + 0.15 * a)
    cos_sun = np.clip(d @ light.sun_dir, 0.0, 1.0)
    col = col + (light.sun[None, :] * 0.15) * (cos_sun**64)[:, None] + light.sun[None, :] * (cos_sun**2000)[:, None]
    return 1.3 * col


# ---------------------------------------------------------------------------- shading
def shade(world: World, caster: RayCaster, origins: np.ndarray, dirs: np.ndarray, pixel_angle: float,
          settings: RenderSettings, depth_level: int = 0) -> Shaded:
    """Radiance along rays (unit ``dirs``), with hits for the caller (depth, LiDAR)."""
    hits = caster.cast(origins, dirs)
    n = len(dirs)
    rgb = np.empty((n, 3), np.float64)
    hit = hits.hit
    miss = ~hit
    if miss.any():
        rgb[miss] = sky_radiance(world, dirs[miss])
    idx = np.nonzero(hit)[0]
    if idx.size == 0:
        return Shaded(rgb, hits)
    o = np.broadcast_to(origins.reshape(-1, 3), dirs.shape)
    d = dirs[idx]
    t = hits.t[idx]
    p = o[idx] + t[:, None] * d
    nrm = world.normals[hits.face[idx]]
    cos_i = np.einsum("ij,ij->i", nrm, d)
    nrm = np.where((cos_i > 0)[:, None], -nrm, nrm)  # face the viewer
    cos_abs = np.abs(cos_i)
    footprint = t * pixel_angle / np.maximum(cos_abs, 0.15)
    albedo = sample_albedo(world, hits, idx, footprint).astype(np.float64)
    # Large-scale variation in world space (dirt, weathering) so that repeated tiles do not look repeated.
    grime = _cloud_texture(world.seed + 1)
    gx = np.mod((p[:, 0] + 0.7 * p[:, 2]) / 30.0 * 256, 256)
    gy = np.mod((p[:, 1] - 0.7 * p[:, 2]) / 30.0 * 256, 256)
    albedo *= np.clip(1.0 + 0.12 * remap_points(grime, gx, gy, cv2.BORDER_WRAP), 0.6, 1.4)[:, None]

    light = world.lighting
    ndl = nrm @ light.sun_dir
    lit = ndl > 0
    vis = lit.astype(np.float64)
    if settings.shadows and lit.any():
        li = np.nonzero(lit)[0]
        eps = 2e-3 + 1e-4 * t[li]
        so = p[li] + nrm[li] * eps[:, None]
        sh = caster.cast(so, np.broadcast_to(light.sun_dir, (len(li), 3)))
        vis[li] = (~sh.hit).astype(np.float64)
    # Sky ambient weighted by how much of the sky a face sees, plus light bounced from the ground.
    sky_w = 0.55 + 0.45 * nrm[:, 2]
    ambient = light.sky[None, :] * sky_w[:, None] + 0.25 * light.sun[None, :] * 0.15 * (1 - nrm[:, 2])[:, None] / 2
    irr = ambient + light.sun[None, :] * (np.maximum(ndl, 0) * vis)[:, None]
    col = albedo * irr

    mats = world.material_ids[hits.face[idx]]
    is_glass = np.array([m.glass for m in world.materials])[mats]
    if settings.reflections and depth_level == 0 and is_glass.any():
        gi = np.nonzero(is_glass)[0]
        dg = d[gi]
        ng = nrm[gi]
        r = dg - 2 * np.einsum("ij,ij->i", dg, ng)[:, None] * ng
        ro = p[gi] + ng * (2e-3 + 1e-4 * t[gi])[:, None]
        refl = shade(world, caster, ro, r, pixel_angle * 2, RenderSettings(shadows=False, reflections=False),
                     depth_level + 1).rgb
        c = cos_abs[gi]
        fres = 0.25 + 0.65 * (1 - c) ** 3
        col[gi] = col[gi] * (1 - fres)[:, None] + refl * fres[:, None]
    rgb[idx] = col
    return Shaded(rgb, hits)


# ---------------------------------------------------------------------------- image formation
def _develop(radiance: np.ndarray, rays_cam: np.ndarray, camera: Camera, settings: RenderSettings,
             rng: np.random.Generator, exposure: float) -> np.ndarray:
    h, w = camera.height, camera.width
    img = radiance.reshape(h, w, 3)
    lum = img @ np.array([0.2126, 0.7152, 0.0722])
    # Auto-exposure on the lower two thirds (metering ignores the sky), then the world's bias.
    meter = float(np.mean(np.clip(lum[h // 3:], 0, 4)))
    gain = settings.key / max(meter, 1e-4) * exposure
    img = img * gain
    if settings.vignetting > 0:
        r2 = (rays_cam[:, 0] ** 2 + rays_cam[:, 1] ** 2).reshape(h, w)
        cos4 = (1.0 / (1.0 + r2)) ** 2
        img = img * (cos4 ** settings.vignetting)[:, :, None]
    if settings.blur_sigma > 0:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), settings.blur_sigma)
    img = np.asarray(img, np.float64)
    if settings.bayer:
        # RGGB mosaic: each photosite keeps one colour.
        mosaic = np.empty((h, w), np.float64)
        mosaic[0::2, 0::2] = img[0::2, 0::2, 0]
        mosaic[0::2, 1::2] = img[0::2, 1::2, 1]
        mosaic[1::2, 0::2] = img[1::2, 0::2, 1]
        mosaic[1::2, 1::2] = img[1::2, 1::2, 2]
        if settings.noise:
            mosaic = mosaic + rng.standard_normal(mosaic.shape) * np.sqrt(0.0005 * np.clip(mosaic, 0, None) + 1.5e-5)
        raw = _tone(mosaic)
        raw8 = np.clip(raw * 255.0 + 0.5, 0, 255).astype(np.uint8)
        out = cv2.cvtColor(raw8, cv2.COLOR_BayerRGGB2RGB)  # OpenCV names the pattern by its 2nd row
        # OpenCV's Bayer codes are named from the second row/column; check channel order below.
        return out
    if settings.noise:
        img = img + rng.standard_normal(img.shape) * np.sqrt(0.0005 * np.clip(img, 0, None) + 1.5e-5)
    return np.clip(_tone(img) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _tone(x: np.ndarray) -> np.ndarray:
    """A soft shoulder (highlights roll off as on a real sensor), the sRGB-like gamma and a mild S-curve."""
    x = np.clip(x, 0.0, None)
    y = np.clip(x * (1 + x / 4.0) / (1 + x), 0, 1) ** (1 / 2.2)
    return np.clip(y + 0.35 * y * (1 - y) * (2 * y - 1), 0, 1)


def render_image(world: World, caster: RayCaster, T_world_cam: np.ndarray, camera: Camera,  # noqa: N803
                 settings: RenderSettings, rng: np.random.Generator, exposure: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """An (H,W,3) uint8 RGB image and the (H,W) float32 depth (camera Z; 0 where nothing is hit)."""
    centre, ok_c, _, ok_k, centre_u, corners_u = camera_rays(camera, settings.antialias)
    rot = T_world_cam[:3, :3]
    org = T_world_cam[:3, 3]
    pixel_angle = 1.0 / max(camera.fx, camera.fy)

    def world_dirs(rays):
        return rays @ rot.T  # unit rays stay unit under a rotation

    sc = shade(world, caster, org, world_dirs(centre_u), pixel_angle, settings)
    h, w = camera.height, camera.width
    rad = sc.rgb
    rad[~ok_c] = 0.0
    if settings.antialias:
        sk = shade(world, caster, org, world_dirs(corners_u), pixel_angle, settings)
        rk = sk.rgb
        rk[~ok_k] = 0.0
        rk = rk.reshape(h + 1, w + 1, 3)
        corner_mean = 0.25 * (rk[:-1, :-1] + rk[1:, :-1] + rk[:-1, 1:] + rk[1:, 1:])
        rad = 0.5 * rad + 0.5 * corner_mean.reshape(-1, 3)
    t = sc.hits.t
    depth = np.where(sc.hits.hit & ok_c, t * centre_u[:, 2], 0.0).reshape(h, w).astype(np.float32)
    image = _develop(rad, centre, camera, settings, rng, exposure)
    return image, depth
