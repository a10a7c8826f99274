"""Rotation matrix convention and the analytic partials of the collinearity equations."""
import numpy as np
import pytest

from triplet_at.core.geometry import (angles_from_matrix, collinearity, project, rotation_matrix,
                           rotation_matrix_derivatives)


def _rx(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0], [0, c, s], [0, -s, c]])


def _ry(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])


def test_sequential_rotations_about_x_then_y_then_z():
    o, p, k = 0.1, -0.2, 2.5
    np.testing.assert_allclose(rotation_matrix(np.array([o, p, k])), _rz(k) @ _ry(p) @ _rx(o), atol=1e-15)


def test_vertical_photo_projects_like_a_pinhole():
    # camera 1000 m above the origin, no rotation: x = c X / H, y = c Y / H (photo axes along ground axes)
    xy = project(np.array([100.0, -50.0, 0.0]), np.array([0.0, 0.0, 1000.0]), np.zeros(3), 150.0)
    np.testing.assert_allclose(xy, [15.0, -7.5])
    # kappa = +90 deg turns the photo x axis towards ground +Y
    xy = project(np.array([100.0, 0.0, 0.0]), np.array([0.0, 0.0, 1000.0]), np.array([0, 0, np.pi / 2]), 150.0)
    np.testing.assert_allclose(xy, [0.0, -15.0], atol=1e-12)


def test_angles_round_trip():
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.uniform(-1, 1, 200), rng.uniform(-1.5, 1.5, 200), rng.uniform(-np.pi, np.pi, 200)])
    np.testing.assert_allclose(angles_from_matrix(rotation_matrix(a)), a, atol=1e-12)


def test_rotation_derivatives_against_central_differences():
    rng = np.random.default_rng(1)
    a = rng.normal(0, 0.7, (20, 3))
    d = rotation_matrix_derivatives(a)
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (rotation_matrix(a + e) - rotation_matrix(a - e)) / (2 * h)
        np.testing.assert_allclose(d[:, i], fd, atol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_collinearity_partials_against_central_differences(seed):
    rng = np.random.default_rng(seed)
    n = 50
    ang = np.column_stack([rng.normal(0, 0.05, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    C = rng.normal(0, 50, (n, 3)) + [0, 0, 1500]
    P = rng.normal(0, 500, (n, 3))
    c = rng.uniform(80, 300, n)
    xy, d_ang, d_cen, d_pt, w = collinearity(P, C, ang, c)
    np.testing.assert_allclose(xy, project(P, C, ang, c), atol=1e-12)
    assert (w < 0).all()
    for i in range(3):
        for name, jac, step in (("angle", d_ang, 1e-7), ("centre", d_cen, 1e-4), ("point", d_pt, 1e-4)):
            e = np.zeros(3)
            e[i] = step
            plus = {"angle": (P, C, ang + e), "centre": (P, C + e, ang), "point": (P + e, C, ang)}[name]
            minus = {"angle": (P, C, ang - e), "centre": (P, C - e, ang), "point": (P - e, C, ang)}[name]
            fd = (project(*plus, c) - project(*minus, c)) / (2 * step)
            np.testing.assert_allclose(jac[..., i], fd, rtol=1e-6, atol=1e-7, err_msg=f"{name} {i}")
    np.testing.assert_allclose(d_pt, -d_cen)


def test_rotation_derivatives_keep_the_shape_of_the_angles():
    rng = np.random.default_rng(2)
    a = rng.normal(0, 0.7, (2, 5, 3))
    d = rotation_matrix_derivatives(a)
    assert d.shape == (2, 5, 3, 3, 3)
    np.testing.assert_allclose(rotation_matrix_derivatives(a[1, 3]), d[1, 3], atol=1e-15)
    assert rotation_matrix_derivatives(a[1, 3]).shape == (3, 3, 3)
