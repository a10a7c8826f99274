"""Steps 6-9 of the C&GS method with Mikhail's change: orient windows of k photos
(pairs, triplets, quadruplets), chain them into strips (cantilever extension),
fit the strips to control (7-parameter similarity, then the classic polynomial
strip correction), resect every photo, and report.

Registered in ``core.solve`` as the methods ``pairs`` (k = 2), ``triplets``
(k = 3) and ``quads`` (k = 4).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .geometry import angles_from_matrix, rotation_matrix
from .model import CONTROL_ROLES, ExteriorOrientation, Project
from .observations import ImageObservations, collect
from .reliability import critical_value
from .report import FLAG_BLUNDER, FLAG_INACTIVE, ObservationResiduals, PointResidual, SolveError, SolveReport
from .resection import resect
from .solve import register
from .transform import Similarity, fit_similarity, similarity_closed_form_batched
from .window import WINDOW_NAMES, WindowConfig, WindowError, WindowRun, orient_windows, strip_windows

log = logging.getLogger(__name__)

METHOD_K = {"pairs": 2, "triplets": 3, "quads": 4}


@dataclass
class StripConfig:
    """Options of the strip methods (defaults from the project settings)."""

    k: int = 3
    window: WindowConfig = field(default_factory=WindowConfig)
    polynomial_degree: int = 3  # strip correction after the similarity: 0 (none), 2 or 3 (lowered to what
    #                             the control along the strip determines)
    fit: str = "models"  # models -> ground: "models" (all models adjusted together, core.model_adjustment)
    #                      or "cantilever" (the paper's C&GS chain, 7-parameter fit and polynomial per strip)

    @staticmethod
    def from_project(project: Project, k: int) -> "StripConfig":
        s = project.settings
        return StripConfig(k=k, window=WindowConfig(k=k, max_iterations=s.max_iterations, alpha=s.snooping_alpha),
                           polynomial_degree=s.strip_polynomial_degree)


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
    discrepancies: dict[str, list[float]]  # id -> [dX, dY, dZ] in strip units ("C:<photo>" for centres)


@dataclass
class StripModel:
    """One strip in its own model system (the first window's), from chained windows."""

    photo_ids: list[str]
    centres: dict[str, np.ndarray]
    rotations: dict[str, np.ndarray]  # photo id -> M (model -> image)
    points: dict[str, np.ndarray]
    joins: list[Join]


# ----------------------------------------------------------------------------- chaining
def chain_windows(run: WindowRun, window_ids: list[int]) -> StripModel:
    """Cantilever extension: chain consecutive windows (sharing k - 1 photos) into the first
    window's model system. Each window is joined to the previous one by a 3D similarity on their
    common projection centres and model points (all joins at once), the joins are composed along
    the strip, and every point and centre takes the mean of its transformed positions."""
    wins = [run.windows[i] for i in window_ids]
    W = len(wins)
    k = run.k
    photo_ids = list(dict.fromkeys(p for w in wins for p in w.photo_ids))
    pindex = {p: i for i, p in enumerate(photo_ids)}
    all_pts = sorted({q for w in wins for q in w.point_ids})
    gindex = {q: i for i, q in enumerate(all_pts)}
    G = len(all_pts)
    n_pts = np.array([len(w.point_ids) for w in wins])
    pw = np.repeat(np.arange(W), n_pts)  # window of every window-point
    gid = np.array([gindex[q] for w in wins for q in w.point_ids], dtype=np.intp)
    xyz = np.concatenate([w.points for w in wins]) if W else np.zeros((0, 3))
    eo = np.stack([w.eo for w in wins])  # (W, k, 6)
    cphoto = np.array([[pindex[p] for p in w.photo_ids] for w in wins])  # (W, k)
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
    labels = np.r_[[f"C:{photo_ids[cphoto[j + 1, s]]}" for j in range(J) for s in range(k - 1)],
                   [all_pts[g] for g in gid[rows_later]]] if J else np.array([])
    joins: list[Join] = []
    T_scale, T_R, T_t = np.ones(W), np.tile(np.eye(3), (W, 1, 1)), np.zeros((W, 3))
    if J:
        cnt = np.bincount(grp, minlength=J)
        if (cnt < 3).any():
            j = int(np.flatnonzero(cnt < 3)[0])
            raise SolveError(f"cannot chain {WINDOW_NAMES.get(k)} {'-'.join(wins[j + 1].photo_ids)} to the strip: "
                             f"only {int(cnt[j])} common centres/points", wins[j + 1].photo_ids)
        sc, R, t, _ = similarity_closed_form_batched(src, dst, grp, J)
        d = dst - (sc[grp, None] * (R[grp] @ src[..., None])[..., 0] + t[grp])
        for j in range(J):  # compose: strip <- window j <- window j+1
            T_scale[j + 1] = T_scale[j] * sc[j]
            T_R[j + 1] = T_R[j] @ R[j]
            T_t[j + 1] = T_scale[j] * T_R[j] @ t[j] + T_t[j]
        # discrepancies in strip units (the join's window j expressed in the strip)
        d_strip = T_scale[grp, None] * (T_R[grp] @ d[..., None])[..., 0]
        norm = np.linalg.norm(d_strip, axis=1)
        n_c = np.bincount(grp[~is_point], minlength=J)
        rms = np.sqrt(np.bincount(grp, weights=norm ** 2, minlength=J) / cnt)
        mx = np.zeros(J)
        np.maximum.at(mx, grp, norm)
        starts = np.r_[0, np.cumsum(cnt)[:-1]]
        by_join = np.argsort(grp, kind="stable")
        for j in range(J):
            rows = by_join[starts[j]:starts[j] + cnt[j]]
            joins.append(Join(index=window_ids[j + 1], photos=wins[j + 1].photo_ids, common_centres=int(n_c[j]),
                              common_points=int(cnt[j] - n_c[j]), rms_model=float(rms[j]), max_model=float(mx[j]),
                              scale=float(sc[j]),
                              discrepancies={str(labels[r]): d_strip[r].tolist() for r in rows}))
    # every window's points and centres into the strip, averaged
    P = T_scale[pw, None] * (T_R[pw] @ xyz[..., None])[..., 0] + T_t[pw]
    cnt_g = np.bincount(gid, minlength=G)
    Pm = np.stack([np.bincount(gid, weights=P[:, i], minlength=G) for i in range(3)], 1) / cnt_g[:, None]
    wc = np.repeat(np.arange(W), k)
    C = T_scale[wc, None] * (T_R[wc] @ eo[:, :, :3].reshape(-1, 3)[..., None])[..., 0] + T_t[wc]
    cp = cphoto.ravel()
    cnt_p = np.bincount(cp, minlength=len(photo_ids))
    Cm = np.stack([np.bincount(cp, weights=C[:, i], minlength=len(photo_ids)) for i in range(3)], 1) / cnt_p[:, None]
    M = rotation_matrix(eo[..., 3:])  # (W, k, 3, 3)
    rot: dict[str, np.ndarray] = {}
    for w in range(W):
        for s_ in range(k):
            pid = photo_ids[cphoto[w, s_]]
            if pid not in rot:
                rot[pid] = M[w, s_] @ T_R[w].T
    return StripModel(photo_ids, {p: Cm[i] for i, p in enumerate(photo_ids)}, rot,
                      {q: Pm[i] for i, q in enumerate(all_pts)}, joins)


# ----------------------------------------------------------------------------- control
@dataclass
class ControlFit:
    similarity: Similarity
    degree: int
    degree_reason: str
    sigma0: float
    polynomial: Optional["StripPolynomial"]
    ties: Optional[dict] = None  # blocks: how the strips agree at their shared points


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
        Ap, Ah = self.design(u, v, self.degree)
        n = len(u)
        duv = Ap @ self.ab
        dU, dV = duv[:n], duv[n:]
        e_u = self.axis
        e_v = np.array([-self.axis[1], self.axis[0]])
        dXY = np.outer(dU, e_u) + np.outer(dV, e_v)
        dZ = Ah @ self.cd
        return np.column_stack([dXY, dZ])


def control_weights(project: Project, ids: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Given coordinates (n, 3) and weights (n, 3) of control points: 1/sigma^2, a large weight for
    sigma 0 (held fixed), 0 where the role does not control the axis."""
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
        use = min(degree, max(dmax, 0))
        if use < degree:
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
    from .geometry import rotation_matrix, rotation_matrix_derivatives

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
        Ma = rotation_matrix(ang)
        dMa = rotation_matrix_derivatives(ang)
        tg = np.exp(ls) * y @ Ma + t
        poly.ab, poly.cd = ab, cd
        pred = tg + poly.correction(tg)
        v = np.where(W > 0, ground - pred, 0.0)
        J = np.zeros((n, 3, 7 + npl + nh))
        J[:, :, 0] = tg - t
        for i in range(3):
            J[:, :, 1 + i] = np.exp(ls) * y @ dMa[i]
        J[:, :, 4:7] = np.eye(3)
        uu, vv = poly._uv(tg[:, :2])
        Ap, Ah = StripPolynomial.design(uu, vv, d)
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
        if np.abs(dx).max() < 1e-10:
            break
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
    t0 = time.perf_counter()
    k = METHOD_K[method]
    config = config or StripConfig.from_project(project, k)

    def step(frac, text):
        if cancelled is not None and cancelled():
            raise SolveError("cancelled")
        if progress is not None:
            progress(frac, text)

    step(0.0, "refining image coordinates")
    obs = collect(project)
    index = {pid: i for i, pid in enumerate(obs.photo_ids)}
    strips = [[index[p.id] for p in s] for s in project.strips()]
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
    try:
        wrun = orient_windows(obs, windows, config.window)
    except WindowError as exc:
        raise SolveError(str(exc), exc.photos) from None
    failed = [w for w in wrun.windows if not w.ok]
    warnings = list(obs.warnings)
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
        return solve_models(project, obs, wrun, groups, method, config, t0, warnings, step)
    step(0.5, "cantilever extension")
    models = []
    for si in range(len(strips)):
        ids = [i for i, s in enumerate(strip_of_window) if s == si]
        if ids:
            models.append(chain_windows(wrun, ids))
    step(0.7, "fitting to control")
    ground_pts, fits, centres_g, rotations_g = _fit_block(project, models, config, warnings)
    step(0.85, "resection")
    eo_ground, res_info = _resect_all(project, obs, ground_pts, centres_g, rotations_g, warnings)
    report = _report(project, obs, wrun, models, fits, ground_pts, eo_ground, res_info, method, config,
                     time.perf_counter() - t0, warnings)
    step(1.0, "done")
    return report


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


def _fit_block(project, models, config, warnings=None):
    """Fit every strip to control and to the other strips: each strip's similarity (and polynomial)
    is fitted to its control and to the current ground positions of the points it shares with the
    other strips, weighted by the image sigma at the photo scale; the fits alternate until the
    shared points move by less than a millimetre (block Gauss-Seidel on the joint problem)."""
    ctrl_ids = {g.id for g in project.control_points()}
    fits: list[Optional[ControlFit]] = [None] * len(models)
    order = sorted(range(len(models)), key=lambda i: -len(ctrl_ids & set(models[i].points)))
    previous: dict[str, np.ndarray] = {}
    tie_sigma = np.full(3, 0.5)
    for round_ in range(30 if len(models) > 1 else 1):
        if round_ == 1:
            tie_sigma = _tie_sigma_m(project, models, fits)
        for si in order:
            m = models[si]
            ids = [q for q in m.points if q in ctrl_ids]
            gxyz, W = control_weights(project, ids)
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
                if round_ == 0:
                    continue
                raise SolveError(f"strip of photos {m.photo_ids[0]}..{m.photo_ids[-1]} has neither control nor "
                                 f"enough points common with other strips ({len(src)})", m.photo_ids)
            degree = config.polynomial_degree if len(ids) else 0
            fits[si] = fit_to_control(np.array(src), np.array(dst), np.array(Ws),
                                      np.array([m.centres[p] for p in m.photo_ids]), degree)
        if len(models) > 1 and all(f is not None for f in fits):
            shared = _shared_positions(models, fits, ctrl_ids)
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
    have = np.array([obs.point_ids[j] in ground for j in obs.point_index]) & obs.active
    pts = np.array([ground.get(obs.point_ids[j], np.zeros(3)) for j in obs.point_index])
    oriented = np.zeros(len(ids), bool)
    for i, p in enumerate(ids):
        if p in centres_g:
            start[i, :3] = centres_g[p]
            start[i, 3:] = angles_from_matrix(rotations_g[p])
            oriented[i] = True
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
    eo = {}
    for i, p in enumerate(ids):
        if oriented[i]:
            e = res.eo[i]
            eo[p] = ExteriorOrientation(*e[:3], *np.degrees(e[3:]))
    return eo, {"sigma0": res.sigma0, "redundancy": res.redundancy, "sigmas": res.sigmas, "v_mm": res.v_mm,
                "rows": sel}


def _images_of(obs: ImageObservations, point_id: str) -> set[tuple[str, str]]:
    j = obs.point_ids.index(point_id)
    return {(obs.photo_ids[obs.photo_index[i]], point_id) for i in np.flatnonzero((obs.point_index == j) & obs.active)}


def _report(project, obs, wrun: WindowRun, models, fits, ground, eo_ground, res_info, method, config, seconds,
            warnings) -> SolveReport:
    k = wrun.k
    n_obs = obs.n
    # one row per observation: from the window in which it is best checked (largest rx + ry)
    best = np.full(n_obs, -1)
    order = np.lexsort((wrun.r.sum(axis=1), wrun.obs_index))  # by observation, then rx + ry
    last = order[np.flatnonzero(np.r_[wrun.obs_index[order][1:] != wrun.obs_index[order][:-1], True])] \
        if len(order) else order
    best[wrun.obs_index[last]] = last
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
    flags = []
    flagged = []
    crit = critical_value(config.window.alpha)
    for i in range(n_obs):
        ph, pt = obs.key(i)
        if not obs.active[i]:
            flags.append(FLAG_INACTIVE)
        elif rejected_any[i]:
            flags.append(FLAG_BLUNDER)
            rows = np.nonzero((wrun.obs_index == i) & wrun.rejected)[0]
            flagged.append((ph, pt, "xy"[int(wrun.rejected_axis[rows[0]])]))
        else:
            flags.append("")
    for ph, pt, wmax in wrun.suspects:
        warnings.append(f"suspect: {pt} on photo {ph} (|w| {wmax:.1f} above {crit:.2f}) was not rejected: "
                        f"without it a photo of a {WINDOW_NAMES[k]} would keep fewer than "
                        f"{config.window.min_points_after_rejection} points or a {WINDOW_NAMES[k]} no redundancy; "
                        "check it")
    # with three rays the x-parallax condition is one equation: an x error is detected but the three
    # x residuals are equally large, so the photo at fault cannot be told -- say so to the operator
    for w_ in wrun.windows:
        along = "x" if round(w_.model_turn_deg / 90.0) % 2 == 0 else "y"  # the photo axis along the flight
        for ph, pt, axis, wmax in w_.rejected:
            seen = [p for p in w_.photo_ids if (p, pt) in _images_of(obs, pt)]
            if len(seen) == 3 and axis == along:
                warnings.append(f"point {pt}: an error detected in {WINDOW_NAMES[k]} {'-'.join(w_.photo_ids)} "
                                f"(|w| {wmax:.1f}, {axis}); rejected on photo {ph}, but with three rays the photo at "
                                f"fault cannot be told: check {pt} on {', '.join(seen)}")
    residuals = ObservationResiduals([obs.key(i)[0] for i in range(n_obs)], [obs.key(i)[1] for i in range(n_obs)],
                                     v, w, r, flags, flagged, mdb)
    roles = {q: project.point_role(q) for q in obs.point_ids}
    for q in project.points:
        roles.setdefault(q, project.point_role(q))
    rays = np.bincount(obs.point_index[obs.active], minlength=len(obs.point_ids))
    ray_of = dict(zip(obs.point_ids, rays))
    ctrl_res, check_res = [], []
    for q, x in ground.items():
        g = project.points.get(q)
        if g is None or not (g.role in CONTROL_ROLES or g.role == "check"):
            continue
        given = np.array([np.nan if c is None else c for c in (g.X, g.Y, g.Z)], float)
        d = x - given
        if g.role == "horizontal":
            d[2] = np.nan
        if g.role == "vertical":
            d[:2] = np.nan
        item = PointResidual(q, g.role, float(d[0]), float(d[1]), float(d[2]), int(ray_of.get(q, 0)))
        (check_res if g.role == "check" else ctrl_res).append(item)
    vv = sum(w_.sigma0 ** 2 * w_.redundancy for w_ in wrun.windows if w_.redundancy > 0)
    red = sum(w_.redundancy for w_ in wrun.windows)
    sigma0 = float(np.sqrt(vv / red)) if red > 0 else float("nan")
    kind = WINDOW_NAMES[k]
    windows_detail = [{"photos": w_.photo_ids, "sigma0": w_.sigma0, "iterations": w_.iterations,
                       "redundancy": w_.redundancy, "converged": w_.converged, "counts": w_.counts,
                       "rejected": [list(x) for x in w_.rejected]} for w_ in wrun.windows]
    joins = [{"photos": j.photos, "common_centres": j.common_centres, "common_points": j.common_points,
              "rms_model": j.rms_model, "max_model": j.max_model, "scale": j.scale} for m in models for j in m.joins]
    fit_detail = [{"photos": [m.photo_ids[0], m.photo_ids[-1]], "scale": f.similarity.scale, "degree": f.degree,
                   "degree_reason": f.degree_reason, "sigma0": f.sigma0} for m, f in zip(models, fits)]
    strip_ties = getattr(fits[0], "ties", None) if fits else None
    n_unknowns = sum(sum(c["unknowns"] for c in w_.counts) for w_ in wrun.windows)
    counts = {
        "window": kind, "k": k, "windows": len(wrun.windows),
        "unknowns_per_window": sum(c["unknowns"] for c in wrun.windows[0].counts),
        "paper_table_first_window": wrun.windows[0].counts,
        "orientation_unknowns": n_unknowns,
        "observations": int(2 * obs.active.sum()),
        "images_per_photo": {p: int(c) for p, c in zip(obs.photo_ids, np.bincount(obs.photo_index[obs.active], minlength=len(obs.photo_ids)))},
        "unchecked_x": int(((r[:, 0] < 1e-3) & obs.active).sum()),
        "unchecked_y": int(((r[:, 1] < 1e-3) & obs.active).sum()),
    }
    photo_sigmas = {}
    for i, p in enumerate(obs.photo_ids):
        s = res_info["sigmas"][i]
        photo_sigmas[p] = np.concatenate([s[:3], np.degrees(s[3:])])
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
                 "count_table": f"{kind} {'-'.join(typical.photo_ids)}:\n{typical.count_table()}",
                 "window_seconds": wrun.seconds, "critical_value": crit,
                 "resection_sigma0": {p: float(s) for p, s in zip(obs.photo_ids, res_info["sigma0"])}},
        warnings=warnings)
