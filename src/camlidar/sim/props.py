"""Street furniture and vegetation in a local frame: trees, street lights, signs, fences, clutter, woods.

Each piece takes a local frame (4x4: x along the road or the fence, z up, origin on the ground)
or a ground point, and draws into a ``MeshBuilder`` with the street's materials.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from camlidar.sim.materials import MaterialTable
from camlidar.sim.mesh import MeshBuilder
from camlidar.sim.trajectory import RoadPath


def add_tree(b: MeshBuilder, mt: MaterialTable, p: np.ndarray, rng: np.random.Generator, z: float) -> None:
    """A tree at ground point ``p`` (x, y) on ground height ``z``: a trunk and a crown of a few lumpy blobs."""
    h = rng.uniform(2.5, 4.0)
    r = rng.uniform(0.1, 0.2)
    b.cylinder([p[0], p[1], z], r, h + 0.5, mt["bark"], segments=8, top=False)
    crown = rng.uniform(1.2, 2.2)
    for _ in range(rng.integers(3, 6)):
        off = rng.uniform(-0.7, 0.7, 3) * crown
        r = crown * rng.uniform(0.5, 0.8)
        c = [p[0] + off[0], p[1] + off[1], z + h + crown * 0.8 + off[2] * 0.6]
        b.blob(c, [r, r, r * rng.uniform(0.7, 1.0)], mt["foliage"], rng, subdiv=3, rough=0.3)


def add_street_light(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, rng: np.random.Generator) -> None:
    """A pole at the frame's origin with a base sleeve and an arm out over the road (local -y)."""
    h = rng.uniform(5.5, 8.0)
    m = mt["darkmetal"] if rng.random() < 0.5 else mt["metal"]
    c = f[:3, 3]
    b.cylinder(c, 0.09, h, m, segments=8)
    b.cylinder(c, 0.16, 0.8, m, segments=8)
    # Arm towards the road (local -y points to the road for a pole on the right side: frame y up to us)
    b.box(f, (-0.05, -1.6, h - 0.1), (0.05, 0.0, h), m)
    b.box(f, (-0.2, -1.9, h - 0.25), (0.2, -1.2, h - 0.05), m)


def add_sign(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, rng: np.random.Generator) -> None:
    """A traffic sign on a post at the frame's origin."""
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


def add_fence(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, length: float, rng: np.random.Generator) -> None:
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


def add_clutter(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, rng: np.random.Generator) -> None:
    """One piece of sidewalk clutter at the frame's origin: a bin, bollards, a bench, a crate or a planter."""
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


def add_treeline(b: MeshBuilder, mt: MaterialTable, road: RoadPath, lat: float,
                 room: Callable[[np.ndarray], np.ndarray], rng: np.random.Generator) -> None:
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
