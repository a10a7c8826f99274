"""Camera models of self-calibration: analytic partials against central differences, the
inverse, DBAT model 2 = the project's Brown with flipped signs, and the write-back to Camera."""
import numpy as np
import pytest

from triplet_at.core.camera_model import (Brown, CameraParameters, DBATBackward, Ebner, camera_from_parameters,
                                          collinearity_partial_c, parameters_from_camera)
from triplet_at.core.geometry import project as collinearity
from triplet_at.core.model import Camera, Distortion

RNG = np.random.default_rng(7)
M = RNG.uniform([0.2, -5.2], [7.0, -0.2], size=(25, 2))  # fiducial-frame mm of a 7 x 5 mm sensor
DBAT_THETA = np.array([7.46, 3.616, 2.613, 4.6e-3, -4.5e-5, -2.1e-6, -6.1e-5, -4.4e-5, 3.9e-4, 2.0e-4])


def models():
    yield from (DBATBackward(k) for k in (1, 2, 3, 4, 5))
    yield Brown()
    yield Ebner(base_mm=2.5)


def theta_for(model):
    if isinstance(model, DBATBackward):
        return DBAT_THETA.copy()
    if isinstance(model, Brown):
        return np.array([7.46, 3.616, -2.613, -4.6e-3, 4.5e-5, 2.1e-6, 6.1e-5, 4.4e-5])
    return np.concatenate([[7.46, 3.616, -2.613], RNG.normal(0, 3.0, 12)])


def step(J):
    """Central-difference steps that move the coordinates by about 1e-5 mm."""
    return 1e-5 / (np.abs(J).max(axis=(0, 1)) + 1e-5)


def central(f, x, h):
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h[i]
        cols.append((f(x + e) - f(x - e)) / (2 * h[i]))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("model", list(models()), ids=lambda m: m.label)
def test_partials_against_central_differences(model):
    th = theta_for(model)
    xy, J, dm = model.ideal(M, th)
    h = step(J)
    num = central(lambda t: model.ideal(M, t)[0], th, h)
    scale = np.abs(num).max(axis=(0, 1)) + 1e-12
    assert np.all(np.abs(num - J).max(axis=(0, 1)) <= 1e-6 * scale + 1e-12), model.label
    num_m = np.stack([(model.ideal(M + e, th)[0] - model.ideal(M - e, th)[0]) / 2e-6
                      for e in (np.array([1e-6, 0.0]), np.array([0.0, 1e-6]))], axis=-1)
    np.testing.assert_allclose(dm, num_m, atol=1e-8)


@pytest.mark.parametrize("model", list(models()), ids=lambda m: m.label)
def test_observed_inverts_ideal(model):
    th = theta_for(model)
    xy, _, _ = model.ideal(M, th)
    m, dth, dxy = model.observed(xy, th)
    np.testing.assert_allclose(m, M, atol=1e-11)
    h = step(dth)
    num = central(lambda t: model.observed(xy, t)[0], th, h)
    scale = np.abs(num).max(axis=(0, 1)) + 1e-12
    assert np.all(np.abs(num - dth).max(axis=(0, 1)) <= 1e-6 * scale + 1e-12)


def test_dbat_model_2_is_the_project_brown_with_flipped_signs():
    th = DBAT_THETA[:8]
    brown = np.array([th[0], th[1], -th[2], -th[3], -th[4], -th[5], -th[6], -th[7]])
    a = DBATBackward(2).ideal(M, np.concatenate([th, [0, 0]]))[0]
    b = Brown().ideal(M, brown)[0]
    np.testing.assert_allclose(a, b, atol=1e-14)
    np.testing.assert_allclose(DBATBackward(1).ideal(M, DBAT_THETA)[0], a, atol=1e-14)  # 1 ignores as, sk


def test_project_brown_matches_core_corrections():
    """Brown.ideal is core.corrections' refinement of the measured coordinates."""
    from triplet_at.core.corrections import decentering_correction, radial_distortion_correction

    d = Distortion(k1=-4.6e-3, k2=4.5e-5, k3=2.1e-6, p1=6.1e-5, p2=4.4e-5)
    pp = np.array([3.616, -2.613])
    w = M - pp
    refined = w + radial_distortion_correction(w, d) + decentering_correction(w, d)
    th = np.array([7.46, *pp, d.k1, d.k2, d.k3, d.p1, d.p2])
    np.testing.assert_allclose(Brown().ideal(M, th)[0], refined, atol=1e-14)


def test_models_3_4_5_place_the_affine_terms_differently():
    base = DBATBackward(2).ideal(M, DBAT_THETA)[0]
    outs = [DBATBackward(k).ideal(M, DBAT_THETA)[0] for k in (3, 4, 5)]
    for o in outs:
        assert np.abs(o - base).max() > 1e-4
    assert np.abs(outs[0] - outs[1]).max() > 1e-7 and np.abs(outs[1] - outs[2]).max() > 1e-7


def test_ebner_basis_is_orthogonal_on_the_grueber_grid():
    from triplet_at.core.camera_model import ebner_basis

    g = np.array([(i, j) for i in (-1.0, 0.0, 1.0) for j in (-1.0, 0.0, 1.0)])
    B = ebner_basis(g[:, 0], g[:, 1]).transpose(0, 1, 2).reshape(18, 12)
    N = B.T @ B
    off = N - np.diag(np.diag(N))
    assert np.abs(off).max() < 1e-12
    assert np.all(np.diag(N) > 0)


def test_collinearity_partial_c():
    X = np.array([[10.0, 20.0, 0.0], [-30.0, 5.0, 3.0]])
    C = np.array([1.0, 2.0, 1500.0])
    ang = np.array([0.01, -0.02, 0.3])
    xy = collinearity(X, C, ang, 152.0)
    num = (collinearity(X, C, ang, 152.0 + 1e-4) - collinearity(X, C, ang, 152.0 - 1e-4)) / 2e-4
    np.testing.assert_allclose(collinearity_partial_c(xy, 152.0), num, atol=1e-10)


def test_camera_round_trip_and_write_back():
    cam = Camera(id="c", focal_mm=7.3, principal_point_mm=(3.62, -2.72), pixel_size_mm=0.0031911,
                 distortion=Distortion(k1=-4.5e-3, p2=3e-5))
    for model in (DBATBackward(2), DBATBackward(4), Brown(), Ebner(base_mm=3.0)):
        th, notes = parameters_from_camera(model, cam)
        # Ebner's set replaces the Brown terms: the camera's k1, p2 are named, nothing else
        assert notes == [] if not isinstance(model, Ebner) else (len(notes) == 1 and "Brown" in notes[0])
        back, notes = camera_from_parameters(model, th, cam)
        assert notes == []
        assert back.focal_mm == cam.focal_mm and back.principal_point_mm == pytest.approx(cam.principal_point_mm)
        if not isinstance(model, Ebner):
            assert back.distortion == cam.distortion
    th, _ = parameters_from_camera(DBATBackward(2), cam)
    assert th[2] == pytest.approx(2.72) and th[3] == pytest.approx(4.5e-3)  # DBAT: py down, K the correction
    th5 = DBAT_THETA.copy()
    back, notes = camera_from_parameters(DBATBackward(5), th5, cam)
    assert back.principal_point_mm[0] == pytest.approx(th5[1] / (1 + th5[8]))
    assert notes and "aspect" in notes[0]
    _, notes = parameters_from_camera(Brown(), Camera(id="k", focal_mm=152.0, distortion=Distortion(k0=1e-4)))
    assert notes and "k0" in notes[0]


def test_switches():
    p = CameraParameters.switched(DBATBackward(3), DBAT_THETA, ["all"])
    assert p.free_names == ["c", "px", "py", "K1", "K2", "K3", "P1", "P2", "as", "sk"]
    p2 = CameraParameters.switched(DBATBackward(3), DBAT_THETA, ["c", "px", "py", "K1"])
    q = p2.with_free(p2.free_values() + 1.0)
    assert q.values[0] == DBAT_THETA[0] + 1 and q.values[4] == DBAT_THETA[4]
    with pytest.raises(ValueError, match="cannot estimate as"):
        CameraParameters.switched(DBATBackward(2), DBAT_THETA, ["c", "as"])
    with pytest.raises(ValueError, match="no parameter"):
        CameraParameters.switched(Brown(), np.zeros(8), ["K9"])


def test_self_calibration_recovers_a_known_camera_error():
    """A block with a camera error (c +20 um, principal point (10, -15) um, a K1 distortion) measured
    through Brown.observed, adjusted from the nominal camera by the test harness: within 3 sigma."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from _selfcal_reference import solve, synthetic_problem
    from triplet_at.core.synthetic import make_strip

    strip = make_strip(n_photos=8, n_strips=3, terrain_relief_m=400.0, image_sigma_um=0.0, seed=4)
    free = ["c", "x0", "y0", "k1"]
    pr = synthetic_problem(strip, Brown(), free)
    nominal = pr.camera.values.copy()
    true = nominal.copy()
    true[:4] += (0.020, 0.010, -0.015, 5e-9)  # k1 5e-9 mm^-2: 5 um at r = 100 mm
    ideal = pr.m - nominal[1:3]  # the synthetic marks are ideal photo coordinates of the nominal camera
    m, _, _ = Brown().observed(ideal * true[0] / nominal[0], true)
    m += np.random.default_rng(5).normal(0.0, 5e-3, m.shape)
    pr.m = m
    res = solve(pr)
    assert 0.6 < res.sigma0 < 1.4
    for name in free:
        k = res.camera.model.index(name)
        assert abs(res.camera.values[k] - true[k]) < 3 * res.sigma_camera[k], (name, res.camera.values[k], true[k])
    # K1 is significant; c (sigma 32 um) and the principal point (12 um) lean on Z0, X0, Y0 in a vertical block
    assert res.camera.values[3] / res.sigma_camera[3] > 3
