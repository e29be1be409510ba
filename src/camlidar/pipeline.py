"""The ``calibrate`` job: load a drive, initialize, refine, write the products, report.

:class:`CalibrationPipeline` holds one run's state; its :meth:`~CalibrationPipeline.run`
reads like the method's paragraph. Every choice comes from one
:class:`~camlidar.config.CalibrateConfig`, saved in ``log.json``. The outputs are staged and
moved into place together (:mod:`camlidar.outputs`): an interrupted run leaves no partial
result, and an earlier one is replaced only with ``force``.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import Progress

from camlidar import params
from camlidar.config import CalibrateConfig, InitConfig
from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.drive import Drive
from camlidar.errors import LENS_FOLDS, CamlidarError, Concern, InputError
from camlidar.frames import choose_frames
from camlidar.init.initialize import InitResult, initialize, sift_ahead, write_outputs
from camlidar.init.motion import MotionResult, compensate
from camlidar.init.odometry import scan_times
from camlidar.init.sfm import SiftPrefetch
from camlidar.metrics import calibration_errors
from camlidar.optimize.correspondence_file import load_correspondences
from camlidar.optimize.joint import JointResult, joint_optimize
from camlidar.outputs import check_output_dir, environment, staged_output
from camlidar.predictors import Predictor, get_predictor
from camlidar.products import PRODUCTS, write_products
from camlidar.refinement import (
    NoOverlapError,
    Refinement,
    RefineResult,
    calibration_params,
    init_uncertainty,
    progress_line,
    unrefined,
)
from camlidar.trust.assess import Assessment, assess_run, concerns_from, held_out_frames, translation_to_search
from camlidar.trust.edge_probe import ProbeFrame, translation_from_edges
from camlidar.trust.edge_probe import prepare as prepare_probe


@dataclass
class CalibrateOutcome:
    calibration: Calibration
    initial: Calibration
    out_dir: Path
    warnings: list[str]
    log: dict[str, Any]
    refine: RefineResult
    assessment: Assessment


@dataclass
class _Initial:
    calibration: Calibration
    report: dict
    warnings: list[str] = field(default_factory=list)
    drive: Drive | None = None  # the scans the initialization used (deskewed along its refined poses)


@dataclass
class _HeldOut:
    """Frames the refinement did not use, prepared for the edge probe: they confirm (or not) the
    translation found on the refinement frames' edges, and the assessment is made on them."""

    frames: list[int]
    probe_frames: list[ProbeFrame]


class CalibrationPipeline:
    """One calibration of one drive.

    ``init`` (optional): a user's calibration whose sections (camera, extrinsic) replace the
    initialization's. ``ground_truth`` (optional) is used only for the log's and the report's
    error tables (demo, evaluation): it never enters the estimation.
    """

    def __init__(self, dataset: str | Path, out: str | Path, config: CalibrateConfig | None = None, *,
                 init: Calibration | None = None, ground_truth: Calibration | None = None, force: bool = False,
                 progress: bool = True, command: str = "",
                 odometry: tuple[np.ndarray, np.ndarray] | None = None):
        self.dataset, self.out = dataset, Path(out)
        # (scan times, LiDAR poses) of another camera's run on the same scans (camlidar.rig):
        # the odometry is not run again when this drive's scans have those times.
        self.odometry = odometry
        self.drive: Drive | None = None  # set by load_drive
        self.config = config or CalibrateConfig()
        self.config.validate()
        self.user_init, self.ground_truth = init, ground_truth
        self.force, self.command = force, command
        self.console = Console(stderr=True, quiet=not progress)
        self.progress = progress
        self.times: dict[str, float] = {}
        self.warnings: list[str] = []
        self.image_size: tuple[int, int] = (0, 0)  # (width, height), set by load_drive
        self.edge_translation_report: dict | None = None
        self.early_sift: SiftPrefetch | None = None  # SfM's features, started after the odometry's first pass

    def run(self) -> CalibrateOutcome:
        t_start = time.perf_counter()
        check_output_dir(self.out, PRODUCTS, self.force)  # fail before any heavy work
        drive = self.load_drive()
        # A --frames beyond the drive is refused here, not after minutes of initialization.
        frames = choose_frames(self.config.frames, len(drive), self.config.n_frames)
        try:
            motion = self.compensate_motion(drive)
            initial = self.initialize(motion)
        finally:
            if self.early_sift is not None:  # used and closed by then, or never to be used
                self.early_sift.close()
        images, scans = self.load_frames(initial.drive or motion.drive, frames)
        predictor = self.matcher(images, scans)
        refined = self.refine(images, scans, initial, predictor)
        held = self.load_held_out(initial.drive or motion.drive, frames)
        refined = self.translation_from_edges(images, scans, initial, refined, held)
        final = self.finalize(refined, frames)
        trust = self.assess(final, refined, initial, frames, held)
        self.times["total"] = time.perf_counter() - t_start
        log = self.log(initial, refined, final, frames, predictor)
        log["assessment"] = trust.to_dict()
        log["edge_translation"] = self.edge_translation_report
        with staged_output(self.out, force=True, products=PRODUCTS) as stage_dir:
            with self.timed("report"):
                write_products(stage_dir, final, log, self.config.camera, report=self.config.report,
                               initial=initial.calibration, refined=refined, images=images, scans=scans,
                               frames=frames, dataset=str(drive.root), warnings=self.warnings,
                               ground_truth=self.ground_truth, assessment=trust)
        return CalibrateOutcome(final, initial.calibration, self.out, self.warnings, log, refined, trust)

    # ---------------------------------------------------------------------------------- stages
    def load_drive(self) -> Drive:
        drive = open_dataset(self.dataset, **self.config.source())
        if len(drive) < 3:
            raise CamlidarError(f"{drive.root}: only {len(drive)} frames; calibration needs at least 3")
        self.image_size = width, height = drive.check_image_sizes()  # PNG headers: ~1 ms for 50 frames
        cam = self.user_init.camera if self.user_init is not None else None
        if cam is not None and (cam.width, cam.height) != (width, height):
            raise CamlidarError(f"--init camera is {cam.width}x{cam.height} but the images of {drive.root} are "
                                f"{width}x{height}")
        self.drive = drive
        return drive

    def compensate_motion(self, drive: Drive) -> MotionResult:
        """The LiDAR odometry, and every scan brought to its image's time (camlidar.init.motion)."""
        enabled = self.config.init.motion_compensation
        if self._user_complete() and not enabled:
            return MotionResult(drive, None, {"motion_compensation": False, "reason": "turned off, --init complete"})
        times = scan_times(drive)
        shared = None
        if self.odometry is not None:
            if len(self.odometry[0]) == len(times) and np.allclose(self.odometry[0], times):
                shared = self.odometry[1]
            else:
                self.warnings.append("this camera's frames pair with other scans than the camera whose LiDAR "
                                     "odometry it would share: its own odometry was run")
        def first_pass(poses: np.ndarray) -> None:
            if not self._user_complete():
                cam = None if self.user_init is None else self.user_init.camera
                self.early_sift = sift_ahead(drive, poses, self.config.init, cam)

        with self.timed("motion_compensation"), Progress(console=self.console, transient=True) as bar:
            task = bar.add_task("LiDAR odometry", total=2 * len(drive))
            motion = compensate(drive, enabled=enabled, max_range=self.config.init.max_range,
                                on_frame=lambda _: bar.advance(task), odometry=shared, on_first_pass=first_pass)
        self.odometry = (times, motion.odometry)
        self.warnings.extend(motion.warnings)
        return motion

    def initialize(self, motion: MotionResult) -> _Initial:
        """The user's sections where given, SfM + motion alignment (camlidar.init) for the rest."""
        with self.timed("initialization"):
            initial = self._initial(motion)
        problems = initial.calibration.camera.plausibility()
        if problems:
            initial.warnings.append(Concern("the initial lens is implausible: " + "; ".join(problems)))
        self.warnings.extend(initial.warnings)
        return initial

    def load_frames(self, drive: Drive, frames: list[int]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        width, height = self.image_size
        images, scans = [], []
        with self.timed("load_frames"), Progress(console=self.console, transient=True) as bar:
            task = bar.add_task("loading frames", total=len(frames))
            for i in frames:
                img = drive[i].load_image()
                if (img.shape[1], img.shape[0]) != (width, height):
                    raise CamlidarError(f"{drive[i].image_path}: image size differs from the first frame's")
                images.append(img)
                scans.append(drive[i].load_points())
                bar.advance(task)
        return images, scans

    def matcher(self, images: list[np.ndarray], scans: list[np.ndarray]) -> Predictor:
        with self.timed("load_matcher"):
            return get_predictor(self.config.matcher, images, scans)

    def refine(self, images: list[np.ndarray], scans: list[np.ndarray], initial: _Initial,
               predictor: Predictor) -> RefineResult:
        n_total = self.config.refine.n_total
        cfg = replace(self.config.refine, n_intr=0) if self.camera_held else self.config.refine
        refinement = Refinement(images, scans, initial.calibration, predictor, cfg,
                                init_uncertainty=init_uncertainty(initial.report))
        try:
            with self.timed("refinement"), Progress(console=self.console, transient=True) as bar:
                task = bar.add_task("coupled refinement", total=n_total)
                result = refinement.run(lambda r: bar.update(task, advance=1,
                                                             description=progress_line(r, n_total)))
        except NoOverlapError as e:
            if self.user_init is not None and self.user_init.T_cam_lidar is not None:
                raise  # the user's extrinsic: a bad input, said in one line
            # The initialization's own extrinsic: a result, and a wrong one. The run goes on to
            # the assessment, which calls it failed, and writes what it has (KITTI 0000 with
            # XFeat's SfM: 0 correspondences; this used to end in an error blaming a guess that
            # was never given).
            result = unrefined(initial.calibration, f"the initialization put the scans outside the images (only "
                               f"{e.count} correspondences): the refinement was skipped and the result is the "
                               "initialization")
        if result.converged_early:
            self.console.print(f"converged after {len(result.iterations)} iterations")
        self.warnings.extend(result.warnings)
        return result

    def load_held_out(self, drive: Drive, frames: list[int]) -> _HeldOut:
        held = held_out_frames(len(drive), frames)
        images, scans = [], []
        with self.timed("load_held_out"), Progress(console=self.console, transient=True) as bar:
            task = bar.add_task("loading held-out frames", total=len(held))
            for i in held:
                images.append(drive[i].load_image())
                scans.append(drive[i].load_points())
                bar.advance(task)
            probe_frames = prepare_probe(images, scans, seed=self.config.refine.seed)
        return _HeldOut(held, probe_frames)

    def translation_from_edges(self, images: list[np.ndarray], scans: list[np.ndarray], initial: _Initial,
                               refined: RefineResult, held: _HeldOut) -> RefineResult:
        """The translation components the initialization could not claim, from the refinement
        frames' edges, kept where the held-out frames confirm it (see RefineConfig.edge_translation);
        the rest of the refined calibration kept."""
        components = translation_to_search(initial.report, self.warnings)
        if not self.config.refine.edge_translation or not components:
            return refined
        with self.timed("edge_translation"), self.console.status("translation from the edges"):
            moved, info = translation_from_edges(prepare_probe(images, scans, seed=self.config.refine.seed),
                                                 held.probe_frames, refined.calibration, components)
        self.edge_translation_report = info
        if info.get("reason"):
            self.warnings.append(f"the translation ({', '.join(components)}) was not found on the image edges: "
                                 + info["reason"])
        if info.get("searched"):
            change = np.linalg.norm(info["change_m"])
            self.warnings.append(f"the drive's motion did not fix the translation ({', '.join(components)}): it "
                                 f"was searched on the image edges of the refinement frames and moved "
                                 f"{100 * change:.1f} cm (edge agreement {info['score_before']:.4f} -> "
                                 f"{info['score_after']:.4f}; on {info['held_out']['n_frames']} held-out frames "
                                 f"paired t {info['held_out']['t']:.1f})")
        return replace(refined, calibration=moved)

    def finalize(self, refined: RefineResult, frames: list[int]) -> Calibration:
        problems = refined.calibration.camera.plausibility()
        if problems:
            # The report's lens check reads the same camera.plausibility(): one box, not two.
            self.warnings.append(Concern("the final lens is implausible: " + "; ".join(problems), LENS_FOLDS))
        final = Calibration(refined.calibration.camera, refined.calibration.T_cam_lidar)
        final.extras = {
            "uncertainty_1sigma": {"units": params.UNITS_NOTE, **{k: float(v) for k, v in refined.std.items()}},
            "camlidar": {"version": environment()["camlidar"], "frames": frames,
                         "iterations": len(refined.iterations)},
        }
        return final

    def assess(self, final: Calibration, refined: RefineResult, initial: _Initial, frames: list[int],
               held: _HeldOut) -> Assessment:
        """The verdict and the uncertainty from frames the refinement did not use (camlidar.trust)."""
        with self.timed("assessment"), self.console.status("checking on held-out frames"):
            # Nothing is marked held: a parameter the final solve held was estimated before it,
            # so it gets the uncertainty the evidence gives, not a sigma of 0.
            # The user's held camera is the exception: it was never estimated here (assess_run).
            trust = assess_run((), (), final, frames=held.frames, used=frames,
                               init_report=initial.report, warnings=self.warnings, formal=refined.std,
                               pp_prior_sigma_px=self.config.refine.pp_prior_sigma_px, seed=self.config.refine.seed,
                               probe_frames=held.probe_frames)
        final.extras.update(trust.calibration_extras())
        return trust

    def log(self, initial: _Initial, refined: RefineResult, final: Calibration, frames: list[int],
            predictor: Predictor) -> dict[str, Any]:
        """Everything log.json records: the settings tree, each stage's report and time, the result."""
        log: dict[str, Any] = {
            "dataset": str(self.dataset),
            "command": self.command,
            "frames": frames,
            "config": self.config.to_dict(),
            "initialization": initial.report,
            "initial": calibration_params(initial.calibration),
            "iterations": [r.to_dict() for r in refined.iterations],
            "final": calibration_params(final),
            "std": refined.std,
            "converged_early": refined.converged_early,
            "edge_alignment": {"initial": refined.edge_alignment[0], "final": refined.edge_alignment[1]},
            "warnings": self.warnings,
            "concerns": [str(w) for w in concerns_from(self.warnings)],  # which warnings are Concerns
            "seconds": self.times,
            "environment": environment(),
            "matcher": predictor.name,
            "stages": predictor.stage_names,
        }
        if self.ground_truth is not None:
            log["errors_vs_ground_truth"] = {
                "initial": calibration_errors(self.ground_truth, initial.calibration),
                "final": calibration_errors(self.ground_truth, final),
            }
        return log

    # --------------------------------------------------------------------------------- helpers
    @property
    def camera_held(self) -> bool:
        """A camera given without an extrinsic (``--init``, ``--camera-info-topic``) is taken as known:
        the initialization finds the extrinsic for it and the refinement keeps it (its extrinsic
        was found for another camera before, and the pair was inconsistent: KITTI 0009 re-imaged
        with its true lens given, 65 cm and 1.4 deg off after the edge search, against 4 cm and
        1.3 deg with no guess at all)."""
        user = self.user_init
        return user is not None and user.camera is not None and user.T_cam_lidar is None

    def _user_complete(self) -> bool:
        user = self.user_init
        return user is not None and user.camera is not None and user.T_cam_lidar is not None

    def _initial(self, motion: MotionResult) -> _Initial:
        user = self.user_init
        if self._user_complete():
            return _Initial(Calibration(user.camera, user.T_cam_lidar.copy()),
                            {"source": "--init (complete)", "lidar_odometry": motion.report})
        res = initialize(motion.drive, self.config.init, progress=self.progress,
                         camera=None if user is None else user.camera,
                         T_init=None if user is None else user.T_cam_lidar, motion=motion,
                         hold_camera=self.camera_held, early_sift=self.early_sift)
        cam = res.calibration.camera if user is None or user.camera is None else user.camera
        t = res.calibration.T_cam_lidar if user is None or user.T_cam_lidar is None else user.T_cam_lidar
        report = dict(res.report)
        report["source"] = ("initialize" if user is None else "initialize, the --init camera held" if self.camera_held
                            else "initialize + --init sections")
        return _Initial(Calibration(cam, np.asarray(t, dtype=np.float64).copy()), report, list(res.warnings), res.drive)

    @contextmanager
    def timed(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = time.perf_counter() - t0


def calibrate(dataset: str | Path, out: str | Path, config: CalibrateConfig | None = None, *,
              init: Calibration | None = None, ground_truth: Calibration | None = None, force: bool = False,
              progress: bool = True, command: str = "") -> CalibrateOutcome:
    """Calibrate a drive with no target: initialize, refine coupled, write every output."""
    return CalibrationPipeline(dataset, out, config, init=init, ground_truth=ground_truth, force=force,
                               progress=progress, command=command).run()


def initialize_job(dataset: str | Path, out: str | Path, config: InitConfig | None = None, *,
                   camera_guess: str | Path | None = None, force: bool = False, progress: bool = True,
                   image_topic: str | None = None, lidar_topic: str | None = None, hold_camera: bool = False
                   ) -> tuple[InitResult, tuple[Path, Path]]:
    """``camlidar initialize``: the initialization alone, written to initial.yaml and initialize.json
    (``hold_camera``: ``camera_guess``'s camera is known, see :func:`camlidar.init.initialize.initialize`)."""
    out = Path(out)
    check_output_dir(out, ("initial.yaml", "initialize.json"), force)  # fail before any heavy work
    drive = open_dataset(dataset, image_topic=image_topic, lidar_topic=lidar_topic)
    camera = Calibration.load(camera_guess).camera if camera_guess is not None else None
    if hold_camera and camera is None:
        raise InputError(camera_guess or "--hold-camera", "a camera to hold is needed: give --camera FILE with a "
                         "camera section")
    result = initialize(drive, config, progress=progress, camera=camera, hold_camera=hold_camera)
    return result, write_outputs(result, out, force=True)


def joint_solve_job(correspondences: str | Path, init: str | Path, out: str | Path, *, free: str = "all",
                    loss_scale_px: float = 2.0, pp_prior_sigma_px: float | str | None = "auto",
                    max_iterations: int = 100, force: bool = False) -> JointResult:
    """``camlidar joint-solve``: one robust joint solve on a correspondence file, saved with its statistics."""
    out = Path(out)
    if out.exists() and not force:
        raise InputError(out, "exists already (use --force to overwrite)")
    points, pixels, weights = load_correspondences(correspondences)
    calib = Calibration.load(init).require_complete(str(init))
    free_arg = free if "," not in free else [f.strip() for f in free.split(",") if f.strip()]
    res = joint_optimize(points, pixels, calib, weights=weights, free=free_arg, loss_scale_px=loss_scale_px,
                         pp_prior_sigma_px=pp_prior_sigma_px, max_iterations=max_iterations)
    result = res.calibration
    sigma = res.summary.sigma_px
    result.extras["joint_solve"] = {
        "std": {k: v for k, v in res.std_human().items() if k in res.free},
        "sigma_px": float(sigma) if math.isfinite(sigma) else None,
        "inliers": int(res.inliers.sum()),
        "used": int(res.used.sum()),
        "correspondences": int(len(res.used)),
        "iterations": res.summary.iterations,
        "termination": res.summary.termination,
        "warnings": list(res.observability["warnings"]),
    }
    result.save(out)
    return res
