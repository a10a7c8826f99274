"""The strip methods on the situations of real jobs (issue 12): a dense digital strip at any image
sigma, a control coordinate off by 1000 m, a strip with a break, an a-priori sigma that is wrong."""
import numpy as np
import pytest

from triplet_at.core.solve import solve_project
from triplet_at.core.strip import StripConfig
from triplet_at.core.synthetic_cases import dense_strip, set_image_sigma
from triplet_at.core.window import equilibrated_condition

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


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("axis, which", [("Z", 0), ("X", 5), ("Y", 11)])
def test_control_blunder_of_1000_m_is_named(method, axis, which):
    """One control coordinate off by 1000 m: the method names that point and axis, nothing else, and the
    check points come out as without the blunder."""
    from triplet_at.core.synthetic import make_strip
    from triplet_at.core.synthetic_cases import control_blunder

    s, q = control_blunder(axis=axis, which=which, size_m=1000.0)
    rep = solve_project(s.project, method)
    clean = solve_project(make_strip(10, seed=22).project, method)
    assert rep.flagged_control == [(q, axis)]
    bad = next(c for c in rep.control_tests if c.flagged)
    assert abs(bad.v_m - 1000.0) < 1.0  # given - adjusted
    assert abs(bad.w) > 100 and 0 < bad.r <= 1 and bad.mdb_m > 0
    others = [c for c in rep.control_tests if not c.flagged]
    assert len(others) >= 30 and all(not np.isfinite(c.w) or abs(c.w) < 3.29 for c in others)
    np.testing.assert_allclose(rep.check_rmse_m, clean.check_rmse_m, atol=0.05)  # one control coordinate fewer
    assert max(rep.check_rmse_m) < 0.2
    assert rep.global_test is not None and rep.global_test.passed
    summary = rep.summary()
    assert summary["flagged_control"] == [[q, axis]]
    assert summary["global_test"]["passed"] and summary["snooping"]["removed_control"] == 1


def test_control_tests_cover_every_control_coordinate():
    """The paper's C&GS path (cantilever chain, 7-parameter and polynomial fit): the control fit's
    redundancy numbers and v'Pv add up with the windows' to the strip solution's."""
    from triplet_at.core.synthetic import make_strip

    s = make_strip(10, seed=23)
    cfg = StripConfig.from_project(s.project, 3)
    cfg.fit = "cantilever"
    rep = solve_project(s.project, "triplets", cfg)
    n_ctrl = sum(1 for g in s.project.points.values() if g.role == "control")
    assert len(rep.control_tests) == 3 * n_ctrl and not rep.flagged_control
    r = np.array([c.r for c in rep.control_tests])
    parts = rep.details["sigma0_parts"]
    # the redundancy numbers of the fit sum to its redundancy (ties of other strips: none here)
    assert np.isclose(r.sum(), parts["control_fit"]["redundancy"], atol=1e-6)
    assert rep.redundancy == parts["windows"]["redundancy"] + parts["control_fit"]["redundancy"]
    vpv = parts["windows"]["vpv"] + parts["control_fit"]["vpv"]
    assert np.isclose(rep.sigma0, np.sqrt(vpv / rep.redundancy))
    assert rep.global_test.redundancy == rep.redundancy and rep.global_test.lower < rep.global_test.statistic


def test_wrong_a_priori_sigma_global_test_and_tau():
    """True image sigma 10 um, a-priori 5 um: the global test rejects the a-priori sigma and says so; the
    w-test (a-priori sigma) removes good image points and control, Pope's tau-test (estimated sigma0)
    keeps them; the report says which test was used and why."""
    from triplet_at.core.synthetic import make_strip
    from triplet_at.core.synthetic_cases import set_image_sigma

    s = make_strip(10, seed=23, image_sigma_um=10.0, extra_points=True)
    set_image_sigma(s, 5.0)
    s.project.settings.snooping_test = "w"
    rep_w = solve_project(s.project, "triplets")
    assert not rep_w.global_test.passed and rep_w.global_test.statistic > rep_w.global_test.upper
    assert 6.0 < rep_w.global_test.suggested_sigma_image_um < 12.0  # after the w-test removed the largest residuals
    assert rep_w.snooping["test"] == "w" and "rejects" in rep_w.snooping["reason"] and "--test tau" in rep_w.snooping["reason"]
    assert any("global test REJECTED" in w for w in rep_w.warnings)
    s.project.settings.snooping_test = "tau"
    rep_t = solve_project(s.project, "triplets")
    assert rep_t.snooping["test"] == "tau" and "Pope" in rep_t.snooping["reason"]
    assert rep_t.snooping["removed"] < rep_w.snooping["removed"] and rep_t.snooping["removed"] <= 1
    assert 1.5 < rep_t.sigma0 < 2.5
    s.project.settings.snooping_test = "auto"  # the windows' global tests reject: tau, as the bundle's "auto"
    rep_a = solve_project(s.project, "triplets")
    assert rep_a.snooping["test"] == "tau" and "looks too optimistic" in rep_a.snooping["reason"]
    assert rep_a.snooping["removed"] == rep_t.snooping["removed"]


@pytest.mark.parametrize("method", METHODS)
def test_strip_break_is_said_in_words_and_the_parts_solved(method):
    """Photos 1-04, 1-05, 1-06 share no point (1-05 lost its triple overlap): the solve says where the strip
    breaks and, with control at both ends, solves the two parts as separate strips."""
    from triplet_at.core.synthetic_cases import broken_strip

    s, ids = broken_strip()
    rep = solve_project(s.project, method)
    text = f"photos {', '.join(ids)} share no point: the strip breaks between {ids[0]} and {ids[2]}"
    assert any(w.startswith(text) and "solved as 2 separate strips" in w for w in rep.warnings), rep.warnings
    assert len(rep.details["control_fit"]) == 2 and set(rep.photos) == set(s.truth_eo)
    assert max(rep.check_rmse_m) < 1.5  # each part is held at one end only


def test_strip_break_without_control_for_a_part_stops_with_the_message():
    from triplet_at.core.report import SolveError
    from triplet_at.core.synthetic_cases import broken_strip

    s, ids = broken_strip()
    last = [p for p in s.project.photos if p.position >= 8]
    for p in last:
        for m in p.measurements:
            g = s.project.points.get(m.point_id)
            if g is not None and g.role == "control":
                g.role = "tie"
    with pytest.raises(SolveError) as e:
        solve_project(s.project, "triplets")
    msg = str(e.value)
    assert msg.startswith(f"photos {', '.join(ids)} share no point: the strip breaks between {ids[0]} and {ids[2]}")
    assert "the part 1-05..1-10 sees 0 planimetric and 0 height control point(s)" in msg
    assert ids[1] in e.value.photos


def test_a_strip_with_nothing_measured_says_so_not_a_break_between_every_photo():
    """Photos just added (no image point yet): one line saying nothing is measured, not a break between every
    pair of photos and every part too short (what the GUI showed after the new-project wizard)."""
    from triplet_at.core.report import SolveError
    from triplet_at.core.synthetic import make_strip

    project = make_strip(6, seed=1).project
    for p in project.photos:
        p.measurements = [m for m in p.measurements if m.kind == "fiducial"]
    with pytest.raises(SolveError) as e:
        solve_project(project, "triplets")
    msg, ids = str(e.value), [p.id for p in project.photos]
    assert msg.startswith(f"no image points are measured on the photos of the strip {ids[0]}..{ids[-1]}: ")
    assert "break" not in msg and e.value.photos == ids


def test_pairs_break_where_two_photos_share_too_few_points():
    from triplet_at.core.report import SolveError
    from triplet_at.core.synthetic_cases import dense_strip

    s = dense_strip(10, per_photo=40, noise_um=5.0)
    a, b = s.project.photos[4], s.project.photos[5]
    def points(p):
        return {m.point_id for m in p.measurements if m.kind != "fiducial"}

    drop = set(sorted(points(a) & points(b))[:-3])  # three points left in common
    b.measurements = [m for m in b.measurements if m.point_id not in drop]
    text = f"photos {a.id} and {b.id} share only 3 points: the strip breaks between {a.id} and {b.id}"
    rep = solve_project(s.project, "pairs")  # control at both ends: two strips
    assert any(w.startswith(text) for w in rep.warnings) and len(rep.details["control_fit"]) == 2
    for p in s.project.photos[6:]:  # no control after the break: stop with the message
        for q in points(p):
            if s.project.points[q].role == "control":
                s.project.points[q].role = "tie"
    with pytest.raises(SolveError, match=text):
        solve_project(s.project, "pairs")


def test_iteration_cap_is_a_warning_with_the_remaining_change(monkeypatch):
    """At the iteration cap a window whose solution no longer moves is kept with a warning that gives the
    last change; one that still moves is an error that gives it too."""
    import triplet_at.core.window as window
    from triplet_at.core.report import SolveError
    from triplet_at.core.synthetic import make_strip

    s = make_strip(10, seed=22)
    cfg = StripConfig.from_project(s.project, 3)
    cfg.window.max_iterations = 2
    with pytest.raises(SolveError, match=r"did not converge in 2 iterations \(the last change was [0-9.]+e-0[0-9] model"):
        solve_project(s.project, "triplets", cfg)
    monkeypatch.setattr(window, "ITERATION_CAP_ACCEPT", 1e-2)
    rep = solve_project(s.project, "triplets", cfg)
    notes = [w for w in rep.warnings if "iteration cap of 2 reached; the last change was" in w]
    assert len(notes) == 8 and rep.converged
    assert max(rep.check_rmse_m) < 0.5


def test_tau_critical_value():
    from triplet_at.core.reliability import critical_value, tau_critical_value

    f = np.array([2, 4, 10, 100, 100000])
    tau = tau_critical_value(0.001, f)
    assert (tau < np.sqrt(f)).all() and np.all(np.diff(tau) > 0)
    assert abs(tau[-1] - critical_value(0.001)) < 1e-3 and tau_critical_value(0.001, 1) == np.inf
    assert np.isclose(tau_critical_value(0.001, 10), tau[2])


def test_dense_strip_with_tau_snooping_does_not_depend_on_the_a_priori_sigma(dense):
    """Pope's tau-test standardises with the estimated sigma0: with snooping on, the a-priori sigma (all
    sigmas scaled alike) changes neither what is removed nor the coordinates."""
    out = {}
    for sigma in (0.5, 2.0, 20.0):
        set_image_sigma(dense, sigma, control_factor=sigma / 2.0)
        dense.project.settings.snooping_test = "tau"
        out[sigma] = solve_project(dense.project, "triplets")
        set_image_sigma(dense, 2.0, control_factor=2.0 / sigma)
        dense.project.settings.snooping_test = "w"
    ref = out[2.0]
    for sigma, rep in out.items():
        assert rep.residuals.flagged_axes == ref.residuals.flagged_axes and rep.flagged_control == ref.flagged_control
        assert rep.snooping["test"] == "tau"
        for q, x in ref.points.items():  # the model stage converges to 10 um (ModelAdjustmentConfig.tolerance_m)
            np.testing.assert_allclose(rep.points[q], x, atol=1e-4)


def test_control_blunder_in_a_block_is_named_alone():
    """Two strips tied by shared points: a 1000 m error in one strip's control moves the ties of the
    other strip's fit, so the strips are tested one removal a round and only the blunder is named."""
    from triplet_at.core.synthetic import make_strip

    s = make_strip(10, seed=22, n_strips=2)
    q = sorted(q for q, g in s.project.points.items() if g.role == "control")[3]
    s.project.points[q].Y += 1000.0
    rep = solve_project(s.project, "triplets")
    assert rep.flagged_control == [(q, "Y")] and rep.global_test.passed
    assert max(rep.check_rmse_m) < 0.3


@pytest.mark.parametrize("photo, sign", [("1-08", -1), ("1-08", 1), ("1-09", 1), ("1-10", -1), ("1-10", 1)])
def test_x_error_on_a_three_ray_control_point_blames_no_good_control(photo, sign):
    """The synthetic sample's control point 1-09C (seen on 1-08, 1-09, 1-10) with a 150 um x-error on one
    image: the triplet tests its three x coordinates by one condition, so the error is detected but not
    located. No image is rejected at random (before, the wrong photo was, and then the model stage threw
    out the good control coordinates 1-09C X/Z); the point is reported with its three photos and the hand
    check that can tell the photo."""
    import json
    from pathlib import Path

    from triplet_at.core.project_file import load_project

    syn = Path(__file__).resolve().parents[2] / "resources" / "synthetic"
    truth = json.loads((syn / "truth.json").read_text())["images"]
    p = load_project(syn / "synthetic-strip.tat")
    m = p.photo("1-08").find("1-09C")
    m.x, m.y = truth["1-08/1-09C"]  # the planted error moved to the photo of the case
    p.photo(photo).find("1-09C").x += sign * 1.5  # px of 0.1 mm
    rep = solve_project(p, "triplets")
    assert rep.flagged_control == []
    assert not [f for f in rep.residuals.flagged_axes if f[1] == "1-09C"]
    assert rep.counts["not_located_kept"] == 1 and rep.counts["not_located_removed"] == 0
    (line,) = [w for w in rep.warnings if w.startswith("point 1-09C:")]
    assert "not located" in line and "1-08, 1-09, 1-10" in line and "--check-hand" in line
    # where the model stage finds the point's control and its (unchecked, two-ray) model coordinate apart, the
    # model coordinate goes, in place of the control coordinate
    removed = rep.details["model_adjustment"]["rejected"]
    assert all(r["kind"] == "model" and r.get("not_located") for r in removed if r["point"] == "1-09C")
    assert max(rep.check_rmse_m) < 0.4
