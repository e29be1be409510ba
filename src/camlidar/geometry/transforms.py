"""Rigid transforms as plain numpy arrays.

Rotations are 3x3 matrices, rotation vectors (axis * angle, radians) or unit
quaternions in (w, x, y, z) order; poses are 4x4 homogeneous matrices.
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]x of a 3-vector (3,3), or of each row of (N,3) -> (N,3,3)."""
    v = np.asarray(v, dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)


def rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, with a Taylor series near zero for stability."""
    rv = np.asarray(rv, dtype=np.float64)
    theta = float(np.linalg.norm(rv))
    k = skew(rv)
    if theta < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    a = np.sin(theta) / theta
    b = (1.0 - np.cos(theta)) / theta**2
    return np.eye(3) + a * k + b * k @ k


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    r = np.asarray(r, dtype=np.float64)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = np.array([(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s])
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = np.array([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = np.array([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    n = float(np.linalg.norm(q[1:]))
    if n < 1e-12:
        return 2.0 * q[1:]
    # atan2 keeps the angle accurate near 0 and near pi, unlike acos(w).
    return q[1:] / n * (2.0 * np.arctan2(n, q[0]))


def rotvec_to_quat(rv: np.ndarray) -> np.ndarray:
    rv = np.asarray(rv, dtype=np.float64)
    theta = float(np.linalg.norm(rv))
    if theta < 1e-12:
        q = np.array([1.0, *(0.5 * rv)])
        return q / np.linalg.norm(q)
    axis = rv / theta
    return np.array([np.cos(theta / 2), *(np.sin(theta / 2) * axis)])


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    return quat_to_rotvec(matrix_to_quat(r))


def rotation_angle(r: np.ndarray) -> float:
    """Shortest-arc angle of a rotation matrix in radians, stable near zero."""
    q = matrix_to_quat(r)
    return float(2.0 * np.arctan2(np.linalg.norm(q[1:]), abs(q[0])))


def make_pose(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    t4 = np.eye(4)
    t4[:3, :3] = r
    t4[:3, 3] = np.asarray(t, dtype=np.float64).ravel()
    return t4


def invert(t4: np.ndarray) -> np.ndarray:
    r = t4[:3, :3]
    return make_pose(r.T, -r.T @ t4[:3, 3])


def compose(*poses: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    for p in poses:
        out = out @ p
    return out


def transform_points(t4: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 pose to (N,3) points."""
    return np.asarray(points, dtype=np.float64) @ t4[:3, :3].T + t4[:3, 3]


def orthonormalize(r: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD), for matrices read from text files."""
    u, _, vt = np.linalg.svd(r)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1 = -q1
        dot = -dot
    if dot > 0.9995:
        q = q0 + alpha * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    return (np.sin((1 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)


def interpolate_pose(t0: np.ndarray, t1: np.ndarray, alpha: float) -> np.ndarray:
    """Pose between t0 (alpha=0) and t1 (alpha=1): slerp of rotation, lerp of position."""
    q = slerp(matrix_to_quat(t0[:3, :3]), matrix_to_quat(t1[:3, :3]), alpha)
    p = (1 - alpha) * t0[:3, 3] + alpha * t1[:3, 3]
    return make_pose(quat_to_matrix(q), p)


def interpolate_poses(times: np.ndarray, poses: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Poses (M,4,4) at sorted ``times`` interpolated at ``query`` (K,), clamped at the ends."""
    times = np.asarray(times, dtype=np.float64)
    out = np.empty((len(query), 4, 4))
    for i, tq in enumerate(np.asarray(query, dtype=np.float64)):
        j = int(np.searchsorted(times, tq))
        if j <= 0:
            out[i] = poses[0]
        elif j >= len(times):
            out[i] = poses[-1]
        else:
            a = (tq - times[j - 1]) / (times[j] - times[j - 1])
            out[i] = interpolate_pose(poses[j - 1], poses[j], a)
    return out


def perturb_pose(
    t4: np.ndarray,
    rot_rad: np.ndarray | float,
    trans_m: np.ndarray | float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Random perturbation on the manifold: uniform per axis in [-rot, rot] and [-trans, trans].

    The rotation noise is applied on the left (in the target frame), the translation is
    added, so ``T' = [exp(dθ) R | t + dt]``.
    """
    drv = rng.uniform(-1.0, 1.0, 3) * np.broadcast_to(np.asarray(rot_rad, dtype=np.float64), 3)
    dt = rng.uniform(-1.0, 1.0, 3) * np.broadcast_to(np.asarray(trans_m, dtype=np.float64), 3)
    return make_pose(rotvec_to_matrix(drv) @ t4[:3, :3], t4[:3, 3] + dt)


def pose_from_rotvec(rv: np.ndarray, t: np.ndarray) -> np.ndarray:
    return make_pose(rotvec_to_matrix(rv), t)
