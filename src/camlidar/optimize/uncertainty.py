"""The joint solve's statistics at its solution: the inlier noise, the inliers and the covariance."""

from __future__ import annotations

import math

import numpy as np

from camlidar.optimize.losses import loss_efficiency

# χ²(2) quantile at 0.99: a match is an inlier when ||r||² < 9.21 σ̂².
_CHI2_2_99 = 9.2103


def robust_sigma(s: np.ndarray, min_gate2: float = 0.0) -> tuple[float, np.ndarray]:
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


def covariance(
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
