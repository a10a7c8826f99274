"""The bundle at block scale: exact statistics from the band's blocked selected inverse, starts for blocks."""
import numpy as np
import pytest

from triplet_at.core.bundle import BundleConfig, _Problem, control_from_project
from triplet_at.core.observations import collect
from triplet_at.core.solve import solve_project
from triplet_at.core.sparse_normal import Factor, covariance_blocks, normal_blocks, observation_cofactor, reduced_system
from triplet_at.core.synthetic import make_strip


def _block_problem(n_strips=4, n_photos=10, seed=2):
    s = make_strip(n_photos, n_strips=n_strips, seed=seed, extra_points=True, with_fiducials=False)
    obs = collect(s.project)
    ctrl = control_from_project(s.project, obs.point_ids, BundleConfig())
    ids = obs.photo_ids
    eo = np.array([[*s.truth_eo[p].as_tuple()[:3], *np.radians(s.truth_eo[p].as_tuple()[3:])] for p in ids])
    X = np.array([s.truth_points[p] for p in obs.point_ids])
    offset = np.round(np.nanmean(ctrl.xyz, axis=0))
    prob = _Problem(obs, ctrl, None, np.zeros((len(ids), 6), bool), offset)
    return prob, eo - np.r_[offset, 0, 0, 0], X - offset


@pytest.mark.parametrize("shape, block", [((4, 10), None), ((3, 12), None), ((4, 10), 16)])
def test_blocked_selected_inverse_equals_the_dense_inverse_on_a_block(shape, block, monkeypatch):
    """Every 6x6 block of S^-1 on the pattern of S, the point blocks and the observations' cofactors
    from the band's blocked Takahashi recurrence agree with the dense inverse of all unknowns
    (``block``: small blocks, several below the diagonal)."""
    import triplet_at.core.sparse_normal as sn
    if block:
        monkeypatch.setattr(sn, "BAND_INVERSE_BLOCK", block)
        monkeypatch.setattr(sn, "BAND_INVERSE_MIN_BLOCK", block // 2)
    prob, eo, X = _block_problem(*shape)
    st = prob.st
    v, A_c, A_p, _ = prob.linearise(eo, X)
    weight = 1.0 / prob.sigma ** 2
    pv, _ = prob.direct_residuals(eo, X)
    no_prior = np.zeros((prob.n_cam, 6))
    nb = normal_blocks(st, A_c, A_p, weight, v, prob.ctrl_weight, pv, no_prior, no_prior)
    blocks, _, Vinv, _ = reduced_system(st, nb)
    factor = Factor(st, blocks)
    assert factor.cb is not None and factor.N > 2 * 48  # the band path, several blocks of the recurrence
    Qb = factor.inverse_blocks()
    Sinv = factor.solve(np.eye(factor.N))
    for b, (k, l) in enumerate(zip(st.block_row, st.block_col)):
        ref = Sinv[6 * k:6 * k + 6, 6 * l:6 * l + 6]
        np.testing.assert_allclose(Qb[b], ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())
    cov = covariance_blocks(st, factor, nb, Vinv)
    q = observation_cofactor(st, A_c, A_p, cov)
    # dense normal matrix of all unknowns (image rows and control rows)
    nc, npt, n = prob.n_cam, prob.n_pt, len(prob.cam)
    A = np.zeros((2 * n + 3 * npt, 6 * nc + 3 * npt))
    rows = np.arange(n)
    for a in range(2):
        for e in range(6):
            A[2 * rows + a, 6 * prob.cam + e] = A_c[:, a, e]
        for e in range(3):
            A[2 * rows + a, 6 * nc + 3 * prob.pt + e] = A_p[:, a, e]
    A[2 * n:, 6 * nc:] = np.eye(3 * npt)
    P = np.concatenate([weight.ravel(), prob.ctrl_weight.ravel()])
    Q = np.linalg.inv(A.T @ (P[:, None] * A))
    for k in range(nc):
        ref = Q[6 * k:6 * k + 6, 6 * k:6 * k + 6]
        np.testing.assert_allclose(cov.cam[k], ref, rtol=1e-6, atol=1e-9 * np.abs(ref).max())
    for j in range(npt):
        b = 6 * nc + 3 * j
        np.testing.assert_allclose(cov.point[j], Q[b:b + 3, b:b + 3], rtol=1e-6, atol=1e-12)
    Qll = np.einsum("ij,jk,ik->i", A[:2 * n], Q, A[:2 * n]).reshape(n, 2)
    np.testing.assert_allclose(q, Qll, rtol=1e-6, atol=1e-15)
    r = 1.0 - weight * q
    assert np.all((r > -1e-9) & (r < 1 + 1e-9))


@pytest.mark.parametrize("shape", [(4, 25), (20, 50)])
def test_automatic_start_solves_blocks_without_approximate_orientation(shape):
    """The start from control alone (resection and intersection in waves, the started part adjusted every
    second wave) reaches the same solution as a start from the approximate orientations."""
    k, n = shape
    s = make_strip(n, n_strips=k, seed=1, extra_points=True, with_fiducials=False, with_approximations=True)
    approx = solve_project(s.project, "bundle", BundleConfig(initial="approx", statistics=False))
    for p in s.project.photos:
        p.approx_eo = None
    rep = solve_project(s.project, "bundle", BundleConfig(initial="similarity", statistics=False))
    assert rep.converged and rep.details["initial_values"] == "similarity start"
    assert rep.sigma0 == pytest.approx(approx.sigma0, rel=1e-6)
    np.testing.assert_allclose(rep.check_rmse_m, approx.check_rmse_m, rtol=1e-4)
    assert max(rep.check_rmse_m) < 1.0


def test_points_behind_photos_name_the_photos_and_the_cause():
    s = make_strip(25, n_strips=2, seed=1, extra_points=True, with_fiducials=False, with_approximations=True)
    for p in s.project.photos:
        if p.id in ("1-10", "1-11"):
            e = p.approx_eo
            p.approx_eo = type(e)(e.X0, e.Y0, e.Z0, e.omega_deg + 180.0, e.phi_deg, e.kappa_deg)  # looking up
    from triplet_at.core.report import SolveError

    with pytest.raises(SolveError) as err:
        solve_project(s.project, "bundle", BundleConfig(initial="approx"))
    msg = str(err.value)
    assert "behind photo(s)" in msg and "approximate orientation (approx_eo) is wrong" in msg
    assert {"1-10", "1-11"} <= set(err.value.photos) and len(err.value.photos) <= 6  # and their neighbours' points


def test_auto_start_falls_back_to_the_control_when_the_triplet_start_is_wrong(monkeypatch):
    """A triplet start that puts points behind photos (here: two photos turned upside down) is replaced
    by the start from the control, with a warning that names the photos."""
    import dataclasses

    import triplet_at.core.bundle as bundle
    s = make_strip(25, n_strips=4, seed=1, extra_points=True, with_fiducials=False)
    good = solve_project(s.project, "bundle", BundleConfig(initial="similarity", statistics=False))
    real = bundle._triplet_stage

    def broken(project):
        rep = real(project)
        photos = dict(rep.photos)
        for pid in ("2-10", "2-11"):
            e = photos[pid]
            photos[pid] = dataclasses.replace(e, omega_deg=e.omega_deg + 180.0)
        return dataclasses.replace(rep, photos=photos)

    monkeypatch.setattr(bundle, "_triplet_stage", broken)
    rep = solve_project(s.project, "bundle", BundleConfig(statistics=False))
    assert rep.converged and rep.details["initial_values"] == "similarity start"
    note = [w for w in rep.warnings if w.startswith("the triplet start put points behind photo(s)")]
    assert note and "2-10" in note[0] and "started from the control instead" in note[0]
    assert rep.sigma0 == pytest.approx(good.sigma0, rel=1e-6)
