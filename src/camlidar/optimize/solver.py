"""Levenberg-Marquardt on the iteratively reweighted Gauss-Newton model, at one loss scale.

Jacobi column scaling (the intrinsics span fx ~ 1e3 px to k3 ~ 1e-2), analytic Jacobians
laid out one slab per parameter, the extrinsic stepped on the manifold
(:meth:`camlidar.optimize.residuals.State.step`). See :mod:`camlidar.optimize.joint` for
the graduated schedule of scales around it and the measurements behind this backend.
"""

from __future__ import annotations

import numpy as np

from camlidar.optimize.losses import loss_rho, loss_weight
from camlidar.optimize.residuals import Problem, State, prior_terms


def lm_stage(
    prob: Problem,
    st: State,
    c: float,
    kind: str,
    free_idx: np.ndarray,
    c0: np.ndarray | None,
    pp_sigma: float | None,
    max_iter: int,
    ftol: float,
    lam: float,
) -> tuple[State, int, str, float]:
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
        conf = prob.conf[idx]
        cost, a, g = _normal_equations(st, r, jt, conf, c, kind, free_idx, c0, pp_sigma)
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
            pr_new, _ = prior_terms(cand, c0, pp_sigma, free_idx)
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


def _normal_equations(st: State, r: np.ndarray, jt: np.ndarray, conf: np.ndarray, c: float, kind: str,
                      free_idx: np.ndarray, c0: np.ndarray | None, pp_sigma: float | None
                      ) -> tuple[float, np.ndarray, np.ndarray]:
    """Robust cost, JᵀWJ and JᵀWr of the IRLS model at ``st`` (prior included); ``jt`` (m, N, 2) is
    weighted in place."""
    m = len(free_idx)
    s = np.einsum("ij,ij->i", r, r)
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
    pr, pj = prior_terms(st, c0, pp_sigma, free_idx)
    if pr is not None:
        a += pj.T @ pj
        g += pj.T @ pr
        cost += float(pr @ pr)
    return cost, a, g
