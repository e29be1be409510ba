"""Residuals and Jacobians of the joint solve's reprojection problem, and its principal-point prior.

The state is the nine intrinsics (:data:`camlidar.params.INTRINSICS`), R and t of
T_cam_lidar; a step perturbs R on the left (exp([δθ]×) R, δθ in the camera frame) and adds
to the rest, over the 15 parameters in :data:`camlidar.params.ALL` order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from camlidar.geometry.camera import Camera
from camlidar.geometry.transforms import rotvec_to_matrix
from camlidar.optimize.losses import loss_rho


@dataclass
class State:
    p: np.ndarray  # 9 intrinsics
    r: np.ndarray  # 3x3
    t: np.ndarray  # 3

    def camera(self, w: int, h: int) -> Camera:
        return Camera.from_params(self.p, w, h)

    def step(self, delta: np.ndarray, free_idx: np.ndarray) -> State:
        full = np.zeros(15)
        full[free_idx] = delta
        return State(self.p + full[:9], rotvec_to_matrix(full[9:12]) @ self.r, self.t + full[12:15])


class Problem:
    """Residuals and Jacobians of the reprojection problem on a fixed set of points."""

    def __init__(self, x: np.ndarray, uv: np.ndarray, conf: np.ndarray, width: int, height: int):
        self.x = x
        self.uv = uv
        self.conf = conf
        self.w = width
        self.h = height
        self.s_fold = float(width * width + height * height)  # charge for leaving the valid region

    def residuals(self, st: State, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cam = st.camera(self.w, self.h)
        xc = self.x[idx] @ st.r.T + st.t
        uv, valid = cam.project(xc)
        return uv - self.uv[idx], valid

    def linearize(self, st: State, idx: np.ndarray, free_idx: np.ndarray):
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

    def linearize_t(self, st: State, free_idx: np.ndarray):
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


def prior_terms(st: State, c0: np.ndarray | None, sigma: float | None, free_idx: np.ndarray):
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


def total_cost(prob: Problem, st: State, c: float, kind: str, c0, pp_sigma, free_idx) -> float:
    r, valid = prob.residuals(st, np.arange(len(prob.x)))
    s = np.einsum("ij,ij->i", r[valid], r[valid])
    cost = float(np.sum(prob.conf[valid] * loss_rho(s, c, kind)))
    pr, _ = prior_terms(st, c0, pp_sigma, free_idx)
    return cost + (float(pr @ pr) if pr is not None else 0.0)
