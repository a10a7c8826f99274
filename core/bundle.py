"""Step 10 of the paper, the grand adjustment: a sparse bundle adjustment with full statistics.

All photos' exterior orientation (X0, Y0, Z0, omega, phi, kappa) and all points' ground
coordinates are adjusted from the refined photo coordinates by Gauss-Newton with a
Levenberg-Marquardt fallback (the damping is 0 while steps reduce the weighted sum of
squares), the analytic partials of ``core.geometry.collinearity``, the points eliminated
by the Schur complement and the reduced camera system solved sparse
(``core.sparse_normal``). Control enters as weighted observations of the coordinates
(per axis: sigma > 0 weighted, 0 fixed, None free); check points stay out of the
adjustment and are intersected from the adjusted photos afterwards.

Statistics: sigma0 a posteriori, redundancy, the cofactor blocks of every photo and
point (diagonal blocks of the inverse from the Schur structure), correlations above
95 %, and per image coordinate the residual, redundancy number, standardised residual
and minimal detectable blunder; data snooping removes the worst image points (and control
coordinates) and re-adjusts until no test statistic exceeds the critical value: Baarda's w, Pope's
tau, or (auto) the one the global test on the current sigma0 picks each round. A robust
option (Huber or a Danish-type weight function) can down-weight before snooping.

Self-calibration (``interior="self-calibration"``, ``core.self_calibration``): the cameras'
parameters (``camera_model``, ``calibrate``) are unknowns beside the photos -- a border of the
reduced camera system (``sparse_normal.BorderedSystem``) -- and the observations are the measured
coordinates before the camera's correction; what the block cannot determine is held and named.
GNSS/INS (``prior_eo_sigma``, ``gnss_opk``, ``gnss``; ``core.gnss``): observed projection centres
with a lever arm and per-strip shift/drift (border unknowns) and attitudes, as rows tested and
snooped like the image points and the control.

Arrays: EO (n_photos, 6) as (X0, Y0, Z0 m, omega, phi, kappa radians); photo
coordinates and sigmas in mm; residuals reported in um. Angles of reports in degrees.
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
from scipy.sparse import csgraph
import scipy.sparse as sp

from . import reliability
from .bundle_start import automatic_start, intersect
from .geometry import collinearity_jacobian, collinearity_staged
from .model import CONTROL_ROLES, ExteriorOrientation, Project
from .observations import ImageObservations, collect
from .self_calibration import CAMERA_MODELS, CameraUnknowns, camera_unknowns, estimated_cameras
from .calibration_tests import determinability_reduced
from .gnss import DRIFT_MODELS, DirectEO, GnssObservations
from .report import (FLAG_BLUNDER, FLAG_INACTIVE, FLAG_LEFT_OUT, ControlTest, ObservationResiduals, OrientationTest, PointResidual,
                     SolveError, SolveReport)
from .solve import register
from . import sparse_normal
from .sparse_normal import (BorderedSystem, DirectRows, SingularBorder, SingularSystem, SmallSystem, SparseSystem, Structure,
                            build_structure, covariance_blocks, direct_cofactor, Factor, normal_blocks,
                            observation_cofactor, observation_cross_cofactors,
                            reduced_system)

log = logging.getLogger(__name__)

EO_NAMES = ("X0", "Y0", "Z0", "omega", "phi", "kappa")
ROBUST_METHODS = (None, "huber", "danish")
INITIAL_SOURCES = ("auto", "given", "approx", "similarity", "triplets")  # "approximate" is read as "approx"
SNOOPING_TESTS = ("auto", "w", "tau")
INTERIOR_CHOICES = ("fixed", "self-calibration")
CORRELATION_LIMIT = 0.95
NEXT_STEP_MARGIN = 1e-3  # stop when the extrapolated next decrease of v'Pv is below this x the tolerance


@dataclass
class BundleConfig:
    """Options of the grand adjustment; the datum is explicit. None: the project's setting."""

    use_control: bool = True  # control points as weighted/fixed observations (sigma per axis from the points)
    control_sigma_m: Optional[tuple[Optional[float], Optional[float], Optional[float]]] = None  # override sigmas
    fixed_photos: tuple[str, ...] = ()  # photos whose exterior orientation is held (datum without control)
    prior_eo_sigma: Optional[tuple[float, ...]] = None  # GNSS/INS: 3 or 6 sigmas (m, deg; nan: not observed) of
    #   the photos' approx_eo (or gnss_opk): positions > 0 observed projection centres (lever arm, strip model),
    #   angles > 0 INS attitudes; 0 holds the element
    gnss: Optional[GnssObservations] = None  # observed projection centres / attitudes (core.gnss), as given
    gnss_opk: Optional[str] = None  # GNSS/INS from an omega-phi-kappa file (sigmas: prior_eo_sigma) instead of approx_eo
    gnss_lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # antenna minus projection centre, image axes
    gnss_estimate_lever_arm: bool = False  # the lever arm as unknowns (border of the reduced system)
    gnss_drift: str = "none"  # per-strip GNSS errors as unknowns: "none", "shift", "shift+drift"
    interior: str = "fixed"  # "fixed", or "self-calibration": the cameras' parameters are unknowns (a border of the
    #                         reduced system, core.self_calibration)
    camera_model: str = "brown"  # self-calibration: "brown" (the project's Camera), "dbat1".."dbat5", "ebner"
    calibrate: tuple[str, ...] = ("c", "pp", "k1")  # self-calibration: the parameters estimated (the model's names,
    #                                                 "pp" for the principal point, "all")
    calibrate_cameras: tuple[str, ...] = ()  # self-calibration: the cameras calibrated (empty: every camera used)
    determinability_tolerance: float = 1e-4  # a camera parameter with less information (1 - R^2) is held, not estimated
    max_iterations: Optional[int] = None  # Gauss-Newton iterations per adjustment
    tolerance: Optional[float] = None  # converged when the relative change of v'Pv falls below this
    snooping: bool = True  # data snooping of image points and control coordinates together, iterative
    snooping_alpha: Optional[float] = None  # significance level of one test (default project.settings.snooping_alpha)
    snooping_test: str = "auto"  # "w": Baarda's w (a-priori sigma), "tau": Pope's tau (sigma0 a posteriori),
    #                              "auto": the global test before every round, tau while v'Pv is above its upper
    #                              bound, w while it accepts the a-priori sigma or is below (reliability.round_test)
    global_alpha: float = 0.05  # significance level of the global (chi-square) test of sigma0
    max_snooping_rounds: int = 50  # rounds of removals (each round removes every independent outlier at once)
    snoop_control: bool = True  # control coordinates may be removed by snooping (False: tested and reported only)
    max_snooping_fraction: float = 0.05  # at most this fraction of the observations is removed (then a warning)
    image_sigma_um: Optional[float] = None  # a-priori sigma of every image coordinate (None: the measurements')
    blas_threads: Optional[int] = 1  # BLAS threads during the adjustment (None: as inherited). One: the small
    #                                  dense products of the bundle run 1.4-7x slower spread over two threads
    robust: Optional[str] = None  # None, "huber" or "danish": iterative down-weighting before snooping
    robust_k: float = 2.5  # the robust function's threshold on the standardised residual
    robust_reject: float = 0.05  # weight factor below which the robust method removes an observation
    initial: str = "auto"  # auto: initial_eo if given, else approx_eo of every photo, else similarity start
    initial_eo: Optional[dict[str, ExteriorOrientation]] = None  # initial values (degrees), e.g. the strip solution
    initial_points: Optional[dict[str, np.ndarray]] = None  # initial ground coordinates
    statistics: bool = True  # covariance blocks, redundancy numbers, snooping (off: just the solution)
    check_points_as_ties: bool = True  # check points' images tie the photos (their given XYZ unused); False: left
    #                                    out of the adjustment entirely and intersected afterwards

    def check(self) -> None:
        if self.interior not in INTERIOR_CHOICES:
            raise SolveError(f"bundle: interior must be one of {', '.join(INTERIOR_CHOICES)} (got {self.interior!r})")
        if self.interior == "self-calibration":
            if self.camera_model not in CAMERA_MODELS:
                raise SolveError(f"bundle: camera_model must be one of {', '.join(CAMERA_MODELS)} "
                                 f"(got {self.camera_model!r})")
            if isinstance(self.calibrate, str):
                self.calibrate = tuple(p for p in self.calibrate.replace(";", ",").split(",") if p.strip())
            if not self.calibrate:
                raise SolveError("bundle: self-calibration with no camera parameter to estimate (calibrate is empty)")
        if self.gnss_drift not in DRIFT_MODELS:
            raise SolveError(f"bundle: gnss_drift must be one of {', '.join(DRIFT_MODELS)} (got {self.gnss_drift!r})")
        if len(tuple(self.gnss_lever_arm_m)) != 3 or not all(math.isfinite(float(v)) for v in self.gnss_lever_arm_m):
            raise SolveError(f"bundle: gnss_lever_arm_m must be three numbers (m), got {self.gnss_lever_arm_m!r}")
        if self.robust not in ROBUST_METHODS:
            raise SolveError(f"bundle: robust must be one of None, 'huber', 'danish' (got {self.robust!r})")
        if self.initial == "approximate":
            self.initial = "approx"
        if self.snooping_test not in SNOOPING_TESTS:
            raise SolveError(f"bundle: snooping_test must be one of {', '.join(SNOOPING_TESTS)} "
                             f"(got {self.snooping_test!r})")
        if self.image_sigma_um is not None and not self.image_sigma_um > 0:
            raise SolveError(f"bundle: image_sigma_um must be positive (got {self.image_sigma_um!r})")
        if not 0 < self.global_alpha < 1 or not 0 < self.max_snooping_fraction <= 1:
            raise SolveError("bundle: global_alpha and max_snooping_fraction must lie between 0 and 1")
        if self.initial not in INITIAL_SOURCES:
            raise SolveError(f"bundle: initial must be one of {', '.join(INITIAL_SOURCES)} (got {self.initial!r})")


@dataclass
class ControlObservations:
    """Ground coordinates observed directly: (n_pt, 3) values and sigmas (nan sigma: free axis, 0: fixed)."""

    xyz: np.ndarray
    sigma: np.ndarray

    @classmethod
    def none(cls, n_pt: int) -> "ControlObservations":
        return cls(np.full((n_pt, 3), np.nan), np.full((n_pt, 3), np.nan))

    @property
    def weighted(self) -> np.ndarray:
        return np.isfinite(self.sigma) & (self.sigma > 0)

    @property
    def fixed(self) -> np.ndarray:
        return np.isfinite(self.sigma) & (self.sigma == 0)


@dataclass
class PriorEO:
    """Exterior orientation observed directly (GNSS/INS): values (n_cam, 6) rad, sigmas (n_cam, 6) (nan: none, 0: fixed)."""

    values: np.ndarray
    sigma: np.ndarray


@dataclass
class BundleResult:
    """The adjusted solution and everything known about its quality."""

    eo: np.ndarray  # (n_cam, 6) X0 Y0 Z0 m, omega phi kappa rad
    points: np.ndarray  # (n_pt, 3), nan for points not adjusted
    point_used: np.ndarray  # (n_pt,) bool
    sigma0: float
    redundancy: int
    iterations: int
    converged: bool
    message: str
    v_mm: np.ndarray  # (n, 2) observed minus computed
    r: np.ndarray  # (n, 2) redundancy numbers (nan: not in the adjustment)
    w: np.ndarray  # (n, 2) standardised residuals (a-priori sigma)
    mdb_mm: np.ndarray  # (n, 2)
    used: np.ndarray  # (n,) bool: in the final adjustment
    blunder: np.ndarray  # (n,) bool: removed by snooping / robust
    flagged_axes: list[tuple[int, int]]  # (observation, axis) that triggered each removal
    removed: list[dict]  # removals in order: photo, point, axis, w, v_um, round
    cam_cov: Optional[np.ndarray]  # (n_cam, 6, 6) covariance (sigma0^2 Q), angles in rad
    point_cov: Optional[np.ndarray]  # (n_pt, 3, 3)
    control_v: np.ndarray  # (n_pt, 3) given minus adjusted (nan: not controlled)
    control_r: np.ndarray  # (n_pt, 3) redundancy numbers of the control observations
    counts: dict
    history: list[dict]
    warnings: list[str]
    seconds: float
    weight_factor: Optional[np.ndarray] = None  # (n, 2) robust factors
    control_sigma: Optional[np.ndarray] = None  # (n_pt, 3) a-priori sigmas of the weighted control (nan: none)
    control_w: Optional[np.ndarray] = None  # (n_pt, 3) test statistic (w or tau) of each weighted control coordinate
    control_mdb: Optional[np.ndarray] = None  # (n_pt, 3) minimal detectable blunder (m)
    control_flagged: Optional[np.ndarray] = None  # (n_pt, 3) bool: removed by data snooping
    global_test: Optional[object] = None  # core.report.GlobalTest of the final adjustment
    snooping: dict = dataclasses.field(default_factory=dict)  # test, alpha, critical, removed, reason, ...
    border_t: Optional[np.ndarray] = None  # (P,) the border unknowns (self-calibration: the free camera parameters)
    border_cov: Optional[np.ndarray] = None  # (P, P) their covariance (sigma0^2 Q_tt; 0 rows for held ones)
    border_keep: Optional[np.ndarray] = None  # (P,) false: held (not determinable by the block)
    border_names: list = dataclasses.field(default_factory=list)  # (P,) "camera:parameter", "GNSS ..."
    border_determinability: list = dataclasses.field(default_factory=list)  # core.calibration_tests.Determinability
    direct: Optional[dict] = None  # direct observations of the orientation (GNSS/INS, prior EO): per row photo index,
    #                                label, v (m / rad, observed minus adjusted), sigma, r, w, mdb, flagged


class _Problem:
    """One adjustment problem in a local frame (coordinates minus ``offset``)."""

    def __init__(self, obs: ImageObservations, control: ControlObservations, prior: Optional[PriorEO],
                 cam_fixed: np.ndarray, offset: np.ndarray, ctrl_fixed: Optional[np.ndarray] = None,
                 camera: Optional[CameraUnknowns] = None, gnss: Optional[GnssObservations] = None):
        self.obs = obs
        self.camera = camera  # self-calibration: the cameras' parameters, the first border unknowns
        self.n_cam = len(obs.photo_ids)
        self.n_pt = len(obs.point_ids)
        self.cam = obs.photo_index
        self.pt = obs.point_index
        self.xy = obs.xy_mm
        self.focal = obs.focal_mm[self.cam]
        self.sigma = np.empty((obs.n, 2))
        self.sigma[:] = np.asarray(obs.sigma_mm, float).reshape(-1, 1)
        self.offset = offset
        self.control = control
        self.ctrl_fixed = control.fixed if ctrl_fixed is None else ctrl_fixed  # (n_pt, 3) held coordinates
        self.ctrl_xyz = control.xyz - offset
        self.cam_fixed = cam_fixed
        # direct observations of the orientation (GNSS/INS, prior EO): rows of the bordered system
        n_camera = camera.n if camera is not None else 0
        direct = DirectEO(self.n_cam, border_start=n_camera, offset=np.asarray(offset, float))
        if gnss is not None:
            direct.gnss = gnss
            try:
                direct.gnss_photo = gnss.photo_index(obs.photo_ids)
            except ValueError as exc:
                raise SolveError(f"bundle: {exc}") from None
        if prior is not None:
            observed = np.isfinite(prior.sigma) & (prior.sigma > 0)
            k, e = np.nonzero(observed)
            direct.element_photo, direct.element_index = k, e
            direct.element_value = prior.values[k, e] - np.where(e < 3, np.asarray(offset)[np.minimum(e, 2)], 0.0)
            direct.element_sigma = prior.sigma[k, e]
            self.cam_fixed = cam_fixed | (np.isfinite(prior.sigma) & (prior.sigma == 0))
        self.direct = direct if direct.n_rows else None
        self.direct_labels = direct.labels()
        self.direct_photo = np.array([k for k, _ in self.direct_labels], int)
        self.direct_sigma = direct.sigmas()
        self.direct_weight = 1.0 / self.direct_sigma ** 2 if len(self.direct_sigma) else np.zeros(0)
        self.direct_active = np.ones(len(self.direct_sigma), bool)  # false: removed by data snooping
        self.border_names = (camera.names() if camera is not None else []) + direct.parameter_names()
        self.n_border = len(self.border_names)
        self.bordered = camera is not None or self.direct is not None
        self.border_keep = np.ones(self.n_border, bool)  # false: held (not determinable)
        weighted = control.weighted
        self.has_ctrl_weight = bool(weighted.any())
        if self.has_ctrl_weight:
            self.ctrl_weight = np.where(weighted, 1.0 / np.where(weighted, control.sigma, 1.0) ** 2, 0.0)
        else:
            self.ctrl_weight = np.zeros((self.n_pt, 3))
        self.ctrl_xyz0 = np.where(np.isfinite(self.ctrl_xyz), self.ctrl_xyz, 0.0)
        self._st: Optional[Structure] = None
        self._zero_pv = np.zeros((self.n_pt, 3))  # read-only zeros
        self._zero_pv.flags.writeable = False
        # small problems: the dense-block reduced camera system (the sparse structure only for the statistics)
        self.small = (SmallSystem(self.n_cam, self.n_pt, self.cam, self.pt)
                      if self.n_cam <= sparse_normal.SMALL_PROBLEM_PHOTOS and not self.bordered else None)

    @property
    def st(self) -> Structure:
        """The sparse structure (pairs, S pattern, ordering), built on first use."""
        if self._st is None:
            self._st = build_structure(self.n_cam, self.n_pt, self.cam, self.pt)
        return self._st

    def system(self):
        """The linear system of the Gauss-Newton steps: dense blocks for a small problem, sparse otherwise,
        bordered by the camera parameters when they are unknowns."""
        if self.bordered:
            return BorderedSystem(self.st, self.n_border)
        return self.small if self.small is not None else SparseSystem(self.st)

    # -- model -----------------------------------------------------------------
    def jacobian(self, eo: np.ndarray, X: np.ndarray):
        """Residuals v = l - f(x) (n, 2), the rows J (n, 2, 9) (photo 6 | point 3) and depth w (n,)."""
        xy, J, w = collinearity_jacobian(eo, X[self.pt], self.cam, self.focal)
        return self.xy - xy, J, w

    def residuals(self, eo: np.ndarray, X: np.ndarray, t: Optional[np.ndarray] = None):
        """Residuals v = l - f(x) (n, 2), depth w (n,) and a function returning the rows J (n, 2, 9) there --
        with camera unknowns the rows and the border partials A_t (n, 2, P): the observations l are then the
        ideal coordinates of the measured ones at the camera parameters ``t``."""
        if self.camera is None:
            xy, w, jacobian = collinearity_staged(eo, X[self.pt], self.cam, self.focal)
            return self.xy - xy, w, jacobian
        focal = self.camera.focal(t)[self.cam]
        ideal, d_ideal, c_col = self.camera.observed(t, self.n_border)
        xy, w, collinearity_rows = collinearity_staged(eo, X[self.pt], self.cam, focal)

        def jacobian():
            A_t = np.negative(d_ideal)
            has = np.flatnonzero(c_col >= 0)
            A_t[has, :, c_col[has]] += xy[has] / focal[has, None]  # d collinearity / dc = xy / c
            return collinearity_rows(), A_t

        return ideal - xy, w, jacobian

    def linearise(self, eo: np.ndarray, X: np.ndarray):
        """Residuals v = l - f(x) (n, 2) and partials A_c (n,2,6), A_p (n,2,3); depth w (n,)."""
        v, J, w = self.jacobian(eo, X)
        return v, J[:, :, :6], J[:, :, 6:], w

    def direct_residuals(self, eo: np.ndarray, X: np.ndarray, t: Optional[np.ndarray] = None):
        """Control (n_pt,3) residuals, given minus current (0 where unweighted), and the direct observations
        of the orientation (``DirectRows``: GNSS/INS, prior EO; None without any) at ``eo`` and the border ``t``."""
        if self.has_ctrl_weight:
            pv = np.where(self.ctrl_weight > 0, self.ctrl_xyz0 - X, 0.0)
        else:
            pv = self._zero_pv
        if self.direct is None:
            return pv, None
        t = np.zeros(self.n_border) if t is None else t
        photo, a, at, v = self.direct.rows(eo, t, self.n_border)
        held = self.cam_fixed[photo]
        if held.any():
            a = np.where(held, 0.0, a)
        return pv, DirectRows(photo, a, at, v, np.where(self.direct_active, self.direct_weight, 0.0))


def _robust_factor(u: np.ndarray, method: str, k: float) -> np.ndarray:
    """Weight factors from standardised residuals u: Huber k/|u|, Danish-type exp(1 - (u/k)^2), 1 inside k."""
    a = np.abs(np.nan_to_num(u))
    f = np.ones_like(a)
    out = a > k
    if method == "huber":
        f[out] = k / a[out]
    else:
        f[out] = np.exp(1.0 - (a[out] / k) ** 2)
    return f


def _point_determined(rays: np.ndarray, ctrl_any: np.ndarray) -> np.ndarray:
    """Points the adjustment can determine: >= 2 rays, or 1 ray and control on Z or on X and Y."""
    z = ctrl_any[:, 2]
    xy = ctrl_any[:, 0] & ctrl_any[:, 1]
    return (rays >= 2) | ((rays >= 1) & (z | xy))


def bundle_adjust(obs: ImageObservations, initial_eo: Optional[np.ndarray] = None,
                  initial_points: Optional[np.ndarray] = None, control: Optional[ControlObservations] = None,
                  config: Optional[BundleConfig] = None, prior_eo: Optional[PriorEO] = None,
                  fixed_photos: Optional[np.ndarray] = None, alpha: float = 0.001,
                  progress: Optional[Callable[[float, str], None]] = None,
                  cancelled: Optional[Callable[[], bool]] = None,
                  camera: Optional[CameraUnknowns] = None, gnss: Optional[GnssObservations] = None) -> BundleResult:
    """Adjust ``obs`` (photo coordinates in mm) from the given or an automatic start.

    ``initial_eo`` (n_cam, 6) in radians and ``initial_points`` (n_pt, 3) (nan rows:
    to be intersected); ``control`` the direct observations of ground coordinates;
    ``fixed_photos`` (n_cam,) bool holds photos; ``alpha`` the snooping level when the
    config leaves it None. Raises SolveError with the reason when the problem has a
    datum defect, a photo cannot be started, or the adjustment diverges. ``camera``: the cameras'
    parameters as unknowns (self-calibration, ``core.self_calibration.camera_unknowns``); ``gnss``: observed
    projection centres (and attitudes) with lever arm and strip shift/drift (``core.gnss``); ``prior_eo``:
    single elements of the orientation observed directly.
    """
    cfg = config or BundleConfig()
    cfg.check()
    with blas_threads(cfg.blas_threads):
        return _bundle_adjust(obs, initial_eo, initial_points, control, cfg, prior_eo, fixed_photos, alpha, progress,
                              cancelled, camera, gnss)


def _bundle_adjust(obs, initial_eo, initial_points, control, cfg, prior_eo, fixed_photos, alpha, progress,
                   cancelled, camera=None, gnss=None) -> BundleResult:
    t0 = time.perf_counter()
    alpha = cfg.snooping_alpha if cfg.snooping_alpha is not None else alpha
    max_it = cfg.max_iterations or 30
    tol = cfg.tolerance if cfg.tolerance is not None else 1e-10
    n_cam, n_pt = len(obs.photo_ids), len(obs.point_ids)
    control = control if control is not None else ControlObservations.none(n_pt)
    cam_fixed = np.zeros((n_cam, 6), bool)
    if fixed_photos is not None:
        cam_fixed[np.asarray(fixed_photos, bool)] = True
    warnings: list[str] = list(obs.warnings)
    ids_c, ids_p = obs.photo_ids, obs.point_ids

    # -- initial values -----------------------------------------------------------
    active0 = np.asarray(obs.active, bool).copy()
    if initial_eo is None:
        known = np.where(np.isfinite(control.sigma), control.xyz, np.nan)
        sel = active0
        refine = _wave_refiner(obs.select(sel), control) if n_cam > WAVE_REFINE_MIN_PHOTOS else None
        eo0, pts0 = automatic_start(obs.xy_mm[sel], obs.photo_index[sel], obs.point_index[sel], n_cam, n_pt,
                                    obs.focal_mm, known, ids_c, refine=refine)
    else:
        eo0 = np.array(initial_eo, float)
        if eo0.shape != (n_cam, 6) or not np.isfinite(eo0).all():
            bad = [ids_c[k] for k in np.flatnonzero(~np.isfinite(eo0).all(axis=1))] if eo0.shape == (n_cam, 6) else []
            raise SolveError("bundle: initial exterior orientation missing for photo(s) " + ", ".join(bad), photos=bad)
        pts0 = np.full((n_pt, 3), np.nan) if initial_points is None else np.array(initial_points, float)
        if not np.isfinite(pts0).all():
            missing = ~np.isfinite(pts0).all(axis=1)
            sel = active0
            X, _ = intersect(obs.xy_mm[sel], obs.photo_index[sel], obs.point_index[sel], n_pt, eo0, obs.focal_mm)
            fill = missing & np.isfinite(X).all(axis=1)
            pts0[fill] = X[fill]
            known = np.where(np.isfinite(control.sigma), control.xyz, np.nan)
            kfill = missing & ~fill & np.isfinite(known).all(axis=1)
            pts0[kfill] = known[kfill]
    # fixed / weighted control coordinates start at their given values
    ctrl_fixed = control.fixed
    pts0 = np.where(ctrl_fixed, control.xyz, pts0)
    finite_c = control.xyz[np.isfinite(control.xyz).all(axis=1)]
    base = finite_c if len(finite_c) else eo0[:, :3]
    offset = np.rint(base.sum(axis=0) / len(base))  # the mean, rounded to the metre
    if not np.isfinite(offset).all():
        offset = np.nan_to_num(offset)

    prob = _Problem(obs, control, prior_eo, cam_fixed, offset, ctrl_fixed, camera, gnss)
    eo = eo0.copy()
    eo[:, :3] -= offset
    X = pts0 - offset
    t = np.zeros(prob.n_border)  # the border: camera parameters, then the GNSS lever arm and strip parameters
    if camera is not None:
        t[:camera.n] = camera.start()

    ctrl_any = np.isfinite(control.sigma)
    used = active0.copy()
    blunder = np.zeros(obs.n, bool)
    point_ok = np.isfinite(X).all(axis=1)
    rays = np.bincount(obs.point_index[used], minlength=n_pt)
    if not point_ok.all():
        never = ~point_ok & (rays > 0)
        if never.any():
            names = [ids_p[j] for j in np.flatnonzero(never)]
            warnings.append(f"{len(names)} point(s) without initial coordinates left out: {', '.join(names[:10])}")
        X = np.where(np.isfinite(X), X, 0.0)
    weight_factor = np.ones((obs.n, 2))
    removed: list[dict] = []
    flagged_axes: list[tuple[int, int]] = []
    history: list[dict] = []
    total_it = 0
    converged = True
    message = ""

    def point_mask(used_now):
        rays = np.bincount(obs.point_index[used_now], minlength=n_pt)
        return _point_determined(rays, ctrl_any) & point_ok

    pt_used = _point_determined(rays, ctrl_any) & point_ok
    dropped = ~pt_used & point_ok & (rays > 0)
    if dropped.any():
        names = [ids_p[j] for j in np.flatnonzero(dropped)]
        warnings.append(f"{len(names)} point(s) with a single ray and no control are not determined and left out: "
                        + ", ".join(names[:10]) + (" ..." if len(names) > 10 else ""))
    _check_datum(prob, used & pt_used[obs.point_index], pt_used, warnings)
    determinability: list = []  # of the border unknowns, at the first linearisation (_gauss_newton)

    def adjust(label):
        nonlocal eo, X, t, total_it, converged, message
        use_obs = used & pt_used[obs.point_index]
        # the first adjustment tests the camera parameters' determinability: those the block cannot determine
        # are held and named, not estimated from noise
        determine = (cfg.determinability_tolerance, warnings, determinability) \
            if prob.n_border and label == "initial" else None
        sol = _gauss_newton(prob, eo, X, use_obs, pt_used, weight_factor, max_it, tol, history, label, cancelled, t,
                            determine)
        eo, X, t = sol["eo"], sol["X"], sol["t"]
        total_it += sol["iterations"]
        # the solution is the last adjustment's: an earlier one that did not converge (e.g. pulled by a gross
        # error that snooping then removed) is a warning
        if not converged and message:
            warnings.append(message + " (a later adjustment followed)")
        converged, message = sol["converged"], ("" if sol["converged"] else sol["message"])
        return sol

    if progress:
        progress(0.05, "bundle: adjusting")
    sol = adjust("initial")
    stats = _statistics(prob, sol, used & pt_used[obs.point_index], pt_used, weight_factor, alpha) if cfg.statistics else None

    if cfg.statistics and cfg.robust:
        for rnd in range(10):
            f_new = _robust_factor(stats["w_apriori"], cfg.robust, cfg.robust_k)
            f_new[~(used & pt_used[obs.point_index])] = 1.0
            change = np.max(np.abs(f_new - weight_factor)) if obs.n else 0.0
            weight_factor = f_new
            sol = adjust(f"robust {rnd + 1}")
            stats = _statistics(prob, sol, used & pt_used[obs.point_index], pt_used, weight_factor, alpha)
            if change < 1e-3:
                break
        reject = (weight_factor.min(axis=1) < cfg.robust_reject) & used
        for i in np.flatnonzero(reject):
            ax = int(np.argmin(weight_factor[i]))
            removed.append({"photo": ids_c[obs.photo_index[i]], "point": ids_p[obs.point_index[i]], "axis": "xy"[ax],
                            "w": float(stats["w_apriori"][i, ax]), "v_um": float(sol["v"][i, ax] * 1e3),
                            "round": 0, "by": cfg.robust})
            flagged_axes.append((int(i), ax))
        used &= ~reject
        blunder |= reject
        weight_factor[reject] = 1.0  # the others keep their robust weights in the final adjustment
        pt_used = point_mask(used)
        sol = adjust("after robust")
        stats = _statistics(prob, sol, used & pt_used[obs.point_index], pt_used, weight_factor, alpha)

    ctrl_sigma = np.where(prob.ctrl_weight > 0, control.sigma, np.nan)
    ctrl_flagged = np.zeros((n_pt, 3), bool)
    ctrl_removed_w = np.full((n_pt, 3), np.nan)
    direct_flagged = np.zeros(len(prob.direct_sigma), bool)
    direct_removed_w = np.full(len(prob.direct_sigma), np.nan)
    sigma_image_um = float(np.median(obs.sigma_mm)) * 1e3 if obs.n else None
    snoop_info: dict = {}
    test_name = "w"
    gt0 = None
    if cfg.statistics:
        gt0 = reliability.global_test(stats["sigma0"], stats["redundancy"], cfg.global_alpha, sigma_image_um)
        test_name, reason = _choose_test(cfg.snooping_test, gt0)
        snoop_info = {"test": test_name, "alpha": alpha, "reason": reason, "removed": 0,
                      "global_test_before": gt0.as_json() if gt0 else None}
    if cfg.statistics and cfg.snooping:
        n_observations = 2 * int(np.count_nonzero(used & pt_used[obs.point_index])) \
            + int(np.count_nonzero(prob.ctrl_weight[pt_used] > 0))
        cap = max(1, int(math.ceil(cfg.max_snooping_fraction * n_observations)))
        neighbours = _photo_neighbourhoods(prob)
        protected = np.zeros((n_pt, 3), bool)  # control coordinates the datum needs
        protected_direct = np.zeros(len(prob.direct_sigma), bool)  # GNSS positions the datum needs
        blocked_pt = np.zeros(n_pt, bool)  # near a removal since the redundancy numbers were computed
        blocked_cam = np.zeros(n_cam, bool)
        per_test: dict[str, int] = {}  # removals by test

        def snoop() -> tuple[bool, int, int, bool]:
            """Rounds of removals until no independent outlier is left; (stale, rounds, statistics, cap reached).

            Under "auto" each round first runs the global test on the current sigma0 (v'Pv of the last
            adjustment, no factorisation) and takes its test from it (``reliability.round_test``): a blunder that
            inflates sigma0 makes only the rounds up to its removal use tau."""
            nonlocal stats, sol, pt_used, test_name
            stale = False  # redundancy numbers from before the last removals (valid away from them)
            n_rounds, n_full, cap_reached = 0, 0, False
            while True:
                if cancelled and cancelled():
                    raise SolveError("bundle: cancelled")
                use_obs = used & pt_used[obs.point_index]
                redundancy_now = _counts(prob, use_obs, pt_used)
                redundancy_now = redundancy_now[1] - redundancy_now[0]
                sigma0_now = math.sqrt(max(sol["cost"], 0.0) / redundancy_now) if redundancy_now > 0 else float("nan")
                if cfg.snooping_test == "auto":
                    gt_now = reliability.global_test(sigma0_now, redundancy_now, cfg.global_alpha, sigma_image_um)
                    test_name = reliability.round_test(gt_now)
                crit = _critical(test_name, alpha, redundancy_now)
                w_img, w_ctl = _test_values(prob, sol, stats, use_obs, pt_used, test_name, sigma0_now)
                w_ctl[protected] = np.nan
                if not cfg.snoop_control:
                    w_ctl[:] = np.nan
                w_dir = _direct_test_values(prob, sol, stats, test_name, sigma0_now)
                w_dir[protected_direct] = np.nan
                picks = _independent_outliers(prob, w_img, w_ctl, crit, use_obs, pt_used, blocked_pt, blocked_cam,
                                              neighbours, w_dir)
                if picks and (len(removed) >= cap or n_rounds >= cfg.max_snooping_rounds):
                    cap_reached = True
                    break
                picks = picks[:cap - len(removed)]
                if not picks:
                    if stale:  # nothing left away from the removals: fresh redundancy numbers, look again
                        stats = _statistics(prob, sol, use_obs, pt_used, weight_factor, alpha)
                        n_full += 1
                        blocked_pt[:] = False
                        blocked_cam[:] = False
                        stale = False
                        continue
                    break
                n_rounds += 1
                per_test[test_name] = per_test.get(test_name, 0) + len(picks)
                for kind, idx, ax, wv in picks:
                    if kind == "image":
                        i = idx
                        removed.append({"photo": ids_c[obs.photo_index[i]], "point": ids_p[obs.point_index[i]],
                                        "axis": "xy"[ax], test_name: float(wv), "w": float(wv),
                                        "v_um": float(sol["v"][i, ax] * 1e3), "round": n_rounds, "by": "data snooping"})
                        flagged_axes.append((int(i), int(ax)))
                        _not_located(stats, removed[-1], i, ax, test_name, wv, ids_c, obs, warnings)
                        used[i] = False
                        blunder[i] = True
                        log.info("data snooping: removing %s on photo %s (%s = %.2f)", removed[-1]["point"],
                                 removed[-1]["photo"], test_name, wv)
                    elif kind == "direct":
                        k, what = prob.direct_labels[idx]
                        removed.append({"photo": ids_c[k], "point": "", "axis": what, "direct": what,
                                        test_name: float(wv), "w": float(wv), "v": float(sol["cv"].v[idx]),
                                        "round": n_rounds, "by": "data snooping"})
                        prob.direct_active[idx] = False
                        direct_flagged[idx] = True
                        direct_removed_w[idx] = wv
                        log.info("data snooping: removing %s of photo %s (%s = %.2f)", what, ids_c[k], test_name, wv)
                    else:
                        j = idx
                        removed.append({"control": ids_p[j], "photo": "", "point": ids_p[j], "axis": "XYZ"[ax],
                                        test_name: float(wv),
                                        "w": float(wv), "v_m": float(sol["pv"][j, ax]), "round": n_rounds,
                                        "by": "data snooping"})
                        prob.ctrl_weight[j, ax] = 0.0
                        ctrl_any[j, ax] = False
                        ctrl_flagged[j, ax] = True
                        ctrl_removed_w[j, ax] = wv
                        log.info("data snooping: removing control %s %s (%s = %.2f)", ids_p[j], "XYZ"[ax], test_name,
                                 wv)
                before = pt_used.copy()
                pt_used = point_mask(used)
                lost = before & ~pt_used
                if lost.any():
                    warnings.append("after removing blunders, point(s) "
                                    + ", ".join(ids_p[j] for j in np.flatnonzero(lost))
                                    + " are no longer determined and were left out")
                round_direct = [(idx, wv) for kind, idx, ax, wv in picks if kind == "direct"]
                if round_direct:
                    try:
                        _check_datum(prob, used & pt_used[obs.point_index], pt_used, [])
                    except SolveError as exc:  # keep what the datum needs
                        for idx, wv in round_direct:
                            prob.direct_active[idx] = True
                            direct_flagged[idx] = False
                            direct_removed_w[idx] = np.nan
                            protected_direct[idx] = True
                            k, what = prob.direct_labels[idx]
                            warnings.append(f"photo {ids_c[k]} {what} fails data snooping ({test_name} = {wv:.1f}) "
                                            f"but is kept: without it {exc}")
                        removed[:] = [d for d in removed if not ("direct" in d and protected_direct[
                            _direct_index(prob, ids_c, d)])]
                round_ctrl = [(idx, ax, wv) for kind, idx, ax, wv in picks if kind == "control"]
                if round_ctrl:
                    try:
                        _check_datum(prob, used & pt_used[obs.point_index], pt_used, [])
                    except SolveError as exc:  # keep the control the datum needs; say so, and test it no more
                        for j, ax, wv in round_ctrl:
                            prob.ctrl_weight[j, ax] = 1.0 / control.sigma[j, ax] ** 2
                            ctrl_any[j, ax] = True
                            ctrl_flagged[j, ax] = False
                            ctrl_removed_w[j, ax] = np.nan
                            protected[j, ax] = True
                            warnings.append(f"control {ids_p[j]} {'XYZ'[ax]} fails data snooping "
                                            f"({test_name} = {wv:.1f}) "
                                            f"but is kept: without it {exc}")
                        removed[:] = [d for d in removed if not ("control" in d and protected[
                            ids_p.index(d["control"]), "XYZ".index(d["axis"])])]
                        pt_used = point_mask(used)
                if progress:
                    progress(min(0.9, 0.1 + 0.8 * len(removed) / cap), f"bundle: data snooping, {len(removed)} removed")
                sol = adjust(f"snooping {n_rounds}")
                stale = True
            return stale, n_rounds, n_full, cap_reached

        stale, n_rounds, n_full, cap_reached = snoop()
        if stale:
            stats = _statistics(prob, sol, used & pt_used[obs.point_index], pt_used, weight_factor, alpha)
            n_full += 1
        if cap_reached:
            use_obs = used & pt_used[obs.point_index]
            w_img, w_ctl = _test_values(prob, sol, stats, use_obs, pt_used, test_name, stats["sigma0"])
            crit = _critical(test_name, alpha, stats["redundancy"])
            w_dir = _direct_test_values(prob, sol, stats, test_name, stats["sigma0"])
            left = int(np.count_nonzero(np.nan_to_num(np.abs(w_img)).max(axis=1) > crit)) \
                + int(np.count_nonzero(np.nan_to_num(np.abs(w_ctl)) > crit)) \
                + int(np.count_nonzero(np.nan_to_num(np.abs(w_dir)) > crit))
            warnings.append(f"data snooping stopped at its cap: {len(removed)} observations removed (at most "
                            f"{cfg.max_snooping_fraction:.0%} of {n_observations} observations, or "
                            f"{cfg.max_snooping_rounds} rounds); {left} still exceed the critical value -- check "
                            "the a-priori sigmas (global test) and the measurements")
        snoop_info.update({"removed": len(removed), "rounds": n_rounds, "statistics_computed": n_full + 1,
                           "cap": cap, "cap_reached": cap_reached, "removed_by_test": per_test})
        if cfg.snooping_test == "auto" and gt0 is not None:
            gt1 = reliability.global_test(stats["sigma0"], stats["redundancy"], cfg.global_alpha, sigma_image_um)
            test_name = reliability.round_test(gt1)
            snoop_info["test"] = test_name
            snoop_info["reason"] = _auto_reason(gt0, gt1, per_test)
    if cfg.statistics:
        snoop_info["critical"] = _critical(test_name, alpha, stats["redundancy"])

    # -- final figures ------------------------------------------------------------
    use_obs = used & pt_used[obs.point_index]
    v = np.where(pt_used[obs.point_index][:, None], sol["v"], np.nan)  # residuals at the final eo, X
    pv = sol["pv"]
    n_unknown, n_observation = _counts(prob, use_obs, pt_used)
    redundancy = n_observation - n_unknown
    control_w = control_mdb = global_test = direct_r = direct_w = direct_mdb = None
    if stats is not None:
        sigma0 = stats["sigma0"]
        r, mdb = stats["r"], stats["mdb"]
        w, control_w = _test_values(prob, sol, stats, use_obs, pt_used, test_name, sigma0)
        control_w = np.where(ctrl_flagged, ctrl_removed_w, control_w)
        cam_cov = stats["Qcc"] * sigma0 ** 2
        point_cov = stats["Qpp"] * sigma0 ** 2
        control_r = stats["control_r"]
        control_mdb = reliability.minimal_detectable_blunder(np.nan_to_num(ctrl_sigma), np.nan_to_num(control_r),
                                                             alpha)
        control_mdb[~np.isfinite(control_r)] = np.nan
        global_test = reliability.global_test(sigma0, int(redundancy), cfg.global_alpha, sigma_image_um)
        if global_test is not None and not global_test.passed:
            warnings.append(global_test.line())
        if prob.direct is not None:
            direct_r = stats["direct_r"]
            direct_w = np.where(direct_flagged, direct_removed_w,
                                _direct_test_values(prob, sol, stats, test_name, sigma0))
            direct_mdb = reliability.minimal_detectable_blunder(prob.direct_sigma, np.nan_to_num(direct_r), alpha)
            direct_mdb[~np.isfinite(direct_r)] = np.nan
    else:
        vtpv = sol["cost"]  # v'Pv at the solution (no robust factors without statistics)
        sigma0 = math.sqrt(vtpv / redundancy) if redundancy > 0 else float("nan")
        r = np.empty((obs.n, 2))
        r.fill(np.nan)
        w = mdb = r
        cam_cov = point_cov = None
        control_r = np.empty((n_pt, 3))
        control_r.fill(np.nan)
    border_cov = None
    if prob.n_border and stats is not None:
        border_cov = stats["Qtt"] * sigma0 ** 2
    eo_out = eo.copy()
    eo_out[:, :3] += offset
    eo_out[:, 3:] = (eo_out[:, 3:] + np.pi) % (2 * np.pi) - np.pi
    X_out = np.where(pt_used[:, None], X + offset, np.nan)
    control_v = np.where(prob.ctrl_weight > 0, pv, np.where(prob.ctrl_fixed, 0.0, np.nan))
    control_v = np.where(pt_used[:, None], control_v, np.nan)
    counts = {
        "photos": n_cam, "points": int(np.count_nonzero(pt_used)), "unknowns": n_unknown,
        "observations": n_observation, "image_observations": int(np.count_nonzero(use_obs)) * 2,
        "control_observations": int(np.count_nonzero(prob.ctrl_weight[pt_used] > 0)),
        "prior_eo_observations": int(np.count_nonzero(prob.direct_active)),
        "images_per_photo": dict(zip(ids_c, np.bincount(obs.photo_index[use_obs], minlength=n_cam).tolist())),
        "removed": len(removed), "iterations": total_it,
    }
    return BundleResult(eo_out, X_out, pt_used, float(sigma0), int(redundancy), total_it, converged,
                        message or ("converged" if converged else "not converged"), v, r, w, mdb, use_obs, blunder,
                        flagged_axes, removed, cam_cov, point_cov, control_v, control_r, counts, history, warnings,
                        time.perf_counter() - t0, weight_factor if cfg.robust else None, ctrl_sigma, control_w,
                        control_mdb, ctrl_flagged, global_test, snoop_info, border_t=t, border_cov=border_cov,
                        border_keep=prob.border_keep.copy(), border_determinability=determinability,
                        border_names=list(prob.border_names),
                        direct=_direct_result(prob, sol, direct_r, direct_w, direct_mdb, direct_flagged))


def _choose_test(requested: str, gt) -> tuple[str, str]:
    """The snooping test ("w" or "tau") and why: the config's choice, or ("auto") by the global test.

    "auto" with a rejecting global test starts with the tau-test; ``bundle_adjust`` then looks at the
    global test again once the gross errors are out (a few blunders alone make it reject).
    """
    if gt is None:
        return ("tau" if requested == "tau" else "w"), "no redundancy for a global test"
    state = (f"the global test {'accepts' if gt.passed else 'rejects'} the a-priori sigma (sigma0 {gt.sigma0:.3f}"
             + (f", the data suggest an image sigma of {gt.suggested_sigma_image_um:.2f} um" if not gt.passed
                and gt.suggested_sigma_image_um else "") + ")")
    if requested == "w":
        extra = "" if gt.passed else ("; with a wrong a-priori sigma the w-test removes sound observations (or "
                                      "misses blunders)")
        return "w", f"Baarda's w-test with the a-priori sigma, as requested; {state}{extra}"
    if requested == "tau":
        return "tau", f"Pope's tau-test with the estimated sigma0, as requested; {state}"
    if gt.passed:
        return "w", f"{state}: Baarda's w-test with the a-priori sigma"
    if reliability.round_test(gt) == "w":
        return "w", f"{state}: {reliability.PESSIMISTIC_SIGMA0}"
    return "tau", f"{state}: Pope's tau-test with the estimated sigma0"


def _auto_reason(gt0, gt1, per_test: dict) -> str:
    """Why "auto" snooping used the tests it used: the global test before, the removals by test, and after."""
    before = (f"the global test, re-run every round, {'accepts' if gt0.passed else 'rejects'} the a-priori sigma "
              f"before snooping (sigma0 {gt0.sigma0:.3f})")
    after = None
    if gt1 is not None:
        after = f"sigma0 {gt1.sigma0:.3f}" + (f", the data suggest an image sigma of {gt1.suggested_sigma_image_um:.2f} "
                                             "um" if gt1.suggested_sigma_image_um and not gt1.passed else "")
    return reliability.auto_snooping_reason(
        before, per_test, "Pope's tau-test with the estimated sigma0 while it rejected it as too optimistic", gt1, "it",
        after, "Pope's tau-test with the estimated sigma0")


def _critical(test: str, alpha: float, redundancy: int) -> float:
    return reliability.tau_critical_value(alpha, redundancy) if test == "tau" else reliability.critical_value(alpha)


def _test_values(prob: "_Problem", sol: dict, stats: dict, use_obs, pt_used, test: str, sigma0: float):
    """Test statistics of the image coordinates (n, 2) and of the weighted control coordinates (n_pt, 3).

    The residuals are the solution's, the redundancy numbers those of the last statistics (during
    snooping they may predate the last removals; they are used only away from them). w = v / (sigma
    sqrt(r)) with the a-priori sigma; tau = w / sigma0.
    """
    weight = sol["weight"]
    sig_eff = np.where(weight > 0, 1.0 / np.sqrt(np.where(weight > 0, weight, 1.0)), np.nan)
    w_img = reliability.standardised_residuals(sol["v"], sig_eff, np.nan_to_num(stats["r"]))
    w_img[~use_obs] = np.nan
    weighted = (prob.ctrl_weight > 0) & pt_used[:, None]
    sig_c = np.where(weighted, prob.control.sigma, 1.0)
    w_ctl = reliability.standardised_residuals(np.where(weighted, sol["pv"], 0.0), sig_c,
                                               np.nan_to_num(np.where(weighted, stats["control_r"], 0.0)))
    w_ctl[~weighted] = np.nan
    if test == "tau":
        w_img, w_ctl = w_img / sigma0, w_ctl / sigma0
    return w_img, w_ctl


def _direct_test_values(prob: "_Problem", sol: dict, stats: dict, test: str, sigma0: float) -> np.ndarray:
    """Test statistics (R,) of the direct observations of the orientation (nan: removed or none)."""
    if prob.direct is None or sol.get("cv") is None:
        return np.zeros(0)
    r = np.nan_to_num(stats.get("direct_r", np.zeros(len(prob.direct_sigma))))
    w = reliability.standardised_residuals(sol["cv"].v, prob.direct_sigma, r)
    w = np.where(prob.direct_active, w, np.nan)
    return w / sigma0 if test == "tau" else w


def _direct_index(prob: "_Problem", ids_c: list[str], removal: dict) -> int:
    return next(i for i, (k, what) in enumerate(prob.direct_labels)
                if ids_c[k] == removal["photo"] and what == removal["direct"])


def _direct_result(prob: "_Problem", sol: dict, r, w, mdb, flagged) -> Optional[dict]:
    if prob.direct is None:
        return None
    n = len(prob.direct_sigma)
    nan = np.full(n, np.nan)
    return {"photo": prob.direct_photo.copy(), "label": [what for _, what in prob.direct_labels],
            "v": sol["cv"].v.copy(), "sigma": prob.direct_sigma.copy(), "r": nan if r is None else r,
            "w": nan if w is None else w, "mdb": nan if mdb is None else mdb, "flagged": flagged.copy()}


def _photo_neighbourhoods(prob: "_Problem"):
    """(n_cam, n_cam) CSR: photo l is in the neighbourhood of photo k when they share a point (k with itself)."""
    st = prob.st
    return sp.csr_array((np.ones(len(st.block_row)), (st.block_row, st.block_col)), shape=(prob.n_cam, prob.n_cam))


def _independent_outliers(prob: "_Problem", w_img, w_ctl, critical, use_obs, pt_used, blocked_pt, blocked_cam,
                          neighbours, w_dir=None) -> list[tuple[str, int, int, float]]:
    """The outliers of one snooping round: image points and control coordinates above ``critical``, the
    largest first, each taken only if it shares no point and no photo's neighbourhood with one taken before
    (in this round or since the redundancy numbers were computed: ``blocked_pt``/``blocked_cam``, updated).
    A statistic that has to wait (its point or its photo's neighbourhood is taken) makes its point and its
    photo's neighbourhood wait too: a smaller statistic it may have inflated is never removed in its place.

    Image point, control coordinate and direct observation of a photo (``w_dir``: GNSS/INS) compete on
    equal terms: of a point's observations only the largest statistic is removed, and a photo's direct
    observation blocks the photo's neighbourhood. Returns (kind "image"|"control"|"direct", index, axis,
    statistic).
    """
    a_img = np.abs(np.nan_to_num(w_img))
    ax_img = np.argmax(a_img, axis=1)
    s_img = a_img[np.arange(len(a_img)), ax_img] if len(a_img) else np.zeros(0)
    cand_i = np.flatnonzero((s_img > critical) & use_obs)
    a_ctl = np.abs(np.nan_to_num(w_ctl))
    cand_c = np.argwhere(a_ctl > critical)
    a_dir = np.abs(np.nan_to_num(w_dir)) if w_dir is not None else np.zeros(0)
    cand_d = np.flatnonzero(a_dir > critical)
    if not len(cand_i) and not len(cand_c) and not len(cand_d):
        return []
    kinds = np.concatenate([np.zeros(len(cand_i), int), np.ones(len(cand_c), int), np.full(len(cand_d), 2)])
    scores = np.concatenate([s_img[cand_i], a_ctl[cand_c[:, 0], cand_c[:, 1]] if len(cand_c) else np.zeros(0),
                             a_dir[cand_d]])
    order = np.argsort(-scores, kind="stable")
    indptr, indices = neighbours.indptr, neighbours.indices
    picks = []
    for o in order:
        if kinds[o] == 0:
            i = int(cand_i[o])
            j, k = int(prob.pt[i]), int(prob.cam[i])
            if blocked_pt[j] or blocked_cam[k]:
                # this statistic waits for a later round, and so does everything it may have inflated: the
                # point's smaller statistics and those of its photo's neighbourhood
                blocked_pt[j] = True
                blocked_cam[indices[indptr[k]:indptr[k + 1]]] = True
                continue
            photos = [k]
            picks.append(("image", i, int(ax_img[i]), float(w_img[i, ax_img[i]])))
        elif kinds[o] == 2:
            d = int(cand_d[o - len(cand_i) - len(cand_c)])
            k = int(prob.direct_photo[d])
            if blocked_cam[k]:
                continue
            picks.append(("direct", d, 0, float(w_dir[d])))
            blocked_cam[indices[indptr[k]:indptr[k + 1]]] = True
            continue
        else:
            j, a = (int(x) for x in cand_c[o - len(cand_i)])
            photos = np.unique(prob.cam[(prob.pt == j) & use_obs]).tolist()
            if blocked_pt[j] or blocked_cam[photos].any():
                blocked_pt[j] = True
                continue
            picks.append(("control", j, a, float(w_ctl[j, a])))
        blocked_pt[j] = True
        for k in photos:
            blocked_cam[indices[indptr[k]:indptr[k + 1]]] = True
    return picks


WAVE_REFINE_MIN_PHOTOS = 12  # automatic start: more photos than this are adjusted together after each wave
WAVE_REFINE_ITERATIONS = 3


def _wave_refiner(obs: ImageObservations, control: ControlObservations):
    """``refine(started, eo, pts)`` for ``automatic_start``: a few Gauss-Newton iterations of the bundle
    of the photos started so far and the points they determine (statistics off), in place; where that
    sub-problem cannot be adjusted yet (datum, points behind photos) the wave's values stay."""
    cam, pt = obs.photo_index, obs.point_index
    ctrl_any = np.isfinite(control.sigma)
    cfg = BundleConfig(statistics=False, snooping=False, max_iterations=WAVE_REFINE_ITERATIONS, tolerance=1e-6,
                       blas_threads=None)

    def refine(started: np.ndarray, eo: np.ndarray, pts: np.ndarray) -> None:
        m = started[cam] & np.isfinite(pts[pt]).all(axis=1)
        rays = np.bincount(pt[m], minlength=len(pts))
        m &= _point_determined(rays, ctrl_any)[pt]
        photos = np.flatnonzero(np.bincount(cam[m], minlength=len(eo)) > 0)
        points = np.flatnonzero(np.bincount(pt[m], minlength=len(pts)) > 0)
        if len(photos) < 2:
            return
        cmap = np.full(len(eo), -1)
        cmap[photos] = np.arange(len(photos))
        pmap = np.full(len(pts), -1)
        pmap[points] = np.arange(len(points))
        sub = ImageObservations([obs.photo_ids[k] for k in photos], [obs.point_ids[j] for j in points],
                                cmap[cam[m]], pmap[pt[m]], obs.xy_mm[m], obs.sigma_mm[m], np.ones(int(m.sum()), bool),
                                obs.focal_mm[photos])
        sub_control = ControlObservations(control.xyz[points], control.sigma[points])
        try:
            res = _bundle_adjust(sub, eo[photos], pts[points], sub_control, cfg, None, None, 0.001, None, None)
        except (SolveError, SingularSystem, np.linalg.LinAlgError) as exc:
            log.debug("automatic start: wave not refined (%s)", exc)
            return
        eo[photos] = res.eo
        ok = np.isfinite(res.points).all(axis=1)
        pts[points[ok]] = res.points[ok]

    return refine


def _counts(prob: _Problem, use_obs: np.ndarray, pt_used: np.ndarray) -> tuple[int, int]:
    n_unknown = prob.cam_fixed.size - np.count_nonzero(prob.cam_fixed) + 3 * np.count_nonzero(pt_used) \
        - np.count_nonzero(prob.ctrl_fixed[pt_used]) + np.count_nonzero(prob.border_keep)
    n_observation = 2 * np.count_nonzero(use_obs) + np.count_nonzero(prob.ctrl_weight[pt_used] > 0) \
        + np.count_nonzero(prob.direct_active)
    return n_unknown, n_observation


def _components(rows: np.ndarray, cols: np.ndarray, n: int) -> np.ndarray:
    """Connected-component label (n,) of a symmetric graph given by its edges: the smallest node reachable."""
    if n <= 64:
        adjacency = np.zeros((n, n))
        adjacency[rows, cols] = 1.0
        return _dense_components(adjacency)
    g = sp.csr_array((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    return csgraph.connected_components(g, directed=False)[1]


def _dense_components(adjacency: np.ndarray) -> np.ndarray:
    """Component labels from a symmetric (n, n) adjacency (> 0: edge): boolean reachability by repeated
    squaring (a few tiny products), each node labelled with the smallest node it reaches."""
    n = len(adjacency)
    if n > 64:
        raise ValueError("dense components are for at most 64 nodes")
    # (I + A)^m > 0 for m >= n - 1 is reachability; unthresholded, its entries stay below n^m < 1e231
    reach = (adjacency > 0).astype(float)
    reach.flat[:: n + 1] = 1.0
    for _ in range(max(1, int(n - 1).bit_length())):
        reach = reach @ reach
    return (reach > 0).argmax(axis=1)


def _check_datum(prob: _Problem, use_obs: np.ndarray, pt_used: np.ndarray, warnings: list[str]) -> None:
    """Name photos that are not connected to enough datum information (before any solving)."""
    obs = prob.obs
    n_cam, n_pt = prob.n_cam, prob.n_pt
    cam, pt = prob.cam[use_obs], prob.pt[use_obs]
    no_obs = np.bincount(cam, minlength=n_cam) == 0
    if no_obs.any():
        bad = [obs.photo_ids[k] for k in np.flatnonzero(no_obs)]
        raise SolveError("bundle: datum defect: photo(s) " + ", ".join(bad) + " have no usable measurements", bad)
    # components of the photo graph (photos sharing a used point): each needs its own datum
    if prob.small is not None:
        cam_label = _dense_components(prob.small.photo_adjacency(use_obs))
    else:
        st = prob.st
        if use_obs.all():  # the pattern of S is that graph
            rows, cols = st.block_row, st.block_col
        else:
            both = use_obs[st.pair_first] & use_obs[st.pair_second]
            rows, cols = prob.cam[st.pair_first[both]], prob.cam[st.pair_second[both]]
        cam_label = _components(rows, cols, n_cam)
    # per component (labelled by one of its photos): held photos, photos with prior EO, control points
    pt_label = np.full(n_pt, -1)
    pt_label[pt] = cam_label[cam]
    ctrl = (prob.ctrl_weight > 0) | prob.ctrl_fixed
    in_comp = pt_used & (pt_label >= 0)
    lab = pt_label[in_comp]
    n_xy = np.bincount(lab, weights=ctrl[in_comp, 0] & ctrl[in_comp, 1], minlength=n_cam)
    n_z = np.bincount(lab, weights=ctrl[in_comp, 2], minlength=n_cam)
    ok = (n_xy >= 2) & (n_z >= 3)
    if prob.cam_fixed.any() or prob.direct is not None:
        held = np.bincount(cam_label, weights=prob.cam_fixed.all(axis=1), minlength=n_cam)
        positioned = np.zeros(n_cam, bool)  # photos with an observed projection centre
        is_position = np.array([label.split()[0] in ("X0", "Y0", "Z0") for _, label in prob.direct_labels], bool)
        positioned[prob.direct_photo[is_position & prob.direct_active]] = True
        prior_any = np.bincount(cam_label, weights=positioned, minlength=n_cam)
        ok |= (held > 0) | (prior_any >= 3) | (held + prior_any >= 2)
    bad = ~ok & (np.bincount(cam_label, minlength=n_cam) > 0)
    if bad.any():
        c = int(np.argmax(bad))  # the first component, in the order of the labels
        names = [obs.photo_ids[k] for k in np.flatnonzero(cam_label == c)]
        raise SolveError(
            f"bundle: datum defect: photo(s) {', '.join(names)} are connected to {int(n_xy[c])} planimetric and "
            f"{int(n_z[c])} height control point(s); at least 2 and 3 are needed (or hold a photo / give prior "
            "orientation)", names)


def _prepared_system(prob: _Problem, use_obs, pt_used, weight_factor):
    """The linear system of one adjustment with its weights set: (system, weight (n, 2), its square root, held
    point coordinates (n_pt, 3))."""
    system = prob.system()
    weight = np.where(use_obs[:, None], weight_factor / prob.sigma ** 2, 0.0)
    sqrt_weight = np.sqrt(weight)
    pt_fixed = prob.ctrl_fixed | ~pt_used[:, None]
    # columns of held parameters are zeroed and their diagonal set to 1: their corrections are 0
    if prob.cam_fixed.any():
        keep = np.concatenate([~prob.cam_fixed[prob.cam], ~pt_fixed[prob.pt]], axis=1)
        keep = None if keep.all() else keep.astype(float)[:, None, :]
    elif pt_fixed.any():
        keep = np.ones((len(prob.cam), 1, 9))
        keep[:, 0, 6:] = ~pt_fixed[prob.pt]
    else:
        keep = None
    ctrl_w_eff = np.where(pt_fixed, 1.0, np.where(pt_used[:, None], prob.ctrl_weight, 0.0))
    cam_w_eff = prob.cam_fixed.astype(float)
    if system is prob.small:  # zero direct weights are left out
        system.prepare(sqrt_weight, keep, ctrl_w_eff if ctrl_w_eff.any() else None,
                       cam_w_eff if cam_w_eff.any() else None)
    elif prob.bordered:
        system.prepare(sqrt_weight, keep, ctrl_w_eff, cam_w_eff, prob.border_keep)
    else:
        system.prepare(sqrt_weight, keep, ctrl_w_eff, cam_w_eff)
    return system, weight, sqrt_weight, pt_fixed


def _linearise(prob: _Problem, system, rows, v, pv, direct: Optional[DirectRows]) -> None:
    """Give the system the rows of one linearisation (with camera unknowns: the rows and the border partials;
    the direct observations of the orientation, if any)."""
    if prob.camera is not None:
        J, A_t = rows
        system.linearise(J, v, pv, None, A_t, direct)
    elif prob.bordered:
        system.linearise(rows, v, pv, None, None, direct)
    else:
        system.linearise(rows, v, pv, None)


def _gauss_newton(prob: _Problem, eo, X, use_obs, pt_used, weight_factor, max_it, tol, history, label,
                  cancelled=None, t=None, determine=None) -> dict:
    """Iterate to convergence; Levenberg-Marquardt damping only when a Gauss-Newton step fails.

    Converged when the relative decrease of v'Pv falls below ``tol`` or the largest correction below 1e-12.
    ``t``: the border unknowns (camera parameters), if any; ``determine`` (tolerance, warnings, list to fill):
    test their determinability at the first linearisation (``_determinability``).
    """
    system, weight, sqrt_weight, pt_fixed = _prepared_system(prob, use_obs, pt_used, weight_factor)
    bordered = prob.bordered
    t = np.zeros(prob.n_border) if t is None else t
    ctrl_w_cost = np.where(pt_used[:, None], prob.ctrl_weight, 0.0)
    direct = prob.has_ctrl_weight or prob.direct is not None
    all_used = bool(use_obs.all())

    def evaluate(eo_, X_, t_):
        """Residuals, the partials there (a function: computed only if they are needed), v'Pv (inf: invalid)."""
        v, depth, jacobian = prob.residuals(eo_, X_, t_) if prob.camera is not None else prob.residuals(eo_, X_)
        pv, cv = prob.direct_residuals(eo_, X_, t_)
        vw = v * sqrt_weight
        c = float(np.vdot(vw, vw))
        if direct:
            pv = np.where(pt_used[:, None], pv, 0.0)
            c += float(np.vdot(ctrl_w_cost * pv, pv))
            if cv is not None:
                c += float(np.vdot(cv.weight * cv.v, cv.v))
        if not math.isfinite(c) or ((depth if all_used else depth[use_obs]) >= 0).any():
            c = float("inf")
        return v, jacobian, pv, cv, c

    v, jacobian, pv, cv, cost = evaluate(eo, X, t)
    if not np.isfinite(cost):
        behind = np.flatnonzero(prob.jacobian(eo, X)[2] >= 0)
        where = sorted({prob.obs.photo_ids[prob.cam[i]] for i in behind})[:10]
        raise SolveError("bundle: initial values put points behind photo(s) " + ", ".join(where), where)
    lam = 0.0
    converged = False
    message = ""
    rel = float("nan")
    rel_before = 0.0
    it = 0
    for it in range(1, max_it + 1):
        if cancelled and cancelled():
            raise SolveError("bundle: cancelled")
        _linearise(prob, system, jacobian(), v, np.where(pt_fixed, 0.0, pv) if direct else None, cv)
        if determine is not None and it == 1:
            try:
                determine[2][:] = _determinability(prob, system, determine[0], determine[1])
            except SingularSystem as exc:
                raise _datum_error(prob, exc) from None
        accepted = False
        dt = t
        for _ in range(12):
            try:
                if bordered:
                    dc, dp, dt = system.solve(lam)
                else:
                    dc, dp = system.solve(lam)
            except SingularBorder as exc:
                raise _border_error(prob, exc) from None
            except SingularSystem as exc:
                if lam == 0.0 and exc.parameters:
                    raise _datum_error(prob, exc) from None
                lam = 1e-4 if lam == 0 else lam * 10
                continue
            eo_n = eo + dc.reshape(-1, 6)
            X_n = X + dp
            t_n = t + dt if bordered else t
            v_n, jacobian_n, pv_n, cv_n, cost_n = evaluate(eo_n, X_n, t_n)
            if cost_n <= cost * (1 + 1e-12) + 1e-300:
                accepted = True
                break
            lam = 1e-4 if lam == 0 else lam * 10
        if not accepted:
            message = f"{label}: no step reduces v'Pv (Levenberg-Marquardt damping {lam:g}); the adjustment diverges"
            break
        rel = (cost - cost_n) / max(cost_n, 1e-300)
        step = max(float(np.abs(dc).max()) if dc.size else 0.0, float(np.abs(dp).max()) if dp.size else 0.0)
        if bordered and dt.size:
            step = max(step, float(np.abs(dt).max()))
        eo, X, t, v, jacobian, pv, cv, cost = eo_n, X_n, t_n, v_n, jacobian_n, pv_n, cv_n, cost_n
        history.append({"stage": label, "iteration": it, "vtpv": cost, "relative_change": rel, "max_step": step,
                        "damping": lam})
        lam = 0.0 if lam <= 1e-3 else lam / 10
        # Gauss-Newton converges at least linearly near the solution: at the rate of the last two
        # steps the next one would lower v'Pv by about rel * (rel / rel_before); stop when even that,
        # with a margin of NEXT_STEP_MARGIN, is below the tolerance (saves the step that changes nothing)
        predicted = rel * min(1.0, rel / rel_before) if rel_before > 0 else float("inf")
        rel_before = rel
        if rel < tol or step < 1e-12 or predicted < tol * NEXT_STEP_MARGIN:
            converged = True
            break
    else:
        message = f"{label}: not converged in {max_it} iterations (last relative change of v'Pv {rel:.2e})"
    return {"eo": eo, "X": X, "t": t, "v": v, "jacobian": jacobian, "pv": pv, "cv": cv,
            "cost": cost, "iterations": it, "converged": converged, "message": message, "weight": weight}


def _border_error(prob: _Problem, exc: SingularBorder) -> SolveError:
    names = prob.camera.names() if prob.camera is not None else []
    bad = ", ".join(names[i] for i in exc.border if i < len(names)) or "the camera parameters"
    return SolveError(f"bundle: self-calibration: {bad} not determined by this block (singular); estimate fewer "
                      "camera parameters or add control / convergent photos")


def _bordered_normal(prob: _Problem, sol: dict, use_obs, pt_used, weight_factor):
    """The bordered system linearised at the solution ``sol`` and solved once: (system, weight, its square root,
    held point coordinates, rows J, border partials A_t, (factor of S, V^-1, BorderSolution))."""
    system, weight, sqrt_weight, pt_fixed = _prepared_system(prob, use_obs, pt_used, weight_factor)
    rows = sol["jacobian"]()
    J, A_t = rows if prob.camera is not None else (rows, None)
    system.linearise(J, sol["v"], np.zeros((prob.n_pt, 3)), None, A_t, sol.get("cv"))
    try:
        *_, solved = system.solve_full(0.0)
    except SingularBorder as exc:
        raise _border_error(prob, exc) from None
    except SingularSystem as exc:
        raise _datum_error(prob, exc) from None
    return system, weight, sqrt_weight, pt_fixed, J, A_t, solved


def _determinability(prob: _Problem, system: BorderedSystem, tolerance: float, warnings: list[str]) -> list:
    """Determinability of the border unknowns (camera, GNSS parameters) at the first linearisation
    (``core.calibration_tests``): each one's information left after the orientations, the points and the
    parameters before it; those below ``tolerance`` are held at their given values from now on
    (``prob.border_keep``, the system) and named in a warning. Returns the Determinability list."""
    D, C_diagonal = system.border_information()
    names = prob.border_names
    det = determinability_reduced(names, D, C_diagonal, tolerance)
    held = np.array([not d.determinable for d in det], bool)
    for d in det:
        if not d.determinable:
            warnings.append(f"{'self-calibration' if ':' in d.name else 'GNSS'}: {d.line()}; held at its given "
                            "value")
    if held.any():
        prob.border_keep &= ~held
        system.hold(held)
    return det


def _datum_error(prob: _Problem, exc: SingularSystem) -> SolveError:
    bad = sorted({prob.obs.photo_ids[k] for k, _ in exc.parameters})
    elems = ", ".join(f"{prob.obs.photo_ids[k]}:{EO_NAMES[e]}" for k, e in exc.parameters[:12])
    return SolveError(f"bundle: datum defect or singular geometry: the orientation of photo(s) {', '.join(bad)} "
                      f"is not determined ({elems}); add control or check the measurements", bad)


def _statistics(prob: _Problem, sol: dict, use_obs, pt_used, weight_factor, alpha) -> dict:
    """Cofactors, sigma0, redundancy numbers, standardised residuals and MDBs at the solution."""
    st = prob.st
    weight = sol["weight"]
    pt_fixed = prob.ctrl_fixed | ~pt_used[:, None]
    A_t = border = None
    if prob.bordered:
        system, _, _, _, J, A_t, (factor, Vinv, border) = _bordered_normal(prob, sol, use_obs, pt_used, weight_factor)
        nb = system.nb
        if A_t is not None:
            A_t = A_t * prob.border_keep
    else:
        J = sol["jacobian"]()  # the partials at the solution
    Ac = J[:, :, :6] * (~prob.cam_fixed).astype(float)[prob.cam][:, None, :]
    Ap = J[:, :, 6:] * (~pt_fixed).astype(float)[prob.pt][:, None, :]
    if border is None:
        ctrl_w_eff = np.where(pt_fixed, 1.0, np.where(pt_used[:, None], prob.ctrl_weight, 0.0))
        cam_w_eff = prob.cam_fixed.astype(float)
        nb = normal_blocks(st, Ac, Ap, weight, sol["v"], ctrl_w_eff, np.zeros_like(ctrl_w_eff), cam_w_eff,
                           np.zeros_like(cam_w_eff))
        try:
            blocks, _, Vinv, _ = reduced_system(st, nb, 0.0)
            factor = Factor(st, blocks)
        except SingularSystem as exc:
            raise _datum_error(prob, exc) from None
    cov = covariance_blocks(st, factor, nb, Vinv, border)
    Qcc, Qpp = cov.cam.copy(), cov.point.copy()
    # fixed parameters: no variance
    cf = prob.cam_fixed
    Qcc = Qcc * (~cf)[:, :, None] * (~cf)[:, None, :]
    Qpp = Qpp * (~pt_fixed)[:, :, None] * (~pt_fixed)[:, None, :]
    q_obs = observation_cofactor(st, Ac, Ap, cov, A_t)
    n_unknown, n_observation = _counts(prob, use_obs, pt_used)
    redundancy = n_observation - n_unknown
    v = sol["v"]
    vtpv = float(np.sum(weight * v * v) + np.sum(np.where(pt_used[:, None], prob.ctrl_weight, 0) * sol["pv"] ** 2)
                 + (np.sum(sol["cv"].weight * sol["cv"].v ** 2) if sol["cv"] is not None else 0.0))
    sigma0 = math.sqrt(vtpv / redundancy) if redundancy > 0 else float("nan")
    r = np.where(use_obs[:, None], 1.0 - weight * q_obs, np.nan)
    r = np.where(np.isfinite(r), np.clip(r, 0.0, 1.0), np.nan)
    # effective sigma of each coordinate (robust factors change the weight)
    sig_eff = np.where(weight > 0, 1.0 / np.sqrt(np.where(weight > 0, weight, 1.0)), np.nan)
    w_apriori = reliability.standardised_residuals(v, sig_eff, np.nan_to_num(r))
    w_apriori[~use_obs] = np.nan
    mdb = reliability.minimal_detectable_blunder(prob.sigma, np.nan_to_num(r), alpha)
    mdb[~use_obs] = np.nan
    qp_diag = np.einsum("pii->pi", Qpp)
    control_r = np.where((prob.ctrl_weight > 0) & pt_used[:, None], 1.0 - prob.ctrl_weight * qp_diag, np.nan)
    out = {"Qcc": Qcc, "Qpp": Qpp, "r": r, "w_apriori": w_apriori, "mdb": mdb, "sigma0": sigma0,
           "redundancy": redundancy, "control_r": control_r,
           "cross": (st, Ac, Ap, cov, A_t, weight, q_obs, use_obs)}  # for the w-tests' correlations (snooping)
    if border is not None:
        keep = prob.border_keep
        out["Qtt"] = cov.border * keep[:, None] * keep[None, :]
    if sol["cv"] is not None:  # the direct observations of the orientation: redundancy numbers
        rows = dataclasses.replace(sol["cv"], at=sol["cv"].at * prob.border_keep)
        q = direct_cofactor(cov, rows)
        out["direct_r"] = np.where(prob.direct_active, np.clip(1.0 - prob.direct_weight * q, 0.0, 1.0), np.nan)
    return out


def _not_located(stats, entry: dict, i: int, axis: int, test: str, w: float, ids_c, obs, warnings) -> None:
    """An image coordinate snooping removes whose test cannot be told from another image's of its point
    (|rho| >= reliability.INSEPARABLE_RHO: two rays of a point, its y-parallax): the error is detected, not
    located. The entry and a warning name the images to check; the removal stands (one of them has to go, and
    the point is then left out if it is no longer determined)."""
    tied = [(o, b, rho) for o, b, rho in w_test_correlations(stats, i, axis) if abs(rho) >= reliability.INSEPARABLE_RHO]
    if not tied:
        return
    entry["not_located"] = [{"photo": ids_c[obs.photo_index[o]], "axis": "xy"[b], "rho": rho} for o, b, rho in tied]
    others = ", ".join(f"{'xy'[b]} on photo {ids_c[obs.photo_index[o]]} ({rho:+.2f})" for o, b, rho in tied[:4])
    warnings.append(f"point {entry['point']}: the error in {'xy'[axis]} found on photo {entry['photo']} ({test} = "
                    f"{w:.1f}) is not located: its test is correlated with {others}, so the data cannot tell which "
                    f"image is wrong; removed on photo {entry['photo']} -- check every one of them")


def w_test_correlations(stats: dict, i: int, axis: int) -> list[tuple[int, int, float]]:
    """The correlation of the w-test of coordinate ``axis`` of image observation ``i`` with the w-tests of
    every other coordinate of its point's images (the same image's other axis included): (observation,
    axis, rho), |rho| largest first. rho = Qvv_ab / sqrt(Qvv_aa Qvv_bb), Qvv = P^-1 - A Q_xx A^T. |rho| near 1:
    the error is detected but the two cannot be told apart (two rays of a point, its y-parallax)."""
    st, Ac, Ap, cov, A_t, weight, q_obs, use_obs = stats["cross"]
    partners, q = observation_cross_cofactors(st, Ac, Ap, cov, i, A_t)
    with np.errstate(divide="ignore", invalid="ignore"):
        qvv_own = 1.0 / weight[i, axis] - q_obs[i, axis]
        qvv_other = np.where(weight[partners] > 0, 1.0 / np.where(weight[partners] > 0, weight[partners], 1.0)
                             - q_obs[partners], np.nan)  # (m, 2)
        rho = -q[:, axis, :] / np.sqrt(qvv_own * qvv_other)  # off-diagonal: Qvv_ab = -(A Q A^T)_ab
    out = []
    for m_, o in enumerate(partners):
        for b in range(2):
            if (o == i and b == axis) or not use_obs[o] or not np.isfinite(rho[m_, b]):
                continue
            out.append((int(o), b, float(rho[m_, b])))
    return sorted(out, key=lambda t: -abs(t[2]))


def correlations(cov: np.ndarray, names: tuple[str, ...], limit: float = CORRELATION_LIMIT):
    """Pairs (a, b, rho) of elements of each covariance block with |rho| > limit: list per block."""
    d = np.sqrt(np.maximum(np.einsum("kii->ki", cov), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = cov / (d[:, :, None] * d[:, None, :])
    a_idx, b_idx = np.triu_indices(len(names), 1)
    upper = rho[:, a_idx, b_idx]
    hits = np.argwhere(np.isfinite(upper) & (np.abs(upper) > limit))
    out: list[list] = [[] for _ in range(len(cov))]
    for k, t in hits:
        out[k].append((names[a_idx[t]], names[b_idx[t]], float(upper[k, t])))
    return out


def correlation_warnings(per_photo: dict, shown: int = 4) -> list[str]:
    """One warning per pair of orientation elements correlated above the limit, with how many photos and the
    strongest few: 'correlation X0-phi above 95 % on 10 photos: 8937 99.9 %, 8936 99.8 %, ... and 6 more' (every
    photo's pairs stay in ``details["correlations"]``). One line a photo and pair buried the other warnings (X0-phi and Y0-omega are
    correlated on every photo of a narrow-angle block)."""
    by_pair: dict = {}
    for pid, pairs in per_photo.items():
        for a, b, rho in pairs:
            by_pair.setdefault((a, b), []).append((pid, rho))
    out = []
    for (a, b), hits in by_pair.items():
        hits.sort(key=lambda h: -abs(h[1]))
        listed = ", ".join(f"{pid} {rho * 100:.1f} %" for pid, rho in hits[:shown])
        more = f" and {len(hits) - shown} more" if len(hits) > shown else ""
        out.append(f"correlation {a}-{b} above {CORRELATION_LIMIT * 100:.0f} % on {len(hits)} "
                   f"photo{'s' if len(hits) != 1 else ''}: {listed}{more}")
    return out


# -- the stage -----------------------------------------------------------------------

def control_from_project(project: Project, point_ids: list[str], cfg: BundleConfig) -> ControlObservations:
    """Direct observations of the control points' coordinates by role and per-axis sigma."""
    n = len(point_ids)
    ctrl = ControlObservations.none(n)
    if not cfg.use_control:
        return ctrl
    for j, pid in enumerate(point_ids):
        g = project.points.get(pid)
        if g is None or g.role not in CONTROL_ROLES:
            continue
        axes = {"control": (0, 1, 2), "horizontal": (0, 1), "vertical": (2,)}[g.role]
        vals = (g.X, g.Y, g.Z)
        sig = cfg.control_sigma_m if cfg.control_sigma_m is not None else g.sigma_m
        for a in axes:
            if vals[a] is None or sig[a] is None:
                continue
            ctrl.xyz[j, a] = vals[a]
            ctrl.sigma[j, a] = float(sig[a])
    return ctrl


def _eo_array(eos: dict[str, ExteriorOrientation], ids: list[str]) -> np.ndarray:
    out = np.full((len(ids), 6), np.nan)
    for k, pid in enumerate(ids):
        e = eos.get(pid)
        if e is not None:
            out[k] = [e.X0, e.Y0, e.Z0, math.radians(e.omega_deg), math.radians(e.phi_deg), math.radians(e.kappa_deg)]
    return out


def _triplet_stage(project: Project) -> SolveReport:
    """The triplet strip solution (steps 6-9) of ``project`` as it is given to this stage.

    A stage calls the other stage directly, never the dispatcher ``core.solve.solve_project``: inside
    a solve in a control CRS the project is already in the local frame, and the dispatcher would read
    its local metres as CRS coordinates a second time.
    """
    from . import strip

    return strip.run(project, method="triplets")


def _initial_values(project: Project, obs: ImageObservations, cfg: BundleConfig):
    """(initial_eo or None for the automatic start, initial_points or None) and the source's name."""
    ids = obs.photo_ids
    eo_dict, pts_dict, source = None, None, "similarity start"
    if cfg.initial in ("auto", "given") and cfg.initial_eo:
        eo_dict, pts_dict, source = cfg.initial_eo, cfg.initial_points, "given"
    elif cfg.initial == "given":
        raise SolveError("bundle: initial='given' but no initial_eo in the config")
    elif cfg.initial == "triplets":
        strip = _triplet_stage(project)
        eo_dict, pts_dict, source = strip.photos, strip.points, "triplet strip solution"
    elif cfg.initial in ("auto", "approx"):
        approx = {p.id: p.approx_eo for p in project.photos if p.approx_eo is not None}
        if len(approx) == len(ids):
            eo_dict, source = approx, "approximate orientation of the photos"
        elif cfg.initial == "approx":
            missing = [p for p in ids if p not in approx]
            raise SolveError("bundle: no approximate orientation for photo(s) " + ", ".join(missing), missing)
        elif all(len(s) >= 3 for s in project.strips()):
            # the paper's order: the triplet strip solution (steps 6-9) starts the grand adjustment
            try:
                strip = _triplet_stage(project)
            except SolveError as exc:
                log.info("bundle: no triplet start (%s); similarity start", exc)
            else:
                if all(p in strip.photos for p in ids):
                    eo_dict, pts_dict, source = strip.photos, strip.points, "triplet strip solution"
    if eo_dict is None:
        return None, None, source
    eo = _eo_array(eo_dict, ids)
    missing = [ids[k] for k in np.flatnonzero(~np.isfinite(eo).all(axis=1))]
    if missing:
        raise SolveError(f"bundle: the {source} has no orientation for photo(s) " + ", ".join(missing), missing)
    pts = None
    if pts_dict:
        pts = np.full((len(obs.point_ids), 3), np.nan)
        for j, pid in enumerate(obs.point_ids):
            if pid in pts_dict and pts_dict[pid] is not None:
                pts[j] = np.asarray(pts_dict[pid], float)
    return eo, pts, source


@contextlib.contextmanager
def blas_threads(n: Optional[int]):
    """Limit the BLAS threads to ``n`` inside the block (None: leave them as they are)."""
    if n is None:
        yield
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # not installed: the inherited threads
        yield
        return
    with threadpool_limits(limits=int(n), user_api="blas"):
        yield


@register("bundle")
def run(project: Project, config: Optional[BundleConfig] = None, method: str = "bundle",
        progress: Optional[Callable[[float, str], None]] = None,
        cancelled: Optional[Callable[[], bool]] = None) -> SolveReport:
    """The grand adjustment of a project: its stage in ``core.solve``."""
    cfg = config or BundleConfig()
    cfg.check()
    with blas_threads(cfg.blas_threads):
        return _run(project, cfg, method, progress, cancelled)


def _run(project: Project, cfg: BundleConfig, method: str, progress, cancelled) -> SolveReport:
    settings = project.settings
    if cfg.max_iterations is None:
        cfg = _replace(cfg, max_iterations=settings.max_iterations)
    if cfg.tolerance is None:
        cfg = _replace(cfg, tolerance=settings.convergence_tolerance)
    if progress:
        progress(0.0, "bundle: collecting observations")
    all_obs = collect(project)
    is_check = np.array([project.point_role(p) == "check" and project.points[p].has_xyz()
                         for p in all_obs.point_ids], bool)
    obs_check = is_check[all_obs.point_index] if all_obs.n else np.zeros(0, bool)
    if cfg.image_sigma_um is not None:
        all_obs.sigma_mm = np.full(all_obs.n, cfg.image_sigma_um * 1e-3)
    obs = all_obs if cfg.check_points_as_ties else all_obs.select(~obs_check)
    control = control_from_project(project, obs.point_ids, cfg)
    eo0, pts0, source = _initial_values(project, obs, cfg)
    ids = obs.photo_ids
    fixed = np.array([pid in cfg.fixed_photos for pid in ids], bool)
    unknown_fixed = [p for p in cfg.fixed_photos if p not in ids]
    if unknown_fixed:
        raise SolveError("bundle: fixed_photos names unknown photo(s) " + ", ".join(unknown_fixed), unknown_fixed)
    prior, gnss = _direct_observations(project, ids, cfg)
    if cfg.prior_eo_sigma is not None or gnss is not None:
        values = _eo_array({p.id: p.approx_eo for p in project.photos if p.approx_eo is not None}, ids)
        if eo0 is None and np.isfinite(values).all():
            eo0 = values
    if fixed.any() and eo0 is None:
        raise SolveError("bundle: fixed photos need initial orientations (approx_eo or initial_eo)")
    camera = None
    if cfg.interior == "self-calibration":
        camera = camera_unknowns(project.cameras, obs, cfg.camera_model, cfg.calibrate, cfg.calibrate_cameras)
    fallback_note = None
    try:
        res = bundle_adjust(obs, eo0, pts0, control, cfg, prior, fixed, settings.snooping_alpha, progress, cancelled,
                            camera, gnss)
    except SolveError as exc:
        if "behind photo" not in str(exc):
            raise
        cause = _behind_cause(project, source, exc.photos)
        if not (cfg.initial == "auto" and source == "triplet strip solution" and prior is None and gnss is None
                and not fixed.any()):
            raise SolveError(f"{exc}: {cause}", exc.photos) from None
        # the automatic choice of the triplet start failed: start from the control instead, and say so
        fallback_note = f"the triplet start put points behind photo(s) {', '.join(exc.photos)} ({cause}); " \
                        "started from the control instead"
        log.info("bundle: %s", fallback_note)
        source = "similarity start"
        try:
            res = bundle_adjust(obs, None, None, control, cfg, prior, fixed, settings.snooping_alpha, progress,
                                cancelled, camera, gnss)
        except SolveError as exc2:
            raise SolveError(f"{exc2} (after {fallback_note})", exc2.photos or exc.photos) from None

    # -- check points: adjusted as ties, or intersected from the adjusted photos; minus the given XYZ
    check_res: list[PointResidual] = []
    warnings = list(res.warnings) + ([fallback_note] if fallback_note else [])
    if cfg.check_points_as_ties:
        rays = np.bincount(obs.point_index[res.used], minlength=len(obs.point_ids))
        for j in np.flatnonzero(is_check):
            pid = obs.point_ids[j]
            g = project.points[pid]
            if not res.point_used[j]:
                warnings.append(f"check point {pid}: {int(rays[j])} ray(s), not determined")
                continue
            d = res.points[j] - np.array([g.X, g.Y, g.Z])
            check_res.append(PointResidual(pid, "check", float(d[0]), float(d[1]), float(d[2]), int(rays[j])))
    elif obs_check.any():
        co = all_obs.select(obs_check & all_obs.active)
        xy_c, focal_c = co.xy_mm, all_obs.focal_mm
        if camera is not None:  # the check points' images refined with the estimated cameras
            check_camera = camera_unknowns(project.cameras, co, cfg.camera_model, cfg.calibrate, cfg.calibrate_cameras)
            xy_c = check_camera.observed(res.border_t, camera.n)[0]
            focal_c = check_camera.focal(res.border_t)
        Xc, rays = intersect(xy_c, co.photo_index, co.point_index, len(all_obs.point_ids), res.eo, focal_c)
        for j in np.flatnonzero(is_check):
            pid = all_obs.point_ids[j]
            g = project.points[pid]
            if rays[j] < 2 or not np.isfinite(Xc[j]).all():
                warnings.append(f"check point {pid}: {int(rays[j])} ray(s), not intersected")
                continue
            check_res.append(PointResidual(pid, "check", float(Xc[j, 0] - g.X), float(Xc[j, 1] - g.Y),
                                           float(Xc[j, 2] - g.Z), int(rays[j])))
    report = _report(project, method, cfg, obs, res, control, check_res, warnings, source)
    n_camera = camera.n if camera is not None else 0
    if res.border_t is not None and len(res.border_t) > n_camera:  # the GNSS lever arm and strip parameters
        sig = np.sqrt(np.maximum(np.diag(res.border_cov), 0.0)) if res.border_cov is not None else \
            np.full(len(res.border_t), np.nan)
        report.details["gnss_parameters"] = {
            name: (float(res.border_t[i]), float(sig[i])) for i, name in enumerate(res.border_names)
            if i >= n_camera}
    if camera is not None:
        report.cameras = estimated_cameras(camera, res.border_t, None if res.border_cov is None else res.border_cov,
                                           1.0, res.border_keep, res.redundancy, res.border_determinability)
        report.details["cameras"] = [c.as_json() for c in report.cameras]
        for c in report.cameras:
            report.warnings += [w for w in c.warnings if "held at its given value" not in w]
        report.warnings += camera.notes
    return report


def _direct_observations(project: Project, ids: list[str], cfg: BundleConfig):
    """(PriorEO or None, GnssObservations or None) of the config: ``gnss`` as given, or the projection centres
    of an OPK file (``gnss_opk``) or of the photos' approximate orientation with the ``prior_eo_sigma`` (m, deg),
    the lever arm and the strip model; an angle sigma > 0 makes the angles INS attitudes. Elements with sigma 0
    are held (PriorEO); without positive position sigmas the positive ones are single elements (PriorEO)."""
    from . import gnss as gnss_module
    from .formats import FormatError

    gnss = cfg.gnss
    s = None if cfg.prior_eo_sigma is None else np.array(cfg.prior_eo_sigma, float)
    if gnss is None and cfg.gnss_opk is not None and s is None:
        s = np.array(gnss_module.DEFAULT_POSITION_SIGMA_M + (0.0, 0.0, 0.0))
    if s is None:
        return None, gnss
    if s.shape == (3,):  # the projection centres only
        s = np.concatenate([s, np.full(3, np.nan)])
    if s.shape != (6,) or (s < 0).any():
        raise SolveError(f"bundle: prior_eo_sigma must be three or six sigmas >= 0 (X Y Z m[, omega phi kappa deg]; "
                         f"nan: not observed, 0: held), got {cfg.prior_eo_sigma!r}")
    values = _eo_array({p.id: p.approx_eo for p in project.photos if p.approx_eo is not None}, ids)
    rest = s.copy()
    if gnss is None and (s[:3] > 0).all():
        attitude = tuple(s[3:]) if (s[3:] > 0).all() else None  # (nan > 0 is false)
        kw = dict(sigma_m=tuple(s[:3]), attitude_sigma_deg=attitude, lever_arm_m=cfg.gnss_lever_arm_m,
                  drift=cfg.gnss_drift)
        try:
            if cfg.gnss_opk is not None:
                gnss = gnss_module.from_opk(cfg.gnss_opk, project, **kw)
            else:
                gnss = gnss_module.from_approx_eo(project, photos=ids, **kw)
        except (ValueError, FormatError) as exc:
            raise SolveError(f"bundle: GNSS: {exc}") from None
        gnss.estimate_lever_arm = cfg.gnss_estimate_lever_arm
        rest[:3] = np.nan
        if attitude is not None:
            rest[3:] = np.nan
    rest = np.where(rest > 0, rest, np.where(rest == 0, 0.0, np.nan))
    if not np.isfinite(rest).any():
        return None, gnss
    rest[3:] = np.radians(rest[3:])
    sig = np.where(np.isfinite(values).all(axis=1)[:, None], rest[None, :], np.nan)
    return PriorEO(np.nan_to_num(values), sig), gnss


def _behind_cause(project: Project, source: str, photos: list[str]) -> str:
    """The probable cause of a start that puts points behind ``photos``, by where the start came from."""
    strips = sorted({p.strip for p in project.photos if p.id in set(photos)}) if photos else []
    where = f" (strip(s) {', '.join(map(str, strips))})" if strips and len(project.strips()) > 1 else ""
    missing = [p.id for p in project.photos if p.approx_eo is None]
    if source == "triplet strip solution":
        return (f"the triplet strip solution is wrong there{where}: check the flight order of the photos in their "
                "strip (consecutive photos must overlap) and the strip assignment, or give approximate orientations")
    if source == "approximate orientation of the photos":
        return (f"their approximate orientation (approx_eo) is wrong{where}: check heading/kappa, flying height and "
                "units, and the order of omega, phi, kappa")
    if source == "given":
        return f"the given initial orientation does not fit the measurements there{where}"
    cause = (f"the automatic start from the control could not carry the orientation that far{where}: "
             "too little control near these photos, or photos out of flight order")
    if missing:
        cause += (f"; {len(missing)} photo(s) have no approximate orientation (approx_eo): with it (GNSS/INS or "
                  "from the flight plan) the start does not depend on the control")
    return cause


def _replace(cfg: BundleConfig, **kw) -> BundleConfig:
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def _report(project, method, cfg, obs, res: BundleResult, control, check_res, warnings, source) -> SolveReport:
    ids_c, ids_p = obs.photo_ids, obs.point_ids
    photos = {}
    photo_sigmas = {}
    eo_deg = np.concatenate([res.eo[:, :3], np.degrees(res.eo[:, 3:])], axis=1).tolist()
    for k, pid in enumerate(ids_c):
        photos[pid] = ExteriorOrientation(*eo_deg[k])
    if res.cam_cov is not None:
        sc = np.sqrt(np.maximum(np.einsum("kii->ki", res.cam_cov), 0.0))
        sc[:, 3:] = np.degrees(sc[:, 3:])
        photo_sigmas = dict(zip(ids_c, sc))
    points, roles, point_sigmas = {}, {}, {}
    sp_ = np.sqrt(np.maximum(np.einsum("kii->ki", res.point_cov), 0.0)) if res.point_cov is not None else None
    for j in np.flatnonzero(res.point_used):
        pid = ids_p[j]
        points[pid] = res.points[j].copy()
        roles[pid] = project.point_role(pid)
        if sp_ is not None:
            point_sigmas[pid] = sp_[j]
    rays = np.bincount(obs.point_index[res.used], minlength=len(ids_p))
    control_res = []
    for j, pid in enumerate(ids_p):
        if res.point_used[j] and np.isfinite(control.sigma[j]).any():
            d = res.points[j] - control.xyz[j]  # adjusted minus given (nan on free axes)
            if res.control_flagged is not None:
                d = np.where(res.control_flagged[j], np.nan, d)  # removed by snooping: in flagged_control
            control_res.append(PointResidual(pid, project.point_role(pid), float(d[0]), float(d[1]), float(d[2]),
                                             int(rays[j])))
    flags = np.where(res.blunder, FLAG_BLUNDER, np.where(res.used, "", np.where(np.asarray(obs.active, bool), FLAG_LEFT_OUT,
                                                                                FLAG_INACTIVE))).tolist()
    flagged = [(ids_c[obs.photo_index[i]], ids_p[obs.point_index[i]], "xy"[a]) for i, a in res.flagged_axes]
    resid = ObservationResiduals(
        photo_ids=[ids_c[k] for k in obs.photo_index], point_ids=[ids_p[j] for j in obs.point_index],
        v_um=res.v_mm * 1e3, w=res.w, r=res.r, flags=flags, flagged_axes=flagged, mdb_um=res.mdb_mm * 1e3)
    details = {"initial_values": source, "history": res.history, "removed": res.removed,
               "sigma0": res.sigma0}
    if res.cam_cov is not None:
        details["correlations"] = {ids_c[k]: c for k, c in enumerate(correlations(res.cam_cov, EO_NAMES)) if c}
        pc = correlations(np.where(res.point_used[:, None, None], res.point_cov, 0.0), ("X", "Y", "Z"))
        details["point_correlations"] = {ids_p[j]: c for j, c in enumerate(pc) if c}
        details["control_redundancy"] = {ids_p[j]: res.control_r[j].tolist() for j in range(len(ids_p))
                                         if np.isfinite(res.control_r[j]).any()}
    if res.weight_factor is not None:
        details["robust"] = cfg.robust
        low = np.argwhere((res.weight_factor < 1.0) & res.used[:, None])
        details["downweighted"] = [{"photo": ids_c[obs.photo_index[i]], "point": ids_p[obs.point_index[i]],
                                    "axis": "xy"[a], "factor": float(res.weight_factor[i, a])} for i, a in low]
    warnings += correlation_warnings(details.get("correlations", {}))
    control_tests = []
    if res.control_w is not None:
        for j, a in np.argwhere(np.isfinite(res.control_sigma) & res.point_used[:, None]):
            control_tests.append(ControlTest(
                ids_p[j], "XYZ"[a], float(control.xyz[j, a] - res.points[j, a]), float(res.control_sigma[j, a]),
                float(res.control_r[j, a]), float(res.control_w[j, a]), float(res.control_mdb[j, a]),
                bool(res.control_flagged[j, a])))
        details["critical_value"] = res.snooping.get("critical")
    orientation_tests = []
    if res.direct is not None:
        d = res.direct
        for i, (k, what) in enumerate(zip(d["photo"], d["label"])):
            angle = what.split()[0] in ("omega", "phi", "kappa")
            f = math.degrees(1.0) if angle else 1.0
            orientation_tests.append(OrientationTest(
                ids_c[k], what, float(d["v"][i] * f), float(d["sigma"][i] * f), float(d["r"][i]), float(d["w"][i]),
                float(d["mdb"][i] * f), "deg" if angle else "m", bool(d["flagged"][i])))
        rms = {}
        for t in orientation_tests:
            if not t.flagged:
                rms.setdefault(t.element, []).append(t.v)
        details["orientation_rms"] = {e: float(np.sqrt(np.mean(np.square(v)))) for e, v in rms.items()}
    usable = res.converged and np.isfinite(res.sigma0)
    return SolveReport(
        method=method, usable=bool(usable), message=res.message, sigma0=res.sigma0, iterations=res.iterations,
        converged=res.converged, redundancy=res.redundancy, solve_seconds=res.seconds, photos=photos, points=points,
        point_roles=roles, residuals=resid, control_residuals=control_res, check_residuals=check_res,
        photo_sigmas=photo_sigmas, point_sigmas=point_sigmas, counts=res.counts, details=details, warnings=warnings,
        global_test=res.global_test, control_tests=control_tests, snooping=res.snooping,
        orientation_tests=orientation_tests)
