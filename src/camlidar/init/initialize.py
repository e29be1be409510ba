"""Target-less initialization: intrinsics by SfM, extrinsics by aligning the two odometries.

Stages (each timed and reported): LiDAR odometry over the whole drive (KISS-ICP), frame
selection on that motion, SfM on the selected frames (intrinsics and visual odometry up to
scale), LiDAR poses at the image times, ground planes of both sensors, and the hand-eye
calibration with its observability analysis. The result is a full Calibration and a report.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from camlidar.config import InitConfig
from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.data.drive import Drive
from camlidar.errors import CamlidarError, Concern
from camlidar.geometry.camera import Camera
from camlidar.geometry.lens import coupling_warning, rotation_pp_coupling
from camlidar.geometry.transforms import invert, make_pose, matrix_to_rotvec
from camlidar.init.focal import focal_from_turns
from camlidar.init.frames import FrameSelection, select_motion_frames
from camlidar.init.ground import camera_ground, lidar_ground
from camlidar.init.handeye import (
    MODEL_WRONG_ROT_RESIDUAL_DEG,
    STRAIGHT_MAX_ROT_DEG,
    TRANSLATION_RESET,
    TRANSLATION_UNOBSERVED,
    GroundPlane,
    HandEyeResult,
    consistent_frames,
    hand_eye,
    lidar_rotation_diversity,
)
from camlidar.init.learned import resolve_features
from camlidar.init.motion import MotionResult, compensate
from camlidar.init.odometry import poses_at_image_times, refine_poses
from camlidar.init.progress import Stages
from camlidar.init.sfm import SfMError, SfMResult, SiftPrefetch, run_sfm
from camlidar.init.structure import FOCAL_SCAN, START_MIN_STD_M, align_structure, build_local_maps
from camlidar.init.surface_ba import lidar_bundle_adjust, unusual_lens_warnings
from camlidar.init.surface_priors import (
    PP_GUESS_STD_FRAC,
    ROT_PRIOR_FLOOR_DEG,
    STRAIGHT_ROT_PRIOR_FLOOR_DEG,
    widen_rotation_prior,
)
from camlidar.init.tracks import PendingTracks, TrackFeatures
from camlidar.metrics import rotation_error_deg, translation_error
from camlidar.outputs import jsonable as _jsonable
from camlidar.outputs import staged_output

MIN_TRAVEL_M = 0.5  # below this the drive is taken as standing still: SfM has no baseline
# A model cut at a jump of its scale keeps at least this many frames (and half of them); shorter
# runs determine less than the whole model (see _sfm_attempt).
MIN_CUT_FRAMES = 6
DENSE_MAX_POINTS = 20000  # all of a drive's dense tracks (~9 000): the point is more observations
# The starts of two warnings of the motion stages that the surface adjustment can make untrue
# (see superseded_warnings).
SFM_CAMERA_IMPLAUSIBLE = "the SfM camera looks implausible: "
SFM_CAMERA_ADVICE = " (check it, or give an initial camera)"
STRAIGHT_HEIGHT_ZEROED = "on a nearly straight drive the camera's height above the road rests on an SfM camera"


@dataclass
class InitResult:
    calibration: Calibration
    report: dict
    warnings: list[str] = field(default_factory=list)
    # Intermediate results, for the later stages of `camlidar calibrate` and for diagnosis.
    lidar_poses: np.ndarray | None = None  # (N,4,4) LiDAR world poses at the image times
    sfm: SfMResult | None = None
    ground_lidar: GroundPlane | None = None
    ground_camera: GroundPlane | None = None
    drive: Drive | None = None  # the drive whose scans it used (motion-compensated where they could be)


def _travel_dirs(poses: np.ndarray) -> np.ndarray:
    """Unit directions of travel between consecutive poses, in each sensor's own frame."""
    out = []
    for a, b in zip(poses[:-1], poses[1:]):
        t = (invert(a) @ b)[:3, 3]
        if np.linalg.norm(t) > 1e-9:
            out.append(t / np.linalg.norm(t))
    return np.array(out) if out else np.zeros((0, 3))


def _up_hints(lidar_poses: np.ndarray, first) -> tuple[np.ndarray, np.ndarray]:
    """Which way is up for each sensor: the axis the rig turned about when it turned enough,
    else the usual mounting (LiDAR +z, camera -y). Used only to tell the road from walls."""
    rv = np.array([matrix_to_rotvec((invert(a) @ b)[:3, :3]) for a, b in zip(lidar_poses[:-1], lidar_poses[1:])])
    if len(rv) >= 3 and np.rad2deg(np.linalg.norm(rv, axis=1).sum()) > 20.0:
        axis = np.linalg.svd(rv, full_matrices=False)[2][0]
        return axis, first.T_cam_lidar[:3, :3] @ axis
    return np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])


def _camera_dict(cam: Camera) -> dict:
    return {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "distortion": [float(v) for v in cam.distortion]}


def surface_rotation_prior(he: HandEyeResult, cam: Camera, principal_point_refined: bool, straight: bool,
                           principal_point_known: bool = False
                           ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], bool]:
    """The surface adjustment's rotation prior (R, std (3,) rad, axes) from the hand-eye, and
    whether it was widened for a principal point that was not measured (and, on a straight
    drive, for a roll the motion does not measure: STRAIGHT_ROT_PRIOR_FLOOR_DEG).

    Under forward motion alone SfM's principal point is no measurement even where it refined
    it: cy against the pitch (cx against the yaw) is as free in SfM's bundle adjustment as in
    the surface adjustment (KITTI 0009: SfM's cy 17 px off; the prior, held to SfM's frame
    within 0.1 deg, kept the adjustment there, 1.46 deg off; widened, 0.81 deg and cy 10 px off).
    ``principal_point_known``: the camera is the user's, held: only the straight drive's roll
    floor widens the prior.
    """
    prior = (he.T_cam_lidar[:3, :3], np.deg2rad(he.rotation_std_deg), he.rotation_axes)
    if principal_point_refined and not straight:
        return prior, False
    floor = STRAIGHT_ROT_PRIOR_FLOOR_DEG if straight else ROT_PRIOR_FLOOR_DEG
    pp_std = 0.0 if principal_point_known else PP_GUESS_STD_FRAC * max(cam.width, cam.height)
    return widen_rotation_prior(prior, cam, pp_std, floor), True


def _structure_stage(drive: Drive, sfm: SfMResult, lidar_poses: np.ndarray, he: HandEyeResult, adv,
                     config: InitConfig, hold_camera: bool = False, dense: TrackFeatures | None = None):
    """Register the SfM model to the scans, then the surface bundle adjustment (see init.structure);
    ``hold_camera``: SfM's camera is the user's, held there too; ``dense``: the dense tracks'
    features started ahead (see _dense_features)."""
    T, cam = he.T_cam_lidar, sfm.camera  # noqa: N806
    rep: dict = {"used": False}
    if he.diagnostics["rotation_residual_deg_median"] > MODEL_WRONG_ROT_RESIDUAL_DEG:
        # The SfM model is wrong (its rotations disagree with the LiDAR's by degrees): nothing to
        # register (a model with a wrong focal length but consistent motion is what the
        # adjustment below repairs, so only a clear disagreement stops it).
        return T, cam, rep, [Concern("structure alignment skipped: the camera and LiDAR motions disagree")]
    reg = sorted(sfm.poses)
    maps = build_local_maps(reg, lidar_poses, lambda k: drive[k].load_scan(), view_dir=T[2, :3], progress=adv)
    # Without turns neither SfM nor the turns measure the focal length: the registration scans it.
    straight = he.diversity["max_rotation_deg"] < STRAIGHT_MAX_ROT_DEG
    # Where the motion left the translation beyond one start's reach, the registration starts
    # again along those axes.
    t1, s1, st1 = align_structure(sfm, maps, T, he.scale,
                                  lateral_scales=FOCAL_SCAN if straight and not hold_camera else (),
                                  free_axes=he.translation_axes[he.translation_std_m > START_MIN_STD_M])
    adv()
    rep["registration"] = st1
    # The scan's focal length is the surface adjustment's start only: where the adjustment's
    # checks refuse its result, the camera stays SfM's.
    m = st1.get("lateral_scale", 1.0)
    cam_ba = cam
    if m != 1.0:
        cam_ba = Camera(cam.fx / m, cam.fy / m, cam.cx, cam.cy, cam.distortion, width=cam.width, height=cam.height)
        rep["focal_from_surfaces"] = {"lateral_scale": m, "fx": cam_ba.fx, "sfm_fx": sfm.camera.fx}
    if st1.get("failed"):
        return T, cam, rep, [Concern(f"the SfM points do not meet the LiDAR surfaces ({st1['n_points']} of "
                                     f"{st1['n_total']} near one): extrinsic from the motion alone")]
    prior, widened = surface_rotation_prior(he, cam, sfm.principal_point_refined, straight, hold_camera)
    if widened:
        rep["rotation_prior_widened_for_pp_deg"] = np.rad2deg(prior[1]).tolist()
    # Without turns the surfaces fix neither the principal point nor the translation well.
    rep["prior_coupled_to_principal_point"] = not straight
    tracks, scale, maps_ba, ba_options = sfm, s1, maps, {"lateral_scale": m}
    if config.dense_tracks and not straight:
        # Every frame between the SfM frames, the cameras at the odometry's poses (see init.tracks).
        frames_all = list(range(min(reg), max(reg) + 1))
        cam_poses = {k: lidar_poses[k] @ invert(t1) for k in frames_all}
        with PendingTracks(drive, frames_all, cam_ba, cam_poses, verbose=config.verbose, prefetched=dense) as job:
            # The tracks' maps on this core while COLMAP matches and triangulates on the other.
            maps_ba = build_local_maps(frames_all, lidar_poses, lambda k: drive[k].load_scan(), view_dir=t1[2, :3])
            tracks = job.result()
            ahead = job.features_ahead
        scale, ba_options = 1.0, {"max_points": DENSE_MAX_POINTS}
        rep["dense_tracks"] = {"frames": len(frames_all), "points": len(tracks.points), "features_ahead": ahead}
    try:
        ba = lidar_bundle_adjust(tracks, maps_ba, lidar_poses, cam_ba, t1, scale, rotation_prior=prior,
                                 principal_point_determined=not straight, hold_camera=hold_camera, **ba_options)
    except ValueError as exc:
        return T, cam, rep, [f"surface bundle adjustment not run: {exc}"]
    adv()
    err, claimed = ba.translation_error_m, ba.translation_claimed
    rep.update({
        "points": ba.n_points, "observations": ba.n_observations, "on_surface": ba.n_on_surface,
        "median_reprojection_px": ba.median_reprojection_px, "median_surface_m": ba.median_surface_m,
        "translation_error_estimate_m": err.tolist(), "rotation_spread_deg": ba.rotation_spread_deg,
        "focal_spread": ba.focal_spread, "camera": _camera_dict(ba.camera),
        "translation_m": ba.T_cam_lidar[:3, 3].tolist(),
        "translation_claimed": claimed.tolist(), "warnings": ba.warnings, "diagnostics": ba.diagnostics,
    })
    if ba.warnings:
        return T, cam, rep, ["surface bundle adjustment not used: " + w for w in ba.warnings]
    rep["used"] = True
    warns = [] if hold_camera else unusual_lens_warnings(ba.camera)
    if straight:
        # Without turns the pitch, the principal point's cy and the SfM points' placement trade
        # freely, and the halves once agreed on a wrong translation (simulated straight drive: 46
        # cm off, claimed to 5 cm): it is not claimed. But it is the better value: with the focal
        # length from the registration's scan, on four straight drives 3.3-10 cm off where the
        # motion's (none) was 27-148 cm off (KITTI 0009 and re-imaged, simulated van and roof rigs).
        claimed = np.zeros(3, dtype=bool)
        rep["translation_claimed"] = claimed.tolist()
        rep["translation_from"] = "surfaces"
        warns.append("on a nearly straight drive the SfM points on the LiDAR surfaces give the translation but "
                     "cannot confirm it: it is not claimed, and how far off it may be is what the image edges "
                     "show (calibrate's verdict and 1 sigma)")
        t = ba.T_cam_lidar[:3, 3]
    else:
        if not claimed.all():
            warns.append("the SfM points on the LiDAR surfaces fix the translation only partly (estimated error "
                         + ", ".join(f"{100 * v:.0f}" for v in err) + " cm along camera x, y, z): the rest comes "
                         "from the motion")
        t = np.where(claimed, ba.T_cam_lidar[:3, 3], T[:3, 3])
        rep["translation_from"] = "surfaces" if claimed.all() else "surfaces where claimed, the motion elsewhere"
    return make_pose(ba.T_cam_lidar[:3, :3], t), ba.camera, rep, warns


def superseded_warnings(warnings: list[str], structure: dict, hold_camera: bool,
                        extrinsic_given: bool = False) -> tuple[list[str], list[str]]:
    """``warnings`` without what the surface adjustment's result (or the user's extrinsic, where
    ``extrinsic_given``) made untrue, and those taken out.

    The motion stages warn as they go: the hand-eye that it zeroes the translation components
    the motion does not observe (or all of it, for a rig no car has), the straight-drive check
    that it zeroes the whole translation, SfM that it kept its starting camera. Where the
    adjustment was used (``structure``: its report from _structure_stage), its translation
    replaces those zeros (on a straight drive all of it, reported as not determined; elsewhere
    where claimed) and its camera SfM's: a user read "the translation is set to zero" twice
    beside the surfaces' 1.48 m (simulated van rig,
    benchmarks/bench_real.py s43; KITTI 0009 likewise), and "they stay at the starting guess"
    beside fx 960 px where SfM had kept 745. The zeroing warnings go; SfM's is said of SfM, with
    where the camera came from.
    """
    used = bool(structure.get("used"))
    translation_replaced = extrinsic_given or (used and structure.get("translation_from") == "surfaces")
    kept, gone = [], []
    for w in warnings:
        if translation_replaced and w.startswith((TRANSLATION_UNOBSERVED, TRANSLATION_RESET, STRAIGHT_HEIGHT_ZEROED)):
            gone.append(w)
        elif used and w.startswith(SFM_CAMERA_IMPLAUSIBLE) and not hold_camera:
            gone.append(w)
            why = w[len(SFM_CAMERA_IMPLAUSIBLE):].removesuffix(SFM_CAMERA_ADVICE)
            kept.append(f"structure-from-motion alone did not determine the camera ({why}): the intrinsics come "
                        "from the surface adjustment (SfM tracks on the LiDAR surfaces)")
        else:
            kept.append(w)
    return kept, gone


def _dense_features(run: _Run, reg: list[int], early: TrackFeatures | None = None) -> TrackFeatures | None:
    """The dense tracks' features started on the other core where _structure_stage will want
    them: tracks on, a drive with turns (the LiDAR's, as the hand-eye will measure them), every
    frame between the first and last of ``reg`` (SfM's registered frames, or before SfM the
    frames it is given: ``early`` is then None and the camera left to the tracks, see
    TrackFeatures). ``early``: the features started before SfM, returned when they are of
    these frames, else closed. A guess that misses costs only the other core's time: the
    tracks take the features only if their frames are the tracks' own."""
    want = run.config.dense_tracks and len(reg) >= 2 and (
        lidar_rotation_diversity(run.lidar_at_images[reg])["max_rotation_deg"] >= STRAIGHT_MAX_ROT_DEG)
    frames = list(range(min(reg), max(reg) + 1)) if want else []
    if early is not None:
        if want and early.serves(frames, None, 1):
            return early
        early.close()
    if not want:
        return None
    return TrackFeatures(run.drive, frames, None, verbose=run.config.verbose)


def _selection_report(sel: FrameSelection) -> dict:
    return {"indices": sel.indices, "step": sel.step_m, "window": list(sel.window), "total_motion": sel.total_motion}


def _refine_stage(st: Stages, name: str, drive: Drive, raw_poses: np.ndarray, lo: int, hi: int):
    """Point-to-plane refinement of the KISS-ICP poses over frames lo..hi, as one timed stage."""
    with st.stage(name, total=max(1, min(hi, len(drive) - 1) - max(lo, 0))) as adv:
        return refine_poses(drive, raw_poses, lo, hi, on_frame=adv)


def retry_n_init(n_init: int, n_frames: int) -> int | None:
    """The sparser frame count SfM is run again on when its first model fails (None: no retry)."""
    n = int(round(0.75 * n_init))
    return n if 8 <= n < min(n_init, n_frames) else None


def judge_cut(cam_poses: np.ndarray, lidar_poses: np.ndarray, n_run: int) -> tuple[HandEyeResult, bool, dict]:
    """Whether a model whose motion agrees with the LiDAR's over only ``n_run`` consecutive frames is
    kept whole; returns the hand-eye of all its frames, the decision and what it rests on.

    Cut only a model that no rigid mounting fits: one slightly bent by a wrong lens disagrees a
    little everywhere, and its longest agreeing run can be a few frames of straight driving that
    determine less than the whole (simulated wide s-curve seed 14: cut to 3 frames, the
    extrinsic went from 2.8 to 162 deg off). A jump of the model's scale is a break no lens
    explains, and the rotations do not show it: kept whole, the hand-eye scale of the simulated
    roof-rig drives s41 and s42 came out 0.5x and 1/11 of what most of their frames say (their
    models jump by that between two frames), and everything after it failed (1.1 m off).
    """
    first = hand_eye(cam_poses, lidar_poses)
    fit_all = first.diagnostics["rotation_residual_deg_median"]
    by_length = consistent_frames(cam_poses, lidar_poses, angle_tol_deg=360.0)
    scale_break = len(by_length) < len(cam_poses) and n_run >= max(MIN_CUT_FRAMES, len(cam_poses) // 2)
    keep = fit_all <= MODEL_WRONG_ROT_RESIDUAL_DEG and not scale_break
    return first, keep, {"hand_eye_fit_all_frames_deg": fit_all, "scale_break": bool(scale_break)}


@dataclass
class _SfMAttempt:
    sfm: SfMResult | None
    reg: list[int]
    first: HandEyeResult | None  # the hand-eye of all frames, when it was needed to judge the model
    warnings: list[str]
    report: dict
    failure: str | None  # why this model cannot be used as it is (None: it can)
    error: Exception | None = None


def _sfm_attempt(st: Stages, stage: str, drive: Drive, indices: list[int], lidar_at_images: np.ndarray, *,
                 camera: Camera | None, focal_hint: float | None, config: InitConfig,
                 hold_camera: bool = False, prefetched: SiftPrefetch | None = None) -> _SfMAttempt:
    """SfM on ``indices``, its model checked against the LiDAR's motion and cut to the part that agrees."""
    warnings: list[str] = []
    with st.stage(stage, total=4) as adv:
        try:
            sfm = run_sfm(drive, indices, max_image_size=config.max_image_size, camera=camera,
                          on_step=lambda s: adv(description=s), focal_hint=focal_hint,
                          lidar_poses={k: lidar_at_images[k] for k in indices}, verbose=config.verbose,
                          features=config.features, hold_camera=hold_camera, prefetched=prefetched)
        except SfMError as e:
            return _SfMAttempt(None, [], None, [], {"error": str(e)}, str(e), e)
    cam = sfm.camera
    if sfm.problems:
        # The advice is for a camera that stays SfM's (see superseded_warnings).
        warnings.append(SFM_CAMERA_IMPLAUSIBLE + "; ".join(sfm.problems) + SFM_CAMERA_ADVICE)
    report = {"registered": sfm.n_registered, "input_frames": sfm.n_input,
              "mean_reprojection_px": sfm.mean_reprojection_px, "points": int(len(sfm.points)),
              "camera": _camera_dict(cam), "problems": sfm.problems,
              "timings_s": {k: round(v, 3) for k, v in sfm.timings.items()},
              "strategy": sfm.strategy, "attempts": sfm.attempts, "features": sfm.features,
              "features_fallback": sfm.features_fallback, "match_stats": sfm.match_stats}
    if sfm.features_fallback is not None:
        warnings.append(f"SfM with XFeat + LighterGlue failed ({sfm.features_fallback}): it was run again with SIFT")
    if sfm.n_registered < sfm.n_input:
        warnings.append(f"SfM registered {sfm.n_registered} of {sfm.n_input} selected frames")

    reg = sorted(sfm.poses)
    all_poses = np.array([sfm.poses[k] for k in reg])
    run = [reg[i] for i in consistent_frames(all_poses, lidar_at_images[reg])]
    report["consistent_frames"] = run
    first = None  # the hand-eye of the frames used, without ground planes
    failure = None
    if len(run) < len(reg):
        first, keep_whole, cut_report = judge_cut(all_poses, lidar_at_images[reg], len(run))
        report.update(cut_report)
        if keep_whole:
            run = reg
    if len(run) < len(reg):
        if len(run) >= 3:
            warnings.append(f"the SfM motion agrees with the LiDAR's only over frames {run[0]}-{run[-1]} "
                            f"({len(run)} of {len(reg)} registered): the rest of the model is left out of the "
                            "motion alignment and the structure stages")
            sfm = sfm.subset(run)
            reg = run
            first = None
        else:
            failure = "its motion agrees with the LiDAR's over fewer than 3 consecutive frames"
            warnings.append(Concern("the SfM motion agrees with the LiDAR's over fewer than 3 consecutive "
                                    "frames: the whole model is used, and the motion alignment may be wrong"))
    return _SfMAttempt(sfm, reg, first, warnings, report, failure)


@dataclass
class _Run:
    """What the stages of one initialization share, and the report and warnings they add to."""

    drive: Drive
    config: InitConfig
    st: Stages
    report: dict
    warnings: list[str] = field(default_factory=list)
    motion: MotionResult | None = None
    raw_poses: np.ndarray | None = None  # (N,4,4) KISS-ICP poses of every scan
    lidar_poses: np.ndarray | None = None  # ... refined over the frames of ``window``
    lidar_at_images: np.ndarray | None = None  # ... at the image times
    sel: FrameSelection | None = None
    window: tuple[int, int] = (0, 0)  # frames lo..hi the refinement covers
    early_sift: SiftPrefetch | None = None  # SfM's features started after the odometry's first pass

    def refine(self, name: str, lo: int, hi: int) -> None:
        self.window = (lo, hi)
        self.lidar_poses, self.report["lidar_odometry"]["refinement"] = _refine_stage(
            self.st, name, self.drive, self.raw_poses, lo, hi)


def initialize(
    drive: Drive,
    config: InitConfig | None = None,
    *,
    camera: Camera | None = None,
    T_init: np.ndarray | None = None,  # noqa: N803
    progress: bool = True,
    motion: MotionResult | None = None,
    hold_camera: bool = False,
    early_sift: SiftPrefetch | None = None,
) -> InitResult:
    """Initial intrinsics and extrinsic for ``drive`` without any user guess.

    ``config``: the frame count, dense tracks, image size, LiDAR range and COLMAP's log
    (:class:`camlidar.config.InitConfig`; None: its defaults). ``camera`` (optional) seeds
    SfM; ``T_init`` (optional) is a known extrinsic: it is kept as the output and the motion
    alignment is reported beside it. ``motion`` (optional): the drive's LiDAR odometry and
    motion-compensated scans from :func:`camlidar.init.motion.compensate`, when the caller
    has them already; otherwise they are computed here. ``early_sift``: SfM's SIFT features
    started by that caller on a guess of the frames (:func:`sift_ahead`), taken when they are
    of the frames chosen here, closed in any case. ``hold_camera``: ``camera`` is known
    (a target calibration, the camera's CameraInfo): SfM maps with it held and the surface
    adjustment frees only the extrinsic, so the result's camera is ``camera`` and its
    extrinsic is the one for that camera. A camera that only seeds SfM leaves the principal
    point to trade against the rotation as with none (KITTI 0009 re-imaged, its true lens
    given as a seed: cx 23 px and the rotation 1.4 deg off; held: 0.12 deg).
    """
    config = InitConfig() if config is None else config
    config.validate()
    if hold_camera and camera is None:
        raise CamlidarError("holding the camera needs a camera (--init with a camera section, or --camera)")
    if len(drive) < 3:
        raise CamlidarError(f"{drive.root}: initialization needs at least 3 frames, the drive has {len(drive)}")
    drive.check_image_sizes()
    report: dict = {"dataset": str(drive.root), "frames": len(drive), "n_init": config.n_frames}
    with Stages(progress) as st, contextlib.ExitStack() as cleanup:
        run = _Run(drive, config, st, report)
        cleanup.callback(lambda: run.early_sift is not None and run.early_sift.close())
        _lidar_odometry(run, motion, camera)
        # SfM's features need only the images of the chosen frames: on the other core while the
        # LiDAR poses are refined (the same database as after them, see SiftPrefetch).
        sift = _sfm_features(run, camera, early_sift or run.early_sift)
        if sift is not None:
            cleanup.enter_context(sift)
        _lidar_refinement(run)
        drive = run.drive  # motion-compensated from here on
        hint = _focal_hint(run) if camera is None else None
        # The dense tracks' features beside SfM's mapping, on the frames it is given (see TrackFeatures).
        early = _dense_features(run, run.sel.indices)
        if early is not None:
            cleanup.enter_context(early)
        att = _structure_from_motion(run, dict(camera=camera, focal_hint=hint, config=config, hold_camera=hold_camera),
                                     sift)
        sfm, reg, first = att.sfm, att.reg, att.first
        dense = _dense_features(run, reg, early)
        if dense is not None and dense is not early:
            cleanup.enter_context(dense)
        run.warnings += att.warnings
        report["sfm"] = att.report
        cam_poses = np.array([sfm.poses[k] for k in reg])
        lid_poses = run.lidar_at_images[reg]
        g_lidar, g_cam, up_l = _ground_stage(run, sfm, reg, cam_poses, lid_poses, first)
        he = _hand_eye_stage(run, sfm, cam_poses, lid_poses, g_cam, g_lidar, up_l)
        with st.stage("structure alignment", total=len(reg) + 2) as adv:
            T, cam, sa_report, sa_warnings = _structure_stage(drive, sfm, run.lidar_at_images, he, adv,  # noqa: N806
                                                              config, hold_camera, dense)
        report["structure"] = sa_report
        run.warnings += sa_warnings
        run.warnings, report["superseded_warnings"] = superseded_warnings(run.warnings, sa_report, hold_camera,
                                                                          T_init is not None)
        if T_init is not None:
            report["hand_eye"]["vs_T_init"] = {"rotation_deg": rotation_error_deg(T_init, T),
                                               "translation_m": translation_error(T_init, T)}
            T = np.asarray(T_init, dtype=np.float64)  # noqa: N806
    # Whatever the data, the lens decides how well the principal point is told from the
    # rotation (benchmarks/results_init.md: 6-12 px off on simulated KITTI-lens drives).
    coupling = rotation_pp_coupling(cam)
    report["principal_point_coupling"] = coupling
    report["camera_held"] = hold_camera
    if not hold_camera and (text := coupling_warning(coupling)) is not None:
        run.warnings.append(text)
    report["stage_times_s"] = st.times
    report["warnings"] = run.warnings
    calib = Calibration(cam, T, extras={"source": "camlidar initialize"})
    return InitResult(calib, report, run.warnings, run.lidar_at_images, sfm, g_lidar, g_cam, run.drive)


def sift_ahead(drive: Drive, poses: np.ndarray, config: InitConfig, camera: Camera | None) -> SiftPrefetch | None:
    """SfM's SIFT features started on the frames the odometry's first pass ``poses`` would choose.

    The odometry's later passes (one thread) move the poses by centimetres, and the choice of
    frames spread in motion rarely changes with them (KITTI 0009, 0000 and the demo drive: the
    same 20 frames after the first pass as after the last), so the features run on the other
    core from then on instead of after the last pass; the initialization takes them only if
    its frames are these (:meth:`SiftPrefetch.serves`) and otherwise starts afresh."""
    if resolve_features(config.features) != "sift" or len(poses) < 3:
        return None
    indices = select_motion_frames(poses, config.n_frames).indices
    return SiftPrefetch(drive, indices, config.max_image_size, camera, verbose=config.verbose)


def _sfm_features(run: _Run, camera: Camera | None, early: SiftPrefetch | None) -> SiftPrefetch | None:
    """SfM's features need only the images of the chosen frames: on the other core while the
    LiDAR poses are refined (the same database as after them, see SiftPrefetch); ``early``
    (started after the odometry's first pass) when it is of these frames, else closed."""
    if resolve_features(run.config.features) != "sift":
        if early is not None:
            early.close()
        return None
    if early is not None:
        taken = early.serves(run.sel.indices, camera, run.config.max_image_size, 1, 0)
        run.report["frame_selection"].update(features_from_first_pass=taken, first_pass_indices=early.key[0])
        if taken:
            return early
        early.close()
    return SiftPrefetch(run.drive, run.sel.indices, run.config.max_image_size, camera, verbose=run.config.verbose)


def _lidar_odometry(run: _Run, motion: MotionResult | None, camera: Camera | None) -> None:
    """The LiDAR odometry with the motion-compensated scans, and the SfM frames chosen on its motion
    (``camera``: SfM's start, for the features started after the odometry's first pass)."""
    report, st = run.report, run.st
    max_range = run.config.max_range
    if motion is None:
        def first_pass(poses: np.ndarray) -> None:
            run.early_sift = sift_ahead(run.drive, poses, run.config, camera)

        with st.stage("LiDAR odometry", total=2 * len(run.drive)) as adv:
            motion = compensate(run.drive, enabled=run.config.motion_compensation, max_range=max_range,
                                on_frame=adv, on_first_pass=first_pass)
        run.warnings += motion.warnings
    run.drive = drive = motion.drive
    run.motion = motion
    run.raw_poses = motion.poses
    report["lidar_odometry"] = {**motion.report, "max_range_m": max_range}
    travel = motion.report.get("path_length_m", 0.0)
    if travel < MIN_TRAVEL_M:
        # Said here, in words, not after SfM has failed on images that do not move (~35 s).
        raise CamlidarError(f"{drive.root}: the LiDAR odometry measured {travel:.2f} m of travel over {len(drive)} "
                            f"frames: the initialization needs a drive that moves (a few metres, ideally with turns)")

    with st.stage("frame selection"):
        run.sel = select_motion_frames(run.raw_poses, run.config.n_frames)
        run.warnings += run.sel.warnings
    report["frame_selection"] = _selection_report(run.sel)


def _lidar_refinement(run: _Run) -> None:
    """The odometry refined around the chosen frames (deskewed again along it, and refined again),
    and the LiDAR poses at the image times."""
    report, st, motion, drive = run.report, run.st, run.motion, run.drive
    run.refine("LiDAR pose refinement", min(run.sel.indices) - 2, max(run.sel.indices) + 2)
    if motion.source is not None:
        # Deskewed along the refined poses, then refined again (see MotionResult.redeskewed).
        run.drive = drive = motion.redeskewed(run.lidar_poses).drive
        run.refine("LiDAR pose refinement (deskewed again)", *run.window)

    with st.stage("time alignment"):
        run.lidar_at_images, max_shift = poses_at_image_times(drive, run.lidar_poses)
    report["time_alignment"] = {"max_image_scan_offset_s": max_shift,
                                "interpolated": bool(max_shift > 0)}


def _focal_hint(run: _Run) -> float | None:
    """The focal length from the LiDAR's turns as a factor of the longer image side (None: not measured)."""
    with run.st.stage("focal length from turns"):
        f_turns, f_info = focal_from_turns(run.drive, run.lidar_at_images)
    run.report["focal_from_turns"] = {"focal_px": f_turns, **f_info}
    return None if f_turns is None else f_turns / max(run.drive.image_size())


def _structure_from_motion(run: _Run, sfm_args: dict, sift: SiftPrefetch | None = None) -> _SfMAttempt:
    """SfM on the selected frames (from ``sift``'s features when given), run again on a sparser
    selection when no rigid rig fits its model."""
    att = _sfm_attempt(run.st, "structure-from-motion", run.drive, run.sel.indices, run.lidar_at_images,
                       prefetched=sift, **sfm_args)
    n_init = run.config.n_frames
    n_retry = retry_n_init(n_init, len(run.drive))
    if att.failure is not None and n_retry is not None:
        # Which frames a drive needs is not known beforehand (the real KITTI drive 0000: with
        # 20 the model agrees with the LiDAR over no 3 frames and the extrinsic is 117 deg
        # off, with 15 frames 0-6 agree and it is 2.8 deg off), but a model no rigid rig
        # fits is detected: SfM gets a second, sparser selection.
        att = _retry_sfm(run, att, n_retry, sfm_args)
    if att.error is not None:
        raise att.error
    return att


def _retry_sfm(run: _Run, att: _SfMAttempt, n_retry: int, sfm_args: dict) -> _SfMAttempt:
    """SfM again on ``n_retry`` frames; returns the attempt kept: the retry, unless it failed too and
    the first built a model."""
    n_init, sel, report = run.config.n_frames, run.sel, run.report
    sel2 = select_motion_frames(run.raw_poses, n_retry)
    lo, hi = run.window
    lo2, hi2 = min(sel2.indices) - 2, max(sel2.indices) + 2
    if lo2 < lo or hi2 > hi:
        run.refine("LiDAR pose refinement (retry)", min(lo, lo2), max(hi, hi2))
        run.lidar_at_images, _ = poses_at_image_times(run.drive, run.lidar_poses)
    att2 = _sfm_attempt(run.st, f"structure-from-motion (retry, {n_retry} frames)", run.drive, sel2.indices,
                        run.lidar_at_images, **sfm_args)
    report["sfm_retry"] = {"first_n_init": n_init, "first_failure": att.failure,
                           "first_indices": sel.indices, "retry_n_init": n_retry,
                           "retry_failure": att2.failure}
    if att.error is not None and att2.error is not None:
        raise SfMError(f"{att.error}; run again on {n_retry} frames: {att2.error}") from att2.error
    if att2.failure is None or att.error is not None:
        run.warnings.append(f"SfM on {n_init} frames failed ({att.failure}): it was run again on "
                            f"{n_retry} frames" + ("" if att2.failure is None else
                                                   f", which failed too ({att2.failure})"))
        run.sel = sel2
        report["frame_selection"] = _selection_report(sel2)
        run.warnings += sel2.warnings
        return att2
    run.warnings.append(f"SfM on {n_init} frames failed ({att.failure}) and again on {n_retry} "
                        f"frames ({att2.failure}): the first model is used")
    return att


def _ground_stage(run: _Run, sfm: SfMResult, reg: list[int], cam_poses: np.ndarray, lid_poses: np.ndarray,
                  first: HandEyeResult | None) -> tuple[GroundPlane | None, GroundPlane | None, np.ndarray]:
    """The road plane in the scans and in the SfM points; returns them and the LiDAR's up hint."""
    with run.st.stage("ground planes", total=2) as adv:
        if first is None:
            first = hand_eye(cam_poses, lid_poses)
        up_l, up_c = _up_hints(lid_poses, first)
        g_lidar, info_l = lidar_ground([run.drive[k].load_scan() for k in reg],
                                       travel_dir=_travel_dirs(lid_poses), up_hint=up_l)
        adv()
        # Road points from SfM: the inlier band is 10 cm, in SfM units via the first scale.
        travel_w = np.array([p[:3, :3] @ d for p, d in zip(cam_poses[:-1], _travel_dirs(cam_poses))])
        g_cam, info_c = camera_ground(sfm.points, cam_poses, 0.1 / max(first.scale, 1e-9), travel_w,
                                      up_hint_camera=up_c)
        adv()
    run.report["ground"] = {"lidar": info_l, "camera": info_c, "lidar_found": g_lidar is not None,
                            "camera_found": g_cam is not None}
    if g_lidar is not None:
        run.report["ground"]["lidar_plane"] = {"normal": g_lidar.normal.tolist(), "height_m": g_lidar.height}
    if g_cam is None or g_lidar is None:
        run.warnings.append("the road plane was not found in " + ("the SfM points" if g_cam is None else "the scans")
                            + ": no ground-plane constraint on roll and height")
    return g_lidar, g_cam, up_l


def _hand_eye_stage(run: _Run, sfm: SfMResult, cam_poses: np.ndarray, lid_poses: np.ndarray,
                    g_cam: GroundPlane | None, g_lidar: GroundPlane | None, up_l: np.ndarray) -> HandEyeResult:
    """The motion alignment with the ground planes (or the mounting prior), reported."""
    with run.st.stage("hand-eye"):
        if g_cam and g_lidar:
            he = hand_eye(cam_poses, lid_poses, g_cam, g_lidar)
        else:
            he = hand_eye(cam_poses, lid_poses, level_rows_up=g_lidar.normal if g_lidar else up_l)
    run.warnings += he.warnings
    if he.diversity["max_rotation_deg"] < STRAIGHT_MAX_ROT_DEG and sfm.problems and he.translation_claimed.any():
        # Without turns SfM cannot check its own camera, and the camera's height above the
        # road it gives is then no better than that camera (simulated straight drive, cy
        # 30 px off: the height 80 cm off, the translation 82 cm off against 27 cm for none).
        he = replace(he, T_cam_lidar=make_pose(he.T_cam_lidar[:3, :3], np.zeros(3)),
                     translation_claimed=np.zeros(3, dtype=bool))
        run.warnings.append(f"{STRAIGHT_HEIGHT_ZEROED} the motion cannot check: the translation is set to zero "
                            "(drive with turns, or give an initial camera)")
    T = he.T_cam_lidar  # noqa: N806
    run.report["hand_eye"] = {
        "pairs": he.diagnostics["n_pairs"], "scale_m_per_unit": he.scale, "diversity": he.diversity,
        "rotation_std_deg": he.rotation_std_deg.tolist(), "translation_std_m": he.translation_std_m.tolist(),
        "translation_claimed": he.translation_claimed.tolist(), "diagnostics": he.diagnostics,
        "rotation_deg": float(np.rad2deg(np.linalg.norm(matrix_to_rotvec(T[:3, :3])))),
        "translation_m": T[:3, 3].tolist(),
    }
    return he


def write_outputs(result: InitResult, out_dir: str | os.PathLike, force: bool = False) -> tuple[Path, Path]:
    """Write DIR/initial.yaml and DIR/initialize.json atomically; refuse to overwrite without force."""
    out = Path(out_dir)
    yaml_p, json_p = out / "initial.yaml", out / "initialize.json"
    if not force:
        for p in (yaml_p, json_p):
            if p.exists():
                raise CamlidarError(f"{p}: exists already (use --force to overwrite)")
    # Staged, both files moved into place together: a full disk or a Ctrl-C between the two
    # writes once left a new initial.yaml beside the last run's initialize.json.
    with staged_output(out, force=True) as stage:
        result.calibration.save(stage / yaml_p.name)
        atomic_write_text(stage / json_p.name, json.dumps(_jsonable(result.report), indent=2))
    return yaml_p, json_p
