"""The weighted 7-parameter fit: recovers a known similarity at ground coordinates of a real
job (10^6 m) and stops when its step reaches the rounding of the parameters."""
import numpy as np

from triplet_at.core.geometry import rotation_matrix
from triplet_at.core.transform import fit_similarity


def _case(noise_m: float):
    rng = np.random.default_rng(3)
    src = rng.normal(size=(60, 3)) * [2000.0, 500.0, 50.0]
    R = rotation_matrix(np.array([0.01, -0.02, 1.2]))
    t = np.array([5.0e5, 4.2e6, 300.0])
    dst = 1.3 * src @ R.T + t + rng.normal(size=src.shape) * noise_m
    W = np.full(src.shape, 1.0 / 0.05 ** 2)
    W[::3, :2] = 0.0  # height-only control
    return src, dst, W, R, t


def test_exact_similarity_recovered_far_from_the_origin():
    src, dst, W, R, t = _case(0.0)
    start = fit_similarity(src[1::3], dst[1::3], W[1::3], iterations=1).transform  # one step: not converged
    fit = fit_similarity(src, dst, W, start=start)
    np.testing.assert_allclose(fit.transform.scale, 1.3, rtol=1e-12)
    np.testing.assert_allclose(fit.transform.rotation, R, atol=1e-12)
    np.testing.assert_allclose(fit.transform.translation, t, atol=1e-6)
    assert np.nanmax(np.abs(fit.residuals)) < 1e-6


def test_noisy_fit_stops_at_the_rounding_not_at_the_cap():
    src, dst, W, _, _ = _case(0.05)
    capped = fit_similarity(src, dst, W, iterations=40)
    assert capped.iterations < 10  # an absolute 1e-12 m on a translation of 4e6 m ran to every cap
    longer = fit_similarity(src, dst, W, start=capped.transform)  # more steps change nothing that matters
    np.testing.assert_allclose(longer.transform.translation, capped.transform.translation, atol=1e-8)
    np.testing.assert_allclose(longer.transform.scale, capped.transform.scale, rtol=1e-13)


def test_noisy_fit_is_the_least_squares_minimum():
    src, dst, W, _, _ = _case(0.05)
    fit = fit_similarity(src, dst, W)
    assert fit.redundancy == int((W > 0).sum()) - 7
    assert 0.7 < fit.sigma0 < 1.3  # noise at the weights' sigma
    # a perturbed transform has a larger weighted sum of squares
    vv = np.nansum(W * np.nan_to_num(fit.residuals) ** 2)
    T = fit.transform
    for ds in (1e-6, -1e-6):
        moved = np.where(W > 0, dst - ((T.scale * (1 + ds)) * src @ T.rotation.T + T.translation), 0.0)
        assert np.sum(W * moved ** 2) > vv
