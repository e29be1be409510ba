"""Point-cloud helpers: voxel downsampling, normals, and point-to-plane ICP."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from camlidar.geometry.transforms import make_pose, rotvec_to_matrix


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the first) per voxel."""
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    lin = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]  # 1-D keys: unique is 10x faster
    _, first = np.unique(lin, return_index=True)
    return points[np.sort(first)]


def estimate_normals(points: np.ndarray, k: int = 12, max_flatness: float = 0.05,
                     at: np.ndarray | None = None, tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals by PCA of the k nearest neighbours, and a mask of points on planes.

    ``max_flatness`` bounds the smallest eigenvalue's share of the three: edges, corners and
    vegetation give no reliable plane and are left out. ``at`` (indices into ``points``)
    estimates them at those points only, their neighbours still taken from all points
    (``tree``: a cKDTree of ``points`` already built).
    """
    tree = cKDTree(points) if tree is None else tree
    query = points if at is None else points[at]
    # Each query point's neighbours do not depend on the others: every core, the same result.
    _, nn = tree.query(query, k=min(k, len(points)), workers=-1)
    nb = points[nn]  # (N,k,3)
    c = nb - nb.mean(axis=1, keepdims=True)
    cov = (c.transpose(0, 2, 1) @ c) / nb.shape[1]
    w, normals = smallest_eigenvector_3x3(cov)
    # Planar: the smallest spread small, the middle one not (a single scan ring is a line,
    # whose "normal" is any direction across it).
    flat = (w[:, 0] / np.maximum(w.sum(axis=1), 1e-12) < max_flatness) & (w[:, 1] > 0.05 * w[:, 2])
    return normals, flat


def smallest_eigenvector_3x3(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (N,3), ascending, of symmetric 3x3 matrices (N,3,3), and the unit eigenvector
    (N,3) of the smallest.

    In closed form (the trigonometric solution of the characteristic cubic; the eigenvector as
    the longest cross product of two rows of cov - w0 I), because LAPACK's eigh, one call per
    matrix, was the largest single cost of the normals: on the local maps of the demo drive
    (110-165 k points each) 0.26-0.48 s against 0.10-0.14 s, with the same planar points
    (flat mask identical on 8 maps), normals within 5e-8 rad and eigenvalues within 1e-12 of
    the largest. The eigenvector's sign is arbitrary, as eigh's is: every use squares n.(x - q).
    """
    a00, a11, a22 = cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]
    a01, a02, a12 = cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]
    q = (a00 + a11 + a22) / 3
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt((b00**2 + b11**2 + b22**2 + 2 * (a01**2 + a02**2 + a12**2)) / 6)
    ps = np.where(p > 0, p, 1.0)  # p = 0: three equal eigenvalues, any vector
    det = b00 * (b11 * b22 - a12**2) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    half_det = det / (2 * ps**3)
    phi = np.arccos(np.clip(half_det, -1.0, 1.0)) / 3
    w2 = q + 2 * p * np.cos(phi)
    w0 = q + 2 * p * np.cos(phi + 2 * np.pi / 3)
    w = np.stack([w0, 3 * q - w0 - w2, w2], axis=1)
    m = cov - w0[:, None, None] * np.eye(3)
    cands = np.stack([np.cross(m[:, 0], m[:, 1]), np.cross(m[:, 0], m[:, 2]), np.cross(m[:, 1], m[:, 2])], axis=1)
    best = cands[np.arange(len(cov)), np.argmax(np.einsum("nci,nci->nc", cands, cands), axis=1)]
    norm = np.linalg.norm(best, axis=1, keepdims=True)
    v = np.where(norm > 0, best / np.where(norm > 0, norm, 1.0), np.array([0.0, 0.0, 1.0]))
    return w, v


def point_to_plane_icp(
    source: np.ndarray,
    target: np.ndarray,
    target_normals: np.ndarray,
    init: np.ndarray,
    gates: tuple[float, ...] = (1.0, 0.5, 0.3, 0.2, 0.15, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1),
    scale: float = 0.05,
) -> tuple[np.ndarray, dict]:
    """The pose T (4x4) with target ~ T * source, by Gauss-Newton on point-to-plane distances.

    Cauchy weights of scale ``scale`` metres; one re-association per gate (metres).
    Returns T and statistics (inliers, median residual).
    """
    tree = cKDTree(target)
    T = np.asarray(init, dtype=np.float64).copy()  # noqa: N806
    stats: dict = {}
    for gate in gates:
        p = source @ T[:3, :3].T + T[:3, 3]
        d, j = tree.query(p, distance_upper_bound=gate, workers=-1)
        ok = np.isfinite(d)
        if ok.sum() < 50:
            stats = {"inliers": int(ok.sum()), "failed": True}
            return T, stats
        p, q, n = p[ok], target[j[ok]], target_normals[j[ok]]
        r = np.einsum("ij,ij->i", p - q, n)
        w = 1.0 / (1.0 + (r / scale) ** 2)
        jac = np.concatenate([np.cross(p, n), n], axis=1)  # d r / d (rotvec, t), left perturbation
        h = jac.T @ (jac * w[:, None])
        g = jac.T @ (w * r)
        dx = -np.linalg.solve(h + 1e-9 * np.eye(6), g)
        T = make_pose(rotvec_to_matrix(dx[:3]), dx[3:]) @ T  # noqa: N806
        stats = {"inliers": int(ok.sum()), "median_residual_m": float(np.median(np.abs(r))), "failed": False}
    return T, stats
