"""Where the image edges say a calibration should be: a search of the edge agreement around it.

The evidence for trusting a calibration has to be something its fit did not optimise. Here it
is the agreement of the scans' depth contours with the image edges (Levinson & Thrun's
objective, :mod:`camlidar.alignment`) on frames the fit did not use: if a small change of
the calibration makes the contours meet the edges clearly better on those frames, the
calibration is off by about that change. The probe searches that change over seven
directions, each scaled so that one unit moves the contour points by one pixel on average:

- ``rx, ry, rz``: a rotation of the camera (rad, left perturbation of ``T_cam_lidar``; it
  also stands for a principal-point error, which moves the points the same way),
- ``tx, ty, tz``: a shift of the camera (m, camera axes),
- ``f``: a common relative change of ``fx`` and ``fy``.

The search is coarse to fine (edge maps blurred by 4, then 2 px: the score's basin grows
with the blur; not 8 px: at the ground truth of KITTI drive 0009 the maximum of that blur
lay 69 cm / 1 deg / 12 px away, where blurred dense texture gathers more edge strength) and
its result is a :class:`ProbeResult`: the offset to the score's maximum,
per direction; the spread of that maximum over resamplings of the frames (bootstrap); the
paired t statistic of the per-frame gains at the maximum; and, per direction, whether the
score changes at all within a few pixels (a direction it does not see is *not determined*,
e.g. the translation along the optical axis when every contour is far away).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from camlidar.alignment import image_edge_map, lidar_edge_points, seen_by_camera
from camlidar.data.calibration import Calibration
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import make_pose, rotvec_to_matrix, transform_points
from camlidar.params import MAX_LEVER_ARM_M

DIRECTIONS: tuple[str, ...] = ("rx", "ry", "rz", "tx", "ty", "tz", "f")
LEVELS_SIGMA_PX: tuple[float, ...] = (4.0, 2.0)
# Per level: the first and the last step of the pattern search, in pixels of mean motion.
LEVEL_STEPS_PX: tuple[tuple[float, float], ...] = ((4.0, 1.0), (2.0, 0.25))
MAX_POINTS_PER_FRAME = 4000  # contour points a frame keeps (a random subset beyond: ~8 ms per frame and step)
PROFILE_PX = 3.0  # a direction is seen when moving this far along it lowers the score clearly
PROFILE_MIN_T = 3.0  # ... with a paired t over the frames of at least this
MIN_FRAMES = 3
# A translation the search found on the refinement frames is kept only if frames it did not use
# agree (paired t of their per-frame gains, see held_out_gain).
HELD_OUT_MIN_T = 2.0
# The chance level of the agreement (chance_agreement): the same contours turned this far away
# (rad; about the camera's x, pitch, and y, yaw), where they meet edges only by chance.
CHANCE_TURNS_RAD: tuple[tuple[float, float], ...] = (
    (0.0, 0.09), (0.0, -0.09), (0.0, 0.17), (0.0, -0.17), (0.05, 0.0), (-0.05, 0.0))


@dataclass
class ProbeFrame:
    """One frame's contour points (LiDAR frame), its edge map at every level's blur, and its
    scan (LiDAR frame, float32 xyz), which tells the contours hidden from the camera."""

    points: np.ndarray
    edge_maps: dict[float, np.ndarray]
    scan: np.ndarray


@dataclass
class ProbeResult:
    """The edge agreement's maximum near a calibration (offsets: the calibration minus the maximum)."""

    offset: dict[str, float]  # the maximum's change from the calibration, per direction (rad, m, relative)
    spread: dict[str, float]  # 1-sigma of that change over bootstrap resamplings of the frames
    seen: dict[str, bool]  # whether the score changes along the direction within PROFILE_PX
    profile_t: dict[str, float]  # paired t of the score's fall PROFILE_PX away from the maximum, per direction
    units: dict[str, float]  # one pixel of mean contour motion, per direction
    score_given: float
    score_best: float
    gain_t: float  # paired t over frames of the best's per-frame gains over the given calibration
    shift_px: float  # mean motion of the contour points from the given calibration to the best one
    n_frames: int
    n_points: int
    best: Calibration | None = None
    evaluations: int = 0
    notes: list[str] = field(default_factory=list)
    chance: dict = field(default_factory=dict)  # chance_agreement at the given calibration

    def to_dict(self) -> dict:
        return {
            "offset": self.offset, "spread": self.spread, "seen": self.seen, "profile_t": self.profile_t,
            "units": self.units, "score_given": self.score_given, "score_best": self.score_best,
            "gain_t": self.gain_t, "shift_px": self.shift_px, "n_frames": self.n_frames,
            "n_points": self.n_points, "evaluations": self.evaluations, "notes": self.notes,
            "chance": self.chance,
        }


def prepare(images: Sequence[np.ndarray], scans: Sequence[np.ndarray], seed: int = 0) -> list[ProbeFrame]:
    """Contour points (vertical contours too) and blurred edge maps of each frame."""
    rng = np.random.default_rng(seed)
    out = []
    for image, scan in zip(images, scans):
        xyz = np.asarray(scan)[:, :3]
        pts = lidar_edge_points(xyz.astype(np.float64), vertical=True)
        if len(pts) > MAX_POINTS_PER_FRAME:
            pts = pts[np.sort(rng.choice(len(pts), MAX_POINTS_PER_FRAME, replace=False))]
        out.append(ProbeFrame(pts, {s: image_edge_map(image, sigma_px=s) for s in LEVELS_SIGMA_PX},
                              xyz.astype(np.float32)))
    return out


def perturbed(calib: Calibration, delta: np.ndarray) -> Calibration:
    """The calibration moved by ``delta`` = (rx, ry, rz, tx, ty, tz, f) in DIRECTIONS' units."""
    d = np.asarray(delta, dtype=np.float64)
    step = make_pose(rotvec_to_matrix(d[:3]), d[3:6])
    cam = calib.camera
    scaled = Camera(cam.fx * (1.0 + d[6]), cam.fy * (1.0 + d[6]), cam.cx, cam.cy, cam.distortion,
                    width=cam.width, height=cam.height)
    return Calibration(scaled, step @ calib.T_cam_lidar)


class _Scorer:
    """Per-frame edge sums at the contour points as projected by a perturbed calibration.

    The points are those the given calibration sees in the image, not hidden behind a nearer
    part of the scan (:func:`camlidar.alignment.seen_by_camera`; a fixed set, so that the score
    of two calibrations compares the same points); a point pushed out of the image counts with
    strength 0.

    Speed (a probe is thousands of scores: 6085 on KITTI 0000's failed calibration, 56 s before):
    every frame's points are projected in one call, as the frames' slices of one array, and
    each frame's edge map is sampled with its pixels as one row of a two-channel map (``cv2.remap``
    over a column of single pixels ran ~2x slower, and split it over threads); the values and
    their sums are the same to the last bit.
    """

    def __init__(self, frames: Sequence[ProbeFrame], calib: Calibration):
        self.calib, self.frames = calib, frames
        cam_points: list[np.ndarray] = []
        for f in frames:
            if not len(f.points):
                cam_points.append(np.zeros((0, 3)))
                continue
            pc = transform_points(calib.T_cam_lidar, f.points)
            ok = seen_by_camera(pc, transform_points(calib.T_cam_lidar, f.scan), calib.camera)
            cam_points.append(pc[ok])
        self.counts = np.array([len(p) for p in cam_points], dtype=np.float64)
        self.points = np.concatenate(cam_points) if cam_points else np.zeros((0, 3))
        self.ends = np.cumsum(self.counts.astype(np.int64))  # frame i's points: [ends[i-1], ends[i])
        self.evaluations = 0

    def project(self, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels and validity of every frame's points, frame after frame (see :attr:`ends`)."""
        c = perturbed(Calibration(self.calib.camera, np.eye(4)), delta)
        return c.camera.project(transform_points(c.T_cam_lidar, self.points))

    def pixels(self, delta: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        uv, ok = self.project(delta)
        return [(uv[a:b], ok[a:b]) for a, b in zip(np.r_[0, self.ends[:-1]], self.ends)]

    def frame_sums(self, delta: np.ndarray, sigma: float) -> np.ndarray:
        return self.frame_strengths(delta, sigma)[0]

    def frame_strengths(self, delta: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
        """Per frame: the summed edge strength of the contour points in the image, and their count."""
        self.evaluations += 1
        sums = np.zeros(len(self.frames))
        uv, ok = self.project(delta)
        ok &= self.calib.camera.in_image(uv)
        q = uv[ok].astype(np.float32)  # the frames' points in the image, still frame after frame
        ends = np.r_[0, np.cumsum(ok)][self.ends]  # points in the image before each frame's end
        counts = np.diff(np.r_[0, ends]).astype(np.float64)
        for i, (a, b) in enumerate(zip(np.r_[0, ends[:-1]], ends)):
            if b > a:
                sums[i] = float(cv2.remap(self.frames[i].edge_maps[sigma], q[a:b].reshape(1, -1, 2), None,
                                          cv2.INTER_LINEAR).sum())
        return sums, counts

    def units(self) -> np.ndarray:
        """Per direction: the change that moves the points by one pixel on average."""
        eps = np.array([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-4])
        base = self.pixels(np.zeros(7))
        out = np.zeros(7)
        for k in range(7):
            d = np.zeros(7)
            d[k] = eps[k]
            moved = self.pixels(d)
            disp = np.concatenate([np.linalg.norm(m[0] - b[0], axis=1) for m, b in zip(moved, base)])
            out[k] = eps[k] / max(float(np.mean(disp)), 1e-12) if len(disp) else eps[k]
        return out

    def shift_px(self, delta: np.ndarray) -> float:
        base, moved = self.pixels(np.zeros(7)), self.pixels(delta)
        disp = np.concatenate([np.linalg.norm(m[0] - b[0], axis=1) for m, b in zip(moved, base)])
        return float(np.mean(disp)) if len(disp) else 0.0



def chance_agreement(frames: Sequence[ProbeFrame], calib: Calibration) -> dict:
    """How much better the contours meet the edges at ``calib`` than turned well away from it.

    Turned 3-10 deg, the contours meet the edges only by chance (the same points, the same edge
    maps). A calibration whose agreement is not clearly above that level lines nothing up:
    per frame, the mean edge strength per contour point at ``calib`` against the mean over the
    turned calibrations, and the paired t of the difference over the frames.
    """
    return _chance(_Scorer(frames, calib))


def _chance(sc: _Scorer, min_points: int = 10) -> dict:
    """chance_agreement on a scorer (frames with fewer than ``min_points`` contour points in the
    image, at the calibration or at every turn, are left out)."""
    fine = LEVELS_SIGMA_PX[-1]
    sums, n_given = sc.frame_strengths(np.zeros(7), fine)
    given = np.where(n_given >= min_points, sums / np.maximum(n_given, 1), np.nan)
    turned = []
    for rx, ry in CHANCE_TURNS_RAD:
        t_sums, n = sc.frame_strengths(np.array([rx, ry, 0, 0, 0, 0, 0]), fine)
        turned.append(np.where(n >= min_points, t_sums / np.maximum(n, 1), np.nan))
    turned_a = np.array(turned)
    ok = np.isfinite(given) & np.isfinite(turned_a).any(axis=0)
    chance = np.zeros(len(given))
    chance[ok] = np.nanmean(turned_a[:, ok], axis=0)
    given = np.where(ok, given, 0.0)
    return {"score": float(given[ok].mean()) if ok.any() else float("nan"),
            "chance": float(chance[ok].mean()) if ok.any() else float("nan"),
            "t": _paired_t(chance, given, ok.astype(np.float64)), "frames": int(ok.sum())}


def _pattern_search(score, x0: np.ndarray, step: float, min_step: float, max_evals: int = 2000) -> np.ndarray:
    """Maximise ``score`` (of a 7-vector in pixel units) by compass search from ``x0``."""
    x, best = x0.copy(), score(x0)
    n = 0
    while step >= min_step and n < max_evals:
        improved = False
        for k in range(len(x)):
            for sgn in (1.0, -1.0):
                y = x.copy()
                y[k] += sgn * step
                s = score(y)
                n += 1
                if s > best:
                    x, best, improved = y, s, True
                    break
        if not improved:
            step *= 0.5
    return x


def _paired_t(a: np.ndarray, b: np.ndarray, counts: np.ndarray) -> float:
    """Paired t of the per-frame mean strength ``b`` over ``a`` (frames with points only)."""
    ok = counts > 0
    if ok.sum() < MIN_FRAMES:
        return float("nan")
    d = (b[ok] - a[ok]) / counts[ok]
    sd = float(d.std(ddof=1))
    return float(d.mean() / (sd / np.sqrt(ok.sum()))) if sd > 0 else float("nan")


def probe(frames: Sequence[ProbeFrame], calib: Calibration, *, bootstrap: int = 20, seed: int = 0,
          directions: Sequence[str] = DIRECTIONS) -> ProbeResult:
    """Search the edge agreement's maximum near ``calib`` on ``frames`` (see the module's text).

    ``directions``: those searched (the others stay at the calibration); ``bootstrap``: the
    frame resamplings the spread is measured on (each a fine-level search from the maximum).
    """
    sc = _Scorer(frames, calib)
    n_frames = int((sc.counts > 0).sum())
    free = np.array([d in directions for d in DIRECTIONS])
    if n_frames < MIN_FRAMES:
        zero = dict.fromkeys(DIRECTIONS, 0.0)
        return ProbeResult(zero, dict.fromkeys(DIRECTIONS, float("nan")), dict.fromkeys(DIRECTIONS, False),
                           dict.fromkeys(DIRECTIONS, float("nan")), zero, 0.0, 0.0, float("nan"), 0.0, n_frames,
                           int(sc.counts.sum()), calib, 0,
                           [f"only {n_frames} frames show LiDAR contours in the image: no edge evidence"])
    units = sc.units()
    total = sc.counts.sum()

    def delta_of(x: np.ndarray) -> np.ndarray:
        return np.where(free, x, 0.0) * units

    def pooled(weights: np.ndarray, sigma: float):
        wsum = float((weights * sc.counts).sum())
        return lambda x: float((weights * sc.frame_sums(delta_of(x), sigma)).sum()) / wsum

    ones = np.ones(len(frames))
    x = np.zeros(7)
    for sigma, steps in zip(LEVELS_SIGMA_PX, LEVEL_STEPS_PX):
        x = _pattern_search(pooled(ones, sigma), x, *steps)
    fine = LEVELS_SIGMA_PX[-1]

    rng = np.random.default_rng(seed)
    boots = []
    for _ in range(bootstrap):
        w = np.bincount(rng.integers(0, len(frames), len(frames)), minlength=len(frames)).astype(np.float64)
        if (w * sc.counts).sum() == 0:
            continue
        boots.append(_pattern_search(pooled(w, fine), x, 1.0, 0.25, max_evals=400))
    spread_px = np.std(np.array(boots), axis=0, ddof=1) if len(boots) >= 3 else np.full(7, np.nan)

    best_sums = sc.frame_sums(delta_of(x), fine)
    given_sums = sc.frame_sums(np.zeros(7), fine)
    profile_t = {}
    for k, name in enumerate(DIRECTIONS):
        if not free[k]:
            profile_t[name] = float("nan")
            continue
        falls = []
        for sgn in (1.0, -1.0):
            y = x.copy()
            y[k] += sgn * PROFILE_PX
            falls.append(_paired_t(sc.frame_sums(delta_of(y), fine), best_sums, sc.counts))
        profile_t[name] = float(np.nanmin(falls)) if not np.all(np.isnan(falls)) else float("nan")
    seen = {n: bool(free[k] and np.isfinite(profile_t[n]) and profile_t[n] >= PROFILE_MIN_T)
            for k, n in enumerate(DIRECTIONS)}
    d_best = delta_of(x)
    return ProbeResult(
        offset={n: float(-d_best[k]) for k, n in enumerate(DIRECTIONS)},
        spread={n: float(spread_px[k] * units[k]) if free[k] else float("nan") for k, n in enumerate(DIRECTIONS)},
        seen=seen, profile_t=profile_t,
        units={n: float(units[k]) for k, n in enumerate(DIRECTIONS)},
        score_given=float(given_sums.sum() / total), score_best=float(best_sums.sum() / total),
        gain_t=_paired_t(given_sums, best_sums, sc.counts), shift_px=sc.shift_px(d_best),
        n_frames=n_frames, n_points=int(total), best=perturbed(calib, d_best), evaluations=sc.evaluations,
        chance=_chance(sc),
    )


def search_translation(frames: Sequence[ProbeFrame], calib: Calibration, components: Sequence[str],
                       ) -> tuple[Calibration, dict]:
    """The translation components ``components`` (of tx, ty, tz) that make the contours meet the
    edges best, the rest of ``calib`` held; for a drive whose motion cannot give them (no turns).

    From the calibration's own translation only, coarse to fine: a grid of starts over +-2 m
    was measured to find a far wrong maximum (simulated straight drive: 3.7 m off, where most
    contours leave the image), while from the motion's zero translation the search came within
    1-10 cm on the straight drives measured (KITTI 0009 re-imaged 31 -> 0.9 cm; rectified
    29 -> 8.7 cm; simulated, seed 53: 32 -> 10 cm), the forward component the weakest.
    """
    free = np.array([d in components for d in DIRECTIONS])
    sc = _Scorer(frames, calib)
    if not free.any() or int((sc.counts > 0).sum()) < MIN_FRAMES:
        return calib, {"searched": [], "reason": "no component to search or too few frames with contours"}
    units = sc.units()

    t0 = calib.T_cam_lidar[:3, 3]

    def score(sigma: float):
        def f(x: np.ndarray) -> float:
            d = np.where(free, x, 0.0) * units
            if np.abs(t0 + d[3:6]).max() > MAX_LEVER_ARM_M:
                return -np.inf
            return float(sc.frame_sums(d, sigma).sum()) / float(sc.counts.sum())
        return f

    x = np.zeros(7)
    before = score(LEVELS_SIGMA_PX[-1])(x)
    for sigma, steps in zip(LEVELS_SIGMA_PX, LEVEL_STEPS_PX):
        x = _pattern_search(score(sigma), x, *steps)
    delta = np.where(free, x, 0.0) * units
    after = score(LEVELS_SIGMA_PX[-1])(x)
    moved = perturbed(calib, delta)
    info = {"searched": list(components), "change_m": delta[3:6].tolist(), "score_before": before,
            "score_after": after, "evaluations": sc.evaluations}
    if np.abs(moved.T_cam_lidar[:3, 3]).max() > MAX_LEVER_ARM_M - 0.05:
        # Still climbing at the bound: no maximum within reach, so no answer (KITTI drive 0000's
        # failed result: ty ran to the bound, 0.6 -> 2.3 m off).
        return calib, {**info, "searched": [], "reason": f"the edge agreement still rises at the {MAX_LEVER_ARM_M:g} m "
                       "bound: no maximum within reach, translation kept"}
    return moved, info


def held_out_gain(frames: Sequence[ProbeFrame], calib: Calibration, change_m: Sequence[float]) -> dict:
    """The edge agreement on ``frames`` (not those the translation was searched on) at ``calib``
    and with its translation moved by ``change_m`` (camera axes): the scores, and the paired t
    over the frames of the move's gains (``confirmed`` when at least HELD_OUT_MIN_T).

    Why a second set of frames: the search maximises the agreement on the frames it is given, and
    where the rotation or lens is wrong the translation absorbs part of that error, which frames
    with other contours at other depths need not share.
    """
    sc = _Scorer(frames, calib)
    n = int((sc.counts > 0).sum())
    if n < MIN_FRAMES:
        return {"confirmed": False, "n_frames": n, "t": float("nan"),
                "reason": f"only {n} held-out frames show LiDAR contours in the image"}
    d = np.zeros(7)
    d[3:6] = np.asarray(change_m, dtype=np.float64)
    fine = LEVELS_SIGMA_PX[-1]
    before, after = sc.frame_sums(np.zeros(7), fine), sc.frame_sums(d, fine)
    total = float(sc.counts.sum())
    t = _paired_t(before, after, sc.counts)
    return {"confirmed": bool(np.isfinite(t) and t >= HELD_OUT_MIN_T), "n_frames": n, "t": t,
            "score_before": float(before.sum()) / total, "score_after": float(after.sum()) / total}


def translation_from_edges(search: Sequence[ProbeFrame], held: Sequence[ProbeFrame], calib: Calibration,
                           components: Sequence[str]) -> tuple[Calibration, dict]:
    """:func:`search_translation` on the ``search`` frames, kept only where the ``held`` frames
    confirm it (:func:`held_out_gain`); otherwise ``calib`` unchanged, the info saying why."""
    moved, info = search_translation(search, calib, components)
    if not info.get("searched"):
        return moved, info
    gain = held_out_gain(held, calib, info["change_m"])
    info = {**info, "held_out": gain}
    if gain["confirmed"]:
        return moved, info
    why = gain.get("reason") or (f"on the held-out frames the edge agreement changed {gain['score_before']:.4f} -> "
                                 f"{gain['score_after']:.4f} (paired t {gain['t']:.1f}, needs {HELD_OUT_MIN_T:g})")
    return calib, {**info, "searched": [], "rejected": True,
                   "reason": f"the move the refinement frames' edges asked for "
                             f"({100 * float(np.linalg.norm(info['change_m'])):.1f} cm) was not confirmed: {why}; "
                             "translation kept"}
