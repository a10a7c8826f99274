"""A self-calibrating bundle for the DBAT comparison -- a test harness, not a product solver.

It checks ``core.camera_model`` (DBAT's backward models 1-5, their conventions and signs)
against DBAT's published camera calibration: the observation equation is DBAT's,

    v = collinearity(X, X0, angles, c) - ideal(m; theta),    weight 1 / sigma^2

with ``m`` the measured pixels in the fiducial frame (``(col, -row) * pixel size``),
``sigma`` the marks' pixel sigma in mm, the control points fixed. It is solved by
``scipy.optimize.least_squares`` with the analytic sparse Jacobian (collinearity
partials of ``core.geometry`` and the camera partials of ``core.camera_model``), then
polished by Gauss-Newton steps on the (small, dense) normal equations; the standard
deviations are ``sigma0 sqrt(diag((J^T J)^-1))`` at the solution.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from triplet_at.core.camera_model import CameraParameters, collinearity_partial_c
from triplet_at.core.geometry import collinearity_jacobian


@dataclass
class SelfCalProblem:
    """Observations and start of a self-calibrating bundle (one camera, fixed control)."""

    m: np.ndarray  # (n, 2) measured fiducial-frame mm
    photo: np.ndarray  # (n,) photo index
    point: np.ndarray  # (n,) point index into xyz
    sigma_mm: np.ndarray  # (n,) sigma of both coordinates
    eo: np.ndarray  # (m, 6) X0, Y0, Z0, omega, phi, kappa (radians) start
    xyz: np.ndarray  # (p, 3) start of every point
    fixed_point: np.ndarray  # (p,) bool: control, held fixed
    camera: CameraParameters  # start values and switches
    gnss: object = None  # core.gnss.GnssObservations of the photos (rows in eo order), lever arm and strips fixed
    gnss_photo_index: object = None  # (records,) rows of the records' photos in eo


@dataclass
class SelfCalResult:
    camera: CameraParameters
    sigma_camera: np.ndarray  # (k,) standard deviations, 0 for fixed parameters
    covariance_camera: np.ndarray  # (f, f) of the free camera parameters, sigma0^2 Q
    sigma0: float
    redundancy: int
    n_unknowns: int
    eo: np.ndarray
    xyz: np.ndarray
    nfev: int
    gradient_norm: float


@dataclass
class System:
    """Unknowns ``x = [free camera parameters, EO of every photo (6 each), free points (3 each)]``."""

    x0: np.ndarray
    evaluate: object  # (x, want_jac) -> (weighted residuals, sparse Jacobian or None)
    unpack: object  # x -> (theta, eo, xyz)
    n_free_camera: int
    n_unknowns: int
    eo_columns: np.ndarray  # (photos, 6)


def system(problem: SelfCalProblem) -> System:
    pr = problem
    cam = pr.camera
    model = cam.model
    free = cam.free_indices
    nf = len(free)
    n_photos = len(pr.eo)
    free_pts = np.flatnonzero(~pr.fixed_point)
    col_of_point = -np.ones(len(pr.xyz), int)
    col_of_point[free_pts] = np.arange(len(free_pts))
    n_obs = len(pr.m)
    n_unknowns = nf + 6 * n_photos + 3 * len(free_pts)
    w = 1.0 / pr.sigma_mm

    def unpack(x):
        theta = cam.values.copy()
        theta[free] = x[:nf]
        eo = x[nf:nf + 6 * n_photos].reshape(n_photos, 6)
        xyz = pr.xyz.copy()
        xyz[free_pts] = x[nf + 6 * n_photos:].reshape(-1, 3)
        return theta, eo, xyz

    x0 = np.concatenate([cam.values[free], pr.eo.ravel(), pr.xyz[free_pts].ravel()])

    def evaluate(x, want_jac):
        theta, eo, xyz = unpack(x)
        xy, Jc, _ = collinearity_jacobian(eo, xyz[pr.point], pr.photo, np.full(n_obs, theta[0]))
        ideal, Jt, _ = model.ideal(pr.m, theta)
        r = ((xy - ideal) * w[:, None]).ravel()
        if not want_jac:
            return r, None
        Jcam = -Jt[:, :, free]  # (n, 2, nf)
        if 0 in free:
            Jcam[:, :, list(free).index(0)] += collinearity_partial_c(xy, theta[0])
        rows = np.arange(2 * n_obs).reshape(n_obs, 2)
        blocks = [(np.repeat(rows[:, :, None], nf, 2), np.broadcast_to(np.arange(nf), (n_obs, 2, nf)), Jcam)]
        eo_cols = nf + 6 * pr.photo[:, None] + np.arange(6)
        blocks.append((np.repeat(rows[:, :, None], 6, 2), np.broadcast_to(eo_cols[:, None, :], (n_obs, 2, 6)),
                       Jc[:, :, :6]))
        has = col_of_point[pr.point] >= 0
        pt_cols = nf + 6 * n_photos + 3 * col_of_point[pr.point][has, None] + np.arange(3)
        blocks.append((np.repeat(rows[has][:, :, None], 3, 2), np.broadcast_to(pt_cols[:, None, :], (has.sum(), 2, 3)),
                       Jc[has][:, :, 6:]))
        ii = np.concatenate([b[0].ravel() for b in blocks])
        jj = np.concatenate([b[1].ravel() for b in blocks])
        vv = np.concatenate([(b[2] * w[:, None, None] if b[2].shape[0] == n_obs else b[2] * w[has][:, None, None]).ravel()
                             for b in blocks])
        J = sp.csr_matrix((vv, (ii, jj)), shape=(2 * n_obs, n_unknowns))
        if pr.gnss is None:
            return r, J
        ev = pr.gnss.evaluate(eo, pr.gnss_photo_index)
        rg = (ev.v_position / ev.sigma_position).ravel()
        rows_g = np.arange(len(rg)).reshape(-1, 3)
        cols_g = nf + 6 * pr.gnss_photo_index[:, None] + np.arange(6)
        Jg = sp.csr_matrix(((ev.d_eo / ev.sigma_position[:, :, None]).ravel(),
                            (np.repeat(rows_g[:, :, None], 6, 2).ravel(),
                             np.broadcast_to(cols_g[:, None, :], ev.d_eo.shape).ravel())),
                           shape=(len(rg), n_unknowns))
        return np.concatenate([r, rg]), sp.vstack([J, Jg]).tocsr()

    eo_columns = nf + np.arange(6 * n_photos).reshape(n_photos, 6)
    return System(x0=x0, evaluate=evaluate, unpack=unpack, n_free_camera=nf, n_unknowns=n_unknowns,
                  eo_columns=eo_columns)


def solve(problem: SelfCalProblem, polish_steps: int = 5) -> SelfCalResult:
    pr = problem
    cam = pr.camera
    model = cam.model
    free = cam.free_indices
    nf = len(free)
    syst = system(problem)
    evaluate, unpack, x0, n_unknowns = syst.evaluate, syst.unpack, syst.x0, syst.n_unknowns
    res = least_squares(lambda x: evaluate(x, False)[0], x0, jac=lambda x: evaluate(x, True)[1], method="trf",
                        tr_solver="lsmr", x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=50)
    x = res.x
    for _ in range(polish_steps):  # Gauss-Newton on the normal equations: the exact minimum
        r, J = evaluate(x, True)
        N = (J.T @ J).toarray()
        dx = np.linalg.solve(N, -(J.T @ r))
        x = x + dx
        if np.max(np.abs(dx) / (np.abs(x) + 1e-12)) < 1e-13:
            break
    r, J = evaluate(x, True)
    N = (J.T @ J).toarray()
    Q = np.linalg.inv(N)
    redundancy = len(r) - n_unknowns
    sigma0 = float(np.sqrt(r @ r / redundancy))
    theta, eo, xyz = unpack(x)
    sig = np.zeros(model.size)
    sig[free] = sigma0 * np.sqrt(np.diag(Q)[:nf])
    return SelfCalResult(camera=CameraParameters(model=model, values=theta, estimate=cam.estimate),
                         sigma_camera=sig, covariance_camera=sigma0 ** 2 * Q[:nf, :nf], sigma0=sigma0,
                         redundancy=redundancy, n_unknowns=n_unknowns, eo=eo, xyz=xyz, nfev=int(res.nfev),
                         gradient_norm=float(np.abs(J.T @ r).max()))


def dbat_camcal_problem(export, control, model, free, pixel_size_mm: float, pixel_offset: float = 0.0):
    """The DBAT camera-calibration problem from a PhotoModeler export (``core.formats.pmexport``) and
    ``control`` {id: (X, Y, Z)}, held fixed."""
    cam0 = export.camera  # c xp yp fw fh K1 K2 K3 P1 P2, PhotoModeler = DBAT convention
    theta = np.zeros(model.size)
    theta[:8] = (cam0[0], cam0[1], cam0[2], cam0[5], cam0[6], cam0[7], cam0[8], cam0[9])
    points = dict(export.points)
    points.update(control)
    ids = sorted(points)
    index = {pid: k for k, pid in enumerate(ids)}
    mk = export.marks
    m = np.column_stack([(mk[:, 2] + pixel_offset) * pixel_size_mm, -(mk[:, 3] + pixel_offset) * pixel_size_mm])
    eo = np.array([[p.X0, p.Y0, p.Z0, *np.radians([p.omega_deg, p.phi_deg, p.kappa_deg])] for p in export.photos])
    photo_row = {p.index: k for k, p in enumerate(export.photos)}
    return SelfCalProblem(m=m, photo=np.array([photo_row[int(i)] for i in mk[:, 0]]),
                          point=np.array([index[int(i)] for i in mk[:, 1]]),
                          sigma_mm=mk[:, 4] * pixel_size_mm, eo=eo,
                          xyz=np.array([points[i] for i in ids], float),
                          fixed_point=np.array([i in control for i in ids]),
                          camera=CameraParameters.switched(model, theta, free))


def synthetic_problem(strip, model, free, noise_free: bool = True, sigma_um: float = 5.0) -> SelfCalProblem:
    """A self-calibration problem of a ``core.synthetic`` strip at its truth (fiducial-frame mm marks),
    the control points held fixed, the camera of the project in ``model``'s convention."""
    from triplet_at.core.camera_model import parameters_from_camera

    project = strip.project
    ids = sorted(strip.truth_points)
    index = {pid: k for k, pid in enumerate(ids)}
    photo_ids = [p.id for p in project.photos]
    m, photo, point = [], [], []
    for k, p in enumerate(project.photos):
        for meas in p.points():
            m.append(strip.truth_image[(p.id, meas.point_id)] if noise_free else (meas.x, meas.y))
            photo.append(k)
            point.append(index[meas.point_id])
    eo = np.array([[e.X0, e.Y0, e.Z0, *np.radians([e.omega_deg, e.phi_deg, e.kappa_deg])]
                   for e in (strip.truth_eo[i] for i in photo_ids)])
    control = {g.id for g in project.control_points()}
    theta, _ = parameters_from_camera(model, strip.camera)
    return SelfCalProblem(m=np.asarray(m, float), photo=np.asarray(photo), point=np.asarray(point),
                          sigma_mm=np.full(len(m), sigma_um * 1e-3), eo=eo,
                          xyz=np.array([strip.truth_points[i] for i in ids], float),
                          fixed_point=np.array([i in control for i in ids]),
                          camera=CameraParameters.switched(model, theta, free))
