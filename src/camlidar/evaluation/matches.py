"""Accuracy of the cascade's correspondences against ground truth (issue #7).

For each stage and trial: perturb the ground-truth calibration (uniform per axis on the
extrinsic, uniform +-frac on the intrinsics, by default the stage's own training range),
let the stage predict where every projected point really lies, and measure the end-point
error (EPE): the distance between the predicted pixel and the TRUE projection of the same
3-D point (ground-truth camera and extrinsic). One perturbation is shared by all frames of a
trial, as one calibration is shared by all frames during calibration, so that ``solve``
can run one joint extrinsic solve per trial on the first stage's correspondences.

Real rectified frames can be re-imaged through a distorted lens never used in training
(``lens``): the image is remapped from the ground-truth pinhole to the lens (paper Eq. 8)
and the lens becomes the ground truth. Pixels the remap cannot fill (beyond the source
image or r_max) are black; points whose true projection lands there are not scored.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import Progress

from camlidar.data.calibration import Calibration
from camlidar.data.dataset import open_dataset
from camlidar.data.drive import Drive
from camlidar.data.kitti import load_ground_truth
from camlidar.errors import CamlidarError
from camlidar.frames import choose_frames
from camlidar.geometry.camera import Camera
from camlidar.geometry.remap import remap_image
from camlidar.geometry.transforms import transform_points
from camlidar.init.motion import compensated
from camlidar.matching.samples import lens_problems, perturb_intrinsics, random_extrinsic_error
from camlidar.metrics import rotation_error_deg, translation_error
from camlidar.optimize.joint import joint_optimize
from camlidar.predictors import load_stages, network_predictor

EPE_THRESHOLDS_PX = (1.0, 3.0, 5.0)


@dataclass
class Ranges:
    """Perturbation ranges: degrees per axis, metres per axis, fraction per intrinsic."""

    rotation_deg: float
    translation_m: float
    intrinsics_frac: float


def perturb_calibration(rng: np.random.Generator, gt: Calibration, ranges: Ranges) -> tuple[Calibration, np.ndarray]:
    """A perturbed calibration around ``gt`` and its 4x4 extrinsic error T_err (T_est = T_err T_gt).

    Intrinsics: :func:`~camlidar.matching.samples.perturb_intrinsics` (plausible lenses, as in
    training); extrinsic: :func:`~camlidar.matching.samples.random_extrinsic_error`. With all
    ranges zero the result equals ``gt`` exactly.
    """
    cam = gt.camera if ranges.intrinsics_frac == 0 else perturb_intrinsics(rng, gt.camera, ranges.intrinsics_frac)
    t_err = random_extrinsic_error(rng, ranges.rotation_deg, ranges.translation_m)
    return Calibration(cam, t_err @ gt.T_cam_lidar), t_err


def input_flow(points_lidar: np.ndarray, gt: Calibration, est: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """Pixel displacement from the estimate's projection to the true one, and where both are valid."""
    uv_est, ok_est = est.camera.project(transform_points(est.T_cam_lidar, points_lidar), in_image=True)
    uv_true, ok_true = gt.camera.project(transform_points(gt.T_cam_lidar, points_lidar), in_image=True)
    return uv_true - uv_est, ok_est & ok_true


def true_pixels(points_lidar: np.ndarray, gt: Calibration, valid_image: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """True projections of LiDAR points, valid where inside the image (and the remap's valid area)."""
    uv, ok = gt.camera.project(transform_points(gt.T_cam_lidar, points_lidar), in_image=True)
    if valid_image is not None and len(uv):
        h, w = valid_image.shape
        uv = np.where(ok[:, None], uv, 0.0)  # NaN where invalid; masked anyway
        c = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, w - 1)
        r = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, h - 1)
        ok &= valid_image[r, c]
    return uv, ok


def epe_stats(epe: np.ndarray) -> dict[str, float]:
    """Median EPE and the fractions within 1, 3 and 5 px (NaN on no points)."""
    if epe.size == 0:
        return {"median_epe_px": math.nan, **{f"within_{int(t)}px": math.nan for t in EPE_THRESHOLDS_PX}}
    out = {"median_epe_px": float(np.median(epe))}
    for t in EPE_THRESHOLDS_PX:
        out[f"within_{int(t)}px"] = float(np.mean(epe <= t))
    return out


def lens_camera(gt_camera: Camera, lens: Camera | Sequence[float] | str | Path) -> Camera:
    """The camera to re-image through: a Camera, a distortion vector (ground-truth K kept), or a calibration.yaml.

    A calibration.yaml's camera is used whole (it must have the images' size); the lens must be
    plausible over the image, else the remap folds.
    """
    if isinstance(lens, (str, Path)):
        cam = Calibration.load(lens).camera
        if cam is None:
            raise CamlidarError(f"{lens}: has no 'camera' section for --lens")
        if (cam.width, cam.height) != (gt_camera.width, gt_camera.height):
            raise CamlidarError(f"{lens}: lens camera is {cam.width}x{cam.height} but the images are "
                                f"{gt_camera.width}x{gt_camera.height}")
    elif isinstance(lens, Camera):
        cam = lens
    else:
        d = tuple(float(v) for v in lens)
        if len(d) != 5:
            raise CamlidarError("a lens distortion needs five coefficients k1, k2, p1, p2, k3")
        cam = gt_camera.with_distortion(d)
    # Stricter than Camera.plausibility: a lens that nearly folds at the corners would make
    # the remapped image useless, and nothing like it is met in practice.
    problems = lens_problems(cam, max_radial=0.5)
    if problems:
        raise CamlidarError("the re-imaging lens is implausible: " + "; ".join(problems))
    return cam


def _stage_ranges(stage, rot: float | None, trans: float | None, intr: float | None) -> Ranges:
    p = stage.perturbation
    return Ranges(
        float(p.get("rotation_deg", 10.0)) if rot is None else float(rot),
        float(p.get("translation_m", 0.5)) if trans is None else float(trans),
        float(p.get("intrinsics_frac", 0.10)) if intr is None else float(intr),
    )


def _extrinsic_errors(gt: Calibration, est: Calibration) -> dict[str, float]:
    return {"translation_cm": 100.0 * translation_error(gt.T_cam_lidar, est.T_cam_lidar),
            "rotation_deg": rotation_error_deg(gt.T_cam_lidar, est.T_cam_lidar)}


def _solve_trial(per_frame: list[tuple], est: Calibration, gt: Calibration, rng: np.random.Generator,
                 max_points: int = 3000) -> dict[str, Any]:
    """One joint extrinsic solve over all frames' correspondences (intrinsics held at the estimate)."""
    pts, pix, conf = [], [], []
    for p, u, c in per_frame:
        if len(p) > max_points:  # the calibrate loop subsamples the same way
            keep = rng.choice(len(p), max_points, replace=False)
            p, u, c = p[keep], u[keep], c[keep]
        pts.append(p)
        pix.append(u)
        conf.append(c)
    points = np.concatenate(pts)
    before = _extrinsic_errors(gt, est)
    if len(points) < 30:
        return {"before": before, "after": None, "correspondences": int(len(points)), "seconds": 0.0}
    t0 = time.perf_counter()
    res = joint_optimize(points, np.concatenate(pix), est, weights=np.concatenate(conf), free="extrinsics",
                         pp_prior_sigma_px=None)
    return {"before": before, "after": _extrinsic_errors(gt, res.calibration), "correspondences": int(len(points)),
            "seconds": time.perf_counter() - t0}


def _mean(values: list[float]) -> float:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


@dataclass
class _Frames:
    """The evaluated frames: images (re-imaged through ``lens`` if one is given), scans, the
    remap's valid areas (None without a lens) and the calibration that is true for them."""

    indices: list[int]
    images: list[np.ndarray]
    scans: list[np.ndarray]
    valid: list[np.ndarray | None]
    truth: Calibration


def _load_frames(drive: Drive, idx: list[int], gt: Calibration,
                 lens: Camera | Sequence[float] | str | Path | None) -> _Frames:
    truth = gt if lens is None else Calibration(lens_camera(gt.camera, lens), gt.T_cam_lidar)
    images, scans, valid = [], [], []
    for i in idx:
        img = drive[i].load_image()
        mask = None
        if lens is not None:
            img, mask = remap_image(img, gt.camera, truth.camera)
        images.append(img)
        valid.append(mask)
        scans.append(drive[i].load_points())
    return _Frames(idx, images, scans, valid, truth)


def _choose_stages(cascade: list, stage: int | str) -> list:
    if stage == "all":
        return list(cascade)
    try:
        n = int(stage)
    except (TypeError, ValueError):
        raise CamlidarError(f"--stage must be a stage number or 'all', got '{stage}'") from None
    chosen = [s for s in cascade if s.stage == n]
    if not chosen:
        raise CamlidarError(f"--stage {n}: the cascade has stages {[s.stage for s in cascade]}")
    return chosen


def _evaluate_stage(st, ranges: Ranges, fr: _Frames, *, trials: int, seed: int, solve: bool, device: str,
                    batch: int, advance) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """One stage's EPE statistics over ``trials`` perturbations, and (``solve``) a joint solve per trial."""
    predictor = network_predictor([st], device=device, batch=batch)
    epes, in_epes, n_points, seconds = [], [], [], 0.0
    solve_trials: list[dict[str, Any]] = []
    for trial in range(trials):
        rng = np.random.default_rng([seed, st.stage, trial])
        est, _ = perturb_calibration(rng, fr.truth, ranges)
        per_frame = []
        for b in range(0, len(fr.indices), batch):
            t0 = time.perf_counter()
            # As calibrate does: large frames are matched downscaled (memory), pixels scaled back.
            out = predictor(fr.images[b:b + batch], fr.scans[b:b + batch], est, 0)
            seconds += time.perf_counter() - t0
            per_frame += out
            advance(len(out))
        for (pts, pix, _conf), mask, scan in zip(per_frame, fr.valid, fr.scans):
            uv_true, ok = true_pixels(pts, fr.truth, mask)
            epes.append(np.linalg.norm(pix[ok] - uv_true[ok], axis=1))
            n_points.append(int(np.count_nonzero(ok)))
            flow, ok_in = input_flow(scan, fr.truth, est)
            if mask is not None:
                _, ok_m = true_pixels(scan, fr.truth, mask)
                ok_in &= ok_m
            in_epes.append(np.linalg.norm(flow[ok_in], axis=1))
        if solve:
            sol = _solve_trial(per_frame, est, fr.truth, np.random.default_rng([seed, 99, trial]))
            sol["trial"] = trial
            solve_trials.append(sol)
    n_eval = trials * len(fr.indices)
    entry = {
        "stage": int(st.stage),
        **epe_stats(np.concatenate(epes) if epes else np.zeros(0)),
        "points_per_frame": float(np.mean(n_points)) if n_points else 0.0,
        "seconds_per_frame": seconds / max(n_eval, 1),
        "input_median_epe_px": epe_stats(np.concatenate(in_epes))["median_epe_px"],
        "perturbation": {"rotation_deg": ranges.rotation_deg, "translation_m": ranges.translation_m,
                         "intrinsics_frac": ranges.intrinsics_frac},
        "weights": st.path.name,
    }
    return entry, solve_trials


def _solve_summary(stage: int, ranges: Ranges, solve_trials: list[dict[str, Any]]) -> dict[str, Any]:
    """The joint extrinsic solves of the first evaluated stage: errors before and after, their ratio."""
    ratio_t = [t["before"]["translation_cm"] / t["after"]["translation_cm"] for t in solve_trials
               if t["after"] and t["after"]["translation_cm"] > 0]
    ratio_r = [t["before"]["rotation_deg"] / t["after"]["rotation_deg"] for t in solve_trials
               if t["after"] and t["after"]["rotation_deg"] > 0]
    return {
        "stage": stage,
        "free": "extrinsics",
        "intrinsics": "held at the perturbed values" if ranges.intrinsics_frac > 0 else "ground truth",
        "before": {k: _mean([t["before"][k] for t in solve_trials]) for k in ("translation_cm", "rotation_deg")},
        "after": {k: _mean([t["after"][k] if t["after"] else math.nan for t in solve_trials])
                  for k in ("translation_cm", "rotation_deg")},
        "mean_reduction": {"translation": _mean(ratio_t), "rotation": _mean(ratio_r)},
        "trials": solve_trials,
    }


def evaluate_matches(
    dataset: str | Path,
    ground_truth: str | Path | Calibration,
    *,
    stage: int | str = "all",
    rot_noise: float | None = None,
    trans_noise: float | None = None,
    intr_noise: float | None = None,
    frames: str | int | Sequence[int] | None = None,
    trials: int = 1,
    seed: int = 0,
    weights: str | Path | None = None,
    lens: Camera | Sequence[float] | str | Path | None = None,
    solve: bool = False,
    camera: str = "image_02",
    device: str = "cpu",
    batch: int = 4,
    progress: bool = True,
    image_topic: str | None = None,
    lidar_topic: str | None = None,
) -> dict[str, Any]:
    """Per-stage correspondence accuracy (see the module doc). Returns a JSON-ready dict.

    ``stage``: 1-based stage number or "all"; noise arguments None = the stage's training
    range; ``frames``: a count K or explicit frames (:func:`camlidar.frames.choose_frames`;
    default 10 spread over the drive); ``trials``: perturbations per stage (each over all
    frames); ``lens``: re-image through this lens (see :func:`lens_camera`); ``solve``: joint
    extrinsic solve per trial on the first evaluated stage's correspondences.
    """
    if trials < 1:
        raise CamlidarError(f"--trials must be at least 1, got {trials}")
    for name, v in (("--rot-noise", rot_noise), ("--trans-noise", trans_noise), ("--intr-noise", intr_noise)):
        if v is not None and not (v >= 0 and math.isfinite(v)):
            raise CamlidarError(f"{name} must be a non-negative number, got {v}")
    gt = ground_truth if isinstance(ground_truth, Calibration) else load_ground_truth(ground_truth)
    gt = gt.require_complete(str(ground_truth) if not isinstance(ground_truth, Calibration) else "<ground truth>")
    # the scans calibrate would see
    drive = compensated(open_dataset(dataset, camera=camera, image_topic=image_topic, lidar_topic=lidar_topic))
    width, height = drive.image_size()
    if (gt.camera.width, gt.camera.height) != (width, height):
        raise CamlidarError(f"ground truth camera is {gt.camera.width}x{gt.camera.height} but the images of "
                            f"{drive.root} are {width}x{height}")
    idx = choose_frames(frames, len(drive), 10)
    chosen = _choose_stages(load_stages(weights, device), stage)
    fr = _load_frames(drive, idx, gt, lens)

    results = []
    solve_trials: list[dict[str, Any]] = []
    with Progress(console=Console(stderr=True, quiet=not progress), transient=True) as bar:
        task = bar.add_task("evaluating matches", total=len(chosen) * trials * len(idx))
        for si, st in enumerate(chosen):
            ranges = _stage_ranges(st, rot_noise, trans_noise, intr_noise)
            entry, sols = _evaluate_stage(st, ranges, fr, trials=trials, seed=seed, solve=solve and si == 0,
                                          device=device, batch=batch, advance=lambda n: bar.advance(task, n))
            results.append(entry)
            solve_trials += sols
    truth = fr.truth
    report: dict[str, Any] = {
        "stages": results,
        "dataset": str(dataset),
        "frames": idx,
        "trials": trials,
        "seed": seed,
        "lens": None if lens is None else {"distortion": list(truth.camera.distortion),
                                           "K": [truth.camera.fx, truth.camera.fy, truth.camera.cx, truth.camera.cy]},
    }
    if solve:
        first = chosen[0]
        report["solve"] = _solve_summary(int(first.stage), _stage_ranges(first, rot_noise, trans_noise, intr_noise),
                                         solve_trials)
    return report
