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
    cov = np.einsum("nki,nkj->nij", c, c) / nb.shape[1]
    w, v = np.linalg.eigh(cov)
    normals = v[:, :, 0]
    # Planar: the smallest spread small, the middle one not (a single scan ring is a line,
    # whose "normal" is any direction across it).
    flat = (w[:, 0] / np.maximum(w.sum(axis=1), 1e-12) < max_flatness) & (w[:, 1] > 0.05 * w[:, 2])
    return normals, flat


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
