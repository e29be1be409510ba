"""Procedural street worlds: one triangle mesh with a material and texture coordinates per face.

The street follows the road centre line of the trajectory (so every trajectory kind drives
through a built-up street): asphalt with lane markings and the odd zebra crossing, kerbs and
paved sidewalks, front yards, terraced buildings whose facades have recessed windows, doors,
shop fronts, cornices and posters, street lights, signs, bollards, bins, benches, fences,
hedges, trees and parked cars. Windows, kerbs, poles and car bodies are real geometry, so
depth edges seen by the LiDAR coincide with the image edges the camera sees.

Texture coordinates are in metres in the plane of each face (continuous across coplanar
faces); "decal" materials (posters, signs) use [0,1] over their quad instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from camlidar.sim import textures as tx
from camlidar.sim.trajectory import RoadPath, Trajectory


# ---------------------------------------------------------------------------- mesh builder
class MeshBuilder:
    """Collects triangles (unshared vertices), their material ids and optional explicit UVs."""

    def __init__(self) -> None:
        self.tris: list[np.ndarray] = []
        self.mats: list[np.ndarray] = []
        self.uvs: list[np.ndarray] = []

    def add_tris(self, tris: np.ndarray, mat: int, uv: np.ndarray | None = None) -> None:
        tris = np.asarray(tris, float).reshape(-1, 3, 3)
        self.tris.append(tris)
        self.mats.append(np.full(len(tris), mat, np.int32))
        self.uvs.append(np.full((len(tris), 3, 2), np.nan) if uv is None else np.asarray(uv, float).reshape(-1, 3, 2))

    def quad(self, p0, p1, p2, p3, mat: int, uv=None) -> None:
        """Quad p0-p1-p2-p3 counter-clockwise seen from the front (its normal side)."""
        p = np.array([p0, p1, p2, p3], float)
        tris = np.stack([p[[0, 1, 2]], p[[0, 2, 3]]])
        if uv is not None:
            u = np.asarray(uv, float)
            uv = np.stack([u[[0, 1, 2]], u[[0, 2, 3]]])
        self.add_tris(tris, mat, uv)

    def box(self, frame: np.ndarray, lo, hi, mat, bottom: bool = False) -> None:
        """Axis-aligned box [lo, hi] in a local frame (4x4); ``mat`` one id or 6 (−x,+x,−y,+y,−z,+z)."""
        mats = [mat] * 6 if np.isscalar(mat) else list(mat)
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        c = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                      [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], float)
        w = c @ frame[:3, :3].T + frame[:3, 3]
        faces = [(0, 3, 7, 4), (1, 5, 6, 2), (0, 4, 5, 1), (3, 2, 6, 7), (0, 1, 2, 3), (4, 7, 6, 5)]
        for i, f in enumerate(faces):
            if i == 4 and not bottom:
                continue
            self.quad(*w[list(f)], mats[i])
        # winding: faces listed so that normals point outwards

    def cylinder(self, base, radius: float, height: float, mat: int, segments: int = 10, top: bool = True) -> None:
        a = np.linspace(0, 2 * np.pi, segments + 1)
        ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1) * radius
        b = np.asarray(base, float)
        for i in range(segments):
            p0, p1 = b + ring[i], b + ring[i + 1]
            self.quad(p0, p1, p1 + [0, 0, height], p0 + [0, 0, height], mat)
            if top:
                c = b + [0, 0, height]
                self.add_tris(np.array([[c, p0 + [0, 0, height], p1 + [0, 0, height]]]), mat)

    def blob(self, centre, radii, mat: int, rng: np.random.Generator, subdiv: int = 2, rough: float = 0.18) -> None:
        """A lumpy ellipsoid (tree crown, bush): an icosphere displaced by smooth noise."""
        import trimesh

        s = trimesh.creation.icosphere(subdivisions=subdiv)
        v = s.vertices.copy()
        k = rng.standard_normal((6, 3))
        ph = rng.uniform(0, 2 * np.pi, 6)
        disp = sum(np.sin(v @ k[i] * (2.0 + 1.5 * i) + ph[i]) / (1 + 0.5 * i) for i in range(6)) / 2.5
        v = v * (1 + rough * disp)[:, None] * np.asarray(radii) + np.asarray(centre)
        self.add_tris(v[s.faces], mat)

    def build(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tris = np.concatenate(self.tris)
        mats = np.concatenate(self.mats)
        uvs = np.concatenate(self.uvs)
        return tris, mats, uvs


def planar_uv(tris: np.ndarray) -> np.ndarray:
    """Metric texture coordinates in each face's plane: u horizontal, v up (or x/y on floors)."""
    e1 = tris[:, 1] - tris[:, 0]
    e2 = tris[:, 2] - tris[:, 0]
    n = np.cross(e1, e2)
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-30
    up = np.array([0.0, 0.0, 1.0])
    t1 = np.cross(up, n)
    norm = np.linalg.norm(t1, axis=1, keepdims=True)
    flat = norm[:, 0] < 0.3
    t1 = np.where(flat[:, None], np.array([1.0, 0.0, 0.0]), t1 / np.maximum(norm, 1e-12))
    t2 = np.cross(n, t1)
    t2 = np.where(flat[:, None], np.array([0.0, 1.0, 0.0]), t2)
    return np.stack([np.einsum("fvk,fk->fv", tris, t1), np.einsum("fvk,fk->fv", tris, t2)], axis=2)


@dataclass
class Lighting:
    sun_dir: np.ndarray  # unit vector towards the sun (world)
    sun: np.ndarray  # RGB irradiance of the sun
    sky: np.ndarray  # RGB ambient from the sky dome
    horizon: np.ndarray  # sky colour at the horizon
    zenith: np.ndarray  # sky colour at the zenith
    clouds: float  # cloud cover 0..1
    exposure: float  # mean exposure multiplier


@dataclass
class World:
    """A static scene: triangles, per-face material ids and UVs, the materials, the light."""

    triangles: np.ndarray  # (F,3,3) float64 world coordinates
    material_ids: np.ndarray  # (F,) int32
    uvs: np.ndarray  # (F,3,2)
    materials: list[tx.Material]
    lighting: Lighting
    trajectory: Trajectory | None = None
    seed: int = 0
    _scene: object = field(default=None, repr=False)
    normals: np.ndarray = field(default=None, repr=False)

    def __post_init__(self) -> None:
        e1 = self.triangles[:, 1] - self.triangles[:, 0]
        e2 = self.triangles[:, 2] - self.triangles[:, 0]
        n = np.cross(e1, e2)
        self.normals = n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-30)

    @property
    def n_faces(self) -> int:
        return int(len(self.triangles))

    def material_index(self, name: str) -> int:
        for i, m in enumerate(self.materials):
            if m.name == name:
                return i
        raise KeyError(name)

    def to_trimesh(self):
        import trimesh

        v = self.triangles.reshape(-1, 3)
        f = np.arange(len(v)).reshape(-1, 3)
        return trimesh.Trimesh(vertices=v, faces=f, process=False)


# ---------------------------------------------------------------------------- materials
class MaterialTable:
    def __init__(self) -> None:
        self.items: list[tx.Material] = []
        self.by_name: dict[str, int] = {}

    def add(self, m: tx.Material) -> int:
        self.by_name[m.name] = len(self.items)
        self.items.append(m)
        return len(self.items) - 1

    def __getitem__(self, name: str) -> int:
        return self.by_name[name]


def make_materials(rng: np.random.Generator) -> MaterialTable:
    mt = MaterialTable()
    M = tx.Material  # noqa: N806
    mt.add(M("asphalt", tx.asphalt(rng), 2.5, reflectivity=0.12))
    mt.add(M("paint", tx.paint(rng), 2.0, reflectivity=0.7))
    mt.add(M("paving", tx.paving(rng), 2.5, reflectivity=0.25))
    mt.add(M("kerb", tx.concrete(rng), 2.0, reflectivity=0.3))
    mt.add(M("concrete", tx.concrete(rng), 4.0, reflectivity=0.3))
    mt.add(M("grass", tx.grass(rng), 3.0, reflectivity=0.4, lidar_roughness=0.02))
    mt.add(M("gravel", np.clip(tx.asphalt(rng) * np.array([2.2, 2.0, 1.7], np.float32), 0, 1), 3.0, reflectivity=0.3))
    mt.add(M("foliage", tx.foliage(rng), 1.5, reflectivity=0.45, lidar_roughness=0.06))
    mt.add(M("hedge", tx.foliage(rng), 1.2, reflectivity=0.45, lidar_roughness=0.04))
    mt.add(M("bark", tx.bark(rng), 1.0, reflectivity=0.3))
    mt.add(M("roof", tx.roof(rng), 4.0, reflectivity=0.1))
    mt.add(M("glass", tx.glass(rng), 2.0, reflectivity=0.05, dropout=0.6, glass=True))
    mt.add(M("metal", tx.metal(rng), 1.0, reflectivity=0.5))
    mt.add(M("darkmetal", tx.metal(rng, colour=(0.12, 0.13, 0.14)), 1.0, reflectivity=0.3))
    mt.add(M("rubber", tx.rubber(rng), 1.0, reflectivity=0.08, dropout=0.1))
    mt.add(M("carglass", tx.glass(rng) * 0.5, 1.0, reflectivity=0.05, dropout=0.5, glass=True))
    mt.add(M("frame_white", tx.metal(rng, colour=(0.85, 0.85, 0.82)), 1.0, reflectivity=0.6))
    mt.add(M("frame_dark", tx.metal(rng, colour=(0.15, 0.13, 0.12)), 1.0, reflectivity=0.2))
    mt.add(M("plastic_green", tx.metal(rng, colour=(0.1, 0.3, 0.15)), 1.0, reflectivity=0.3))
    mt.add(M("plastic_grey", tx.metal(rng, colour=(0.35, 0.36, 0.38)), 1.0, reflectivity=0.3))
    for i in range(4):
        mt.add(M(f"wood{i}", tx.planks(rng, vertical=bool(i % 2)), 2.0, reflectivity=0.35))
    for i in range(5):
        mt.add(M(f"brick{i}", tx.brick(rng), 1.6, reflectivity=0.3))
    for i in range(6):
        mt.add(M(f"plaster{i}", tx.plaster(rng), 3.0, reflectivity=0.45))
    for i in range(3):
        mt.add(M(f"stone{i}", tx.stone(rng), 3.0, reflectivity=0.4))
    colours = [(0.8, 0.8, 0.82), (0.05, 0.05, 0.06), (0.45, 0.46, 0.48), (0.55, 0.05, 0.05), (0.08, 0.15, 0.4),
               (0.25, 0.28, 0.25), (0.6, 0.55, 0.4), (0.7, 0.7, 0.72)]
    for i, c in enumerate(colours):
        mt.add(M(f"car{i}", tx.car_paint(rng, c), 1.0, reflectivity=0.15 + 0.5 * float(np.mean(c)),
                 dropout=0.25 if np.mean(c) < 0.1 else 0.0))
    for name in tx.POSTERS:
        mt.add(M(f"poster_{name}", tx.poster(name, rng), 1.0, reflectivity=0.5, decal=True))
    for k in range(3):
        mt.add(M(f"sign{k}", tx.sign_face(rng, k), 1.0, reflectivity=0.9, decal=True))
    return mt


def make_lighting(rng: np.random.Generator) -> Lighting:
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


# ---------------------------------------------------------------------------- street layout
@dataclass
class StreetParams:
    lane_width: float
    parking: bool
    road_half: float
    kerb_h: float
    sidewalk: float
    yard: float  # depth of the strip between sidewalk and facades (0: facades at the sidewalk)


class _Frame:
    """Local frame at arc length s along the road: x along the road, y to the left, z up."""

    @staticmethod
    def at(road: RoadPath, s: float, lateral: float, yaw_extra: float = 0.0, z: float = 0.0) -> np.ndarray:
        xy, t, _ = road.at(np.array([s]))
        t = t[0]
        n = np.array([-t[1], t[0]])
        p = xy[0] + lateral * n
        yaw = np.arctan2(t[1], t[0]) + yaw_extra
        c, si = np.cos(yaw), np.sin(yaw)
        f = np.eye(4)
        f[:3, :3] = [[c, -si, 0], [si, c, 0], [0, 0, 1]]
        f[:3, 3] = [p[0], p[1], z]
        return f


def _ribbon(b: MeshBuilder, road: RoadPath, s0: float, s1: float, lat0: float, lat1: float, z0: float, z1: float,
            mat: int, ds: float = 1.0, inner_limit: np.ndarray | None = None) -> None:
    """A strip following the road between lateral offsets lat0 < lat1 (z0/z1 heights at each side)."""
    n_seg = max(int(np.ceil((s1 - s0) / ds)), 1)
    s = np.linspace(s0, s1, n_seg + 1)
    xy, t, _ = road.at(s)
    nrm = np.stack([-t[:, 1], t[:, 0]], 1)
    a = xy + lat0 * nrm
    c = xy + lat1 * nrm
    pa = np.concatenate([a, np.full((len(s), 1), z0)], 1)
    pc = np.concatenate([c, np.full((len(s), 1), z1)], 1)
    if lat1 > lat0 or z1 != z0:
        q0, q1, q2, q3 = pa[:-1], pa[1:], pc[1:], pc[:-1]
    else:
        q0, q1, q2, q3 = pa[:-1], pc[:-1], pc[1:], pa[1:]
    tris = np.concatenate([np.stack([q0, q1, q2], 1), np.stack([q0, q2, q3], 1)])
    b.add_tris(tris, mat)


def _kerb_face(b: MeshBuilder, road: RoadPath, s0: float, s1: float, lat: float, h: float, mat: int, side: int) -> None:
    """Vertical kerb face at lateral ``lat``, facing the road centre."""
    s = np.linspace(s0, s1, max(int(np.ceil(s1 - s0)), 1) + 1)
    xy, t, _ = road.at(s)
    nrm = np.stack([-t[:, 1], t[:, 0]], 1)
    p = xy + lat * nrm
    lo = np.concatenate([p, np.zeros((len(s), 1))], 1)
    hi = np.concatenate([p, np.full((len(s), 1), h)], 1)
    if side > 0:  # left kerb faces -normal (towards the centre)
        tris = np.concatenate([np.stack([lo[:-1], hi[:-1], hi[1:]], 1), np.stack([lo[:-1], hi[1:], lo[1:]], 1)])
    else:
        tris = np.concatenate([np.stack([lo[:-1], lo[1:], hi[1:]], 1), np.stack([lo[:-1], hi[1:], hi[:-1]], 1)])
    b.add_tris(tris, mat)


def _lateral_room(road: RoadPath, s: np.ndarray, side: int) -> np.ndarray:
    """How far a ribbon can extend on one side before it folds over itself (inside of curves)."""
    _, _, k = road.at(s)
    inner = k * side > 0
    room = np.where(inner, 0.85 / np.maximum(np.abs(k), 1e-6), 1e6)
    # Take the minimum over a window: a tight bend ahead also limits the room here.
    from scipy.ndimage import minimum_filter1d

    return minimum_filter1d(room, size=61, mode="nearest")


class _Occupancy:
    """Distance to the road centre line, to keep buildings and trees out of the road on curves."""

    def __init__(self, road: RoadPath) -> None:
        from scipy.spatial import cKDTree

        self.tree = cKDTree(road.xy)

    def clear(self, pts_xy: np.ndarray, min_dist: float) -> bool:
        d, _ = self.tree.query(np.atleast_2d(pts_xy))
        return bool(np.all(d >= min_dist))


def _window_style(rng):
    return dict(
        w=rng.uniform(0.9, 1.6), h=rng.uniform(1.2, 1.9), sill=rng.uniform(0.8, 1.0), spacing=rng.uniform(2.3, 3.6),
        recess=rng.uniform(0.1, 0.25), frame=rng.choice(["frame_white", "frame_dark"]), mullion=rng.random() < 0.6,
    )


def _facade(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, length: float, height: float, floor_h: float,
            wall: int, ground_wall: int, rng: np.random.Generator) -> None:
    """Front wall in the local x-z plane (y=0, normal +y) with recessed windows, a door and a shop front."""
    st = _window_style(rng)
    frame_m = mt[st["frame"]]
    glass = mt["glass"]

    def to_w(p):
        p = np.asarray(p, float)
        return p @ f[:3, :3].T + f[:3, 3]

    def wall_quad(x0, x1, z0, z1, mat):
        if x1 - x0 < 1e-6 or z1 - z0 < 1e-6:
            return
        b.quad(to_w([x0, 0, z0]), to_w([x1, 0, z0]), to_w([x1, 0, z1]), to_w([x0, 0, z1]), mat)

    def hole(x0, x1, z0, z1, depth, inner, reveal, mullion=False):
        """A recessed opening: inner pane at y=-depth plus four reveal faces."""
        P = lambda x, y, z: to_w([x, y, z])  # noqa: E731, N806
        d = -depth
        b.quad(P(x0, d, z0), P(x1, d, z0), P(x1, d, z1), P(x0, d, z1), inner)
        b.quad(P(x0, 0, z0), P(x0, d, z0), P(x0, d, z1), P(x0, 0, z1), reveal)  # left reveal faces +x
        b.quad(P(x1, d, z0), P(x1, 0, z0), P(x1, 0, z1), P(x1, d, z1), reveal)  # right reveal faces -x
        b.quad(P(x0, 0, z1), P(x0, d, z1), P(x1, d, z1), P(x1, 0, z1), reveal)  # lintel faces -z
        b.quad(P(x0, d, z0), P(x0, 0, z0), P(x1, 0, z0), P(x1, d, z0), reveal)  # sill faces +z
        if mullion:
            xm = 0.5 * (x0 + x1)
            e = 0.03
            b.box(f, (xm - e, d, z0), (xm + e, d + 0.05, z1), frame_m)
            zm = z0 + 0.65 * (z1 - z0)
            b.box(f, (x0, d, zm - e), (x1, d + 0.05, zm + e), frame_m)

    # Ground floor: a door, maybe a shop window, maybe a poster, the rest wall.
    gh = floor_h + rng.uniform(0.0, 0.6)
    items = []
    door_w = rng.uniform(1.0, 1.6)
    door_x = rng.uniform(0.5, max(length - door_w - 0.5, 0.6))
    items.append((door_x, door_x + door_w, 0.05, min(2.3, gh - 0.3), "door"))
    if length > 7 and rng.random() < 0.55:
        sw = rng.uniform(2.5, min(5.0, length * 0.4))
        left = door_x > length / 2
        sx = rng.uniform(0.4, max(door_x - sw - 0.3, 0.5)) if left else rng.uniform(
            min(door_x + door_w + 0.4, length - sw - 0.3), max(length - sw - 0.3, door_x + door_w + 0.4))
        if sx + sw < length - 0.2 and (sx + sw < door_x - 0.2 or sx > door_x + door_w + 0.2):
            items.append((sx, sx + sw, 0.5, min(gh - 0.4, 2.8), "shop"))
    else:
        n_gw = int((length - 1) / st["spacing"])
        for k in range(n_gw):
            x0 = 0.5 + (k + 0.5) * (length - 1) / max(n_gw, 1) - st["w"] / 2
            if x0 + st["w"] < door_x - 0.2 or x0 > door_x + door_w + 0.2:
                items.append((x0, x0 + st["w"], st["sill"], min(st["sill"] + st["h"], gh - 0.3), "win"))
    items.sort()
    xs = [0.0] + [v for it in items for v in it[:2]] + [length]
    # Wall columns between items
    wall_quad(0, length, 0, 0.05, ground_wall)
    last = 0.0
    for x0, x1, z0, z1, kind in items:
        wall_quad(last, x0, 0.05, gh, ground_wall)
        wall_quad(x0, x1, 0.05, z0, ground_wall)
        wall_quad(x0, x1, z1, gh, ground_wall)
        if kind == "door":
            hole(x0, x1, z0, z1, 0.25, mt[f"wood{rng.integers(4)}"], ground_wall)
        elif kind == "shop":
            hole(x0, x1, z0, z1, 0.12, glass, frame_m)
            # Shop sign above the window: a poster decal slightly in front of the wall.
            name = tx.POSTERS[rng.integers(len(tx.POSTERS))]
            zs0, zs1 = z1 + 0.1, min(z1 + 0.8, gh - 0.05)
            if zs1 > zs0 + 0.3:
                P = lambda x, z: to_w([x, 0.03, z])  # noqa: E731, N806
                b.quad(P(x0, zs0), P(x1, zs0), P(x1, zs1), P(x0, zs1), mt[f"poster_{name}"],
                       uv=[[0, 1], [1, 1], [1, 0], [0, 0]])
        else:
            hole(x0, x1, z0, z1, st["recess"], glass, ground_wall, st["mullion"])
        last = x1
    wall_quad(last, length, 0.05, gh, ground_wall)
    del xs

    # Upper floors: a regular grid of windows.
    n_floors = max(int((height - gh) / floor_h), 0)
    n_cols = max(int(length / st["spacing"]), 1)
    pitch = length / n_cols
    wx = [(k + 0.5) * pitch - st["w"] / 2 for k in range(n_cols)]
    z = gh
    for fl in range(n_floors):
        z_top = gh + (fl + 1) * floor_h if fl < n_floors - 1 else height
        zw0 = z + st["sill"]
        zw1 = min(zw0 + st["h"], z_top - 0.3)
        wall_quad(0, length, z, zw0, wall)
        wall_quad(0, length, zw1, z_top, wall)
        last = 0.0
        for x0 in wx:
            x1 = x0 + st["w"]
            wall_quad(last, x0, zw0, zw1, wall)
            hole(x0, x1, zw0, zw1, st["recess"], glass, wall, st["mullion"])
            last = x1
        wall_quad(last, length, zw0, zw1, wall)
        # A protruding sill under each window: small boxes that catch light and cast shadows.
        for x0 in wx:
            b.box(f, (x0 - 0.05, 0.0, zw0 - 0.06), (x0 + st["w"] + 0.05, 0.07, zw0), mt["kerb"])
        z = z_top
    if height > z + 1e-6:
        wall_quad(0, length, z, height, wall)
    # A poster on a blank wall stretch sometimes.
    if rng.random() < 0.25 and n_floors == 0:
        pass


def _building(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, length: float, depth: float, height: float,
              rng: np.random.Generator) -> None:
    fam = rng.choice(["brick", "plaster", "stone"], p=[0.35, 0.45, 0.2])
    count = {"brick": 5, "plaster": 6, "stone": 3}[fam]
    wall = mt[f"{fam}{rng.integers(count)}"]
    ground = wall if rng.random() < 0.6 else mt[f"stone{rng.integers(3)}"]
    floor_h = rng.uniform(2.8, 3.4)
    _facade(b, mt, f, length, height, floor_h, wall, ground, rng)
    # Sides, back and roof.
    P = lambda x, y, z: np.asarray([x, y, z]) @ f[:3, :3].T + f[:3, 3]  # noqa: E731, N806
    b.quad(P(0, -depth, 0), P(0, 0, 0), P(0, 0, height), P(0, -depth, height), wall)  # left side, normal -x
    b.quad(P(length, 0, 0), P(length, -depth, 0), P(length, -depth, height), P(length, 0, height), wall)
    b.quad(P(length, -depth, 0), P(0, -depth, 0), P(0, -depth, height), P(length, -depth, height), wall)
    if rng.random() < 0.5:
        b.quad(P(0, -depth, height), P(0, 0, height), P(length, 0, height), P(length, -depth, height), mt["roof"])
        # Cornice / parapet along the top of the facade.
        trim = mt["kerb"] if rng.random() < 0.6 else wall
        b.box(f, (-0.05, -0.3, height - 0.35), (length + 0.05, 0.25, height), trim)
    else:
        # Pitched roof with the ridge parallel to the street.
        rh = rng.uniform(2.0, 4.0)
        r0, r1 = P(0, 0.3, height), P(length, 0.3, height)
        r2, r3 = P(length, -depth - 0.3, height), P(0, -depth - 0.3, height)
        ridge0, ridge1 = P(0, -depth / 2, height + rh), P(length, -depth / 2, height + rh)
        b.quad(r0, r1, ridge1, ridge0, mt["roof"])
        b.quad(r2, r3, ridge0, ridge1, mt["roof"])
        b.add_tris(np.array([[P(0, 0, height), ridge0, P(0, -depth, height)]]), wall)
        b.add_tris(np.array([[P(length, 0, height), P(length, -depth, height), ridge1]]), wall)


def _car(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, rng: np.random.Generator) -> None:
    """A car in a local frame centred on the ground under it, x forward: a side profile extruded across.

    The profile (bumper, bonnet, windscreen, roof, rear window, boot) gives the slanted glass and
    the silhouette of a real car; side windows are glass panels just outside the body sides.
    """
    L, W = rng.uniform(3.9, 4.9), rng.uniform(1.7, 1.85)  # noqa: N806
    body = mt[f"car{rng.integers(8)}"]
    cg = mt["carglass"]
    clear, belt = 0.3, rng.uniform(0.95, 1.05)
    roof_h = rng.uniform(1.4, 1.55)
    hatch = rng.random() < 0.4
    x_f, x_r = L / 2, -L / 2
    # Profile points (x, z), counter-clockwise from the front bottom; each edge's material follows.
    ws0 = x_f - L * rng.uniform(0.28, 0.33)  # windscreen foot
    ws1 = ws0 - rng.uniform(0.7, 0.9)  # windscreen top
    rr1 = x_r + (0.25 if hatch else L * rng.uniform(0.22, 0.27))  # rear window foot
    rr0 = rr1 + (0.35 if hatch else rng.uniform(0.5, 0.7))  # rear window top
    prof = [
        ((x_f, clear + 0.05), body), ((x_f + 0.02, belt - 0.25), body), ((x_f - 0.15, belt - 0.05), body),
        ((ws0, belt), cg), ((ws1, roof_h), body), ((rr0, roof_h), cg), ((rr1, belt + (0.0 if hatch else -0.02)), body),
        ((x_r + 0.03, belt - 0.05), body), ((x_r, clear + 0.05), body),
    ]
    pts = np.array([p for p, _ in prof])
    mats = [m for _, m in prof]
    hw = W / 2
    P = lambda x, y, z: np.asarray([x, y, z]) @ f[:3, :3].T + f[:3, 3]  # noqa: E731, N806
    n = len(pts)
    for i in range(n):
        (x0, z0), (x1, z1) = pts[i], pts[(i + 1) % n]
        m = mats[i] if i < n - 1 else body  # closing edge = underbody
        # Glass edges are narrower (the pillars are body colour).
        if m == cg:
            y_in = hw - 0.12
            b.quad(P(x0, -y_in, z0), P(x1, -y_in, z1), P(x1, y_in, z1), P(x0, y_in, z0), cg)
            for sgn in (-1, 1):
                b.quad(P(x0, sgn * hw, z0), P(x1, sgn * hw, z1), P(x1, sgn * y_in, z1), P(x0, sgn * y_in, z0), body)
        else:
            b.quad(P(x0, -hw, z0), P(x1, -hw, z1), P(x1, hw, z1), P(x0, hw, z0), m)
    # Sides: fan triangulation from the profile's centroid (the profile is star-shaped around it).
    c = pts.mean(axis=0)
    for sgn in (-1, 1):
        for i in range(n):
            (x0, z0), (x1, z1) = pts[i], pts[(i + 1) % n]
            b.add_tris(np.array([[P(c[0], sgn * hw, c[1]), P(x0, sgn * hw, z0), P(x1, sgn * hw, z1)]]), body)
        # Side windows: the greenhouse between windscreen and rear window, with a B pillar.
        y = sgn * (hw + 0.005)
        zb, zt = belt + 0.04, roof_h - 0.06
        xa, xb = ws0 - 0.12, rr1 + 0.1
        xm = 0.5 * (xa + xb)
        k_f = (ws1 - ws0) / (roof_h - belt)
        k_r = (rr0 - rr1) / (roof_h - belt)
        xa_t = ws0 + k_f * (zt - belt) - 0.08
        xb_t = rr1 + k_r * (zt - belt) + 0.08
        b.quad(P(xm + 0.06, y, zb), P(xa, y, zb), P(xa_t, y, zt), P(xm + 0.06, y, zt), cg)
        b.quad(P(xb, y, zb), P(xm - 0.06, y, zb), P(xm - 0.06, y, zt), P(xb_t, y, zt), cg)
        # Lights and number plates as thin panels on the ends.
    b.box(f, (x_f - 0.01, -hw + 0.12, belt - 0.3), (x_f + 0.04, -hw + 0.45, belt - 0.17), mt["frame_white"])
    b.box(f, (x_f - 0.01, hw - 0.45, belt - 0.3), (x_f + 0.04, hw - 0.12, belt - 0.17), mt["frame_white"])
    b.box(f, (x_r - 0.04, -hw + 0.1, belt - 0.28), (x_r + 0.01, -hw + 0.4, belt - 0.14), mt["car3"])
    b.box(f, (x_r - 0.04, hw - 0.4, belt - 0.28), (x_r + 0.01, hw - 0.1, belt - 0.14), mt["car3"])
    b.box(f, (x_r - 0.05, -0.26, clear + 0.25), (x_r + 0.01, 0.26, clear + 0.37), mt["frame_white"])
    b.box(f, (x_f - 0.01, -0.26, clear + 0.2), (x_f + 0.05, 0.26, clear + 0.32), mt["frame_white"])
    # Wheels: tyres with dark rims, sticking out of the body a little.
    r = rng.uniform(0.3, 0.34)
    a = np.linspace(0, 2 * np.pi, 13)
    for sx in (x_f - 0.85, x_r + 0.85):
        for sgn in (-1, 1):
            cen = np.array([sx, sgn * (hw - 0.1), r])
            ring = np.stack([sx + np.cos(a) * r, np.zeros_like(a), r + np.sin(a) * r], 1)
            y_out, y_in = sgn * (hw + 0.02), sgn * (hw - 0.22)
            for i in range(12):
                p0, p1 = ring[i], ring[i + 1]
                b.quad(P(p0[0], y_in, p0[2]), P(p1[0], y_in, p1[2]), P(p1[0], y_out, p1[2]), P(p0[0], y_out, p0[2]),
                       mt["rubber"])
                b.add_tris(np.array([[P(cen[0], y_out, cen[2]), P(p0[0], y_out, p0[2]), P(p1[0], y_out, p1[2])]]),
                           mt["darkmetal"] if i % 3 else mt["metal"])


def _tree(b: MeshBuilder, mt: MaterialTable, p: np.ndarray, rng: np.random.Generator, z: float) -> None:
    h = rng.uniform(2.5, 4.0)
    r = rng.uniform(0.1, 0.2)
    b.cylinder([p[0], p[1], z], r, h + 0.5, mt["bark"], segments=8, top=False)
    crown = rng.uniform(1.2, 2.2)
    for _ in range(rng.integers(3, 6)):
        off = rng.uniform(-0.7, 0.7, 3) * crown
        r = crown * rng.uniform(0.5, 0.8)
        c = [p[0] + off[0], p[1] + off[1], z + h + crown * 0.8 + off[2] * 0.6]
        b.blob(c, [r, r, r * rng.uniform(0.7, 1.0)], mt["foliage"], rng, subdiv=3, rough=0.3)


def _street_light(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, rng: np.random.Generator) -> None:
    h = rng.uniform(5.5, 8.0)
    m = mt["darkmetal"] if rng.random() < 0.5 else mt["metal"]
    c = f[:3, 3]
    b.cylinder(c, 0.09, h, m, segments=8)
    b.cylinder(c, 0.16, 0.8, m, segments=8)
    # Arm towards the road (local -y points to the road for a pole on the right side: frame y up to us)
    b.box(f, (-0.05, -1.6, h - 0.1), (0.05, 0.0, h), m)
    b.box(f, (-0.2, -1.9, h - 0.25), (0.2, -1.2, h - 0.05), m)


def _sign(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, rng: np.random.Generator) -> None:
    c = f[:3, 3]
    h = rng.uniform(2.2, 2.8)
    b.cylinder(c, 0.04, h, mt["metal"], segments=6)
    k = int(rng.integers(3))
    s = rng.uniform(0.6, 0.8)
    # Plate facing oncoming traffic (local -x), a decal quad plus a back face.
    P = lambda x, y, z: np.asarray([x, y, z]) @ f[:3, :3].T + f[:3, 3]  # noqa: E731, N806
    z0 = h - s
    b.quad(P(-0.06, s / 2, z0), P(-0.06, -s / 2, z0), P(-0.06, -s / 2, h), P(-0.06, s / 2, h), mt[f"sign{k}"],
           uv=[[0, 1], [1, 1], [1, 0], [0, 0]])
    b.quad(P(-0.04, -s / 2, z0), P(-0.04, s / 2, z0), P(-0.04, s / 2, h), P(-0.04, -s / 2, h), mt["metal"])


def _fence(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, length: float, rng: np.random.Generator) -> None:
    """Fence along local x from 0 to length (y=0): pickets, a board fence, or a hedge."""
    kind = rng.choice(["picket", "boards", "hedge", "wall"])
    h = rng.uniform(0.9, 1.8)
    if kind == "picket":
        m = mt[f"wood{rng.integers(4)}"] if rng.random() < 0.6 else mt["frame_white"]
        gap = rng.uniform(0.12, 0.2)
        for x in np.arange(0.0, length, gap):
            b.box(f, (x, -0.02, 0), (x + 0.07, 0.02, h), m)
        for zr in (0.25 * h, 0.8 * h):
            b.box(f, (0, -0.06, zr), (length, -0.02, zr + 0.08), m)
    elif kind == "boards":
        b.box(f, (0, -0.03, 0), (length, 0.03, h), mt[f"wood{rng.integers(4)}"])
        for x in np.arange(0.0, length + 0.01, 2.0):
            b.box(f, (x - 0.05, 0.03, 0), (x + 0.05, 0.1, h + 0.1), mt["darkmetal"])
    elif kind == "hedge":
        b.box(f, (0, -0.5, 0), (length, 0.3, h), mt["hedge"])
    else:
        b.box(f, (0, -0.15, 0), (length, 0.15, h * 0.7), mt[f"stone{rng.integers(3)}"])


def _clutter(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, rng: np.random.Generator) -> None:
    kind = rng.choice(["bin", "bollards", "bench", "box", "planter"])
    if kind == "bin":
        m = mt["plastic_green"] if rng.random() < 0.5 else mt["plastic_grey"]
        b.box(f, (-0.3, -0.3, 0), (0.3, 0.3, 1.05), m)
        b.box(f, (-0.32, -0.34, 1.05), (0.32, 0.32, 1.12), m)
    elif kind == "bollards":
        for x in np.arange(0, rng.uniform(3, 8), 1.5):
            b.cylinder(np.asarray([x, 0, 0]) @ f[:3, :3].T + f[:3, 3], 0.07, 0.9, mt["darkmetal"], segments=8)
    elif kind == "bench":
        w = mt[f"wood{rng.integers(4)}"]
        b.box(f, (0, -0.2, 0.42), (1.8, 0.2, 0.48), w)
        b.box(f, (0, 0.15, 0.5), (1.8, 0.2, 0.9), w)
        for x in (0.1, 1.6):
            b.box(f, (x, -0.2, 0), (x + 0.08, 0.2, 0.42), mt["darkmetal"])
    elif kind == "box":
        s = rng.uniform(0.4, 1.0)
        b.box(f, (0, 0, 0), (s * 1.3, s, s * 0.8), mt[f"wood{rng.integers(4)}"])
    else:
        b.box(f, (-0.5, -0.5, 0), (0.5, 0.5, 0.6), mt["concrete"])
        b.blob(np.asarray([0, 0, 0.9]) @ f[:3, :3].T + f[:3, 3], [0.55, 0.55, 0.45], mt["hedge"], rng, 1, 0.3)


def _treeline(b: MeshBuilder, mt: MaterialTable, road: RoadPath, lat: float, room, rng: np.random.Generator) -> None:
    """A far wall of woods: a vertical strip with a jagged top at lateral ``lat`` (only where it fits)."""
    s = np.arange(road.s[0], road.s[-1], 2.0)
    xy, t, _ = road.at(s)
    nrm = np.stack([-t[:, 1], t[:, 0]], 1)
    ok = room(s) > abs(lat) + 1.0
    jitter = np.cumsum(rng.normal(0, 0.6, len(s)))
    jitter -= np.linspace(jitter[0], jitter[-1], len(s))
    base = xy + (lat + np.clip(jitter, -4, 4))[:, None] * nrm
    top_h = np.clip(rng.uniform(8, 14) + np.cumsum(rng.normal(0, 1.0, len(s))) * 0.3, 5, 20)
    top_h += rng.uniform(-1.5, 1.5, len(s))
    for i in range(len(s) - 1):
        if not (ok[i] and ok[i + 1]):
            continue
        p0 = [base[i, 0], base[i, 1], -0.03]
        p1 = [base[i + 1, 0], base[i + 1, 1], -0.03]
        b.quad(p0, p1, [p1[0], p1[1], top_h[i + 1]], [p0[0], p0[1], top_h[i]], mt["foliage"])


def fft_noise_cached(seed: int) -> np.ndarray:
    return tx.fft_noise(256, 2.5, np.random.default_rng([seed, 12]))


def road_bump_texture(seed: int) -> np.ndarray:
    """Unit-variance periodic bumps with features of ~1.5 m at 0.25 m per texel (period 64 m)."""
    w = np.random.default_rng([seed, 14]).standard_normal((256, 256)).astype(np.float32)
    from scipy.ndimage import gaussian_filter

    n = gaussian_filter(w, 6.0, mode="wrap")
    return (n - n.mean()) / (n.std() + 1e-12)


def build_world(traj: Trajectory, seed: int) -> World:
    """The street around a trajectory's road. Deterministic in ``seed``."""
    rng = np.random.default_rng([seed, 1])
    mt = make_materials(np.random.default_rng([seed, 2]))
    light = make_lighting(np.random.default_rng([seed, 3]))
    road = traj.road
    b = MeshBuilder()

    lane = -2 * traj.lane_offset
    parking = traj.parking
    road_half = road.road_half
    kerb_h = rng.uniform(0.1, 0.16)
    sidewalk = rng.uniform(2.0, 4.0)
    s0, s1 = 0.0, road.length

    # Road surface and markings.
    # Two halves so that the camber (applied to the vertices below) makes a ridge at the centre line.
    # Strips of ~1 m so that the camber and the road's small unevenness (below) can shape it.
    n_strips = max(int(np.ceil(road_half / 1.0)), 1)
    for e0, e1 in zip(np.linspace(-road_half, road_half, 2 * n_strips + 1)[:-1],
                      np.linspace(-road_half, road_half, 2 * n_strips + 1)[1:]):
        _ribbon(b, road, s0, s1, e0, e1, 0.0, 0.0, mt["asphalt"], ds=1.0)
    zm = 0.01  # markings float 1 cm above the asphalt (coplanar faces would flicker; bumps bend both)
    dash, gap = rng.uniform(2.5, 4.0), rng.uniform(4.0, 8.0)
    pos = s0 + rng.uniform(0, gap)
    while pos < s1:
        _ribbon(b, road, pos, min(pos + dash, s1), -0.06, 0.06, zm, zm, mt["paint"], ds=1.0)
        pos += dash + gap
    for side in (-1, 1):
        lat = side * lane
        if parking:
            _ribbon(b, road, s0, s1, min(lat, lat + side * 0.12), max(lat, lat + side * 0.12), zm, zm, mt["paint"], 2.0)
    # Zebra crossings now and then.
    for zs in np.arange(s0 + rng.uniform(30, 80), s1 - 10, rng.uniform(60, 120)):
        for k in range(int(2 * lane / 1.0)):
            a = -lane + k * 1.0 + 0.1
            _ribbon(b, road, zs, zs + 3.0, a, a + 0.5, zm, zm, mt["paint"], ds=1.0)

    occ = _Occupancy(road)
    for side in (-1, 1):
        room = _lateral_room(road, road.s, side)

        def local_room(a: float, b: float, room=room) -> float:
            sel = (road.s >= a) & (road.s <= b)
            return float(room[sel].min()) if sel.any() else 1e6
        # Kerb and sidewalk.
        _kerb_face(b, road, s0, s1, side * road_half, kerb_h, mt["kerb"], side)
        inner, outer = road_half, road_half + 0.2
        lo, hi = (inner, outer) if side > 0 else (-outer, -inner)
        _ribbon(b, road, s0, s1, lo, hi, kerb_h, kerb_h, mt["kerb"], ds=1.0)
        edges = np.linspace(road_half + 0.2, road_half + sidewalk, max(int(sidewalk / 1.0), 1) + 1)
        for e0, e1 in zip(edges[:-1], edges[1:]):
            lo, hi = (e0, e1) if side > 0 else (-e1, -e0)
            _ribbon(b, road, s0, s1, lo, hi, kerb_h, kerb_h, mt["paving"], ds=1.0)
        # Ground beyond the sidewalk: grass, gravel or paving by stretches, as far as the curve allows.
        pos = s0
        while pos < s1:
            seg = rng.uniform(15, 40)
            m = rng.choice(["grass", "gravel", "paving", "grass"])
            inner, outer = road_half + sidewalk, min(road_half + sidewalk + 60.0, local_room(pos - 10, pos + seg + 10))
            if outer > inner + 0.5:
                # Tessellated (~1.5 m) so the yards can be bumpy: see the roughness below.
                edges = np.linspace(inner, outer, max(int((outer - inner) / 1.5), 1) + 1)
                for e0, e1 in zip(edges[:-1], edges[1:]):
                    lo, hi = (e0, e1) if side > 0 else (-e1, -e0)
                    _ribbon(b, road, pos, min(pos + seg, s1), lo, hi, kerb_h, kerb_h, mt[m], ds=1.5)
            pos += seg

        # Woods far behind the houses.
        _treeline(b, mt, road, side * rng.uniform(35.0, 55.0),
                  lambda q, room=room: np.interp(q, road.s, room), rng)

        # Buildings, with gaps holding yards, fences and trees.
        yard = rng.uniform(0.0, 3.0) if rng.random() < 0.6 else 0.0
        front = road_half + sidewalk + yard
        pos = s0 + rng.uniform(0, 5)
        while pos < s1 - 5:
            length = rng.uniform(7.0, 18.0)
            gap_here = rng.random() < 0.2
            if gap_here:
                glen = rng.uniform(4.0, 11.0)
                # A fence along the front of the gap and a tree or two behind it.
                sm = pos + (0 if side < 0 else glen)
                f = _Frame.at(road, sm, side * (front - 0.3), 0.0 if side < 0 else np.pi, kerb_h)
                _fence(b, mt, f, glen, rng)
                for _ in range(rng.integers(1, 4)):
                    tp = road.point(pos + rng.uniform(0, glen), side * (front + rng.uniform(2, 6)))
                    if occ.clear(tp, front):
                        if rng.random() < 0.6:
                            _tree(b, mt, tp, rng, kerb_h)
                        else:
                            rr = rng.uniform(0.6, 1.3)
                            b.blob([tp[0], tp[1], kerb_h + rr * 0.6], [rr, rr, rr * 0.8], mt["hedge"], rng, 2, 0.3)
                # A house or shed further back, seen through the gap (real streets rarely open onto fields).
                back = front + rng.uniform(7.0, 12.0)
                blen = rng.uniform(5.0, 12.0)
                bdep = min(rng.uniform(6.0, 10.0), local_room(pos - 5, pos + glen + 5) - back - 0.5)
                if side < 0:
                    fb = _Frame.at(road, pos, -back, 0.0, kerb_h)
                else:
                    fb = _Frame.at(road, pos + blen, back, np.pi, kerb_h)
                corners = np.array([[0, 0], [blen, 0], [blen, -bdep], [0, -bdep]])
                if bdep > 4.0 and occ.clear(corners @ fb[:2, :2].T + fb[:2, 3], back - 0.5):
                    _building(b, mt, fb, blen, bdep, rng.uniform(3.0, 9.0), rng)
                pos += glen
                continue
            depth = rng.uniform(8.0, 14.0)
            height = rng.choice([rng.uniform(4.5, 7.5), rng.uniform(8.0, 14.0), rng.uniform(14.0, 22.0)],
                                p=[0.3, 0.5, 0.2])
            setback = yard + rng.uniform(-0.2, 0.8) * (yard > 0)
            lat = road_half + sidewalk + setback
            # Local frame: x along the facade, y out of the facade (towards the road), z up.
            if side < 0:
                f = _Frame.at(road, pos, -lat, 0.0, kerb_h)
            else:
                f = _Frame.at(road, pos + length, lat, np.pi, kerb_h)
            corners = np.array([[0, 0], [length, 0], [length, -depth], [0, -depth], [length / 2, -depth / 2]])
            wc = corners @ f[:2, :2].T + f[:2, 3]
            depth = min(depth, local_room(pos - 5, pos + length + 5) - lat - 0.5)
            corners = np.array([[0, 0], [length, 0], [length, -depth], [0, -depth], [length / 2, -depth / 2]])
            wc = corners @ f[:2, :2].T + f[:2, 3]
            if depth > 4.0 and occ.clear(wc, lat - 0.5):
                _building(b, mt, f, length, depth, height, rng)
            pos += length + (rng.uniform(0.0, 0.5) if rng.random() < 0.3 else 0.0)

        # Street furniture on the sidewalk.
        pos = s0 + rng.uniform(0, 10)
        while pos < s1:
            lat_pole = side * (road_half + 0.55)
            f = _Frame.at(road, pos, lat_pole, 0.0 if side > 0 else np.pi, kerb_h)
            _street_light(b, mt, f, rng)
            pos += rng.uniform(20, 35)
        pos = s0 + rng.uniform(0, 20)
        while pos < s1:
            r = rng.random()
            lat = side * (road_half + rng.uniform(0.5, sidewalk - 0.6))
            f = _Frame.at(road, pos, lat, 0.0 if side < 0 else np.pi, kerb_h)
            if r < 0.35:
                _sign(b, mt, f, rng)
            elif r < 0.65:
                tp = road.point(pos, side * (road_half + min(1.3, sidewalk / 2)))
                _tree(b, mt, tp, rng, kerb_h)
            else:
                _clutter(b, mt, f, rng)
            pos += rng.uniform(6, 18)

        # Parked cars in the parking lane.
        if parking:
            pos = s0 + rng.uniform(0, 8)
            while pos < s1 - 3:
                if rng.random() < 0.72:
                    lat = side * (road_half - rng.uniform(0.95, 1.15))
                    f = _Frame.at(road, pos, lat, rng.uniform(-0.03, 0.03) + (np.pi if rng.random() < 0.3 else 0.0))
                    _car(b, mt, f, rng)
                pos += rng.uniform(5.2, 7.5) if rng.random() < 0.8 else rng.uniform(8, 15)

    tris, mats, uvs = b.build()
    missing = np.isnan(uvs[:, 0, 0])
    uvs[missing] = planar_uv(tris[missing])
    # Terrain: lift every vertex by the road's elevation profile at its arc length, the camber
    # at its lateral offset, and a gentle cross slope of the yards. Heights depend on x, y only,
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
    bump_tex = fft_noise_cached(seed)
    from camlidar.sim.render import remap_points

    gx = np.mod(v[:, 0] / 0.5, 256)
    gy = np.mod(v[:, 1] / 0.5, 256)
    bumps = remap_points(bump_tex, gx, gy, cv2.BORDER_WRAP)
    v[:, 2] += np.where(on_ground, 0.05 * ramp * bumps, 0.0)
    # Everywhere, the unevenness of a real road (~1 cm over a few metres): a perfectly planar
    # road gives the LiDAR sensor-fixed ground rings; real ones wobble with the world.
    v[:, 2] += 0.012 * remap_points(road_bump_texture(seed), np.mod(v[:, 0] / 0.25, 256), np.mod(v[:, 1] / 0.25, 256),
                                    cv2.BORDER_WRAP)
    tris = v.reshape(-1, 3, 3)

    # A ground plane far out, below everything, so that no ray escapes under the horizon.
    b = MeshBuilder()
    c = road.xy.mean(axis=0)
    r = road.length + 400.0
    g = float(v[:, 2].min()) - 0.3
    b.quad([c[0] - r, c[1] - r, g], [c[0] + r, c[1] - r, g], [c[0] + r, c[1] + r, g], [c[0] - r, c[1] + r, g],
           mt["grass"])
    t2, m2, u2 = b.build()
    u2 = planar_uv(t2)
    tris, mats, uvs = np.concatenate([tris, t2]), np.concatenate([mats, m2]), np.concatenate([uvs, u2])
    return World(tris, mats, uvs, mt.items, light, traj, seed)


# ---------------------------------------------------------------------------- moving traffic
@dataclass
class Mover:
    """A car driving along the road: its mesh in its own frame and where it is at each time."""

    tris: np.ndarray  # (F,3,3) in the car's frame (x forward, z up, origin on the ground)
    mats: np.ndarray
    uvs: np.ndarray
    s_of_t: object  # callable: time (s) -> arc length along the road
    lateral: float
    backwards: bool  # driving against the road's direction (the oncoming lane)


def make_movers(world: World, n: int, seed: int) -> list[Mover]:
    """``n`` cars in traffic: a car ahead in the ego lane (following the ego's speed) and oncoming cars."""
    traj = world.trajectory
    if n <= 0 or traj is None:
        return []
    rng = np.random.default_rng([seed, 13])
    mt = MaterialTable()
    for i, m in enumerate(world.materials):
        mt.by_name[m.name] = i
    movers = []
    for k in range(n):
        b = MeshBuilder()
        _car(b, mt, np.eye(4), rng)
        tris, mats, uvs = b.build()
        uvs = planar_uv(tris)
        if k == 0:
            gap = rng.uniform(12.0, 25.0)
            ego_t, ego_s = traj.times, traj.ego_s

            def s_lead(t, gap=gap, ego_t=ego_t, ego_s=ego_s):
                # Follows the ego car's progress at a gap, like the car in front in a queue.
                return float(np.interp(t, ego_t, ego_s, right=ego_s[-1])) + gap

            movers.append(Mover(tris, mats, uvs, s_lead, traj.lane_offset, False))
        else:
            s0 = traj.ego_s[0] + rng.uniform(15.0, 120.0)
            v = rng.uniform(5.0, 11.0)
            movers.append(Mover(tris, mats, uvs, lambda t, s0=s0, v=v: s0 - v * t, -traj.lane_offset, True))
    return movers


def mover_triangles(world: World, mover: Mover, t: float) -> np.ndarray:
    """The mover's triangles in the world at time ``t`` (on the road surface, heading along the lane)."""
    road = world.trajectory.road
    s = mover.s_of_t(t)
    xy, tan, _ = road.at(np.array([s]))
    heading = np.arctan2(tan[0, 1], tan[0, 0]) + (np.pi if mover.backwards else 0.0)
    nrm = np.array([-tan[0, 1], tan[0, 0]])
    p = xy[0] + mover.lateral * nrm
    z = float(road.height(np.array([s]))[0] + road.camber(np.array([mover.lateral]))[0])
    c, si = np.cos(heading), np.sin(heading)
    rot = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
    return mover.tris @ rot.T + np.array([p[0], p[1], z])


def world_with_movers(world: World, movers: list[Mover], t: float) -> World:
    """The static world plus the moving cars at time ``t``."""
    if not movers:
        return world
    tris = [world.triangles] + [mover_triangles(world, m, t) for m in movers]
    mats = [world.material_ids] + [m.mats for m in movers]
    uvs = [world.uvs] + [m.uvs for m in movers]
    return World(np.concatenate(tris), np.concatenate(mats), np.concatenate(uvs), world.materials, world.lighting,
                 world.trajectory, world.seed)
