"""Spinning multi-beam LiDARs: beam layouts of real sensors, ray casting, noise, dropouts, intensity.

Presets use the published vertical layouts: the HDL-64E of KITTI (upper block of 32 lasers
from +2° to −8.33° at 1/3°, lower block of 32 from −8.83° to −24.8° at ~1/2°), the VLP-32C's
non-uniform 32 beams (−25° … +15°, dense around the horizon) and the OS1-128's uniform
128 beams over ±22.5°.

A scan is either instantaneous (every ray cast from one pose, as after a perfect motion
compensation) or a rolling sweep: each firing (one azimuth step, all beams at once) is
measured at its own time from the LiDAR's pose at that time, and its points are written in
the LiDAR frame of that instant, as a spinning sensor's driver writes them; a fifth column
holds the time. The ground truth is exact either way: the time column and the true
continuous pose put every point back on its surface.

Returns are lost at random (base rate), more often at grazing incidence, near the maximum
range, on glass and on black paint. Range noise is Gaussian. Intensity is the material's
reflectivity times the local texture brightness times a Lambert-like incidence factor, with
speckle, quantised to 1/100 like KITTI's reflectance.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from camlidar.errors import CamlidarError
from camlidar.geometry.sweep import SWEEPS, SweepModel
from camlidar.sim.mesh import World
from camlidar.sim.raycast import RayCaster
from camlidar.sim.render import sample_albedo


@dataclass(frozen=True)
class LidarModel:
    name: str
    elevations_deg: tuple[float, ...]
    azimuth_steps: int  # firings per revolution
    max_range: float = 120.0
    min_range: float = 0.9
    range_noise: float = 0.02  # metres (1 sigma)
    dropout: float = 0.02  # base probability that a return is lost
    beam_divergence: float = 0.002  # radians, sets the texture footprint for intensity
    # How the head turns (10 Hz, clockwise, from behind; stamped facing forward, where the
    # camera is triggered); only a rolling sweep uses it.
    sweep: SweepModel = field(default_factory=SweepModel)
    # Azimuth of the first firing, degrees: moving it by a fraction of a step samples the same
    # surfaces at other points (benchmarks/bench_sweep_sim.py measures what that alone changes).
    azimuth_offset_deg: float = 0.0

    @property
    def n_beams(self) -> int:
        return len(self.elevations_deg)

    @property
    def azimuth_step_deg(self) -> float:
        return 360.0 / self.azimuth_steps


def _hdl64() -> tuple[float, ...]:
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.83, -24.8, 32)
    return tuple(float(v) for v in np.concatenate([upper, lower]))


_VLP32C = (-25.0, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4.0, -3.667, -3.333, -3.0, -2.667,
           -2.333, -2.0, -1.667, -1.333, -1.0, -0.667, -0.333, 0.0, 0.333, 0.667, 1.0, 1.333, 1.667, 2.333, 3.333,
           4.667, 7.0, 10.333, 15.0)

PRESETS = {
    # KITTI's HDL-64E at 10 Hz: ~0.09° between firings (4000 per turn), 120 m.
    "hdl64": LidarModel("hdl64", _hdl64(), 4000, max_range=120.0, range_noise=0.02, dropout=0.02,
                        sweep=SWEEPS["hdl64"]),
    # Velodyne VLP-32C at 10 Hz: 0.2° azimuth resolution, 200 m nominal (100 m on dark targets).
    "vlp32": LidarModel("vlp32", _VLP32C, 1800, max_range=120.0, range_noise=0.03, dropout=0.03,
                        sweep=SWEEPS["vlp32"]),
    # Ouster OS1-128 in 2048x10 mode: 0.176° azimuth, uniform 45° vertical field of view.
    "os128": LidarModel("os128", tuple(float(v) for v in np.linspace(22.5, -22.5, 128)), 2048, max_range=120.0,
                        range_noise=0.015, dropout=0.02, beam_divergence=0.0025, sweep=SWEEPS["os128"]),
}


def lidar_preset(name: str) -> LidarModel:
    try:
        return PRESETS[name]
    except KeyError:
        raise CamlidarError(f"unknown LiDAR preset '{name}': choose one of {', '.join(PRESETS)}") from None


@functools.lru_cache(maxsize=8)
def beam_directions(model: LidarModel) -> np.ndarray:
    """Unit directions (azimuth-major: all beams of one firing, then the next) in the LiDAR frame."""
    el = np.radians(np.asarray(model.elevations_deg))
    az = np.arange(model.azimuth_steps) * (2 * np.pi / model.azimuth_steps) + np.radians(model.azimuth_offset_deg)
    ce, se = np.cos(el), np.sin(el)
    d = np.stack([np.cos(az)[:, None] * ce[None, :], np.sin(az)[:, None] * ce[None, :],
                  np.broadcast_to(se[None, :], (len(az), len(el)))], axis=2).reshape(-1, 3)
    d.setflags(write=False)
    return d


@functools.lru_cache(maxsize=8)
def firing_times(model: LidarModel) -> np.ndarray:
    """Each firing's time (azimuth_steps,) relative to the scan's timestamp, seconds.

    In :func:`beam_directions`' order (azimuth 0 first, counter-clockwise), so with a clockwise
    head that starts behind, the times fall from 0 (forward) to -period/2 just left of behind
    and jump to +period/2 just right of it. They are ``model.sweep.point_times`` of the firings'
    directions, so a reader that times points by their azimuth gets the same times back.
    """
    d = beam_directions(model)[:: model.n_beams]
    t = model.sweep.point_times(d)
    t.setflags(write=False)
    return t


def simulate_scan(world: World, caster: RayCaster,
                  T_world_lidar: np.ndarray | Callable[[np.ndarray], np.ndarray],  # noqa: N803
                  model: LidarModel, rng: np.random.Generator, noise: bool = True) -> np.ndarray:
    """One revolution in the LiDAR frame: (N,4) float32 x, y, z, intensity, or (N,5) with time.

    ``T_world_lidar``: a (4,4) pose gives an instantaneous scan (4 columns). A function from
    times relative to the scan's timestamp (K,) to LiDAR world poses (K,4,4) gives a rolling
    sweep: each firing is cast from the pose at its own time (:func:`firing_times`) and its
    points are written in the LiDAR frame of that instant, with that time (seconds, float32)
    as a fifth column. Rays and random draws are the same in both modes, so a function that
    returns one pose for every time gives the instantaneous scan plus a time column.

    A rolling sweep costs what an instantaneous one does: the per-firing poses and directions
    take ~7 ms of a ~0.2 s HDL-64 scan. Measured on 2 cores shared with another job, one run
    at a time: 40-frame kitti/hdl64 "turns" drives (images included) took 64 and 76 s
    instantaneous, 59 and 52 s rolling (before the batched matmul, which saves a further 30
    ms a scan); the spread is the shared machine's.
    """
    d_l = beam_directions(model)
    if callable(T_world_lidar):
        dt = firing_times(model)
        poses = np.asarray(T_world_lidar(dt), dtype=np.float64).reshape(len(dt), 4, 4)
        blocks = d_l.reshape(len(dt), model.n_beams, 3)
        # Batched matmul, not einsum: 1 ms against 31 ms for the HDL-64's 4000 firings.
        d_w = np.matmul(blocks, poses[:, :3, :3].transpose(0, 2, 1)).reshape(-1, 3)
        org = np.repeat(poses[:, :3, 3], model.n_beams, axis=0)
        ray_time = np.repeat(dt, model.n_beams)
    else:
        rot, org = T_world_lidar[:3, :3], T_world_lidar[:3, 3]
        d_w = d_l @ rot.T
        ray_time = None
    hits = caster.cast(org, d_w)
    keep = hits.hit & (hits.t >= model.min_range) & (hits.t <= model.max_range)
    idx = np.nonzero(keep)[0]
    t = hits.t[idx]
    nrm = world.normals[hits.face[idx]]
    cos_i = np.abs(np.einsum("ij,ij->i", nrm, d_w[idx]))
    mats = world.material_ids[hits.face[idx]]
    refl = np.array([m.reflectivity for m in world.materials])[mats]
    mat_drop = np.array([m.dropout for m in world.materials])[mats]
    footprint = t * model.beam_divergence / np.maximum(cos_i, 0.15)
    albedo = sample_albedo(world, hits, idx, footprint).mean(axis=1)
    mat_mean = np.array([float(m.texture.mean()) for m in world.materials])[mats]
    bright = np.clip(albedo / np.maximum(mat_mean, 1e-3), 0.3, 2.0)
    intensity = refl * bright * (0.25 + 0.75 * cos_i)
    if noise:
        p_drop = (model.dropout + mat_drop + 0.4 * (1 - cos_i) ** 6 + 0.5 * (t / model.max_range) ** 4
                  + 0.2 * (intensity < 0.03))
        alive = rng.random(len(idx)) >= np.clip(p_drop, 0, 1)
        # Vegetation scatters the beam over its depth: extra range noise on grass and leaves.
        rough = np.array([m.lidar_roughness for m in world.materials])[mats]
        r = t + rng.standard_normal(len(idx)) * np.hypot(model.range_noise, rough)
        intensity = intensity * np.exp(0.1 * rng.standard_normal(len(idx)))
    else:
        alive = np.ones(len(idx), bool)
        r = t
    intensity = np.round(np.clip(intensity, 0.0, 0.99), 2)
    pts = d_l[idx] * r[:, None]
    cols = [pts, intensity[:, None]]
    if ray_time is not None:
        cols.append(ray_time[idx, None])
    out = np.concatenate(cols, axis=1)[alive]
    return out.astype(np.float32)
