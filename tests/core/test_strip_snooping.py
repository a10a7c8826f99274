"""The strip methods' data snooping under snooping_test "auto": the bundle's rule (core.reliability.round_test)
in every window by its own global test, and in the fit to control / the model stage by the windows' one."""
import numpy as np
import pytest
from scipy.stats import t as student_t

from triplet_at.core.reliability import above_upper_bound, global_test, round_test
from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic import make_strip
from triplet_at.core.window import WindowConfig, window_tests


def _block_with_sigma_twice_the_apriori():
    s = make_strip(25, n_strips=4, seed=4, extra_points=True, image_sigma_um=10.0, with_fiducials=False,
                   control_noise=True, with_approximations=True)
    s.project.settings.image_sigma_um = 5.0  # a-priori: half the true 10 um
    return s


def _strip_with_one_blunder(seed):
    """Two strips of 15 photos, right sigmas (5 um), one 150 um blunder."""
    return make_strip(15, n_strips=2, seed=seed, extra_points=True, with_fiducials=False, with_approximations=True,
                      control_noise=True, n_blunders=1, blunder_um=150.0, image_sigma_um=5.0)


def _solve(s, method, test):
    s.project.settings.snooping_test = test
    return solve_project(s.project, method)


@pytest.mark.parametrize("method", ["triplets", "quads"])
def test_auto_uses_tau_in_the_windows_when_the_a_priori_sigma_is_half_the_true_one(method):
    s = _block_with_sigma_twice_the_apriori()
    w, auto = _solve(s, method, "w"), _solve(s, method, "auto")
    n_w, n_auto = len(w.residuals.flagged_axes), len(auto.residuals.flagged_axes)
    assert n_w >= 50 and n_auto <= 5 and set(auto.snooping["removed_by_test"]) <= {"tau"}
    assert auto.snooping["test"] == "tau" and auto.snooping["model_stage"]["test"] == "tau"
    assert not auto.flagged_control
    reason = auto.snooping["reason"]
    assert "rejects the a-priori sigma" in reason and "looks too optimistic" in reason
    gt = auto.global_test
    assert not gt.passed and 8.5 < gt.suggested_sigma_image_um < 11.5 and 1.7 < auto.sigma0 < 2.3
    assert f"suggest an image sigma of {gt.suggested_sigma_image_um:.2f} um" in reason
    # the sound observations the w-test throws away do not improve the check points
    assert np.mean(auto.check_rmse_m) <= np.mean(w.check_rmse_m)


def test_auto_with_one_blunder_and_right_sigmas_removes_exactly_the_blunder():
    s = _strip_with_one_blunder(6)
    auto, w = _solve(s, "triplets", "auto"), _solve(s, "triplets", "w")
    planted = [(ph, pt, ax) for ph, pt, ax, _ in s.blunders]
    assert auto.residuals.flagged_axes == planted == w.residuals.flagged_axes
    assert not auto.flagged_control and auto.global_test.passed and auto.snooping["test"] == "w"
    assert sum(auto.snooping["removed_by_test"].values()) == 1
    assert "after snooping the triplets' global test accepts the a-priori sigma" in auto.snooping["reason"]


def test_auto_in_a_small_window_with_a_blunder_keeps_the_w_test():
    """A pair of a few points (redundancy 4) with a blunder: its own global test rejects, the other pairs
    accept the a-priori sigma: its w-test locates the blunder, which its tau-test (critical value ~ sqrt(4))
    cannot."""
    s = _strip_with_one_blunder(5)
    auto, w = _solve(s, "pairs", "auto"), _solve(s, "pairs", "w")
    (ph, pt, ax, _), = s.blunders
    assert auto.residuals.flagged_axes == w.residuals.flagged_axes and (ph, pt, ax) in auto.residuals.flagged_axes
    assert auto.global_test.passed and set(auto.snooping["removed_by_test"]) == {"w"}


def test_tau_in_the_model_stage_standardises_with_the_windows_sigma0():
    """The windows' sigma0 1.09 (a blunder the quadruplets cannot locate): tau by the model stage's own sigma0
    (0.35, overlapping models share images) took two sound control coordinates out."""
    s = _strip_with_one_blunder(8)
    rep = _solve(s, "quads", "auto")
    assert not rep.global_test.passed and rep.snooping["model_stage"]["test"] == "tau"
    assert rep.flagged_control == []
    assert "over the windows' sigma0 (1.086" in rep.snooping["reason"]


def test_window_tests_auto_is_the_round_test_of_every_window_where_the_others_reject_too():
    sigma0 = np.array([3.0, 2.0, 1.0, 0.2, 2.5, np.nan])
    red = np.array([8, 8, 8, 8, 0, 8])
    w = np.array([[0.5, -1.0], [2.0, np.nan], [-30.0, 0.1], [0.3, 1.5], [4.0, -0.7], [9.0, 9.0]])
    state = {"sigma0": sigma0, "redundancy": red, "w": w, "use": np.array([1, 1, 1, 1, 1, 0], bool),
             "r": np.array([[0.5, 0.5], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5], [0.5, 0.0], [0.5, 0.5]])}
    tau, scale, crit = window_tests(WindowConfig(test="auto"), state)
    own = [round_test(global_test(s0, f)) == "tau" for s0, f in zip(sigma0, red)]
    assert tau.tolist() == own == [True, True, False, False, False, False]
    # standardised with the robust sigma0 of the used, checked w (the -30 does not move it), against
    # Student's t of the windows' redundancy (32: the window without sigma0 left out); the others by w against the normal quantile
    used = [0.5, 1.0, 2.0, 30.0, 0.1, 0.3, 1.5, 4.0]
    assert scale[0] == pytest.approx(1.4826 * np.median(used), rel=1e-4)
    assert crit[0] == pytest.approx(student_t.ppf(1 - 0.0005, 32), rel=1e-9)
    assert crit[2] == pytest.approx(3.2905, abs=1e-4)
    tau_p, scale_p, crit_p = window_tests(WindowConfig(test="tau"), state)
    assert tau_p.all() and np.array_equal(scale_p, sigma0, equal_nan=True) and crit_p[0] < np.sqrt(8)
    assert not window_tests(WindowConfig(test="w"), state)[0].any()
    # one window far above its bound, the others accepting: a gross error, not a wrong sigma -> w there
    one = dict(state, sigma0=np.array([6.0, 1.0, 1.1, 0.9, 1.0, 1.0]), redundancy=np.full(6, 4))
    assert above_upper_bound(one["sigma0"], one["redundancy"]).tolist() == [True] + [False] * 5
    assert not window_tests(WindowConfig(test="auto"), one)[0].any()
