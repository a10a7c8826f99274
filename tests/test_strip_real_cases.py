"""The strip methods on the situations of real jobs (issue 12): a dense digital strip at any image
sigma, a control coordinate off by 1000 m, a strip with a break, an a-priori sigma that is wrong."""
import numpy as np
import pytest

from core.solve import solve_project
from core.strip import StripConfig
from core.synthetic_cases import dense_strip, set_image_sigma
from core.window import WindowConfig, equilibrated_condition

METHODS = ["pairs", "triplets", "quads"]


def test_equilibrated_condition_is_scale_free():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(40, 6)) * np.array([1, 10, 100, 1e-3, 1, 5])
    N = A.T @ A
    c = equilibrated_condition(N[None])[0]
    D = np.diag([1e3, 1, 1e-2, 7, 1, 1])
    assert np.isclose(equilibrated_condition((2.5e6 * D @ N @ D)[None])[0], c, rtol=1e-6)
    assert np.linalg.cond(N) > 1e3 * c  # the unscaled one mixes the units
    N[:, 5] = N[5, :] = 0.0
    assert equilibrated_condition(N[None])[0] == np.inf


@pytest.fixture(scope="module")
def dense():
    return dense_strip(10, per_photo=300, noise_um=2.0)


@pytest.mark.parametrize("method", METHODS)
def test_dense_strip_solves_at_any_image_sigma(dense, method):
    """~270 images a photo, 2 um noise: at a-priori sigma 0.5, 2, 5 and 20 um every window solves and
    (all a-priori sigmas scaled alike, snooping off) the coordinates are the same; only sigma0 moves."""
    k = {"pairs": 2, "triplets": 3, "quads": 4}[method]
    results = {}
    for sigma in (0.5, 2.0, 5.0, 20.0):
        set_image_sigma(dense, sigma, control_factor=sigma / 2.0)
        cfg = StripConfig.from_project(dense.project, k)
        cfg.window.snooping = False
        rep = solve_project(dense.project, method, cfg)
        results[sigma] = rep
        set_image_sigma(dense, 2.0, control_factor=2.0 / sigma)  # back to the original control sigmas
    ref = results[2.0]
    per_photo = list(ref.counts["images_per_photo"].values())
    assert len(per_photo) == 10 and np.median(per_photo) > 250
    assert 0.8 < ref.sigma0 < 1.25
    for sigma, rep in results.items():
        assert np.isclose(rep.sigma0 * sigma, ref.sigma0 * 2.0, rtol=1e-6), (sigma, rep.sigma0)
        for q, x in ref.points.items():
            np.testing.assert_allclose(rep.points[q], x, atol=1e-6)
        for p, e in ref.photos.items():
            np.testing.assert_allclose(rep.photos[p].as_tuple(), e.as_tuple(), atol=1e-6)
    assert max(ref.check_rmse_m) < 0.2
