"""The small-problem path of the grand adjustment (dense-block reduced camera system) against the sparse path.

Below ``sparse_normal.SMALL_PROBLEM_PHOTOS`` photos the Gauss-Newton steps use ``SmallSystem``;
the same equations solved the sparse way (``SparseSystem``: pairs, band/SuperLU) must give the
same solution, statistics, removals and error messages. The sparse path is forced by setting
the threshold to 0.
"""
from __future__ import annotations

import numpy as np
import pytest

import triplet_at.core.sparse_normal as sn
from triplet_at.core.bundle import BundleConfig, _Problem, control_from_project
from triplet_at.core.observations import collect
from triplet_at.core.report import SolveError
from triplet_at.core.samples import strasbourg_project
from triplet_at.core.solve import solve_project
from triplet_at.core.sparse_normal import SingularSystem, SmallSystem, SparseSystem
from triplet_at.core.synthetic import make_strip


def _both(monkeypatch, project, config=None):
    small = solve_project(project, "bundle", config)
    monkeypatch.setattr(sn, "SMALL_PROBLEM_PHOTOS", 0)
    sparse = solve_project(project, "bundle", config)
    monkeypatch.undo()
    return small, sparse


def _assert_same(a, b):
    assert a.iterations == b.iterations and a.redundancy == b.redundancy
    assert a.sigma0 == pytest.approx(b.sigma0, rel=1e-9, abs=1e-12)
    assert a.photos.keys() == b.photos.keys() and a.points.keys() == b.points.keys()
    for pid in a.photos:
        np.testing.assert_allclose(a.photos[pid].as_tuple(), b.photos[pid].as_tuple(), atol=1e-6)
        if pid in b.photo_sigmas:
            np.testing.assert_allclose(a.photo_sigmas[pid], b.photo_sigmas[pid], rtol=1e-6)
    for pid in a.points:
        np.testing.assert_allclose(a.points[pid], b.points[pid], atol=1e-6)
    assert [(d["photo"], d["point"], d["axis"]) for d in a.details["removed"]] == \
        [(d["photo"], d["point"], d["axis"]) for d in b.details["removed"]]


@pytest.mark.parametrize("case", ["strip", "no-statistics", "blunders", "huber", "block", "prior", "strasbourg"])
def test_small_path_equals_sparse_path(monkeypatch, case):
    config = None
    if case == "strip":
        project = make_strip(8, seed=1, extra_points=True).project
    elif case == "no-statistics":
        project = make_strip(12, seed=2, extra_points=True).project
        config = BundleConfig(statistics=False)
    elif case in ("blunders", "huber"):
        project = make_strip(10, seed=3, n_blunders=3).project
        config = BundleConfig(robust="huber") if case == "huber" else None
    elif case == "block":
        project = make_strip(6, seed=5, n_strips=2).project
    elif case == "prior":
        project = make_strip(8, seed=7, with_approximations=True).project
        config = BundleConfig(prior_eo_sigma=(5, 5, 5, 1, 1, 1))
    else:
        project = strasbourg_project("op0", "weighted")
    small, sparse = _both(monkeypatch, project, config)
    assert small.converged
    _assert_same(small, sparse)
    if case == "blunders":
        assert small.details["removed"]  # snooping re-adjusted on the small path too


def test_small_path_is_chosen_by_size():
    for n, small in ((4, True), (sn.SMALL_PROBLEM_PHOTOS, True), (sn.SMALL_PROBLEM_PHOTOS + 1, False)):
        obs = collect(make_strip(n, seed=0).project)
        prob = _Problem(obs, control_from_project(make_strip(n, seed=0).project, obs.point_ids, BundleConfig()),
                        None, np.zeros((n, 6), bool), np.zeros(3))
        assert isinstance(prob.system(), SmallSystem) == small
        assert isinstance(prob.system(), SparseSystem) != small


def test_small_system_step_equals_sparse_system_step():
    """One Gauss-Newton step from a perturbed start, with damping and fixed columns, both ways."""
    s = make_strip(5, seed=11, extra_points=True, control="all")
    obs = collect(s.project)
    ctrl = control_from_project(s.project, obs.point_ids, BundleConfig())
    ids = obs.photo_ids
    eo = np.array([[*s.truth_eo[p].as_tuple()[:3], *np.radians(s.truth_eo[p].as_tuple()[3:])] for p in ids])
    rng = np.random.default_rng(0)
    offset = np.round(np.nanmean(ctrl.xyz, axis=0))
    eo[:, :3] += rng.normal(0, 2.0, (len(ids), 3)) - offset
    eo[:, 3:] += rng.normal(0, 0.01, (len(ids), 3))
    X = np.array([s.truth_points[p] for p in obs.point_ids]) + rng.normal(0, 1.0, (len(obs.point_ids), 3)) - offset
    cam_fixed = np.zeros((len(ids), 6), bool)
    cam_fixed[0] = True
    prob = _Problem(obs, ctrl, None, cam_fixed, offset)
    v, J, _ = prob.jacobian(eo, X)
    pv, _ = prob.direct_residuals(eo, X)
    sw = np.sqrt(1 / prob.sigma ** 2)
    keep = np.concatenate([~cam_fixed[prob.cam], np.ones((obs.n, 3), bool)], axis=1).astype(float)[:, None, :]
    cam_w = np.where(cam_fixed, 1.0, 0.0)
    results = []
    for system in (SmallSystem(prob.n_cam, prob.n_pt, prob.cam, prob.pt), SparseSystem(prob.st)):
        system.prepare(sw, keep, prob.ctrl_weight, cam_w)
        system.linearise(J, v, pv, np.zeros_like(cam_w))
        results.append([system.solve(lam) for lam in (0.0, 1e-2)])
    for (dc_a, dp_a), (dc_b, dp_b) in zip(*results):
        scale = max(np.abs(dc_b).max(), np.abs(dp_b).max())
        np.testing.assert_allclose(dc_a, dc_b, atol=1e-10 * scale)
        np.testing.assert_allclose(dp_a, dp_b, atol=1e-10 * scale)
        assert np.all(dc_a.reshape(-1, 6)[0] == 0)  # the held photo does not move
    # damping shortens the step
    assert np.linalg.norm(results[0][1][0]) < np.linalg.norm(results[0][0][0])


def test_small_system_names_the_undetermined_parameter():
    """A photo seeing nothing: its pivot fails; both systems name the same photo element."""
    s = make_strip(4, seed=3, extra_points=True, control="all")
    obs = collect(s.project)
    ctrl = control_from_project(s.project, obs.point_ids, BundleConfig())
    prob = _Problem(obs, ctrl, None, np.zeros((4, 6), bool), np.zeros(3))
    eo = np.array([[*s.truth_eo[p].as_tuple()[:3], *np.radians(s.truth_eo[p].as_tuple()[3:])] for p in obs.photo_ids])
    X = np.array([s.truth_points[p] for p in obs.point_ids])
    v, J, _ = prob.jacobian(eo, X)
    sw = np.sqrt(1 / prob.sigma ** 2)
    sw[prob.cam == 2] = 0.0  # photo 2 loses all its observations
    errors = []
    for system in (SmallSystem(prob.n_cam, prob.n_pt, prob.cam, prob.pt), SparseSystem(prob.st)):
        system.prepare(sw, None, np.maximum(prob.ctrl_weight, 1e-12), np.zeros((4, 6)))
        system.linearise(J, v, None, None)
        with pytest.raises(SingularSystem) as err:
            system.solve(0.0)
        errors.append(err.value.parameters)
    assert errors[0] == errors[1] and errors[0] and errors[0][0][0] == 2


def test_datum_defect_message_is_the_same_on_both_paths(monkeypatch):
    s = make_strip(6, seed=2, extra_points=True)
    p = s.project.copy()
    for g in p.points.values():
        if g.role == "control":
            g.role = "tie"
    messages = []
    for threshold in (sn.SMALL_PROBLEM_PHOTOS, 0):
        monkeypatch.setattr(sn, "SMALL_PROBLEM_PHOTOS", threshold)
        with pytest.raises(SolveError, match="datum defect") as err:
            solve_project(p, "bundle", BundleConfig(initial="given", initial_eo=s.truth_eo))
        messages.append(str(err.value))
    assert messages[0] == messages[1]


def test_photo_adjacency_of_the_small_system():
    """Photos sharing a used point are adjacent; removing the observations that join two halves splits them."""
    cam = np.array([0, 1, 1, 2, 2, 3])
    pt = np.array([0, 0, 1, 1, 2, 2])
    system = SmallSystem(4, 3, cam, pt)
    adj = system.photo_adjacency(np.ones(6, bool)) > 0
    expected = np.eye(4, dtype=bool) | np.eye(4, k=1, dtype=bool) | np.eye(4, k=-1, dtype=bool)
    np.testing.assert_array_equal(adj, expected)
    use = np.array([1, 1, 1, 0, 1, 1], bool)  # photo 2 no longer sees point 1
    adj = system.photo_adjacency(use) > 0
    assert not adj[1, 2] and adj[2, 3] and adj[0, 1]
