"""Relative orientation of windows: pairs, Mikhail's triplets, quadruplets."""
from pathlib import Path

import numpy as np
import pytest

from triplet_at.core.coplanarity import relative_orientation_coplanarity
from triplet_at.core.geometry import rotation_matrix
from triplet_at.core.observations import ImageObservations, collect
from triplet_at.core.synthetic import make_strip
from triplet_at.core.window import WindowConfig, WindowError, datum_mask, orient_windows, strip_windows

CALGARY = Path(__file__).resolve().parents[2] / "resources" / "calgary_pair"


def _windows(project, k, **kw):
    obs = collect(project)
    return obs, orient_windows(obs, strip_windows(list(range(len(obs.photo_ids))), k), WindowConfig(k=k, **kw))


def test_datum_counts():
    assert (~datum_mask(2)).sum() == 5
    assert (~datum_mask(3)).sum() == 11
    assert (~datum_mask(4)).sum() == 17
    # the paper: photo 2 of a triplet fixed, photo 1 has X01 = 0 and five unknowns, photo 3 six
    assert datum_mask(3).tolist() == [[True] + [False] * 5, [True] * 6, [False] * 6]


def test_triplet_count_table_is_the_papers():
    s = make_strip(10, seed=4)
    _, run = _windows(s.project, 3)
    w = run.windows[3]
    assert [(c["unknowns"], c["images"], c["equations"]) for c in w.counts] == [(5, 6, 12), (0, 9, 18), (6, 6, 12)]
    table = w.count_table()
    assert "Total" in table and table.splitlines()[-2].split()[1:] == ["11", "21", "42"]
    assert w.redundancy == 42 - 11 - 3 * 9


def test_pair_reproduces_published_relative_orientation():
    """calgary ro_test: the published answer is the coplanarity solution (left photo fixed, bx = 92 mm)."""
    rows = np.loadtxt(CALGARY / "ro_test_input.txt")
    by, bz, omega, phi, kappa = np.loadtxt(CALGARY / "ro_test_expected.txt")
    cop = relative_orientation_coplanarity(rows[:, 1:3], rows[:, 3:5], 152.15, bx=92.0)
    assert cop.converged
    assert cop.by == pytest.approx(by, abs=1e-6) and cop.bz == pytest.approx(bz, abs=1e-6)
    np.testing.assert_allclose(cop.angles, [omega, phi, kappa], atol=1e-8)
    # the rigorous collinearity least squares (k = 2) agrees to the level of the estimator difference
    n = len(rows)
    obs = ImageObservations(["27", "28"], [str(int(p)) for p in rows[:, 0]], np.repeat([0, 1], n),
                            np.tile(np.arange(n), 2), np.vstack([rows[:, 1:3], rows[:, 3:5]]), np.full(2 * n, 0.005),
                            np.ones(2 * n, bool), np.array([152.15, 152.15]))
    w = orient_windows(obs, [[0, 1]], WindowConfig(k=2, snooping=False)).windows[0]
    assert w.converged and w.redundancy == 1
    assert w.eo[1, 0] == 1.0 and not w.eo[0].any()  # the C&GS datum: photo 1 fixed, X02 = 1
    assert w.eo[1, 1] * 92 == pytest.approx(by, abs=2e-3) and w.eo[1, 2] * 92 == pytest.approx(bz, abs=2e-3)
    np.testing.assert_allclose(w.eo[1, 3:], [omega, phi, kappa], atol=1e-5)


def _relative_truth(s, photo_ids, k, turn_deg=0.0):
    """The truth expressed in the window datum: reference photo axes (turned by the window's quarter
    turn), base to the other base photo = 1."""
    f = 0 if k == 2 else 1
    eo = {p: s.truth_eo[p] for p in photo_ids}
    ref = eo[photo_ids[f]]
    M_ref = rotation_matrix(np.radians([0.0, 0.0, turn_deg])) @ rotation_matrix(
        np.radians([ref.omega_deg, ref.phi_deg, ref.kappa_deg]))
    C = np.array([[eo[p].X0, eo[p].Y0, eo[p].Z0] for p in photo_ids])
    local = (C - C[f]) @ M_ref.T
    other = 1 if f == 0 else 0
    scale = abs(local[other, 0] - local[f, 0])
    return local / scale + np.array([f, 0, 0]), M_ref


def test_noise_free_window_recovers_truth():
    s = make_strip(6, seed=5, image_sigma_um=0.0)
    for k in (2, 3, 4):
        _, run = _windows(s.project, k)
        w = run.windows[1]
        assert w.converged and w.sigma0 < 1e-6
        local, M_ref = _relative_truth(s, w.photo_ids, k)
        np.testing.assert_allclose(w.eo[:, :3], local, atol=2e-6)
        for j, p in enumerate(w.photo_ids):
            t = s.truth_eo[p]
            M = rotation_matrix(np.radians([t.omega_deg, t.phi_deg, t.kappa_deg])) @ M_ref.T
            np.testing.assert_allclose(rotation_matrix(w.eo[j, 3:]), M, atol=1e-8)


@pytest.mark.parametrize("kappa, heading", [(0, 0), (90, 0), (180, 0), (270, 0), (37, 0), (-120, 0), (0, -90), (45, 200)])
def test_any_flight_direction_converges_without_approximations(kappa, heading):
    s = make_strip(6, seed=6, kappa_deg=kappa, heading_deg=heading, image_sigma_um=0.0)
    _, run = _windows(s.project, 3)
    for w in run.windows:
        assert w.converged and w.sigma0 < 1e-6, (kappa, heading, w.message)
        assert w.model_turn_deg % 90 == 0
        local, M_ref = _relative_truth(s, w.photo_ids, 3, w.model_turn_deg)
        np.testing.assert_allclose(w.eo[:, :3], local, atol=1e-5)
        for j, p in enumerate(w.photo_ids):
            t = s.truth_eo[p]
            M = rotation_matrix(np.radians([t.omega_deg, t.phi_deg, t.kappa_deg])) @ M_ref.T
            np.testing.assert_allclose(rotation_matrix(w.eo[j, 3:]), M, atol=1e-8)


def test_pairs_cannot_check_x_parallax_triplets_can():
    s = make_strip(10, seed=7)
    obs2, run2 = _windows(s.project, 2)
    obs3, run3 = _windows(s.project, 3)
    used2 = run2.r.sum(axis=1) > 0
    assert run2.r[used2, 0].max() < 0.01  # x (along the base): no redundancy with two rays
    assert run2.r[used2, 1].mean() > 0.05  # y-parallax is checked
    # in a triplet the middle column (three rays) is checked in x
    w = run3.windows[3]
    mid = set(s.columns[w.photo_ids[1]])
    rows = [i for i in np.nonzero(run3.win == 3)[0] if obs3.point_ids[obs3.point_index[run3.obs_index[i]]] in mid]
    assert len(rows) == 9
    assert run3.r[rows, 0].min() > 0.04 and run3.r[rows, 0].sum() > 1.0  # vs < 0.01 with pairs
    # redundancy numbers sum to the redundancy of every window
    for wi, win in enumerate(run3.windows):
        assert run3.r[run3.win == wi].sum() == pytest.approx(win.redundancy, rel=1e-6)


def test_x_blunder_on_a_three_ray_point_found_by_triplets_not_pairs():
    s = make_strip(10, seed=8)
    photo = s.project.photos[4]
    target = s.columns[s.project.photos[5].id][1]  # centre point of the next photo's column: three rays
    m = photo.find(target)
    m.x += 0.050  # 50 um in x (along the flight)
    obs3, run3 = _windows(s.project, 3)
    found = [r for w in run3.windows for r in w.rejected]
    # with three rays one x condition: the point and axis are found, the photo at fault cannot be told
    assert (target, "x") in [(b, c) for _, b, c, _ in found]
    assert {b for _, b, _, _ in found} == {target}  # nothing else is rejected
    # detected, not located: the tie point's three images go together (no single, possibly wrong, one)
    assert [(e["point"], e["axis"], e["action"]) for e in run3.not_located] == [(target, "x", "removed")]
    e = run3.not_located[0]
    assert sorted(e["images"]) == sorted(e["photos"]) and e["rho"] > 0.95
    assert len(set(e["w"])) > 1 and max(e["w"]) - min(e["w"]) < 0.02 * max(e["w"])  # the same |w| on all three
    assert {a for _, _, a, _ in found} == {"x"} and len({p for p, _, _, _ in found}) == 3
    _, run2 = _windows(s.project, 2)
    found2 = {b for w in run2.windows for _, b, _, _ in w.rejected}
    assert target not in found2


def test_too_few_points_names_the_photo():
    s = make_strip(6, seed=9)
    ph = s.project.photos[3]
    for m in ph.points()[:-3]:
        m.active = False
    with pytest.raises(WindowError) as e:
        _windows(s.project, 3)
    assert ph.id in str(e.value) and ph.id in e.value.photos and "too few points" in str(e.value)


def test_thousand_photo_strip_is_vectorised():
    s = make_strip(200, seed=10)
    obs, run = _windows(s.project, 3)
    assert len(run.windows) == 198 and all(w.converged for w in run.windows)
    sig = np.array([w.sigma0 for w in run.windows])
    assert 0.7 < np.median(sig) < 1.3


def test_statistics_after_rejections_stay_consistent():
    """A rejection that leaves a point with one ray in a window drops the point there: no r = 1
    rows, the redundancy numbers of every window still sum to its redundancy."""
    s = make_strip(10, seed=8)
    target = s.columns[s.project.photos[5].id][1]
    s.project.photos[5].find(target).x += 0.050
    obs, run = _windows(s.project, 3)
    assert any(w.rejected for w in run.windows)
    for wi, w in enumerate(run.windows):
        rows = run.win == wi
        assert run.r[rows].max() < 0.999
        assert run.r[rows].sum() == pytest.approx(w.redundancy, rel=1e-6)
        assert (w.point_rays >= 2).all()
        assert w.redundancy == sum(c["equations"] for c in w.counts) - 11 - 3 * len(w.point_ids)


def test_zero_redundancy_is_too_few_points():
    rows = np.loadtxt(CALGARY / "ro_test_input.txt")[:5]
    n = len(rows)
    obs = ImageObservations(["27", "28"], [str(int(p)) for p in rows[:, 0]], np.repeat([0, 1], n),
                            np.tile(np.arange(n), 2), np.vstack([rows[:, 1:3], rows[:, 3:5]]), np.full(2 * n, 0.005),
                            np.ones(2 * n, bool), np.array([152.15, 152.15]))
    with pytest.raises(WindowError, match="pair 27, 28 has 5 common point.*redundancy 0"):
        orient_windows(obs, [[0, 1]], WindowConfig(k=2))


def test_non_finite_input_is_named():
    s = make_strip(6, seed=9)
    obs = collect(s.project)
    obs.xy_mm[7, 0] = np.nan
    ph, pt = obs.key(7)
    with pytest.raises(WindowError, match=f"bad input: photo {ph}, point {pt}"):
        orient_windows(obs, strip_windows(list(range(6)), 3), WindowConfig(k=3))


def _three_ray_blunder(axis):
    s = make_strip(10, seed=8)
    target = s.columns[s.project.photos[5].id][1]  # three rays: photos 4, 5, 6
    m = s.project.photos[4].find(target)
    if axis == "x":
        m.x += 0.050
    else:
        m.y += 0.050
    return s, target, s.project.photos[4].id


def test_y_error_on_a_three_ray_point_is_located_on_its_photo():
    """Across the flight each image is checked on its own (r_y ~ 0.3, correlations ~ 0.5): the photo is found."""
    s, target, photo = _three_ray_blunder("y")
    _, run = _windows(s.project, 3)
    found = {(p, b, a) for w in run.windows for p, b, a, _ in w.rejected}
    assert found == {(photo, target, "y")} and not run.not_located


def test_x_error_on_a_control_point_is_kept_and_reported_not_located():
    """A control or check point is not removed when the photo at fault cannot be told: its images leave only
    the window where the error was found (they stay in the others), and the run names the three images."""
    s, target, photo = _three_ray_blunder("x")
    obs = collect(s.project)
    keep = np.array([q == target for q in obs.point_ids])
    run = orient_windows(obs, strip_windows(list(range(len(obs.photo_ids))), 3), WindowConfig(k=3), keep_points=keep)
    assert not run.rejected.any()
    (e,) = run.not_located
    assert (e["point"], e["axis"], e["action"]) == (target, "x", "kept") and photo in e["images"]
    held_windows = set(run.win[run.held].tolist())
    assert held_windows == {e["window"]}
    assert target not in run.windows[e["window"]].point_ids
    others = [w for i, w in enumerate(run.windows) if i != e["window"] and target in w.point_ids]
    assert others  # the point's two-ray models in the neighbouring windows are still there


def test_waves_between_every_k_minus_1th_window_of_a_run():
    """The windows between every (k-1)-th of a run of overlapping windows start from their neighbours; a run's
    last window, and every window where the overlap breaks, from the level-flight start."""
    from types import SimpleNamespace

    from triplet_at.core.window import _waves

    strip = lambda first, n, k: [list(range(p, p + k)) for p in range(first, first + n)]  # noqa: E731
    batch = SimpleNamespace(k=3, photos=np.array(strip(0, 4, 3) + strip(10, 3, 3)))
    first, second, left, right = _waves(batch)
    assert first.tolist() == [0, 2, 3, 4, 6] and second.tolist() == [1, 5]
    assert left.tolist() == [0, 4] and right.tolist() == [2, 6]
    batch = SimpleNamespace(k=4, photos=np.array(strip(0, 7, 4)))
    first, second, left, right = _waves(batch)
    assert first.tolist() == [0, 3, 6] and second.tolist() == [1, 2, 4, 5]
    assert left.tolist() == [0, 0, 3, 3] and right.tolist() == [3, 3, 6, 6]
    assert len(_waves(SimpleNamespace(k=2, photos=np.array(strip(0, 5, 2))))[1]) == 0  # pairs share one photo


@pytest.mark.parametrize("k, kappa, heading", [(3, 0, 0), (3, 37, 200), (4, 90, 0)])
def test_windows_between_start_from_their_neighbours(k, kappa, heading, monkeypatch):
    """A window between two solved neighbours starts from their solutions, joined by their common photo and
    points and put in its datum and turned axes: within 1e-3 of its own solution where the level-flight start
    is more than 1e-2 off; the windows converge to the same solution as from the level-flight start; a window
    whose neighbour has not converged keeps the level-flight start."""
    import triplet_at.core.window as wm

    s = make_strip(12, seed=6, kappa_deg=kappa, heading_deg=heading)
    obs = collect(s.project)
    batch = wm.build_batch(obs, strip_windows(list(range(len(obs.photo_ids))), k), k)
    batch.use = obs.active[batch.obs_index]
    first, second, left, right = wm._waves(batch)
    assert len(second) >= 2
    with monkeypatch.context() as m:
        m.setattr(wm, "_waves", lambda b: (np.arange(len(b.photos)), *(np.zeros(0, np.intp),) * 3))
        level = wm._solve(batch, WindowConfig(k=k))
    started, compose = {}, wm._start_from_neighbours

    def spy(batch_, windows, left_, right_, eo_, pts_, converged_):
        compose(batch_, windows, left_, right_, eo_, pts_, converged_)
        started["eo"] = eo_[windows].copy()

    with monkeypatch.context() as m:
        m.setattr(wm, "_start_from_neighbours", spy)
        both = wm._solve(batch, WindowConfig(k=k))
    assert both["converged"].all() and level["converged"].all()
    # the solve started the windows between from their neighbours: near their solution
    np.testing.assert_allclose(started["eo"], level["eo"][second], atol=1e-3)
    np.testing.assert_allclose(both["eo"], level["eo"], atol=1e-8)
    np.testing.assert_allclose(both["points"], level["points"], atol=1e-8)
    np.testing.assert_allclose(both["w"], level["w"], atol=1e-6)
    eo = level["eo"].copy()
    eo[second] = wm._initial_eo(batch)[second]
    assert np.abs(eo[second] - level["eo"][second]).max() > 1e-2
    converged = np.ones(len(batch.photos), bool)
    converged[right[-1]] = False
    kept = (left == right[-1]) | (right == right[-1])
    assert kept.any() and not kept.all()
    wm._start_from_neighbours(batch, second, left, right, eo, level["points"], converged)
    np.testing.assert_allclose(eo[second[~kept]], level["eo"][second[~kept]], atol=1e-3)
    assert np.array_equal(eo[second[kept]], wm._initial_eo(batch)[second[kept]])
    # a left neighbour not converged, or too few common points: the level-flight start kept
    start = level["eo"].copy()
    start[second] = wm._initial_eo(batch)[second]
    converged = np.ones(len(batch.photos), bool)
    converged[left[0]] = False
    kept = (left == left[0]) | (right == left[0])
    eo = start.copy()
    wm._start_from_neighbours(batch, second, left, right, eo, level["points"], converged)
    assert np.array_equal(eo[second[kept]], start[second[kept]]) and not np.array_equal(eo, start)
    monkeypatch.setattr(wm, "MIN_NEIGHBOUR_POINTS", 10_000)
    eo = start.copy()
    wm._start_from_neighbours(batch, second, left, right, eo, level["points"], np.ones(len(batch.photos), bool))
    assert np.array_equal(eo, start)
