"""The street's layout along the road: carriageway, kerbs, sidewalks, yards, and where things stand.

Everything follows the road centre line of the trajectory, so every trajectory kind drives
through a built-up street. Ribbons (strips at fixed lateral offsets) stop short of the centre
of curvature on the inside of bends, where they would fold over themselves, and buildings and
trees keep clear of the road. What the things look like is in ``buildings``, ``props`` and
``cars``; this module decides where they go, drawing from one generator in a fixed order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import minimum_filter1d
from scipy.spatial import cKDTree

from camlidar.sim.buildings import add_building
from camlidar.sim.cars import add_car
from camlidar.sim.materials import MaterialTable
from camlidar.sim.mesh import MeshBuilder
from camlidar.sim.props import add_clutter, add_fence, add_sign, add_street_light, add_tree, add_treeline
from camlidar.sim.trajectory import RoadPath


def road_frame(road: RoadPath, s: float, lateral: float, yaw_extra: float = 0.0, z: float = 0.0) -> np.ndarray:
    """Local frame (4x4) at arc length ``s`` along the road: x along the road, y to the left, z up."""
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


def ribbon(b: MeshBuilder, road: RoadPath, s0: float, s1: float, lat0: float, lat1: float, z0: float, z1: float,
           mat: int, ds: float = 1.0) -> None:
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


def kerb_face(b: MeshBuilder, road: RoadPath, s0: float, s1: float, lat: float, h: float, mat: int, side: int) -> None:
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


def lateral_room(road: RoadPath, s: np.ndarray, side: int) -> np.ndarray:
    """How far a ribbon can extend on one side before it folds over itself (inside of curves)."""
    _, _, k = road.at(s)
    inner = k * side > 0
    room = np.where(inner, 0.85 / np.maximum(np.abs(k), 1e-6), 1e6)
    # Take the minimum over a window: a tight bend ahead also limits the room here.
    return minimum_filter1d(room, size=61, mode="nearest")


class Occupancy:
    """Distance to the road centre line, to keep buildings and trees out of the road on curves."""

    def __init__(self, road: RoadPath) -> None:
        self.tree = cKDTree(road.xy)

    def clear(self, pts_xy: np.ndarray, min_dist: float) -> bool:
        d, _ = self.tree.query(np.atleast_2d(pts_xy))
        return bool(np.all(d >= min_dist))


@dataclass
class StreetSide:
    """One side of the street (``side`` -1: right of the centre line, +1: left) and what building it needs."""

    b: MeshBuilder
    mt: MaterialTable
    road: RoadPath
    rng: np.random.Generator
    occ: Occupancy
    side: int
    kerb_h: float
    sidewalk: float  # width from the kerb to the yards
    room: np.ndarray = field(init=False)  # lateral_room at road.s

    def __post_init__(self) -> None:
        self.room = lateral_room(self.road, self.road.s, self.side)

    def local_room(self, a: float, b: float) -> float:
        """The room on this side over arc lengths [a, b]."""
        sel = (self.road.s >= a) & (self.road.s <= b)
        return float(self.room[sel].min()) if sel.any() else 1e6


def add_carriageway(b: MeshBuilder, mt: MaterialTable, road: RoadPath, lane: float, parking: bool,
                    rng: np.random.Generator) -> None:
    """Asphalt kerb to kerb with the dashed centre line, parking-lane lines and the odd zebra crossing."""
    road_half = road.road_half
    s0, s1 = 0.0, road.length
    # Two halves so that the camber (applied to the vertices later) makes a ridge at the centre line.
    # Strips of ~1 m so that the camber and the road's small unevenness (later) can shape it.
    n_strips = max(int(np.ceil(road_half / 1.0)), 1)
    for e0, e1 in zip(np.linspace(-road_half, road_half, 2 * n_strips + 1)[:-1],
                      np.linspace(-road_half, road_half, 2 * n_strips + 1)[1:]):
        ribbon(b, road, s0, s1, e0, e1, 0.0, 0.0, mt["asphalt"], ds=1.0)
    zm = 0.01  # markings float 1 cm above the asphalt (coplanar faces would flicker; bumps bend both)
    dash, gap = rng.uniform(2.5, 4.0), rng.uniform(4.0, 8.0)
    pos = s0 + rng.uniform(0, gap)
    while pos < s1:
        ribbon(b, road, pos, min(pos + dash, s1), -0.06, 0.06, zm, zm, mt["paint"], ds=1.0)
        pos += dash + gap
    for side in (-1, 1):
        lat = side * lane
        if parking:
            ribbon(b, road, s0, s1, min(lat, lat + side * 0.12), max(lat, lat + side * 0.12), zm, zm, mt["paint"], 2.0)
    for zs in np.arange(s0 + rng.uniform(30, 80), s1 - 10, rng.uniform(60, 120)):
        for k in range(int(2 * lane / 1.0)):
            a = -lane + k * 1.0 + 0.1
            ribbon(b, road, zs, zs + 3.0, a, a + 0.5, zm, zm, mt["paint"], ds=1.0)


def _strips(st: StreetSide, s0: float, s1: float, edges, mat: int, ds: float) -> None:
    """Ribbons between consecutive unsigned lateral ``edges`` on this side, at the kerb's height."""
    for e0, e1 in zip(edges[:-1], edges[1:]):
        lo, hi = (e0, e1) if st.side > 0 else (-e1, -e0)
        ribbon(st.b, st.road, s0, s1, lo, hi, st.kerb_h, st.kerb_h, mat, ds=ds)


def _add_kerb_sidewalk_and_yards(st: StreetSide) -> None:
    """Kerb, paved sidewalk, then grass, gravel or paving by stretches, as far as the curve allows."""
    road, mt, rng, road_half = st.road, st.mt, st.rng, st.road.road_half
    s0, s1 = 0.0, road.length
    kerb_face(st.b, road, s0, s1, st.side * road_half, st.kerb_h, mt["kerb"], st.side)
    _strips(st, s0, s1, [road_half, road_half + 0.2], mt["kerb"], 1.0)
    edges = np.linspace(road_half + 0.2, road_half + st.sidewalk, max(int(st.sidewalk / 1.0), 1) + 1)
    _strips(st, s0, s1, edges, mt["paving"], 1.0)
    pos = s0
    while pos < s1:
        seg = rng.uniform(15, 40)
        m = rng.choice(["grass", "gravel", "paving", "grass"])
        inner = road_half + st.sidewalk
        outer = min(road_half + st.sidewalk + 60.0, st.local_room(pos - 10, pos + seg + 10))
        if outer > inner + 0.5:
            # Tessellated (~1.5 m) so that the yards can be bumpy (see the terrain in ``world``).
            edges = np.linspace(inner, outer, max(int((outer - inner) / 1.5), 1) + 1)
            _strips(st, pos, min(pos + seg, s1), edges, mt[m], 1.5)
        pos += seg


def _add_gap(st: StreetSide, pos: float, front: float) -> float:
    """A gap between buildings at ``pos``: a fence, a tree or bush or two, a house further back. Its length."""
    b, mt, road, rng, side, kerb_h = st.b, st.mt, st.road, st.rng, st.side, st.kerb_h
    glen = rng.uniform(4.0, 11.0)
    sm = pos + (0 if side < 0 else glen)
    add_fence(b, mt, road_frame(road, sm, side * (front - 0.3), 0.0 if side < 0 else np.pi, kerb_h), glen, rng)
    for _ in range(rng.integers(1, 4)):
        tp = road.point(pos + rng.uniform(0, glen), side * (front + rng.uniform(2, 6)))
        if st.occ.clear(tp, front):
            if rng.random() < 0.6:
                add_tree(b, mt, tp, rng, kerb_h)
            else:
                rr = rng.uniform(0.6, 1.3)
                b.blob([tp[0], tp[1], kerb_h + rr * 0.6], [rr, rr, rr * 0.8], mt["hedge"], rng, 2, 0.3)
    # A house or shed further back, seen through the gap (real streets rarely open onto fields).
    back = front + rng.uniform(7.0, 12.0)
    blen = rng.uniform(5.0, 12.0)
    bdep = min(rng.uniform(6.0, 10.0), st.local_room(pos - 5, pos + glen + 5) - back - 0.5)
    if side < 0:
        fb = road_frame(road, pos, -back, 0.0, kerb_h)
    else:
        fb = road_frame(road, pos + blen, back, np.pi, kerb_h)
    corners = np.array([[0, 0], [blen, 0], [blen, -bdep], [0, -bdep]])
    if bdep > 4.0 and st.occ.clear(corners @ fb[:2, :2].T + fb[:2, 3], back - 0.5):
        add_building(b, mt, fb, blen, bdep, rng.uniform(3.0, 9.0), rng)
    return glen


def _add_terrace_house(st: StreetSide, pos: float, length: float, yard: float) -> None:
    """A building of ``length`` from ``pos`` with its facade towards the road, if it fits beside the curve."""
    road, rng, side = st.road, st.rng, st.side
    depth = rng.uniform(8.0, 14.0)
    height = rng.choice([rng.uniform(4.5, 7.5), rng.uniform(8.0, 14.0), rng.uniform(14.0, 22.0)], p=[0.3, 0.5, 0.2])
    setback = yard + rng.uniform(-0.2, 0.8) * (yard > 0)
    lat = road.road_half + st.sidewalk + setback
    # Local frame: x along the facade, y out of the facade (towards the road), z up.
    if side < 0:
        f = road_frame(road, pos, -lat, 0.0, st.kerb_h)
    else:
        f = road_frame(road, pos + length, lat, np.pi, st.kerb_h)
    depth = min(depth, st.local_room(pos - 5, pos + length + 5) - lat - 0.5)
    corners = np.array([[0, 0], [length, 0], [length, -depth], [0, -depth], [length / 2, -depth / 2]])
    wc = corners @ f[:2, :2].T + f[:2, 3]
    if depth > 4.0 and st.occ.clear(wc, lat - 0.5):
        add_building(st.b, st.mt, f, length, depth, height, rng)


def _add_buildings(st: StreetSide) -> None:
    """A terrace of buildings behind the sidewalk (and the front yards, if any), with the odd gap."""
    rng = st.rng
    s0, s1 = 0.0, st.road.length
    yard = rng.uniform(0.0, 3.0) if rng.random() < 0.6 else 0.0
    front = st.road.road_half + st.sidewalk + yard
    pos = s0 + rng.uniform(0, 5)
    while pos < s1 - 5:
        length = rng.uniform(7.0, 18.0)  # drawn for a gap too, which does not use it
        if rng.random() < 0.2:
            pos += _add_gap(st, pos, front)
            continue
        _add_terrace_house(st, pos, length, yard)
        pos += length + (rng.uniform(0.0, 0.5) if rng.random() < 0.3 else 0.0)


def _add_furniture(st: StreetSide) -> None:
    """Street lights at the kerb; signs, trees and clutter on the sidewalk."""
    b, mt, road, rng, side, kerb_h = st.b, st.mt, st.road, st.rng, st.side, st.kerb_h
    road_half = road.road_half
    s0, s1 = 0.0, road.length
    pos = s0 + rng.uniform(0, 10)
    while pos < s1:
        f = road_frame(road, pos, side * (road_half + 0.55), 0.0 if side > 0 else np.pi, kerb_h)
        add_street_light(b, mt, f, rng)
        pos += rng.uniform(20, 35)
    pos = s0 + rng.uniform(0, 20)
    while pos < s1:
        r = rng.random()
        lat = side * (road_half + rng.uniform(0.5, st.sidewalk - 0.6))
        f = road_frame(road, pos, lat, 0.0 if side < 0 else np.pi, kerb_h)
        if r < 0.35:
            add_sign(b, mt, f, rng)
        elif r < 0.65:
            tp = road.point(pos, side * (road_half + min(1.3, st.sidewalk / 2)))
            add_tree(b, mt, tp, rng, kerb_h)
        else:
            add_clutter(b, mt, f, rng)
        pos += rng.uniform(6, 18)


def _add_parked_cars(st: StreetSide) -> None:
    """Cars in the parking lane, most facing the traffic's way, with gaps between them."""
    rng, s1 = st.rng, st.road.length
    pos = 0.0 + rng.uniform(0, 8)
    while pos < s1 - 3:
        if rng.random() < 0.72:
            lat = st.side * (st.road.road_half - rng.uniform(0.95, 1.15))
            f = road_frame(st.road, pos, lat, rng.uniform(-0.03, 0.03) + (np.pi if rng.random() < 0.3 else 0.0))
            add_car(st.b, st.mt, f, rng)
        pos += rng.uniform(5.2, 7.5) if rng.random() < 0.8 else rng.uniform(8, 15)


def add_street_side(st: StreetSide, parking: bool) -> None:
    """Everything on one side of the street, from the kerb out to the woods far behind the houses."""
    _add_kerb_sidewalk_and_yards(st)
    add_treeline(st.b, st.mt, st.road, st.side * st.rng.uniform(35.0, 55.0),
                 lambda q: np.interp(q, st.road.s, st.room), st.rng)
    _add_buildings(st)
    _add_furniture(st)
    if parking:
        _add_parked_cars(st)
