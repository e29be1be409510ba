"""Closest-hit ray casting with Embree (embreex, the engine behind trimesh's RayMeshIntersector).

Embree works in float32; the world is shifted to its bounding-box corner before it is handed
over (as trimesh does), and each hit's distance is recomputed in float64 from the plane of
the triangle it hit, so that depths and LiDAR ranges are exact to ~1e-9 m rather than to
float32's ~1e-5 m at street scale. Without embreex the slow pure-Python engine of trimesh is
used instead (same results, far slower).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Hits:
    face: np.ndarray  # (N,) int64, -1 where the ray hit nothing
    t: np.ndarray  # (N,) float64 distance along the unit direction (inf for misses)
    u: np.ndarray  # (N,) barycentric weight of vertex 1
    v: np.ndarray  # (N,) barycentric weight of vertex 2

    @property
    def hit(self) -> np.ndarray:
        return self.face >= 0


class RayCaster:
    def __init__(self, triangles: np.ndarray) -> None:
        self.triangles = np.asarray(triangles, dtype=np.float64)
        e1 = self.triangles[:, 1] - self.triangles[:, 0]
        e2 = self.triangles[:, 2] - self.triangles[:, 0]
        n = np.cross(e1, e2)
        self.normals = n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-30)
        self.origin = self.triangles.reshape(-1, 3).min(axis=0)
        self._scene = None
        self._fallback = None
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            self._scene = rtcore_scene.EmbreeScene()
            verts = (self.triangles.reshape(-1, 3) - self.origin).astype(np.float32)
            faces = np.arange(len(verts), dtype=np.int32).reshape(-1, 3)
            TriangleMesh(scene=self._scene, vertices=verts, indices=faces)
        except ImportError:  # pragma: no cover - embreex is a dependency; this is a safety net
            import trimesh

            v = self.triangles.reshape(-1, 3)
            mesh = trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3), process=False)
            self._fallback = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        """Closest hits of rays (origins (N,3) or (3,), unit directions (N,3))."""
        d = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins, dtype=np.float64).reshape(-1, 3), d.shape)
        n = d.shape[0]
        if n == 0:
            z = np.zeros(0)
            return Hits(np.zeros(0, np.int64), z, z, z)
        if self._scene is not None:
            res = self._scene.run((o - self.origin).astype(np.float32), d.astype(np.float32), output=1)
            face = res["primID"].astype(np.int64)
            face[res["geomID"] < 0] = -1
            u = res["u"].astype(np.float64)
            v = res["v"].astype(np.float64)
        else:  # pragma: no cover
            tri, ray, loc = self._fallback.intersects_id(o, d, multiple_hits=False, return_locations=True)
            face = np.full(n, -1, np.int64)
            face[ray] = tri
            u = np.zeros(n)
            v = np.zeros(n)
        hit = face >= 0
        t = np.full(n, np.inf)
        fi = face[hit]
        nrm = self.normals[fi]
        v0 = self.triangles[fi, 0]
        denom = np.einsum("ij,ij->i", d[hit], nrm)
        num = np.einsum("ij,ij->i", v0 - o[hit], nrm)
        safe = np.abs(denom) > 1e-12
        th = np.where(safe, num / np.where(safe, denom, 1.0), 0.0)
        if self._scene is not None:
            th = np.where(safe, th, res["tfar"][hit].astype(np.float64))
        t[hit] = th
        if self._scene is None:  # pragma: no cover
            p = o[hit] + th[:, None] * d[hit]
            tr = self.triangles[fi]
            from trimesh.triangles import points_to_barycentric

            bc = points_to_barycentric(tr, p)
            u[hit], v[hit] = bc[:, 1], bc[:, 2]
        return Hits(face, t, u, v)
