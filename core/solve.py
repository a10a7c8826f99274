"""One entry point for every method: ``solve_project(project, method, config)``.

Each method module registers a stage ``run(project, config) -> SolveReport``:
``core.strip`` registers pairs (k = 2), triplets (k = 3) and quads (k = 4), the
windowed relative orientation chained into a strip, fitted to control and
resected; ``core.bundle`` registers the grand adjustment. The CLI and the GUI
call only this.
"""
from __future__ import annotations

import gc
import importlib
from contextlib import contextmanager
from typing import Callable, Optional

from .methods import REGISTRY
from .model import METHODS, Project, number_list
from .report import SolveError, SolveReport

METHOD_MODULES = {m.name: f"{__package__}.{m.module}" for m in REGISTRY.values()}
STAGES: dict[str, Callable[..., SolveReport]] = {}


def register(method: str):
    def deco(func):
        STAGES[method] = func
        return func

    return deco


def solve_project(project: Project, method: Optional[str] = None, config=None, progress=None,
                  cancelled=None, max_memory_bytes: Optional[float] = None) -> SolveReport:
    """Run ``method`` (default: the project's setting) and return its report.

    ``progress(fraction, text)`` is called at stage boundaries; ``cancelled()``
    returning True stops the solve with a SolveError at the next boundary. A method
    that would need more memory than is available (or than ``max_memory_bytes``)
    is not started: ``core.resources.MemoryLimitError`` says what it needs.
    """
    method = method or project.settings.method
    if method not in METHODS:
        raise SolveError(f"unknown method {method!r} (one of {', '.join(METHODS)})")
    if method not in STAGES:
        importlib.import_module(METHOD_MODULES[method])
    if method not in STAGES:
        raise SolveError(f"method {method} is not available in this build")
    from .resources import check_memory

    check_memory(project, method, max_memory_bytes, quick=True)
    stage = STAGES[method]
    if config is None:
        config = config_from_settings(project, method)
    with fewer_collections():
        if not project.control_crs:
            return stage(project, config=config, method=method, progress=progress, cancelled=cancelled)
        return _solve_in_local_frame(project, stage, method, config, progress, cancelled)


SOLVE_GC_THRESHOLD = 20_000  # Python's cyclic collector runs after this many new objects during a solve (700 by
#                              default): a solve makes many short-lived objects and few cycles; at 700 the
#                              collections took 7 ms of a 0.3 s solve of a 1000-photo strip, at 20 000 under 1 ms


@contextmanager
def fewer_collections(threshold: int = SOLVE_GC_THRESHOLD):
    """The cyclic garbage collector's first threshold raised to ``threshold`` for the duration (never lowered;
    restored after, cycles made meanwhile collected then as usual)."""
    old = gc.get_threshold()
    if 0 < old[0] < threshold:
        gc.set_threshold(threshold, *old[1:])
    try:
        yield
    finally:
        gc.set_threshold(*old)


def config_from_settings(project: Project, method: str):
    """The typed config of ``method`` from the project's settings (the CLI's expert options and the GUI's
    settings land there): a ``StripConfig`` for pairs/triplets/quads, a ``BundleConfig`` for the bundle
    (snooping on/off and level, robust down-weighting, the initial values, check points as ties or
    independent, self-calibration (interior, camera_model, calibrate) and GNSS/INS (prior_eo_sigma, lever arm,
    strip drift); fields the BundleConfig does not have are left to its defaults)."""
    s = project.settings
    if method == "bundle":
        from .bundle import BundleConfig

        fields = BundleConfig.__dataclass_fields__
        robust = getattr(s, "robust", "none")
        kw = {"snooping": bool(getattr(s, "snooping", True)), "snooping_alpha": s.snooping_alpha,
              "robust": None if robust in (None, "", "none") else robust,
              "initial": {"approximate": "approx"}.get(getattr(s, "start", "auto"), getattr(s, "start", "auto")),
              "check_points_as_ties": getattr(s, "check_points", "ties") != "independent"}
        for name in ("snooping_test", "test"):  # the w/tau choice, where the bundle offers it
            if name in fields:
                kw[name] = getattr(s, "snooping_test", "auto")
        # self-calibration and GNSS/INS (validated on loading; a bad value set by hand is a SolveError here)
        try:
            prior = number_list(s.prior_eo_sigma, (3, 6), "settings.prior_eo_sigma")
            lever = number_list(s.gnss_lever_arm_m, (3,), "settings.gnss_lever_arm_m", non_negative=False)
        except ValueError as exc:
            raise SolveError(str(exc)) from None
        kw.update(interior=s.interior, camera_model=s.camera_model,
                  calibrate=tuple(p.strip() for p in s.calibrate.split(",") if p.strip()),
                  prior_eo_sigma=prior, gnss_lever_arm_m=lever or (0.0, 0.0, 0.0), gnss_drift=s.gnss_drift)
        return BundleConfig(**{k: v for k, v in kw.items() if k in fields})
    from .strip import METHOD_K, StripConfig

    return StripConfig.from_project(project, METHOD_K[method])


def _solve_in_local_frame(project: Project, stage, method, config, progress, cancelled) -> SolveReport:
    """Step 3 of the paper: control given in a CRS is transformed to a local tangent plane (earth
    curvature), the solve runs there, and the results are transformed back to the CRS.

    Height-only control has no position to transform at: it is placed at the frame's origin for
    a first solve, then at its solved position for the second (the curvature drop depends on it).
    """
    import numpy as np

    from .crs import CRSError, LocalFrame, orientation_to_crs, orientation_to_local
    from .report import PointResidual

    try:
        frame = LocalFrame.for_project(project)
    except CRSError as exc:
        raise SolveError(str(exc)) from None
    work = project.copy()
    warnings = []
    if project.settings.apply_earth_curvature:
        work.settings.apply_earth_curvature = False
        warnings.append("earth curvature is taken into account by the local frame of the control CRS; the "
                        "image-space curvature correction was not applied as well")
    for ph in work.photos:
        if ph.approx_eo is not None:
            e = ph.approx_eo
            c, a = orientation_to_local(frame, np.array([[e.X0, e.Y0, e.Z0]]),
                                        np.radians([[e.omega_deg, e.phi_deg, e.kappa_deg]]))
            ph.approx_eo = type(e)(*c[0], *np.degrees(a[0]))
    partial = [g for g in work.points.values() if not g.has_xyz() and (g.X is not None or g.Z is not None)]
    mean_z = np.mean([g.Z for g in project.points.values() if g.Z is not None] or [0.0])

    def place(positions_crs):
        for g0 in project.points.values():
            g = work.points[g0.id]
            if g0.has_xyz():
                xyz = [g0.X, g0.Y, g0.Z]
            elif g0.id in positions_crs:
                p = positions_crs[g0.id]
                xyz = [g0.X if g0.X is not None else p[0], g0.Y if g0.Y is not None else p[1],
                       g0.Z if g0.Z is not None else p[2]]
            elif g0.X is not None and g0.Y is not None:
                xyz = [g0.X, g0.Y, mean_z]
            elif g0.Z is not None:
                o = frame.to_crs(np.zeros((1, 3)))[0]
                xyz = [o[0], o[1], g0.Z]
            else:
                continue
            loc = frame.to_local(np.array([xyz], float))[0]
            # only the coordinates the point was given carry over: the rest were stand-ins
            g.X, g.Y = (float(loc[0]), float(loc[1])) if g0.X is not None and g0.Y is not None else (None, None)
            g.Z = float(loc[2]) if g0.Z is not None else None

    place({})
    report = stage(work, config=config, method=method, progress=progress, cancelled=cancelled)
    if partial:
        solved = {q: frame.to_crs(np.asarray(report.points[q], float)[None])[0] for q in
                  (g.id for g in partial) if q in report.points}
        place(solved)
        report = stage(work, config=config, method=method, progress=progress, cancelled=cancelled)
    # back to the CRS
    ids = list(report.photos)
    if ids:
        C = np.array([[report.photos[p].X0, report.photos[p].Y0, report.photos[p].Z0] for p in ids])
        A = np.radians([[report.photos[p].omega_deg, report.photos[p].phi_deg, report.photos[p].kappa_deg] for p in ids])
        Cc, Ac = orientation_to_crs(frame, C, A)
        for p, c, a in zip(ids, Cc, np.degrees(Ac)):
            report.photos[p] = type(report.photos[p])(*c, *a)
    pids = list(report.points)
    if pids:
        X = frame.to_crs(np.array([report.points[q] for q in pids], float))
        report.points = dict(zip(pids, X))

    def residuals(items):
        out = []
        for it in items:
            g = project.points[it.point_id]
            x = report.points.get(it.point_id)
            if x is None:
                continue
            d = [x[i] - v if v is not None else float("nan") for i, v in enumerate((g.X, g.Y, g.Z))]
            for i, before in enumerate((it.dX, it.dY, it.dZ)):
                if not np.isfinite(before):  # not given, or rejected by data snooping: stays out of the RMSE
                    d[i] = float("nan")
            if g.role == "vertical":
                d[0] = d[1] = float("nan")
            if g.role == "horizontal":
                d[2] = float("nan")
            out.append(PointResidual(it.point_id, it.role, *map(float, d), it.rays))
        return out

    report.control_residuals = residuals(report.control_residuals)
    report.check_residuals = residuals(report.check_residuals)
    report.details["local_frame"] = {"crs": project.control_crs, "origin_geodetic": frame.origin_geodetic.tolist()}
    report.warnings = warnings + report.warnings
    report.message = (report.message + "; " if report.message else "") + \
        f"solved in a local tangent plane of {project.control_crs}"
    return report
