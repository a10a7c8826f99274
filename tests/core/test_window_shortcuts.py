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
