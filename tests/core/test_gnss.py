"""GNSS/INS observation records (core.gnss): residuals, exact partials against central
differences, the lever arm's direction, strip shift/drift, and records from approx_eo and OPK."""
import numpy as np
import pytest

from triplet_at.core.formats import opk
from triplet_at.core.gnss import GnssObservations, GnssRecord, from_approx_eo, from_opk
from triplet_at.core.synthetic import make_strip

RNG = np.random.default_rng(11)


def block():
    eo = np.column_stack([RNG.normal(0, 100, (6, 3)) + [0, 0, 1500], RNG.normal(0, 0.05, (6, 2)),
                          RNG.uniform(-np.pi, np.pi, 6)])
    recs = [GnssRecord(photo_id=f"p{i}", position_m=tuple(eo[i, :3] + RNG.normal(0, 0.1, 3)), sigma_m=(0.1, 0.1, 0.2),
                       attitude_deg=tuple(np.degrees(eo[i, 3:]) + RNG.normal(0, 0.01, 3)) if i % 2 else None,
                       attitude_sigma_deg=(0.01, 0.01, 0.02) if i % 2 else None, strip=i // 3, time_s=10.0 * i)
            for i in range(6)]
    return eo, recs


@pytest.mark.parametrize("drift", ["none", "shift", "shift+drift"])
def test_partials_against_central_differences(drift):
    eo, recs = block()
    g = GnssObservations(records=recs, lever_arm_m=(0.3, -0.2, 1.1), drift=drift)
    idx = g.photo_index([f"p{i}" for i in range(6)])
    lever = np.array(g.lever_arm_m)
    strip = RNG.normal(0, 0.5, g.n_strip_parameters)
    ev = g.evaluate(eo, idx, lever, strip)
    for k in range(6):
        h = 1.0 if k < 3 else 1e-4  # linear in the position; rounding of 1500 m values against truncation
        e = np.zeros_like(eo)
        e[:, k] = h
        num = (g.evaluate(eo + e, idx, lever, strip).v_position - g.evaluate(eo - e, idx, lever, strip).v_position) / (2 * h)
        np.testing.assert_allclose(ev.d_eo[:, :, k], num, atol=1e-7)
        if k >= 3:
            numa = (g.evaluate(eo + e, idx, lever, strip).v_attitude - g.evaluate(eo - e, idx, lever, strip).v_attitude) / (2 * h)
            np.testing.assert_allclose(numa, np.eye(3)[k - 3][None, :].repeat(len(ev.attitude_rows), 0), atol=1e-7)
    h = 1e-2  # linear in the lever arm and the strip parameters
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        num = (g.evaluate(eo, idx, lever + d, strip).v_position - g.evaluate(eo, idx, lever - d, strip).v_position) / (2 * h)
        np.testing.assert_allclose(ev.d_lever[:, :, k], num, atol=1e-8)
    for k in range(g.n_strip_parameters):
        d = np.zeros(g.n_strip_parameters)
        d[k] = h
        num = (g.evaluate(eo, idx, lever, strip + d).v_position - g.evaluate(eo, idx, lever, strip - d).v_position) / (2 * h)
        np.testing.assert_allclose(ev.d_strip[:, :, k], num, atol=1e-7)
    assert len(g.parameter_names()) == g.n_strip_parameters
    assert ev.weighted().shape == (3 * 6 + 3 * 3,)


def test_lever_arm_points_up_from_a_vertical_camera():
    g = GnssObservations(records=[GnssRecord("a", (10.0, 20.0, 1501.2), (0.1, 0.1, 0.1), time_s=0.0)],
                         lever_arm_m=(0.0, 0.0, 1.2))
    ev = g.evaluate(np.array([[10.0, 20.0, 1500.0, 0.0, 0.0, 0.0]]), [0])
    np.testing.assert_allclose(ev.v_position, 0.0, atol=1e-12)  # image z points up to the camera
    g2 = GnssObservations(records=[GnssRecord("a", (10.5, 20.0, 1500.0), (0.1, 0.1, 0.1), time_s=0.0)],
                          lever_arm_m=(0.5, 0.0, 0.0))
    # kappa 90 deg: the photo's x axis along ground +Y
    ev = g2.evaluate(np.array([[10.0, 20.0, 1500.0, 0.0, 0.0, np.pi / 2]]), [0])
    np.testing.assert_allclose(ev.v_position[0], [-0.5, 0.5, 0.0], atol=1e-12)


def test_strip_shift_and_drift_absorb_a_linear_error():
    eo, recs = block()
    g = GnssObservations(records=recs, drift="shift+drift")
    idx = g.photo_index([f"p{i}" for i in range(6)])
    ev = g.evaluate(eo, idx)
    A = ev.d_strip.reshape(-1, g.n_strip_parameters)
    # observations = truth + per-strip shift + drift: the strip parameters take it up exactly
    t = g.times()
    true = np.array([0.5, -0.3, 0.2, 0.01, 0.02, -0.01, -0.4, 0.1, 0.0, 0.0, -0.01, 0.03])
    for i, r in enumerate(recs):
        k = 6 * r.strip
        r.position_m = tuple(eo[i, :3] + true[k:k + 3] + true[k + 3:k + 6] * t[i])
    ev = g.evaluate(eo, idx)
    est = np.linalg.lstsq(A, -ev.v_position.ravel(), rcond=None)[0]
    np.testing.assert_allclose(est, true, atol=1e-12)
    assert abs(t[:3].sum()) < 1e-12  # centred per strip


def test_attitude_residual_wraps_kappa():
    g = GnssObservations(records=[GnssRecord("a", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), attitude_deg=(0.0, 0.0, 179.9),
                                             attitude_sigma_deg=(0.1, 0.1, 0.1), time_s=0.0)])
    ev = g.evaluate(np.array([[0.0, 0.0, 0.0, 0.0, 0.0, np.radians(-179.9)]]), [0])
    assert ev.v_attitude[0, 2] == pytest.approx(np.radians(0.2))


def test_records_from_approx_eo_and_opk(tmp_path):
    strip = make_strip(n_photos=6, n_strips=2, with_approximations=True)
    project = strip.project
    g = from_approx_eo(project, sigma_m=(0.2, 0.2, 0.3), attitude_sigma_deg=(0.5, 0.5, 1.0), drift="shift")
    assert len(g.records) == len(project.photos) and g.strips == [0, 1]
    assert g.records[0].attitude_deg is not None and g.n_strip_parameters == 6
    ids = project.photo_ids()
    eo = np.array([[p.approx_eo.X0, p.approx_eo.Y0, p.approx_eo.Z0,
                    *np.radians([p.approx_eo.omega_deg, p.approx_eo.phi_deg, p.approx_eo.kappa_deg])]
                   for p in project.photos])
    ev = g.evaluate(eo, g.photo_index(ids))
    np.testing.assert_allclose(ev.v_position, 0.0, atol=1e-9)
    np.testing.assert_allclose(ev.v_attitude, 0.0, atol=1e-9)
    truth = np.array([[strip.truth_eo[i].X0, strip.truth_eo[i].Y0, strip.truth_eo[i].Z0] for i in ids])
    assert np.abs(g.evaluate(np.column_stack([truth, eo[:, 3:]]), g.photo_index(ids)).v_position).max() > 0.01
    out = opk.write(project, out=tmp_path / "eo.txt")[0]
    g2 = from_opk(out, project, sigma_m=(0.2, 0.2, 0.3))
    assert [r.photo_id for r in g2.records] == [r.photo_id for r in g.records]
    np.testing.assert_allclose([r.position_m for r in g2.records], [r.position_m for r in g.records], atol=1e-3)
    assert g2.records[0].attitude_deg is None


def test_bad_records_are_refused():
    with pytest.raises(ValueError, match="twice"):
        GnssObservations(records=[GnssRecord("a", (0, 0, 0)), GnssRecord("a", (1, 0, 0))])
    with pytest.raises(ValueError, match="positive"):
        GnssObservations(records=[GnssRecord("a", (0, 0, 0), sigma_m=(0.0, 0.1, 0.1))])
    with pytest.raises(ValueError, match="drift model"):
        GnssObservations(records=[GnssRecord("a", (0, 0, 0))], drift="quadratic")
    g = GnssObservations(records=[GnssRecord("a", (0, 0, 0))])
    with pytest.raises(ValueError, match="not in the adjustment"):
        g.photo_index(["b"])
