"""The cameras as unknowns of the grand adjustment (self-calibration): the bundle's border of camera parameters.

With ``BundleConfig.interior = "self-calibration"`` every photo coordinate enters the bundle
*before* its camera's correction: the measured fiducial-frame coordinates ``m`` (mm, y up;
``core.refinement``), mapped to ideal photo coordinates by a camera model of
``core.camera_model`` whose parameters ``theta`` are unknowns,

    v = ideal(m; theta) + delta - collinearity(X, X0, angles, c)

``delta`` holds what the camera model does not (atmospheric refraction, image-space earth
curvature, a certificate's radial table): the refined coordinates of ``core.refinement``
minus ``ideal(m; theta_0)`` at the start, so at the start values the self-calibrating bundle
sees exactly the fixed-camera bundle's observations. The free parameters of every calibrated
camera are the border unknowns ``t`` of ``core.sparse_normal.BorderedSystem``.

Models (``BundleConfig.camera_model``): ``brown`` (the project's convention, ``Camera``'s
fields c, x0, y0, k1-k3, p1, p2), ``dbat1`` .. ``dbat5`` (DBAT's/PhotoModeler's backward
models in DBAT's printed convention: c, px, py, K1-K3, P1, P2, as, sk), ``ebner`` (c, x0,
y0 and Ebner's b1-b12, grid spacing 0.4 x the format).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from . import calibration_tests
from .camera_model import (Brown, CameraModel, CameraParameters, DBATBackward, Ebner, camera_from_parameters,
                           parameters_from_camera)
from .model import Camera
from .report import SolveError

CAMERA_MODELS = ("brown", "dbat1", "dbat2", "dbat3", "dbat4", "dbat5", "ebner")
DEFAULT_PARAMETERS = ("c", "pp", "k1")  # the camera constant, the principal point, the first radial term
PRINCIPAL_POINT = {"brown": ("x0", "y0"), "ebner": ("x0", "y0")}  # dbat*: px, py


def camera_model(name: str, camera: Camera) -> CameraModel:
    """The camera model ``name`` (one of ``CAMERA_MODELS``) for ``camera``."""
    if name == "brown":
        return Brown()
    if name.startswith("dbat") and name[4:] in ("1", "2", "3", "4", "5"):
        return DBATBackward(model=int(name[4:]))
    if name == "ebner":
        fmt = camera.format_mm
        if fmt is None and camera.pixel_size_mm and camera.image_size_px:
            fmt = (camera.image_size_px[0] * camera.pixel_size_mm, camera.image_size_px[1] * camera.pixel_size_mm)
        return Ebner.for_format(min(fmt)) if fmt else Ebner()
    raise SolveError(f"bundle: camera_model must be one of {', '.join(CAMERA_MODELS)} (got {name!r})")


def parameter_names(model: CameraModel, model_name: str, requested: Sequence[str]) -> list[str]:
    """The model's names of the ``requested`` parameters: case-insensitive, ``pp`` for the principal point,
    ``all`` for every estimable one. Raises SolveError naming an unknown parameter."""
    out: list[str] = []
    lower = {n.lower(): n for n in model.names}
    for r in requested:
        key = r.strip().lower()
        if key == "all":
            out += [n for n, ok in zip(model.names, model.estimable) if ok]
        elif key in ("pp", "principal_point", "principal point"):
            out += list(PRINCIPAL_POINT.get(model_name, ("px", "py")))
        elif key in lower:
            out.append(lower[key])
        else:
            raise SolveError(f"bundle: the {model.label} has no parameter {r!r} (it has {', '.join(model.names)}, "
                             "or 'pp', 'all')")
    cannot = [n for n in out if not model.estimable[model.index(n)]]
    if cannot:
        raise SolveError(f"bundle: the {model.label} cannot estimate {', '.join(cannot)}")
    return [n for n in model.names if n in set(out)]


def calibrate_names(model_name: str, calibrate: str) -> list[str]:
    """The parameters of the setting ``calibrate`` ("c,pp,k1") in the camera model ``model_name``, checked
    without a block (as the settings dialog needs it). Raises SolveError naming the problem."""
    requested = [p for p in calibrate.replace(";", ",").split(",") if p.strip()]
    if not requested:
        raise SolveError("names no camera parameter (e.g. \"c,pp,k1\")")
    return parameter_names(camera_model(model_name, Camera("settings", 152.0, format_mm=(230.0, 230.0))),
                           model_name, requested)


@dataclass
class CameraUnknowns:
    """The calibrated cameras' parameters as the bundle's border unknowns ``t`` (columns 0 .. n - 1)."""

    camera_ids: list[str]  # calibrated cameras, in border order
    cameras: list[Camera]  # their start values
    parameters: list[CameraParameters]  # start values and switches, one per calibrated camera
    columns: list[np.ndarray]  # border columns of each camera's free parameters
    photo_group: np.ndarray  # (n_cam,) calibrated camera of each photo (-1: fixed camera)
    obs_group: np.ndarray  # (n,) of each observation
    measured_mm: np.ndarray  # (n, 2) fiducial-frame mm
    delta_mm: np.ndarray  # (n, 2) corrections outside the camera model, held from the start
    fixed_xy_mm: np.ndarray  # (n, 2) refined coordinates (observations of photos with a fixed camera)
    focal_fixed: np.ndarray  # (n_cam,) camera constant of each photo at the start
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return int(sum(len(c) for c in self.columns))

    def names(self) -> list[str]:
        """Border names: 'camera:parameter'."""
        return [f"{cid}:{n}" for cid, p in zip(self.camera_ids, self.parameters) for n in p.free_names]

    def values(self, t: np.ndarray) -> list[np.ndarray]:
        """Each calibrated camera's full parameter vector at ``t``."""
        out = []
        for p, cols in zip(self.parameters, self.columns):
            th = p.values.copy()
            th[p.estimate] = t[cols]
            out.append(th)
        return out

    def start(self) -> np.ndarray:
        t = np.zeros(self.n)
        for p, cols in zip(self.parameters, self.columns):
            t[cols] = p.values[p.estimate]
        return t

    def focal(self, t: np.ndarray) -> np.ndarray:
        """(n_cam,) the camera constant of each photo at ``t``."""
        f = self.focal_fixed.copy()
        for g, th in enumerate(self.values(t)):
            f[self.photo_group == g] = th[0]
        return f

    def observed(self, t: np.ndarray, border_size: int, focal_column: bool = True):
        """The ideal photo coordinates (n, 2) at ``t`` and their partials d/dt (n, 2, border_size), and the
        border column of each observation's camera constant (-1: not estimated)."""
        xy = self.fixed_xy_mm.copy()
        d = np.zeros((len(xy), 2, border_size))
        c_col = np.full(len(xy), -1)
        for g, (p, cols, th) in enumerate(zip(self.parameters, self.columns, self.values(t))):
            sel = np.flatnonzero(self.obs_group == g)
            if not len(sel):
                continue
            ideal, J, _ = p.model.ideal(self.measured_mm[sel], th)
            xy[sel] = ideal + self.delta_mm[sel]
            d[sel[:, None], :, cols[None, :]] = J[:, :, p.estimate].transpose(0, 2, 1)
            if p.estimate[0]:
                c_col[sel] = cols[0]
        return xy, d, c_col

    def held_names(self, keep: np.ndarray) -> list[str]:
        return [n for n, k in zip(self.names(), keep) if not k]


def camera_unknowns(cameras: dict[str, Camera], obs, model_name: str, requested: Sequence[str],
                    calibrate_cameras: Sequence[str] = ()) -> CameraUnknowns:
    """The border of camera unknowns of ``obs`` (``core.observations.ImageObservations`` with ``measured_mm``)."""
    if obs.measured_mm is None or obs.camera_ids is None:
        raise SolveError("bundle: self-calibration needs the measured image coordinates (core.observations.collect)")
    used = list(dict.fromkeys(obs.camera_ids))
    wanted = list(calibrate_cameras) or used
    unknown = [c for c in wanted if c not in used]
    if unknown:
        raise SolveError(f"bundle: calibrate_cameras names camera(s) {', '.join(unknown)} that no photo uses")
    photo_cam = np.array([wanted.index(c) if c in wanted else -1 for c in obs.camera_ids], int)
    obs_group = photo_cam[obs.photo_index] if obs.n else np.zeros(0, int)
    params, columns, cams, notes = [], [], [], []
    delta = np.zeros_like(obs.xy_mm)
    col = 0
    for g, cid in enumerate(wanted):
        cam = cameras[cid]
        model = camera_model(model_name, cam)
        theta, cam_notes = parameters_from_camera(model, cam)
        notes += [f"camera {cid}: {n} held at its value (outside the {model.label})" for n in cam_notes]
        p = CameraParameters.switched(model, theta, parameter_names(model, model_name, requested), camera_id=cid)
        sel = obs_group == g
        delta[sel] = obs.xy_mm[sel] - model.ideal(obs.measured_mm[sel], theta)[0]
        k = int(p.estimate.sum())
        params.append(p)
        columns.append(np.arange(col, col + k))
        cams.append(cam)
        col += k
    return CameraUnknowns(wanted, cams, params, columns, photo_cam, obs_group, obs.measured_mm, delta, obs.xy_mm,
                          np.asarray(obs.focal_mm, float).copy(), notes)


@dataclass
class EstimatedCamera:
    """One calibrated camera: its values with standard deviations, tests, correlations, what was held."""

    camera_id: str
    model: str  # the model's label
    names: list[str]
    units: list[str]
    values: list[float]  # every parameter of the model (held ones at their given value)
    sigmas: list[float]  # 0 for a held parameter
    estimated: list[str]  # the parameters estimated
    held: list[str]  # requested but not determinable by this block: held at the given values
    tests: list[calibration_tests.ParameterTest]  # t-test of each estimated parameter's change from its given value
    correlations: list[calibration_tests.Correlation]  # |rho| > 95 % among the camera's parameters
    determinability: list[calibration_tests.Determinability]
    camera: Camera  # the estimated camera in the project's convention (``camera_from_parameters``)
    notes: list[str] = field(default_factory=list)  # what the project's Camera cannot hold

    def sigma(self, name: str) -> float:
        return self.sigmas[self.names.index(name)]

    def value(self, name: str) -> float:
        return self.values[self.names.index(name)]

    @property
    def warnings(self) -> list[str]:
        out = [f"camera {self.camera_id}: {d.line()}; held at its given value" for d in self.determinability
               if not d.determinable]
        out += [f"camera {self.camera_id}: {c.line()}" for c in self.correlations]
        out += [f"camera {self.camera_id}: the change of {t.name} from its given value is not significant "
                f"(t = {t.t:.2f} < {t.critical:.2f})" for t in self.tests if not t.significant]
        return out

    def lines(self) -> list[str]:
        """The table of the report: one line per parameter."""
        out = [f"camera {self.camera_id} ({self.model}):"]
        for n, u, v, s in zip(self.names, self.units, self.values, self.sigmas):
            if n in self.estimated:
                t = next(x for x in self.tests if x.name == n)
                out.append(f"  {n:>3} = {v:.6g} {u} +- {s:.3g}  change {t.value:+.3g}, t = {t.t:.1f}"
                           + ("" if t.significant else " (not significant)"))
            elif n in self.held:
                out.append(f"  {n:>3} = {v:.6g} {u}  held: not determinable by this block")
        out += [f"  correlation {c.first}-{c.second} {100 * c.rho:.1f} %" for c in self.correlations]
        out += [f"  note: {n}" for n in self.notes]
        return out

    def as_json(self) -> dict:
        return {"camera": self.camera_id, "model": self.model, "estimated": self.estimated, "held": self.held,
                "parameters": {n: {"value": v, "sigma": s, "unit": u} for n, u, v, s in
                               zip(self.names, self.units, self.values, self.sigmas)
                               if n in self.estimated or n in self.held},
                "correlations": [[c.first, c.second, c.rho] for c in self.correlations],
                "tests": [{"name": t.name, "t": t.t, "critical": t.critical, "significant": t.significant}
                          for t in self.tests], "notes": self.notes}


def estimated_cameras(unknowns: CameraUnknowns, t: np.ndarray, Qtt: Optional[np.ndarray], sigma0: float,
                      keep: np.ndarray, redundancy: int, determinability: list, alpha: float = 0.05
                      ) -> list[EstimatedCamera]:
    """The report of every calibrated camera from the border solution ``t`` and its cofactor ``Qtt``."""
    out = []
    for p, cols, th, cam in zip(unknowns.parameters, unknowns.columns, unknowns.values(t), unknowns.cameras):
        names = list(p.model.names)
        free = p.free_names
        sig = np.zeros(len(names))
        est = [n for n, c in zip(free, cols) if keep[c]]
        est_cols = np.array([c for c in cols if keep[c]], int)
        cov = np.zeros((len(est_cols), len(est_cols)))
        if Qtt is not None and len(est_cols):
            cov = sigma0 ** 2 * Qtt[np.ix_(est_cols, est_cols)]
            for n, s in zip(est, np.sqrt(np.maximum(np.diag(cov), 0.0))):
                sig[names.index(n)] = s
        units = list(p.model.units)
        # the t-test of each estimated parameter's change from its given value (the certificate's c and
        # principal point, additional parameters given as 0): is the correction significant?
        change = [th[names.index(n)] - p.values[names.index(n)] for n in est]
        tests = calibration_tests.significance_tests(est, change, cov, alpha, redundancy,
                                                     [units[names.index(n)] for n in est]) if Qtt is not None else []
        corr = calibration_tests.high_correlations(est, cov) if Qtt is not None else []
        det = [d for d, c in zip(determinability, range(unknowns.n)) if c in set(cols.tolist())]
        det = [calibration_tests.Determinability(d.name.split(":", 1)[-1], d.information,
                                                 d.information_from_orientation, d.determinable,
                                                 [x.split(":", 1)[-1] for x in d.depends_on]) for d in det]
        written, notes = camera_from_parameters(p.model, th, cam)
        out.append(EstimatedCamera(p.camera_id, p.model.label, names, units, [float(v) for v in th],
                                   [float(s) for s in sig], est, [n for n, c in zip(free, cols) if not keep[c]], tests,
                                   corr, det, written, notes))
    return out


def write_back_command(report, camera_ids: Optional[Sequence[str]] = None):
    """The undoable command (``core.commands``) that writes the estimated cameras of a self-calibrating
    solve (``report.cameras``; only ``camera_ids`` if given) into the project: one ``SetCamera`` per camera,
    in a ``Macro``; None without estimated cameras. What the project's Camera cannot hold is in each
    camera's ``notes``."""
    from .commands import Macro, SetCamera

    cams = [c for c in getattr(report, "cameras", None) or [] if camera_ids is None or c.camera_id in camera_ids]
    if not cams:
        return None
    return Macro([SetCamera(c.camera_id, c.camera) for c in cams],
                 label="write the calibrated camera(s) " + ", ".join(c.camera_id for c in cams))


def write_back_keeping_results(project, report, camera_ids: Optional[Sequence[str]] = None):
    """``write_back_command``, and when the stored result of ``report.method`` is current and every estimated
    camera is written, that result re-stamped with the digest of the document after the write-back: it was
    solved with these cameras as unknowns, so the write-back makes the document what it describes (it is not
    stale). None without estimated cameras."""
    from .commands import Macro, SetResults
    from .solve_state import is_stale, stamp

    command = write_back_command(report, camera_ids)
    if command is None:
        return None
    method = getattr(report, "method", None)
    stored = project.results.get(method) if method else None
    every = {c.camera_id for c in report.cameras} <= {c.camera_id for c in command.commands}
    if stored is None or not every or is_stale(project, stored) is not False:
        return command
    return Macro(list(command.commands) + [SetResults(method, stamp(calibrated_project(project, report), stored))],
                 label=command.label)


def calibrated_project(project, report):
    """``project`` with the estimated cameras of ``report`` (a copy), or ``project`` itself without any: for
    the exporters, whose refined image coordinates and camera constants then carry the calibration."""
    import copy

    if not getattr(report, "cameras", None):
        return project
    out = copy.copy(project)
    out.cameras = dict(project.cameras)
    for c in report.cameras:
        out.cameras[c.camera_id] = c.camera
    return out
