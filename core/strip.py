"""Steps 6-9 of the C&GS method with Mikhail's change: orient windows of k photos
(pairs, triplets, quadruplets), chain them into strips (cantilever extension),
fit the strips to control (7-parameter similarity, then the classic polynomial
strip correction), resect every photo, and report.

Registered in ``core.solve`` as the methods ``pairs`` (k = 2), ``triplets``
(k = 3) and ``quads`` (k = 4).
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from functools import cached_property
from itertools import compress
from operator import attrgetter
from typing import Optional

import numpy as np

from .batched import first_seen_order
from .geometry import angles_from_matrix, rotation_matrix
from .model import CONTROL_ROLES, ExteriorOrientation, Project
from .observations import ImageObservations, collect
from .reliability import auto_snooping_reason, critical_value
from .report import FLAG_BLUNDER, FLAG_INACTIVE, ObservationResiduals, PointResidual, SolveError, SolveReport
from .resection import resect
from .solve import register
from .transform import Similarity, fit_similarity, similarity_closed_form_batched
from .window import (WINDOW_NAMES, WindowConfig, WindowError, WindowRun, datum_mask, orient_windows, stage_test,
                     strip_windows, window_label, windows_global_test, windows_vpv)

log = logging.getLogger(__name__)

METHOD_K = {"pairs": 2, "triplets": 3, "quads": 4}


@dataclass
class StripConfig:
    """Options of the strip methods (defaults from the project settings)."""

    k: int = 3
    window: WindowConfig = field(default_factory=WindowConfig)
    polynomial_degree: int = 3  # strip correction after the similarity: 0 (none), 2 or 3 (lowered to what
    #                             the control along the strip determines)
    global_alpha: float = 0.05  # significance level of the global (chi-square) test of sigma0
    max_control_rejected_fraction: float = 0.25  # snooping removes at most this share of the control coordinates
    check_points_as_ties: bool = True  # check points' images tie the windows; False: left out of the windows
    #                                    and intersected from the resected photos afterwards (independent check)
    blas_threads: Optional[int] = 1  # BLAS threads during the solve (None: as inherited). One: the products are
    #                                  many and small (per window, per level); with OpenBLAS on both cores the
    #                                  triplets took 14-23 s instead of 1.4-1.5 s on the 20 x 50 and 10 x 50 blocks
    #                                  of benchmarks/bench_block.py, and 2.8 s instead of 1.5 s on a 1000-photo strip
    fit: str = "models"  # models -> ground: "models" (all models adjusted together, core.model_adjustment)
    #                      or "cantilever" (the paper's C&GS chain, 7-parameter fit and polynomial per strip)

    @staticmethod
    def from_project(project: Project, k: int) -> "StripConfig":
        s = project.settings
        global_alpha = getattr(s, "global_test_alpha", 0.05)
        window = WindowConfig(k=k, max_iterations=s.max_iterations, tolerance=s.convergence_tolerance,
                              alpha=s.snooping_alpha, snooping=bool(getattr(s, "snooping", True)),
                              test=s.snooping_test, global_alpha=global_alpha)
        return StripConfig(k=k, window=window, polynomial_degree=s.strip_polynomial_degree, global_alpha=global_alpha,
                           check_points_as_ties=getattr(s, "check_points", "ties") != "independent")


@dataclass
class Join:
    """Cantilever extension: how window ``index`` fitted onto the strip built so far."""

    index: int
    photos: list[str]
    common_centres: int
    common_points: int
    rms_model: float  # RMS of the discrepancies, model units (base = 1)
    max_model: float
    scale: float  # scale factor of the window onto the strip


@dataclass
class StripModel:
    """One strip in its own model system (the first window's), from chained windows: arrays, and the
    same as dicts by photo and point id (built when first asked for)."""

    photo_ids: list[str]
    centre_xyz: np.ndarray  # (photos, 3) in photo_ids' order
    rotation_stack: np.ndarray  # (photos, 3, 3) M (model -> image)
    point_ids: list[str]  # sorted
    point_xyz: np.ndarray  # (points, 3)
    joins: list[Join]

    @cached_property
    def centres(self) -> dict[str, np.ndarray]:
        return dict(zip(self.photo_ids, self.centre_xyz))

    @cached_property
    def rotations(self) -> dict[str, np.ndarray]:  # photo id -> M (model -> image)
        return dict(zip(self.photo_ids, self.rotation_stack))

    @cached_property
    def points(self) -> dict[str, np.ndarray]:
        return dict(zip(self.point_ids, self.point_xyz))


# ----------------------------------------------------------------------------- chaining
def chain_windows(run: WindowRun, window_ids: list[int]) -> StripModel:
    """Cantilever extension: chain consecutive windows (sharing k - 1 photos) into the first
    window's model system. Each window is joined to the previous one by a 3D similarity on their
    common projection centres and model points (all joins at once), the joins are composed along
    the strip, and every point and centre takes the mean of its transformed positions."""
    wins = [run.windows[i] for i in window_ids]
    W = len(wins)
    k = run.k
    a = run.arrays
    sel = np.asarray(window_ids, np.intp)
    # the photos in the order they first come, the points in the observations' (by name)
    photo_order, cphoto = first_seen_order(a.photos[sel].ravel())
    photo_ids = [a.photo_ids[i] for i in photo_order.tolist()]
    cphoto = cphoto.reshape(W, k)  # (W, k)
    rows = a.rows(sel)
    gpts, gid = np.unique(a.point_index[rows], return_inverse=True)
    all_pts = [a.point_ids[i] for i in gpts.tolist()]
    G = len(all_pts)
    n_pts = np.diff(a.point_start)[sel]
    pw = np.repeat(np.arange(W), n_pts)  # window of every window-point
    xyz = a.points[rows]
    eo = a.eo[sel]  # (W, k, 6)
    # correspondences of join j (window j+1 onto window j): the k-1 common centres, then common points
    J = W - 1
    src_c = eo[1:, :k - 1, :3].reshape(-1, 3)
    dst_c = eo[:-1, 1:, :3].reshape(-1, 3)
    grp_c = np.repeat(np.arange(J), k - 1)
    key = pw.astype(np.int64) * G + gid
    order = np.argsort(key)
    later = pw >= 1
    want = (pw[later] - 1).astype(np.int64) * G + gid[later]
    pos = np.searchsorted(key[order], want)
    pos = np.minimum(pos, len(key) - 1)
    hit = key[order][pos] == want
    rows_later = np.flatnonzero(later)[hit]
    rows_prev = order[pos[hit]]
    src = np.concatenate([src_c, xyz[rows_later]])
    dst = np.concatenate([dst_c, xyz[rows_prev]])
    grp = np.concatenate([grp_c, pw[rows_later] - 1])
    is_point = np.r_[np.zeros(len(src_c), bool), np.ones(len(rows_later), bool)]
    joins: list[Join] = []
    T_scale, T_R, T_t = np.ones(W), np.tile(np.eye(3), (W, 1, 1)), np.zeros((W, 3))
    if J:
        cnt = np.bincount(grp, minlength=J)
        if (cnt < 3).any():
            j = int(np.flatnonzero(cnt < 3)[0])
            raise SolveError(f"cannot chain {WINDOW_NAMES.get(k)} {window_label(wins[j + 1].photo_ids)} to the strip: "
                             f"only {int(cnt[j])} common centres/points", wins[j + 1].photo_ids)
        sc, R, t, _ = similarity_closed_form_batched(src, dst, grp, J)
        d = dst - (sc[grp, None] * (R[grp] @ src[..., None])[..., 0] + t[grp])
        T_scale, T_R, T_t = _compose(sc, R, t)  # strip <- window j <- window j+1
        # discrepancies in strip units (the join's window j expressed in the strip)
        norm = T_scale[grp] * np.linalg.norm(d, axis=1)
        n_c = np.bincount(grp[~is_point], minlength=J)
        rms = np.sqrt(np.bincount(grp, weights=norm ** 2, minlength=J) / cnt)
        mx = np.zeros(J)
        np.maximum.at(mx, grp, norm)
        cnt, n_c, rms, mx, sc_list = cnt.tolist(), n_c.tolist(), rms.tolist(), mx.tolist(), sc.tolist()
        joins = [Join(index=window_ids[j + 1], photos=wins[j + 1].photo_ids, common_centres=n_c[j],
                      common_points=cnt[j] - n_c[j], rms_model=rms[j], max_model=mx[j], scale=sc_list[j])
                 for j in range(J)]
    # every window's points and centres into the strip, averaged
    P = T_scale[pw, None] * (T_R[pw] @ xyz[..., None])[..., 0] + T_t[pw]
    cnt_g = np.bincount(gid, minlength=G)
    Pm = np.stack([np.bincount(gid, weights=P[:, i], minlength=G) for i in range(3)], 1) / cnt_g[:, None]
    wc = np.repeat(np.arange(W), k)
    C = T_scale[wc, None] * (T_R[wc] @ eo[:, :, :3].reshape(-1, 3)[..., None])[..., 0] + T_t[wc]
    cp = cphoto.ravel()
    cnt_p = np.bincount(cp, minlength=len(photo_ids))
    Cm = np.stack([np.bincount(cp, weights=C[:, i], minlength=len(photo_ids)) for i in range(3)], 1) / cnt_p[:, None]
    # every photo's rotation from the first window it is in (photos are numbered in that order)
    _, first = np.unique(cphoto.ravel(), return_index=True)
    wf, sf = np.divmod(first, k)
    rot = rotation_matrix(eo[wf, sf, 3:]) @ np.transpose(T_R[wf], (0, 2, 1))
    return StripModel(photo_ids, Cm, rot, all_pts, Pm, joins)


def _compose(scale: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The similarities of windows 0..J into window 0 from the joins j (window j+1 onto window j):
    T_0 = I, T_j+1 = T_j o (scale_j, R_j, t_j)."""
    J = len(scale)
    T_scale, T_R, T_t = np.ones(J + 1), np.tile(np.eye(3), (J + 1, 1, 1)), np.zeros((J + 1, 3))
    T_scale[1:] = np.cumprod(scale)
    T_R[1:] = R
    step = 1
    while step <= J:  # the running products R_0 R_1 ... R_j by doubling: a batched product per power of two
        T_R[step:] = T_R[:-step] @ T_R[step:]
        step *= 2
    T_t[1:] = np.cumsum(T_scale[:-1, None] * (T_R[:-1] @ t[..., None])[..., 0], axis=0)
    return T_scale, T_R, T_t


# ----------------------------------------------------------------------------- control
@dataclass
class ControlFit:
    similarity: Similarity
    degree: int
    degree_reason: str
    sigma0: float
    polynomial: Optional["StripPolynomial"]
    ties: Optional[dict] = None  # blocks: how the strips agree at their shared points
    # the observations of the fit: ids (control first, then ties of other strips), model xyz, ground xyz,
    # weights (n, 3), sigmas (n, 3; m) and the number of control rows
    data: Optional[dict] = None


@dataclass
class StripPolynomial:
    """The classic strip correction in a strip-aligned frame (u along, v across, normalised):
    planimetry conformal  dU = a0 + a1 u + a2 u^2 + a3 u^3 - b1 v - 2 b2 u v - 3 b3 u^2 v,
                          dV = b0 + b1 u + b2 u^2 + b3 u^3 + a1 v + 2 a2 u v + 3 a3 u^2 v,
    height                dZ = c0 + c1 u + c2 u^2 + c3 u^3 + d0 v + d1 u v   (tilt across, twist).
    """

    degree: int
    origin: np.ndarray  # (2,) XY of the strip centre
    axis: np.ndarray  # (2,) unit vector along the strip
    half_length: float
    ab: np.ndarray  # planimetric coefficients [a0..a_d, b0..b_d]
    cd: np.ndarray  # height coefficients [c0..c_d, d0, d1]
    last_change: Optional[float] = None  # the fit's last correction where it stopped at its iteration cap

    def _uv(self, XY):
        d = XY - self.origin
        u = d @ self.axis / self.half_length
        v = d @ np.array([-self.axis[1], self.axis[0]]) / self.half_length
        return u, v

    @staticmethod
    def design(u, v, degree):
        n = len(u)
        Ap = np.zeros((2 * n, 2 * (degree + 1)))
        for i in range(degree + 1):
            Ap[:n, i] = u ** i  # a_i in dU
            Ap[n:, degree + 1 + i] = u ** i  # b_i in dV
            if i >= 1:
                Ap[:n, degree + 1 + i] = -i * u ** (i - 1) * v  # b_i in dU
                Ap[n:, i] = i * u ** (i - 1) * v  # a_i in dV
        Ah = np.column_stack([u ** i for i in range(degree + 1)] + ([v] if degree >= 1 else []) + ([u * v] if degree >= 2 else []))
        return Ap, Ah

    def correction(self, XYZ):
        XYZ = np.atleast_2d(XYZ)
        u, v = self._uv(XYZ[:, :2])
        return self.correction_from_design(*self.design(u, v, self.degree))

    def correction_from_design(self, Ap, Ah):
        """The correction at the points whose design matrices (``design``) are given."""
        n = len(Ah)
        duv = Ap @ self.ab
        dU, dV = duv[:n], duv[n:]
        e_u = self.axis
        e_v = np.array([-self.axis[1], self.axis[0]])
        dXY = np.outer(dU, e_u) + np.outer(dV, e_v)
        dZ = Ah @ self.cd
        return np.column_stack([dXY, dZ])


HELD_WEIGHT = 1.0 / 1e-4 ** 2  # the weight of a control coordinate with sigma 0 (held): sigma 0.1 mm


def control_weights(project: Project, ids: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Given coordinates (n, 3) and weights (n, 3) of control points: 1/sigma^2, a large weight for
    sigma 0 (held fixed, ``HELD_WEIGHT``), 0 where the role does not control the axis."""
    xyz = np.zeros((len(ids), 3))
    W = np.zeros((len(ids), 3))
    for i, q in enumerate(ids):
        g = project.points[q]
        axes = {"control": (0, 1, 2), "horizontal": (0, 1), "vertical": (2,)}[g.role]
        for a in axes:
            val = (g.X, g.Y, g.Z)[a]
            if val is None:
                continue
            xyz[i, a] = val
            s = g.sigma_m[a]
            W[i, a] = 1.0 / max(s, 1e-4) ** 2 if s is not None else 1.0 / 0.1 ** 2
    return xyz, W


MIN_POLYNOMIAL_COVER = 0.6  # share of the strip's length the control must span for a polynomial correction


def fit_to_control(model_xyz: np.ndarray, ground: np.ndarray, W: np.ndarray, centres: np.ndarray,
                   degree: int, project_points_model: Optional[np.ndarray] = None) -> ControlFit:
    """7-parameter fit, then the polynomial strip correction of the degree the control allows."""
    try:
        fit = fit_similarity(model_xyz, ground, W)
    except ValueError as exc:
        raise SolveError(f"too little control to fit the strip: {exc}") from None
    T = fit.transform
    poly = None
    reason = "as requested"
    if degree >= 1:
        tc = T.apply(centres)
        XY = tc[:, :2]
        origin = XY.mean(axis=0)
        d = XY - origin
        if len(XY) >= 2:
            _, _, vt = np.linalg.svd(d, full_matrices=False)
            axis = vt[0]
        else:
            axis = np.array([1.0, 0.0])
        half = max(np.abs(d @ axis).max(), 1.0)
        tg = T.apply(model_xyz)
        u = (tg[:, :2] - origin) @ axis / half
        plan = (W[:, 0] > 0) & (W[:, 1] > 0)
        height = W[:, 2] > 0
        # the degree the control can determine: distinct stations along the strip and redundancy
        # control is counted in stations along the strip, half a base wide
        uc = np.sort((tc[:, :2] - origin) @ axis / half)
        gap = 0.5 * float(np.median(np.diff(uc))) if len(uc) > 1 else 0.1

        def stations(mask):  # distinct positions along the strip, half a base wide
            return len(np.unique(np.floor(u[mask] / max(gap, 1e-9))))
        # and a strip of n photos carries at most a polynomial of degree (n - 1) / 2 (2d + 1 photos for degree d)
        dmax = min(stations(plan) - 1, stations(height) - 1, 3, (len(centres) - 1) // 2)
        # redundancy: 7 similarity parameters plus 2 (d - 1) planimetric and d terms in height
        while dmax >= 2 and int((W > 0).sum()) - 7 - 2 * (dmax - 1) - dmax < 2:
            dmax -= 1
        # a polynomial is not extrapolated: the control must spread over most of the strip (u in -1..1)
        cover = min((np.ptp(u[m]) / 2.0 if m.any() else 0.0) for m in (plan, height))
        if cover < MIN_POLYNOMIAL_COVER:
            dmax = 0
        use = min(degree, max(dmax, 0))
        if use < degree and cover < MIN_POLYNOMIAL_COVER:
            reason = (f"reduced from {degree} to {use}: the control covers {cover:.0%} of the strip's length (a "
                      f"polynomial needs {MIN_POLYNOMIAL_COVER:.0%}; it would be extrapolated)")
        elif use < degree:
            reason = (f"reduced from {degree} to {use}: the control has {stations(plan)} planimetric and "
                      f"{stations(height)} height stations along a strip of {len(centres)} photos")
        if use >= 2:
            poly = StripPolynomial(use, origin, axis, half, np.zeros(2 * (use + 1)), np.zeros(use + 3))
            T, poly, sigma0 = _fit_similarity_and_polynomial(model_xyz, ground, W, plan, T, poly)
            fit = SimilarityFitSummary(sigma0)
        elif use == 1:
            reason = "degree 1 is the similarity itself: no polynomial"
            use = 0
        degree = use
    return ControlFit(T, degree, reason, fit.sigma0, poly)


@dataclass
class SimilarityFitSummary:
    sigma0: float


def _fit_similarity_and_polynomial(model_xyz, ground, W, plan, T: Similarity, poly: StripPolynomial,
                                   iterations: int = 20):
    """The similarity and the polynomial's terms of degree >= 2 (those the similarity cannot absorb:
    bending and twist) adjusted together by Gauss-Newton on one weighted least-squares problem.

    Parameters: log scale, three small rotation angles applied after ``T``'s rotation, the
    translation, then the planimetric (a_i, b_i) and height (c_i, twist) terms of degree >= 2.
    The polynomial's own dependence on the position is neglected in the Jacobian (it changes
    millimetres over kilometres), which the iteration absorbs.
    """
    from .geometry import rotation_matrix, rotation_with_derivatives

    d = poly.degree
    n = len(model_xyz)
    e_u = poly.axis
    e_v = np.array([-poly.axis[1], poly.axis[0]])
    plan_cols = [i for i in range(2, d + 1)] + [d + 1 + i for i in range(2, d + 1)]
    height_cols = list(range(2, d + 1)) + [d + 2]  # u^2..u^d and the twist u v
    npl, nh = len(plan_cols), len(height_cols)
    w = W.reshape(-1)
    R0 = T.rotation
    ls, ang, t = np.log(T.scale), np.zeros(3), T.translation.copy()
    ab = np.zeros(2 * (d + 1))
    cd = np.zeros(d + 3)
    y = model_xyz @ R0.T
    for _ in range(iterations):
        Ma, *dMa = rotation_with_derivatives(ang[None])[0]  # M and its three derivatives
        tg = np.exp(ls) * y @ Ma + t
        poly.ab, poly.cd = ab, cd
        Ap, Ah = StripPolynomial.design(*poly._uv(tg[:, :2]), d)
        pred = tg + poly.correction_from_design(Ap, Ah)
        v = np.where(W > 0, ground - pred, 0.0)
        J = np.zeros((n, 3, 7 + npl + nh))
        J[:, :, 0] = tg - t
        for i in range(3):
            J[:, :, 1 + i] = np.exp(ls) * y @ dMa[i]
        J[:, :, 4:7] = np.eye(3)
        Ap = Ap[:, plan_cols]
        J[:, 0, 7:7 + npl] = Ap[:n] * e_u[0] + Ap[n:] * e_v[0]
        J[:, 1, 7:7 + npl] = Ap[:n] * e_u[1] + Ap[n:] * e_v[1]
        J[:, 2, 7 + npl:] = Ah[:, height_cols]
        A = J.reshape(-1, J.shape[2])
        N = A.T @ (A * w[:, None])
        dx = np.linalg.lstsq(N, A.T @ (w * v.reshape(-1)), rcond=None)[0]
        ls += dx[0]
        ang += dx[1:4]
        t += dx[4:7]
        ab[plan_cols] += dx[7:7 + npl]
        cd[height_cols] += dx[7 + npl:]
        last_change = float(np.abs(dx).max())
        if last_change < 1e-10:
            last_change = None  # converged
            break
    poly.last_change = last_change  # None when converged, else the last correction at the iteration cap
    T = Similarity(float(np.exp(ls)), rotation_matrix(ang).T @ R0, t)
    poly.ab, poly.cd = ab, cd
    tg = T.apply(model_xyz)
    res = np.where(W > 0, ground - (tg + poly.correction(tg)), 0.0)
    red = int((W > 0).sum()) - 7 - npl - nh
    sigma0 = float(np.sqrt((W * res * res).sum() / red)) if red > 0 else float("nan")
    return T, poly, sigma0


def apply_fit(fit: ControlFit, model_xyz: np.ndarray) -> np.ndarray:
    g = fit.similarity.apply(model_xyz)
    if fit.polynomial is not None:
        g = g + fit.polynomial.correction(g)
    return g


# ----------------------------------------------------------------------------- the stage
@register("pairs")
@register("triplets")
@register("quads")
def run(project: Project, config: Optional[StripConfig] = None, method: str = "triplets", progress=None,
        cancelled=None) -> SolveReport:
    """Orient the project's strips by windows of k photos, chain, fit to control, resect."""
    from .bundle import blas_threads

    config = config or StripConfig.from_project(project, METHOD_K[method])
    with blas_threads(config.blas_threads):
        return _run(project, config, method, progress, cancelled)


def _run(project: Project, config: StripConfig, method: str, progress, cancelled) -> SolveReport:
    t0 = time.perf_counter()
    k = METHOD_K[method]

    def step(frac, text):
        if cancelled is not None and cancelled():
            raise SolveError("cancelled")
        if progress is not None:
            progress(frac, text)

    step(0.0, "refining image coordinates")
    obs = collect(project)
    all_obs, obs_check = obs, None
    role = {q: g.role for q, g in project.points.items()}  # a point not in project.points is a tie
    if not config.check_points_as_ties:  # independent check: their images stay out of the windows
        is_check = np.array([role.get(q) == "check" and project.points[q].has_xyz() for q in obs.point_ids], bool)
        obs_check = is_check[obs.point_index] if obs.n else np.zeros(0, bool)
        obs = obs.select(~obs_check)
    index = {pid: i for i, pid in enumerate(obs.photo_ids)}
    strips = [[index[p.id] for p in s] for s in project.strips()]
    warnings = list(obs.warnings)
    strips = split_at_breaks(project, obs, strips, k, warnings)
    windows, strip_of_window = [], []
    for si, s in enumerate(strips):
        ws = strip_windows(s, k)
        if not ws and len(s) >= 2:
            raise SolveError(f"strip {si} has {len(s)} photos: {WINDOW_NAMES[k]}s need {k}", [obs.photo_ids[i] for i in s])
        windows += ws
        strip_of_window += [si] * len(ws)
    if not windows:
        raise SolveError(f"no {WINDOW_NAMES[k]} can be formed (the strips have fewer than {k} photos)")
    step(0.1, f"orienting {len(windows)} {WINDOW_NAMES[k]}s")
    wcfg = dataclasses.replace(config.window, model_covariances=config.fit == "models")  # the models' weights
    try:
        kept_roles = {*CONTROL_ROLES, "check"}  # never removed whole: the datum and the test
        kept = np.array([role.get(q) in kept_roles for q in obs.point_ids], bool)
        wrun = orient_windows(obs, windows, wcfg, keep_points=kept)
    except WindowError as exc:
        raise SolveError(str(exc), exc.photos) from None
    failed = [w for w in wrun.windows if not w.ok]
    if failed:
        photos = list(dict.fromkeys(p for w in failed for p in w.photo_ids))
        common = set(failed[0].photo_ids).intersection(*(w.photo_ids for w in failed[1:]))
        hint = ""
        if len(failed) > 1 and common:
            hint = f"; photo(s) {', '.join(sorted(common))} in every failing {WINDOW_NAMES[k]}: check their measurements"
        raise SolveError("; ".join(w.message for w in failed[:5]) + hint, photos)
    if config.fit == "models":
        from .model_adjustment import solve_models
        groups = [[i for i, s in enumerate(strip_of_window) if s == si] for si in range(len(strips))]
        return solve_models(project, obs, wrun, groups, method, config, t0, warnings, step, all_obs, obs_check)
    step(0.5, "cantilever extension")
    models = []
    for si in range(len(strips)):
        ids = [i for i, s in enumerate(strip_of_window) if s == si]
        if ids:
            models.append(chain_windows(wrun, ids))
    step(0.7, "fitting to control")
    ground_pts, fits, centres_g, rotations_g, control_tests, fit_stats, n_control_removed = \
        _fit_and_test_control(project, models, config, warnings, stage_test(config.window.test, wrun,
                                                                              config.global_alpha))
    step(0.85, "resection")
    eo_ground, res_info = _resect_all(project, obs, ground_pts, centres_g, rotations_g, warnings)
    if obs_check is not None:
        _intersect_check_points(all_obs, obs_check, eo_ground, ground_pts, warnings)
    report = _report(project, obs, wrun, models, fits, ground_pts, eo_ground, res_info, method, config,
                     time.perf_counter() - t0, warnings)
    _add_tests(project, report, wrun, models, fits, fit_stats, control_tests, n_control_removed, config)
    step(1.0, "done")
    return report


def snooping_reason(project, report: SolveReport, wcfg, wrun: WindowRun, sigma0: float, global_alpha: float = 0.05):
    """The windows' snooping test's critical value and the reason for it, with what the global test says
    of the a-priori sigma (shared by the cantilever fit and the model adjustment)."""
    if wcfg.test == "auto":
        crit = float(np.median(wrun.critical_values)) if wrun.critical_values is not None and len(wrun.critical_values) else None
        reason = _auto_reason(project, wrun, global_alpha)
    elif wcfg.test == "tau":
        crit = float(np.median(wrun.critical_values)) if wrun.critical_values is not None and len(wrun.critical_values) else None
        reason = ("Pope's tau-test: every residual standardised with the estimated sigma0 of its window (and of "
                  "the strip fit for control), so the a-priori image sigma does not decide what is removed")
        if report.global_test is not None and not report.global_test.passed:
            reason += f"; the global test rejects the a-priori sigma (sigma0 {sigma0:.2f}), which the tau-test does not use"
    else:
        from .reliability import critical_value

        crit = critical_value(wcfg.alpha)
        reason = f"Baarda's w-test with the a-priori image sigma ({project.settings.image_sigma_um:g} um)"
        gt = report.global_test
        if gt is not None and gt.passed:
            reason += ", which the global test accepts"
        elif gt is not None:
            effect = ("removes observations that a test with the estimated sigma0 would keep" if sigma0 > 1
                      else "misses blunders that a test with the estimated sigma0 would find")
            reason += (f", as set; the global test rejects that sigma (sigma0 {sigma0:.2f}), so the w-test {effect}: "
                       f"use the tau-test (--test tau) or an image sigma of {gt.suggested_sigma_image_um:.2f} um")
    if not wcfg.snooping:
        reason = "data snooping is off (as set): nothing was removed"
    return crit, reason


def _auto_reason(project, wrun: WindowRun, global_alpha: float) -> str:
    """Why "auto" snooping used the tests it used in the windows, as the bundle says it: the global tests
    before, the removals by test, and the windows' global test after."""
    sigma_um = project.settings.image_sigma_um
    gt0 = windows_global_test(wrun, global_alpha, sigma_um, before=True)
    gt1 = windows_global_test(wrun, global_alpha, sigma_um)
    n_win = len(wrun.windows)
    n_tau0 = int(np.count_nonzero(wrun.tau_windows_before)) if wrun.tau_windows_before is not None else 0
    n_tau1 = int(np.count_nonzero(wrun.tau_windows)) if wrun.tau_windows is not None else 0
    if gt0 is None:
        return "no redundancy for a global test: Baarda's w-test with the a-priori sigma"
    name = WINDOW_NAMES[wrun.k]
    text = (f"the global test of every {name}, re-run every round, rejects the a-priori sigma as too optimistic "
            f"(with the other {name}s' together) in {n_tau0} of {n_win} before snooping (sigma0 of the {name}s "
            f"{gt0.sigma0:.3f})")
    after = None
    if gt1 is not None:
        suggest = (f", the data suggest an image sigma of {gt1.suggested_sigma_image_um:.2f} um"
                   if gt1.suggested_sigma_image_um and not gt1.passed else "")
        after = f"sigma0 {gt1.sigma0:.3f}{suggest}; tau in {n_tau1} of {n_win}"
    return auto_snooping_reason(
        text, wrun.removed_by_test,
        f"the tau-test, Baarda's w over the {name}s' robust sigma0 (1.4826 x median |w|, {wrun.robust_sigma0:.3f} at "
        "the end), while it rejected it", gt1, f"the {name}s' global test", after,
        f"the tau-test with the estimated sigma0 (robust sigma0 {wrun.robust_sigma0:.3f})")


def _add_tests(project, report: SolveReport, wrun: WindowRun, models, fits, fit_stats, control_tests,
               n_control_removed, config: StripConfig) -> None:
    """sigma0 and the global test of the whole strip solution (the windows' v'Pv and redundancy plus the
    fits' to control), the control tests, and what the data snooping did and why.

    The windows overlap (an image point takes part in up to k windows), so the sum is over the
    windows' own adjustments: each window's v'Pv is chi-square with its redundancy, the expectations
    add; the bounds treat the sum as one chi-square, which is approximate where windows share images."""
    from .reliability import global_test

    vv_w, red_w = windows_vpv(wrun)
    vv_f = sum(st.vpv for st in fit_stats if st.redundancy > 0)
    red_f = sum(st.redundancy for st in fit_stats if st.redundancy > 0)
    red = red_w + red_f
    sigma0 = float(np.sqrt((vv_w + vv_f) / red)) if red > 0 else float("nan")
    report.sigma0 = sigma0
    report.redundancy = int(red)
    report.global_test = global_test(sigma0, red, config.global_alpha, project.settings.image_sigma_um)
    report.control_tests = control_tests
    # the control RMSE over the accepted coordinates: a rejected one shows in its test (v = given - adjusted)
    rejected = {(c.point_id, c.axis) for c in control_tests if c.flagged}
    for item in report.control_residuals:
        for axis in "XYZ":
            if (item.point_id, axis) in rejected:
                setattr(item, "d" + axis, float("nan"))
    if rejected:
        report.message += f"; control RMSE without the {len(rejected)} rejected coordinate(s)"
    report.details["sigma0_parts"] = {
        "windows": {"vpv": vv_w, "redundancy": int(red_w),
                    "sigma0": float(np.sqrt(vv_w / red_w)) if red_w > 0 else None},
        "control_fit": {"vpv": vv_f, "redundancy": int(red_f),
                        "sigma0": float(np.sqrt(vv_f / red_f)) if red_f > 0 else None}}
    wcfg = config.window
    n_img = len(report.residuals.flagged_axes)
    crit, reason = snooping_reason(project, report, wcfg, wrun, sigma0, config.global_alpha)
    report.snooping = {"test": stage_test(wcfg.test, wrun, config.global_alpha), "alpha": wcfg.alpha,
                       "critical": crit, "removed": n_img + n_control_removed, "removed_images": n_img,
                       "removed_control": n_control_removed, "reason": reason, "enabled": bool(wcfg.snooping),
                       "removed_by_test": dict(wrun.removed_by_test)}
    report.warnings.extend(wrun.snooping_notes)
    report.warnings.extend(wrun.iteration_notes)
    for m, f in zip(models, fits):
        if f.polynomial is not None and f.polynomial.last_change is not None:
            report.warnings.append(f"the fit of strip {m.photo_ids[0]}..{m.photo_ids[-1]} to control reached its "
                                   f"iteration cap; the last change was {f.polynomial.last_change:.1e}")
    if report.global_test is not None and not report.global_test.passed:
        report.warnings.append(report.global_test.line() + f"; snooping: {reason}")


def _model_point_sigma_m(tie_sigma: np.ndarray) -> np.ndarray:
    """A-priori sigma (X, Y, Z in m) of a model point against the fitted strip: the image sigma at the
    photo scale in plan, three times that in height (half the tie sigma, which is the sigma of the
    difference of two strips' positions)."""
    return np.asarray(tie_sigma, float) / 2.0


MIN_TRIPLE_POINTS = 2  # points on three consecutive photos that carry the scale from one model to the next
MIN_PAIR_POINTS = {2: 6}  # points two consecutive photos must share: a pair needs 6 (5 unknowns, redundancy 1)


@dataclass
class StripBreak:
    """Where a strip cannot be carried on: consecutive photos that share too few points."""

    photos: list[str]  # the two or three consecutive photos
    shared: int  # the points they share
    before: int  # the part before the break ends with this position (index into the strip)
    after: int  # the part after it starts here

    def text(self) -> str:
        n = "no point" if self.shared == 0 else f"only {self.shared} point{'s' if self.shared > 1 else ''}"
        names = " and ".join(self.photos) if len(self.photos) == 2 else ", ".join(self.photos)
        return (f"photos {names} share {n}: the strip breaks between {self.photos[0]} and "
                f"{self.photos[-1]}")


def strip_breaks(obs: ImageObservations, strip: list[int], k: int) -> list[StripBreak]:
    """The breaks of one strip (photo indices in flight order) for windows of k photos: two consecutive
    photos sharing fewer than ``MIN_PAIR_POINTS`` points (pairs only: the others carry on through the
    next photo), or three consecutive photos sharing fewer than ``MIN_TRIPLE_POINTS`` (the scale cannot
    be carried from one model to the next: a triplet of them is singular, pairs cannot be chained)."""
    # the points seen on every photo of the strip (a photo x point incidence), and those shared by two and by
    # three consecutive photos
    pos = np.full(len(obs.photo_ids), -1)
    pos[strip] = np.arange(len(strip))
    use = obs.active & (pos[obs.photo_index] >= 0)
    # every (point, position) once (a point measured twice on a photo is seen once), by point then position:
    # a point on positions i and i + 1 has them next to each other, on i, i + 1 and i + 2 two apart
    n = len(strip)
    key = np.unique(obs.point_index[use].astype(np.int64) * n + pos[obs.photo_index[use]])
    q, i = np.divmod(key, n)
    nxt = (q[1:] == q[:-1]) & (i[1:] == i[:-1] + 1)
    two = np.bincount(i[:-1][nxt], minlength=max(n - 1, 0))[:max(n - 1, 0)].tolist()
    run3 = (q[2:] == q[:-2]) & (i[2:] == i[:-2] + 2)  # (positions are distinct per point: i + 1 between)
    three = np.bincount(i[:-2][run3], minlength=max(n - 2, 0))[:max(n - 2, 0)].tolist()
    breaks: list[StripBreak] = []
    min_pair = MIN_PAIR_POINTS.get(k, 1)
    for i in range(len(strip) - 1):
        a, b = strip[i], strip[i + 1]
        if two[i] < min_pair:
            breaks.append(StripBreak([obs.photo_ids[a], obs.photo_ids[b]], two[i], i, i + 1))
            continue
        if i < len(strip) - 2 and three[i] < MIN_TRIPLE_POINTS and two[i + 1] >= min_pair:
            c = strip[i + 2]
            breaks.append(StripBreak([obs.photo_ids[a], obs.photo_ids[b], obs.photo_ids[c]], three[i], i + 1, i + 1))
    return breaks


def split_at_breaks(project: Project, obs: ImageObservations, strips: list[list[int]], k: int,
                    warnings: list[str]) -> list[list[int]]:
    """Strips cut at their breaks into parts solved as separate strips -- where every part has photos
    enough for a window and control enough for its own fit (2 planimetric and 3 height control points
    seen on two of its photos); otherwise a SolveError with the break in words."""
    out: list[list[int]] = []
    for s in strips:
        breaks = strip_breaks(obs, s, k) if len(s) >= k else []
        if not breaks:
            out.append(s)
            continue
        ids = [obs.photo_ids[p] for p in s]
        if not (np.isin(obs.photo_index, s) & obs.active).any():  # not a break: nothing measured yet
            raise SolveError(f"no image points are measured on the photos of the strip {ids[0]}..{ids[-1]}: "
                             "measure points on them (or import marks) and solve again", ids)
        ctrl = {g.id: g for g in project.control_points()}
        text = "; ".join(b.text() for b in breaks)
        parts, start = [], 0
        for b in breaks:
            parts.append(s[start:b.before + 1])
            start = b.after
        parts.append(s[start:])
        problems = []
        for part in parts:
            ids = [obs.photo_ids[p] for p in part]
            name = f"{ids[0]}..{ids[-1]}" if len(ids) > 1 else ids[0]
            if len(part) < k:
                problems.append(f"the part {name} has {len(part)} photo(s), fewer than a {WINDOW_NAMES[k]}")
                continue
            rows = np.isin(obs.photo_index, part) & obs.active
            rays = np.bincount(obs.point_index[rows], minlength=len(obs.point_ids))
            seen = [obs.point_ids[j] for j in np.flatnonzero(rays >= 2) if obs.point_ids[j] in ctrl]
            n_plan = sum(1 for q in seen if ctrl[q].X is not None and ctrl[q].Y is not None
                         and ctrl[q].role in ("control", "horizontal"))
            n_height = sum(1 for q in seen if ctrl[q].Z is not None and ctrl[q].role in ("control", "vertical"))
            if n_plan < 2 or n_height < 3:
                problems.append(f"the part {name} sees {n_plan} planimetric and {n_height} height control point(s) "
                                "(2 and 3 needed to fit it on its own)")
        photos = [p for b in breaks for p in b.photos]
        if problems:
            raise SolveError(f"{text}; cannot solve the parts as separate strips: {'; '.join(problems)} "
                             "(measure more points across the break, or check the flight order)", photos)
        warnings.append(f"{text}: solved as {len(parts)} separate strips, each fitted to its own control")
        out += parts
    return out


def _tie_sigma_m(project, models, fits) -> np.ndarray:
    """A-priori sigma (X, Y, Z in m) of a strip's tie point: the image sigma at the photo scale,
    twice for the intersection in plan and thrice more in height (base/height ~ 0.6)."""
    focal = float(np.median([c.focal_mm for c in project.cameras.values()])) if project.cameras else 150.0
    depths = []
    for m, f in zip(models, fits):
        if f is None:
            continue
        C = apply_fit(f, np.array([m.centres[p] for p in m.photo_ids]))
        P = apply_fit(f, np.array(list(m.points.values())))
        depths.append(float(np.median(C[:, 2]) - np.median(P[:, 2])))
    scale_number = (np.median(depths) if depths else 1500.0) / (focal * 1e-3)
    s_xy = 2.0 * project.settings.image_sigma_um * 1e-6 * abs(scale_number)
    return np.array([s_xy, s_xy, 3.0 * s_xy])


def _fit_block(project, models, config, warnings=None, excluded=None, finish=True):
    """Fit every strip to control and to the other strips: each strip's similarity (and polynomial)
    is fitted to its control and to the current ground positions of the points it shares with the
    other strips, weighted by the image sigma at the photo scale; the fits alternate until the
    shared points move by less than a millimetre (block Gauss-Seidel on the joint problem).

    A control coordinate's sigma is its own combined with the model point's (the image sigma at the
    photo scale, as for the ties): the model is not free of error, and the test of the control
    (``core.strip_control``) needs the sigma of the difference. The first round fits to the control
    sigmas alone to find the photo scale. ``excluded``: (point, axis 0-2) pairs left out (rejected
    by data snooping). ``finish=False`` returns the fits alone (no ground coordinates, for the snooping
    rounds)."""
    ctrl_ids = {g.id for g in project.control_points()}
    excluded = excluded or {}
    fits: list[Optional[ControlFit]] = [None] * len(models)
    order = sorted(range(len(models)), key=lambda i: -len(ctrl_ids & set(models[i].points)))
    previous: dict[str, np.ndarray] = {}
    tie_sigma = np.full(3, 0.5)
    for round_ in range(30 if len(models) > 1 else 2):
        if round_ == 1:
            tie_sigma = _tie_sigma_m(project, models, fits)
            model_sigma = _model_point_sigma_m(tie_sigma)
        for si in order:
            m = models[si]
            ids = [q for q in m.points if q in ctrl_ids]
            gxyz, W = control_weights(project, ids)
            if round_ >= 1:  # the model point's sigma added to the control's (held coordinates stay held)
                with np.errstate(divide="ignore"):
                    W = np.where((W > 0) & (W < 0.99 * HELD_WEIGHT), 1.0 / (1.0 / np.where(W > 0, W, 1.0) + model_sigma ** 2), W)
            for i, q in enumerate(ids):
                for a in range(3):
                    if (q, a) in excluded:
                        W[i, a] = 0.0
            src = [m.points[q] for q in ids]
            dst = list(gxyz)
            Ws = list(W)
            # tie points already placed by other strips act as (weaker) control
            others = {}
            for sj, f in enumerate(fits):
                if sj == si or f is None:
                    continue
                for q, x in models[sj].points.items():
                    if q in m.points and q not in ctrl_ids:
                        others.setdefault(q, []).append(apply_fit(f, x[None])[0])
            for q, xs in others.items():
                src.append(m.points[q])
                dst.append(np.mean(xs, axis=0))
                Ws.append(1.0 / tie_sigma ** 2)
            if len(src) < 3:
                if round_ == 0 or len(models) == 1:
                    continue
                raise SolveError(f"strip of photos {m.photo_ids[0]}..{m.photo_ids[-1]} has neither control nor "
                                 f"enough points common with other strips ({len(src)})", m.photo_ids)
            degree = config.polynomial_degree if len(ids) else 0
            fits[si] = fit_to_control(np.array(src), np.array(dst), np.array(Ws),
                                      np.array([m.centres[p] for p in m.photo_ids]), degree)
            Wa = np.array(Ws)
            with np.errstate(divide="ignore"):
                sig = np.where(Wa > 0, 1.0 / np.sqrt(np.where(Wa > 0, Wa, 1.0)), np.nan)
            fits[si].data = {"ids": ids + list(others), "model": np.array(src), "ground": np.array(dst), "W": Wa,
                             "sigma": sig, "n_control": len(ids)}
        if len(models) > 1 and round_ >= 1 and all(f is not None for f in fits):
            shared = _shared_positions(models, fits, ctrl_ids)
            if not shared:
                break  # strips that share no point: nothing to iterate
            moved = max((float(np.abs(x - previous[q]).max()) for q, x in shared.items() if q in previous),
                        default=np.inf)
            previous = shared
            if moved < 1e-3:
                break
    for si, m in enumerate(models):
        if fits[si] is None:
            n_ctrl = len(ctrl_ids & set(m.points))
            raise SolveError(f"too little control to fit the strip {m.photo_ids[0]}..{m.photo_ids[-1]}: it sees "
                             f"{n_ctrl} control point(s) (a 3D similarity needs 3 with X, Y and Z, or 2 with X and Y and 3 with Z) "
                             f"and no points of a strip already fitted", m.photo_ids)
    if not finish:
        return fits
    acc: dict[str, list[np.ndarray]] = {}
    centres_g, rot_g = {}, {}
    for m, f in zip(models, fits):
        ids = list(m.points)
        g = apply_fit(f, np.array([m.points[q] for q in ids]))
        for q, x in zip(ids, g):
            acc.setdefault(q, []).append(x)
        C = apply_fit(f, np.array([m.centres[p] for p in m.photo_ids]))
        for p, c in zip(m.photo_ids, C):
            centres_g[p] = c
            rot_g[p] = m.rotations[p] @ f.similarity.rotation.T
    ground = {q: np.mean(v, axis=0) for q, v in acc.items()}
    multi = {q: np.array(v) for q, v in acc.items() if len(v) > 1}
    if multi and warnings is not None:
        dev = np.concatenate([v - v.mean(axis=0) for v in multi.values()])
        rms = np.sqrt((dev ** 2).mean(axis=0)) * np.sqrt(2)  # strip-to-strip differences
        worst = max(multi, key=lambda q: float(np.ptp(multi[q], axis=0).max()))
        ties = {"points": len(multi), "rms_m": rms.tolist(), "worst": worst,
                "worst_m": float(np.ptp(multi[worst], axis=0).max()), "sigma_m": tie_sigma.tolist()}
        for f in fits:
            f.ties = ties
        if ties["worst_m"] > 5 * float(tie_sigma.max()):
            warnings.append(f"strips disagree by {ties['worst_m']:.2f} m at point {worst} (tie sigma "
                            f"{tie_sigma.max():.2f} m): check its measurements on the strips that share it")
    return ground, fits, centres_g, rot_g


def _tied_groups(models) -> list[int]:
    """Per strip, the number of its group of strips tied together by shared points (a blunder in one
    strip's fit moves the ties of its neighbours, so they are tested one at a time)."""
    group = list(range(len(models)))

    def root(i):
        while group[i] != i:
            i = group[i]
        return i
    pts = [set(m.points) for m in models]
    for i in range(len(models)):
        for j in range(i + 1, len(models)):
            if pts[i] & pts[j]:
                group[root(j)] = root(i)
    return [root(i) for i in range(len(models))]


MIN_CONTROL_REDUNDANCY_TO_REMOVE = 3  # snooping removes a control coordinate only from a fit with this redundancy


def _fit_and_test_control(project, models, config: StripConfig, warnings, test: str):
    """The strip fit with its control tested like every other observation: after each fit every
    control coordinate gets its residual, redundancy number, w (or tau) and MDB
    (``core.strip_control``); data snooping removes the worst coordinate above the critical value in
    every group of strips tied together (one a round: in one fit all control coordinates are
    correlated, and a blunder moves the ties of the neighbouring strips; separate strips are tested in
    the same round), refits, and stops when none is left,
    when a removal would leave a fit without redundancy, or at the cap (a share of the control
    coordinates), which is a warning with the count.

    The image coordinates are tested before, in the windows: those hold no control, so a control
    error cannot move their residuals, while an image blunder would move the model points the control
    is compared with -- hence images first, then control, on one level; ``test`` ("w" or "tau") is the
    windows' (under "auto" decided by their global test, ``core.window.stage_test``).

    Returns (ground, fits, centres, rotations, control tests, fit statistics, removals)."""
    from .report import ControlTest
    from .strip_control import AXES, fit_statistics, mdb, standardised_control_residuals

    wcfg = config.window
    excluded: dict[tuple[str, int], tuple[float, float]] = {}  # (point, axis) -> (w, r) when rejected
    n_ctrl = 0
    cap = None
    fits = _fit_block(project, models, config, None, excluded, finish=False)
    groups = _tied_groups(models)
    while True:
        stats = [fit_statistics(f, f.data["model"], f.data["ground"], f.data["W"]) for f in fits]
        values = [standardised_control_residuals(st, f.data["sigma"], test, wcfg.alpha)
                  for st, f in zip(stats, fits)]
        if cap is None:
            n_ctrl = sum(int((f.data["W"][:f.data["n_control"]] > 0).sum()) for f in fits)
            cap = max(1, int(config.max_control_rejected_fraction * n_ctrl))
        if not wcfg.snooping:
            break
        best_of_group: dict[int, tuple] = {}  # group -> (|w| / critical, key, w, r): one a round in tied strips
        suspects: list[str] = []
        for si, (f, st, (w, crit)) in enumerate(zip(fits, stats, values)):
            nc = f.data["n_control"]
            aw = np.abs(np.nan_to_num(w[:nc] / crit))
            if not aw.size or aw.max() <= 1.0:
                continue
            i, a = np.unravel_index(int(np.argmax(aw)), aw.shape)
            key = (f.data["ids"][i], int(a))
            if st.redundancy < MIN_CONTROL_REDUNDANCY_TO_REMOVE:
                m = models[fits.index(f)]
                suspects.append(f"suspect control {key[0]}/{AXES[key[1]]} (|{test}| {abs(w[i, a]):.1f} above "
                                f"{crit:.2f}) in the fit of strip {m.photo_ids[0]}..{m.photo_ids[-1]}: not removed, the "
                                f"fit's redundancy {st.redundancy} is too small to tell which control coordinate is "
                                "at fault; check the control")
                continue
            g = groups[si]
            if g not in best_of_group or best_of_group[g][0] < aw[i, a]:
                best_of_group[g] = (float(aw[i, a]), key, float(w[i, a]), float(st.r[i, a]))
        chosen = {key: (w0, r0) for _, key, w0, r0 in best_of_group.values()}
        if not chosen:
            warnings.extend(suspects)
            break
        if len(excluded) + len(chosen) > cap:
            warnings.append(f"data snooping of the control stopped at its cap of {cap} removal(s) "
                            f"({config.max_control_rejected_fraction:.0%} of {n_ctrl} control coordinates); "
                            f"{len(chosen)} more exceed the critical value: check the control")
            break
        trial = dict(excluded)
        trial.update(chosen)
        try:
            fits = _fit_block(project, models, config, None, trial, finish=False)
        except SolveError:
            names = ", ".join(f"{q}/{AXES[a]}" for q, a in chosen)
            warnings.append(f"suspect control {names}: its test exceeds the critical value, but without it the "
                            "strip could not be fitted; check it")
            break
        excluded = trial
    local_warnings: list[str] = []
    ground, fits, centres_g, rot_g = _fit_block(project, models, config, local_warnings, excluded)
    stats = [fit_statistics(f, f.data["model"], f.data["ground"], f.data["W"]) for f in fits]
    values = [standardised_control_residuals(st, f.data["sigma"], test, wcfg.alpha) for st, f in zip(stats, fits)]
    warnings.extend(local_warnings)
    # one test record per control coordinate: from the strip where it is best checked
    tests: dict[tuple[str, int], ControlTest] = {}
    for f, st, (w, crit) in zip(fits, stats, values):
        for i in range(f.data["n_control"]):
            q = f.data["ids"][i]
            for a in range(3):
                key = (q, a)
                if key in excluded:
                    w0, r0 = excluded[key]
                    g = project.points[q]
                    given = (g.X, g.Y, g.Z)[a]
                    if given is None:
                        continue
                    sig = f.data["sigma"][i, a]
                    if not np.isfinite(sig):  # excluded: its weight is 0 in this fit; the sigma it had
                        _, W0 = control_weights(project, [q])
                        model_sigma = _model_point_sigma_m(_tie_sigma_m(project, models, fits))
                        sig = float(np.sqrt(1.0 / W0[0, a] + model_sigma[a] ** 2))
                    adjusted = apply_fit(f, f.data["model"][i][None])[0][a]
                    rec = ControlTest(q, AXES[a], float(given - adjusted), float(sig), r0, w0,
                                      float(mdb(np.array(sig), np.array(r0), wcfg.alpha)), True)
                elif f.data["W"][i, a] > 0:
                    sig = float(f.data["sigma"][i, a])
                    r = float(st.r[i, a])
                    rec = ControlTest(q, AXES[a], float(st.v[i, a]), sig, r, float(w[i, a]),
                                      float(mdb(np.array(sig), np.array(r), wcfg.alpha)), False)
                else:
                    continue
                old = tests.get(key)
                if old is None or (not old.flagged and (rec.flagged or rec.r > old.r)):
                    tests[key] = rec
    return ground, fits, centres_g, rot_g, list(tests.values()), stats, len(excluded)


def _shared_positions(models, fits, ctrl_ids) -> dict[str, np.ndarray]:
    """Mean ground position of every point seen by more than one strip (control excluded)."""
    acc: dict[str, list[np.ndarray]] = {}
    for m, f in zip(models, fits):
        ids = [q for q in m.points if q not in ctrl_ids]
        if ids:
            for q, x in zip(ids, apply_fit(f, np.array([m.points[q] for q in ids]))):
                acc.setdefault(q, []).append(x)
    return {q: np.mean(v, axis=0) for q, v in acc.items() if len(v) > 1}


MIN_RESECTION_POINTS = 4  # a photo outside every window is resected when it sees this many adjusted points


def _resect_all(project, obs: ImageObservations, ground, centres_g, rotations_g, warnings):
    """Step 9: every photo resected from the adjusted ground coordinates. Photos in no window (a
    strip shorter than the window) start from a 2D similarity of their points and are resected too."""
    from .bundle_start import similarity_start

    ids = obs.photo_ids
    start = np.zeros((len(ids), 6))
    known = np.fromiter(map(ground.__contains__, obs.point_ids), bool, len(obs.point_ids))
    xyz = np.zeros((len(obs.point_ids), 3))
    if known.any():
        xyz[known] = np.array(list(map(ground.__getitem__, compress(obs.point_ids, known.tolist()))))
    have = known[obs.point_index] & obs.active
    pts = xyz[obs.point_index]
    oriented = np.fromiter(map(centres_g.__contains__, ids), bool, len(ids))
    if oriented.any():
        placed = list(compress(ids, oriented.tolist()))
        start[oriented, :3] = np.array(list(map(centres_g.__getitem__, placed)))
        start[oriented, 3:] = angles_from_matrix(np.stack(list(map(rotations_g.__getitem__, placed))))
    for i, p in enumerate(ids):
        if oriented[i]:
            continue
        rows = np.flatnonzero(have & (obs.photo_index == i))
        strip = next(s for s in project.strips() if any(ph.id == p for ph in s))
        if len(rows) >= MIN_RESECTION_POINTS:
            start[i] = similarity_start(obs.xy_mm[rows], pts[rows], float(obs.focal_mm[i]))
            oriented[i] = True
            warnings.append(f"photo {p} (its strip has {len(strip)} photo(s), too few for a window) was resected "
                            f"from {len(rows)} adjusted points")
        else:
            warnings.append(f"photo {p} is not oriented: its strip has {len(strip)} photo(s), too few for a window, "
                            f"and it sees {len(rows)} adjusted point(s) (at least {MIN_RESECTION_POINTS} to resect it)")
    sel = np.nonzero(have & oriented[obs.photo_index])[0]
    res = resect(obs.photo_index[sel], obs.xy_mm[sel], pts[sel], obs.focal_mm, start, obs.sigma_mm[sel])
    stuck = list(compress(ids, (oriented & ~res.converged).tolist()))
    if stuck:
        warnings.append(f"the resection of photo(s) {', '.join(stuck[:10])} reached its iteration cap of "
                        f"{res.iterations} without converging: check their measurements")
    eo = {}
    values = np.concatenate([res.eo[:, :3], np.degrees(res.eo[:, 3:])], axis=1).tolist()
    for p, e, ok in zip(ids, values, oriented.tolist()):
        if ok:
            eo[p] = ExteriorOrientation(*e)
    return eo, {"sigma0": res.sigma0, "redundancy": res.redundancy, "sigmas": res.sigmas, "v_mm": res.v_mm,
                "rows": sel}


def _intersect_check_points(all_obs: ImageObservations, obs_check: np.ndarray, eo_ground, ground, warnings) -> None:
    """Independent check points: intersected from the resected photos (their images took no part in the
    windows, the chaining or the fit), into ``ground``."""
    from .bundle_start import intersect

    ids = all_obs.photo_ids
    eo = np.zeros((len(ids), 6))
    oriented = np.zeros(len(ids), bool)
    for i, p in enumerate(ids):
        if p in eo_ground:
            e = eo_ground[p]
            eo[i] = [e.X0, e.Y0, e.Z0, *np.radians([e.omega_deg, e.phi_deg, e.kappa_deg])]
            oriented[i] = True
    sel = obs_check & all_obs.active & oriented[all_obs.photo_index]
    X, rays = intersect(all_obs.xy_mm[sel], all_obs.photo_index[sel], all_obs.point_index[sel],
                        len(all_obs.point_ids), eo, all_obs.focal_mm)
    missing = []
    for j in np.unique(all_obs.point_index[obs_check]):
        q = all_obs.point_ids[j]
        ground.pop(q, None)
        if np.isfinite(X[j]).all():
            ground[q] = X[j]
        else:
            missing.append(q)
    if missing:
        warnings.append(f"check point(s) {', '.join(missing[:10])} could not be intersected (fewer than two rays "
                        "on oriented photos)")


def not_located_lines(entries: list[dict], k: int) -> list[str]:
    """The warnings for errors that data snooping detected but could not locate on one image
    (``WindowRun.not_located``): the point, the window, the images to check, and what was done."""
    out = []
    for e in entries:
        where = f"{WINDOW_NAMES[k]} {window_label(e['photos'])}"
        ws = ", ".join(f"{w:.1f}" for w in e["w"])
        head = (f"point {e['point']}: an error in {e['axis']} detected in {where} (|w| {ws} on "
                f"{', '.join(e['images'])}, correlation {e['rho']:.2f}) but not located: its {len(e['images'])} "
                f"images are tested by one condition, so the photo at fault cannot be told")
        if e["action"] == "removed":
            out.append(head + f"; the tie point's images were removed (all {len(e['images'])})")
        else:
            out.append(head + f"; the control/check point is kept, out of that {WINDOW_NAMES[k]} only: check {e['point']} on "
                       f"{', '.join(e['images'])} (`triplet-at autotie PROJECT --check-hand` compares the "
                       "images and names the photo)")
    return out


def _point_residuals(project, obs, ground) -> tuple[list[PointResidual], list[PointResidual]]:
    """The control and check points' residuals (adjusted or intersected minus given, m; NaN where a
    coordinate is not given or not controlled) with their numbers of active rays, in ``ground``'s order."""
    tested = {*CONTROL_ROLES, "check"}
    pts = project.points
    ids = [q for q in ground if q in pts and pts[q].role in tested]
    if not ids:
        return [], []
    rays = np.bincount(obs.point_index[obs.active], minlength=len(obs.point_ids))
    ray_of = dict(zip(obs.point_ids, rays.tolist()))
    gs = list(map(pts.__getitem__, ids))
    given = np.array(list(map(attrgetter("X", "Y", "Z"), gs)), float)  # None -> NaN
    d = np.array(list(map(ground.__getitem__, ids)), float) - given
    roles = list(map(attrgetter("role"), gs))
    role = np.array(roles)
    d[role == "horizontal", 2] = np.nan
    d[role == "vertical", :2] = np.nan
    ctrl_res, check_res = [], []
    for q, r, (dx, dy, dz) in zip(ids, roles, d.tolist()):
        (check_res if r == "check" else ctrl_res).append(PointResidual(q, r, dx, dy, dz, ray_of.get(q, 0)))
    return ctrl_res, check_res


def _report(project, obs, wrun: WindowRun, models, fits, ground, eo_ground, res_info, method, config, seconds,
            warnings) -> SolveReport:
    k = wrun.k
    n_obs = obs.n
    # one row per observation: from the window in which it is best checked (largest rx + ry)
    best = np.full(n_obs, -1)
    # every observation's row of the largest rx + ry (the last row among equal ones; nan counts as largest)
    rs = wrun.r.sum(axis=1)
    rs = np.where(np.isnan(rs), np.inf, rs)
    top = np.full(n_obs, -np.inf)
    np.maximum.at(top, wrun.obs_index, rs)
    cand = np.flatnonzero(rs == top[wrun.obs_index])
    np.maximum.at(best, wrun.obs_index[cand], cand)
    rejected_any = np.zeros(n_obs, bool)
    np.logical_or.at(rejected_any, wrun.obs_index, wrun.rejected)
    # a rejected observation is shown from the window that rejected it: its residual there is the
    # discrepancy from the solution without it (w and r stay undefined: it no longer takes part)
    rej_rows = np.flatnonzero(wrun.found)
    best[wrun.obs_index[rej_rows]] = rej_rows
    v = np.full((n_obs, 2), np.nan)
    w = np.full((n_obs, 2), np.nan)
    r = np.zeros((n_obs, 2))
    mdb = np.full((n_obs, 2), np.nan)
    ok = best >= 0
    v[ok] = wrun.v_mm[best[ok]] * 1e3
    w[ok] = wrun.w[best[ok]]
    r[ok] = wrun.r[best[ok]]
    mdb[ok] = wrun.mdb_mm[best[ok]] * 1e3
    photo_of = np.array(obs.photo_ids, dtype=object)[obs.photo_index].tolist()
    point_of = np.array(obs.point_ids, dtype=object)[obs.point_index].tolist()
    flags = np.where(~obs.active, FLAG_INACTIVE, np.where(rejected_any, FLAG_BLUNDER, "")).tolist()
    # the axis of every rejected observation: from its first rejected row
    rej_rows = np.flatnonzero(wrun.rejected)
    first_rej = {}
    for row in rej_rows[::-1].tolist():
        first_rej[int(wrun.obs_index[row])] = row
    flagged = [(photo_of[i], point_of[i], "xy"[int(wrun.rejected_axis[first_rej[i]])])
               for i in np.flatnonzero(obs.active & rejected_any).tolist()]
    crit = critical_value(config.window.alpha)
    for ph, pt, wmax in wrun.suspects:
        warnings.append(f"suspect: {pt} on photo {ph} (|w| {wmax:.1f} above {crit:.2f}) was not rejected: "
                        f"without it a photo of a {WINDOW_NAMES[k]} would keep fewer than "
                        f"{config.window.min_points_after_rejection} points or a {WINDOW_NAMES[k]} no redundancy; "
                        "check it")
    warnings.extend(not_located_lines(wrun.not_located, k))
    residuals = ObservationResiduals(photo_of, point_of,
                                     v, w, r, flags, flagged, mdb)
    roles = dict.fromkeys(obs.point_ids, "tie")  # the observations' points first, then the project's others
    roles.update(zip(project.points, map(attrgetter("role"), project.points.values())))
    ctrl_res, check_res = _point_residuals(project, obs, ground)
    vv = sum(w_.sigma0 ** 2 * w_.redundancy for w_ in wrun.windows if w_.redundancy > 0)
    red = sum(w_.redundancy for w_ in wrun.windows)
    sigma0 = float(np.sqrt(vv / red)) if red > 0 else float("nan")
    kind = WINDOW_NAMES[k]
    windows_detail = [{"photos": w_.photo_ids, "sigma0": w_.sigma0, "iterations": w_.iterations,
                       "redundancy": w_.redundancy, "converged": w_.converged, "counts": w_.counts,
                       "rejected": list(map(list, w_.rejected))} for w_ in wrun.windows]
    joins = [{"photos": j.photos, "common_centres": j.common_centres, "common_points": j.common_points,
              "rms_model": j.rms_model, "max_model": j.max_model, "scale": j.scale} for m in models for j in m.joins]
    fit_detail = [{"photos": [m.photo_ids[0], m.photo_ids[-1]], "scale": f.similarity.scale, "degree": f.degree,
                   "degree_reason": f.degree_reason, "sigma0": f.sigma0} for m, f in zip(models, fits)]
    strip_ties = getattr(fits[0], "ties", None) if fits else None
    per_window = int((~datum_mask(k)).sum())  # every window's free orientation elements
    counts = {
        "window": kind, "k": k, "windows": len(wrun.windows),
        "unknowns_per_window": per_window,
        "paper_table_first_window": wrun.windows[0].counts,
        "orientation_unknowns": len(wrun.windows) * per_window,
        "observations": int(2 * obs.active.sum()),
        "images_per_photo": dict(zip(obs.photo_ids, np.bincount(obs.photo_index[obs.active],
                                                               minlength=len(obs.photo_ids)).tolist())),
        "unchecked_x": int(((r[:, 0] < 1e-3) & obs.active).sum()),
        "unchecked_y": int(((r[:, 1] < 1e-3) & obs.active).sum()),
        "not_located_removed": sum(1 for e in wrun.not_located if e["action"] == "removed"),
        "not_located_kept": sum(1 for e in wrun.not_located if e["action"] == "kept"),
    }
    s = res_info["sigmas"]
    photo_sigmas = dict(zip(obs.photo_ids, np.concatenate([s[:, :3], np.degrees(s[:, 3:])], axis=1)))
    points = dict(ground)
    n_act = int(obs.active.sum())
    msg = (f"{len(wrun.windows)} {kind}s ({counts['unknowns_per_window']} unknowns each), {len(models)} strip(s), "
           f"polynomial degree {', '.join(str(f.degree) for f in fits)}; not checked (r < 0.001): "
           f"x on {counts['unchecked_x']} and y on {counts['unchecked_y']} of {n_act} image points")
    typical = wrun.windows[len(wrun.windows) // 2]
    return SolveReport(
        method=method, usable=True, message=msg, sigma0=sigma0, iterations=max(w_.iterations for w_ in wrun.windows),
        converged=all(w_.converged for w_ in wrun.windows), redundancy=red, solve_seconds=seconds,
        photos=eo_ground, points=points, point_roles=roles, residuals=residuals, control_residuals=ctrl_res,
        check_residuals=check_res, photo_sigmas=photo_sigmas, counts=counts,
        details={"windows": windows_detail, "joins": joins, "control_fit": fit_detail, "strip_ties": strip_ties,
                 "count_table": f"{kind} {window_label(typical.photo_ids)}:\n{typical.count_table()}",
                 "window_seconds": wrun.seconds, "critical_value": crit,
                 "resection_sigma0": dict(zip(obs.photo_ids, np.asarray(res_info["sigma0"], float).tolist()))},
        warnings=warnings)
