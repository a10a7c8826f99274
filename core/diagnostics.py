"""What an operator looks at after a solve, as plain rows: one table per image coordinate
pair, per point, per photo and per window, plus the series the plots draw.

Everything here is derived from a :class:`core.report.SolveReport` and the project as it
is *now* (an observation switched off since the solve shows as inactive at once). The GUI
tables (``app.residuals_panel``), the plots and the HTML report (``core.html_report``) all
read these rows, so they always agree. Residuals in micrometres (image), ground residuals
in metres, standardised residuals w unitless (N(0, 1) without blunders).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Optional

import numpy as np

from .model import Project
from .reliability import critical_value
from .report import FLAG_BLUNDER, FLAG_INACTIVE, FLAG_LEFT_OUT, SolveReport
from .window import window_label


def report_critical_value(project: Project, report: SolveReport) -> float:
    """The critical |w| of the solve's data snooping (the report's, else from the project's alpha)."""
    c = report.details.get("critical_value") if isinstance(report.details, dict) else None
    return float(c) if isinstance(c, (int, float)) else critical_value(project.settings.snooping_alpha)


@dataclass
class ObservationRow:
    """One image point of one photo: residual v (um, observed - computed, photo x right / y up),
    standardised residual w, redundancy numbers r, minimal detectable blunder (um)."""

    photo: str
    point: str
    role: str
    v_um: tuple[float, float]
    w: tuple[float, float]
    r: tuple[float, float]
    mdb_um: tuple[float, float]
    flag: str  # the solve's: "", "blunder", "inactive", "left out"
    active: bool  # the document's state now
    sigma_um: float  # a-priori sigma of each coordinate

    @property
    def max_abs_w(self) -> float:
        a = [abs(x) for x in self.w if math.isfinite(x)]
        return max(a) if a else float("nan")

    @property
    def state(self) -> str:
        """What the operator sees in the flag column: the document's switch wins over the solve."""
        if not self.active:
            return FLAG_INACTIVE if self.flag in (FLAG_INACTIVE, FLAG_LEFT_OUT) else "inactive (re-solve pending)"
        if self.flag == FLAG_INACTIVE:
            return "active (re-solve pending)"
        if self.flag == FLAG_LEFT_OUT:
            return "left out by the solve"  # its point was not determined: no re-solve changes that by itself
        return self.flag


def observation_rows(project: Project, report: SolveReport) -> list[ObservationRow]:
    """A row per image point of the report, with the document's current active state."""
    res = report.residuals
    measurements = {(p.id, m.point_id): m for p, m in project.iter_measurements()}
    default_sigma = project.settings.image_sigma_um
    mdb = res.mdb_um if res.mdb_um is not None else np.full((len(res), 2), np.nan)
    rows = []
    for i in range(len(res)):
        ph, pt = res.photo_ids[i], res.point_ids[i]
        m = measurements.get((ph, pt))
        active = m.active if m is not None else res.flags[i] != FLAG_INACTIVE
        sigma = m.sigma_um if m is not None and m.sigma_um else default_sigma
        role = report.point_roles.get(pt) or project.point_role(pt)
        rows.append(ObservationRow(ph, pt, role, (float(res.v_um[i, 0]), float(res.v_um[i, 1])),
                                   (float(res.w[i, 0]), float(res.w[i, 1])), (float(res.r[i, 0]), float(res.r[i, 1])),
                                   (float(mdb[i, 0]), float(mdb[i, 1])), res.flags[i], bool(active), float(sigma)))
    return rows


def is_flagged(row: ObservationRow, critical: float) -> bool:
    """Rejected by data snooping, or a standardised residual above the critical value."""
    return row.flag == FLAG_BLUNDER or (math.isfinite(row.max_abs_w) and row.max_abs_w > critical)


@dataclass
class PointRow:
    """One ground point: its rays, adjusted coordinates, and (control/check) ground residual (m)."""

    point: str
    role: str
    rays: int  # active image observations now
    xyz: Optional[np.ndarray]
    d_m: tuple[float, float, float]  # adjusted (or derived) minus given; nan where not given
    sigma_m: tuple[float, float, float]  # from the report's covariance (bundle), nan otherwise
    max_abs_w: float
    flagged: int  # observations flagged by the solve


def point_rows(project: Project, report: SolveReport, critical: Optional[float] = None) -> list[PointRow]:
    crit = report_critical_value(project, report) if critical is None else critical
    ground = {p.point_id: p for p in report.control_residuals + report.check_residuals}
    obs = observation_rows(project, report)
    by_point: dict[str, list[ObservationRow]] = {}
    for o in obs:
        by_point.setdefault(o.point, []).append(o)
    rays = {}
    for _, m in project.iter_measurements():
        if m.active:
            rays[m.point_id] = rays.get(m.point_id, 0) + 1
    ids = sorted(set(by_point) | set(report.points), key=_natural)
    out = []
    nan3 = (float("nan"),) * 3
    for q in ids:
        g = ground.get(q)
        d = (g.dX, g.dY, g.dZ) if g is not None else nan3
        s = report.point_sigmas.get(q)
        ws = [o.max_abs_w for o in by_point.get(q, []) if math.isfinite(o.max_abs_w)]
        out.append(PointRow(q, report.point_roles.get(q) or project.point_role(q), rays.get(q, 0),
                            report.points.get(q), tuple(float(x) for x in d),
                            tuple(float(x) for x in s) if s is not None else nan3,
                            max(ws) if ws else float("nan"),
                            sum(1 for o in by_point.get(q, []) if is_flagged(o, crit))))
    return out


@dataclass
class PhotoRow:
    """One photo: its share of v^T P v and a local sigma0 = sqrt(sum (v/sigma)^2 / sum r)
    over its active observations (the photo's part of the global estimate)."""

    photo: str
    strip: int
    position: int
    points: int  # active image points now
    vtpv: float
    share: float  # of the whole v^T P v, 0..1
    sigma0: float
    max_abs_w: float
    flagged: int
    resection_sigma0: float  # strip methods: the sigma0 of the photo's final resection


def photo_rows(project: Project, report: SolveReport, critical: Optional[float] = None) -> list[PhotoRow]:
    crit = report_critical_value(project, report) if critical is None else critical
    obs = observation_rows(project, report)
    acc: dict[str, list[float]] = {}
    for o in obs:
        a = acc.setdefault(o.photo, [0.0, 0.0, float("nan"), 0.0])
        if o.active and o.flag == "":  # in the adjustment: not rejected by snooping nor switched off
            v = np.asarray(o.v_um) / o.sigma_um
            if np.isfinite(v).all():
                a[0] += float(v @ v)
                a[1] += float(np.nansum(o.r))
        if math.isfinite(o.max_abs_w):
            a[2] = o.max_abs_w if not math.isfinite(a[2]) else max(a[2], o.max_abs_w)
        a[3] += is_flagged(o, crit)
    total = sum(a[0] for a in acc.values()) or float("nan")
    res_s0 = report.details.get("resection_sigma0", {}) if isinstance(report.details, dict) else {}
    out = []
    for p in sorted(project.photos, key=lambda p: (p.strip, p.position)):
        a = acc.get(p.id, [0.0, 0.0, float("nan"), 0.0])
        out.append(PhotoRow(p.id, p.strip, p.position, sum(1 for m in p.points() if m.active), a[0],
                            a[0] / total if math.isfinite(total) else float("nan"),
                            math.sqrt(a[0] / a[1]) if a[1] > 1e-9 else float("nan"), a[2], int(a[3]),
                            float(res_s0.get(p.id, float("nan")))))
    return out


@dataclass
class WindowRow:
    """One window (pair, triplet, quadruplet) of a strip method and its join onto the next one.

    The join figures are the cantilever discrepancies of the *next* window fitted onto the
    strip: RMS and maximum in model units (base = 1) and in metres (times the strip's scale).
    """

    index: int
    photos: list[str]
    sigma0: float
    redundancy: int
    iterations: int
    converged: bool
    rejected: int
    join_rms_model: float = float("nan")
    join_max_model: float = float("nan")
    join_rms_m: float = float("nan")
    join_max_m: float = float("nan")
    join_scale: float = float("nan")
    next_photos: list[str] = field(default_factory=list)


def window_rows(project: Project, report: SolveReport) -> list[WindowRow]:
    """Empty for the bundle (it has no windows)."""
    d = report.details if isinstance(report.details, dict) else {}
    windows = d.get("windows") or []
    joins = {tuple(j["photos"]): j for j in d.get("joins") or []}
    strip_of = {p.id: p.strip for p in project.photos}
    scale_of_strip = {}
    for f in d.get("control_fit") or []:
        s = strip_of.get(f["photos"][0])
        if s is not None:
            scale_of_strip[s] = float(f.get("scale", float("nan")))
    out = []
    for i, w in enumerate(windows):
        row = WindowRow(i + 1, list(w["photos"]), float(w["sigma0"]), int(w.get("redundancy", 0)),
                        int(w.get("iterations", 0)), bool(w.get("converged", True)), len(w.get("rejected") or []))
        if i + 1 < len(windows):
            nxt = windows[i + 1]
            j = joins.get(tuple(nxt["photos"]))
            if j is not None and strip_of.get(nxt["photos"][0]) == strip_of.get(w["photos"][0]):
                scale = scale_of_strip.get(strip_of.get(w["photos"][0]), float("nan"))
                row.join_rms_model, row.join_max_model = float(j["rms_model"]), float(j["max_model"])
                row.join_rms_m, row.join_max_m = row.join_rms_model * scale, row.join_max_model * scale
                row.join_scale = float(j["scale"])
                row.next_photos = list(nxt["photos"])
        out.append(row)
    return out


# ----------------------------------------------------------------------------- series for plots
def finite_w(report: SolveReport, only_active: bool = True) -> np.ndarray:
    """All finite standardised residuals (x and y) of the report, flattened."""
    res = report.residuals
    w = np.asarray(res.w, float)
    if only_active and len(res):
        keep = np.array([f not in (FLAG_INACTIVE, FLAG_LEFT_OUT) for f in res.flags])
        w = w[keep]
    w = w.ravel()
    return w[np.isfinite(w)]


def histogram(w: np.ndarray, bin_width: float = 0.5, limit: float = 5.0):
    """Counts of w in bins of ``bin_width`` over [-L, L] (values beyond go to the outer bins),
    and the expected counts of N(0, 1) for the same number of values. Returns
    (edges, counts, expected)."""
    w = np.asarray(w, float)
    lim = max(limit, math.ceil(np.abs(w).max() / bin_width) * bin_width if len(w) else limit)
    lim = min(lim, 4 * limit)
    edges = np.arange(-lim, lim + bin_width / 2, bin_width)
    counts, _ = np.histogram(np.clip(w, edges[0], edges[-1]), bins=edges)
    nd = NormalDist()
    expected = len(w) * np.array([nd.cdf(b) - nd.cdf(a) for a, b in zip(edges[:-1], edges[1:])])
    return edges, counts, expected


def normal_curve(n: int, bin_width: float, lim: float, samples: int = 200):
    """x, y of the N(0, 1) density scaled to ``n`` values in bins of ``bin_width``."""
    x = np.linspace(-lim, lim, samples)
    return x, n * bin_width * np.exp(-0.5 * x * x) / math.sqrt(2 * math.pi)


def strip_axis(report: SolveReport) -> tuple[np.ndarray, np.ndarray]:
    """Origin (the first photo's centre, XY) and unit direction of the flight line (principal axis
    of the projection centres, pointing from the first photo to the last)."""
    ids = list(report.photos)
    c = np.array([[report.photos[p].X0, report.photos[p].Y0] for p in ids], float)
    if len(c) < 2:
        return (c[0] if len(c) else np.zeros(2)), np.array([1.0, 0.0])
    _, _, vt = np.linalg.svd(c - c.mean(0), full_matrices=False)
    axis = vt[0]
    if (c[-1] - c[0]) @ axis < 0:
        axis = -axis
    origin = c[np.argmin((c - c.mean(0)) @ axis)]
    return origin, axis


def along_strip(report: SolveReport, xy: np.ndarray) -> np.ndarray:
    """Distance (m) along the flight line of ground positions ``xy`` (n, 2)."""
    origin, axis = strip_axis(report)
    return (np.atleast_2d(xy) - origin) @ axis


@dataclass
class CheckError:
    point: str
    along_m: float
    d_m: tuple[float, float, float]


def check_errors_along_strip(report: SolveReport) -> list[CheckError]:
    """Check-point errors (derived minus given, m) ordered along the strip."""
    out = []
    for c in report.check_residuals:
        x = report.points.get(c.point_id)
        if x is None:
            continue
        out.append(CheckError(c.point_id, float(along_strip(report, np.asarray(x)[None, :2])[0]), (c.dX, c.dY, c.dZ)))
    return sorted(out, key=lambda e: e.along_m)


def window_sigma_series(report: SolveReport) -> tuple[list[str], np.ndarray]:
    """Labels ("8936, 8937, 8938", as every message names a window) and sigma0 of every window, in strip order."""
    d = report.details if isinstance(report.details, dict) else {}
    ws = d.get("windows") or []
    return [window_label(w["photos"]) for w in ws], np.array([float(w["sigma0"]) for w in ws])


def _natural(s: str):
    """Sort key: '2' before '10', text in between."""
    import re

    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]
