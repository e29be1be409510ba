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

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from camlidar.data.calibration import Calibration
from camlidar.geometry.camera import PARAM_NAMES, Camera
from camlidar.geometry.transforms import matrix_to_rotvec, pose_from_rotvec, rotation_angle

INTRINSIC_NAMES: tuple[str, ...] = PARAM_NAMES
DISTORTION_NAMES: tuple[str, ...] = PARAM_NAMES[4:]
EXTRINSIC_NAMES: tuple[str, ...] = ("rx", "ry", "rz", "tx", "ty", "tz")
ALL_NAMES: tuple[str, ...] = INTRINSIC_NAMES + EXTRINSIC_NAMES

UNITS: dict[str, str] = {
    "fx": "px", "fy": "px", "cx": "px", "cy": "px",
    "k1": "", "k2": "", "p1": "", "p2": "", "k3": "",
    "rx": "deg", "ry": "deg", "rz": "deg",
    "tx": "cm", "ty": "cm", "tz": "cm",
}  # fmt: skip

LEVELS: tuple[str, ...] = ("error", "warning", "info")

# Thresholds of the automatic checks (see automatic_warnings). A parameter is "poorly
# determined" when moving it by 1σ moves image points by more than POOR_PX pixels:
# intrinsics measured at the image border, rotation as f·σ, translation at REFERENCE_DEPTH_M.
POOR_PX = 2.0
REFERENCE_DEPTH_M = 10.0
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
    problem (e.g. "weak_motion", "few_correspondences", "poorly_determined", "lens_folds",
    "not_converged") so that an automatic check does not repeat a warning the pipeline gave."""

    text: str
    level: str = "warning"
    code: str = ""

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"warning level must be one of {LEVELS}, got {self.level!r}")


@dataclass
class ReportData:
    """Everything the report shows. Only ``dataset``, ``initial`` and ``final`` are required.

    iterations: one dict per outer iteration, in order, with keys (all optional):
        "iteration" (int, 1-based), "stage" (str, e.g. "extrinsic" / "joint"),
        "free" (which parameters were optimised: a list of names from ALL_NAMES, or a
        string "all" / "extrinsic" / "intrinsic" / names joined by "+" or ","; missing = all),
        "params" ({name: value} after the iteration; intrinsics fx..k3 in px/unitless;
        rx, ry, rz = rotation vector of R_cam_lidar in rad, tx, ty, tz in m — only used when
        "T_cam_lidar" is absent), "T_cam_lidar" (4x4 nested list or array after the iteration),
        "cost_initial", "cost_final" (robust cost before/after the iteration's solve),
        "correspondences", "inliers" (counts), "seconds" (wall time of the iteration).
    std: 1σ per parameter name, internal units: fx..k3 as the parameters, rx, ry, rz in rad
        (rotation perturbation about the camera axes, R = exp(δ) R̂), tx, ty, tz in m.
    covariance: optional (15,15) covariance in ALL_NAMES order and internal units. Distortion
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
    """

    dataset: str
    initial: Calibration
    final: Calibration
    std: dict[str, float] = field(default_factory=dict)
    covariance: np.ndarray | None = None
    iterations: list[dict[str, Any]] = field(default_factory=list)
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
            if self.covariance.shape != (len(ALL_NAMES), len(ALL_NAMES)):
                raise ValueError(
                    f"covariance must be {len(ALL_NAMES)}x{len(ALL_NAMES)} in {ALL_NAMES} order, "
                    f"got {self.covariance.shape}"
                )
        unknown = set(self.std) - set(ALL_NAMES)
        if unknown:
            raise ValueError(f"unknown parameter names in std: {sorted(unknown)}; expected some of {ALL_NAMES}")


# ---------------------------------------------------------------------- parameters in report units
def extrinsic_report_values(t_cam_lidar: np.ndarray, t_reference: np.ndarray) -> np.ndarray:
    """[rx, ry, rz] deg of log(R R_ref^T) and [tx, ty, tz] cm of the translation."""
    r = np.asarray(t_cam_lidar)[:3, :3]
    r_ref = np.asarray(t_reference)[:3, :3]
    delta = np.degrees(matrix_to_rotvec(r @ r_ref.T))
    return np.concatenate([delta, 100.0 * np.asarray(t_cam_lidar)[:3, 3]])


def report_values(camera: Camera, t_cam_lidar: np.ndarray, t_reference: np.ndarray) -> dict[str, float]:
    """All 15 parameters of one calibration in report units, keyed by ALL_NAMES."""
    vals = np.concatenate([camera.params, extrinsic_report_values(t_cam_lidar, t_reference)])
    return {n: float(v) for n, v in zip(ALL_NAMES, vals)}


def report_sigmas(std: dict[str, float]) -> dict[str, float]:
    """1σ in report units (deg, cm); names without a σ are left out."""
    out: dict[str, float] = {}
    for name, s in std.items():
        if s is None or not np.isfinite(s):
            continue
        if name in ("rx", "ry", "rz"):
            out[name] = math.degrees(float(s))
        elif name in ("tx", "ty", "tz"):
            out[name] = 100.0 * float(s)
        else:
            out[name] = float(s)
    return out


def free_names(free: Any) -> tuple[str, ...]:
    """Normalise an iteration's "free" entry to a tuple of parameter names (see ReportData)."""
    if free is None:
        return ALL_NAMES
    if isinstance(free, str):
        tokens = [t.strip() for t in free.replace(",", "+").split("+") if t.strip()]
    else:
        tokens = [str(t).strip() for t in free]
    groups = {
        "all": ALL_NAMES, "joint": ALL_NAMES,
        "extrinsic": EXTRINSIC_NAMES, "extrinsics": EXTRINSIC_NAMES, "pose": EXTRINSIC_NAMES,
        "intrinsic": INTRINSIC_NAMES, "intrinsics": INTRINSIC_NAMES,
        "rotation": ("rx", "ry", "rz"), "translation": ("tx", "ty", "tz"),
        "focal": ("fx", "fy"), "principal_point": ("cx", "cy"), "distortion": ("k1", "k2", "p1", "p2", "k3"),
    }  # fmt: skip
    names: list[str] = []
    for tok in tokens:
        key = tok.lower()
        for n in groups.get(key, (key,)):
            if n in ALL_NAMES and n not in names:
                names.append(n)
    return tuple(n for n in ALL_NAMES if n in names)


def intrinsics_fixed(free: Any) -> bool:
    return not any(n in INTRINSIC_NAMES for n in free_names(free))


@dataclass
class IterationState:
    """The calibration after one iteration (index 0 = the initial guess)."""

    iteration: int
    camera: Camera
    T_cam_lidar: np.ndarray  # noqa: N815
    record: dict[str, Any]

    def values(self, t_reference: np.ndarray) -> dict[str, float]:
        return report_values(self.camera, self.T_cam_lidar, t_reference)


def iteration_states(data: ReportData) -> list[IterationState]:
    """The initial guess followed by the state after each recorded iteration.

    Missing values carry over from the previous state, so a history that only records
    the extrinsic (intrinsics fixed) still plots correctly.
    """
    cam = data.initial.camera
    t = np.asarray(data.initial.T_cam_lidar, dtype=np.float64)
    states = [IterationState(0, cam, t, {})]
    for k, rec in enumerate(data.iterations):
        params = rec.get("params") or {}
        p = cam.params.copy()
        for j, n in enumerate(INTRINSIC_NAMES):
            if n in params and params[n] is not None:
                p[j] = float(params[n])
        cam = cam.with_params(p)
        if rec.get("T_cam_lidar") is not None:
            t = np.asarray(rec["T_cam_lidar"], dtype=np.float64).reshape(4, 4)
        elif all(n in params for n in EXTRINSIC_NAMES):
            t = pose_from_rotvec([params[n] for n in ("rx", "ry", "rz")], [params[n] for n in ("tx", "ty", "tz")])
        states.append(IterationState(int(rec.get("iteration", k + 1)), cam, t, rec))
    return states


def border_rays(camera: Camera) -> np.ndarray:
    """Rays (z = 1) through the image corners and edge midpoints, those the lens can invert."""
    w, h = camera.width - 1.0, camera.height - 1.0
    uv = np.array([[0, 0], [w, 0], [0, h], [w, h], [w / 2, 0], [w / 2, h], [0, h / 2], [w, h / 2]], dtype=float)
    centre = np.array([camera.cx, camera.cy])
    for shrink in (1.0, 0.75, 0.5, 0.25):
        # Where the lens folds before the border, measure closer to the centre instead.
        rays, ok = camera.unproject(centre + shrink * (uv - centre), return_valid=True)
        if ok.any():
            return rays[ok]
    return np.zeros((0, 3))


def sigma_pixel_effect(camera: Camera, std: dict[str, float], covariance: np.ndarray | None = None) -> dict[str, float]:
    """How far (px) moving each parameter by 1σ moves image points.

    Intrinsics: the largest displacement over the image border (first order, from the
    projection Jacobian). Rotation: f·σ. Translation: f·σ / REFERENCE_DEPTH_M. These are
    marginal σ, so strongly correlated parameters (k1, k2, k3) can each look poor while
    their joint effect is small. With ``covariance`` (15x15, ALL_NAMES order) the result
    also has "distortion": the largest 1σ pixel displacement over the border due to the
    five distortion coefficients together (the square root of the largest eigenvalue of
    J Σ J^T), which accounts for those correlations.
    """
    out: dict[str, float] = {}
    f = 0.5 * (camera.fx + camera.fy)
    rays = border_rays(camera)
    if rays.size:
        _, _, _, j_intr = camera.project_with_jacobians(rays)
        col_norm = np.linalg.norm(j_intr, axis=1).max(axis=0)  # (9,)
    else:
        col_norm = np.full(9, np.nan)
    for j, n in enumerate(INTRINSIC_NAMES):
        if n in std and std[n] is not None and np.isfinite(std[n]):
            out[n] = float(col_norm[j] * abs(std[n]))
    if covariance is not None and rays.size:
        jd = j_intr[:, :, 4:9]  # (N,2,5)
        cov_px = np.einsum("nij,jk,nlk->nil", jd, np.asarray(covariance)[4:9, 4:9], jd)  # (N,2,2)
        lam = np.linalg.eigvalsh(cov_px)[:, -1]
        if np.all(np.isfinite(lam)):
            out["distortion"] = float(np.sqrt(max(float(lam.max()), 0.0)))
    for n in ("rx", "ry", "rz"):
        if n in std and std[n] is not None and np.isfinite(std[n]):
            out[n] = float(f * abs(std[n]))
    for n in ("tx", "ty", "tz"):
        if n in std and std[n] is not None and np.isfinite(std[n]):
            out[n] = float(f * abs(std[n]) / REFERENCE_DEPTH_M)
    return out


def final_counts(data: ReportData) -> tuple[int | None, int | None]:
    """(correspondences, inliers) of the final solve: from the residuals, else the last iteration."""
    if data.residuals_px.size:
        return int(data.residuals_px.size), int(data.inliers.sum())
    if data.iterations:
        last = data.iterations[-1]
        n, m = last.get("correspondences"), last.get("inliers")
        return (int(n) if n is not None else None), (int(m) if m is not None else None)
    return None, None


def ground_truth_errors(data: ReportData) -> dict[str, dict[str, float]]:
    """{"initial": {...}, "final": {...}} errors against ground truth (report units).

    ``data.errors`` (given by the pipeline) wins for the final column; the initial column
    needs ``data.ground_truth``.
    """
    from camlidar.metrics import calibration_errors

    out: dict[str, dict[str, float]] = {}
    if data.ground_truth is not None:
        out["initial"] = calibration_errors(data.ground_truth, data.initial)
        out["final"] = calibration_errors(data.ground_truth, data.final)
    if data.errors is not None:
        out["final"] = {k: float(v) for k, v in data.errors.items()}
    return out


# ---------------------------------------------------------------------- warnings
# Phrases by which a plain-text warning from another part of camlidar (the initialisation,
# camlidar.optimize.observability) is recognised, so the report's own check of the same
# thing is not shown a second time with different numbers.
_CODE_PHRASES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("lens_folds", ("folds",)),
    ("poorly_determined", ("poorly determined",)),
    ("few_correspondences", ("inlier correspondences", "too few correspondences", "few correspondences")),
    ("outliers", ("outliers",)),
    ("weak_motion", ("weak motion", "little rotation", "degenerate motion")),
    ("not_converged", ("converge",)),
)


def infer_code(text: str) -> str:
    """The kind of problem a plain-text warning describes ("" when not recognised)."""
    low = text.lower()
    for code, phrases in _CODE_PHRASES:
        if any(ph in low for ph in phrases):
            return code
    return ""


def _sentence(text: str) -> str:
    text = text.strip()
    if not text:
        return text
    text = text[0].upper() + text[1:]
    return text if text.endswith((".", "!", "?")) else text + "."


def normalize_warnings(items: list[str | ReportWarning]) -> list[ReportWarning]:
    """Strings become level-"warning" entries with a code inferred from their words."""
    out = []
    for w in items:
        if isinstance(w, ReportWarning):
            out.append(w)
        elif isinstance(w, dict):
            text = str(w.get("text", ""))
            out.append(ReportWarning(text, w.get("level", "warning"), w.get("code") or infer_code(text)))
        else:
            # Other modules write lower-case clauses ("only 40 inlier correspondences ..."); a box on
            # the page reads better as a sentence.
            out.append(ReportWarning(_sentence(str(w)), "warning", infer_code(str(w))))
    return out


def fields_from_joint_result(result: Any) -> dict[str, Any]:
    """ReportData fields from a ``camlidar.optimize.joint.JointResult``.

    Returns {"std", "covariance", "residuals_px", "inliers", "warnings"}: the residual norms
    and inlier flags of the correspondences the solve used, and its observability warnings
    as :class:`ReportWarning` (codes inferred). Use as ``ReportData(..., **fields)``; add the
    pipeline's other warnings to the returned list.
    """
    used = np.asarray(result.used, dtype=bool)
    res = np.asarray(result.residuals, dtype=np.float64)
    norms = np.hypot(res[:, 0], res[:, 1]) if res.ndim == 2 else res
    obs = getattr(result, "observability", None) or {}
    warns = [ReportWarning(_sentence(str(t)), "warning", infer_code(str(t))) for t in obs.get("warnings", [])]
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
    - parameters whose 1σ moves image points by more than POOR_PX pixels (warning);
    - no uncertainties given (info);
    - the last iteration still moved the extrinsic by more than its 1σ (info).
    Weak motion cannot be judged from these inputs; the pipeline reports it.
    """
    out: list[ReportWarning] = []
    cam = data.final.camera
    for problem in cam.plausibility():
        out.append(ReportWarning(f"The final lens model is not usable: {problem}.", "error", "lens_folds"))

    n, m = final_counts(data)
    if m is not None:
        if m < FEW_INLIERS_ERROR:
            out.append(ReportWarning(
                f"Only {m} inlier correspondences in the final solve: far too few to trust a joint "
                f"intrinsic and extrinsic calibration. Use more frames or a scene with more structure.",
                "error", "few_correspondences"))  # fmt: skip
        elif m < FEW_INLIERS_WARNING:
            out.append(ReportWarning(
                f"Only {m} inlier correspondences in the final solve (fewer than {FEW_INLIERS_WARNING}); "
                f"the parameters may be poorly constrained. Consider using more frames.",
                "warning", "few_correspondences"))  # fmt: skip
        if n and (n - m) / n > HIGH_OUTLIER_FRACTION:
            out.append(ReportWarning(
                f"{100.0 * (n - m) / n:.0f}% of the final correspondences are outliers; matching was "
                f"unreliable (poor initial guess, bad time sync or little texture).",
                "warning", "outliers"))  # fmt: skip

    if not data.std:
        out.append(ReportWarning("No uncertainties were computed for this calibration.", "info", "no_uncertainty"))
    else:
        effect = sigma_pixel_effect(cam, data.std, data.covariance)
        sig = report_sigmas(data.std)
        joint = "distortion" in effect
        # With the covariance the distortion is judged jointly (its coefficients are correlated).
        poor = [k for k in ALL_NAMES if effect.get(k, 0.0) > POOR_PX and not (joint and k in DISTORTION_NAMES)]
        parts = [f"{k} (±{_fmt_sigma(k, sig[k])}{UNITS[k] and ' ' + UNITS[k]}, ≈{effect[k]:.1f} px)" for k in poor]
        if joint and effect["distortion"] > POOR_PX:
            parts.append(f"the distortion as a whole (≈{effect['distortion']:.1f} px at the image border)")
        if parts:
            out.append(ReportWarning(
                "Poorly determined: " + ", ".join(parts) + f". A 1σ change of these moves image points by more "
                f"than {POOR_PX:g} px; more frames with varied motion and scene depth would help.",
                "warning", "poorly_determined"))  # fmt: skip

    states = iteration_states(data)
    if len(states) >= 3:
        a, b = states[-2], states[-1]
        step_rot = math.degrees(rotation_angle(b.T_cam_lidar[:3, :3] @ a.T_cam_lidar[:3, :3].T))
        step_t = 100.0 * float(np.linalg.norm(b.T_cam_lidar[:3, 3] - a.T_cam_lidar[:3, 3]))
        sig = report_sigmas(data.std)
        rot_sig = max([sig.get(k, 0.0) for k in ("rx", "ry", "rz")] + [0.02])
        t_sig = max([sig.get(k, 0.0) for k in ("tx", "ty", "tz")] + [0.2])
        if step_rot > rot_sig or step_t > t_sig:
            out.append(ReportWarning(
                f"The last iteration still moved the extrinsic by {step_rot:.3f}° and {step_t:.2f} cm "
                f"(more than 1σ): the solve may not have converged; more iterations may help.",
                "info", "not_converged"))  # fmt: skip
    return out


def all_warnings(data: ReportData) -> list[ReportWarning]:
    """The pipeline's warnings, then the automatic ones whose code the pipeline did not use, most severe first."""
    given = normalize_warnings(data.warnings)
    if data.auto_checks:
        codes = {w.code for w in given if w.code}
        given += [w for w in automatic_warnings(data) if w.code not in codes]
    order = {lvl: i for i, lvl in enumerate(LEVELS)}
    return sorted(given, key=lambda w: order[w.level])  # stable: keeps the given order within a level


# ---------------------------------------------------------------------- number formatting
_DECIMALS = {"fx": 2, "fy": 2, "cx": 2, "cy": 2, "k1": 5, "k2": 5, "p1": 6, "p2": 6, "k3": 5,
             "rx": 3, "ry": 3, "rz": 3, "tx": 2, "ty": 2, "tz": 2}  # fmt: skip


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
