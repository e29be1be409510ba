"""Road centre lines and the car's motion along them.

A trajectory is generated in two parts: the road (a planar curve given by its curvature as a
function of arc length) and the car's speed over time. The car drives in the right-hand lane,
with a little lateral wander and yaw jitter, and its body pitches when it brakes or
accelerates and rolls in curves (about 0.3–0.5° per m/s², like a passenger car), so even a
"straight" drive has the small rotations a real one has, while rotation-rich kinds (turns,
scurve, random) give the motion-based initialization the diversity it needs.

World frame: x east, y north, z up; the vehicle frame is x forward, y left, z up with its
origin on the ground.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from camlidar.errors import CamlidarError
from camlidar.geometry.sweep import PoseSpline
from camlidar.geometry.transforms import make_pose

KINDS = ("straight", "turns", "scurve", "stop-and-go", "random")
DT = 0.1  # 10 Hz, like KITTI
MOVING = 0.5  # m/s: slower frames count as standing when a speed is averaged
PRE_ROAD = 40.0  # metres of road behind the first frame
POST_ROAD = 140.0  # metres of road ahead of the last frame (what the camera can see)


@dataclass
class RoadPath:
    """A planar curve sampled every ``ds`` metres: positions, unit tangents, left normals, curvature."""

    s: np.ndarray
    xy: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    curvature: np.ndarray
    elevation: np.ndarray | None = None  # road height along s (gentle hills and bumps), metres
    crown: float = 0.0  # camber: the centre line is this much higher than the road edges
    road_half: float = 4.0  # half width of the carriageway (kerb to kerb)

    @classmethod
    def from_curvature(cls, kappa: np.ndarray, ds: float, start_xy=(0.0, 0.0), start_heading: float = 0.0) -> RoadPath:
        heading = start_heading + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
        tangent = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        steps = 0.5 * (tangent[1:] + tangent[:-1]) * ds
        xy = np.asarray(start_xy, float) + np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
        s = np.arange(len(kappa)) * ds
        return cls(s, xy, tangent, normal, np.asarray(kappa, float))

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, tangents and curvature at arc lengths ``s`` (linear interpolation)."""
        s = np.clip(np.asarray(s, float), self.s[0], self.s[-1])
        xy = np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], -1)
        t = np.stack([np.interp(s, self.s, self.tangent[:, 0]), np.interp(s, self.s, self.tangent[:, 1])], -1)
        t /= np.linalg.norm(t, axis=-1, keepdims=True)
        k = np.interp(s, self.s, self.curvature)
        return xy, t, k

    def height(self, s: np.ndarray) -> np.ndarray:
        if self.elevation is None:
            return np.zeros_like(np.asarray(s, float))
        return np.interp(s, self.s, self.elevation)

    def grade(self, s: np.ndarray) -> np.ndarray:
        if self.elevation is None:
            return np.zeros_like(np.asarray(s, float))
        return np.interp(s, self.s, np.gradient(self.elevation, self.s))

    def camber(self, lateral: np.ndarray) -> np.ndarray:
        """Height of the cambered road surface above its edges at lateral offsets."""
        lat = np.abs(np.asarray(lateral, float))
        return self.crown * np.clip(1.0 - lat / self.road_half, 0.0, 1.0)

    def locate(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and signed lateral offset (left positive) of points (N,2) relative to the centre line."""
        tree = getattr(self, "_tree", None)
        if tree is None:
            tree = cKDTree(self.xy)
            object.__setattr__(self, "_tree", tree)
        _, k = tree.query(xy)
        d = xy - self.xy[k]
        s = self.s[k] + np.einsum("ij,ij->i", d, self.tangent[k])
        lat = np.einsum("ij,ij->i", d, self.normal[k])
        return s, lat

    def point(self, s: float, lateral: float) -> np.ndarray:
        xy, t, _ = self.at(np.array([s]))
        n = np.array([-t[0, 1], t[0, 0]])
        return xy[0] + lateral * n


@dataclass
class Trajectory:
    kind: str
    times: np.ndarray  # (n,) seconds
    poses: np.ndarray  # (n,4,4) T_world_vehicle
    road: RoadPath
    ego_s: np.ndarray  # (n,) arc length of each frame along the road
    lane_offset: float  # lateral position of the lane centre (negative: right of the centre line)
    parking: bool = True  # parking lanes along both kerbs
    speeds: np.ndarray | None = None  # (n,) the speed profile along the road, m/s

    @property
    def mean_speed(self) -> float:
        """Mean speed over the moving frames (v > 0.5 m/s; any v > 0 for a crawl below that), m/s.

        What ``make_trajectory``'s ``speed`` sets; 0 for a drive that never moves.
        """
        v = _grad(self.ego_s, DT) if self.speeds is None else self.speeds
        moving = v > MOVING
        if not moving.any():
            moving = v > 0.0
        return float(v[moving].mean()) if moving.any() else 0.0

    @functools.cached_property
    def _spline(self) -> PoseSpline | None:
        return PoseSpline(self.times, self.poses) if len(self.times) >= 2 else None

    def pose_at(self, times: np.ndarray) -> np.ndarray:
        """T_world_vehicle (N,4,4) at any ``times`` (N,) seconds.

        A C2 cubic spline of the positions and a C2 rotation spline (scipy's RotationSpline)
        through the 10 Hz poses; exactly ``poses[i]`` at ``times[i]``. Outside the frames' span
        (a rolling sweep starts 50 ms before the first frame's timestamp and ends 50 ms after the
        last's) the end's velocity and angular rate continue unchanged. One frame only: it
        moves straight along its x axis at its speed, without turning.

        Measured: on "turns" at 12 m/s, a scan deskewed by linear interpolation between the
        poses (camlidar.geometry.sweep) is off this spline by 8 mm median, 2.7 cm at most. At
        stop-and-go's halts (the speed reaches 0 with a kink) the spline rings: up to 7 cm/s,
        creeping back by under 3 cm/s (< 7 mm over a sweep; 3 seeds of 200 frames).
        """
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if self._spline is None:
            out = np.tile(np.eye(4), (len(t), 1, 1))
            v = 0.0 if self.speeds is None else float(self.speeds[0])
            out[:, :3, :3] = self.poses[0, :3, :3]
            out[:, :3, 3] = self.poses[0, :3, 3] + (t - self.times[0])[:, None] * v * self.poses[0, :3, 0]
            return out
        out = self._spline(t)
        # At the frames' own times the spline is the pose up to rounding; make it exact, so
        # that the image rendered at a frame's time and poses.txt agree bit for bit.
        k = np.clip(np.searchsorted(self.times, t), 0, len(self.times) - 1)
        for cand in (k, np.maximum(k - 1, 0)):
            at_knot = np.abs(self.times[cand] - t) <= 1e-12
            out[at_knot] = self.poses[cand[at_knot]]
        return out


def _smooth_noise(n: int, corr: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth (differentiable) unit-variance noise: white noise low-passed with a Gaussian of ``corr`` samples.

    Smooth, not a random walk: a car's position, heading and body angles change smoothly at
    10 Hz, and jerky ground truth would be unlike any real drive.
    """
    pad = int(4 * corr) + 1
    w = rng.standard_normal(n + 2 * pad)
    x = gaussian_filter1d(w, max(corr, 1e-3), mode="wrap")[pad:pad + n]
    return x / (np.sqrt(1.0 / (2.0 * np.sqrt(np.pi) * max(corr, 1e-3))) + 1e-12)


def _grad(x: np.ndarray, dt: float) -> np.ndarray:
    return np.gradient(x, dt) if len(x) > 1 else np.zeros_like(x)


def _speed_profile(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n) * DT
    if kind == "straight":
        v = rng.uniform(7.0, 10.0) + 0.3 * _smooth_noise(n, 30, rng)
    elif kind == "turns":
        v = rng.uniform(5.0, 7.0) + 0.3 * _smooth_noise(n, 30, rng)
    elif kind == "scurve":
        v = rng.uniform(6.0, 8.0) + 0.3 * _smooth_noise(n, 30, rng)
    elif kind == "stop-and-go":
        # Accelerate, cruise, brake to a halt, wait, and go again (a queue at lights).
        period = rng.uniform(6.0, 9.0)
        phase = (t / period + rng.uniform(0, 0.3)) % 1.0
        vmax = rng.uniform(5.0, 8.0)
        v = vmax * np.clip(np.sin(np.pi * np.clip(phase / 0.8, 0, 1)) * 1.3, 0, 1)
        v = np.where(phase > 0.8, 0.0, v)
    elif kind == "random":
        v = np.clip(rng.uniform(4.0, 9.0) + 2.0 * _smooth_noise(n, 25, rng), 1.0, 12.0)
    else:
        raise CamlidarError(f"unknown trajectory '{kind}': choose one of {', '.join(KINDS)}")
    return np.clip(v, 0.0, 14.0)


def _curvature_profile(kind: str, s: np.ndarray, start: float, rng: np.random.Generator) -> np.ndarray:
    k = np.zeros_like(s)
    ds = s[1] - s[0]
    if kind in ("straight", "stop-and-go"):
        k += 2e-4 * _smooth_noise(len(s), 200 / ds, rng)
    elif kind == "turns":
        # Straights and turns (radius 12-22 m, 45-90 degrees) alternating left and right,
        # with clothoid-like ramps so the heading rate is continuous.
        # The first turn is under way at the first frame: even a short drive turns.
        pos = start - rng.uniform(2.0, 8.0)
        sign = rng.choice([-1.0, 1.0])
        while pos < s[-1]:
            radius = rng.uniform(12.0, 22.0)
            angle = np.radians(rng.uniform(45.0, 90.0))
            length = radius * angle
            ramp = min(6.0, length / 3)
            seg = (s >= pos) & (s < pos + length)
            u = (s[seg] - pos) / ramp
            w = np.clip(np.minimum(u, (length - (s[seg] - pos)) / ramp), 0, 1)
            k[seg] = sign * w / radius
            pos += length + rng.uniform(8.0, 20.0)
            sign = -sign if rng.random() < 0.7 else sign
    elif kind == "scurve":
        wavelength = rng.uniform(50.0, 80.0)
        amp = 1.0 / rng.uniform(22.0, 35.0)
        k = amp * np.sin(2 * np.pi * (s - start) / wavelength + rng.uniform(0, 2 * np.pi))
    elif kind == "random":
        k = np.clip(0.025 * _smooth_noise(len(s), 25 / ds, rng), -1 / 15, 1 / 15)
    return k


def _scale_speed(v: np.ndarray, speed: float) -> np.ndarray:
    """``v`` scaled so that its mean over the moving frames (v > 0.5 m/s) is ``speed``.

    Scaling moves frames across the 0.5 m/s line (stop-and-go's slow ends), which changes the
    set averaged over: a few fixed-point steps settle it (one or two in practice). A profile
    that never moves stays still.
    """
    if speed == 0.0:
        return np.zeros_like(v)
    scale = 1.0
    for _ in range(10):
        moving = v * scale > MOVING
        if not moving.any():
            moving = v > 0.0
            if not moving.any():
                return v
        new = speed / float(v[moving].mean())
        if new == scale:
            break
        scale = new
    return v * scale


def make_trajectory(kind: str, n_frames: int, rng: np.random.Generator, speed: float | None = None) -> Trajectory:
    """The road and the car's poses for ``n_frames`` frames at 10 Hz.

    ``speed`` (m/s): the kind's speed profile scaled to this mean over its moving frames
    (v > 0.5 m/s; stop-and-go keeps its stops); None keeps the kind's own city speed (5-10
    m/s), and the very bytes of earlier versions. The road is as long as the travel needs.
    """
    if kind not in KINDS:
        raise CamlidarError(f"unknown trajectory '{kind}': choose one of {', '.join(KINDS)}")
    if speed is not None and not (np.isfinite(speed) and speed >= 0.0):
        raise CamlidarError(f"--speed must be 0 or more m/s, got {speed}")
    n = max(int(n_frames), 1)
    v = _speed_profile(kind, n, rng)
    if speed is not None:
        v = _scale_speed(v, float(speed))
    travel = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])
    ds = 0.5
    s = np.arange(0.0, PRE_ROAD + travel[-1] + POST_ROAD + ds, ds)
    kappa = _curvature_profile(kind, s, PRE_ROAD, rng)
    road = RoadPath.from_curvature(kappa, ds, start_heading=rng.uniform(-np.pi, np.pi))
    # Gentle hills (grades up to ~3 %) and small bumps: real roads are not flat, and a flat
    # plane would give every scan the same ground rings, a trap for scan matching.
    elev = np.zeros_like(s)
    for lo, hi, amp in ((80.0, 160.0, (0.1, 0.4)), (20.0, 40.0, (0.02, 0.07)), (5.0, 9.0, (0.003, 0.01))):
        lam = rng.uniform(lo, hi)
        elev += rng.uniform(*amp) * np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi))
    road.elevation = elev - elev[int(PRE_ROAD / ds)]
    lane_width = rng.uniform(3.0, 3.5)
    parking = bool(rng.random() < 0.7)
    road.road_half = lane_width + (2.2 if parking else 0.3)
    road.crown = rng.uniform(0.03, 0.08)
    lane_offset = -lane_width / 2
    ego_s = PRE_ROAD + travel
    xy, tan, kap = road.at(ego_s)
    heading = np.arctan2(tan[:, 1], tan[:, 0])
    # Lateral wander in the lane; the car points where it goes (no side slip), so the heading
    # follows the wander's slope along the road.
    wander = 0.15 * _smooth_noise(n, 25, rng)
    step = np.maximum(_grad(travel, 1.0), 1e-3)
    heading = heading + np.arctan(_grad(wander, 1.0) / step) * (v > 0.3)
    normal = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
    pos = xy + (lane_offset + wander)[:, None] * normal

    acc = _grad(v, DT)
    lat = v * v * kap
    # The body follows the road (grade, camber) and pitches/rolls on its springs.
    lat_pos = lane_offset + wander
    pitch = (np.radians(-0.4) * acc - np.arctan(road.grade(ego_s)) + np.radians(0.06) * _smooth_noise(n, 2.5, rng))
    camber_slope = road.crown / road.road_half * np.sign(-lat_pos)  # rising towards the centre line
    roll = np.radians(0.4) * lat + np.arctan(camber_slope) + np.radians(0.06) * _smooth_noise(n, 2.5, rng)
    bounce = 0.008 * _smooth_noise(n, 2.5, rng) + road.height(ego_s) + road.camber(lat_pos)

    poses = np.empty((n, 4, 4))
    for i in range(n):
        cy, sy = np.cos(heading[i]), np.sin(heading[i])
        cp, sp = np.cos(pitch[i]), np.sin(pitch[i])
        cr, sr = np.cos(roll[i]), np.sin(roll[i])
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        poses[i] = make_pose(rz @ ry @ rx, np.array([pos[i, 0], pos[i, 1], bounce[i]]))
    return Trajectory(kind, np.arange(n) * DT, poses, road, ego_s, lane_offset, parking, v)
