"""Normals: the closed-form 3x3 eigen-solution against LAPACK, and planes found as planes."""

import numpy as np

from camlidar.geometry.pointcloud import estimate_normals, smallest_eigenvector_3x3


def test_closed_form_eigen_matches_eigh():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5000, 3, 3)) * rng.uniform(0.01, 10.0, size=(5000, 1, 3))
    cov = a @ a.transpose(0, 2, 1)  # symmetric, positive semi-definite, widely spread eigenvalues
    w, v = smallest_eigenvector_3x3(cov)
    w_ref, v_ref = np.linalg.eigh(cov)
    scale = w_ref[:, 2:3]
    np.testing.assert_allclose(w / scale, w_ref / scale, atol=1e-9)
    separated = (w_ref[:, 1] - w_ref[:, 0]) > 1e-3 * w_ref[:, 2]
    cos = np.abs(np.einsum("ij,ij->i", v, v_ref[:, :, 0]))
    assert separated.mean() > 0.9
    assert np.all(cos[separated] > 1 - 1e-9)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)


def test_degenerate_matrices_give_finite_answers():
    cov = np.stack([np.zeros((3, 3)), np.eye(3), np.diag([0.0, 0.0, 1.0])])
    w, v = smallest_eigenvector_3x3(cov)
    assert np.all(np.isfinite(w)) and np.all(np.isfinite(v))
    np.testing.assert_allclose(w[1], [1.0, 1.0, 1.0], atol=1e-12)


def test_normals_of_two_planes():
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(0, 10, 3000), rng.uniform(0, 10, 3000), rng.normal(0, 0.002, 3000)])
    wall = np.column_stack([rng.normal(20, 0.002, 3000), rng.uniform(0, 10, 3000), rng.uniform(0, 10, 3000)])
    normals, flat = estimate_normals(np.concatenate([floor, wall]))
    assert flat.mean() > 0.95
    assert np.all(np.abs(normals[:3000][flat[:3000], 2]) > 0.99)
    assert np.all(np.abs(normals[3000:][flat[3000:], 0]) > 0.99)
