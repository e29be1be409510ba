"""What the calibration report shows: its input dataclasses, derived numbers and checks.

See :mod:`camlidar.report` for the API. This module is pure numpy (no matplotlib, no
HTML) so that the pipeline can build a :class:`ReportData` cheaply and the numbers
shown on the page can be tested on their own.

Report units: pixels for fx, fy, cx, cy; unitless distortion; **degrees** for the
rotation and **centimetres** for the translation. The rotation is shown as the
correction from the initial guess, ``δ = log(R · R_initial^T)`` (a rotation vector about
the camera axes, i.e. a left perturbation ``R = exp(δ) R_initial``), because the absolute
rotation vector of a LiDAR-to-camera rotation (~120°) says little to a reader, while
the correction and its 1σ do.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from camlidar import params
from camlidar.data.calibration import Calibration
from camlidar.errors import FEW_CORRESPONDENCES, LENS_FOLDS, NO_UNCERTAINTY, NOT_CONVERGED, OUTLIERS, POORLY_DETERMINED
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import matrix_to_rotvec, rotation_angle
from camlidar.metrics import POOR_PX, calibration_errors, sigma_pixel_effect

if TYPE_CHECKING:  # the refinement (and its solver) is not needed to build or read a report
    from camlidar.refinement import IterationRecord

# The page's units (the parameter names are camlidar.params'; inside, rad and m).
REPORT_UNITS: dict[str, str] = {
    **dict.fromkeys(params.PINHOLE, "px"),
    **dict.fromkeys(params.DISTORTION, ""),
    **dict.fromkeys(params.ROTATION, "deg"),
    **dict.fromkeys(params.TRANSLATION, "cm"),
}

LEVELS: tuple[str, ...] = ("error", "warning", "info")

# Thresholds of the automatic checks (see automatic_warnings); "poorly determined" is
# camlidar.metrics.POOR_PX, shared with the solver's observability analysis.
FEW_INLIERS_WARNING = 200
FEW_INLIERS_ERROR = 50
HIGH_OUTLIER_FRACTION = 0.5


@dataclass
class ReportFrame:
    """One frame's overlay inputs: the RGB image and the LiDAR scan it was paired with."""

    name: str
    image: np.ndarray  # HxWx3 uint8 RGB
    points_lidar: np.ndarray  # (N,3) (or (N,4) xyzi; the 4th column is ignored), LiDAR frame, metres


@dataclass
class ReportWarning:
    """A plain-language warning. ``level``: "error" (do not trust the result without
    checking), "warning" (usable, but check) or "info". ``code`` identifies the kind of
    problem; one of :data:`camlidar.errors.CHECK_CODES` (the report's own checks) replaces the
    automatic check of that name, so it does not repeat a warning the pipeline gave."""

    text: str
    level: str = "warning"
    code: str = ""

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"warning level must be one of {LEVELS}, got {self.level!r}")


@dataclass
class ReportData:
    """Everything the report shows. Only ``dataset``, ``initial`` and ``final`` are required.

    iterations: the refinement's :class:`~camlidar.refinement.IterationRecord` list, in order
        (``RefineResult.iterations``): the calibration kept after each iteration (``params``
        for the camera, ``T_cam_lidar``), the parameters it freed, its counts, costs, step,
        edge score and verdict.
    std: 1σ per parameter name (:data:`camlidar.params.ALL`), internal units: fx..k3 as the
        parameters, rx, ry, rz in rad (rotation perturbation about the camera axes,
        R = exp(δ) R̂), tx, ty, tz in m.
    covariance: optional (15,15) covariance in :data:`camlidar.params.ALL` order and internal units. Distortion
        coefficients are strongly correlated, so each one's marginal σ overstates how uncertain
        the lens is; with the covariance the report also shows the joint 1σ pixel effect of the
        distortion and judges "poorly determined" distortion on that instead.
    residuals_px, inliers: the final joint solve's residual norms (M,) (or residual vectors (M,2))
        and inlier flags (M,); NaN residuals (unused correspondences) are dropped.
        :func:`fields_from_joint_result` fills these, ``std``, ``covariance`` and the solver's
        warnings from a ``camlidar.optimize.joint.JointResult``.
    warnings: plain strings (level "warning") or :class:`ReportWarning`.
    metadata: free-form; keys shown specially when present: "frames_used", "stage_seconds"
        ({stage: seconds}), "versions" ({package: version}), "seed", "command". The report
        adds the versions of camlidar, python, numpy and opencv when "versions" is missing.
    errors: {translation_cm, rotation_deg, reprojection_px} of the final calibration when
        ground truth is known; computed from ``ground_truth`` when that is given instead.
    ground_truth: the true calibration (demo / evaluation only): adds truth columns to the
        parameter table, truth lines to the convergence plots and per-iteration errors.
    inlier_threshold_px: the inlier threshold, drawn on the residual histogram.
    auto_checks: add the report's own checks (see :func:`automatic_warnings`).
    verdict: the trust assessment (:mod:`camlidar.trust.assess`): {status, reasons,
        estimated_error, not_determined, frames}; shown as the banner when given.
    """

    dataset: str
    initial: Calibration
    final: Calibration
    std: dict[str, float] = field(default_factory=dict)
    covariance: np.ndarray | None = None
    iterations: list[IterationRecord] = field(default_factory=list)
    residuals_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    frames: list[ReportFrame] = field(default_factory=list)
    warnings: list[str | ReportWarning] = field(default_factory=list)
    metadata: dict[str, Any] = field(default_factory=dict)
    errors: dict[str, float] | None = None
    ground_truth: Calibration | None = None
    inlier_threshold_px: float | None = None
    title: str = "camlidar calibration report"
    auto_checks: bool = True
    max_depth: float = 60.0
    verdict: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        for name, calib in (("initial", self.initial), ("final", self.final)):
            if calib is None or calib.camera is None or calib.T_cam_lidar is None:
                raise ValueError(f"ReportData.{name} must be a complete Calibration (camera and T_cam_lidar)")
        r = np.asarray(self.residuals_px, dtype=np.float64)
        if r.ndim == 2 and r.shape[1] == 2:
            r = np.hypot(r[:, 0], r[:, 1])  # residual vectors (M,2) -> norms
        r = r.ravel()
        inl = np.asarray(self.inliers, dtype=bool).ravel()
        if inl.size == 0 and r.size:
            inl = np.ones(r.size, dtype=bool)
        if inl.size != r.size:
            raise ValueError(f"inliers has {inl.size} entries but residuals_px has {r.size}")
        keep = np.isfinite(r)  # NaN marks correspondences the solve did not use
        self.residuals_px, self.inliers = r[keep], inl[keep]
        if self.covariance is not None:
            self.covariance = np.asarray(self.covariance, dtype=np.float64)
            n = len(params.ALL)
            if self.covariance.shape != (n, n):
                raise ValueError(f"covariance must be {n}x{n} in {params.ALL} order, got {self.covariance.shape}")
        unknown = set(self.std) - set(params.ALL)
        if unknown:
            raise ValueError(f"unknown parameter names in std: {sorted(unknown)}; expected some of {params.ALL}")


# ---------------------------------------------------------------------- parameters in report units
def extrinsic_report_values(t_cam_lidar: np.ndarray, t_reference: np.ndarray) -> np.ndarray:
    """[rx, ry, rz] deg of log(R R_ref^T) and [tx, ty, tz] cm of the translation."""
    r = np.asarray(t_cam_lidar)[:3, :3]
    r_ref = np.asarray(t_reference)[:3, :3]
    delta = np.degrees(matrix_to_rotvec(r @ r_ref.T))
    return np.concatenate([delta, 100.0 * np.asarray(t_cam_lidar)[:3, 3]])


def report_values(camera: Camera, t_cam_lidar: np.ndarray, t_reference: np.ndarray) -> dict[str, float]:
    """All 15 parameters of one calibration in report units, keyed by :data:`camlidar.params.ALL`."""
    vals = np.concatenate([camera.params, extrinsic_report_values(t_cam_lidar, t_reference)])
    return {n: float(v) for n, v in zip(params.ALL, vals)}


def report_sigmas(std: dict[str, float]) -> dict[str, float]:
    """1σ in report units (deg, cm); names without a σ are left out."""
    out: dict[str, float] = {}
    for name, s in std.items():
        if s is None or not np.isfinite(s):
            continue
        if name in params.ROTATION:
            out[name] = math.degrees(float(s))
        elif name in params.TRANSLATION:
            out[name] = 100.0 * float(s)
        else:
            out[name] = float(s)
    return out


def intrinsics_fixed(free: Iterable[str]) -> bool:
    """Whether an iteration that freed these parameters held every intrinsic fixed."""
    return not any(n in params.INTRINSICS for n in free)


@dataclass
class IterationState:
    """The calibration after one iteration (index 0 = the initial guess)."""

    iteration: int
    camera: Camera
    T_cam_lidar: np.ndarray  # noqa: N815
    record: IterationRecord | None  # None for the initial guess

    def values(self, t_reference: np.ndarray) -> dict[str, float]:
        return report_values(self.camera, self.T_cam_lidar, t_reference)


def iteration_states(data: ReportData) -> list[IterationState]:
    """The initial guess followed by the calibration kept after each recorded iteration."""
    cam = data.initial.camera
    states = [IterationState(0, cam, np.asarray(data.initial.T_cam_lidar, dtype=np.float64), None)]
    for rec in data.iterations:
        cam = cam.with_params(np.array([float(rec.params[n]) for n in params.INTRINSICS]))
        t = np.asarray(rec.T_cam_lidar, dtype=np.float64).reshape(4, 4)
        states.append(IterationState(int(rec.iteration), cam, t, rec))
    return states


def final_counts(data: ReportData) -> tuple[int | None, int | None]:
    """(correspondences, inliers) of the final solve: from the residuals, else the last iteration."""
    if data.residuals_px.size:
        return int(data.residuals_px.size), int(data.inliers.sum())
    if data.iterations:
        last = data.iterations[-1]
        return int(last.correspondences), int(last.inliers)
    return None, None


def ground_truth_errors(data: ReportData) -> dict[str, dict[str, float]]:
    """{"initial": {...}, "final": {...}} errors against ground truth (report units).

    ``data.errors`` (given by the pipeline) wins for the final column; the initial column
    needs ``data.ground_truth``.
    """
    out: dict[str, dict[str, float]] = {}
    if data.ground_truth is not None:
        scans = [f.points_lidar for f in data.frames]  # the overlays' scans: where their points are drawn
        out["initial"] = calibration_errors(data.ground_truth, data.initial, scans=scans)
        out["final"] = calibration_errors(data.ground_truth, data.final, scans=scans)
    if data.errors is not None:
        out["final"] = {k: float(v) for k, v in data.errors.items()}
    return out


# ---------------------------------------------------------------------- warnings
def _sentence(text: str) -> str:
    text = text.strip()
    if not text:
        return text
    text = text[0].upper() + text[1:]
    return text if text.endswith((".", "!", "?")) else text + "."


def normalize_warnings(items: list[str | ReportWarning]) -> list[ReportWarning]:
    """Strings become level-"warning" entries, with the code a :class:`camlidar.errors.Coded` carries
    (none for a plain string: its words are not read for one)."""
    out = []
    for w in items:
        if isinstance(w, ReportWarning):
            out.append(w)
        elif isinstance(w, dict):
            text = str(w.get("text", ""))
            out.append(ReportWarning(text, w.get("level", "warning"), w.get("code") or ""))
        else:
            # Other modules write lower-case clauses ("only 40 inlier correspondences ..."); a box on
            # the page reads better as a sentence.
            out.append(ReportWarning(_sentence(str(w)), "warning", getattr(w, "code", "")))
    return out


def fields_from_joint_result(result: Any) -> dict[str, Any]:
    """ReportData fields from a ``camlidar.optimize.joint.JointResult``.

    Returns {"std", "covariance", "residuals_px", "inliers", "warnings"}: the residual norms
    and inlier flags of the correspondences the solve used, and its observability warnings
    as :class:`ReportWarning` (with the codes they carry). Use as ``ReportData(..., **fields)``; add the
    pipeline's other warnings to the returned list. ``None`` (no solve ran: the scans did not
    reach the images): no statistics.
    """
    if result is None:
        return {"std": {}, "covariance": None, "residuals_px": np.zeros(0), "inliers": np.zeros(0, dtype=bool),
                "warnings": []}
    used = np.asarray(result.used, dtype=bool)
    res = np.asarray(result.residuals, dtype=np.float64)
    norms = np.hypot(res[:, 0], res[:, 1]) if res.ndim == 2 else res
    obs = getattr(result, "observability", None) or {}
    warns = [ReportWarning(_sentence(str(t)), "warning", getattr(t, "code", "")) for t in obs.get("warnings", [])]
    return {
        "std": {k: float(v) for k, v in result.std.items()},
        "covariance": np.asarray(result.covariance, dtype=np.float64),
        "residuals_px": norms[used],
        "inliers": np.asarray(result.inliers, dtype=bool)[used],
        "warnings": warns,
    }


def automatic_warnings(data: ReportData) -> list[ReportWarning]:
    """The report's own checks of the result (thresholds are the module constants).

    - the final lens folds inside the image (error);
    - too few inliers in the final solve (< FEW_INLIERS_ERROR: error, < FEW_INLIERS_WARNING: warning);
    - more than HIGH_OUTLIER_FRACTION outliers (warning);
    - parameters whose 1σ moves image points by more than :data:`camlidar.metrics.POOR_PX`
      pixels (:func:`camlidar.metrics.sigma_pixel_effect`; warning);
    - no uncertainties given (info);
    - the last iteration still moved the extrinsic by more than its 1σ (info).
    Weak motion cannot be judged from these inputs; the pipeline reports it.
    """
    out: list[ReportWarning] = []
    cam = data.final.camera
    for problem in cam.plausibility():
        out.append(ReportWarning(f"The final lens model is not usable: {problem}.", "error", LENS_FOLDS))

    n, m = final_counts(data)
    if m is not None:
        if m < FEW_INLIERS_ERROR:
            out.append(ReportWarning(
                f"Only {m} inlier correspondences in the final solve: far too few to trust a joint "
                f"intrinsic and extrinsic calibration. Use more frames or a scene with more structure.",
                "error", FEW_CORRESPONDENCES))  # fmt: skip
        elif m < FEW_INLIERS_WARNING:
            out.append(ReportWarning(
                f"Only {m} inlier correspondences in the final solve (fewer than {FEW_INLIERS_WARNING}); "
                f"the parameters may be poorly constrained. Consider using more frames.",
                "warning", FEW_CORRESPONDENCES))  # fmt: skip
        if n and (n - m) / n > HIGH_OUTLIER_FRACTION:
            out.append(ReportWarning(
                f"{100.0 * (n - m) / n:.0f}% of the final correspondences are outliers; matching was "
                f"unreliable (poor initial guess, bad time sync or little texture).",
                "warning", OUTLIERS))  # fmt: skip

    if not data.std:
        out.append(ReportWarning("No uncertainties were computed for this calibration.", "info", NO_UNCERTAINTY))
    else:
        effect = sigma_pixel_effect(cam, data.std, data.covariance)
        sig = report_sigmas(data.std)
        joint = "distortion" in effect
        # With the covariance the distortion is judged jointly (its coefficients are correlated).
        poor = [k for k in params.ALL if effect.get(k, 0.0) > POOR_PX and not (joint and k in params.DISTORTION)]
        unit = REPORT_UNITS
        parts = [f"{k} (±{_fmt_sigma(k, sig[k])}{unit[k] and ' ' + unit[k]}, ≈{effect[k]:.1f} px)" for k in poor]
        if joint and effect["distortion"] > POOR_PX:
            parts.append(f"the distortion as a whole (≈{effect['distortion']:.1f} px at the image border)")
        if parts:
            # A rotation whose sigma holds its principal-point partner's prior (the verdict says that
            # principal point is not determined) is the cx-yaw / cy-pitch trade, which more driving
            # does not split (turns about the vertical leave it: benchmarks/results_valley.md).
            nd = (data.verdict or {}).get("not_determined") or {}
            traded = [(params.PP_ROTATION[pp], pp) for pp in params.PRINCIPAL_POINT
                      if pp in nd and params.PP_ROTATION[pp] in poor]
            advice = "more frames with varied motion and scene depth would help"
            if traded:
                rots, pps = (" and ".join(x) for x in zip(*traded, strict=True))
                advice = (f"{rots} {'trades' if len(traded) == 1 else 'trade'} against {pps}, which this drive does "
                          f"not determine (a turn of the camera moves the image as a shift of its principal point "
                          f"does) and more of the same driving does not split; a camera known from elsewhere, given "
                          f"alone (calibrate --init FILE with a camera section), takes that out")
                if len(parts) > len(traded):
                    advice += "; for the others more frames with varied motion and scene depth would help"
            out.append(ReportWarning(
                "Poorly determined: " + ", ".join(parts) + f". A 1σ change of these moves image points by more "
                f"than {POOR_PX:g} px; {advice}.",
                "warning", POORLY_DETERMINED))  # fmt: skip

    states = iteration_states(data)
    if len(states) >= 3:
        a, b = states[-2], states[-1]
        step_rot = math.degrees(rotation_angle(b.T_cam_lidar[:3, :3] @ a.T_cam_lidar[:3, :3].T))
        step_t = 100.0 * float(np.linalg.norm(b.T_cam_lidar[:3, 3] - a.T_cam_lidar[:3, 3]))
        sig = report_sigmas(data.std)
        rot_sig = max([sig.get(k, 0.0) for k in params.ROTATION] + [0.02])
        t_sig = max([sig.get(k, 0.0) for k in params.TRANSLATION] + [0.2])
        if step_rot > rot_sig or step_t > t_sig:
            out.append(ReportWarning(
                f"The last iteration still moved the extrinsic by {step_rot:.3f}° and {step_t:.2f} cm "
                f"(more than 1σ): the solve may not have converged; more iterations may help.",
                "info", NOT_CONVERGED))  # fmt: skip
    return out


def all_warnings(data: ReportData) -> list[ReportWarning]:
    """The pipeline's warnings, each text once, then the automatic ones whose code the pipeline
    did not use, most severe first. A pipeline warning with a check's code stands for that
    check, at the check's level where that is more severe."""
    # The refinement's warnings include the final solve's (camlidar.refinement), and
    # fields_from_joint_result gives that solve's again: KITTI 0009's page showed its
    # "poorly determined by the data" twice.
    seen: set[str] = set()
    given = []
    for w in normalize_warnings(data.warnings):
        if w.text not in seen:
            seen.add(w.text)
            given.append(w)
    order = {lvl: i for i, lvl in enumerate(LEVELS)}
    if data.auto_checks:
        auto = automatic_warnings(data)
        # A warning that stands for a check keeps its words and takes the check's level when
        # that is more severe (the final lens that folds is an error whoever says it).
        worse = functools.partial(min, key=order.__getitem__)
        level: dict[str, str] = {}
        for w in auto:
            level[w.code] = worse(level.get(w.code, w.level), w.level)
        given = [replace(w, level=worse(w.level, level.get(w.code, w.level))) for w in given]
        codes = {w.code for w in given if w.code}
        given += [w for w in auto if w.code not in codes]
    return sorted(given, key=lambda w: order[w.level])  # stable: keeps the given order within a level


# ---------------------------------------------------------------------- number formatting
_DECIMALS = {**dict.fromkeys(params.PINHOLE, 2), "k1": 5, "k2": 5, "p1": 6, "p2": 6, "k3": 5,
             **dict.fromkeys(params.ROTATION, 3), **dict.fromkeys(params.TRANSLATION, 2)}


def fmt_value(name: str, value: float | None) -> str:
    if value is None or not np.isfinite(value):
        return "—"
    return f"{value:.{_DECIMALS.get(name, 4)}f}"


def _fmt_sigma(name: str, sigma: float) -> str:
    # Two significant digits: enough to judge a value, and a small σ is never shown as 0.
    sigma = abs(float(sigma))
    if sigma == 0.0:
        return "0"
    decimals = max(0, 1 - math.floor(math.log10(sigma)))
    return f"{sigma:.{decimals}f}"


def fmt_sigma(name: str, sigma: float | None) -> str:
    if sigma is None or not np.isfinite(sigma):
        return "—"
    return _fmt_sigma(name, sigma)
