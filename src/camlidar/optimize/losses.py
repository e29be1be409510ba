"""Robust losses of the joint solve, applied to the squared norm s of each 2-D residual.

A correspondence is one observation (as a Ceres residual block of size 2): ρ(s) for its
cost, ρ'(s) its IRLS weight, and the M-estimator efficiency (a, b) that corrects the
covariance for the loss.
"""

from __future__ import annotations

import numpy as np

LOSSES = ("cauchy", "huber", "trivial")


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
