"""Joint robust optimisation of camera intrinsics and LiDAR-to-camera extrinsics (paper §II-B).

Minimises  F = Σ_i w_i ρ(||Π(X_i; K, D, R, t) − u_i||²) + ||(c − c0) / σ_pp||²
over the free parameters, where Π is the full projection (Eqs. 1-5, ``Camera.project``),
ρ a robust loss applied to the *squared norm* of each 2-D residual (one correspondence
is one observation, as in a Ceres residual block of size 2), w_i optional per-match
confidences, and the last term the weak Gaussian prior on the principal point anchored
at its initial value (the paper's "ppp"; ``pp_prior_sigma_px=None`` is its "no ppp").

Solver: a hand-written Levenberg-Marquardt on the iteratively reweighted Gauss-Newton
model (IRLS: weights w_i ρ'(s_i)), with Jacobi column scaling, analytic Jacobians from
``Camera.project_with_jacobians`` and the extrinsic updated on the manifold.

Why this backend (benchmarks/bench_joint.py, 20k correspondences, 15 parameters, 2 cores,
measured 2026-12-13, see benchmarks/results_joint.md): this numpy LM 0.24 s CPU (0.47 s
wall on the shared machine at load 7), scipy.optimize.least_squares (trf, analytic
Jacobian) 2.8 s CPU, pyceres 2.6 with one 2-D residual block per correspondence 73 s CPU;
all three reach the same minimum.
- scipy cannot express the loss: its ``loss="cauchy"`` acts on each residual *component*,
  not on the squared norm of the 2-D residual, so the per-correspondence loss has to be
  folded into the residual (r̃ = sqrt(ρ(s)/s) r, as the benchmark does); its trust region
  then needs ~3x more evaluations and an SVD of the 40k×15 Jacobian per iteration.
- pyceres applies CauchyLoss per block as the paper does, but a Python CostFunction per
  correspondence means 20k Python callbacks per evaluation; one vectorised block would
  apply the loss to the whole block's norm. It would also add a compiled dependency.
- With 15 unknowns the normal equations are 15×15: JᵀWJ is one BLAS product and the
  solve costs microseconds, so a numpy LM is both the simplest and the fastest.

Rotation on the manifold: R is kept as a matrix and updated by left multiplication,
R ← exp([δθ]×) R (δθ in the camera frame), t ← t + δt; exp is Rodrigues' formula, so R
stays orthonormal to rounding without any re-orthonormalisation. The covariance of the
extrinsic is over (δθ, δt) at the solution: rotation in radians about the camera axes,
translation in metres.

Robustness: the solve uses a short graduated scale (graduated non-convexity): it starts at
4x ``loss_scale_px`` (or the median initial residual when smaller) and halves the scale
stage by stage down to ``loss_scale_px``, each stage warm-started from the previous one;
only the last stage defines the result. Measured (benchmarks/results_joint.md §4, 5000
matches, 12 random starts per case; failure = > 0.1° or > 0.5 cm): with 30 % outliers and
a 10 % / 5° / 0.3 m start no schedule fails; with 50 % outliers and 20 % / 20° / 1 m the
plain Cauchy and this schedule never fail; with 60 % outliers and 20 % / 30° / 1.5 m the
plain Cauchy fails 2/12, this schedule 1/12. Starting from the size of the initial
residuals (hundreds of px, the textbook GNC start) was clearly worse (5/12 and 6/12 in the
two hard cases, 3-4x the iterations): at such scales the uniform gross outliers act
almost like inliers and pull the estimate into a wrong basin that the final scale keeps.

Points behind the camera or beyond the lens' valid radius r_max under the current
estimate are left out of that step's normal equations; when a trial step would push a
point of the step's set out, that point is charged the loss of a residual as large as
the image diagonal (as a gross outlier), so leaving the valid region never looks cheap.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from camlidar.data.calibration import Calibration
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import PARAM_NAMES, Camera
from camlidar.geometry.transforms import make_pose, rotvec_to_matrix

EXTRINSIC_NAMES: tuple[str, ...] = ("rx", "ry", "rz", "tx", "ty", "tz")
ALL_NAMES: tuple[str, ...] = PARAM_NAMES + EXTRINSIC_NAMES
_GROUPS = {
    "all": ALL_NAMES,
    "extrinsics": EXTRINSIC_NAMES,
    "intrinsics": PARAM_NAMES,
    "rotation": ("rx", "ry", "rz"),
    "translation": ("tx", "ty", "tz"),
    "focal": ("fx", "fy"),
    "principal_point": ("cx", "cy"),
    "distortion": ("k1", "k2", "p1", "p2", "k3"),
}
LOSSES = ("cauchy", "huber", "trivial")

# A weak prior: a fraction of the image size. On the KITTI-like synthetic problem the
# data alone determine (cx, cy) to 0.27 / 0.15 px with 20k matches (benchmarks), so 10 %
# of the width (≈140 px) moves the estimate by (σ_data/σ_pp)² of the initial offset: far
# below a pixel even for a 10 % wrong start. It matters only when the data are weak
# (a narrow image region: σ_data(cx) ≈ 7-11 px for 3000 matches in a 160×100 px window),
# where it keeps the principal point from sliding along its near-degeneracy with the
# rotation. Callers with a trusted start (SfM) pass a tighter σ.
DEFAULT_PP_PRIOR = "auto"
_PP_PRIOR_FRACTION = 0.10

_GNC_START_FACTOR = 4.0

# χ²(2) quantile at 0.99: a match is an inlier when ||r||² < 9.21 σ̂².
_CHI2_2_99 = 9.2103


# ---------------------------------------------------------------------------- losses
def loss_rho(s: np.ndarray, c: float, kind: str) -> np.ndarray:
    """ρ(s) for squared residual norms s, scale c in pixels (ρ(s) ≈ s for s ≪ c²)."""
    if kind == "trivial":
        return s
    c2 = c * c
    if kind == "cauchy":
        return c2 * np.log1p(s / c2)
    if kind == "huber":
        r = np.sqrt(s)
        return np.where(s <= c2, s, 2.0 * c * r - c2)
    raise ValueError(kind)


def loss_weight(s: np.ndarray, c: float, kind: str) -> np.ndarray:
    """ρ'(s): the IRLS weight of each correspondence."""
    if kind == "trivial":
        return np.ones_like(s)
    c2 = c * c
    if kind == "cauchy":
        return 1.0 / (1.0 + s / c2)
    if kind == "huber":
        return np.where(s <= c2, 1.0, c / np.sqrt(np.maximum(s, c2)))
    raise ValueError(kind)


def loss_efficiency(c: float, sigma: float, kind: str) -> tuple[float, float]:
    """(a, b) of the M-estimator sandwich for isotropic 2-D Gaussian inliers of std σ.

    Estimating equation Σ Jᵀ ρ'(|r|²) r = 0; per coordinate a = E[∂(ρ' r_x)/∂r_x] =
    E[ρ'(s) + 2 ρ''(s) r_x²] and b = E[ρ'(s)² r_x²]; Cov ≈ H⁻¹ (b ΣJᵀJ) H⁻¹ with
    H = a ΣJᵀJ (+ prior). For least squares a = 1, b = σ². Computed by quadrature over
    s ~ σ² χ²(2) (exponential with mean 2σ²), averaging r_x² = s/2 over the angle.
    """
    if kind == "trivial":
        return 1.0, sigma * sigma
    s = np.linspace(0.0, 60.0, 6001) * sigma * sigma  # e^{-30}: the tail is negligible
    pdf = np.exp(-s / (2 * sigma * sigma)) / (2 * sigma * sigma)
    w = loss_weight(s, c, kind)
    eps = 1e-6 * c * c
    dw = (loss_weight(s + eps, c, kind) - loss_weight(np.maximum(s - eps, 0.0), c, kind)) / (
        (s + eps) - np.maximum(s - eps, 0.0)
    )
    a = np.trapezoid((w + dw * s) * pdf, s)  # 2 ρ'' r_x² averaged = ρ'' s
    b = np.trapezoid(w * w * (s / 2.0) * pdf, s)
    return float(a), float(b)


# ---------------------------------------------------------------------------- results
@dataclass
class ConvergenceSummary:
    iterations: int
    initial_cost: float
    final_cost: float
    termination: str
    stages: list[float] = field(default_factory=list)  # Cauchy scales used, px
    time_s: float = 0.0
    sigma_px: float = math.nan  # robust estimate of the inlier noise per coordinate

    def __str__(self) -> str:
        return (
            f"{self.iterations} iterations, cost {self.initial_cost:.4g} -> {self.final_cost:.4g}, "
            f"{self.termination}, σ̂ = {self.sigma_px:.3g} px, {self.time_s:.2f} s"
        )


@dataclass
class JointResult:
    """Outcome of :func:`joint_optimize`.

    ``covariance`` is 15×15 over ALL_NAMES (fx, fy, cx, cy, k1, k2, p1, p2, k3, rx, ry,
    rz, tx, ty, tz; rotation in radians, translation in metres); rows and columns of
    parameters held fixed are zero. ``std`` maps the same names to standard deviations.
    """

    calibration: Calibration
    covariance: np.ndarray
    std: dict[str, float]
    residuals: np.ndarray  # (N,2) predicted − observed pixels at the solution (NaN behind / beyond r_max)
    inliers: np.ndarray  # (N,) bool
    used: np.ndarray  # (N,) bool: in front of the camera and within r_max at the solution
    summary: ConvergenceSummary
    observability: dict[str, Any]
    free: tuple[str, ...]

    def std_human(self) -> dict[str, str]:
        """Standard deviations in report units (px, unitless, degrees, cm)."""
        out: dict[str, str] = {}
        for name in ALL_NAMES:
            s = self.std[name]
            if name in ("fx", "fy", "cx", "cy"):
                out[name] = f"{s:.3g} px"
            elif name in ("rx", "ry", "rz"):
                out[name] = f"{math.degrees(s):.3g}°"
            elif name in ("tx", "ty", "tz"):
                out[name] = f"{100 * s:.3g} cm"
            else:
                out[name] = f"{s:.3g}"
        return out

    def report(self) -> str:
        lines = [f"joint solve: {self.summary}"]
        lines.append(f"  {int(self.used.sum())} used, {int(self.inliers.sum())} inliers of {len(self.used)}")
        human = self.std_human()
        lines.append("  1σ: " + ", ".join(f"{n} ±{human[n]}" for n in ALL_NAMES if n in self.free))
        for w in self.observability.get("warnings", []):
            lines.append(f"  warning: {w}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------- helpers
def _parse_free(free: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    items = [free] if isinstance(free, str) else list(free)
    names: set[str] = set()
    for item in items:
        if item in _GROUPS:
            names.update(_GROUPS[item])
        elif item in ALL_NAMES:
            names.add(item)
        else:
            raise CamlidarError(
                f"unknown free parameter '{item}': use 'all', 'extrinsics', 'intrinsics', "
                f"'rotation', 'translation' or names from {', '.join(ALL_NAMES)}"
            )
    return tuple(n for n in ALL_NAMES if n in names)


@dataclass
class _State:
    p: np.ndarray  # 9 intrinsics
    r: np.ndarray  # 3x3
    t: np.ndarray  # 3

    def camera(self, w: int, h: int) -> Camera:
        return Camera.from_params(self.p, w, h)

    def step(self, delta: np.ndarray, free_idx: np.ndarray) -> _State:
        full = np.zeros(15)
        full[free_idx] = delta
        return _State(self.p + full[:9], rotvec_to_matrix(full[9:12]) @ self.r, self.t + full[12:15])


class _Problem:
    """Residuals and Jacobians of the reprojection problem on a fixed set of points."""

    def __init__(self, x: np.ndarray, uv: np.ndarray, conf: np.ndarray, width: int, height: int):
        self.x = x
        self.uv = uv
        self.conf = conf
        self.w = width
        self.h = height
        self.s_fold = float(width * width + height * height)  # charge for leaving the valid region

    def residuals(self, st: _State, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cam = st.camera(self.w, self.h)
        xc = self.x[idx] @ st.r.T + st.t
        uv, valid = cam.project(xc)
        return uv - self.uv[idx], valid

    def linearize(self, st: _State, idx: np.ndarray, free_idx: np.ndarray):
        cam = st.camera(self.w, self.h)
        q = self.x[idx] @ st.r.T  # R X: the rotation's lever arm for a left perturbation
        xc = q + st.t
        uv, valid, j_x, j_intr = cam.project_with_jacobians(xc)
        n = len(idx)
        jac = np.empty((n, 2, 15))
        jac[:, :, :9] = j_intr
        # d(exp(δθ) q)/dδθ = −[q]×: column k is e_k × q.
        jac[:, :, 9] = -j_x[:, :, 1] * q[:, None, 2] + j_x[:, :, 2] * q[:, None, 1]
        jac[:, :, 10] = j_x[:, :, 0] * q[:, None, 2] - j_x[:, :, 2] * q[:, None, 0]
        jac[:, :, 11] = -j_x[:, :, 0] * q[:, None, 1] + j_x[:, :, 1] * q[:, None, 0]
        jac[:, :, 12:] = j_x
        return uv - self.uv[idx], valid, jac[:, :, free_idx]

    def linearize_t(self, st: _State, free_idx: np.ndarray):
        """As :meth:`linearize` over all points, Jacobian laid out (m, N, 2): one contiguous
        slab per parameter, so JᵀWJ is a single BLAS product (3-4x faster than (N, 2, m))."""
        cam = st.camera(self.w, self.h)
        q = self.x @ st.r.T
        uv, valid, j_x, j_intr = cam.project_with_jacobians(q + st.t)
        jt = np.empty((len(free_idx), len(q), 2))
        for k, col in enumerate(free_idx):
            if col < 9:
                jt[k] = j_intr[:, :, col]
            elif col == 9:
                jt[k] = -j_x[:, :, 1] * q[:, None, 2] + j_x[:, :, 2] * q[:, None, 1]
            elif col == 10:
                jt[k] = j_x[:, :, 0] * q[:, None, 2] - j_x[:, :, 2] * q[:, None, 0]
            elif col == 11:
                jt[k] = -j_x[:, :, 0] * q[:, None, 1] + j_x[:, :, 1] * q[:, None, 0]
            else:
                jt[k] = j_x[:, :, col - 12]
        return uv - self.uv, valid, jt


def _prior_terms(st: _State, c0: np.ndarray | None, sigma: float | None, free_idx: np.ndarray):
    """Residual (2,) and Jacobian (2, m) of the principal-point prior over the free columns."""
    if c0 is None or sigma is None:
        return None, None
    r = (st.p[2:4] - c0) / sigma
    jac = np.zeros((2, len(free_idx)))
    for row, name_idx in ((0, 2), (1, 3)):
        hit = np.nonzero(free_idx == name_idx)[0]
        if hit.size:
            jac[row, hit[0]] = 1.0 / sigma
    return r, jac


def _robust_sigma(s: np.ndarray, min_gate2: float = 0.0) -> tuple[float, np.ndarray]:
    """Noise std per coordinate from squared residual norms s, and the inlier mask.

    Starts from the median of the better half (outliers may be a third or more), then
    alternates a χ²(2) 99 % gate with a truncation-corrected mean: for s ~ σ²χ²(2) cut
    at q σ², E[s | s < qσ²] = 2σ² (1 − (1 + q/2) e^{−q/2}) / (1 − e^{−q/2}).
    """
    if s.size == 0:
        return math.nan, np.zeros(0, dtype=bool)
    srt = np.sort(s)
    half = srt[: max(1, len(srt) // 2)]
    # median of s over a half sample of χ²(2) ≈ σ² · 2 ln(1/(1 − 0.25)) (its 25 % quantile)
    sigma2 = float(np.median(half)) / (2.0 * math.log(1.0 / 0.75)) if half.size else float(srt[0])
    q = _CHI2_2_99
    e = math.exp(-q / 2.0)
    trunc = 2.0 * (1.0 - (1.0 + q / 2.0) * e) / (1.0 - e)
    inl = s <= q * sigma2
    for _ in range(20):
        inl = s <= q * sigma2
        if not inl.any():
            break
        new = float(np.mean(s[inl])) / trunc
        if abs(new - sigma2) <= 1e-6 * sigma2:
            sigma2 = new
            break
        sigma2 = new
    # Noise-free data (simulations) give σ̂ → 0 and residuals at the solver's tolerance, not
    # χ²-distributed: floor σ̂ (finite, tiny covariance) and never call a match within the
    # loss scale an outlier (the loss itself still gives it at least half weight).
    sigma2 = max(sigma2, 1e-24)
    inl = s <= max(q * sigma2, min_gate2)
    return math.sqrt(sigma2), inl


# ---------------------------------------------------------------------------- solver
def _lm_stage(
    prob: _Problem,
    st: _State,
    c: float,
    kind: str,
    free_idx: np.ndarray,
    c0: np.ndarray | None,
    pp_sigma: float | None,
    max_iter: int,
    ftol: float,
    lam: float,
) -> tuple[_State, int, str, float]:
    """Levenberg-Marquardt on the IRLS model at a fixed loss scale c."""
    n_all = len(prob.x)
    all_idx = np.arange(n_all)
    m = len(free_idx)
    term = "max_iterations"
    it = 0
    for it in range(1, max_iter + 1):
        r, valid, jt = prob.linearize_t(st, free_idx)
        if valid.all():
            idx = all_idx
        else:
            idx = np.nonzero(valid)[0]
            if idx.size < 8:
                return st, it, "too few points in front of the camera", lam
            r, jt = r[idx], jt[:, idx]
        s = np.einsum("ij,ij->i", r, r)
        conf = prob.conf[idx]
        cost = float(np.sum(conf * loss_rho(s, c, kind)))
        wts = conf * loss_weight(s, c, kind)
        sw = np.sqrt(wts)
        jt *= sw[None, :, None]
        jw = jt.reshape(m, -1)
        rw = (r * sw[:, None]).ravel()
        a = jw @ jw.T
        # A matrix-vector product through gemm: OpenBLAS' threaded gemv is erratic (3-20 ms
        # here for 15x40k on a loaded 2-core machine), gemm with one column is ~0.1 ms.
        g = (jw @ rw[:, None])[:, 0]
        pr, pj = _prior_terms(st, c0, pp_sigma, free_idx)
        if pr is not None:
            a += pj.T @ pj
            g += pj.T @ pr
            cost += float(pr @ pr)
        # Jacobi scaling: intrinsics span fx ~ 1e3 px to k3 ~ 1e-2, so damping is applied
        # to the column-normalised system (Marquardt's scale-invariant form).
        d = np.sqrt(np.diag(a))
        d[d <= 0] = 1.0
        a_s = a / d[:, None] / d[None, :]
        g_s = g / d
        accepted = False
        for _ in range(12):
            try:
                step_s = -np.linalg.solve(a_s + lam * np.eye(m), g_s)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            delta = step_s / d
            # Model decrease of F: −(2gᵀδ + δᵀAδ); F counts each residual once (no ½).
            pred = -(2.0 * g @ delta + delta @ a @ delta)
            cand = st.step(delta, free_idx)
            r_new, valid_new = prob.residuals(cand, idx)
            s_new = np.einsum("ij,ij->i", r_new, r_new)
            s_new = np.where(valid_new & np.isfinite(s_new), s_new, prob.s_fold)
            cost_new = float(np.sum(conf * loss_rho(s_new, c, kind)))
            pr_new, _ = _prior_terms(cand, c0, pp_sigma, free_idx)
            if pr_new is not None:
                cost_new += float(pr_new @ pr_new)
            if np.isfinite(cost_new) and cost_new < cost:
                accepted = True
                rel = (cost - cost_new) / max(cost, 1e-300)
                ratio = (cost - cost_new) / pred if pred > 0 else 0.0
                lam = max(lam * (0.3 if ratio > 0.75 else 1.0 if ratio > 0.25 else 2.0), 1e-12)
                st = cand
                break
            lam *= 10.0
            if pred <= ftol * cost * 1e-3:
                break
        if not accepted:
            term = "converged (no further decrease)"
            break
        if rel < ftol or pred < ftol * cost:
            term = "converged (relative cost decrease below tolerance)"
            break
    return st, it, term, lam


def _total_cost(prob: _Problem, st: _State, c: float, kind: str, c0, pp_sigma, free_idx) -> float:
    r, valid = prob.residuals(st, np.arange(len(prob.x)))
    s = np.einsum("ij,ij->i", r[valid], r[valid])
    cost = float(np.sum(prob.conf[valid] * loss_rho(s, c, kind)))
    pr, _ = _prior_terms(st, c0, pp_sigma, free_idx)
    return cost + (float(pr @ pr) if pr is not None else 0.0)


def joint_optimize(
    points_lidar: np.ndarray,
    pixels: np.ndarray,
    init: Calibration,
    *,
    weights: np.ndarray | None = None,
    free: str | list[str] | tuple[str, ...] = "all",
    loss: str = "cauchy",
    loss_scale_px: float = 2.0,
    pp_prior_sigma_px: float | str | None = DEFAULT_PP_PRIOR,
    pp_prior_center: np.ndarray | None = None,
    max_iterations: int = 100,
    graduated: bool = True,
    initial_loss_scale_px: float | None = None,
    ftol: float = 1e-10,
) -> JointResult:
    """Jointly refine intrinsics and extrinsics from pixel-point correspondences.

    points_lidar (N,3) in the LiDAR frame, pixels (N,2) observed; ``init`` a complete
    :class:`Calibration`. ``free``: "all", "extrinsics", "intrinsics" or a list of names
    from PARAM_NAMES + ["rotation", "translation"] (also "rx".."tz" and the groups
    "focal", "principal_point", "distortion"); parameters not free stay at ``init``.
    ``weights`` (N,) are confidences in [0, ∞) multiplying the robust weights. ``loss``:
    "cauchy" (paper), "huber" or "trivial"; ``loss_scale_px`` its scale in pixels.
    ``pp_prior_sigma_px``: σ of the Gaussian prior on (cx, cy) around its initial value,
    "auto" = 10 % of the image width, None = no prior. ``pp_prior_center`` anchors the
    prior elsewhere than at ``init`` (the coupled loop keeps it at the first
    initialization, as the paper does, so that it does not follow the estimate from
    iteration to iteration). ``max_iterations`` bounds the LM iterations of all stages
    together. ``graduated`` enables the shrinking loss scale (see module doc).
    """
    t_start = time.perf_counter()
    x = np.asarray(points_lidar, dtype=np.float64)
    uv = np.asarray(pixels, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise CamlidarError(f"points_lidar must have shape (N, 3), got {x.shape}")
    if uv.shape != (x.shape[0], 2):
        raise CamlidarError(f"pixels must have shape ({x.shape[0]}, 2) to match the points, got {uv.shape}")
    if init is None or init.camera is None or init.T_cam_lidar is None:
        raise CamlidarError("the initial calibration needs both a camera and a LiDAR-to-camera transform")
    if loss not in LOSSES:
        raise CamlidarError(f"unknown loss '{loss}': use one of {', '.join(LOSSES)}")
    if not (loss_scale_px > 0 and math.isfinite(loss_scale_px)):
        raise CamlidarError(f"loss_scale_px must be positive, got {loss_scale_px}")
    conf = np.ones(len(x)) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    if conf.shape != (len(x),):
        raise CamlidarError(f"weights must have one value per correspondence ({len(x)}), got {conf.shape}")
    finite = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(uv), axis=1) & np.isfinite(conf)
    if np.any(conf[finite] < 0):
        raise CamlidarError("weights must be non-negative")
    conf = np.where(finite, conf, 0.0)
    x = np.where(finite[:, None], x, 0.0)
    uv = np.where(finite[:, None], uv, 0.0)

    free_names = _parse_free(free)
    if not free_names:
        raise CamlidarError("no free parameters")
    free_idx = np.array([ALL_NAMES.index(n) for n in free_names])
    cam0 = init.camera
    w, h = cam0.width, cam0.height
    if pp_prior_sigma_px == "auto":
        pp_sigma: float | None = _PP_PRIOR_FRACTION * max(w, h)
    elif pp_prior_sigma_px is None:
        pp_sigma = None
    else:
        pp_sigma = float(pp_prior_sigma_px)
        if not pp_sigma > 0:
            raise CamlidarError(f"pp_prior_sigma_px must be positive or None, got {pp_prior_sigma_px}")
    c0 = None
    if pp_sigma is not None:
        if pp_prior_center is None:
            c0 = cam0.params[2:4].copy()
        else:
            c0 = np.asarray(pp_prior_center, dtype=np.float64).ravel()
            if c0.shape != (2,) or not np.all(np.isfinite(c0)):
                raise CamlidarError(f"pp_prior_center must be two finite numbers (cx, cy), got {pp_prior_center!r}")

    prob = _Problem(x, uv, conf, w, h)
    st = _State(cam0.params.copy(), init.T_cam_lidar[:3, :3].copy(), init.T_cam_lidar[:3, 3].copy())
    initial_cost = _total_cost(prob, st, loss_scale_px, loss, c0, pp_sigma, free_idx)

    # Graduated scales: from a few times the final scale down to it (see module doc).
    scales = [loss_scale_px]
    if graduated and loss != "trivial":
        if initial_loss_scale_px is None:
            r, valid = prob.residuals(st, np.arange(len(x)))
            norms = np.linalg.norm(r[valid & (conf > 0)], axis=1)
            start = float(np.median(norms)) if norms.size else loss_scale_px
            start = min(start, _GNC_START_FACTOR * loss_scale_px)
        else:
            start = float(initial_loss_scale_px)
        scales = []
        sc = max(start, loss_scale_px)
        while sc > loss_scale_px * 1.5:
            scales.append(sc)
            sc /= 2.0
        scales.append(loss_scale_px)

    iterations = 0
    lam = 1e-3
    term = "max_iterations"
    for k, sc in enumerate(scales):
        last = k == len(scales) - 1
        budget = max_iterations - iterations
        if budget <= 0:
            term = f"max_iterations (stopped at loss scale {scales[k - 1]:.3g} px, before the final one)"
            break
        st, it, term, lam = _lm_stage(
            prob,
            st,
            sc,
            loss,
            free_idx,
            c0,
            pp_sigma,
            budget if last else min(budget, 15),
            ftol if last else 1e-5,
            lam,
        )
        iterations += it
        lam = max(lam, 1e-4)  # a new scale changes the landscape: do not start over-confident

    # ---------------------------------------------------------------- at the solution
    all_idx = np.arange(len(x))
    r, valid, jac = prob.linearize(st, all_idx, np.arange(15))
    s = np.einsum("ij,ij->i", r, r)
    used = valid & (conf > 0)
    sigma_px, inl_used = _robust_sigma(s[used], loss_scale_px**2 if loss != "trivial" else 0.0)
    inliers = np.zeros(len(x), dtype=bool)
    inliers[np.nonzero(used)[0][inl_used]] = True
    residuals = np.where(valid[:, None], r, np.nan)
    final_cost = _total_cost(prob, st, loss_scale_px, loss, c0, pp_sigma, free_idx)

    cov, info_free = _covariance(jac, r, conf, inliers, free_idx, sigma_px, loss_scale_px, loss, pp_sigma)
    std = {n: float(math.sqrt(max(cov[i, i], 0.0))) for i, n in enumerate(ALL_NAMES)}
    cam = st.camera(w, h)
    calib = Calibration(cam, make_pose(st.r, st.t), dict(init.extras))

    from camlidar.optimize.observability import analyze

    xc = x @ st.r.T + st.t
    observability = analyze(
        info_free,
        cov,
        free_names,
        depths=xc[inliers, 2],
        pixels=uv[inliers],
        camera=cam,
        n_inliers=int(inliers.sum()),
        n_total=len(x),
        std=std,
    )
    summary = ConvergenceSummary(
        iterations=iterations,
        initial_cost=initial_cost,
        final_cost=final_cost,
        termination=term,
        stages=[float(v) for v in scales],
        time_s=time.perf_counter() - t_start,
        sigma_px=sigma_px,
    )
    return JointResult(calib, cov, std, residuals, inliers, used, summary, observability, free_names)


def _covariance(
    jac: np.ndarray,
    r: np.ndarray,
    conf: np.ndarray,
    inliers: np.ndarray,
    free_idx: np.ndarray,
    sigma: float,
    c: float,
    kind: str,
    pp_sigma: float | None,
) -> tuple[np.ndarray, np.ndarray]:
    """15×15 covariance (zeros for fixed parameters) and the free-parameter information.

    (JᵀWJ)⁻¹σ̂² over the inliers with W the confidences, corrected for the efficiency of
    the robust loss by the M-estimator sandwich H⁻¹ (b JᵀW²J) H⁻¹ with H = a JᵀWJ + prior
    (a, b from :func:`loss_efficiency`; for least squares without prior a = 1, b = σ̂²
    and W = 1 this is (JᵀJ)⁻¹σ̂²). It is the covariance of this estimator as defined,
    prior included: the prior enters H only, being fixed information, not noise. The
    returned information matrix (free block) is the inverse of that covariance, used for
    the conditioning analysis.
    """
    m = len(free_idx)
    cov = np.zeros((15, 15))
    if not inliers.any() or not math.isfinite(sigma) or sigma <= 0:
        return np.full((15, 15), np.nan), np.zeros((m, m))
    j = jac[inliers][:, :, free_idx]
    wc = conf[inliers]
    jw = (j * np.sqrt(wc)[:, None, None]).reshape(-1, m)
    jtj = jw.T @ jw
    # Confidences that are not inverse variances enter the score's covariance squared.
    jw2 = (j * wc[:, None, None]).reshape(-1, m)
    jtj2 = jw2.T @ jw2
    a, b = loss_efficiency(c, sigma, kind)
    hess = a * jtj
    if pp_sigma is not None:
        for name_idx in (2, 3):
            hit = np.nonzero(free_idx == name_idx)[0]
            if hit.size:
                hess[hit[0], hit[0]] += 1.0 / pp_sigma**2
    d = np.sqrt(np.diag(hess))
    d[d <= 0] = 1.0
    hs = hess / d[:, None] / d[None, :]
    try:
        hs_inv = np.linalg.inv(hs)
    except np.linalg.LinAlgError:
        hs_inv = np.linalg.pinv(hs)
    h_inv = hs_inv / d[:, None] / d[None, :]
    # The prior is exact information, not noise: it enters H only, not the middle term.
    cov_free = h_inv @ (b * jtj2) @ h_inv
    cov_free = 0.5 * (cov_free + cov_free.T)
    cov[np.ix_(free_idx, free_idx)] = cov_free
    try:
        info = np.linalg.inv(cov_free)
    except np.linalg.LinAlgError:
        info = np.linalg.pinv(cov_free)
    return cov, 0.5 * (info + info.T)
