"""The windows' batched normal equations (core.window._normals, cell layout, element-by-element partials)
against a plain dense least squares built per window from the bundle's Jacobian (core.geometry)."""
import numpy as np
import pytest

from triplet_at.core import window as wm
from triplet_at.core.geometry import collinearity_jacobian
from triplet_at.core.observations import collect
from triplet_at.core.synthetic import make_strip


def _batch(k, seed):
    """A small strip's windows at their initial approximations, with one image switched off whose point
    keeps two rays (k > 2) and one whose point is left with a single ray (it leaves the window)."""
    s = make_strip(7, seed=seed)
    obs = collect(s.project)
    batch = wm.build_batch(obs, wm.strip_windows(list(range(len(obs.photo_ids))), k), k)
    rays = np.bincount(batch.pt, minlength=len(batch.pt_window))
    three = np.flatnonzero(rays[batch.pt] == 3)
    two = np.flatnonzero(rays[batch.pt] == 2)
    assert len(two) and (len(three) or k == 2)
    if k > 2:
        batch.use[three[4]] = False  # a rejected image of a three-ray point: the point stays with two rays
    batch.use[two[7]] = False  # a two-ray point left with one: it goes
    rays_used = np.bincount(batch.pt[batch.use], minlength=len(batch.pt_window))
    use = batch.use & (rays_used[batch.pt] >= 2)  # as _solve
    wgt = np.where(use, 1.0 / batch.sigma ** 2, 0.0)
    eo = wm._initial_eo(batch)
    pts = wm._initial_points(batch, eo)
    return batch, wgt, eo, pts


def _dense(batch, wgt, eo, pts, wi):
    """Window wi's full normal equations from the (n, 2, 9) Jacobian: its free orientation elements, then
    its points with >= 2 weighted rays (the others have no block)."""
    k = batch.k
    rows = np.flatnonzero(batch.win == wi)
    free = np.flatnonzero(~wm.datum_mask(k).ravel())
    pts_w = np.flatnonzero(batch.pt_window == wi)
    live = pts_w[np.bincount(batch.pt[rows], weights=wgt[rows] > 0, minlength=len(batch.pt_window))[pts_w] >= 2]
    col = {p: len(free) + 3 * i for i, p in enumerate(live)}
    xy, J, _ = collinearity_jacobian(eo[wi], pts[batch.pt[rows]], batch.slot[rows], batch.focal[rows])
    v = (batch.xy[rows] - xy).ravel()
    A = np.zeros((2 * len(rows), len(free) + 3 * len(live)))
    for i, r in enumerate(rows):
        for e, u in enumerate(free):
            if u // 6 == batch.slot[r]:
                A[2 * i:2 * i + 2, e] = J[i, :, u % 6]
        if batch.pt[r] in col:
            A[2 * i:2 * i + 2, col[batch.pt[r]]:col[batch.pt[r]] + 3] = J[i, :, 6:]
    Pw = np.repeat(wgt[rows], 2)
    N = A.T @ (Pw[:, None] * A)
    b = A.T @ (Pw * v)
    return dict(N=N, b=b, A=A, rows=rows, live=live, F=len(free))


@pytest.mark.parametrize("k, seed", [(2, 3), (3, 5), (4, 8)])
def test_normals_and_cofactors_match_a_dense_least_squares(k, seed):
    batch, wgt, eo, pts = _batch(k, seed)
    cells = wm._Cells(batch, wgt)
    ne = wm._normals(cells, eo, pts, final=True)
    W = len(batch.photos)
    d_free = np.linalg.solve(ne["N"], ne["rhs"][..., None])[..., 0]
    d_pts = cells.points(wm._point_step(ne, d_free))
    Qf = np.linalg.inv(ne["N"])
    q = wm._image_cofactors(cells, ne, Qf)
    for wi in range(W):
        ref = _dense(batch, wgt, eo, pts, wi)
        F = ref["F"]
        N, b = ref["N"], ref["b"]
        Noo, Nop, Npp = N[:F, :F], N[:F, F:], N[F:, F:]
        Npp_inv = np.linalg.inv(Npp)
        N_red = Noo - Nop @ Npp_inv @ Nop.T
        rhs = b[:F] - Nop @ Npp_inv @ b[F:]
        np.testing.assert_allclose(ne["N"][wi], N_red, rtol=1e-10, atol=1e-10 * np.abs(N_red).max())
        np.testing.assert_allclose(ne["rhs"][wi], rhs, rtol=1e-10, atol=1e-10 * np.abs(rhs).max())
        # the corrections: the dense solve of all unknowns at once
        dx = np.linalg.solve(N, b)
        np.testing.assert_allclose(d_free[wi], dx[:F], rtol=1e-8, atol=1e-10 * np.abs(dx[:F]).max())
        np.testing.assert_allclose(d_pts[ref["live"]].ravel(), dx[F:], rtol=1e-8, atol=1e-10 * np.abs(dx[F:]).max())
        # the cofactors of the adjusted observations A Q_xx A^T (2 x 2 per image), of every image, used or not
        Qxx = np.linalg.inv(N)
        A = ref["A"].reshape(len(ref["rows"]), 2, -1)
        q_ref = A @ Qxx @ np.transpose(A, (0, 2, 1))
        np.testing.assert_allclose(q[ref["rows"]], q_ref, rtol=1e-10, atol=1e-10 * np.abs(q_ref).max())
        # the points' own cofactor blocks (state "Qp"): the dense N_pp^-1 blocks (block diagonal)
        Qp = cells.points(ne["Qp"])[ref["live"]]
        for i in range(len(ref["live"])):
            np.testing.assert_allclose(Qp[i], Npp_inv[3 * i:3 * i + 3, 3 * i:3 * i + 3], rtol=1e-10,
                                       atol=1e-10 * np.abs(Qp[i]).max())
    # the dropped point has no block and no correction; a one-ray point's cells add nothing
    gone = np.setdiff1d(np.arange(len(batch.pt_window)),
                        np.concatenate([_dense(batch, wgt, eo, pts, wi)["live"] for wi in range(W)]))
    assert len(gone) >= 1
    assert (cells.points(ne["Qp"])[gone] == 0).all() and (d_pts[gone] == 0).all()


def test_windows_of_unequal_size_solved_in_groups_give_the_same_state(monkeypatch):
    """The cells pad every window to the most points of any: windows of very different sizes are solved in
    groups (_solve_grouped), with the same result as one solve."""
    s = make_strip(12, seed=4, extra_points=True)
    obs = collect(s.project)
    # the extra ties of the first photos switched off: the first windows have 9 points, the others 13
    extra = np.array([p.endswith(("a", "b")) and int(p.split("-")[1][:2]) <= 6 for p in obs.point_ids])
    obs.active[extra[obs.point_index]] = False
    batch = wm.build_batch(obs, wm.strip_windows(list(range(len(obs.photo_ids))), 3), 3)
    counts = np.bincount(batch.pt_window)
    assert counts.max() > 1.3 * counts.min()
    cfg = wm.WindowConfig(k=3)
    one = wm._solve(batch, cfg)
    solve, sizes = wm._solve, []

    def spy(b, c, start=None):
        sizes.append(len(b.photos))
        return solve(b, c, start)

    monkeypatch.setattr(wm, "_solve", spy)
    grouped = wm._solve_grouped(batch, cfg, max_padding=1.0)
    assert len(sizes) >= 2 and sum(sizes) == len(batch.photos)
    assert set(grouped) == set(one)
    for key in one:  # the same to rounding (the padding changes the order of some sums, and a window at a group's
        # border starts from the level-flight start instead of its neighbours, ``window._waves``); the last
        # corrections, ~1e-10, to the rounding of the solution (model units)
        a = np.asarray(one[key], float)
        atol = 1e-11 if key == "last_step" else 1e-10 * np.nanmax(np.abs(a), initial=0.0)
        np.testing.assert_allclose(np.asarray(grouped[key], float), a, rtol=1e-9, atol=atol, err_msg=key)


def test_a_window_expected_to_converge_too_early_is_iterated_on(monkeypatch):
    """A window stops iterating when its next step is expected below the tolerance; the statistics pass takes the
    step of its own normal equations and confirms it. Where the expectation is wrong (here forced after every
    pass, for every window) the step is not below the tolerance, the window iterates on, and the outcome is the
    same as without the shortcut; at the iteration cap an unconfirmed window is not reported converged and no
    window takes more steps than the cap."""
    from triplet_at.core.synthetic_block import make_block

    s, _ = make_block(2, 7, seed=9)
    tie = next(m for m in s.project.photos[3].points() if s.project.point_role(m.point_id) == "tie")
    tie.y += 0.08  # a blunder: data snooping re-solves windows from their solution as well
    obs = collect(s.project)
    wins = [w for st in s.project.strips() for w in wm.strip_windows([obs.photo_ids.index(p.id) for p in st], 3)]
    cfg = wm.WindowConfig(k=3, model_covariances=True)
    monkeypatch.setattr(wm, "EXPECTED_MARGIN", 0.0)  # the reference: no window stops before its step is small
    ref = wm.orient_windows(obs, wins, cfg)
    iterate, confirmations = wm._iterate, []

    def too_early(chunk, eo, pts, converged, last_step, config):
        iterate(chunk, eo, pts, converged, last_step, config)
        confirmations.append(int((~converged[chunk[0]]).sum()))
        converged[chunk[0]] |= np.isfinite(eo[chunk[0]]).all(axis=(1, 2))  # every window "expected" at once

    monkeypatch.setattr(wm, "_iterate", too_early)
    run = wm.orient_windows(obs, wins, cfg)
    assert sum(confirmations) > 0  # some were expected too early, and the statistics pass sent them back
    assert all(w.converged for w in run.windows) and np.array_equal(run.rejected, ref.rejected)
    eo, eo_ref = (np.stack([w.eo for w in r.windows]) for r in (run, ref))
    assert np.abs(eo - eo_ref).max() < 1e-9
    assert np.nanmax(np.abs(run.w - ref.w)) < 1e-5 and np.nanmax(np.abs(run.r - ref.r)) < 1e-7
    capped = wm.orient_windows(obs, wins, wm.WindowConfig(k=3, max_iterations=2, model_covariances=True))
    assert max(w.iterations for w in capped.windows) <= 2
    assert not all(w.converged for w in capped.windows)  # two steps are not enough: the others are not confirmed
