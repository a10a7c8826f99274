"""The fast kernels of the grand adjustment against the plain reference implementations."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse import csgraph

from triplet_at.core.bundle import _components
from triplet_at.core.geometry import (collinearity, collinearity_jacobian, rotation_matrix, rotation_matrix_derivatives,
                           rotation_with_derivatives)
from triplet_at.core.sparse_normal import SingularSystem, inverse_3x3_symmetric, summation_operator


def test_rotation_with_derivatives_equals_the_reference():
    rng = np.random.default_rng(2)
    a = np.column_stack([rng.uniform(-3, 3, 100), rng.uniform(-1.5, 1.5, 100), rng.uniform(-np.pi, np.pi, 100)])
    g = rotation_with_derivatives(a)
    np.testing.assert_allclose(g[:, 0], rotation_matrix(a), atol=2e-16)
    np.testing.assert_allclose(g[:, 1:], rotation_matrix_derivatives(a), atol=5e-16)


@pytest.mark.parametrize("seed", range(3))
def test_collinearity_jacobian_equals_collinearity(seed):
    rng = np.random.default_rng(seed)
    m, n = 7, 300
    eo = np.column_stack([rng.normal(0, 100, (m, 2)), rng.normal(1500, 20, m), rng.normal(0, 0.05, (m, 2)),
                          rng.uniform(-np.pi, np.pi, m)])
    cam = rng.integers(0, m, n)
    P = np.column_stack([rng.normal(0, 500, (n, 2)), rng.normal(0, 30, n)])
    c = rng.uniform(80, 300, m)[cam]
    xy, J, w = collinearity_jacobian(eo, P, cam, c)
    xy_r, d_ang, d_cen, d_pt, w_r = collinearity(P, eo[cam, :3], eo[cam, 3:], c)
    scale = np.abs(J).max()
    np.testing.assert_allclose(xy, xy_r, atol=1e-12)
    np.testing.assert_allclose(w, w_r, atol=1e-9)
    np.testing.assert_allclose(J[:, :, :3], d_cen, atol=1e-13 * scale)
    np.testing.assert_allclose(J[:, :, 3:6], d_ang, atol=1e-13 * scale)
    np.testing.assert_allclose(J[:, :, 6:], d_pt, atol=1e-13 * scale)


def test_inverse_3x3_symmetric_and_its_singular_case():
    rng = np.random.default_rng(3)
    B = rng.normal(size=(500, 3, 3))
    V = B @ B.transpose(0, 2, 1) + 1e-3 * np.eye(3)
    np.testing.assert_allclose(inverse_3x3_symmetric(V), np.linalg.inv(V), rtol=1e-9, atol=1e-9)
    V[17] = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])  # rank one: a point on a single ray
    with pytest.raises(SingularSystem, match="17"):
        inverse_3x3_symmetric(V)


@pytest.mark.parametrize("n, groups", [(40, 5), (5000, 700)])  # dense and CSR
def test_summation_operator_sums_by_group(n, groups):
    rng = np.random.default_rng(4)
    g = rng.integers(0, groups, n)
    a = rng.normal(size=(n, 7))
    op = summation_operator(g, groups)
    assert isinstance(op, np.ndarray) == (n * groups <= 4096)
    ref = np.zeros((groups, 7))
    np.add.at(ref, g, a)
    np.testing.assert_allclose(op @ a, ref, atol=1e-12)


@pytest.mark.parametrize("n", [12, 200])  # dense reachability and csgraph
def test_components_match_csgraph(n):
    rng = np.random.default_rng(5)
    rows = rng.integers(0, n, n // 2)
    cols = rng.integers(0, n, n // 2)
    r, c = np.concatenate([rows, cols]), np.concatenate([cols, rows])
    ours = _components(r, c, n)
    _, ref = csgraph.connected_components(sp.csr_array((np.ones(len(r)), (r, c)), shape=(n, n)), directed=False)
    # the same partition (labels may differ)
    assert len(set(zip(ours.tolist(), ref.tolist()))) == len(set(ref.tolist())) == len(set(ours.tolist()))


def test_extrapolated_stop_leaves_the_solution_unchanged(monkeypatch):
    """Stopping on the extrapolated next decrease saves an iteration but not a digit of the result."""
    import triplet_at.core.bundle as bundle
    from triplet_at.core.bundle import BundleConfig, ControlObservations, bundle_adjust
    from triplet_at.core.observations import collect
    from triplet_at.core.synthetic import make_strip

    s = make_strip(10, seed=0, extra_points=True, with_fiducials=False)
    obs = collect(s.project)
    truth_eo = np.array([[*s.truth_eo[p].as_tuple()[:3], *np.radians(s.truth_eo[p].as_tuple()[3:])]
                         for p in obs.photo_ids])
    truth_X = np.array([s.truth_points[p] for p in obs.point_ids])
    control = ControlObservations.none(len(obs.point_ids))
    is_ctrl = np.array([s.project.point_role(p) == "control" for p in obs.point_ids])
    control.xyz[is_ctrl], control.sigma[is_ctrl] = truth_X[is_ctrl], 0.0
    rng = np.random.default_rng(1)
    eo0 = truth_eo + np.concatenate([rng.uniform(-3, 3, (len(truth_eo), 3)),
                                     np.radians(rng.uniform(-0.5, 0.5, (len(truth_eo), 3)))], axis=1)
    X0 = np.where(is_ctrl[:, None], truth_X, truth_X + rng.uniform(-2, 2, truth_X.shape))
    cfg = BundleConfig(statistics=False, snooping=False, tolerance=1e-10)
    fast = bundle_adjust(obs, eo0, X0, control, cfg)
    monkeypatch.setattr(bundle, "NEXT_STEP_MARGIN", 0.0)
    full = bundle_adjust(obs, eo0, X0, control, cfg)
    assert fast.converged and full.converged
    assert fast.iterations < full.iterations
    assert fast.sigma0 == pytest.approx(full.sigma0, rel=1e-9)
    np.testing.assert_allclose(fast.eo[:, :3], full.eo[:, :3], atol=1e-5)  # m
    np.testing.assert_allclose(fast.eo[:, 3:], full.eo[:, 3:], atol=1e-8)  # rad


def test_w_test_correlations_equal_the_dense_cofactor_matrix():
    """bundle.w_test_correlations (from the blocks the statistics keep: Q_cc on the pattern of S, Q_cp, Q_pp)
    against rho = Qvv_ab / sqrt(Qvv_aa Qvv_bb) from the dense inverse of the whole normal matrix."""
    from triplet_at.core import bundle as B
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic import make_strip

    captured = {}
    real = B._statistics

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        captured.update(stats=out, prob=args[0])
        return out

    import pytest

    mp = pytest.MonkeyPatch()
    mp.setattr(B, "_statistics", spy)
    try:
        solve_project(make_strip(6, seed=0, extra_points=True).project, "bundle", B.BundleConfig(snooping=False))
    finally:
        mp.undo()
    stats, prob = captured["stats"], captured["prob"]
    st, Ac, Ap, _cov, _At, weight, _q, _use = stats["cross"]
    n, ncam, npt = len(st.cam), st.n_cam, st.n_pt
    A = np.zeros((2 * n, 6 * ncam + 3 * npt))
    for i in range(n):
        A[2 * i:2 * i + 2, 6 * st.cam[i]:6 * st.cam[i] + 6] = Ac[i]
        A[2 * i:2 * i + 2, 6 * ncam + 3 * st.pt[i]:6 * ncam + 3 * st.pt[i] + 3] = Ap[i]
    w = weight.reshape(-1)
    N = A.T @ (w[:, None] * A)
    N[6 * ncam:, 6 * ncam:] += np.diag(np.where(prob.ctrl_fixed, 0.0, prob.ctrl_weight).reshape(-1))
    free = np.abs(N).sum(axis=0) > 0
    Q = np.zeros_like(N)
    Q[np.ix_(free, free)] = np.linalg.inv(N[np.ix_(free, free)])
    Qvv = np.diag(1.0 / w) - A @ Q @ A.T
    checked = 0
    for i in (0, 7, n // 2, n - 1):
        for a in (0, 1):
            got = B.w_test_correlations(stats, i, a)
            assert got and abs(got[0][2]) >= abs(got[-1][2])
            for o, b, rho in got:
                ref = Qvv[2 * i + a, 2 * o + b] / np.sqrt(Qvv[2 * i + a, 2 * i + a] * Qvv[2 * o + b, 2 * o + b])
                assert rho == pytest.approx(ref, abs=1e-9)
                checked += 1
    assert checked > 20
