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
from typing import Any, NamedTuple

import numpy as np

from camlidar.data.calibration import Calibration
from camlidar.errors import CamlidarError
from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import make_pose
from camlidar.optimize.losses import LOSSES
from camlidar.optimize.observability import analyze
from camlidar.optimize.residuals import Problem, State, total_cost
from camlidar.optimize.solver import lm_stage
from camlidar.optimize.uncertainty import covariance, robust_sigma
from camlidar.params import ALL, GROUPS, PINHOLE, ROTATION, TRANSLATION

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

    ``covariance`` is 15×15 over :data:`camlidar.params.ALL` (fx, fy, cx, cy, k1, k2, p1, p2, k3, rx, ry,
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
        for name in ALL:
            s = self.std[name]
            if name in PINHOLE:
                out[name] = f"{s:.3g} px"
            elif name in ROTATION:
                out[name] = f"{math.degrees(s):.3g}°"
            elif name in TRANSLATION:
                out[name] = f"{100 * s:.3g} cm"
            else:
                out[name] = f"{s:.3g}"
        return out

    def report(self) -> str:
        lines = [f"joint solve: {self.summary}"]
        lines.append(f"  {int(self.used.sum())} used, {int(self.inliers.sum())} inliers of {len(self.used)}")
        human = self.std_human()
        lines.append("  1σ: " + ", ".join(f"{n} ±{human[n]}" for n in ALL if n in self.free))
        for w in self.observability.get("warnings", []):
            lines.append(f"  warning: {w}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------- helpers
def _parse_free(free: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    items = [free] if isinstance(free, str) else list(free)
    names: set[str] = set()
    for item in items:
        if item in GROUPS:
            names.update(GROUPS[item])
        elif item in ALL:
            names.add(item)
        else:
            raise CamlidarError(
                f"unknown free parameter '{item}': use 'all', 'extrinsics', 'intrinsics', "
                f"'rotation', 'translation' or names from {', '.join(ALL)}"
            )
    return tuple(n for n in ALL if n in names)


def _checked_inputs(
    points_lidar: np.ndarray, pixels: np.ndarray, init: Calibration, weights: np.ndarray | None, loss: str,
    loss_scale_px: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points, pixels, confidences) as float arrays; non-finite correspondences get zero weight."""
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
    return x, uv, conf


def _pp_prior(
    pp_prior_sigma_px: float | str | None, pp_prior_center: np.ndarray | None, cam0: Camera
) -> tuple[float | None, np.ndarray | None]:
    """σ (px) and centre (cx, cy) of the principal-point prior; (None, None) without one."""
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
    return pp_sigma, c0


def _loss_scales(prob: Problem, st: State, loss: str, loss_scale_px: float, graduated: bool,
                 initial_loss_scale_px: float | None) -> list[float]:
    """Graduated scales: from a few times the final scale down to it (see module doc)."""
    scales = [loss_scale_px]
    if graduated and loss != "trivial":
        if initial_loss_scale_px is None:
            r, valid = prob.residuals(st, np.arange(len(prob.x)))
            norms = np.linalg.norm(r[valid & (prob.conf > 0)], axis=1)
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
    return scales


def _solve_graduated(prob: Problem, st: State, scales: list[float], loss: str, free_idx: np.ndarray,
                     c0: np.ndarray | None, pp_sigma: float | None, max_iterations: int, ftol: float
                     ) -> tuple[State, int, str]:
    """One LM stage per loss scale, each warm-started from the last; returns (state, iterations, termination)."""
    iterations = 0
    lam = 1e-3
    if max_iterations <= 0:
        return st, 0, "not solved: evaluated at the given calibration"
    term = "max_iterations"
    for k, sc in enumerate(scales):
        last = k == len(scales) - 1
        budget = max_iterations - iterations
        if budget <= 0:
            term = f"max_iterations (stopped at loss scale {scales[k - 1]:.3g} px, before the final one)"
            break
        st, it, term, lam = lm_stage(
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
    return st, iterations, term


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
    from :data:`camlidar.params.ALL` and groups from :data:`camlidar.params.GROUPS`
    ("rotation", "translation", "focal", "principal_point", "distortion", ...); parameters
    not free stay at ``init``.
    ``weights`` (N,) are confidences in [0, ∞) multiplying the robust weights. ``loss``:
    "cauchy" (paper), "huber" or "trivial"; ``loss_scale_px`` its scale in pixels.
    ``pp_prior_sigma_px``: σ of the Gaussian prior on (cx, cy) around its initial value,
    "auto" = 10 % of the image width, None = no prior. ``pp_prior_center`` anchors the
    prior elsewhere than at ``init`` (the coupled loop keeps it at the first
    initialization, as the paper does, so that it does not follow the estimate from
    iteration to iteration). ``max_iterations`` bounds the LM iterations of all stages
    together (0: no step; the residuals, inliers and covariance of ``init`` itself under these
    correspondences). ``graduated`` enables the shrinking loss scale (see module doc).
    """
    t_start = time.perf_counter()
    x, uv, conf = _checked_inputs(points_lidar, pixels, init, weights, loss, loss_scale_px)
    free_names = _parse_free(free)
    if not free_names:
        raise CamlidarError("no free parameters")
    free_idx = np.array([ALL.index(n) for n in free_names])
    cam0 = init.camera
    pp_sigma, c0 = _pp_prior(pp_prior_sigma_px, pp_prior_center, cam0)

    prob = Problem(x, uv, conf, cam0.width, cam0.height)
    st = State(cam0.params.copy(), init.T_cam_lidar[:3, :3].copy(), init.T_cam_lidar[:3, 3].copy())
    initial_cost = total_cost(prob, st, loss_scale_px, loss, c0, pp_sigma, free_idx)
    scales = _loss_scales(prob, st, loss, loss_scale_px, graduated, initial_loss_scale_px)
    st, iterations, term = _solve_graduated(prob, st, scales, loss, free_idx, c0, pp_sigma, max_iterations, ftol)
    sol = _at_solution(prob, st, init, free_names, free_idx, loss, loss_scale_px, pp_sigma)
    summary = ConvergenceSummary(
        iterations=iterations,
        initial_cost=initial_cost,
        final_cost=total_cost(prob, st, loss_scale_px, loss, c0, pp_sigma, free_idx),
        termination=term,
        stages=[float(v) for v in scales],
        time_s=time.perf_counter() - t_start,
        sigma_px=sol.sigma_px,
    )
    return JointResult(sol.calibration, sol.covariance, sol.std, sol.residuals, sol.inliers, sol.used, summary,
                       sol.observability, free_names)


class _Solution(NamedTuple):
    calibration: Calibration
    covariance: np.ndarray
    std: dict[str, float]
    residuals: np.ndarray
    inliers: np.ndarray
    used: np.ndarray
    sigma_px: float
    observability: dict[str, Any]


def _at_solution(prob: Problem, st: State, init: Calibration, free_names: tuple[str, ...], free_idx: np.ndarray,
                 loss: str, loss_scale_px: float, pp_sigma: float | None) -> _Solution:
    """Residuals, inliers, noise, covariance and observability at the final state."""
    x, uv, conf = prob.x, prob.uv, prob.conf
    r, valid, jac = prob.linearize(st, np.arange(len(x)), np.arange(15))
    s = np.einsum("ij,ij->i", r, r)
    used = valid & (conf > 0)
    sigma_px, inl_used = robust_sigma(s[used], loss_scale_px**2 if loss != "trivial" else 0.0)
    inliers = np.zeros(len(x), dtype=bool)
    inliers[np.nonzero(used)[0][inl_used]] = True
    residuals = np.where(valid[:, None], r, np.nan)
    cov, info_free = covariance(jac, r, conf, inliers, free_idx, sigma_px, loss_scale_px, loss, pp_sigma)
    std = {n: float(math.sqrt(max(cov[i, i], 0.0))) for i, n in enumerate(ALL)}
    cam = st.camera(prob.w, prob.h)
    calib = Calibration(cam, make_pose(st.r, st.t), dict(init.extras))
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
    return _Solution(calib, cov, std, residuals, inliers, used, sigma_px, observability)
