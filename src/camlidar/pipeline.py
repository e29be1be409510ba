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

PRODUCTS = (
    "calibration.yaml",
    "calibration_opencv.yaml",
    "camera_info.yaml",
    "kitti",
    "log.json",
    "report.html",
)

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


@dataclass
class CalibrateConfig:
    n_frames: int = 12
    n_init: int = 15
    device: str = "cpu"
    refine: RefineConfig = field(default_factory=RefineConfig)


@dataclass
class RefineResult:
    calibration: Calibration
    std: dict[str, float]
    iterations: list[dict[str, Any]]
    residuals_px: np.ndarray
    inliers: np.ndarray
    warnings: list[str]
    converged_early: bool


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


def choose_stage(n_stages: int, iteration: int, last_change: tuple[float, float] | None,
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
) -> RefineResult:
    """The coupled loop: predict correspondences, solve jointly, repeat."""
    from camlidar.optimize.joint import joint_optimize

    cfg = config or RefineConfig()
    calib = Calibration(init.camera, init.T_cam_lidar.copy())
    rng = np.random.default_rng(cfg.seed)
    iterations: list[dict[str, Any]] = []
    warnings: list[str] = []
    last_change: tuple[float, float] | None = None
    stage = 0
    result = None
    converged_early = False
    for it in range(cfg.n_total):
        t0 = time.perf_counter()
        stage = max(stage, choose_stage(len(stage_ranges), it, last_change, stage_ranges))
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
        free = "all" if it < cfg.n_intr else "extrinsics"
        result = joint_optimize(
            points, pixels, calib, weights=weights, free=free,
            loss_scale_px=cfg.loss_scale_px, pp_prior_sigma_px=cfg.pp_prior_sigma_px,
        )
        new = result.calibration
        d_rot = math.degrees(rotation_angle(calib.T_cam_lidar[:3, :3].T @ new.T_cam_lidar[:3, :3]))
        d_trans = float(np.linalg.norm(new.T_cam_lidar[:3, 3] - calib.T_cam_lidar[:3, 3]))
        last_change = (d_rot, d_trans)
        calib = Calibration(new.camera, new.T_cam_lidar)
        summary = result.summary if isinstance(result.summary, dict) else asdict(result.summary)
        iterations.append({
            "iteration": it + 1,
            "stage": stage + 1,
            "free": free,
            "params": calibration_params(calib),
            "T_cam_lidar": calib.T_cam_lidar.tolist(),
            "correspondences": int(len(points)),
            "inliers": int(np.count_nonzero(result.inliers)),
            "cost_initial": float(summary.get("initial_cost", float("nan"))),
            "cost_final": float(summary.get("final_cost", float("nan"))),
            "change_rot_deg": d_rot,
            "change_trans_m": d_trans,
            "seconds_predict": t_pred,
            "seconds": time.perf_counter() - t0,
        })
        if progress:
            progress(f"iteration {it + 1}/{cfg.n_total} stage {stage + 1} ({free}): "
                     f"{len(points)} matches, step {d_rot:.3f} deg / {100 * d_trans:.2f} cm")
        if (it >= cfg.n_intr and stage == len(stage_ranges) - 1
                and d_rot < cfg.converge_rot_deg and d_trans < cfg.converge_trans_m):
            converged_early = it + 1 < cfg.n_total
            break
    assert result is not None
    obs = getattr(result, "observability", None) or {}
    warnings.extend(obs.get("warnings", []) if isinstance(obs, dict) else [])
    return RefineResult(
        calibration=calib,
        std=dict(result.std),
        iterations=iterations,
        residuals_px=np.linalg.norm(result.residuals, axis=1),
        inliers=np.asarray(result.inliers),
        warnings=warnings,
        converged_early=converged_early,
    )


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(_jsonable(data), indent=2))


def environment() -> dict[str, str]:
    import camlidar

    return {"camlidar": camlidar.__version__, "python": platform.python_version(), "machine": platform.machine()}


def _check_drive(drive: Drive, n_min: int = 3) -> None:
    if len(drive) < n_min:
        raise CamlidarError(f"{drive.root}: only {len(drive)} frames; calibration needs at least {n_min}")
