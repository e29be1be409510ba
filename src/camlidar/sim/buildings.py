"""Terraced buildings in a local frame: facades with recessed windows, doors and shop fronts, roofs.

Windows, doors and shop fronts are real recesses (an inner pane and four reveal faces), so the
depth edges the LiDAR sees coincide with the image edges the camera sees.
"""

from __future__ import annotations

import numpy as np

from camlidar.sim import textures as tx
from camlidar.sim.materials import MaterialTable
from camlidar.sim.mesh import MeshBuilder


def _window_style(rng: np.random.Generator) -> dict:
    return dict(
        w=rng.uniform(0.9, 1.6), h=rng.uniform(1.2, 1.9), sill=rng.uniform(0.8, 1.0), spacing=rng.uniform(2.3, 3.6),
        recess=rng.uniform(0.1, 0.25), frame=rng.choice(["frame_white", "frame_dark"]), mullion=rng.random() < 0.6,
    )


class _Wall:
    """Drawing on a facade: local x along it, y out of it (towards the road), z up; the wall plane is y=0."""

    def __init__(self, b: MeshBuilder, f: np.ndarray, frame_mat: int) -> None:
        self.b = b
        self.f = f
        self.frame_mat = frame_mat

    def to_w(self, p) -> np.ndarray:
        p = np.asarray(p, float)
        return p @ self.f[:3, :3].T + self.f[:3, 3]

    def quad(self, x0: float, x1: float, z0: float, z1: float, mat: int) -> None:
        """A stretch of wall in the plane y=0 (nothing for an empty stretch)."""
        if x1 - x0 < 1e-6 or z1 - z0 < 1e-6:
            return
        to_w = self.to_w
        self.b.quad(to_w([x0, 0, z0]), to_w([x1, 0, z0]), to_w([x1, 0, z1]), to_w([x0, 0, z1]), mat)

    def hole(self, x0: float, x1: float, z0: float, z1: float, depth: float, inner: int, reveal: int,
             mullion: bool = False) -> None:
        """A recessed opening: inner pane at y=-depth plus four reveal faces."""
        b = self.b
        P = lambda x, y, z: self.to_w([x, y, z])  # noqa: E731, N806
        d = -depth
        b.quad(P(x0, d, z0), P(x1, d, z0), P(x1, d, z1), P(x0, d, z1), inner)
        b.quad(P(x0, 0, z0), P(x0, d, z0), P(x0, d, z1), P(x0, 0, z1), reveal)  # left reveal faces +x
        b.quad(P(x1, d, z0), P(x1, 0, z0), P(x1, 0, z1), P(x1, d, z1), reveal)  # right reveal faces -x
        b.quad(P(x0, 0, z1), P(x0, d, z1), P(x1, d, z1), P(x1, 0, z1), reveal)  # lintel faces -z
        b.quad(P(x0, d, z0), P(x0, 0, z0), P(x1, 0, z0), P(x1, d, z0), reveal)  # sill faces +z
        if mullion:
            xm = 0.5 * (x0 + x1)
            e = 0.03
            b.box(self.f, (xm - e, d, z0), (xm + e, d + 0.05, z1), self.frame_mat)
            zm = z0 + 0.65 * (z1 - z0)
            b.box(self.f, (x0, d, zm - e), (x1, d + 0.05, zm + e), self.frame_mat)


def _ground_floor_openings(length: float, gh: float, st: dict, rng: np.random.Generator) -> list[tuple]:
    """The ground floor's door and shop window or windows as (x0, x1, z0, z1, kind), sorted along x."""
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
    return items


def _ground_floor(wall: _Wall, mt: MaterialTable, items: list[tuple], length: float, gh: float, ground_wall: int,
                  st: dict, rng: np.random.Generator) -> None:
    """Wall up to ``gh`` around the openings, and the openings: a wooden door, glazing, a shop sign."""
    glass = mt["glass"]
    wall.quad(0, length, 0, 0.05, ground_wall)
    last = 0.0
    for x0, x1, z0, z1, kind in items:
        wall.quad(last, x0, 0.05, gh, ground_wall)
        wall.quad(x0, x1, 0.05, z0, ground_wall)
        wall.quad(x0, x1, z1, gh, ground_wall)
        if kind == "door":
            wall.hole(x0, x1, z0, z1, 0.25, mt[f"wood{rng.integers(4)}"], ground_wall)
        elif kind == "shop":
            wall.hole(x0, x1, z0, z1, 0.12, glass, wall.frame_mat)
            # Shop sign above the window: a poster decal slightly in front of the wall.
            name = tx.POSTERS[rng.integers(len(tx.POSTERS))]
            zs0, zs1 = z1 + 0.1, min(z1 + 0.8, gh - 0.05)
            if zs1 > zs0 + 0.3:
                P = lambda x, z: wall.to_w([x, 0.03, z])  # noqa: E731, N806
                wall.b.quad(P(x0, zs0), P(x1, zs0), P(x1, zs1), P(x0, zs1), mt[f"poster_{name}"],
                            uv=[[0, 1], [1, 1], [1, 0], [0, 0]])
        else:
            wall.hole(x0, x1, z0, z1, st["recess"], glass, ground_wall, st["mullion"])
        last = x1
    wall.quad(last, length, 0.05, gh, ground_wall)


def _upper_floors(wall: _Wall, mt: MaterialTable, length: float, height: float, gh: float, floor_h: float,
                  wall_mat: int, st: dict) -> None:
    """A regular grid of windows with protruding sills, floor by floor from ``gh`` up to ``height``."""
    n_floors = max(int((height - gh) / floor_h), 0)
    n_cols = max(int(length / st["spacing"]), 1)
    pitch = length / n_cols
    wx = [(k + 0.5) * pitch - st["w"] / 2 for k in range(n_cols)]
    z = gh
    for fl in range(n_floors):
        z_top = gh + (fl + 1) * floor_h if fl < n_floors - 1 else height
        zw0 = z + st["sill"]
        zw1 = min(zw0 + st["h"], z_top - 0.3)
        wall.quad(0, length, z, zw0, wall_mat)
        wall.quad(0, length, zw1, z_top, wall_mat)
        last = 0.0
        for x0 in wx:
            x1 = x0 + st["w"]
            wall.quad(last, x0, zw0, zw1, wall_mat)
            wall.hole(x0, x1, zw0, zw1, st["recess"], mt["glass"], wall_mat, st["mullion"])
            last = x1
        wall.quad(last, length, zw0, zw1, wall_mat)
        # A protruding sill under each window: small boxes that catch light and cast shadows.
        for x0 in wx:
            wall.b.box(wall.f, (x0 - 0.05, 0.0, zw0 - 0.06), (x0 + st["w"] + 0.05, 0.07, zw0), mt["kerb"])
        z = z_top
    if height > z + 1e-6:
        wall.quad(0, length, z, height, wall_mat)


def _facade(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, length: float, height: float, floor_h: float,
           wall: int, ground_wall: int, rng: np.random.Generator) -> None:
    """Front wall in the local x-z plane (y=0, normal +y) with recessed windows, a door and a shop front."""
    st = _window_style(rng)
    w = _Wall(b, f, mt[st["frame"]])
    gh = floor_h + rng.uniform(0.0, 0.6)
    items = _ground_floor_openings(length, gh, st, rng)
    _ground_floor(w, mt, items, length, gh, ground_wall, st, rng)
    _upper_floors(w, mt, length, height, gh, floor_h, wall, st)
    # A draw once meant for posters on blank walls (never drawn): kept so that every later draw,
    # and so every world of a seed, stays what it was.
    rng.random()


def add_building(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, length: float, depth: float, height: float,
             rng: np.random.Generator) -> None:
    """A building with its facade on the local x axis (0..length), ``depth`` behind it (-y), flat or pitched roof."""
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
