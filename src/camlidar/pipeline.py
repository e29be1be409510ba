"""Coupled iterative refinement (paper §II-E) and the whole ``calibrate`` job.

At each iteration every chosen frame's scan is projected with the current K, D, T; a
cascade stage predicts where each projected point really lies; one joint robust solve
over all frames' correspondences updates the parameters. Intrinsics are free for the
first ``n_intr`` iterations, then fixed, until ``n_total``.
"""

from __future__ import annotations

import json
import math
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from camlidar.data.calibration import Calibration, atomic_write_text
from camlidar.data.drive import Drive
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import PARAM_NAMES
from camlidar.geometry.transforms import matrix_to_rotvec, rotation_angle
from camlidar.outputs import jsonable as _jsonable

PRODUCTS = (
    "calibration.yaml",
    "calibration_opencv.yaml",
    "camera_info.yaml",
    "kitti",
    "log.json",
    "report.html",
)

MATCHERS = ("network", "edges")

# predictor(images, scans, calibration, stage) -> per frame (points_lidar, pixels, confidence)
Predictor = Callable[[Sequence[np.ndarray], Sequence[np.ndarray], Calibration, int], list[tuple]]


@dataclass
class RefineConfig:
    n_total: int = 11
    n_intr: int = 5
    pp_prior_sigma_px: float | None = 20.0
    loss_scale_px: float = 2.0
    max_points_per_frame: int = 3000
    seed: int = 0
    # Early stop once the extrinsic stops moving (after the intrinsics are fixed).
    converge_rot_deg: float = 0.005
    converge_trans_m: float = 0.001
    # Refuse updates that lower the edge alignment by more than this fraction (see refine). Not
    # 0.5 % as before session 7: from initializations within 0.2-0.4 deg the untrained cascade's
    # steps that lowered it by 0.25-0.3 % made the extrinsic worse (simulated kitti12 0.155 ->
    # 0.200 deg, a 40-frame turns drive 1.80 -> 2.61 cm; benchmarks/results_calibrate.md).
    guard: bool = True
    guard_tolerance: float = 0.0
    # ... and the per-frame gains must stand out of their noise: paired t over the frames at
    # least this (alignment.paired_gain_t; None: the pooled score alone, as before session 9).
    guard_min_t: float | None = 2.0


@dataclass
class CalibrateConfig:
    n_frames: int = 12
    # As initialize: on the simulated drives 20 is better on average than 15; on the real KITTI
    # drive its SfM model agrees with the LiDAR's motion over no run of frames, which
    # initialize detects and answers with SfM on 15 (benchmarks/results_calibrate.md, session 7).
    n_init: int = 20
    device: str = "cpu"
    # "network": the learned cascade; "edges": LiDAR contours matched to image edges
    # (camlidar.matching.edges), no weights needed.
    matcher: str = "network"
    refine: RefineConfig = field(default_factory=RefineConfig)


@dataclass
class RefineResult:
    calibration: Calibration
    std: dict[str, float]
    covariance: np.ndarray
    iterations: list[dict[str, Any]]
    residuals_px: np.ndarray
    inliers: np.ndarray
    warnings: list[str]
    converged_early: bool
    joint: Any = None  # the JointResult of the last accepted iteration
    edge_alignment: tuple[float, float] = (float("nan"), float("nan"))  # before, after


def calibration_params(calib: Calibration) -> dict[str, float]:
    """Flat parameter dict (intrinsics, rotation vector in rad, translation in m)."""
    out = dict(zip(PARAM_NAMES, (float(v) for v in calib.camera.params)))
    rv = matrix_to_rotvec(calib.T_cam_lidar[:3, :3])
    out.update({"rx": float(rv[0]), "ry": float(rv[1]), "rz": float(rv[2])})
    t = calib.T_cam_lidar[:3, 3]
    out.update({"tx": float(t[0]), "ty": float(t[1]), "tz": float(t[2])})
    return out


def select_frames(n_available: int, n: int) -> list[int]:
    """Frames spread evenly over the whole drive: diversity of scene and of pose."""
    if n_available <= n:
        return list(range(n_available))
    return [int(round(v)) for v in np.linspace(0, n_available - 1, n)]


def choose_stage(n_stages: int, last_change: tuple[float, float] | None,
                 stage_ranges: Sequence[tuple[float, float]]) -> int:
    """The finest stage whose training range still covers the current uncertainty.

    The uncertainty is measured by the last iteration's change of the extrinsic (degrees,
    metres): a step that large means the estimate may still be off by about as much. The
    stage never goes back to a coarser one, so refinement moves steadily down the cascade.
    """
    if last_change is None or n_stages == 1:
        return 0
    rot_deg, trans_m = last_change
    for s in range(n_stages - 1, -1, -1):
        r_max, t_max = stage_ranges[s]
        if 3.0 * rot_deg <= r_max and 3.0 * trans_m <= t_max:
            return s
    return 0


def refine(
    images: Sequence[np.ndarray],
    scans: Sequence[np.ndarray],
    init: Calibration,
    predictor: Predictor,
    stage_ranges: Sequence[tuple[float, float]],
    config: RefineConfig | None = None,
    progress: Callable[[str], None] | None = None,
    init_uncertainty: tuple[float, float] | None = None,
    stage_free: Sequence[Sequence[str] | None] | None = None,
    stage_intrinsics: Sequence[float] | None = None,
) -> RefineResult:
    """The coupled loop: predict correspondences, solve jointly, repeat.

    ``stage_free`` (one entry per stage, None = no limit): the parameters a stage's
    correspondences can determine (names as :func:`joint_optimize` takes them), e.g. only
    ("rotation",) for the edge matcher's coarse level, whose large patches carry no parallax;
    the iteration then frees only those.

    ``init_uncertainty`` (degrees, metres): how far the initialization may be off; it picks
    the first cascade stage as a step of that size would (None: the coarsest stage).

    ``stage_intrinsics`` (one fraction per stage, None = no limit): the +-fraction of each
    intrinsic a stage was trained on; a lens step larger than 1.5x that is not trusted.

    With ``config.guard`` an update is accepted only if it does not lower the edge
    alignment of the scans with the images (:mod:`camlidar.alignment`) and its per-frame
    gains stand out of their noise (``guard_min_t``), a check that is
    independent of the network: a stage whose correspondences make the overlay worse is
    skipped for the next finer one, so refinement never leaves a result worse than its
    start by that measure.
    """
    from camlidar.alignment import edge_scores, paired_gain_t, pooled_score, prepare_frames
    from camlidar.optimize.joint import joint_optimize

    cfg = config or RefineConfig()
    calib = Calibration(init.camera, init.T_cam_lidar.copy())
    rng = np.random.default_rng(cfg.seed)
    iterations: list[dict[str, Any]] = []
    warnings: list[str] = []
    last_change: tuple[float, float] | None = init_uncertainty
    stage = 0
    pp_center = init.camera.params[2:4].copy()  # the paper anchors the prior at the initialization
    result = accepted = None
    converged_early = False
    align_frames = prepare_frames(images, scans) if cfg.guard else []
    scores = edge_scores(align_frames, calib) if cfg.guard else None
    score = pooled_score(scores) if cfg.guard else float("nan")
    score_initial = best_score = score
    rejected_in_row = 0
    n_stages = len(stage_ranges)
    for it in range(cfg.n_total):
        t0 = time.perf_counter()
        stage = max(stage, choose_stage(n_stages, last_change, stage_ranges))
        per_frame = predictor(images, scans, calib, stage)
        pts, pix, conf = [], [], []
        for p, u, c in per_frame:
            if len(p) > cfg.max_points_per_frame:
                keep = rng.choice(len(p), cfg.max_points_per_frame, replace=False)
                p, u, c = p[keep], u[keep], c[keep]
            pts.append(p)
            pix.append(u)
            conf.append(c)
        points = np.concatenate(pts) if pts else np.zeros((0, 3))
        pixels = np.concatenate(pix) if pix else np.zeros((0, 2))
        weights = np.concatenate(conf) if conf else np.zeros(0)
        t_pred = time.perf_counter() - t0
        if len(points) < 30:
            raise CamlidarError(
                f"only {len(points)} correspondences at iteration {it + 1}: the scans do not project into "
                "the images under the current calibration (check the initial guess or the --camera choice)"
            )
        free: str | list[str] = "all" if it < cfg.n_intr else "extrinsics"
        if stage_free is not None and stage_free[stage] is not None:
            free = list(stage_free[stage])
        solve = dict(weights=weights, loss_scale_px=cfg.loss_scale_px, pp_prior_sigma_px=cfg.pp_prior_sigma_px,
                     pp_prior_center=pp_center)
        result = joint_optimize(points, pixels, calib, free=free, **solve)
        new = result.calibration
        lens_problem = None
        if free == "all" and not new.camera.is_plausible():
            # Correspondences that pull the lens into folding inside the image are not to be
            # trusted for the intrinsics: keep the lens, move only the extrinsic this time.
            lens_problem = f"an implausible lens ({'; '.join(new.camera.plausibility())})"
        elif free == "all" and stage_intrinsics is not None and cfg.guard:
            # As for the extrinsic below: a stage trained on lenses +-frac off cannot have found
            # a larger correction (seen on the real KITTI drive: fy 900 -> 409 px in one step of
            # the 10 % stage, the edge score up, the re-projection error 17 -> 134 px).
            lens_step = float(np.max(np.abs(new.camera.params[:4] / calib.camera.params[:4] - 1.0)))
            if lens_step > 1.5 * stage_intrinsics[stage]:
                lens_problem = (f"a lens step of {100 * lens_step:.0f} % (fx, fy, cx or cy), beyond 1.5x the stage's "
                                f"+-{100 * stage_intrinsics[stage]:.0f} % training range")
        if lens_problem is not None:
            warnings.append(f"iteration {it + 1}: the joint solve gave {lens_problem}; intrinsics kept for that "
                            "iteration")
            free = "extrinsics"
            result = joint_optimize(points, pixels, calib, free=free, **solve)
            new = result.calibration
        d_rot = math.degrees(rotation_angle(calib.T_cam_lidar[:3, :3].T @ new.T_cam_lidar[:3, :3]))
        d_trans = float(np.linalg.norm(new.T_cam_lidar[:3, 3] - calib.T_cam_lidar[:3, 3]))
        new_scores = edge_scores(align_frames, new) if cfg.guard else None
        new_score = pooled_score(new_scores) if cfg.guard else float("nan")
        gain_t = paired_gain_t(scores, new_scores) if cfg.guard else float("nan")
        # Against the best score so far, not the last one: small allowed losses must not add
        # up over the iterations (seen with the edge matcher: -1.5 % over 11 accepted steps).
        score_kept = new_score >= best_score * (1.0 - cfg.guard_tolerance)
        significant = cfg.guard_min_t is None or not np.isfinite(gain_t) or gain_t >= cfg.guard_min_t
        # A stage trained on errors up to (r_max, t_max) cannot have found a larger correction:
        # a step beyond 1.5x its range comes from bad matches, whatever the edges say (seen in
        # the demo: a 1.8 deg step by the 0.5 deg stage, edge score up 0.7 %, rotation error x4).
        r_max, t_max = stage_ranges[stage]
        in_range = d_rot <= 1.5 * r_max and d_trans <= 1.5 * t_max
        if not cfg.guard:
            verdict = "accepted"
        elif not in_range:
            verdict = "refused: step beyond the stage's range"
        elif not score_kept:
            verdict = "refused: edge alignment fell"
        elif not significant:
            verdict = f"refused: edge gain within its noise (t = {gain_t:.1f})"
        else:
            verdict = "accepted"
        accept = verdict == "accepted"
        if accept:
            calib = Calibration(new.camera, new.T_cam_lidar)
            score, scores = new_score, new_scores
            best_score = max(best_score, new_score)
            accepted = result
            last_change = (d_rot, d_trans)
            rejected_in_row = 0
        else:
            rejected_in_row += 1
            if stage < n_stages - 1:
                stage += 1  # this stage's matches do not help here: try the finer one
        summary = result.summary if isinstance(result.summary, dict) else asdict(result.summary)
        free_name = free if isinstance(free, str) else "+".join(free)
        iterations.append({
            "iteration": it + 1,
            "stage": stage + 1,
            "free": free_name,
            "accepted": bool(accept),
            "verdict": verdict,
            "edge_alignment": new_score,
            "edge_gain_t": gain_t,
            "params": calibration_params(calib),
            "T_cam_lidar": calib.T_cam_lidar.tolist(),
            "correspondences": int(len(points)),
            "inliers": int(np.count_nonzero(result.inliers)),
            "cost_initial": float(summary.get("initial_cost", float("nan"))),
            "cost_final": float(summary.get("final_cost", float("nan"))),
            "change_rot_deg": d_rot,
            "change_trans_m": d_trans,
            "step_within_stage_range": bool(in_range),
            "seconds_predict": t_pred,
            "seconds": time.perf_counter() - t0,
        })
        if progress:
            progress(f"iteration {it + 1}/{cfg.n_total} stage {stage + 1} ({free_name}): "
                     f"{len(points)} matches, step {d_rot:.3f} deg / {100 * d_trans:.2f} cm"
                     + ("" if accept else f" — {verdict}"))
        if accept and (it >= cfg.n_intr and stage == n_stages - 1
                       and d_rot < cfg.converge_rot_deg and d_trans < cfg.converge_trans_m):
            converged_early = it + 1 < cfg.n_total
            break
        if rejected_in_row >= 2 and stage == n_stages - 1:
            converged_early = it + 1 < cfg.n_total
            break
    assert result is not None
    if accepted is None:
        warnings.append("no refinement step improved the edge alignment of the scans with the images: the result "
                        "is the initialization (the correspondence network may not suit these images)")
    final_joint = accepted if accepted is not None else result
    obs = getattr(final_joint, "observability", None) or {}
    warnings.extend(obs.get("warnings", []) if isinstance(obs, dict) else [])
    return RefineResult(
        calibration=calib,
        std=dict(final_joint.std),
        covariance=np.asarray(final_joint.covariance),
        iterations=iterations,
        residuals_px=np.linalg.norm(final_joint.residuals, axis=1),
        inliers=np.asarray(final_joint.inliers),
        warnings=warnings,
        converged_early=converged_early,
        joint=final_joint,
        edge_alignment=(score_initial, score),
    )




def write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(_jsonable(data), indent=2))


def environment() -> dict[str, str]:
    import camlidar

    return {"camlidar": camlidar.__version__, "python": platform.python_version(), "machine": platform.machine()}


def _check_drive(drive: Drive, n_min: int = 3) -> None:
    if len(drive) < n_min:
        raise CamlidarError(f"{drive.root}: only {len(drive)} frames; calibration needs at least {n_min}")


# ---------------------------------------------------------------------------- the calibrate job
@dataclass
class CalibrateOutcome:
    calibration: Calibration
    initial: Calibration
    out_dir: Path
    warnings: list[str]
    log: dict[str, Any]
    refine: RefineResult


# The network's all-pairs correlation grows with the square of the image area (a 1920x1200
# frame needs ~5 GB per frame): larger images are downscaled for matching, and the matched
# pixels scaled back. The KITTI size (1242x375) runs at full resolution.
MAX_NETWORK_PIXELS = 520_000


def network_scale(width: int, height: int, max_pixels: int = MAX_NETWORK_PIXELS) -> float:
    return min(1.0, math.sqrt(max_pixels / float(width * height)))


def make_predictor(stages, device: str = "cpu", batch: int = 4, max_pixels: int = MAX_NETWORK_PIXELS) -> Predictor:
    """A predictor over the loaded cascade, batching frames through the network."""
    import cv2

    from camlidar.matching.infer import predict_correspondences_batch

    def predict(images, scans, calib, stage):
        s = network_scale(calib.camera.width, calib.camera.height, max_pixels)
        net_calib = calib if s == 1.0 else Calibration(calib.camera.scaled(s), calib.T_cam_lidar)
        size = (net_calib.camera.width, net_calib.camera.height)
        out = []
        for i in range(0, len(images), batch):
            ims = list(images[i:i + batch])
            if s != 1.0:
                ims = [cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in ims]
            scs = list(scans[i:i + batch])
            for pts, pix, conf in predict_correspondences_batch(stages[stage], ims, scs, [net_calib] * len(ims),
                                                                device=device):
                if s != 1.0:
                    pix = (pix + 0.5) / s - 0.5  # back to full-resolution pixel centres
                out.append((pts, pix, conf))
        return out

    return predict


def stage_intrinsic_fractions(stages) -> list[float]:
    """The +-fraction of every intrinsic each stage was trained on, coarse to fine."""
    return [float(s.perturbation.get("intrinsics_frac", 0.10)) for s in stages]


def stage_ranges(stages) -> list[tuple[float, float]]:
    """(rotation deg, translation m) training range of each stage, coarse to fine."""
    out = []
    for s in stages:
        p = s.perturbation
        out.append((float(p.get("rotation_deg", 10.0)), float(p.get("translation_m", 0.5))))
    return out


def _complete_init(
    drive: Drive, init: Calibration | None, n_init: int, progress: bool
) -> tuple[Calibration, dict, list[str]]:
    """The initial calibration: the user's sections where given, SfM + motion alignment for the rest."""
    from camlidar.init.initialize import initialize

    if init is not None and init.camera is not None and init.T_cam_lidar is not None:
        return Calibration(init.camera, init.T_cam_lidar.copy()), {"source": "--init (complete)"}, []
    res = initialize(
        drive,
        n_init=n_init,
        progress=progress,
        camera=None if init is None else init.camera,
        T_init=None if init is None else init.T_cam_lidar,
    )
    cam = res.calibration.camera if init is None or init.camera is None else init.camera
    t = res.calibration.T_cam_lidar if init is None or init.T_cam_lidar is None else init.T_cam_lidar
    report = dict(res.report)
    report["source"] = "initialize" if init is None else "initialize + --init sections"
    return Calibration(cam, np.asarray(t, dtype=np.float64).copy()), report, list(res.warnings)


def init_uncertainty(report: dict) -> tuple[float, float] | None:
    """How far (degrees, metres) an initialization is expected to be off, from its report.

    When the SfM tracks were adjusted on the LiDAR surfaces the simulated benchmarks put it
    within about 0.5 deg and 10 cm (``benchmarks/results_init.md``): (0.5 deg, 5 cm) makes
    :func:`choose_stage` pick the finest stage covering three times that (1.5 deg, 15 cm),
    stage 2 of the shipped cascade. Otherwise nothing is known: the coarsest stage.
    """
    if report.get("structure", {}).get("used"):
        return (0.5, 0.05)
    return None


def _weight_paths(weights: str | Path | None) -> list[Path] | None:
    if weights is None:
        return None
    paths = sorted(Path(weights).glob("stage*.pt"))
    if not paths:
        raise CamlidarError(f"{weights}: no cascade checkpoints (stage*.pt) found")
    return paths


def calibrate(
    dataset: str | Path,
    out: str | Path,
    *,
    init: Calibration | None = None,
    camera: str = "image_02",
    frames: Sequence[int] | None = None,
    seed: int = 0,
    device: str = "cpu",
    pp_prior: bool = True,
    force: bool = False,
    config: CalibrateConfig | None = None,
    ground_truth: Calibration | None = None,
    progress: bool = True,
    write_html: bool = True,
    command: str = "",
    weights: str | Path | None = None,
) -> CalibrateOutcome:
    """Calibrate a drive with no target: initialize, refine coupled, write every output.

    ``ground_truth`` is used only for the report's error table (demo, evaluation): it never
    enters the estimation. ``weights`` is a folder of cascade checkpoints (stage*.pt) to use
    instead of the shipped ones.
    """
    from rich.console import Console

    from camlidar.data.drive import open_dataset
    from camlidar.data.formats import to_kitti_text, to_opencv_yaml, to_ros_camera_info
    from camlidar.matching.infer import load_cascade
    from camlidar.outputs import check_output_dir, staged_output

    cfg = config or CalibrateConfig()
    rcfg = RefineConfig(**{**asdict(cfg.refine), "seed": seed})
    if not pp_prior:
        rcfg.pp_prior_sigma_px = None
    out = Path(out)
    if cfg.matcher not in MATCHERS:
        raise CamlidarError(f"--matcher must be one of {', '.join(MATCHERS)}, got '{cfg.matcher}'")
    check_output_dir(out, PRODUCTS, force)  # fail before any heavy work
    console = Console(stderr=True, quiet=not progress)
    t_start = time.perf_counter()
    times: dict[str, float] = {}

    drive = open_dataset(dataset, camera=camera)
    _check_drive(drive)
    width, height = drive.image_size()
    if init is not None and init.camera is not None and (init.camera.width, init.camera.height) != (width, height):
        raise CamlidarError(
            f"--init camera is {init.camera.width}x{init.camera.height} but the images of {drive.root} are "
            f"{width}x{height}"
        )

    t0 = time.perf_counter()
    initial, init_report, warnings = _complete_init(drive, init, cfg.n_init, progress)
    times["initialization"] = time.perf_counter() - t0
    lens_problems = initial.camera.plausibility()
    if lens_problems:
        warnings.append("the initial lens is implausible: " + "; ".join(lens_problems))

    stages = []
    if cfg.matcher == "network":
        t0 = time.perf_counter()
        stages = load_cascade(_weight_paths(weights), device=device)
        ranges = stage_ranges(stages)
        times["load_network"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    idx = list(frames) if frames is not None else select_frames(len(drive), cfg.n_frames)
    for i in idx:
        if not 0 <= i < len(drive):
            raise CamlidarError(f"--frames: frame {i} is outside the drive (0..{len(drive) - 1})")
    images, scans = [], []
    from rich.progress import Progress

    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("loading frames", total=len(idx))
        for i in idx:
            img = drive[i].load_image()
            if (img.shape[1], img.shape[0]) != (width, height):
                raise CamlidarError(f"{drive[i].image_path}: image size differs from the first frame's")
            images.append(img)
            scans.append(drive[i].load_scan()[:, :3].astype(np.float64))
            bar.advance(task)
    times["load_frames"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    stage_free = stage_intr = None
    if cfg.matcher == "network":
        predictor = make_predictor(stages, device=device)
        stage_intr = stage_intrinsic_fractions(stages)
    else:
        from camlidar.matching.edges import level_free, level_ranges, make_edge_predictor

        predictor = make_edge_predictor(images, scans)
        ranges, stage_free = level_ranges(), level_free()
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("coupled refinement", total=rcfg.n_total)

        def step(msg: str) -> None:
            bar.advance(task)
            bar.update(task, description=msg)

        ref = refine(images, scans, initial, predictor, ranges, rcfg, progress=step,
                     init_uncertainty=init_uncertainty(init_report), stage_free=stage_free,
                     stage_intrinsics=stage_intr)
    times["refinement"] = time.perf_counter() - t0
    if ref.converged_early:
        console.print(f"converged after {len(ref.iterations)} iterations")
    warnings += ref.warnings
    final_problems = ref.calibration.camera.plausibility()
    if final_problems:
        warnings.append("the final lens is implausible: " + "; ".join(final_problems))

    final = Calibration(ref.calibration.camera, ref.calibration.T_cam_lidar)
    final.extras = {
        "uncertainty_1sigma": {
            "units": "fx..cy px; k1..k3 unitless; rx, ry, rz rad (left perturbation); tx, ty, tz m",
            **{k: float(v) for k, v in ref.std.items()},
        },
        "camlidar": {"version": environment()["camlidar"], "frames": idx, "iterations": len(ref.iterations)},
    }
    times["total"] = time.perf_counter() - t_start
    log = {
        "dataset": str(dataset),
        "command": command,
        "seed": seed,
        "frames": idx,
        "pp_prior_sigma_px": rcfg.pp_prior_sigma_px,
        "config": asdict(cfg),
        "initialization": init_report,
        "initial": calibration_params(initial),
        "iterations": ref.iterations,
        "final": calibration_params(final),
        "std": ref.std,
        "converged_early": ref.converged_early,
        "edge_alignment": {"initial": ref.edge_alignment[0], "final": ref.edge_alignment[1]},
        "warnings": warnings,
        "seconds": times,
        "environment": environment(),
        "matcher": cfg.matcher,
        "stages": [str(s.path.name) for s in stages],
    }
    if ground_truth is not None:
        from camlidar.metrics import calibration_errors

        log["errors_vs_ground_truth"] = {
            "initial": calibration_errors(ground_truth, initial),
            "final": calibration_errors(ground_truth, final),
        }

    with staged_output(out, force=True, products=PRODUCTS) as stage_dir:
        final.save(stage_dir / "calibration.yaml")
        atomic_write_text(stage_dir / "calibration_opencv.yaml", to_opencv_yaml(final))
        atomic_write_text(stage_dir / "camera_info.yaml", to_ros_camera_info(final))
        cam_txt, velo_txt = to_kitti_text(final, camera=camera if camera.startswith("image_0") else "image_02")
        atomic_write_text(stage_dir / "kitti" / "calib_cam_to_cam.txt", cam_txt)
        atomic_write_text(stage_dir / "kitti" / "calib_velo_to_cam.txt", velo_txt)
        write_json(stage_dir / "log.json", log)
        if write_html:
            t0 = time.perf_counter()
            _write_report(stage_dir / "report.html", drive, initial, final, ref, images, scans, idx, warnings,
                          log, ground_truth)
            times["report"] = time.perf_counter() - t0
    return CalibrateOutcome(final, initial, out, warnings, log, ref)


def _write_report(path, drive, initial, final, ref, images, scans, idx, warnings, log, ground_truth) -> None:
    from camlidar.report import ReportData, ReportFrame, write_report
    from camlidar.report.model import fields_from_joint_result

    fields = fields_from_joint_result(ref.joint)
    fields["warnings"] = list(warnings) + [w for w in fields["warnings"] if str(w.text) not in warnings]
    picks = select_frames(len(images), min(4, len(images)))
    frames = [ReportFrame(f"frame {idx[i]}", images[i], scans[i]) for i in picks]
    data = ReportData(
        dataset=str(drive.root),
        initial=initial,
        final=final,
        iterations=ref.iterations,
        frames=frames,
        metadata={
            "frames_used": idx,
            "stage_seconds": {k: round(v, 2) for k, v in log["seconds"].items()},
            "seed": log["seed"],
            "command": log["command"],
            "edge alignment (initial → final)": f"{ref.edge_alignment[0]:.4f} → {ref.edge_alignment[1]:.4f}",
        },
        ground_truth=ground_truth,
        **fields,
    )
    write_report(path, data)


def parse_frames(spec: str | None) -> list[int] | None:
    """'a:b[:step]' (b exclusive) or 'i,j,k' -> frame indices; None -> chosen automatically."""
    if spec is None or not spec.strip():
        return None
    try:
        if ":" in spec:
            parts = [int(p) for p in spec.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            out = list(range(*parts))
        else:
            out = [int(p) for p in spec.split(",") if p.strip()]
    except ValueError:
        raise CamlidarError(f"--frames '{spec}': expected 'a:b[:step]' or 'i,j,k' (frame numbers)") from None
    if len(out) < 1:
        raise CamlidarError(f"--frames '{spec}' selects no frame")
    return out


def summary_table(calib: Calibration, std: dict[str, float], errors: dict[str, dict[str, float]] | None = None) -> str:
    """Plain-text table of the result (and of the errors, when ground truth is known)."""
    cam = calib.camera
    lines = [f"camera {cam.width}x{cam.height}"]
    for name, value in zip(PARAM_NAMES, cam.params):
        s = std.get(name, 0.0)
        fmt = "{:10.3f}" if name in ("fx", "fy", "cx", "cy") else "{:10.5f}"
        sigma = f"± {fmt.format(s).strip()}" if s > 0 else "(held fixed in the final solve)"
        lines.append(f"  {name:>3} = {fmt.format(value)}  {sigma}")
    rv = np.degrees(matrix_to_rotvec(calib.T_cam_lidar[:3, :3]))
    t = calib.T_cam_lidar[:3, 3]
    lines.append(f"lidar_to_camera rotation vector [deg] = [{rv[0]:.3f}, {rv[1]:.3f}, {rv[2]:.3f}]  "
                 f"(1σ {', '.join(f'{math.degrees(std.get(k, 0.0)):.3f}' for k in ('rx', 'ry', 'rz'))})")
    lines.append(f"lidar_to_camera translation [m] = [{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}]  "
                 f"(1σ {', '.join(f'{std.get(k, 0.0):.4f}' for k in ('tx', 'ty', 'tz'))})")
    if errors:
        lines.append("")
        lines.append(f"{'error vs ground truth':<24}{'translation [cm]':>18}{'rotation [deg]':>16}{'reproj. [px]':>14}")
        for key, e in errors.items():
            lines.append(f"{key:<24}{e['translation_cm']:>18.2f}{e['rotation_deg']:>16.3f}{e['reprojection_px']:>14.2f}")
    return "\n".join(lines)


def _free_demo_dir(base: Path) -> Path:
    """The first of base, base-2, base-3 … without a finished demo in it."""
    k = 1
    while True:
        cand = base if k == 1 else base.with_name(f"{base.name}-{k}")
        if not (cand / "calibration" / "calibration.yaml").exists():
            return cand
        k += 1


def run_demo(
    out: str | Path | None = None, frames: int = 24, seed: int = 0, force: bool = False, progress: bool = True
) -> tuple[CalibrateOutcome, dict[str, dict[str, float]]]:
    """Simulate the embedded default drive, calibrate it without any guess, measure the errors."""
    from camlidar.metrics import calibration_errors
    from camlidar.sim.drive import simulate_drive

    if out is None:
        root = _free_demo_dir(Path("camlidar-demo"))
    else:
        root = Path(out)
        if (root / "calibration" / "calibration.yaml").exists() and not force:
            raise CamlidarError(f"{root}: already holds a demo result; use --force to overwrite it")
    drive_dir = root / "drive"
    if not (drive_dir / "ground_truth.yaml").exists() or force:
        simulate_drive(drive_dir, frames=frames, seed=seed, camera="kitti", lidar="hdl64", trajectory="turns",
                       progress=progress, force=True)
    gt = Calibration.load(drive_dir / "ground_truth.yaml")
    # 8 refinement frames keep the demo within ~5 minutes on 2 CPU cores.
    res = calibrate(drive_dir, root / "calibration", seed=seed, force=True, ground_truth=gt, progress=progress,
                    config=CalibrateConfig(n_frames=8),
                    command=f"camlidar demo --out {root} --frames {frames} --seed {seed}")
    errors = {
        "initialization": calibration_errors(gt, res.initial),
        "final": calibration_errors(gt, res.calibration),
    }
    return res, errors
