"""Data snooping in the bundle: control tested with the image points, the global test, w and tau."""
import json

import numpy as np
import pytest

from triplet_at.core.bundle import BundleConfig
from triplet_at.core.samples import strasbourg_project
from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic import make_strip


def _control_ids(project):
    return sorted(q for q, g in project.points.items() if g.role == "control")


@pytest.mark.parametrize("axis", ["X", "Y", "Z"])
def test_a_control_coordinate_off_by_1000_m_is_named_and_the_check_points_stay_clean(axis):
    s = make_strip(10, seed=3, extra_points=True)
    pid = _control_ids(s.project)[1]
    g = s.project.points[pid]
    setattr(g, axis, getattr(g, axis) + 1000.0)
    rep = solve_project(s.project, "bundle")
    assert rep.converged
    assert rep.flagged_control == [(pid, axis)]
    # the point's image coordinates are not blamed for it
    assert not [f for f in rep.residuals.flagged_axes if f[1] == pid]
    assert max(rep.check_rmse_m) < 0.3
    t = {(c.point_id, c.axis): c for c in rep.control_tests}
    bad = t[(pid, axis)]
    assert bad.flagged and abs(bad.v_m - 1000.0) < 1.0  # given minus adjusted
    assert abs(bad.w) > rep.snooping["critical"]
    others = [c for c in rep.control_tests if not c.flagged]
    assert others and all(np.isfinite(c.r) and 0 <= c.r <= 1 for c in others)
    assert all(abs(c.w) < 3.3 for c in others if np.isfinite(c.w))
    summary = json.loads(json.dumps(rep.summary()))
    assert summary["flagged_control"] == [[pid, axis]]
    assert summary["global_test"]["passed"]  # after the removal the a-priori sigma is confirmed
    assert "tau" in rep.snooping["reason"] and rep.snooping["test"] == "w"


def _block_with_sigma_twice_the_apriori():
    s = make_strip(25, n_strips=4, seed=4, extra_points=True, image_sigma_um=10.0, with_fiducials=False,
                   control_noise=True, with_approximations=True)
    s.project.settings.image_sigma_um = 5.0  # a-priori: half the true 10 um
    return s


def test_global_test_rejects_a_sigma_half_the_true_one_and_tau_keeps_the_sound_observations():
    s = _block_with_sigma_twice_the_apriori()
    auto = solve_project(s.project, "bundle")
    w = solve_project(s.project, "bundle", BundleConfig(snooping_test="w"))
    tau = solve_project(s.project, "bundle", BundleConfig(snooping_test="tau"))
    gt = auto.global_test
    assert not gt.passed and gt.statistic > gt.upper
    assert 8.5 < gt.suggested_sigma_image_um < 11.5  # ~2 x the a-priori 5 um
    assert auto.snooping["test"] == "tau" and "rejects the a-priori sigma" in auto.snooping["reason"]
    n_w, n_tau = len(w.details["removed"]), len(tau.details["removed"])
    assert n_tau <= 3 and n_w >= 10 * max(n_tau, 1)
    assert len(auto.details["removed"]) == n_tau
    assert "w-test removes sound observations" in w.snooping["reason"]
    # the sound observations the w-test throws away do not improve the check points
    assert np.mean(tau.check_rmse_m) <= np.mean(w.check_rmse_m) * 1.1
    # the same data with the a-priori sigma the global test suggests: accepted, and nothing removed
    good = solve_project(s.project, "bundle", BundleConfig(image_sigma_um=gt.suggested_sigma_image_um))
    assert good.global_test.passed and good.snooping["test"] == "w" and len(good.details["removed"]) <= n_tau + 2


def test_several_blunders_removed_per_round_as_one_at_a_time(monkeypatch):
    """Removing every independent outlier of a round finds what removing one per re-adjustment finds."""
    import triplet_at.core.bundle as bundle
    s = make_strip(30, n_strips=2, seed=8, extra_points=True, n_blunders=12, blunder_um=80.0, with_fiducials=False,
                   with_approximations=True)
    rep = solve_project(s.project, "bundle")
    removed = {(d["photo"], d["point"]) for d in rep.details["removed"]}
    planted = {(ph, pt) for ph, pt, _, _ in s.blunders}
    assert rep.global_test.passed
    assert rep.snooping["rounds"] < len(removed) / 2  # several removals per round
    # each removal is at a planted blunder (on a point of 2-3 rays possibly the partner ray: equal w); the
    # blunders not found fall on coordinates hardly checked (r ~ 0)
    assert {pt for _, pt in removed} <= {pt for _, pt in planted}
    original = bundle._independent_outliers

    def one_at_a_time(*args):
        picks = original(*args)
        return picks[:1]

    monkeypatch.setattr(bundle, "_independent_outliers", one_at_a_time)
    seq = solve_project(s.project, "bundle")
    # the same points (which ray of a 2-3 ray point takes the blame is a tie broken by rounding)
    assert {pt for _, pt in ((d["photo"], d["point"]) for d in seq.details["removed"])} == {pt for _, pt in removed}
    assert seq.snooping["rounds"] == len(seq.details["removed"]) == len(removed)
    assert rep.sigma0 == pytest.approx(seq.sigma0, rel=0.02)
    assert np.allclose(rep.check_rmse_m, seq.check_rmse_m, rtol=0.15)


def test_strasbourg_control_410_y_fails_its_test():
    """DBAT does not test the control; with the control tested 410 Y (2.4 cm, r 0.11) has w 3.7 > 3.29."""
    rep = solve_project(strasbourg_project("op0", "weighted"), "bundle")
    assert rep.flagged_control == [("410", "Y")]
    assert rep.snooping["global_test_before"]["sigma0"] == pytest.approx(0.984904, abs=3e-6)
    assert rep.global_test.passed


def test_snooping_cap_is_relative_and_reaching_it_is_a_warning():
    s = _block_with_sigma_twice_the_apriori()
    rep = solve_project(s.project, "bundle", BundleConfig(snooping_test="w", max_snooping_fraction=0.01))
    assert rep.snooping["cap_reached"]
    n = len(rep.details["removed"])
    assert n == rep.snooping["cap"]
    assert any(f"stopped at its cap: {n} observations removed" in w for w in rep.warnings)


def test_control_tested_but_kept_when_its_snooping_is_off():
    rep = solve_project(strasbourg_project("op0", "weighted"), "bundle", BundleConfig(snoop_control=False))
    assert rep.flagged_control == [] and not rep.details["removed"]
    assert rep.sigma0 == pytest.approx(0.984904, abs=3e-6)
    worst = max(rep.control_tests, key=lambda c: abs(c.w) if np.isfinite(c.w) else 0)
    assert (worst.point_id, worst.axis) == ("410", "Y") and worst.w == pytest.approx(3.69, abs=0.01)


def test_auto_keeps_the_w_test_when_sigma0_is_below_the_lower_bound():
    """A pessimistic a-priori sigma (sigma0 far below 1) is no sign of gross errors: "auto" keeps Baarda's
    w-test instead of a tau-test that, with sigma0 ~ 0, would reject sound observations."""
    s = make_strip(12, seed=2, image_sigma_um=0.5)  # noise 0.5 um against the a-priori 5 um
    rep = solve_project(s.project, "bundle", BundleConfig(snooping_test="auto"))
    assert rep.global_test is not None and rep.global_test.statistic < rep.global_test.lower
    assert rep.snooping["test"] == "w" and "below the lower bound" in rep.snooping["reason"]
    assert not rep.flagged_control and rep.snooping["removed"] == 0
