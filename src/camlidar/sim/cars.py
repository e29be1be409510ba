"""Cars: the mesh of a parked or moving car, and moving traffic along the road.

A car is a side profile (bumper, bonnet, windscreen, roof, rear window, boot) extruded across
its width, with glass panels, lights, number plates and wheels, so its silhouette and its
slanted glass are those of a real car to both sensors.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from camlidar.sim.materials import MaterialTable
from camlidar.sim.mesh import MeshBuilder, World, planar_uv


def add_car(b: MeshBuilder, mt: MaterialTable, f: np.ndarray, rng: np.random.Generator) -> None:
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


@dataclass
class Mover:
    """A car driving along the road: its mesh in its own frame and where it is at each time."""

    tris: np.ndarray  # (F,3,3) in the car's frame (x forward, z up, origin on the ground)
    mats: np.ndarray
    uvs: np.ndarray
    s_of_t: Callable[[float], float]  # time (s) -> arc length along the road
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
        add_car(b, mt, np.eye(4), rng)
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
