"""Intrinsics and visual odometry by structure-from-motion (pycolmap, incremental mapping).

One shared OPENCV camera (fx, fy, cx, cy, k1, k2, p1, p2; k3 is left to the joint solve:
FULL_OPENCV from scratch does not converge), principal point refined. COLMAP's default
initial-pair rules reject forward motion, so they are relaxed for driving
(``init_max_forward_motion = 1``, ``init_min_tri_angle = 4``). Runs in a temporary folder;
images may be downscaled for speed and the camera scaled back to full resolution.
"""

from __future__ import annotations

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
from camlidar.init.mapping import INTRINSIC_STAGES, MappingRun, final_ba, map_best_model
from camlidar.init.sfm_checks import MAX_ROTATION_DISAGREEMENT_DEG, plausibility_problems, rotation_disagreement_deg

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

    @property
    def n_registered(self) -> int:
        return len(self.poses)

    @property
    def principal_point_refined(self) -> bool:
        """False when SfM kept the principal point at its start (the image centre or a given camera)."""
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
) -> SfMResult:
    """Run SfM on the frames ``indices`` of ``drive``; raise SfMError when it fails.

    ``camera`` (optional) is an initial guess of the intrinsics; SfM still refines it.
    ``max_image_size`` bounds the longer side of the images given to SfM. ``num_threads`` for
    feature extraction and matching: more are faster, but then runs differ (the default 1
    repeats bit for bit). ``lidar_poses``
    (frame -> LiDAR world pose, optional): a model whose rotation angles disagree with the
    LiDAR's by over 1 deg (:func:`rotation_disagreement_deg`) counts as implausible.
    ``focal_hint`` (a factor of the longer image side, e.g. from
    :func:`camlidar.init.focal.focal_from_turns`) is tried first, with the intrinsics held
    while mapping. ``verbose``: COLMAP's own log on stderr (else its errors only).
    """
    colmap_log_level(verbose)  # COLMAP's per-image log lines would drown the progress bars
    if len(indices) < 3:
        raise SfMError(f"structure-from-motion needs at least 3 frames, got {len(indices)}")
    width, height = drive.image_size()
    factor = min(1.0, max_image_size / max(width, height))
    min_registered = min_registered or max(3, int(np.ceil(0.5 * len(indices))))
    small = (round(width * factor), round(height * factor)) if factor < 1 else (width, height)
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="camlidar_sfm_") as tmp:
        tmp_p = Path(tmp)
        img_dir = tmp_p / "images"
        img_dir.mkdir()
        t0 = time.perf_counter()
        names = write_images(drive, indices, img_dir, small if factor < 1.0 else None)
        db = tmp_p / "database.db"
        start = None if camera is None else colmap_opencv_params(camera.scaled(small[0] / width) if factor < 1
                                                                 else camera)
        _features_and_matches(db, img_dir, start, num_threads, seed, on_step, timings, t0)
        t2 = time.perf_counter()
        # COLMAP starts from a focal length of 1.2 x the image size when nothing is known; a
        # wide lens (KITTI: 0.58 x width) then fails to register. Try a few starting focal
        # lengths on the same matches; keep the model that registers most frames.
        starts = [None] if camera is not None else list(focal_factors)
        hint = focal_hint if camera is None else None
        if hint is not None:
            starts = [hint, *starts]  # for the incremental tries; its fixed try comes first
        run = MappingRun(db, img_dir, tmp_p, small, names, len(indices), seed, lidar_poses, on_step, verbose)
        best = map_best_model(run, starts, hint, retries, min_registered)
        timings["mapping_s"] = time.perf_counter() - t2
    if best is None:
        raise SfMError(f"structure-from-motion built no model from {len(indices)} frames "
                       f"(no image pair with enough parallax and matches): {_HINT}")
    strategy, rec = best[1], best[2]
    if strategy == "incremental":
        rec = final_ba(rec, small[0], small[1], verbose)
    _check_model(rec, len(indices), min_registered, run.attempts)
    return _sfm_result(rec, strategy, names, (width, height), small, lidar_poses, len(indices), timings,
                       run.attempts)


def _features_and_matches(db: Path, img_dir: Path, camera_params: str | None, num_threads: int, seed: int,
                          on_step: Callable[[str], None] | None, timings: dict[str, float], t0: float) -> None:
    """Features of every image and exhaustive matching into ``db``, timed into ``timings``."""
    if on_step:
        on_step("features")
    extract_features(db, img_dir, camera_params, num_threads)
    timings["features_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    if on_step:
        on_step("matching")
    match_exhaustive(db, num_threads, seed)
    timings["matching_s"] = time.perf_counter() - t1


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
                attempts: list[dict]) -> SfMResult:
    """The model at full resolution, with the problems that make it less than believable."""
    (width, height), (small_w, small_h) = full, small
    cam_small = camera_from_colmap(next(iter(rec.cameras.values())), small_w, small_h)
    cam_full = cam_small
    if small_w != width or small_h != height:
        s = cam_small.scaled(width / small_w)
        cam_full = Camera(s.fx, s.fy, s.cx, s.cy, s.distortion, width=width, height=height)
    poses = model_poses(rec, names)
    points, point_errors, observations = model_tracks(rec, names, width / small_w)
    reproj = float(rec.compute_mean_reprojection_error()) * (width / small_w)
    problems = plausibility_problems(cam_full)
    dis = rotation_disagreement_deg(poses, lidar_poses)
    if dis is not None and dis >= MAX_ROTATION_DISAGREEMENT_DEG:
        problems.append(f"its turns disagree with the LiDAR's by {dis:.1f} deg (median): the focal length is "
                        "likely wrong")
    if strategy.startswith("fixed-then-"):
        freed = strategy.removeprefix("fixed-then-")
        if freed != "all":
            problems.append(
                "the motion does not determine the intrinsics (forward motion with little rotation): "
                + ("they stay at the starting guess" if freed == "none" else f"only {freed} refined")
            )
        else:
            # Seen on a simulated straight drive: every stage "plausible", focal 54 % off.
            problems.append("the intrinsics are weakly determined by this motion (SfM registered the frames "
                            "only with them held at a starting guess): check them or give an initial camera")
    return SfMResult(cam_full, dict(sorted(poses.items())), points, reproj, n_input, problems, timings,
                     strategy, attempts, observations, point_errors)
