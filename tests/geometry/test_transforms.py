"""Rotation conversions, poses, interpolation and perturbation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camlidar.geometry import transforms as tf


def random_rotvecs(rng: np.random.Generator, n: int, max_angle: float = math.pi) -> np.ndarray:
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * rng.uniform(0, max_angle, (n, 1))


def test_conversions_match_scipy():
    rng = np.random.default_rng(0)
    for rv in random_rotvecs(rng, 300):
        r = tf.rotvec_to_matrix(rv)
        ref = Rotation.from_rotvec(rv).as_matrix()
        assert np.abs(r - ref).max() < 1e-13
        q = tf.matrix_to_quat(r)
        qs = Rotation.from_matrix(ref).as_quat()  # x, y, z, w
        qs = np.array([qs[3], *qs[:3]])
        qs = qs if qs[0] >= 0 else -qs
        assert np.abs(q - qs).max() < 1e-12
        assert np.abs(tf.quat_to_matrix(q) - r).max() < 1e-13


def test_round_trips():
    rng = np.random.default_rng(1)
    for rv in random_rotvecs(rng, 300, max_angle=math.pi - 1e-6):
        r = tf.rotvec_to_matrix(rv)
        assert np.abs(tf.matrix_to_rotvec(r) - rv).max() < 1e-9
        assert np.abs(tf.quat_to_rotvec(tf.rotvec_to_quat(rv)) - rv).max() < 1e-12
        q = tf.rotvec_to_quat(rv)
        assert np.abs(tf.matrix_to_quat(tf.quat_to_matrix(q)) - q).max() < 1e-12
        assert tf.rotation_angle(r) == pytest.approx(np.linalg.norm(rv), abs=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-15, 1e-12, 1e-9, 1e-7, 1e-5])
def test_stable_near_zero(angle):
    rv = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]) * angle
    r = tf.rotvec_to_matrix(rv)
    assert np.abs(r - Rotation.from_rotvec(rv).as_matrix()).max() < 1e-15
    assert np.abs(r @ r.T - np.eye(3)).max() < 1e-15
    back = tf.matrix_to_rotvec(r)
    assert np.abs(back - rv).max() <= max(1e-16, 1e-9 * angle)
    assert tf.rotation_angle(r) == pytest.approx(angle, abs=1e-16, rel=1e-8)
    assert np.abs(tf.quat_to_rotvec(tf.rotvec_to_quat(rv)) - rv).max() <= 1e-20 + 1e-12 * angle


@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-9, 1e-6, 1e-3])
def test_stable_near_pi(eps):
    axis = np.array([0.2, 0.9, -0.4]) / np.linalg.norm([0.2, 0.9, -0.4])
    rv = axis * (math.pi - eps)
    r = tf.rotvec_to_matrix(rv)
    assert np.abs(r - Rotation.from_rotvec(rv).as_matrix()).max() < 1e-14
    assert tf.rotation_angle(r) == pytest.approx(math.pi - eps, abs=1e-7)
    back = tf.matrix_to_rotvec(r)
    # At exactly pi, +axis and -axis are the same rotation.
    assert np.abs(tf.rotvec_to_matrix(back) - r).max() < 1e-12
    assert np.linalg.norm(back) == pytest.approx(math.pi - eps, abs=1e-7)
    q = tf.matrix_to_quat(r)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15


def test_pose_algebra():
    rng = np.random.default_rng(2)
    a = tf.pose_from_rotvec(random_rotvecs(rng, 1)[0], rng.normal(size=3))
    b = tf.pose_from_rotvec(random_rotvecs(rng, 1)[0], rng.normal(size=3))
    assert np.abs(tf.invert(a) @ a - np.eye(4)).max() < 1e-14
    assert np.abs(tf.compose(a, b) - a @ b).max() < 1e-15
    assert np.abs(tf.compose() - np.eye(4)).max() == 0
    pts = rng.normal(size=(10, 3))
    assert np.abs(tf.transform_points(a, tf.transform_points(b, pts)) - tf.transform_points(a @ b, pts)).max() < 1e-13
    ref = (np.c_[pts, np.ones(10)] @ a.T)[:, :3]
    assert np.abs(tf.transform_points(a, pts) - ref).max() < 1e-14
    assert np.abs(tf.skew([1, 2, 3]) @ np.array([4, 5, 6]) - np.cross([1, 2, 3], [4, 5, 6])).max() == 0


def test_orthonormalize():
    rng = np.random.default_rng(3)
    r = tf.rotvec_to_matrix(random_rotvecs(rng, 1)[0])
    noisy = np.round(r, 6)  # like KITTI's text files
    o = tf.orthonormalize(noisy)
    assert np.abs(o @ o.T - np.eye(3)).max() < 1e-15
    assert np.linalg.det(o) == pytest.approx(1.0, abs=1e-15)
    assert np.abs(o - r).max() < 2e-6


def test_slerp():
    rng = np.random.default_rng(4)
    for rv in random_rotvecs(rng, 50, max_angle=3.0):
        q0 = tf.rotvec_to_quat(np.zeros(3))
        q1 = tf.rotvec_to_quat(rv)
        for a in (0.0, 0.25, 0.5, 1.0):
            q = tf.slerp(q0, q1, a)
            assert abs(np.linalg.norm(q) - 1) < 1e-12
            # From the identity, slerp scales the rotation vector. (Below ~3.6 degrees it falls
            # back to a normalised lerp, exact to ~1e-6 there.)
            tol = 1e-12 if np.linalg.norm(rv) > 0.07 else 1e-6
            assert np.abs(tf.quat_to_matrix(q) - tf.rotvec_to_matrix(a * rv)).max() < tol
    # Takes the short way: q and -q are the same rotation.
    q1 = tf.rotvec_to_quat(np.array([0, 0, 0.4]))
    q = tf.slerp(np.array([1.0, 0, 0, 0]), -q1, 0.5)
    assert tf.rotation_angle(tf.quat_to_matrix(q)) == pytest.approx(0.2, abs=1e-12)


def test_interpolate_poses():
    t0 = tf.pose_from_rotvec(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0]))
    t1 = tf.pose_from_rotvec(np.array([0.0, 0.2, 0.0]), np.array([2.0, 0.0, -1.0]))
    t2 = tf.pose_from_rotvec(np.array([0.0, 0.2, 0.1]), np.array([3.0, 1.0, -1.0]))
    mid = tf.interpolate_pose(t0, t1, 0.5)
    assert np.abs(mid[:3, 3] - [1.0, 0.0, -0.5]).max() < 1e-15
    assert np.abs(tf.matrix_to_rotvec(mid[:3, :3]) - [0, 0.1, 0]).max() < 1e-12
    times = np.array([10.0, 11.0, 13.0])
    poses = np.stack([t0, t1, t2])
    out = tf.interpolate_poses(times, poses, np.array([9.0, 10.0, 10.25, 11.0, 12.0, 13.0, 20.0]))
    assert np.abs(out[0] - t0).max() == 0 and np.abs(out[-1] - t2).max() == 0  # clamped
    assert np.abs(out[1] - t0).max() < 1e-15
    assert np.abs(out[3] - t1).max() < 1e-12
    assert np.abs(out[5] - t2).max() < 1e-12
    assert np.abs(out[2][:3, 3] - [0.5, 0, -0.25]).max() < 1e-15
    assert np.abs(out[4] - tf.interpolate_pose(t1, t2, 0.5)).max() < 1e-15


def test_perturb_pose_ranges():
    rng = np.random.default_rng(5)
    base = tf.pose_from_rotvec(np.array([0.3, -1.0, 2.0]), np.array([0.1, -0.2, 0.3]))
    rot, trans = np.radians(2.0), 0.1
    drv_all, dt_all = [], []
    for _ in range(2000):
        p = tf.perturb_pose(base, rot, trans, rng)
        assert np.abs(p[:3, :3] @ p[:3, :3].T - np.eye(3)).max() < 1e-14
        assert np.array_equal(p[3], [0, 0, 0, 1])
        drv_all.append(tf.matrix_to_rotvec(p[:3, :3] @ base[:3, :3].T))  # left perturbation
        dt_all.append(p[:3, 3] - base[:3, 3])
    drv, dt = np.array(drv_all), np.array(dt_all)
    assert np.abs(drv).max() <= rot + 1e-12 and np.abs(dt).max() <= trans + 1e-12
    # Uniform per axis: reaches close to the bounds, centred, variance (2a)^2/12.
    assert np.abs(drv).max(axis=0).min() > 0.98 * rot
    assert np.abs(dt).max(axis=0).min() > 0.98 * trans
    assert np.abs(dt.mean(axis=0)).max() < 0.01
    assert np.std(dt, axis=0) == pytest.approx(np.full(3, trans / math.sqrt(3)), rel=0.08)
    # Per-axis bounds and reproducibility.
    a = tf.perturb_pose(base, np.array([0.0, 0.0, 0.1]), np.array([0.0, 1.0, 0.0]), np.random.default_rng(7))
    b = tf.perturb_pose(base, np.array([0.0, 0.0, 0.1]), np.array([0.0, 1.0, 0.0]), np.random.default_rng(7))
    assert np.array_equal(a, b)
    d = tf.matrix_to_rotvec(a[:3, :3] @ base[:3, :3].T)
    assert abs(d[0]) < 1e-12 and abs(d[1]) < 1e-12
    assert (a[:3, 3] - base[:3, 3])[[0, 2]].tolist() == [0.0, 0.0]


def test_skew_of_rows_is_the_cross_product_of_each():
    rng = np.random.default_rng(4)
    v, w = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    assert np.allclose(np.einsum("nij,nj->ni", tf.skew(v), w), np.cross(v, w))
    assert np.allclose(tf.skew(v[0]) @ w[0], np.cross(v[0], w[0]))
