"""Significance, correlation and determinability of estimated camera parameters
(core.calibration_tests) on synthetic strips and on DBAT's camera calibration."""
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).parent))
from _selfcal_reference import dbat_camcal_problem, synthetic_problem, system  # noqa: E402

from triplet_at.core.calibration_tests import (assess, covariance_from_normal, determinability,  # noqa: E402
                                               high_correlations, significance_tests)
from triplet_at.core.camera_model import Brown, DBATBackward  # noqa: E402
from triplet_at.core.synthetic import make_strip  # noqa: E402

EO_NAMES = ("X0", "Y0", "Z0", "omega", "phi", "kappa")


def strip_normal(free, **kw):
    strip = make_strip(**kw)
    pr = synthetic_problem(strip, Brown(), free)
    sy = system(pr)
    _, J = sy.evaluate(sy.x0, True)
    groups = {lab: list(sy.eo_columns[:, k]) for k, lab in enumerate(EO_NAMES)}
    return strip, pr, sy, (J.T @ J).tocsc(), groups


def test_t_tests():
    cov = np.diag([1e-4, 4e-6, 1.0])
    tests = significance_tests(["c", "k1", "b1"], [0.05, 1e-3, 0.5], cov, alpha=0.05, redundancy=30, units=["mm", "", "um"])
    crit = stats.t.ppf(0.975, 30)
    assert [t.significant for t in tests] == [True, False, False]
    assert tests[0].t == pytest.approx(5.0) and tests[0].critical == pytest.approx(crit)
    assert "not significant" in tests[1].line()
    assert significance_tests(["a"], [3.0], [[1.0]])[0].critical == pytest.approx(stats.norm.ppf(0.975))


def test_high_correlations():
    cov = np.array([[1.0, 0.97, 0.1], [0.97, 1.0, -0.96], [0.1, -0.96, 1.0]])
    cs = high_correlations(["a", "b", "c"], cov)
    assert [(c.first, c.second, round(c.rho, 2)) for c in cs] == [("a", "b", 0.97), ("b", "c", -0.96)]
    assert high_correlations(["a", "b", "c"], cov, among=["a"])[0].second == "b"
    assert len(high_correlations(["a", "b", "c"], cov, among=["a"])) == 1


def test_principal_point_of_a_flat_strip_is_not_determinable():
    _, pr, sy, N, groups = strip_normal(["c", "x0", "y0", "k1", "p1", "p2"], terrain_relief_m=0.0)
    det = {d.name: d for d in determinability(pr.camera.free_names, N, range(sy.n_free_camera), nuisance_groups=groups)}
    assert not det["x0"].determinable and det["x0"].depends_on[0] == "X0"
    assert not det["y0"].determinable and det["y0"].depends_on[0] == "Y0"
    assert not det["c"].determinable and det["c"].depends_on[0] == "Z0"
    assert det["k1"].determinable and det["p1"].determinable and det["p2"].determinable
    # vertical photos of flat ground: exactly dependent
    _, pr, sy, N, _ = strip_normal(["c", "x0", "y0", "k1"], terrain_relief_m=0.0, omega_phi_sigma_deg=0.0)
    det = determinability(pr.camera.free_names, N, range(sy.n_free_camera))
    assert [d.determinable for d in det] == [False, False, False, True]
    assert det[1].information < 1e-12 and "the orientations and points" in det[1].line()


def test_camera_constant_correlates_with_the_heights():
    """Strong relief makes c determinable, but it stays correlated with (nearly) every Z0 above 95 %."""
    strip, pr, sy, N, groups = strip_normal(["c", "x0", "y0", "k1"], terrain_relief_m=400.0)
    Q = covariance_from_normal(N, sigma0=1.0)
    nf = sy.n_free_camera
    cols = list(range(nf)) + list(sy.eo_columns[:, 2])
    names = pr.camera.free_names + [f"Z0 {p.id}" for p in strip.project.photos]
    values = pr.camera.values[pr.camera.estimate]
    a = assess(pr.camera.free_names, values, Q[:nf, :nf], normal=N, columns=range(nf), redundancy=100,
               covariance_names=names, full_covariance=Q[np.ix_(cols, cols)])
    assert a.undeterminable == []
    pairs = {(c.first, c.second) for c in a.correlations}
    heights = {("c", f"Z0 {p.id}") for p in strip.project.photos}
    assert len(heights & pairs) >= 0.8 * len(heights)
    assert all(c.rho > 0.95 for c in a.correlations if c.first == "c")
    assert "c and Z0" in a.brief()
    # the default strip (50 m relief in 1500 m): c is no longer determinable at all
    _, pr, sy, N, groups = strip_normal(["c", "k1"])
    det = determinability(pr.camera.free_names, N, range(sy.n_free_camera), nuisance_groups=groups)
    assert not det[0].determinable and det[0].depends_on == ["Z0"] and det[1].determinable


def test_dependence_among_camera_parameters_names_them():
    """Two copies of one column: the second is reported, leaning on the first."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(50, 3))
    A = np.column_stack([A, A[:, 1] * 2.0 + 1e-9 * rng.normal(size=50)])
    det = determinability(["p", "q", "r", "q2"], A.T @ A)
    assert [d.determinable for d in det] == [True, True, True, False]
    assert det[3].depends_on == ["q"]


def test_dbat_camera_calibration_is_fully_determinable():
    """DBAT's 'Numerical rank: ok' and its K2-K3 warning, from the normal matrix of the calibration."""
    from test_camera_model_dbat import DATA, export
    from triplet_at.core.formats.photomodeler import read_dbat_control

    control = {int(r[0]): r[2:5] for r in read_dbat_control(DATA / "camcal-fixed.txt")}
    free = ["c", "px", "py", "K1", "K2", "K3", "P1", "P2", "as"]
    pr = dbat_camcal_problem(export(), control, DBATBackward(3), free, 5.43764 / 1704)
    sy = system(pr)
    _, J = sy.evaluate(sy.x0, True)
    N = (J.T @ J).tocsc()
    Q = covariance_from_normal(N)
    nf = sy.n_free_camera
    a = assess(free, pr.camera.values[pr.camera.estimate], Q[:nf, :nf], normal=N, columns=range(nf))
    assert a.undeterminable == []
    assert [(c.first, c.second) for c in a.correlations] == [("K2", "K3")]
    assert round(100 * a.correlations[0].rho, 1) == pytest.approx(-97.9, abs=0.15)


def test_gnss_centres_make_c_and_the_principal_point_determinable():
    """A vertical block: c and the principal point lean on Z0, X0, Y0 -- until the projection centres
    are observed (core.gnss, 10 cm)."""
    from triplet_at.core.gnss import GnssObservations, GnssRecord

    strip, pr, sy, N, groups = strip_normal(["c", "x0", "y0", "k1"], n_strips=3)
    det = determinability(pr.camera.free_names, N, range(sy.n_free_camera), nuisance_groups=groups)
    assert [d.determinable for d in det] == [False, False, False, True]
    assert [d.depends_on[0] for d in det[:3]] == ["Z0", "X0", "Y0"]
    ids = [p.id for p in strip.project.photos]
    pr.gnss = GnssObservations([GnssRecord(i, (strip.truth_eo[i].X0, strip.truth_eo[i].Y0, strip.truth_eo[i].Z0),
                                           (0.1, 0.1, 0.1), time_s=0.0) for i in ids])
    pr.gnss_photo_index = pr.gnss.photo_index(ids)
    sy = system(pr)
    r, J = sy.evaluate(sy.x0, True)
    assert np.abs(r).max() < 1e-9  # at the truth
    det = determinability(pr.camera.free_names, (J.T @ J).tocsc(), range(sy.n_free_camera))
    assert all(d.determinable and d.information > 5e-3 for d in det)
