"""The mapping strategies of the SfM: incremental mapping from a few starts, or intrinsics held then freed.

COLMAP's default initial-pair rules reject forward motion, so they are relaxed for driving
(``init_max_forward_motion = 1``, ``init_min_tri_angle = 4``). Under weak geometry (forward
motion, little rotation) the bundle adjustment of the intrinsics on the first two views ruins
them, so the fallback maps with the intrinsics held at a start and frees them in stages
(:func:`_staged_intrinsics`), keeping the last stage whose camera is still plausible and whose
turns agree with the LiDAR's. Every model tried is ranked by that agreement, its registered
frames, then its re-projection error (:class:`MappingRun`).
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from camlidar.init._colmap import pycolmap
from camlidar.init.colmap_io import bundle_adjustment, camera_from_colmap, model_poses, set_start
from camlidar.init.sfm_checks import MAX_ROTATION_DISAGREEMENT_DEG, plausibility_problems, rotation_disagreement_deg

# What each stage of _staged_intrinsics frees in global BA: (focal length, principal point, distortion).
INTRINSIC_STAGES = {
    "focal": (True, False, False), "focal+pp": (True, True, False), "all": (True, True, True),
    "distortion": (False, False, True), "distortion+focal": (True, False, True),
}


def _tie(err_px: float) -> float:
    """A tie-breaker from the re-projection error that can never outweigh one registered frame."""
    return min(float(err_px), 100.0) / 1000.0 if np.isfinite(err_px) else 0.1


def _mapping_options(num_threads: int, seed: int, refine_intrinsics: bool = True):
    opts = pycolmap.IncrementalPipelineOptions()
    opts.ba_refine_principal_point = refine_intrinsics
    opts.ba_refine_focal_length = refine_intrinsics
    opts.ba_refine_extra_params = refine_intrinsics
    opts.num_threads = num_threads
    opts.random_seed = seed
    opts.multiple_models = False
    opts.mapper.init_max_forward_motion = 1.0
    opts.mapper.init_min_tri_angle = 4.0
    if not refine_intrinsics:
        # Slow forward driving: small triangulation angles are all there is.
        opts.mapper.filter_min_tri_angle = 0.5
        opts.triangulation.min_angle = 0.5
        opts.mapper.ba_local_min_tri_angle = 2.0
    return opts


def _map(db: Path, img_dir: Path, out_dir: Path, num_threads: int, seed: int, refine_intrinsics: bool):
    """The largest model of one incremental mapping run, or None."""
    out_dir.mkdir()
    recs = pycolmap.incremental_mapping(db, img_dir, out_dir, _mapping_options(num_threads, seed, refine_intrinsics))
    if not recs:
        return None
    key = max(recs, key=lambda k: recs[k].num_reg_images())
    # An independent copy: the mapper's objects are not needed (nor trusted) past this call.
    return pycolmap.Reconstruction(recs[key])


def _staged_intrinsics(rec, w: int, h: int, disagreement: Callable[[object], float | None] | None = None,
                       distortion_first: bool = False, verbose: bool = False):
    """Free focal, then principal point, then distortion in global BA; stop before implausible.

    ``disagreement(rec)`` (optional): the model's rotation disagreement with the LiDAR
    (degrees, None if unknown); a stage that pushes it beyond the limit, and further than
    before, is reverted. ``distortion_first`` (when the focal length is already known, e.g.
    from the LiDAR's turns) frees the distortion before the focal length. Returns the
    reconstruction and the name of the last accepted stage ("none", "focal", "focal+pp",
    "distortion", "distortion+focal", "all").
    """

    def accept(before, after) -> bool:
        if disagreement is None:
            return True
        d0, d1 = disagreement(before), disagreement(after)
        return d1 is None or d1 < MAX_ROTATION_DISAGREEMENT_DEG or (d0 is not None and d1 <= d0)

    order = ("distortion", "distortion+focal", "all") if distortion_first else ("focal", "focal+pp", "all")
    stages = [(name, INTRINSIC_STAGES[name]) for name in order]
    accepted = "none"
    for name, (f, pp, extra) in stages:
        rec, kept = _robust_ba_or_revert(rec, w, h, f, pp, extra, accept, verbose)
        if not kept:
            break
        accepted = name
    return rec, accepted


def final_ba(rec, w: int, h: int, verbose: bool = False):
    """A last global BA of everything with a Cauchy loss: the mapper's BA is plain least
    squares, and its last run may predate the final registrations. Reverted if implausible."""
    return _robust_ba_or_revert(rec, w, h, True, True, True, verbose=verbose)[0]


def _drop_bad_points(rec, max_error_px: float = 4.0) -> int:
    """Delete 3-D points whose re-projection error is above ``max_error_px`` (or not finite)."""
    rec.update_point_3d_errors()
    bad = [pid for pid, p in rec.points3D.items() if not np.isfinite(p.error) or p.error > max_error_px]
    for pid in bad:
        rec.delete_point3D(pid)
    return len(bad)


def _robust_ba_or_revert(rec, w: int, h: int, focal: bool, principal_point: bool, extra: bool,
                         accept: Callable[[object, object], bool] | None = None, verbose: bool = False):
    """A Cauchy-loss BA refining the chosen intrinsics; if the camera comes out implausible (or
    the BA diverged, or ``accept(before, after)`` says no), the reconstruction from before it
    is returned. Returns (rec, kept)."""
    backup = pycolmap.Reconstruction(rec)  # re-fitting poses after restoring the camera diverged
    cam_id = next(iter(rec.cameras))
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length, opts.refine_principal_point, opts.refine_extra_params = focal, principal_point, extra
    opts.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    opts.ceres.solver_options.num_threads = 1  # multi-threaded sums differ from run to run
    opts.print_summary = False
    bundle_adjustment(rec, opts, verbose)
    if _drop_bad_points(rec) > 0:
        # A few points thrown far out (at the lens' fold, or behind a camera) overflow the mean
        # error and the next solve; without them the same BA converges.
        bundle_adjustment(rec, opts, verbose)
        _drop_bad_points(rec)
    err = rec.compute_mean_reprojection_error()
    if plausibility_problems(camera_from_colmap(rec.cameras[cam_id], w, h)) or not np.isfinite(err) or err > 10:
        return backup, False
    if accept is not None and not accept(backup, rec):
        return backup, False
    return rec, True


@dataclass(frozen=True)
class MappingTry:
    """One mapping try, as the strategies schedule it: how it starts, nothing of the others.

    ``strategy``: "fixed" (intrinsics held at the start, then freed in stages), "held" (held
    and never freed) or "incremental" (COLMAP's own, refining them as it goes). ``start``: the
    starting focal length (a factor of the longer image side; None: the database's camera),
    ``k1`` a starting barrel distortion (fixed tries with a start only).
    """

    strategy: str
    trial: int
    start: float | None = None
    seed: int = 0
    n_trials: int = 1  # the incremental tries of its round, for the progress text
    distortion_first: bool = False
    passes: int = 1
    k1: float = 0.0

    @property
    def folder(self) -> str:
        return f"{self.strategy}{self.trial}"


@dataclass
class TryOutcome:
    """What one try made: its rank, strategy and model (None: nothing registered), its log record."""

    rank: float
    strategy: str
    model: object | None
    attempt: dict | None
    good: bool = False  # good enough to stop
    agree: bool = False  # its turns agree with the LiDAR's


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@dataclass
class MappingRun:
    """The mapping tries of one SfM on one database: what they share, and every model they made.

    Each try maps from a copy of the database with its own start camera written in, so it
    computes what it would have computed after any other try (the tries' only shared state was
    that camera, and each wrote its own start first). Tries then run ``at_once`` at a time in
    threads (pycolmap's mapping and bundle adjustment run without the GIL; one COLMAP thread
    each, as before): on KITTI 0009's 20 frames two fixed tries took 20.4 and 20.9 s side by
    side against 41 s one after the other, the same models bit for bit. A round that stops at
    its first good try runs the next ones ahead and throws their models away when it stops, so
    the models kept, their order and the choice among them are those of the tries one by one.
    """

    db: Path  # never written: each try maps from a copy
    img_dir: Path
    work: Path  # a folder for the tries' outputs
    size: tuple[int, int]  # (w, h) of the images given to COLMAP
    names: dict[str, int]  # image file name -> frame index
    n_frames: int  # frames given to SfM
    seed: int
    lidar_poses: dict[int, np.ndarray] | None = None
    on_step: Callable[[str], None] | None = None
    verbose: bool = False  # COLMAP's own log
    hold: bool = False  # the database's camera is known: map with it held, never free it
    at_once: int | None = None  # tries run side by side (None: one per core, at most 4)
    models: list[tuple[float, str, object]] = field(default_factory=list)  # (rank, strategy, model)
    attempts: list[dict] = field(default_factory=list)  # every try: strategy, start, registered, ...

    def _step(self, text: str) -> None:
        if self.on_step:
            self.on_step(text)

    def disagreement(self, rec) -> float | None:
        return rotation_disagreement_deg(model_poses(rec, self.names), self.lidar_poses)

    def best(self) -> tuple[float, str, object] | None:
        return max(self.models, key=lambda x: x[0]) if self.models else None

    def run_tries(self, tries: list[MappingTry], stop: Callable[[TryOutcome], bool] | None = None,
                  ahead: int | None = None) -> list[TryOutcome]:
        """Run ``tries`` in order, keeping each outcome, until one satisfies ``stop``.

        Up to ``ahead`` tries (default: :attr:`at_once`, or one per core) run side by side;
        the outcomes are taken in the order of ``tries``, and those after the stopping one are
        discarded, so the outcome is that of running them one by one.
        """
        ahead = max(1, min(ahead or self.at_once or min(_cores(), 4), len(tries) or 1))
        kept: list[TryOutcome] = []
        if ahead == 1:
            for t in tries:
                kept.append(self._keep(self._run_try(t)))
                if stop is not None and stop(kept[-1]):
                    break
            return kept
        pool = ThreadPoolExecutor(max_workers=ahead, thread_name_prefix="camlidar-mapping")
        try:
            futures = [pool.submit(self._run_try, t) for t in tries]
            for fut in futures:
                kept.append(self._keep(fut.result()))
                if stop is not None and stop(kept[-1]):
                    break
        finally:
            # The tries not yet begun are dropped; those running (native calls) are waited for.
            pool.shutdown(wait=True, cancel_futures=True)
        return kept

    def _keep(self, out: TryOutcome) -> TryOutcome:
        if out.model is not None:
            self.models.append((out.rank, out.strategy, out.model))
        if out.attempt is not None:
            self.attempts.append(out.attempt)
        return out

    def _run_try(self, t: MappingTry) -> TryOutcome:
        """One try on its own copy of the database (removed after)."""
        folder = self.work / t.folder
        folder.mkdir()
        db = folder / "database.db"
        shutil.copyfile(self.db, db)
        try:
            if t.strategy == "fixed":
                return self._fixed(t, db, folder)
            if t.strategy == "held":
                return self._held(db, folder)
            return self._incremental(t, db, folder)
        finally:
            db.unlink(missing_ok=True)

    def _fixed(self, t: MappingTry, db: Path, folder: Path) -> TryOutcome:
        """Map with the intrinsics held at the start, then free them in stages.

        With ``passes`` > 1, a model whose turns still disagree with the LiDAR's is mapped
        again from the intrinsics it reached: a strong barrel lens mapped as a pinhole
        gives a bent model, mapped with the distortion found on it a consistent one.
        """
        t0 = time.perf_counter()
        w, h = self.size
        if t.k1 and t.start is not None:
            f0 = t.start * max(w, h)
            set_start(db, None, w, h, params=np.array([f0, f0, w / 2, h / 2, t.k1, 0.0, 0.0, 0.0]))
        else:
            set_start(db, t.start, w, h)
        for p in range(t.passes):
            self._step(f"mapping, fixed intrinsics (start {t.trial + 1}, pass {p + 1})")
            rec = _map(db, self.img_dir, folder / f"pass{p}", 1, self.seed, refine_intrinsics=False)
            if rec is None:
                return TryOutcome(0.0, "fixed", None, None)
            rec, stage = _staged_intrinsics(rec, w, h, self.disagreement if self.lidar_poses else None,
                                            t.distortion_first, self.verbose)
            dis = self.disagreement(rec)
            agree = dis is None or dis < MAX_ROTATION_DISAGREEMENT_DEG
            if (agree and stage == "all") or stage == "none" or p == t.passes - 1:
                break
            set_start(db, None, w, h, params=np.array(next(iter(rec.cameras.values())).params))
        err = rec.compute_mean_reprojection_error()
        strategy = f"fixed-then-{stage}"
        attempt = {"strategy": strategy, "start": t.start, "start_k1": t.k1, "seed": self.seed,
                   "registered": rec.num_reg_images(), "reproj_px": err, "rotation_disagreement_deg": dis,
                   "wall_s": round(time.perf_counter() - t0, 1)}
        # Good enough to stop: every intrinsic freed, the turns agree, nearly all frames in.
        good = stage == "all" and agree and dis is not None and rec.num_reg_images() >= 0.9 * self.n_frames
        # Ranked by agreement with the LiDAR's turns, registered frames, then re-projection error.
        return TryOutcome((2 if agree else 1) * rec.num_reg_images() - _tie(err), strategy, rec, attempt, good, agree)

    def _held(self, db: Path, folder: Path) -> TryOutcome:
        """Map with the intrinsics held at the database's camera (a known one) and never freed."""
        self._step("mapping, known intrinsics")
        t0 = time.perf_counter()
        rec = _map(db, self.img_dir, folder / "model", 1, self.seed, refine_intrinsics=False)
        if rec is None:
            return TryOutcome(0.0, "held", None, None)
        err = rec.compute_mean_reprojection_error()
        dis = self.disagreement(rec)
        agree = dis is None or dis < MAX_ROTATION_DISAGREEMENT_DEG
        attempt = {"strategy": "held", "start": None, "seed": self.seed, "registered": rec.num_reg_images(),
                   "reproj_px": err, "rotation_disagreement_deg": dis, "wall_s": round(time.perf_counter() - t0, 1)}
        return TryOutcome((2 if agree else 1) * rec.num_reg_images() - _tie(err), "held", rec, attempt, False, agree)

    def _incremental(self, t: MappingTry, db: Path, folder: Path) -> TryOutcome:
        """COLMAP's incremental mapping refining the intrinsics as it goes; ``good``: enough to stop."""
        t0 = time.perf_counter()
        w, h = self.size
        set_start(db, t.start, w, h)
        self._step(f"mapping (try {t.trial + 1}/{t.n_trials})")
        rec = _map(db, self.img_dir, folder / "model", 1, t.seed, refine_intrinsics=True)
        if rec is None:
            return TryOutcome(0.0, "incremental", None, None)
        cam_try = camera_from_colmap(next(iter(rec.cameras.values())), w, h)
        dis = self.disagreement(rec)
        ok = not plausibility_problems(cam_try) and (dis is None or dis < MAX_ROTATION_DISAGREEMENT_DEG)
        err = rec.compute_mean_reprojection_error()
        attempt = {"strategy": "incremental", "start": t.start, "seed": t.seed, "registered": rec.num_reg_images(),
                   "plausible": ok, "reproj_px": err, "rotation_disagreement_deg": dis,
                   "wall_s": round(time.perf_counter() - t0, 1)}
        good = ok and rec.num_reg_images() >= 0.9 * self.n_frames
        return TryOutcome(rec.num_reg_images() * (2 if ok else 1) - _tie(err), "incremental", rec, attempt, good, ok)


def map_best_model(run: MappingRun, starts: list[float | None], focal_hint: float | None, retries: int,
                   min_registered: int) -> tuple[float, str, object] | None:
    """The best-ranked (rank, strategy, model) over the mapping strategies, tried in turn; None: no model.

    ``starts``: the starting focal lengths (factors of the longer image side; None: the
    database's camera) of the incremental tries; ``focal_hint`` (a measured focal length, its
    own first start) is tried first, with the intrinsics held while mapping.
    """
    if run.hold:
        # A known camera: refining it on forward motion only makes it worse (KITTI 0009 re-imaged,
        # its true lens given: incremental mapping took fx 6.5 % and cy 22 px away).
        run.run_tries([MappingTry("held", 0, seed=run.seed)])
        return run.best()
    # A focal length measured from the LiDAR's turns is trusted first: mapping with it
    # held fixed avoids the two-view intrinsics BA that fails under forward motion.
    done = False
    use_hint = focal_hint is not None
    if use_hint:
        # A strong barrel lens mapped as a pinhole bends the model past repair by freeing the
        # distortion afterwards (seen on a 1920x1200 wide lens, k1 = -0.3): further starts
        # with barrel distortion, tried only while the turns still disagree.
        hinted = [MappingTry("fixed", 10 * j, focal_hint, run.seed, distortion_first=True,
                             passes=3 if j == 0 else 2, k1=k1) for j, k1 in enumerate((0.0, -0.15, -0.3))]
        # One at a time: the first nearly always stops the round, and a try run ahead beside it
        # is waited for (a thread cannot be ended): on KITTI 0009's frames with a hint of 0.6
        # the second start (two passes) outlasted the first by ~30 s, 66 -> 72 s in all.
        outs = run.run_tries(hinted, stop=lambda o: o.good or o.agree, ahead=1)
        done = outs[-1].good
    # Incremental mapping depends on its random initial-pair trials: a few cheap
    # retries with other seeds rescue runs that got stuck after the first two views.
    seeds = [] if done else [(ff, run.seed + r) for r in range(retries) for ff in starts]
    incremental = [MappingTry("incremental", trial, ff, sd, n_trials=len(seeds))
                   for trial, (ff, sd) in enumerate(seeds)]
    run.run_tries(incremental, stop=lambda o: o.good)
    best = run.best()
    if not done and (best is None or best[0] < 2 * min_registered):
        # Weak geometry (forward motion, little rotation): bundle adjustment of the
        # intrinsics on the first two views ruins them and nothing else registers. Map
        # with the intrinsics held at the start, then free them in stages, keeping the
        # last stage whose camera is still plausible (and agrees with the LiDAR's turns).
        # Every one of them runs, so all run at once (threads beyond the cores still finish
        # the round sooner: 3 tries on 2 cores).
        fixed = [MappingTry("fixed", trial + 1, ff, run.seed) for trial, ff in enumerate(starts)
                 if not (trial == 0 and use_hint)]  # the hint's fixed try ran above
        run.run_tries(fixed, ahead=run.at_once or min(len(fixed), 4))
        best = run.best()
    return best
