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

import cv2
import numpy as np

from camlidar.data.drive import Drive
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import invert, rotation_angle

MAX_ROTATION_DISAGREEMENT_DEG = 1.0
MAX_HAND_EYE_FIT_DEG = 0.5  # median hand-eye rotation residual of an acceptable model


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


def plausibility_problems(cam: Camera) -> list[str]:
    """Reasons why an SfM camera is not believable, in words (empty: believable)."""
    problems = list(cam.plausibility())
    size = max(cam.width, cam.height)
    aspect = cam.fx / cam.fy if cam.fy > 0 else np.inf
    if not 0.93 < aspect < 1.07:
        problems.append(f"fx/fy = {aspect:.3f}: real pixels are nearly square")
    f = 0.5 * (cam.fx + cam.fy)
    if not 0.15 * size < f < 6.0 * size:
        problems.append(f"focal length {f:.0f} px is implausible for a {cam.width}x{cam.height} image")
    if not (0.2 * cam.width < cam.cx < 0.8 * cam.width and 0.2 * cam.height < cam.cy < 0.8 * cam.height):
        problems.append(f"principal point ({cam.cx:.0f}, {cam.cy:.0f}) is far from the image centre")
    return problems


def _camera_from_colmap(cam, width: int, height: int) -> Camera:
    fx, fy, cx, cy, k1, k2, p1, p2 = [float(v) for v in cam.params[:8]]
    # COLMAP puts the image corner at (0, 0), so its pixel centres are at +0.5; ours are integers.
    return Camera(fx, fy, cx - 0.5, cy - 0.5, (k1, k2, p1, p2, 0.0), width=width, height=height)


def colmap_opencv_params(cam: Camera) -> str:
    """``cam`` as COLMAP's OPENCV parameter string (its pixel centres are at +0.5)."""
    return ",".join(f"{v:.9g}" for v in [cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5, *cam.distortion[:4]])


def model_tracks(rec, names: dict[str, int], scale: float = 1.0):
    """A COLMAP model's points (M,3), their errors (M,) and frame -> (point rows, pixels).

    Pixels and errors are multiplied by ``scale`` (SfM on downscaled images) and moved to
    OpenCV's pixel centres: u = u_colmap * scale - 0.5 (see _camera_from_colmap).
    """
    point_ids = list(rec.points3D.keys())
    row = {pid: i for i, pid in enumerate(point_ids)}
    points = np.array([rec.points3D[p].xyz for p in point_ids]) if point_ids else np.zeros((0, 3))
    errors = np.array([rec.points3D[p].error for p in point_ids]) * scale
    observations = {}
    for img in rec.images.values():
        if not img.has_pose:
            continue
        obs = [(row[p2.point3D_id], p2.xy) for p2 in img.points2D if p2.has_point3D()]
        idx = np.array([o[0] for o in obs], dtype=np.int64)
        xy = np.array([o[1] for o in obs], dtype=np.float64).reshape(-1, 2) * scale - 0.5
        observations[names[img.name]] = (idx, xy)
    return points, errors, observations


def _pose_matrix(image) -> np.ndarray:
    cfw = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
    m = np.eye(4)
    m[:3, :4] = np.asarray(cfw.matrix())
    return invert(m)


def _tie(err_px: float) -> float:
    """A tie-breaker from the re-projection error that can never outweigh one registered frame."""
    return min(float(err_px), 100.0) / 1000.0 if np.isfinite(err_px) else 0.1


def _mapping_options(num_threads: int, seed: int, refine_intrinsics: bool = True):
    import pycolmap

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


def _set_start(db: Path, factor: float | None, w: int, h: int, params: np.ndarray | None = None) -> None:
    """Set the database camera to a pinhole start with focal ``factor`` x the longer side
    (or to the OPENCV ``params``, COLMAP's convention, when given)."""
    if factor is None and params is None:
        return
    import pycolmap

    db_h = pycolmap.Database.open(str(db))
    for cam_db in db_h.read_all_cameras():
        if params is not None:
            cam_db.params = np.asarray(params, dtype=np.float64)
        else:
            f0 = factor * max(w, h)
            cam_db.params = np.array([f0, f0, w / 2 - 0.5, h / 2 - 0.5, 0, 0, 0, 0], dtype=np.float64)
        # A "prior" focal makes the mapper trust it (calibrated two-view geometry at the start).
        cam_db.has_prior_focal_length = True
        db_h.update_camera(cam_db)
    db_h.close()


def _map(db: Path, img_dir: Path, out_dir: Path, num_threads: int, seed: int, refine_intrinsics: bool):
    """The largest model of one incremental mapping run, or None."""
    import pycolmap

    out_dir.mkdir()
    recs = pycolmap.incremental_mapping(db, img_dir, out_dir, _mapping_options(num_threads, seed, refine_intrinsics))
    if not recs:
        return None
    key = max(recs, key=lambda k: recs[k].num_reg_images())
    # An independent copy: the mapper's objects are not needed (nor trusted) past this call.
    return pycolmap.Reconstruction(recs[key])


def rotation_disagreement_deg(cam_poses: dict[int, np.ndarray], lidar_poses: dict[int, np.ndarray] | None,
                              max_gap: int = 10, min_angle_deg: float = 2.0) -> float | None:
    """Median |angle(camera rotation) - angle(LiDAR rotation)| over frame pairs that turned,
    or the hand-eye rotation residual where that is larger (degrees).

    A rigid rig turns both sensors by the same angle whatever the extrinsic, so this needs no
    calibration; a wrong focal length scales the rotations SfM recovers. None when fewer than
    three pairs turned by ``min_angle_deg`` (on a straight drive every model of a wrong focal
    length shows spurious rotations of several degrees, so the measure cannot rank them; the
    surface bundle adjustment fixes the focal length there).
    """
    if not lidar_poses:
        return None
    ks = [k for k in sorted(cam_poses) if k in lidar_poses]
    diffs = []
    for a, i in enumerate(ks):
        for j in ks[a + 1:a + 1 + max_gap]:
            ang_a = np.rad2deg(rotation_angle(cam_poses[i][:3, :3].T @ cam_poses[j][:3, :3]))
            ang_b = np.rad2deg(rotation_angle(lidar_poses[i][:3, :3].T @ lidar_poses[j][:3, :3]))
            if ang_b >= min_angle_deg:
                diffs.append(abs(ang_a - ang_b))
    if len(diffs) < 3:
        return None
    # Right angles about the wrong axes also happen: a model bent by a wrong lens turned by
    # the LiDAR's angles (0.7 deg median) while no rigid mounting fitted its motion (seen on
    # simulated turns seed 1: hand-eye rotation residual 4.8 deg, the extrinsic 32 deg off; a
    # good model fits to 0.05 deg). The hand-eye's own residual (what initialize checks
    # later, without the ground plane) counts too.
    from camlidar.init.handeye import hand_eye

    try:
        he = hand_eye(np.array([cam_poses[k] for k in ks]), np.array([lidar_poses[k] for k in ks]))
        fit = float(he.diagnostics["rotation_residual_deg_median"])
    except (ValueError, np.linalg.LinAlgError):
        fit = 0.0
    # Scaled so that one limit serves both: a good model fits to ~0.05 deg, bent ones from 1 deg.
    return max(float(np.median(diffs)), fit * MAX_ROTATION_DISAGREEMENT_DEG / MAX_HAND_EYE_FIT_DEG)


def _rec_poses(rec, names: dict[str, int]) -> dict[int, np.ndarray]:
    return {names[img.name]: _pose_matrix(img) for img in rec.images.values() if img.has_pose}


# What each stage of _staged_intrinsics frees in global BA: (focal length, principal point, distortion).
INTRINSIC_STAGES = {
    "focal": (True, False, False), "focal+pp": (True, True, False), "all": (True, True, True),
    "distortion": (False, False, True), "distortion+focal": (True, False, True),
}


def _staged_intrinsics(rec, w: int, h: int, disagreement: Callable[[object], float | None] | None = None,
                       distortion_first: bool = False):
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
        rec, kept = _robust_ba_or_revert(rec, w, h, f, pp, extra, accept)
        if not kept:
            break
        accepted = name
    return rec, accepted


def _final_ba(rec, w: int, h: int):
    """A last global BA of everything with a Cauchy loss: the mapper's BA is plain least
    squares, and its last run may predate the final registrations. Reverted if implausible."""
    return _robust_ba_or_revert(rec, w, h, True, True, True)[0]


def _drop_bad_points(rec, max_error_px: float = 4.0) -> int:
    """Delete 3-D points whose re-projection error is above ``max_error_px`` (or not finite)."""
    rec.update_point_3d_errors()
    bad = [pid for pid, p in rec.points3D.items() if not np.isfinite(p.error) or p.error > max_error_px]
    for pid in bad:
        rec.delete_point3D(pid)
    return len(bad)


def _robust_ba_or_revert(rec, w: int, h: int, focal: bool, principal_point: bool, extra: bool,
                         accept: Callable[[object, object], bool] | None = None):
    """A Cauchy-loss BA refining the chosen intrinsics; if the camera comes out implausible (or
    the BA diverged, or ``accept(before, after)`` says no), the reconstruction from before it
    is returned. Returns (rec, kept)."""
    import pycolmap

    backup = pycolmap.Reconstruction(rec)  # re-fitting poses after restoring the camera diverged
    cam_id = next(iter(rec.cameras))
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length, opts.refine_principal_point, opts.refine_extra_params = focal, principal_point, extra
    opts.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    opts.ceres.solver_options.num_threads = 1  # multi-threaded sums differ from run to run
    opts.print_summary = False
    pycolmap.bundle_adjustment(rec, opts)
    if _drop_bad_points(rec) > 0:
        # A few points thrown far out (at the lens' fold, or behind a camera) overflow the mean
        # error and the next solve; without them the same BA converges.
        pycolmap.bundle_adjustment(rec, opts)
        _drop_bad_points(rec)
    err = rec.compute_mean_reprojection_error()
    if plausibility_problems(_camera_from_colmap(rec.cameras[cam_id], w, h)) or not np.isfinite(err) or err > 10:
        return backup, False
    if accept is not None and not accept(backup, rec):
        return backup, False
    return rec, True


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
    while mapping.
    """
    import pycolmap

    pycolmap.logging.minloglevel = 2  # COLMAP's per-image log lines would drown the progress bars
    if len(indices) < 3:
        raise SfMError(f"structure-from-motion needs at least 3 frames, got {len(indices)}")
    width, height = drive.image_size()
    factor = min(1.0, max_image_size / max(width, height))
    min_registered = min_registered or max(3, int(np.ceil(0.5 * len(indices))))
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="camlidar_sfm_") as tmp:
        tmp_p = Path(tmp)
        img_dir = tmp_p / "images"
        img_dir.mkdir()
        t0 = time.perf_counter()
        names = {}
        for k in indices:
            img = drive[k].load_image()
            if factor < 1.0:
                img = cv2.resize(img, (round(width * factor), round(height * factor)), interpolation=cv2.INTER_AREA)
            name = f"{k:06d}.png"
            cv2.imwrite(str(img_dir / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            names[name] = k
        small_w, small_h = (round(width * factor), round(height * factor)) if factor < 1 else (width, height)
        db = tmp_p / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "OPENCV"
        if camera is not None:
            c = camera.scaled(small_w / width) if factor < 1 else camera
            reader.camera_params = colmap_opencv_params(c)
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.num_threads = num_threads  # see matching below: one thread for repeatable runs
        extraction.use_gpu = False
        if on_step:
            on_step("features")
        pycolmap.extract_features(db, img_dir, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=extraction, device=pycolmap.Device.cpu)
        timings["features_s"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        matching = pycolmap.FeatureMatchingOptions()
        # One thread and a fixed RANSAC seed: with several, the pairs' order and the
        # verification's random draws change from run to run, and so did the whole
        # initialization (the same straight drive gave fy +0.4 % in one run, -22 % in the next).
        matching.num_threads = num_threads
        matching.use_gpu = False
        verification = pycolmap.TwoViewGeometryOptions()
        verification.ransac.random_seed = seed
        if on_step:
            on_step("matching")
        pycolmap.match_exhaustive(db, matching_options=matching, verification_options=verification,
                                  device=pycolmap.Device.cpu)
        timings["matching_s"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        # COLMAP starts from a focal length of 1.2 x the image size when nothing is known; a
        # wide lens (KITTI: 0.58 x width) then fails to register. Try a few starting focal
        # lengths on the same matches; keep the model that registers most frames.
        starts = [None] if camera is not None else list(focal_factors)
        if focal_hint is not None and camera is None:
            starts = [focal_hint, *starts]  # for the incremental tries; its fixed try comes first
        recs_all: list[tuple[float, str, object]] = []
        attempts_log: list[dict] = []

        def disagreement(rec) -> float | None:
            return rotation_disagreement_deg(_rec_poses(rec, names), lidar_poses)

        def fixed_attempt(trial: int, ff: float | None, distortion_first: bool = False, passes: int = 1,
                          k1: float = 0.0) -> tuple[bool, bool]:
            """Map with the intrinsics held at the start, then free them in stages.

            Returns (good enough to stop, its turns agree with the LiDAR's).

            With ``passes`` > 1, a model whose turns still disagree with the LiDAR's is mapped
            again from the intrinsics it reached: a strong barrel lens mapped as a pinhole
            gives a bent model, mapped with the distortion found on it a consistent one.
            """
            if k1 and ff is not None:
                f0 = ff * max(small_w, small_h)
                _set_start(db, None, small_w, small_h,
                           params=np.array([f0, f0, small_w / 2, small_h / 2, k1, 0.0, 0.0, 0.0]))
            else:
                _set_start(db, ff, small_w, small_h)
            for p in range(passes):
                if on_step:
                    on_step(f"mapping, fixed intrinsics (start {trial + 1}, pass {p + 1})")
                rec = _map(db, img_dir, tmp_p / f"fixed{trial}_{p}", 1, seed, refine_intrinsics=False)
                if rec is None:
                    return False, False
                rec, stage = _staged_intrinsics(rec, small_w, small_h, disagreement if lidar_poses else None,
                                                distortion_first)
                dis = disagreement(rec)
                agree = dis is None or dis < MAX_ROTATION_DISAGREEMENT_DEG
                if (agree and stage == "all") or stage == "none" or p == passes - 1:
                    break
                _set_start(db, None, small_w, small_h, params=np.array(next(iter(rec.cameras.values())).params))
            err = rec.compute_mean_reprojection_error()
            # Rank by agreement with the LiDAR's turns, registered frames, then re-projection error.
            recs_all.append(((2 if agree else 1) * rec.num_reg_images() - _tie(err), f"fixed-then-{stage}", rec))
            attempts_log.append({"strategy": f"fixed-then-{stage}", "start": ff, "start_k1": k1, "seed": seed,
                                 "registered": rec.num_reg_images(), "reproj_px": err,
                                 "rotation_disagreement_deg": dis})
            # Good enough to stop: every intrinsic freed, the turns agree, nearly all frames in.
            good = stage == "all" and agree and dis is not None and rec.num_reg_images() >= 0.9 * len(indices)
            return good, agree

        # A focal length measured from the LiDAR's turns is trusted first: mapping with it
        # held fixed avoids the two-view intrinsics BA that fails under forward motion.
        done = False
        use_hint = focal_hint is not None and camera is None
        if use_hint:
            # A strong barrel lens mapped as a pinhole bends the model past repair by freeing the
            # distortion afterwards (seen on a 1920x1200 wide lens, k1 = -0.3): further starts
            # with barrel distortion, tried only while the turns still disagree.
            for j, k1 in enumerate((0.0, -0.15, -0.3)):
                done, agree = fixed_attempt(10 * j, focal_hint, distortion_first=True, passes=3 if j == 0 else 2,
                                            k1=k1)
                if done or agree:
                    break
        # Incremental mapping depends on its random initial-pair trials: a few cheap
        # retries with other seeds rescue runs that got stuck after the first two views.
        attempts = [] if done else [(ff, seed + r) for r in range(retries) for ff in starts]
        for trial, (ff, sd) in enumerate(attempts):
            _set_start(db, ff, small_w, small_h)
            if on_step:
                on_step(f"mapping (try {trial + 1}/{len(attempts)})")
            rec = _map(db, img_dir, tmp_p / f"sparse{trial}", 1, sd, refine_intrinsics=True)
            if rec is not None:
                cam_try = _camera_from_colmap(next(iter(rec.cameras.values())), small_w, small_h)
                dis = disagreement(rec)
                ok = not plausibility_problems(cam_try) and (dis is None or dis < MAX_ROTATION_DISAGREEMENT_DEG)
                err = rec.compute_mean_reprojection_error()
                recs_all.append((rec.num_reg_images() * (2 if ok else 1) - _tie(err), "incremental", rec))
                attempts_log.append({"strategy": "incremental", "start": ff, "seed": sd,
                                     "registered": rec.num_reg_images(), "plausible": ok, "reproj_px": err,
                                     "rotation_disagreement_deg": dis})
                if ok and rec.num_reg_images() >= 0.9 * len(indices):
                    break
        best = max(recs_all, key=lambda x: x[0]) if recs_all else None
        if not done and (best is None or best[0] < 2 * min_registered):
            # Weak geometry (forward motion, little rotation): bundle adjustment of the
            # intrinsics on the first two views ruins them and nothing else registers. Map
            # with the intrinsics held at the start, then free them in stages, keeping the
            # last stage whose camera is still plausible (and agrees with the LiDAR's turns).
            for trial, ff in enumerate(starts):
                if not (trial == 0 and use_hint):  # the hint's fixed try ran above
                    fixed_attempt(trial + 1, ff)
            best = max(recs_all, key=lambda x: x[0]) if recs_all else None
        timings["mapping_s"] = time.perf_counter() - t2
    hint = ("try more frames (--frames), a part of the drive with more motion (turns, faster driving, "
            "fewer moving objects), or give an initial camera")
    if best is None:
        raise SfMError(f"structure-from-motion built no model from {len(indices)} frames "
                       f"(no image pair with enough parallax and matches): {hint}")
    strategy, rec = best[1], best[2]
    if strategy == "incremental":
        rec = _final_ba(rec, small_w, small_h)
    n_reg = rec.num_reg_images()
    if n_reg < min_registered:
        tried = ", ".join(f"{a['strategy']} {a['registered']}" for a in attempts_log)
        raise SfMError(f"structure-from-motion registered only {n_reg} of {len(indices)} frames "
                       f"(need {min_registered}; tries: {tried}): {hint}")
    if rec.num_cameras() != 1:
        raise SfMError(f"structure-from-motion produced {rec.num_cameras()} cameras instead of one shared camera")
    col_cam = next(iter(rec.cameras.values()))
    cam_small = _camera_from_colmap(col_cam, small_w, small_h)
    cam_full = cam_small
    if factor < 1.0:
        s = cam_small.scaled(width / small_w)
        cam_full = Camera(s.fx, s.fy, s.cx, s.cy, s.distortion, width=width, height=height)
    poses = _rec_poses(rec, names)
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
    return SfMResult(cam_full, dict(sorted(poses.items())), points, reproj, len(indices), problems, timings,
                     strategy, attempts_log, observations, point_errors)
