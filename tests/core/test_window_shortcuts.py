"""The windows' shortcuts (core.window): the same answers as the plain computations they replace."""
import numpy as np

from triplet_at.core import window as wm


def test_degenerate_condition_bounds_the_condition_and_is_exact_where_it_matters():
    """degenerate_condition: an upper bound of equilibrated_condition below DEGENERATE_CONDITION, the exact value
    above it, so that the same windows count as degenerate."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(200, 30, 11)) * rng.lognormal(0, 3, size=(200, 1, 11))  # unknowns of mixed scales
    near = slice(0, 10)  # two unknowns almost the same: nearly singular
    A[near, :, 10] = A[near, :, 9] * (1 + 1e-7 * rng.normal(size=(10, 30)))
    N = np.swapaxes(A, 1, 2) @ A
    with np.errstate(all="ignore"):
        Q = np.linalg.inv(N)
    exact = wm.equilibrated_condition(N)
    fast = wm.degenerate_condition(N, Q)
    assert (exact[near] > wm.DEGENERATE_CONDITION).all() and (exact[10:] < 1e6).all()
    np.testing.assert_allclose(fast[near], exact[near])
    assert (fast[10:] >= exact[10:] * (1 - 1e-12)).all() and (fast[10:] < 11 * 11 * exact[10:]).all()
    assert ((fast > wm.DEGENERATE_CONDITION) == (exact > wm.DEGENERATE_CONDITION)).all()


def test_inner_datum_covariances_match_the_dense_s_transformation():
    """inner_datum_covariances (block-diagonal H^T H of the centred nodes, the points' blocks by one product per
    node): the 3 x 3 diagonal blocks of the dense S C S^T, S = I - H (H^T H)^-1 H^T, over the valid nodes."""
    rng = np.random.default_rng(7)
    W, Pm, k = 3, 6, 3
    free = np.flatnonzero(~wm.datum_mask(k).ravel())
    Fn, Nn = len(free), Pm + k
    B = rng.normal(size=(W, Pm, 3, 5))
    Qp = B @ np.swapaxes(B, 2, 3) / 5  # the points' own blocks, symmetric positive definite
    X = rng.normal(size=(W, Pm, Fn, 3))
    A = rng.normal(size=(W, 2 * Fn, Fn))
    Q = np.swapaxes(A, 1, 2) @ A / Fn
    xyz = rng.normal(size=(W, Nn, 3)) + np.array([0.0, 0.0, -2.5])
    valid = np.ones((W, Nn), bool)
    valid[1, 4:Pm] = False  # a window with fewer points: padded
    Qp[~valid[:, :Pm]] = 0.0
    X[~valid[:, :Pm]] = 0.0
    out = wm.inner_datum_covariances(Qp, X, Q, xyz, valid, free)
    for w in range(W):
        nodes = np.flatnonzero(valid[w])
        F = np.zeros((Nn, 3, Fn))
        F[:Pm] = -np.swapaxes(X[w], 1, 2)
        for i, u in enumerate(free):
            if u % 6 < 3:
                F[Pm + u // 6, u % 6, i] = -1.0
        F = F[nodes].reshape(-1, Fn)
        D = np.zeros((len(nodes) * 3, len(nodes) * 3))
        for j, nd in enumerate(nodes):
            if nd < Pm:
                D[3 * j:3 * j + 3, 3 * j:3 * j + 3] = Qp[w, nd]
        C = D + F @ Q[w] @ F.T
        x = xyz[w, nodes] - xyz[w, nodes].mean(axis=0)
        H = np.zeros((len(nodes), 3, 7))
        H[:, :, 0] = x
        H[:, :, 1:4] = -wm.skew(x)
        H[:, :, 4:] = np.eye(3)
        H = H.reshape(-1, 7)
        S = np.eye(len(H)) - H @ np.linalg.solve(H.T @ H, H.T)
        SCS = S @ C @ S.T
        for j, nd in enumerate(nodes):
            ref = SCS[3 * j:3 * j + 3, 3 * j:3 * j + 3]
            np.testing.assert_allclose(out[w, nd], ref, rtol=1e-9, atol=1e-12 * np.abs(SCS).max())


def test_cholesky3_components_factor_regular_blocks_and_zero_singular_ones():
    """cholesky3_components: R^T R = A on positive definite blocks; a block of one ray (rank 2) gives zeros, as
    inv3 does."""
    from triplet_at.core.batched import cholesky3_components, inv3

    rng = np.random.default_rng(3)
    B = rng.normal(size=(50, 3, 4))
    A = B @ np.swapaxes(B, 1, 2)
    A[:5] = np.einsum("ni,nj->nij", B[:5, :, 0], B[:5, :, 0]) + np.einsum("ni,nj->nij", B[:5, :, 1], B[:5, :, 1])
    r01, r02, r12, i00, i11, i22 = cholesky3_components(A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 1, 1], A[:, 1, 2],
                                                        A[:, 2, 2])
    with np.errstate(divide="ignore"):
        R = np.zeros((50, 3, 3))
        R[:, 0, 0], R[:, 1, 1], R[:, 2, 2] = 1 / i00, 1 / i11, 1 / i22
    R[:, 0, 1], R[:, 0, 2], R[:, 1, 2] = r01, r02, r12
    np.testing.assert_allclose(np.swapaxes(R[5:], 1, 2) @ R[5:], A[5:], rtol=1e-12, atol=1e-12 * np.abs(A).max())
    assert (inv3(A[:5]) == 0).all()
    for c in (r01, r02, r12, i00, i11, i22):
        assert (c[:5] == 0).all() and (c[5:] != 0).all()
