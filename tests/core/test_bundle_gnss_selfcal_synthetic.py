"""Self-calibration and GNSS/INS in the grand adjustment on synthetic strips and blocks with known truth.

The camera differs from the project's nominal one by c + 20 um, principal point (10, -15) um and a
radial K1 (``core.synthetic_block.with_camera_error``); the projection centres are "observed" by GNSS
with 5 cm noise (``approx_eo``). Aerial photos over flat ground cannot separate the camera constant
and the principal point from the projection centres: without GNSS they are reported as not
determinable and held; with GNSS centres the block recovers them within 3 sigma, with sigmas well
below the errors.
"""
from __future__ import annotations

import numpy as np
import pytest

from triplet_at.core.bundle import BundleConfig, run
from triplet_at.core.geometry import rotation_matrix
from triplet_at.core.model import ExteriorOrientation, GroundPoint
from triplet_at.core.report import SolveError
from triplet_at.core.synthetic_block import make_block, with_camera_error

K1 = -4e-9  # mm^-2: -13.5 um at r = 150 mm


def gnss_block(n_strips, n_photos, seed=1, sigma_m=0.05, lever_arm=(0.0, 0.0, 0.0), shift_m=None):
    """A synthetic block (fiducial-frame mm) whose photos carry GNSS antenna positions as approx_eo."""
    s, _ = make_block(n_strips, n_photos, seed=seed, with_fiducials=False)
    rng = np.random.default_rng(seed + 100)
    for p in s.project.photos:
        e = s.truth_eo[p.id]
        M = rotation_matrix(np.radians([e.omega_deg, e.phi_deg, e.kappa_deg]))
        antenna = np.array([e.X0, e.Y0, e.Z0]) + M.T @ np.asarray(lever_arm) + rng.normal(0, sigma_m, 3)
        if shift_m is not None:
            antenna += np.asarray(shift_m[p.strip])
        p.approx_eo = ExteriorOrientation(*antenna, e.omega_deg + 0.3, e.phi_deg - 0.3, e.kappa_deg + 0.5)
    return s


def recovered(rep, true):
    """(parameter, estimate - truth in sigma, sigma) of the estimated camera."""
    cam, = rep.cameras
    truth = {"c": true.focal_mm, "x0": true.principal_point_mm[0], "y0": true.principal_point_mm[1],
             "k1": true.distortion.k1}
    return {n: ((cam.value(n) - truth[n]) / cam.sigma(n), cam.sigma(n)) for n in cam.estimated}


SELFCAL_GNSS = dict(interior="self-calibration", calibrate=("c", "pp", "k1"), prior_eo_sigma=(0.05, 0.05, 0.05),
                    initial="approx")


@pytest.mark.parametrize("shape", [(3, 12), (1, 15)], ids=["block 3x12", "strip 15"])
def test_camera_error_recovered_with_gnss(shape):
    s = gnss_block(*shape)
    true = with_camera_error(s, 0.020, (0.010, -0.015), k1=K1)
    rep = run(s.project, BundleConfig(**SELFCAL_GNSS))
    assert rep.usable
    got = recovered(rep, true)
    assert sorted(got) == ["c", "k1", "x0", "y0"]
    for name, (err_sigma, sigma) in got.items():
        assert abs(err_sigma) < 3.0, (name, err_sigma)
    assert got["c"][1] < 0.005 and got["x0"][1] < 0.005 and got["y0"][1] < 0.010  # mm: well below the errors
    assert got["k1"][1] < abs(K1) / 2
    fixed = run(s.project, BundleConfig(prior_eo_sigma=(0.05, 0.05, 0.05), initial="approx"))
    assert fixed.sigma0 > rep.sigma0 * 1.05  # the nominal camera leaves systematic residuals


def test_without_gnss_the_strip_cannot_determine_c_and_the_principal_point():
    """A single strip over flat ground: c trades with the flying height, the principal point with the
    projection centres and tilts; they are reported and held, K1 is estimated."""
    s = gnss_block(1, 15)
    true = with_camera_error(s, 0.020, (0.010, -0.015), k1=K1)
    rep = run(s.project, BundleConfig(interior="self-calibration", calibrate=("c", "pp", "k1")))
    cam, = rep.cameras
    assert sorted(cam.held) == ["c", "x0", "y0"] and cam.estimated == ["k1"]
    assert cam.value("c") == pytest.approx(152.0) and cam.sigma("c") == 0.0  # held at the given value
    held = [w for w in rep.warnings if "not determinable" in w]
    assert len(held) == 3 and all("held at its given value" in w for w in held)
    assert abs((cam.value("k1") - true.distortion.k1) / cam.sigma("k1")) < 3.0
    assert rep.redundancy == run(s.project, BundleConfig(interior="self-calibration", calibrate=("k1",))).redundancy


def corner_control_only(project):
    """Only the four block corners stay full control: the other control becomes tie points."""
    ctrl = [g for g in project.points.values() if g.role in ("control", "horizontal", "vertical")]
    full = [g for g in ctrl if g.role == "control"]
    xy = np.array([[g.X, g.Y] for g in full])
    corners = {full[int(np.argmin(xy @ d))].id for d in ([1, 1], [1, -1], [-1, 1], [-1, -1])}
    for g in ctrl:
        if g.id not in corners:
            project.points[g.id] = GroundPoint(id=g.id, role="tie")
    return corners


def test_gnss_with_four_corner_control_matches_the_fully_controlled_block():
    s = gnss_block(4, 12, seed=3)
    full = run(s.project, BundleConfig(snooping=False))
    corners = corner_control_only(s.project)
    assert len(corners) == 4
    gnss = run(s.project, BundleConfig(prior_eo_sigma=(0.05, 0.05, 0.05), initial="approx", snooping=False))
    corners_only = run(s.project, BundleConfig(snooping=False, initial="approx"))  # the block bends between them
    full_rmse, gnss_rmse = np.array(full.check_rmse_m), np.array(gnss.check_rmse_m)
    assert len(gnss.check_residuals) == len(full.check_residuals) > 50
    assert (gnss_rmse <= 1.5 * full_rmse).all(), (gnss_rmse, full_rmse)
    assert corners_only.check_rmse_m[2] > 3 * gnss_rmse[2]
    # the GNSS residuals are in the report, tested like any other observation
    tests = gnss.orientation_tests
    assert len(tests) == 3 * 48 and {t.element for t in tests} == {"X0 (GNSS)", "Y0 (GNSS)", "Z0 (GNSS)"}
    assert all(0.0 < t.r < 1.0 for t in tests) and max(abs(t.w) for t in tests) < 4.0
    assert gnss.counts["prior_eo_observations"] == 144


def test_a_gnss_blunder_is_found_by_data_snooping():
    s = gnss_block(3, 12)
    bad = s.project.photos[7]
    a = bad.approx_eo
    bad.approx_eo = ExteriorOrientation(a.X0, a.Y0, a.Z0 + 1.0, a.omega_deg, a.phi_deg, a.kappa_deg)
    rep = run(s.project, BundleConfig(prior_eo_sigma=(0.05, 0.05, 0.05), initial="approx", snooping_test="w"))
    removed = [d for d in rep.details["removed"] if d.get("direct")]
    assert (removed[0]["photo"], removed[0]["direct"]) == (bad.id, "Z0 (GNSS)") and removed[0]["w"] > 10
    assert all(abs(d["w"]) < 4 for d in removed[1:])  # (the same round may take a marginal one elsewhere)
    flagged = {(t.photo_id, t.element): t for t in rep.orientation_tests if t.flagged}
    assert flagged[(bad.id, "Z0 (GNSS)")].v == pytest.approx(1.0, abs=0.15)
    assert len(rep.orientation_tests) == 3 * 36


def test_lever_arm_and_strip_shift():
    """GNSS antenna 1.5 m above the camera and a per-strip shift of the GNSS solution: given the lever arm and
    the shift model, the projection centres come out right and the shifts are estimated."""
    lever = (0.2, -0.1, 1.5)
    shifts = {0: (0.3, -0.2, 0.5), 1: (-0.4, 0.1, -0.3), 2: (0.0, 0.3, 0.2)}
    s = gnss_block(3, 12, lever_arm=lever, shift_m=shifts)
    cfg = dict(prior_eo_sigma=(0.05, 0.05, 0.05), initial="approx", snooping=False)
    naive = run(s.project, BundleConfig(**cfg))
    rep = run(s.project, BundleConfig(gnss_lever_arm_m=lever, gnss_drift="shift", **cfg))
    z_err = [rep.photos[p].Z0 - s.truth_eo[p].Z0 for p in rep.photos]
    z_naive = [naive.photos[p].Z0 - s.truth_eo[p].Z0 for p in naive.photos]
    assert np.sqrt(np.mean(np.square(z_err))) < 0.1 < np.sqrt(np.mean(np.square(z_naive)))
    assert rep.sigma0 < naive.sigma0
    shift = {n: p for n, p in rep.details["gnss_parameters"].items()}
    for k, sh in shifts.items():
        for a, v in zip("XYZ", sh):
            est, sig = shift[f"GNSS strip {k} shift {a} (m)"]
            assert abs(est - v) < 3 * sig + 0.02, (k, a, est, v, sig)


def _redundancy_sum(rep):
    r_img = np.nansum(rep.residuals.r)
    r_ctl = sum(t.r for t in rep.control_tests if not t.flagged)
    r_dir = sum(t.r for t in rep.orientation_tests if not t.flagged)
    return r_img + r_ctl + r_dir


@pytest.mark.parametrize("case", ["self-calibration", "gnss", "both", "shift+drift", "ebner"])
def test_redundancy_numbers_sum_to_the_redundancy(case):
    """sum(r) = n - u holds only when the cofactors of every observation include the border terms
    (camera parameters, GNSS strip parameters) exactly: a check of the bordered covariance."""
    s = gnss_block(3, 10, seed=4)
    with_camera_error(s, 0.020, (0.010, -0.015), k1=K1)
    kw = {"self-calibration": dict(interior="self-calibration", calibrate=("k1", "k2", "p1")),
          "gnss": dict(prior_eo_sigma=(0.05, 0.05, 0.05, 0.01, 0.01, 0.02), initial="approx"),
          "both": SELFCAL_GNSS,
          "shift+drift": dict(SELFCAL_GNSS, gnss_drift="shift+drift"),
          "ebner": dict(SELFCAL_GNSS, camera_model="ebner", calibrate=("c", "pp", "all"))}[case]
    rep = run(s.project, BundleConfig(snooping=False, **kw))
    assert _redundancy_sum(rep) == pytest.approx(rep.redundancy, rel=1e-6)
    if case == "ebner":  # c, x0, y0 and Ebner's b1..b12; what the block cannot separate is held and named
        cam, = rep.cameras
        assert len(cam.estimated) + len(cam.held) == 15 and "b1" in cam.estimated
        assert any("Ebner" in n for n in cam.notes)


def test_reports_show_the_camera_and_the_gnss_tests(tmp_path):
    from triplet_at.core.html_report import write_html_report

    s = gnss_block(3, 10)
    with_camera_error(s, 0.020, (0.010, -0.015), k1=K1)
    rep = run(s.project, BundleConfig(**SELFCAL_GNSS))
    text = rep.brief()
    assert "camera synthetic (Brown (project convention)):" in text and "GNSS/INS observations: 90" in text
    assert any(line.strip().startswith("c = 152.0") and "t = " in line for line in text.splitlines())
    summary = rep.summary()
    assert summary["cameras"][0]["parameters"]["c"]["sigma"] == pytest.approx(rep.cameras[0].sigma("c"))
    assert len(summary["orientation_tests"]) == 90
    html = write_html_report(tmp_path / "r.html", s.project, rep).read_text(encoding="utf-8")
    assert "Estimated camera synthetic" in html and "GNSS/INS observations tested (90; flagged: " in html
    strip = gnss_block(1, 12)
    held = run(strip.project, BundleConfig(interior="self-calibration", calibrate=("c", "pp", "k1")))
    html = write_html_report(tmp_path / "s.html", strip.project, held).read_text(encoding="utf-8")
    assert html.count("held: not determinable by this block") == 3


def test_independent_check_points_are_intersected_with_the_estimated_camera():
    s = gnss_block(3, 10, seed=4)
    with_camera_error(s, 0.020, (0.010, -0.015), k1=K1)
    calibrated = run(s.project, BundleConfig(**dict(SELFCAL_GNSS, check_points_as_ties=False)))
    nominal = run(s.project, BundleConfig(prior_eo_sigma=(0.05, 0.05, 0.05), initial="approx",
                                          check_points_as_ties=False))
    assert len(calibrated.check_residuals) == len(nominal.check_residuals) > 40
    assert calibrated.check_rmse_m[2] < 0.8 * nominal.check_rmse_m[2]


def test_gnss_from_an_opk_file(tmp_path):
    """The observed centres from an omega-phi-kappa file (gnss_opk) instead of approx_eo: the same solution."""
    from triplet_at.core.formats.registry import EXPORTERS

    s = gnss_block(3, 10)
    opk, = EXPORTERS["opk"].write(s.project, None, tmp_path / "gnss.txt")
    from_approx = run(s.project, BundleConfig(prior_eo_sigma=(0.05, 0.05, 0.05), initial="approx"))
    for p in s.project.photos:
        p.approx_eo = None
    from_opk = run(s.project, BundleConfig(prior_eo_sigma=(0.05, 0.05, 0.05), gnss_opk=str(opk)))
    assert len(from_opk.orientation_tests) == 90
    np.testing.assert_allclose(from_opk.check_rmse_m, from_approx.check_rmse_m, rtol=1e-3)
    with pytest.raises(SolveError, match="GNSS"):
        (tmp_path / "other.txt").write_text("# PhotoID, X, Y, Z, Omega, Phi, Kappa\nnone, 1, 2, 3, 0, 0, 0\n")
        run(s.project, BundleConfig(prior_eo_sigma=(0.05, 0.05, 0.05), gnss_opk=str(tmp_path / "other.txt")))
