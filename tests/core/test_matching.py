"""Image correlation (core.matching): NCC then least-squares matching, on images with known truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from triplet_at.core.matching import (MatchConfig, cut_template, least_squares_match, ncc_match, ncc_surface,
                           transfer_point)


class Texture:
    """A band-limited analytic texture (sum of random plane waves, wavelengths 3.5-20 px).

    Analytic, so a warped copy is exact at any sub-pixel position and no interpolator is
    shared between the rendering and the matching.
    """

    def __init__(self, seed: int = 1, waves: int = 60):
        rng = np.random.default_rng(seed)
        self.k = rng.uniform(2 * np.pi / 20, 2 * np.pi / 3.5, waves)
        self.theta = rng.uniform(0, 2 * np.pi, waves)
        self.phase = rng.uniform(0, 2 * np.pi, waves)
        self.amp = rng.uniform(0.5, 1.0, waves)

    def __call__(self, X, Y):
        out = np.zeros_like(X, dtype=float)
        for k, th, ph, a in zip(self.k, self.theta, self.phase, self.amp):
            out += a * np.cos(k * (np.cos(th) * X + np.sin(th) * Y) + ph)
        return 128 + 12 * out


def render(tex, size, A=np.eye(2), t=(0.0, 0.0), p=(100.0, 100.0), gain=1.0, bias=0.0, noise=0.0, seed=0):
    """Image whose content at x2 is tex(x1) with x2 = A (x1 - p) + p + t, pixel centres at +0.5."""
    h, w = size
    c, r = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    Ai = np.linalg.inv(A)
    u = Ai[0, 0] * (c - p[0] - t[0]) + Ai[0, 1] * (r - p[1] - t[1]) + p[0]
    v = Ai[1, 0] * (c - p[0] - t[0]) + Ai[1, 1] * (r - p[1] - t[1]) + p[1]
    img = gain * tex(u, v) + bias
    if noise:
        img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    return img


def truth_of(x1, A, t, p=(100.0, 100.0)):
    return np.asarray(A) @ (np.asarray(x1) - p) + p + np.asarray(t)


@pytest.fixture(scope="module")
def tex():
    return Texture()


def test_ncc_surface_matches_direct_correlation():
    rng = np.random.default_rng(3)
    search = rng.normal(size=(30, 34))
    template = rng.normal(size=(7, 9))
    surf = ncc_surface(template, search)
    assert surf.shape == (24, 26)
    for i, j in [(0, 0), (5, 17), (23, 25), (11, 3)]:
        win = search[i:i + 7, j:j + 9]
        direct = np.corrcoef(win.ravel(), template.ravel())[0, 1]
        assert surf[i, j] == pytest.approx(direct, abs=1e-9)
    # a copy of the template inside the search window correlates perfectly there
    search[4:11, 6:15] = 3 * template + 7
    assert np.unravel_index(np.argmax(ncc_surface(template, search)), surf.shape) == (4, 6)
    assert ncc_surface(template, search)[4, 6] == pytest.approx(1.0, abs=1e-9)


def test_template_is_centred_on_the_subpixel_point(tex):
    img = render(tex, (120, 120))
    t = cut_template(img, (50.5, 60.5), 5)  # a pixel centre: the pixels themselves
    np.testing.assert_allclose(t, img[55:66, 45:56], atol=1e-9)
    t = cut_template(img, (50.8, 60.3), 5)  # sub-pixel: close to the analytic texture
    dx, dy = np.meshgrid(np.arange(-5, 6), np.arange(-5, 6))
    err = np.abs(t - tex(50.8 + dx, 60.3 + dy))  # the texture changes ~50 grey levels a pixel:
    assert err.max() < 2.0 and err.mean() < 0.5  # a 0.1 px mis-centring would cost ~5
    assert cut_template(img, (3.0, 60.0), 5) is None


@pytest.mark.parametrize("shift", [(3.37, -2.71), (-0.43, 0.18), (7.9, 5.05)])
def test_lsm_recovers_a_subpixel_shift_and_affine_distortion(tex, shift):
    ang = math.radians(2.0)
    A = 1.03 * np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]]) + [[0, 0.01], [0, 0]]
    img1 = render(tex, (200, 200))
    img2 = render(tex, (200, 200), A, shift, gain=0.8, bias=20, noise=1.0)
    x1 = (97.3, 104.8)
    truth = truth_of(x1, A, shift)
    predicted = (truth[0] + 4.2, truth[1] - 3.1)  # an orientation a few pixels off
    res = transfer_point(img1, x1, img2, predicted)
    assert res.ok, res.message
    assert abs(res.x - truth[0]) < 0.05 and abs(res.y - truth[1]) < 0.05
    assert abs(res.ncc_x - truth[0]) < 1.0 and abs(res.ncc_y - truth[1]) < 1.0
    np.testing.assert_allclose(res.affine, A, atol=0.01)
    assert res.radiometric[1] == pytest.approx(1 / 0.8, rel=0.02)  # g1 = r0 + r1 g2
    assert res.correlation > 0.95
    assert 0 < res.sigma_x_px < 0.05 and 0 < res.sigma_y_px < 0.05


def test_shift_only_lsm_on_a_pure_translation(tex):
    img1 = render(tex, (160, 160))
    img2 = render(tex, (160, 160), t=(1.234, -0.567), noise=0.5)
    x1 = (80.0, 75.0)
    res = least_squares_match(img1, x1, img2, (81.0, 74.0), MatchConfig(affine=False, radiometric=False))
    assert res.ok, res.message
    assert res.x == pytest.approx(81.234, abs=0.02) and res.y == pytest.approx(74.433, abs=0.02)


def test_windows_with_offsets_give_the_same_match(tex):
    img1 = render(tex, (200, 200))
    img2 = render(tex, (200, 200), t=(2.6, -1.3))
    x1 = (120.2, 90.7)
    full = transfer_point(img1, x1, img2, (122.0, 89.0))
    part = transfer_point(img1[60:130, 80:160], x1, img2[40:140, 70:190], (122.0, 89.0),
                          offset_from=(80, 60), offset_to=(70, 40))
    assert full.ok and part.ok
    assert part.x == pytest.approx(full.x, abs=1e-6) and part.y == pytest.approx(full.y, abs=1e-6)
    assert full.x == pytest.approx(122.8, abs=0.02) and full.y == pytest.approx(89.4, abs=0.02)


def test_colour_images_are_matched_in_grey(tex):
    img1 = render(tex, (150, 150))
    img2 = render(tex, (150, 150), t=(-1.7, 2.2))
    rgb1 = np.stack([img1, 0.9 * img1, 0.8 * img1], axis=2)
    rgb2 = np.stack([img2, 0.9 * img2, 0.8 * img2], axis=2)
    res = transfer_point(rgb1, (70.0, 70.0), rgb2, (69.0, 71.0))
    assert res.ok and res.x == pytest.approx(68.3, abs=0.02) and res.y == pytest.approx(72.2, abs=0.02)


def test_unrelated_images_report_low_correlation(tex):
    img1 = render(tex, (150, 150))
    img2 = render(Texture(seed=99), (150, 150))
    res = transfer_point(img1, (75.0, 75.0), img2, (75.0, 75.0))
    assert res.status in ("low_correlation", "peak_on_border")
    assert not res.ok and "correlation" in res.message
    assert math.isnan(res.x) or res.status == "low_correlation"


def test_flat_template_is_refused():
    img1 = np.full((100, 100), 90.0)
    img2 = np.random.default_rng(0).normal(100, 10, (100, 100))
    res = transfer_point(img1, (50.0, 50.0), img2, (50.0, 50.0))
    assert res.status == "flat_template" and "texture" in res.message


def test_points_near_the_edge_are_out_of_image(tex):
    img = render(tex, (120, 120))
    res = transfer_point(img, (4.0, 60.0), img, (60.0, 60.0))
    assert res.status == "out_of_image" and "first photo" in res.message
    res = transfer_point(img, (60.0, 60.0), img, (500.0, 60.0))
    assert res.status == "out_of_image" and "second photo" in res.message


def test_a_point_beyond_the_search_window_is_not_taken(tex):
    img1 = render(tex, (220, 220))
    img2 = render(tex, (220, 220), t=(25.0, 0.0))
    res = ncc_match(img1, (100.0, 100.0), img2, (100.0, 100.0), MatchConfig(search_radius_px=10))
    assert not res.ok and res.status in ("peak_on_border", "low_correlation")


def test_no_convergence_is_reported(tex):
    img1 = render(tex, (160, 160))
    img2 = render(tex, (160, 160), t=(0.37, 0.21))
    res = least_squares_match(img1, (80.0, 80.0), img2, (81.5, 78.7),
                              MatchConfig(max_iterations=1, convergence_px=1e-9))
    assert res.status == "no_convergence" and "converge" in res.message


def test_transfer_between_rendered_synthetic_photos():
    """A signalised target transferred between two rendered photos of the synthetic strip lands
    within 0.5 px of its true (noise-free, projected) position."""
    synthetic = pytest.importorskip("triplet_at.core.synthetic")
    strip = synthetic.sample_strip()
    a, b = "1-03", "1-04"
    checked = 0
    for pt in ("1-03U", "1-03C", "1-04L"):
        xa = strip.truth_image[(a, pt)]
        xb = strip.truth_image[(b, pt)]
        ca, ra = int(xa[0]) - 40, int(xa[1]) - 40
        cb, rb = int(xb[0]) - 60, int(xb[1]) - 60
        img_a = synthetic.render_photo(strip, a, region=(ca, ra, ca + 80, ra + 80))
        img_b = synthetic.render_photo(strip, b, region=(cb, rb, cb + 120, rb + 120))
        predicted = (xb[0] + 3.3, xb[1] - 2.2)
        res = transfer_point(img_a, tuple(xa), img_b, predicted, MatchConfig(half_size_px=12),
                             offset_from=(ca, ra), offset_to=(cb, rb))
        assert res.ok, f"{pt}: {res.message}"
        assert math.hypot(res.x - xb[0], res.y - xb[1]) < 0.5, pt
        checked += 1
    assert checked == 3
