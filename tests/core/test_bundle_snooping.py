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
    assert "looks too optimistic" in auto.snooping["reason"] and 1.7 < auto.sigma0 < 2.3
    assert set(auto.snooping["removed_by_test"]) <= {"tau"}  # every round: the global test keeps rejecting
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


def _strip_with_one_blunder(seed=5, image_sigma_um=5.0, student_t_um=None, n_photos=15, n_strips=2):
    """Two strips with one 150 um blunder; N(0, image_sigma_um) noise, or (``student_t_um``) noise of
    that scale drawn from Student's t with 3 degrees of freedom: heavy tails like automatic ties' (a few
    rays at 4-6 sigma among sound ones). The a-priori image sigma is 5 um."""
    s = make_strip(n_photos, n_strips=n_strips, seed=seed, extra_points=True, with_fiducials=False,
                   with_approximations=True, control_noise=True, n_blunders=1, blunder_um=150.0,
                   image_sigma_um=0.01 if student_t_um else image_sigma_um)
    s.project.settings.image_sigma_um = 5.0
    if student_t_um:
        rng = np.random.default_rng(seed + 11)
        for photo in s.project.photos:
            for m in photo.measurements:  # fiducial-frame mm
                m.x += student_t_um * rng.standard_t(3) * 1e-3
                m.y += student_t_um * rng.standard_t(3) * 1e-3
    return s


def _all_sigmas_scaled(project, factor):
    project.settings.image_sigma_um *= factor
    for g in project.points.values():
        g.sigma_m = tuple(None if v is None else v * factor for v in g.sigma_m)
    return project


def _removals(rep):
    return [(d["photo"], d["point"], d["axis"]) for d in rep.details["removed"]]


def test_one_blunder_among_many_good_observations_is_the_one_removed():
    """The blunder makes the global test reject (sigma0 1.6): tau while it does, Baarda's w once it is out."""
    s = _strip_with_one_blunder()
    rep = solve_project(s.project, "bundle")
    before = rep.snooping["global_test_before"]
    assert before["statistic"] > before["upper"]
    (photo, point, axis, _), = s.blunders
    assert _removals(rep) == [(photo, point, axis)]
    assert 0.9 < rep.sigma0 < 1.1 and rep.global_test.passed
    assert rep.snooping["removed_by_test"] == {"tau": 1} and rep.snooping["test"] == "w"
    assert "re-run every round" in rep.snooping["reason"] and "accepts the a-priori sigma" in rep.snooping["reason"]


def test_a_blunder_that_inflates_sigma0_sets_off_no_avalanche_of_removals():
    """Heavy-tailed sound rays and a priori sigma a little pessimistic, as with automatic ties: once the blunder
    is out sigma0 is 0.81, below the global test's lower bound. Tau kept on there (sigma0 shrinking with every
    removal) removed 7; "auto" goes back to the w-test and decides what the w-test decides."""
    s = _strip_with_one_blunder(seed=6, student_t_um=2.5, n_photos=20, n_strips=3)
    auto = solve_project(s.project, "bundle")
    w = solve_project(s.project, "bundle", BundleConfig(snooping_test="w"))
    (photo, point, axis, _), = s.blunders
    assert auto.snooping["global_test_before"]["sigma0"] > 1.15
    assert _removals(auto)[0] == (photo, point, axis)
    assert sorted(_removals(auto)) == sorted(_removals(w)) and len(_removals(auto)) <= 3
    assert auto.snooping["removed_by_test"]["tau"] == 1
    assert auto.sigma0 == pytest.approx(w.sigma0, rel=1e-6) and auto.global_test.statistic < auto.global_test.lower
    assert "pessimistic" in auto.snooping["reason"]


@pytest.mark.parametrize("case", ["one blunder", "sigma twice the a-priori"])
def test_auto_decides_the_same_with_all_a_priori_sigmas_divided_by_10(case):
    """Scale-free where the a-priori sigmas are optimistic: divided by 10 (images and control) the global test
    rejects every round and tau decides what w and tau decided (tau = w / sigma0 with sigma0 ~ 1 there)."""
    make = _strip_with_one_blunder if case == "one blunder" else _block_with_sigma_twice_the_apriori
    rep = solve_project(make().project, "bundle")
    small = solve_project(_all_sigmas_scaled(make().project, 0.1), "bundle")
    assert _removals(small) == _removals(rep)
    assert small.sigma0 == pytest.approx(10 * rep.sigma0, rel=1e-6)
    assert set(small.snooping["removed_by_test"]) <= {"tau"}
    assert np.allclose(small.check_rmse_m, rep.check_rmse_m, atol=1e-6)


def test_auto_says_when_all_a_priori_sigmas_are_10_times_pessimistic():
    """Multiplied by 10 the sigmas make the w-test blind to the blunder (w 1.3): not scale-free on that side
    (a sigma0 under 1 keeps w, see reliability.round_test), but the global test, the reason and the suggested sigma say it."""
    s = _strip_with_one_blunder()
    rep = solve_project(_all_sigmas_scaled(s.project, 10.0), "bundle")
    gt = rep.global_test
    assert gt.statistic < gt.lower and 1.2 < gt.suggested_sigma_image_um / 5.0 < 2.0  # 8 um of the a-priori 50
    assert rep.snooping["test"] == "w" and "pessimistic" in rep.snooping["reason"]
    assert f"{gt.suggested_sigma_image_um:.2f} um: solve again with it" in rep.snooping["reason"]
    assert any("global test REJECTED" in w for w in rep.warnings)


def test_a_point_whose_largest_statistic_waits_loses_no_other_ray_meanwhile():
    """The bundled synthetic strip: its planted blunders are 1-09C x on 1-08 and 1-06U y on 1-06. In the
    first round 1-08's neighbourhood is taken by 1-09C, so 1-06U's largest statistic (on 1-06) has to wait;
    its smaller one on 1-05 used to be removed in its place, then the one on 1-07, and the point was lost.
    Now the point waits as a whole and the right rays go: exactly the two planted blunders."""
    from triplet_at.core.project_file import load_project
    from triplet_at.core.samples import SYNTHETIC_PROJECT

    rep = solve_project(load_project(SYNTHETIC_PROJECT), "bundle")
    removed = sorted((d["photo"], d["point"], d["axis"]) for d in rep.details["removed"])
    assert removed == [("1-06", "1-06U", "y"), ("1-08", "1-09C", "x")]
    assert not any("no longer determined" in w for w in rep.warnings)
    assert rep.global_test.passed


def test_a_point_left_undetermined_by_snooping_is_left_out_not_pending():
    """A y-parallax blunder on a tie of two rays: snooping removes one ray, the other cannot determine the point.
    That ray is "left out" by the solve -- not "inactive" (the operator did not switch it off), and the residual
    table does not say a re-solve is pending for it (none would change it)."""
    from collections import Counter

    from triplet_at.core import diagnostics as dg
    from triplet_at.core.report import FLAG_BLUNDER, FLAG_LEFT_OUT

    s = make_strip(10, seed=0, extra_points=True)
    p = s.project
    rays = Counter(m.point_id for _, m in p.iter_measurements() if m.active)
    pid = sorted(q for q, n in rays.items() if n == 2 and p.point_role(q) == "tie")[0]
    photo, m = next((ph, m) for ph, m in p.iter_measurements() if m.point_id == pid)
    m.y += 0.3 if m.unit == "mm" else 30.0  # 300 um across the flight line
    rep = solve_project(p, "bundle")
    flags = sorted(f for ph, pt, f in zip(rep.residuals.photo_ids, rep.residuals.point_ids, rep.residuals.flags)
                   if pt == pid)
    assert flags == sorted([FLAG_BLUNDER, FLAG_LEFT_OUT])
    assert any(pid in w and "no longer determined" in w for w in rep.warnings)
    # two rays: the y-parallax shows the error but cannot say which image holds it -- both are named
    (entry,) = [e for e in rep.details["removed"] if e.get("point") == pid]
    both = {ph.id for ph, m_ in p.iter_measurements() if m_.point_id == pid}
    (other,) = both - {entry["photo"]}
    assert entry["axis"] == "y" and (other, "y") in {(t["photo"], t["axis"]) for t in entry["not_located"]}
    assert all(abs(t["rho"]) > 0.999 for t in entry["not_located"])
    (line,) = [w for w in rep.warnings if w.startswith(f"point {pid}: ") and "not located" in w]
    assert f"photo {photo.id}" in line and f"photo {entry['photo']}" in line
    states = {o.state for o in dg.observation_rows(p, rep) if o.point == pid}
    assert states == {"blunder", "left out by the solve"}
    assert not any(o.state.endswith("pending)") for o in dg.observation_rows(p, rep))
    # the histogram's standardised residuals leave it out like a switched-off one
    assert len(dg.finite_w(rep)) == np.isfinite(np.asarray(rep.residuals.w)[
        [f not in ("inactive", FLAG_LEFT_OUT) for f in rep.residuals.flags]]).sum()
