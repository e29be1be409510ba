"""Triangle soups and the static world: a mesh builder, planar texture coordinates, the light.

A world is one triangle mesh with unshared vertices, a material and texture coordinates per
face. Texture coordinates are in metres in the plane of each face (continuous across coplanar
faces); "decal" materials (posters, signs) use [0,1] over their quad instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from camlidar.sim import textures as tx
from camlidar.sim.trajectory import Trajectory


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
        # Corner order of each face chosen so that its normal points outwards.
        faces = [(0, 3, 7, 4), (1, 5, 6, 2), (0, 4, 5, 1), (3, 2, 6, 7), (0, 1, 2, 3), (4, 7, 6, 5)]
        for i, f in enumerate(faces):
            if i == 4 and not bottom:
                continue
            self.quad(*w[list(f)], mats[i])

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
        import trimesh  # ~0.8 s to import; only its icosphere is needed, so only a world build pays for it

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
    normals: np.ndarray = field(default=None, repr=False)

    def __post_init__(self) -> None:
        e1 = self.triangles[:, 1] - self.triangles[:, 0]
        e2 = self.triangles[:, 2] - self.triangles[:, 0]
        n = np.cross(e1, e2)
        self.normals = n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-30)

    @property
    def n_faces(self) -> int:
        return int(len(self.triangles))
