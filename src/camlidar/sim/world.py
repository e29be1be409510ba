"""Procedural street worlds: one triangle mesh with a material and texture coordinates per face.

The street follows the road centre line of the trajectory (so every trajectory kind drives
through a built-up street): asphalt with lane markings and the odd zebra crossing, kerbs and
paved sidewalks, front yards, terraced buildings whose facades have recessed windows, doors,
shop fronts, cornices and posters, street lights, signs, bollards, bins, benches, fences,
hedges, trees and parked cars. Windows, kerbs, poles and car bodies are real geometry, so
depth edges seen by the LiDAR coincide with the image edges the camera sees.

``build_world`` assembles it: the layout (``street``) is built flat, then lifted onto the
road's terrain; the pieces are in ``buildings``, ``props`` and ``cars``, the mesh and the
``World`` container in ``mesh``.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter

from camlidar.sim import textures as tx
from camlidar.sim.materials import MaterialTable, make_materials
from camlidar.sim.mesh import Lighting, MeshBuilder, World, planar_uv
from camlidar.sim.street import Occupancy, StreetSide, add_carriageway, add_street_side
from camlidar.sim.trajectory import RoadPath, Trajectory


def make_lighting(rng: np.random.Generator) -> Lighting:
    """Sun and sky for a world: overcast three times in ten, otherwise a sun 15-60° up."""
    overcast = rng.random() < 0.3
    elev = np.radians(rng.uniform(15.0, 60.0))
    az = rng.uniform(0, 2 * np.pi)
    sun_dir = np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
    warm = rng.uniform(0.0, 1.0) * (1.0 - np.sin(elev))  # low sun is warmer
    sun_rgb = np.array([1.0, 0.95 - 0.1 * warm, 0.88 - 0.25 * warm])
    if overcast:
        sun = sun_rgb * rng.uniform(0.15, 0.4)
        sky = np.array([0.9, 0.92, 0.95]) * rng.uniform(0.8, 1.0)
        horizon = np.array([0.85, 0.86, 0.88])
        zenith = np.array([0.7, 0.72, 0.76])
        clouds = rng.uniform(0.7, 1.0)
    else:
        sun = sun_rgb * rng.uniform(2.2, 3.0)
        sky = np.array([0.55, 0.62, 0.78]) * rng.uniform(0.6, 0.9)
        horizon = np.array([0.82, 0.86, 0.92])
        zenith = np.array([0.3, 0.48, 0.85]) * rng.uniform(0.8, 1.1)
        clouds = rng.uniform(0.0, 0.6)
    return Lighting(sun_dir, sun, sky, horizon, zenith, float(clouds), float(rng.uniform(0.85, 1.15)))


def yard_bump_texture(seed: int) -> np.ndarray:
    """Unit-variance periodic 1/f^2.5 noise for the yards' bumps, sampled at 0.5 m per texel (period 128 m)."""
    return tx.fft_noise(256, 2.5, np.random.default_rng([seed, 12]))


def road_bump_texture(seed: int) -> np.ndarray:
    """Unit-variance periodic bumps with features of ~1.5 m at 0.25 m per texel (period 64 m)."""
    w = np.random.default_rng([seed, 14]).standard_normal((256, 256)).astype(np.float32)
    n = gaussian_filter(w, 6.0, mode="wrap")
    return (n - n.mean()) / (n.std() + 1e-12)


def _lift_onto_terrain(tris: np.ndarray, mats: np.ndarray, mt: MaterialTable, road: RoadPath, sidewalk: float,
                       rng: np.random.Generator, seed: int) -> np.ndarray:
    """The flat street's triangles lifted onto the road's hills, camber, sloping yards and bumps."""
    road_half = road.road_half
    # Lift every vertex by the road's elevation profile at its arc length, the camber at its
    # lateral offset, and a gentle cross slope of the yards. Heights depend on x, y only,
    # so poles and walls stay vertical; cars and buildings sit on the slope like real ones.
    v = tris.reshape(-1, 3)
    s_v, lat_v = road.locate(v[:, :2])
    slopes = rng.uniform(-0.015, 0.03, 2)
    outside = np.clip(np.abs(lat_v) - (road_half + sidewalk), 0.0, None)
    yard = outside * np.where(lat_v > 0, slopes[1], slopes[0])
    v[:, 2] += road.height(s_v) + road.camber(lat_v) + yard
    # Bumpy yards (a few cm, world-fixed): real ground is rough, and a perfectly smooth plane
    # gives every scan the same sensor-fixed ground rings, which traps scan matching.
    ground_ids = [mt[n] for n in ("grass", "gravel", "paving")]
    on_ground = np.repeat(np.isin(mats, ground_ids), 3)
    ramp = np.clip(outside / 2.0, 0.0, 1.0)
    gx = np.mod(v[:, 0] / 0.5, 256)
    gy = np.mod(v[:, 1] / 0.5, 256)
    bumps = tx.remap_points(yard_bump_texture(seed), gx, gy, cv2.BORDER_WRAP)
    v[:, 2] += np.where(on_ground, 0.05 * ramp * bumps, 0.0)
    # Everywhere, the unevenness of a real road (~1 cm over a few metres): a perfectly planar
    # road gives the LiDAR sensor-fixed ground rings; real ones wobble with the world.
    v[:, 2] += 0.012 * tx.remap_points(road_bump_texture(seed), np.mod(v[:, 0] / 0.25, 256),
                                       np.mod(v[:, 1] / 0.25, 256), cv2.BORDER_WRAP)
    return v.reshape(-1, 3, 3)


def _ground_plane(road: RoadPath, z: float, mat: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A square far out at height ``z`` (below everything), so that no ray escapes under the horizon."""
    b = MeshBuilder()
    c = road.xy.mean(axis=0)
    r = road.length + 400.0
    b.quad([c[0] - r, c[1] - r, z], [c[0] + r, c[1] - r, z], [c[0] + r, c[1] + r, z], [c[0] - r, c[1] + r, z], mat)
    tris, mats, _ = b.build()
    return tris, mats, planar_uv(tris)


def build_world(traj: Trajectory, seed: int) -> World:
    """The street around a trajectory's road. Deterministic in ``seed``."""
    rng = np.random.default_rng([seed, 1])
    mt = make_materials(np.random.default_rng([seed, 2]))
    light = make_lighting(np.random.default_rng([seed, 3]))
    road = traj.road
    b = MeshBuilder()
    kerb_h = rng.uniform(0.1, 0.16)
    sidewalk = rng.uniform(2.0, 4.0)
    add_carriageway(b, mt, road, -2 * traj.lane_offset, traj.parking, rng)
    occ = Occupancy(road)
    for side in (-1, 1):
        add_street_side(StreetSide(b, mt, road, rng, occ, side, kerb_h, sidewalk), traj.parking)
    tris, mats, uvs = b.build()
    missing = np.isnan(uvs[:, 0, 0])
    uvs[missing] = planar_uv(tris[missing])
    tris = _lift_onto_terrain(tris, mats, mt, road, sidewalk, rng, seed)
    t2, m2, u2 = _ground_plane(road, float(tris[:, :, 2].min()) - 0.3, mt["grass"])
    tris, mats, uvs = np.concatenate([tris, t2]), np.concatenate([mats, m2]), np.concatenate([uvs, u2])
    return World(tris, mats, uvs, mt.items, light, traj, seed)
