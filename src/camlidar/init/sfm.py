"""Intrinsics and visual odometry by structure-from-motion (pycolmap, incremental mapping).

One shared OPENCV camera (fx, fy, cx, cy, k1, k2, p1, p2; k3 is left to the joint solve:
FULL_OPENCV from scratch does not converge), principal point refined. COLMAP's default
initial-pair rules reject forward motion, so they are relaxed for driving
(``init_max_forward_motion = 1``, ``init_min_tri_angle = 4``). Runs in a temporary folder;
images may be downscaled for speed and the camera scaled back to full resolution.

Features and matches are COLMAP's SIFT (every pair matched) or XFeat + LighterGlue
(:mod:`camlidar.init.learned`, pairs up to a window apart), chosen by ``features``. A learned
run that registers too few frames (or whose model does not run) is done again once with
SIFT on the same images; :attr:`SfMResult.features_fallback` says why.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from camlidar.data.drive import Drive
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import Camera
from camlidar.init.colmap_io import (
    camera_from_colmap,
    colmap_log_level,
    colmap_opencv_params,
    extract_features,
    match_exhaustive,
    model_poses,
    model_tracks,
    write_images,
)
from camlidar.init.learned import (
    DEFAULT_TOP_K,
    DEFAULT_WINDOW,
    LearnedFeaturesError,
    learned_features_and_matches,
    resolve_features,
)
from camlidar.init.mapping import INTRINSIC_STAGES, MappingRun, final_ba, map_best_model
from camlidar.init.sfm_checks import MAX_ROTATION_DISAGREEMENT_DEG, plausibility_problems, rotation_disagreement_deg
from camlidar.init.worker import Prefetch, call_in_worker

_HINT = ("try more frames (--frames), a part of the drive with more motion (turns, faster driving, "
         "fewer moving objects), or give an initial camera")


class SfMError(CamlidarError):
    """Structure-from-motion could not recover a usable camera."""


@dataclass
class SfMResult:
    camera: Camera  # full resolution
    poses: dict[int, np.ndarray]  # frame index -> camera-to-world pose (SfM units)
    points: np.ndarray  # (M,3) SfM points in the SfM world
    mean_reprojection_px: float  # at full resolution
    n_input: int
    problems: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    strategy: str = "incremental"
    attempts: list[dict] = field(default_factory=list)  # every mapping try: strategy, start, registered
    # frame index -> (indices into ``points`` (K,), their observed pixels (K,2) at full resolution)
    observations: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    point_errors: np.ndarray | None = None  # (M,) mean re-projection error of each point, full-res pixels
    features: str = "sift"  # the features the model was built on: "xfeat" or "sift"
    features_fallback: str | None = None  # why the learned features were given up for SIFT (None: they were not)
    match_stats: dict = field(default_factory=dict)  # keypoints, pairs, matches of the learned matcher

    @property
    def n_registered(self) -> int:
        return len(self.poses)

    @property
    def principal_point_refined(self) -> bool:
        """False when SfM kept the principal point at its start (the image centre or a given camera)."""
        if self.strategy == "held":
            return True  # a known camera's: nothing to refine
        if not self.strategy.startswith("fixed-then-"):
            return True  # incremental mapping refines it (ba_refine_principal_point)
        return INTRINSIC_STAGES.get(self.strategy.removeprefix("fixed-then-"), (False, False, False))[1]

    def subset(self, frames) -> SfMResult:
        """The same model with only ``frames`` registered, and only the points two of them see."""
        keep = sorted(k for k in frames if k in self.poses)
        obs = {k: self.observations[k] for k in keep if k in self.observations}
        views = np.zeros(len(self.points), dtype=np.int64)
        for idx, _ in obs.values():
            views[np.unique(idx)] += 1
        kept = views >= 2
        new_index = np.cumsum(kept) - 1
        sub_obs = {}
        for k, (idx, xy) in obs.items():
            m = kept[idx]
            sub_obs[k] = (new_index[idx[m]], xy[m])
        return replace(self, poses={k: self.poses[k] for k in keep}, points=self.points[kept], observations=sub_obs,
                       point_errors=None if self.point_errors is None else self.point_errors[kept])


def run_sfm(
    drive: Drive,
    indices: list[int],
    max_image_size: int = 1600,
    camera: Camera | None = None,
    min_registered: int | None = None,
    num_threads: int = 1,
    seed: int = 0,
    focal_factors: tuple[float, ...] = (1.2, 0.6, 0.9),
    retries: int = 3,
    on_step: Callable[[str], None] | None = None,
    lidar_poses: dict[int, np.ndarray] | None = None,
    focal_hint: float | None = None,
    verbose: bool = False,
    features: str = "sift",
    xfeat_window: int = DEFAULT_WINDOW,
    xfeat_keypoints: int = DEFAULT_TOP_K,
    hold_camera: bool = False,
    prefetched: SiftPrefetch | None = None,
) -> SfMResult:
    """Run SfM on the frames ``indices`` of ``drive``; raise SfMError when it fails.

    ``camera`` (optional) is an initial guess of the intrinsics; SfM still refines it, unless
    ``hold_camera``: then it is known, mapped with held and returned as given (COLMAP's OPENCV
    model has no k3: the mapping uses the other eight, 0.16 px RMS off on the KITTI lens).
    ``max_image_size`` bounds the longer side of the images given to SfM. ``num_threads`` for
    feature extraction and matching: more are faster, but then runs differ (the default 1
    repeats bit for bit). ``lidar_poses``
    (frame -> LiDAR world pose, optional): a model whose rotation angles disagree with the
    LiDAR's by over 1 deg (:func:`rotation_disagreement_deg`) counts as implausible.
    ``focal_hint`` (a factor of the longer image side, e.g. from
    :func:`camlidar.init.focal.focal_from_turns`) is tried first, with the intrinsics held
    while mapping. ``verbose``: COLMAP's own log on stderr (else its errors only).
    ``features``: "sift", "xfeat" or "auto" (XFeat when its package is installed; see the
    module doc for the fallback). ``xfeat_window``: each frame is matched with that many
    next ones (the learned matcher only: SIFT matches every pair); ``xfeat_keypoints``: XFeat's
    top-k per image. ``prefetched``: SIFT features of these frames already under way
    (:class:`SiftPrefetch`); run_sfm closes them, used or not.
    """
    colmap_log_level(verbose)  # COLMAP's per-image log lines would drown the progress bars
    if len(indices) < 3:
        raise SfMError(f"structure-from-motion needs at least 3 frames, got {len(indices)}")
    kind = resolve_features(features)
    if prefetched is not None and not (kind == "sift" and prefetched.serves(indices, camera, max_image_size,
                                                                           num_threads, seed)):
        prefetched.close()
        prefetched = None
    width, height = drive.image_size()
    min_registered = min_registered or max(3, int(np.ceil(0.5 * len(indices))))
    with contextlib.ExitStack() as stack:
        if prefetched is not None:
            stack.callback(prefetched.close)
            tmp_p, images, t0 = prefetched.folder, prefetched.images, prefetched.t0
            t_wait = time.perf_counter()
            sift_timings = prefetched.wait(on_step)
            # What the prefetch did not hide behind the LiDAR stages (0: it was done already).
            sift_timings["features_wait_s"] = time.perf_counter() - t_wait
        else:
            tmp_p = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="camlidar_sfm_")))
            t0 = time.perf_counter()
            images = _write_sfm_images(drive, indices, max_image_size, camera, tmp_p)
            sift_timings = None
        sfm = _SfMRun(tmp_p, images.img_dir, images.names, indices, (width, height), images.small, camera,
                      images.start, min_registered, num_threads, seed, focal_factors, retries, None, lidar_poses,
                      focal_hint, verbose, hold_camera, sift_timings)
        # COLMAP's calls run minutes each without returning to Python: in a worker process, so
        # that Ctrl-C stops them and this folder is removed (camlidar.init.worker).
        return call_in_worker(_features_and_mapping, sfm, kind, t0, xfeat_window, xfeat_keypoints,
                              work_dir=tmp_p, on_step=on_step)


@dataclass
class _SfMImages:
    img_dir: Path
    names: dict[str, int]  # file name -> frame index
    small: tuple[int, int]  # (w, h) of the images given to COLMAP
    start: str | None  # the start camera as COLMAP's parameter string


def _write_sfm_images(drive: Drive, indices: list[int], max_image_size: int, camera: Camera | None,
                      folder: Path) -> _SfMImages:
    """The frames' images, bounded to ``max_image_size``, into ``folder``/images, and the start camera."""
    width, height = drive.image_size()
    factor = min(1.0, max_image_size / max(width, height))
    small = (round(width * factor), round(height * factor)) if factor < 1 else (width, height)
    img_dir = folder / "images"
    img_dir.mkdir()
    names = write_images(drive, indices, img_dir, small if factor < 1.0 else None)
    start = None if camera is None else colmap_opencv_params(camera.scaled(small[0] / width) if factor < 1
                                                             else camera)
    return _SfMImages(img_dir, names, small, start)


class SiftPrefetch(Prefetch):
    """SfM's SIFT features and matches of ``indices``, computed in a worker process from now on.

    They need only the images, the frames and the user's camera (None: COLMAP's default start),
    not the LiDAR poses nor the focal length from the turns that the mapping starts from: the
    initialization starts them as soon as the frames are chosen, and the LiDAR pose refinement
    runs on the other core meanwhile (KITTI 0009: 429 -> 342 s in all). :func:`run_sfm` maps
    from them when given the same frames, camera, image size, threads and seed (the database is
    then the one it would have built: the same one-thread extraction and seeded matching);
    otherwise it closes them and starts afresh.
    """

    def __init__(self, drive: Drive, indices: list[int], max_image_size: int = 1600, camera: Camera | None = None,
                 num_threads: int = 1, seed: int = 0, verbose: bool = False) -> None:
        super().__init__("camlidar_sfm_")
        self.key = (list(indices), max_image_size, num_threads, seed)
        self.camera = camera
        try:
            self.t0 = time.perf_counter()
            self.images = _write_sfm_images(drive, indices, max_image_size, camera, self.folder)
            work = self.folder / "sift"
            work.mkdir()
            self.start(_sift_features, work / "database.db", self.images.img_dir, self.images.start,
                       num_threads, seed, self.t0, verbose, steps=True)
        except BaseException:
            self.close()
            raise

    def serves(self, indices: list[int], camera: Camera | None, max_image_size: int, num_threads: int,
               seed: int) -> bool:
        return self.key == (list(indices), max_image_size, num_threads, seed) and camera is self.camera


def _sift_features(db: Path, img_dir: Path, start: str | None, num_threads: int, seed: int, t0: float,
                   verbose: bool, on_step: Callable[[str], None] | None = None) -> dict[str, float]:
    """SIFT features of every image and exhaustive matching into ``db``; their timings (``t0``: when
    the images began to be written)."""
    colmap_log_level(verbose)  # in SiftPrefetch's worker, a fresh process: glog at its default
    if on_step:
        on_step("features")
    extract_features(db, img_dir, start, num_threads)
    timings = {"features_s": time.perf_counter() - t0}
    t1 = time.perf_counter()
    if on_step:
        on_step("matching")
    match_exhaustive(db, num_threads, seed)
    timings["matching_s"] = time.perf_counter() - t1
    return timings


def _features_and_mapping(sfm: _SfMRun, kind: str, t0: float, window: int, top_k: int,
                          on_step: Callable[[str], None] | None = None) -> SfMResult:
    """Features ``kind`` (XFeat falling back to SIFT), matches and mapping: run_sfm's worker."""
    colmap_log_level(sfm.verbose)  # a fresh process: glog at its default
    sfm.on_step = on_step
    if kind == "sift":
        return sfm.run("sift", t0)
    try:
        return sfm.run("xfeat", t0, window, top_k)
    except (SfMError, LearnedFeaturesError) as exc:
        # SIFT needs its own database; the images are written already.
        t_sift = time.perf_counter()
        try:
            res = sfm.run("sift", t_sift)
        except SfMError as exc_sift:
            raise SfMError(f"with XFeat + LighterGlue: {exc}; with SIFT: {exc_sift}") from exc_sift
        res.features_fallback = str(exc)
        res.timings["xfeat_s"] = t_sift - t0
        return res


@dataclass
class _SfMRun:
    """What the SfM on one set of images shares between its features (SIFT, or XFeat then SIFT)."""

    work: Path
    img_dir: Path
    names: dict[str, int]
    indices: list[int]
    full: tuple[int, int]  # (w, h) of the drive's images
    small: tuple[int, int]  # ... of those given to COLMAP
    camera: Camera | None
    start: str | None  # the start camera as COLMAP's parameter string
    min_registered: int
    num_threads: int
    seed: int
    focal_factors: tuple[float, ...]
    retries: int
    on_step: Callable[[str], None] | None
    lidar_poses: dict[int, np.ndarray] | None
    focal_hint: float | None
    verbose: bool
    hold: bool = False  # the camera is known: mapped with held, returned as given
    sift_timings: dict[str, float] | None = None  # the SIFT database is in place already (SiftPrefetch)

    def run(self, kind: str, t0: float, window: int = DEFAULT_WINDOW, top_k: int = DEFAULT_TOP_K) -> SfMResult:
        """Features ``kind`` ("sift" or "xfeat"), matches and mapping in a folder of their own."""
        work = self.work / kind
        db = work / "database.db"
        timings: dict[str, float] = {}
        stats: dict = {}
        if kind == "sift" and self.sift_timings is not None:
            timings.update(self.sift_timings)
        else:
            work.mkdir()
            if kind == "xfeat":
                stats = self._learned(db, window, top_k, timings)
            else:
                timings.update(_sift_features(db, self.img_dir, self.start, self.num_threads, self.seed, t0,
                                              self.verbose, self.on_step))
        t2 = time.perf_counter()
        # COLMAP starts from a focal length of 1.2 x the image size when nothing is known; a
        # wide lens (KITTI: 0.58 x width) then fails to register. Try a few starting focal
        # lengths on the same matches; keep the model that registers most frames.
        starts = [None] if self.camera is not None else list(self.focal_factors)
        hint = self.focal_hint if self.camera is None else None
        if hint is not None:
            starts = [hint, *starts]  # for the incremental tries; its fixed try comes first
        n = len(self.indices)
        run = MappingRun(db, self.img_dir, work, self.small, self.names, n, self.seed, self.lidar_poses,
                         self.on_step, self.verbose, self.hold)
        best = map_best_model(run, starts, hint, self.retries, self.min_registered)
        timings["mapping_s"] = time.perf_counter() - t2
        if best is None:
            raise SfMError(f"structure-from-motion built no model from {n} frames "
                           f"(no image pair with enough parallax and matches): {_HINT}")
        strategy, rec = best[1], best[2]
        if strategy == "incremental":
            rec = final_ba(rec, self.small[0], self.small[1], self.verbose)
        _check_model(rec, n, self.min_registered, run.attempts)
        res = _sfm_result(rec, strategy, self.names, self.full, self.small, self.lidar_poses, n, timings,
                          run.attempts, self.camera if self.hold else None)
        res.features, res.match_stats = kind, stats
        return res

    def _learned(self, db: Path, window: int, top_k: int, timings: dict[str, float]) -> dict:
        stats = learned_features_and_matches(db, self.img_dir, self.start, self.seed, self.num_threads, window,
                                             top_k, self.on_step)
        timings["features_s"] = stats.pop("features_s")
        timings["matching_s"] = stats.pop("matching_s") + stats.pop("verification_s")
        # Too few verified matches to map from: say so here, before the mapping tries (minutes).
        if stats["verified_pairs"] == 0:
            raise SfMError(f"XFeat + LighterGlue verified no image pair of {len(self.indices)} frames")
        return stats


def _check_model(rec, n_input: int, min_registered: int, attempts: list[dict]) -> None:
    """Raise SfMError unless the model registered enough frames with one shared camera."""
    n_reg = rec.num_reg_images()
    if n_reg < min_registered:
        tried = ", ".join(f"{a['strategy']} {a['registered']}" for a in attempts)
        raise SfMError(f"structure-from-motion registered only {n_reg} of {n_input} frames "
                       f"(need {min_registered}; tries: {tried}): {_HINT}")
    if rec.num_cameras() != 1:
        raise SfMError(f"structure-from-motion produced {rec.num_cameras()} cameras instead of one shared camera")


def _sfm_result(rec, strategy: str, names: dict[str, int], full: tuple[int, int], small: tuple[int, int],
                lidar_poses: dict[int, np.ndarray] | None, n_input: int, timings: dict[str, float],
                attempts: list[dict], held: Camera | None = None) -> SfMResult:
    """The model at full resolution, with the problems that make it less than believable.

    ``held``: the known camera the model was mapped with; it is the result's camera (with its
    k3, which COLMAP's model did not carry), and only what the model says of it is a problem
    (the lens itself is the user's)."""
    (width, height), (small_w, small_h) = full, small
    if held is not None:
        cam_full = held
    else:
        cam_small = camera_from_colmap(next(iter(rec.cameras.values())), small_w, small_h)
        cam_full = cam_small
        if small_w != width or small_h != height:
            s = cam_small.scaled(width / small_w)
            cam_full = Camera(s.fx, s.fy, s.cx, s.cy, s.distortion, width=width, height=height)
    poses = model_poses(rec, names)
    points, point_errors, observations = model_tracks(rec, names, width / small_w)
    reproj = float(rec.compute_mean_reprojection_error()) * (width / small_w)
    problems = [] if held is not None else plausibility_problems(cam_full)
    dis = rotation_disagreement_deg(poses, lidar_poses)
    if dis is not None and dis >= MAX_ROTATION_DISAGREEMENT_DEG:
        problems.append(f"its turns disagree with the LiDAR's by {dis:.1f} deg (median): the focal length is "
                        "likely wrong")
    if strategy.startswith("fixed-then-"):
        freed = strategy.removeprefix("fixed-then-")
        if freed != "all":
            problems.append(
                "the motion does not determine the intrinsics (forward motion with little rotation): "
                + ("SfM kept them at its starting guess" if freed == "none" else f"SfM refined only {freed}")
            )
        else:
            # Seen on a simulated straight drive: every stage "plausible", focal 54 % off.
            problems.append("the intrinsics are weakly determined by this motion: SfM registered the frames "
                            "only with them held at a starting guess")
    return SfMResult(cam_full, dict(sorted(poses.items())), points, reproj, n_input, problems, timings,
                     strategy, attempts, observations, point_errors)
