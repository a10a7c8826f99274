"""The simultaneous adjustment of the window models (core.model_adjustment): exact against a dense
least-squares solve, statistics with known sigmas, blunders in control, and the whole strip stage
on blocks and strips with known truth."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from triplet_at.core.model_adjustment import (
    LevelSystem,
    _BandFactor,
    ModelAdjustmentConfig,
    ModelProblem,
    adjust,
)
from triplet_at.core.report import SolveError
from triplet_at.core.solve import solve_project
from triplet_at.core.strip import StripConfig
from triplet_at.core.synthetic_block import make_block


# ----------------------------------------------------------------------------- a problem with known truth
def _problem(n_models=6, seed=0, noise=True, control_error=None):
    """Models along a strip: model m sees the 3-point columns m, m+1, m+2 (and the next two columns'
    upper points), each with its own similarity (model units ~ 1/1000 of the ground), full 3x3
    covariances of about 3-8 cm; full control at the four corners, heights in the middle."""
    rng = np.random.default_rng(seed)
    cols = n_models + 2
    X = np.array([[100.0 * c, 100.0 * y, rng.normal(0, 10)] for c in range(cols) for y in (-1, 0, 1)])
    ids = [f"P{c}{'LCU'[y + 1]}" for c in range(cols) for y in (-1, 0, 1)]
    mw, mg = [], []
    for m in range(n_models):
        for c in range(m, m + 3):
            for j in range(3):
                mw.append(m)
                mg.append(3 * c + j)
    mw, mg = np.array(mw), np.array(mg)
    n = len(mw)
    s_true = 1e3 * (1 + 0.01 * rng.normal(size=n_models))
    R_true = Rotation.from_rotvec(rng.normal(0, [0.02, 0.02, 1.0], (n_models, 3))).as_matrix()
    t_true = np.array([[100.0 * (m + 1), 0.0, 0.0] for m in range(n_models)]) + rng.normal(0, 5, (n_models, 3))
    A = np.array([np.diag([0.03, 0.04, 0.08]) @ Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
                  for _ in range(n)])
    C = A @ np.transpose(A, (0, 2, 1))
    P = np.linalg.inv(C)
    e = np.array([rng.multivariate_normal(np.zeros(3), c) for c in C]) if noise else np.zeros((n, 3))
    # model coordinates that the similarity maps onto truth + noise: x = R^T (X + e - t) / s
    mx = np.einsum("nji,nj->ni", R_true[mw], X[mg] + e - t_true[mw]) / s_true[mw, None]
    ctrl = [0, 2, 3 * (cols - 1), 3 * (cols - 1) + 2]
    heights = [3 * (cols // 2) + 1, 3 * (cols // 2 - 1) + 1]
    cg = np.array(ctrl + heights)
    sig = np.array([[0.05, 0.05, 0.1]] * len(ctrl) + [[np.nan, np.nan, 0.1]] * len(heights))
    cp = np.where(np.isfinite(sig), 1.0 / np.nan_to_num(sig, nan=1.0) ** 2, 0.0)
    cx = X[cg] + (rng.normal(0, 1, (len(cg), 3)) * np.nan_to_num(sig) if noise else 0.0)
    if control_error is not None:
        cx[control_error[0], control_error[1]] += control_error[2]
    cx = np.where(cp > 0, cx, 0.0)
    start_R = Rotation.from_rotvec(rng.normal(0, 2e-3, (n_models, 3))).as_matrix() @ R_true
    prob = ModelProblem(n_models=n_models, ground_ids=ids, mw=mw, mg=mg, mx=mx, mp=P, cg=cg, cx=cx, cp=cp,
                        offset=np.zeros(3), scale=s_true * (1 + 1e-3), rotation=start_R,
                        translation=t_true + 0.5, points=X + rng.normal(0, 0.5, X.shape),
                        model_names=[f"M{m}" for m in range(n_models)], csigma=sig)
    return prob, dict(X=X, s=s_true, R=R_true, t=t_true, C=C)


def _residuals(prob, s, R, t, X):
    e = s[prob.mw, None] * np.einsum("nij,nj->ni", R[prob.mw], prob.mx) + t[prob.mw] - X[prob.mg]
    ec = np.where(prob.cp > 0, X[prob.cg] - prob.cx, 0.0)
    return e, ec


def _dense(prob):
    """The same least-squares problem solved independently: scipy's least_squares on the whitened
    residuals, parameters (ln s, rotation vector, t) per model and X per point."""
    M, G = prob.n_models, len(prob.ground_ids)
    L = np.linalg.cholesky(prob.mp)  # P = L L^T: whitened residual L^T e
    R0 = prob.rotation

    def unpack(x):
        m = x[:7 * M].reshape(M, 7)
        s = np.exp(m[:, 0])
        R = Rotation.from_rotvec(m[:, 1:4]).as_matrix() @ R0
        return s, R, m[:, 4:], x[7 * M:].reshape(G, 3)

    def fun(x):
        s, R, t, X = unpack(x)
        e, ec = _residuals(prob, s, R, t, X)
        return np.concatenate([np.einsum("nji,nj->ni", L, e).ravel(), (np.sqrt(prob.cp) * ec).ravel()])

    x0 = np.concatenate([np.column_stack([np.log(prob.scale), np.zeros((M, 3)), prob.translation]).ravel(),
                         prob.points.ravel()])
    sol = least_squares(fun, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    s, R, t, X = unpack(sol.x)
    # redundancy numbers of the unwhitened residuals: diag(I - J (J^T P J)^-1 J^T P)
    Jw = sol.jac
    n = 3 * len(prob.mw)
    Lb = np.zeros((n, n))
    for o in range(len(prob.mw)):
        Lb[3 * o:3 * o + 3, 3 * o:3 * o + 3] = L[o].T
    J = np.linalg.solve(Lb, Jw[:n])  # the model rows' Jacobian of e
    Pb = Lb.T @ Lb
    Q = np.linalg.inv(Jw.T @ Jw)
    r_model = np.diagonal(np.eye(n) - J @ Q @ J.T @ Pb).reshape(-1, 3)
    Jc = Jw[n:] / np.where(np.sqrt(prob.cp).ravel() > 0, np.sqrt(prob.cp).ravel(), 1.0)[:, None]
    r_control = (1.0 - np.einsum("ij,jk,ik->i", Jc, Q, Jc) * prob.cp.ravel()).reshape(-1, 3)
    r_control = np.where(prob.cp > 0, r_control, 0.0)
    vpv = float(sol.fun @ sol.fun)
    red = n + int((prob.cp > 0).sum()) - 7 * M - 3 * G
    return dict(s=s, R=R, t=t, X=X, sigma0=np.sqrt(vpv / red), redundancy=red, r_model=r_model, r_control=r_control)


def test_identical_to_a_dense_least_squares_solve():
    prob, _ = _problem(5, seed=1)
    sol = adjust(prob, ModelAdjustmentConfig(snooping=False, tolerance_m=1e-9))
    ref = _dense(prob)
    assert sol.converged and sol.redundancy == ref["redundancy"]
    assert np.abs(sol.points - ref["X"]).max() < 1e-7
    assert np.abs(sol.scale / ref["s"] - 1).max() < 1e-10
    assert np.abs(sol.rotation - ref["R"]).max() < 1e-9 and np.abs(sol.translation - ref["t"]).max() < 1e-7
    assert abs(sol.sigma0 - ref["sigma0"]) < 1e-9 * ref["sigma0"]
    assert np.abs(sol.r_model - ref["r_model"]).max() < 1e-6  # the reference Jacobian is by finite differences
    assert np.abs(sol.r_control - ref["r_control"]).max() < 1e-6


def test_redundancy_numbers_sum_to_the_redundancy():
    prob, _ = _problem(12, seed=2)
    sol = adjust(prob, ModelAdjustmentConfig(snooping=False))
    total = sol.r_model.sum() + sol.r_control.sum()
    assert sol.redundancy > 50 and abs(total - sol.redundancy) < 1e-6 * sol.redundancy
    assert (sol.r_model >= 0).all() and (sol.r_model <= 1).all()


def test_sigma0_and_point_sigmas_match_the_noise():
    """Noise drawn from the weights' own covariances: sigma0 passes the chi-square test and the point
    errors agree with their cofactors (mean of e' Q^-1 e / 3 near 1) over several seeds."""
    ratios, s0 = [], []
    for seed in range(4):
        prob, truth = _problem(30, seed=10 + seed)
        sol = adjust(prob, ModelAdjustmentConfig(snooping=False))
        lo, hi = chi2.ppf([0.0005, 0.9995], sol.redundancy)
        assert lo <= sol.sigma0 ** 2 * sol.redundancy <= hi, sol.sigma0
        d = sol.points - truth["X"]
        ratios += list(np.einsum("ni,nij,nj->n", d, np.linalg.inv(sol.point_cofactor), d) / 3)
        s0.append(sol.sigma0)
    assert 0.7 < np.mean(ratios) < 1.3, np.mean(ratios)
    assert 0.9 < np.mean(s0) < 1.1


def test_a_control_coordinate_1000_m_off_is_flagged_by_point_and_axis():
    prob, truth = _problem(12, seed=3, control_error=(2, 0, 1000.0))
    sol = adjust(prob, ModelAdjustmentConfig())
    bad = [r for r in sol.rejected if r["kind"] == "control"]
    assert [(r["point"], r["axis"]) for r in bad] == [(prob.ground_ids[prob.cg[2]], "X")]
    assert not sol.control_used[2, 0] and sol.control_used[2, 1:].all()
    assert np.abs(sol.points - truth["X"]).max() < 1.0  # the rest of the control holds the block


def test_level_system_solves_and_inverts_a_block_tridiagonal_system():
    """The breadth-first levels and the selected inverse against numpy on a random coupled system."""
    rng = np.random.default_rng(5)
    M = 9
    pairs = [(a, b) for a in range(M) for b in range(M) if abs(a - b) <= 2]
    pa, pb = np.array(pairs).T
    ls = LevelSystem(M, pa, pb, np.arange(M, dtype=float))
    assert ls.n_levels >= 4 and (np.abs(ls.level[pa] - ls.level[pb]) <= 1).all()
    B = rng.normal(size=(7 * M, 7 * M))
    mask = np.kron((np.abs(np.subtract.outer(np.arange(M), np.arange(M))) <= 2).astype(float), np.ones((7, 7)))
    S = (B @ B.T + 7 * M * np.eye(7 * M)) * mask
    S = 0.5 * (S + S.T)
    flat, keep = ls.flat_index(pa, pb)
    blocks = np.array([S[7 * a:7 * a + 7, 7 * b:7 * b + 7] for a, b in zip(pa[keep], pb[keep])])
    buf = np.bincount(flat.ravel(), weights=blocks.ravel(), minlength=ls.size)
    fac = ls.factor(buf)
    rhs = rng.normal(size=7 * M)
    assert np.allclose(ls.solve(fac, rhs), np.linalg.solve(S, rhs), atol=1e-12)
    Z = ls.selected_inverse(fac)[flat]
    Sinv = np.linalg.inv(S)
    ref = np.array([Sinv[7 * a:7 * a + 7, 7 * b:7 * b + 7] for a, b in zip(pa[keep], pb[keep])])
    assert np.abs(Z - ref).max() < 1e-12 * np.abs(Sinv).max() * 1e3


def test_singular_system_is_a_clear_error():
    prob, _ = _problem(4, seed=6)
    prob.cp[:] = 0.0  # no control: the datum is missing
    with pytest.raises(SolveError, match="not determined"):
        adjust(prob, ModelAdjustmentConfig(snooping=False))


# ----------------------------------------------------------------------------- the strip stage
@pytest.fixture(scope="module")
def block():
    return make_block(3, 10, seed=3)


def test_block_recovers_the_truth_all_models_at_once(block):
    s, layout = block
    rep = solve_project(s.project, "triplets")
    ma = rep.details["model_adjustment"]
    # one adjustment of every model of every strip (8 triplets a strip), no rounds strip by strip
    assert ma["models"] == 3 * 8 and ma["converged"] and rep.converged
    assert ma["iterations"] <= 10
    # the report's global test is the image observations' (windows'); the model stage's redundancy is its own
    assert rep.global_test is not None and rep.redundancy == rep.details["sigma0_parts"]["windows"]["redundancy"]
    assert rep.details["sigma0_parts"]["model_stage"]["redundancy"] == ma["redundancy"]
    rmse = rep.check_rmse_m
    assert max(rmse[:2]) < 0.12 and rmse[2] < 0.25, rmse
    assert len(rep.check_residuals) > 20
    # point sigmas reported for the adjusted points; control tested coordinate by coordinate
    assert set(rep.point_sigmas) >= {c.point_id for c in rep.check_residuals}
    axes = {(c.point_id, c.axis) for c in rep.control_tests}
    assert len(axes) == 3 * layout.full_control + layout.height_control
    assert all(np.isfinite(c.r) and 0 <= c.r <= 1 for c in rep.control_tests)


def test_long_strip_models_better_than_the_cantilever_chain():
    """Control every 10 photos along 40: the chain's one polynomial cannot follow it, the models can."""
    s, _ = make_block(1, 40, seed=5, perimeter_every=10, height_every=10)
    cfg = StripConfig.from_project(s.project, 3)
    cfg.fit = "cantilever"
    chain = solve_project(s.project, "triplets", cfg)
    models = solve_project(s.project, "triplets")
    assert "model_adjustment" not in chain.details
    assert np.mean(models.check_rmse_m) < 0.5 * np.mean(chain.check_rmse_m), (models.check_rmse_m,
                                                                              chain.check_rmse_m)


def test_block_control_blunder_flagged(block):
    s, _ = block
    proj = s.project.copy()
    g = next(g for g in proj.points.values() if g.role == "control")
    g.X += 1000.0
    rep = solve_project(proj, "triplets")
    assert (g.id, "X") in rep.flagged_control
    assert any(g.id in w and "control" in w for w in rep.warnings)
    assert max(rep.check_rmse_m) < 0.3


@pytest.mark.parametrize("method", ["pairs", "quads"])
def test_pairs_and_quads_through_the_same_machinery(method):
    s, _ = make_block(1, 12, seed=4, perimeter_every=4)
    rep = solve_project(s.project, method)
    ma = rep.details["model_adjustment"]
    k = {"pairs": 2, "quads": 4}[method]
    assert ma["models"] == 12 - k + 1 and rep.converged
    assert max(rep.check_rmse_m[:2]) < 0.2 and rep.check_rmse_m[2] < 0.4, rep.check_rmse_m


@pytest.mark.parametrize("k", [2, 3, 4])
def test_window_covariances_equal_the_dense_inverse(k):
    """The models' covariances the window solver returns from its own final solution (points eliminated,
    the inner datum by the S-transformation of the diagonal blocks only) equal those from each window's
    full inverse -- with a blunder, so that data snooping re-solves some windows first. The solver's come from the
    linearisation of every window's last step (below the convergence tolerance, 1e-7 model units), the dense
    inverse from one at the solution: equal to 1e-7 of the largest element (they differ by 3e-9 to 2e-8)."""
    from triplet_at.core.model_adjustment import window_covariances_dense
    from triplet_at.core.observations import collect
    from triplet_at.core.window import WindowConfig, orient_windows, strip_windows

    s, _ = make_block(2, 7, seed=9)
    tie = next(m for m in s.project.photos[3].points() if s.project.point_role(m.point_id) == "tie")
    tie.y += 0.08  # 80 um across the flight (y-parallax: found by pairs too)
    obs = collect(s.project)
    wins = [w for st in s.project.strips() for w in strip_windows([obs.photo_ids.index(p.id) for p in st], k)]
    run = orient_windows(obs, wins, WindowConfig(k=k, model_covariances=True))
    assert run.rejected.any()
    dense = window_covariances_dense(obs, run)
    Pm = run.model_covariances.shape[1] - k
    worst = 0.0
    for wi, (dp, dc) in enumerate(dense):
        own_p, own_c = run.model_covariances[wi, :len(dp)], run.model_covariances[wi, Pm:]
        assert np.abs(own_p - dp).max() < 1e-7 * np.abs(dp).max() and np.abs(own_c - dc).max() < 1e-7 * np.abs(dc).max()
        worst = max(worst, np.abs(own_p - dp).max() / np.abs(dp).max(), np.abs(own_c - dc).max() / np.abs(dc).max())
        assert not run.model_covariances[wi, len(dp):Pm].any()  # padding
        # inner datum: the similarity's seven directions carry no variance
        assert np.all(np.linalg.eigvalsh(own_p) > -1e-12 * np.abs(own_p).max())
    print(f"k = {k}: largest difference to the dense inverse {worst:.1e} of the largest element")


def test_statistics_scale_with_a_common_scaling_of_all_a_priori_sigmas():
    """All a-priori sigmas (image and control) x 10, the data unchanged: the solution is the same, every w
    of the model stage is w / 10 (Baarda's w is v over its a-priori sigma), tau (w over the estimated
    sigma0, the windows') and therefore the tau-test's decisions are identical -- in the windows and in the model stage.
    (The start's tie weight once was a fixed 0.5 m: the start, and the models' weights turned by it,
    then moved with the scale of the control sigmas.)"""
    import triplet_at.core.model_adjustment as ma
    from triplet_at.core.synthetic_cases import set_image_sigma

    block, _ = make_block(4, 25, seed=1)
    q = sorted(q for q, g in block.project.points.items() if g.role == "control")[5]
    block.project.points[q].Z += 1.0  # a control error (sigma 0.1 m) for the model stage's tau-test to find
    base = block.project.settings.image_sigma_um
    solutions, reports = [], []
    original = ma.adjust

    def keep(prob, cfg=None):
        sol = original(prob, cfg)
        solutions.append((prob, sol))
        return sol

    ma.adjust = keep
    try:
        for factor in (1.0, 10.0):
            set_image_sigma(block, base * factor, control_factor=factor)
            cfg = StripConfig.from_project(block.project, 3)
            cfg.window.test = "tau"
            reports.append(solve_project(block.project, "triplets", cfg))
            set_image_sigma(block, base, control_factor=1.0 / factor)
    finally:
        ma.adjust = original
    (p1, s1), (p2, s2) = solutions
    r1, r2 = reports
    assert s1.rejected and r1.residuals.flagged_axes  # there are decisions to compare
    assert [(r["point"], r["axis"]) for r in s1.rejected] == [(q, "Z")]  # tau by the windows' sigma0: no false alarm
    assert [(r["point"], r["axis"], r["kind"]) for r in s1.rejected] == \
        [(r["point"], r["axis"], r["kind"]) for r in s2.rejected]
    assert r1.residuals.flagged_axes == r2.residuals.flagged_axes
    np.testing.assert_allclose(s2.points, s1.points, rtol=0, atol=1e-8)
    np.testing.assert_allclose(p2.mp * 100.0, p1.mp, rtol=1e-9, atol=1e-12 * np.abs(p1.mp).max())
    np.testing.assert_allclose(10.0 * s2.w_model, s1.w_model, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(10.0 * s2.w_control, s1.w_control, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(s2.w_model / s2.sigma0, s1.w_model / s1.sigma0, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(10.0 * r2.residuals.w, r1.residuals.w, rtol=1e-8, atol=1e-8)
    assert np.isclose(10.0 * s2.sigma0, s1.sigma0, rtol=1e-10)


@pytest.mark.parametrize("band, chunk", [(False, 64), (True, 64), (True, 2), (False, 1)])
@pytest.mark.parametrize("M, reach", [(23, 2), (30, 3), (17, 1)])
def test_merged_levels_in_place_equal_the_dense_solve_and_inverse(band, chunk, M, reach, monkeypatch):
    """Levels merged up to 4 models (of several sizes along the system), factorised by levels in place of the
    matrix or as a band, and the selected inverse in place of the factorisation (its levels' own parts a chunk
    of levels at a time): against numpy's dense solve and inverse."""
    import triplet_at.core.model_adjustment as ma

    monkeypatch.setattr(ma, "INVERSE_CHUNK_LEVELS", chunk)
    rng = np.random.default_rng(7)
    near = np.abs(np.subtract.outer(np.arange(M), np.arange(M))) <= reach  # models coupled up to reach apart
    pa, pb = np.nonzero(near)
    ls = LevelSystem(M, pa, pb, np.arange(M, dtype=float), merged_models=4, band=band)
    assert ls.n_levels < M // 2 and ls.sizes.max() <= 4 and (np.abs(ls.level[pa] - ls.level[pb]) <= 1).all()
    assert ls.kd == 7 * reach + 6  # (the models in order along the system)
    F = rng.normal(size=(7 * M, 7 * M))
    S = np.kron(near, np.ones((7, 7))) * (F @ F.T) + 7 * M * np.eye(7 * M)
    by_block = S.reshape(M, 7, M, 7).transpose(0, 2, 1, 3)  # (a, b) -> the 7 x 7 block
    flat, keep = ls.flat_index(pa, pb)
    buf = np.zeros(ls.size)
    buf[flat] = by_block[pa[keep], pb[keep]]
    fac = ls.factor(buf)
    assert isinstance(fac, _BandFactor) == band and ls.band_factors == band
    rhs = rng.normal(size=7 * M)
    assert np.allclose(ls.solve(fac, rhs), np.linalg.solve(S, rhs), atol=1e-12)
    Z = ls.selected_inverse(fac, overwrite=True)
    assert Z is buf  # no new memory
    Sinv = np.linalg.inv(S).reshape(M, 7, M, 7).transpose(0, 2, 1, 3)
    assert np.abs(Z[flat] - Sinv[pa[keep], pb[keep]]).max() < 1e-9 * np.abs(Sinv).max()


def _dense_statistics(prob, sol):
    """The cofactors of the adjusted problem from the dense normal matrix at the solution (analytic Jacobian
    of e = s R x + t - X and of the control, parameters ln s, small angles, t per model and X per point)."""
    M, G, n = prob.n_models, len(prob.ground_ids), len(prob.mw)
    u = 7 * M + 3 * G
    y = sol.scale[prob.mw, None] * np.einsum("nij,nj->ni", sol.rotation[prob.mw], prob.mx)
    A = np.zeros((3 * n + 3 * len(prob.cg), u))
    for o in range(n):
        m, g = prob.mw[o], prob.mg[o]
        r = slice(3 * o, 3 * o + 3)
        A[r, 7 * m] = y[o]
        A[r, 7 * m + 1:7 * m + 4] = -np.array([[0, -y[o, 2], y[o, 1]], [y[o, 2], 0, -y[o, 0]], [-y[o, 1], y[o, 0], 0]])
        A[r, 7 * m + 4:7 * m + 7] = np.eye(3)
        A[r, 7 * M + 3 * g:7 * M + 3 * g + 3] = -np.eye(3)
    P = np.zeros((len(A), len(A)))
    w = np.where(sol.model_used[:, None, None], prob.mp, 0.0)
    for o in range(n):
        P[3 * o:3 * o + 3, 3 * o:3 * o + 3] = w[o]
    for c, g in enumerate(prob.cg):
        r = 3 * n + 3 * c
        A[r:r + 3, 7 * M + 3 * g:7 * M + 3 * g + 3] = np.eye(3)
        P[r:r + 3, r:r + 3] = np.diag(np.where(sol.control_used[c], prob.cp[c], 0.0))
    Q = np.linalg.inv(A.T @ P @ A)
    Qgg = np.array([Q[7 * M + 3 * g:7 * M + 3 * g + 3, 7 * M + 3 * g:7 * M + 3 * g + 3] for g in range(G)])
    AQA = A @ Q @ A.T
    r_model = np.array([np.diag((np.linalg.inv(prob.mp[o]) - AQA[3 * o:3 * o + 3, 3 * o:3 * o + 3]) @ prob.mp[o])
                        for o in range(n)])
    r_control = np.array([1.0 - np.diag(AQA[3 * n + 3 * c:3 * n + 3 * c + 3, 3 * n + 3 * c:3 * n + 3 * c + 3])
                          * prob.cp[c] for c in range(len(prob.cg))])
    return Qgg, r_model, np.where(prob.cp > 0, r_control, 0.0)


@pytest.mark.parametrize("chunk, band", [(4096, True), (37, True), (4096, False)])
def test_statistics_equal_the_dense_inverse(monkeypatch, chunk, band):
    """Point cofactors and redundancy numbers (merged levels, the point pairs in chunks, every row's own block;
    the reduced system as a band or by levels) against the inverse of the whole normal matrix."""
    import triplet_at.core.model_adjustment as ma

    monkeypatch.setattr(ma, "PAIR_CHUNK", chunk)
    monkeypatch.setattr(ma, "BAND_MAX_KD", 10_000 if band else -1)
    prob, _ = _problem(20, seed=4)
    sol = adjust(prob, ModelAdjustmentConfig(snooping=False, tolerance_m=1e-9))
    assert sol.levels < 20  # merged
    assert (sol.band > 0) == band
    Qgg, r_model, r_control = _dense_statistics(prob, sol)
    scale = np.abs(Qgg).max()
    assert np.abs(sol.point_cofactor - Qgg).max() < 1e-9 * scale
    assert np.abs(sol.r_model - r_model).max() < 1e-9
    assert np.abs(sol.r_control - r_control).max() < 1e-9


def test_kept_row_covariances_give_the_statistics_of_the_inverted_weights():
    """The statistics take the model rows' cofactors from the covariances the weights were inverted from
    (``ModelProblem.mcov``), scaled by the variance components: the same redundancy numbers and w as from
    inverting the weights again, with and without variance components."""
    import dataclasses

    prob, truth = _problem(12, seed=5)
    prob.mgroup = np.arange(len(prob.mw)) % 2  # two variance-component groups
    prob.group_names = ["even", "odd"]
    prob.mp[prob.mgroup == 1] /= 4.0  # the odd rows' a-priori sigmas twice the true ones: a factor 1/2 to find
    kept = dataclasses.replace(prob, mcov=np.linalg.inv(prob.mp), mp=prob.mp.copy())
    for vc in (0, 2):
        cfg = ModelAdjustmentConfig(snooping=False, variance_components=vc)
        a, b = adjust(kept, cfg), adjust(dataclasses.replace(prob, mp=prob.mp.copy()), cfg)
        np.testing.assert_allclose(a.r_model, b.r_model, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.w_model, b.w_model, rtol=1e-9, atol=1e-12)
        assert a.variance_factors == pytest.approx(b.variance_factors)
    assert a.variance_factors["odd"] < 0.7 * a.variance_factors["even"]  # (the components did their work)
    # weights changed without their covariances: those are not used (the weights are inverted again)
    cfg = ModelAdjustmentConfig(snooping=False)
    stale = adjust(dataclasses.replace(kept, mp=2.0 * prob.mp), cfg)
    fresh = adjust(dataclasses.replace(prob, mp=2.0 * prob.mp), cfg)
    np.testing.assert_allclose(stale.r_model, fresh.r_model, rtol=1e-9, atol=1e-12)
