"""Results that explain themselves: the report every solve returns.

A :class:`SolveReport` carries the adjusted exterior orientations and ground
points, one :class:`ObservationResiduals` table (an entry per image coordinate
pair), control/check point residuals, sigma0, iterations, convergence and
timings; ``brief()`` prints it in a few lines and ``summary()`` gives the JSON
stored in the project and written as ``summary.json``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .errors import TripletError
from .model import ExteriorOrientation

FLAG_BLUNDER = "blunder"
FLAG_INACTIVE = "inactive"
FLAG_LEFT_OUT = "left out"  # active in the document, but the solve could not use it (its point not determined)
NOT_USED = (FLAG_BLUNDER, FLAG_INACTIVE, FLAG_LEFT_OUT)  # the flags of observations the solution did not use


@dataclass
class ObservationResiduals:
    """Per image point (x and y): residual (um), standardised residual, redundancy number.

    ``flag`` is "" (accepted), "blunder" (rejected by data snooping), "inactive"
    (switched off by the operator; residual computed from the solution) or "left out" (active, but
    the solve could not use it: its point was no longer determined, e.g. after data snooping).
    ``mdb_um``: minimal detectable blunder of each coordinate (nan where r ~ 0).
    """

    photo_ids: list[str]
    point_ids: list[str]
    v_um: np.ndarray  # (n, 2) residual = observed - computed, um
    w: np.ndarray  # (n, 2) standardised residual (nan where not defined)
    r: np.ndarray  # (n, 2) redundancy numbers
    flags: list[str]
    flagged_axes: list[tuple[str, str, str]] = field(default_factory=list)  # (photo, point, 'x'|'y')
    mdb_um: Optional[np.ndarray] = None

    def __len__(self):
        return len(self.photo_ids)

    def rows(self):
        for i in range(len(self)):
            yield (self.photo_ids[i], self.point_ids[i], self.v_um[i, 0], self.v_um[i, 1], self.w[i, 0], self.w[i, 1],
                   self.r[i, 0], self.r[i, 1], self.flags[i])


@dataclass
class PointResidual:
    """Ground residual of a control or check point: adjusted/derived minus given (m)."""

    point_id: str
    role: str
    dX: float
    dY: float
    dZ: float
    rays: int


@dataclass
class GlobalTest:
    """The global (chi-square) test of the adjustment: is sigma0 compatible with the a-priori sigmas?

    ``statistic`` = v'Pv = sigma0^2 * redundancy, chi-square with ``redundancy`` degrees of freedom
    when the a-priori sigmas are right and there are no blunders; ``lower``/``upper`` are its two-sided
    bounds at ``alpha``. ``suggested_sigma_image_um`` is the image sigma the data suggest
    (a-priori sigma * sigma0) where the adjustment has image observations.
    """

    statistic: float
    redundancy: int
    lower: float
    upper: float
    alpha: float
    passed: bool
    sigma0: float
    suggested_sigma_image_um: Optional[float] = None

    def line(self) -> str:
        verdict = "passed" if self.passed else "REJECTED"
        text = (f"global test {verdict}: v'Pv {self.statistic:.1f} with {self.redundancy} degrees of freedom, "
                f"bounds [{self.lower:.1f}, {self.upper:.1f}] at alpha {self.alpha:g} (sigma0 {self.sigma0:.3f})")
        if not self.passed and self.suggested_sigma_image_um:
            text += f"; the data suggest an image sigma of {self.suggested_sigma_image_um:.2f} um"
        return text

    def as_json(self) -> dict:
        return {"statistic": self.statistic, "redundancy": self.redundancy, "lower": self.lower,
                "upper": self.upper, "alpha": self.alpha, "passed": self.passed, "sigma0": self.sigma0,
                "suggested_sigma_image_um": self.suggested_sigma_image_um}


@dataclass
class ControlTest:
    """One control coordinate tested like any other observation (metres).

    ``v_m`` = given minus adjusted, ``r`` its redundancy number, ``w`` the standardised residual
    (Baarda's w with the a-priori sigma, or Pope's tau with sigma0, as ``SolveReport.snooping`` says),
    ``mdb_m`` the minimal detectable blunder; ``flagged``: rejected by data snooping.
    """

    point_id: str
    axis: str  # "X", "Y" or "Z"
    v_m: float
    sigma_m: float
    r: float
    w: float
    mdb_m: float
    flagged: bool = False

    def as_json(self) -> dict:
        return {"point": self.point_id, "axis": self.axis, "v_m": self.v_m, "sigma_m": self.sigma_m, "r": self.r,
                "w": self.w, "mdb_m": self.mdb_m, "flagged": self.flagged}


@dataclass
class OrientationTest:
    """One direct observation of a photo's orientation (a GNSS position, an INS attitude, a prior element)
    tested like any other observation: ``v`` observed minus adjusted in ``unit`` (m, or degrees for angles)."""

    photo_id: str
    element: str  # e.g. "Z0 (GNSS)", "kappa (INS)", "X0 (prior)"
    v: float
    sigma: float
    r: float
    w: float
    mdb: float
    unit: str = "m"
    flagged: bool = False

    def as_json(self) -> dict:
        return {"photo": self.photo_id, "element": self.element, "v": self.v, "sigma": self.sigma, "r": self.r,
                "w": self.w, "mdb": self.mdb, "unit": self.unit, "flagged": self.flagged}


@dataclass
class SolveReport:
    method: str
    usable: bool
    message: str
    sigma0: float  # a posteriori, unitless (1 = as the a-priori image sigma)
    iterations: int
    converged: bool
    redundancy: int
    solve_seconds: float
    photos: dict[str, ExteriorOrientation]  # ground system
    points: dict[str, np.ndarray]  # id -> (3,) ground coordinates
    point_roles: dict[str, str]
    residuals: ObservationResiduals
    control_residuals: list[PointResidual] = field(default_factory=list)
    check_residuals: list[PointResidual] = field(default_factory=list)
    photo_sigmas: dict[str, np.ndarray] = field(default_factory=dict)  # id -> (6,) X0 Y0 Z0 (m) omega phi kappa (deg)
    point_sigmas: dict[str, np.ndarray] = field(default_factory=dict)  # id -> (3,) m
    counts: dict[str, Any] = field(default_factory=dict)  # unknowns, observations, ... (method-specific)
    details: dict[str, Any] = field(default_factory=dict)  # windows, joins, strip fit ... (method-specific)
    warnings: list[str] = field(default_factory=list)
    global_test: Optional[GlobalTest] = None
    control_tests: list[ControlTest] = field(default_factory=list)
    # snooping: {"test": "w"|"tau", "alpha": .., "critical": .., "removed": n, "reason": "why this test"}
    snooping: dict[str, Any] = field(default_factory=dict)
    cameras: list[Any] = field(default_factory=list)  # self-calibration: core.self_calibration.EstimatedCamera each
    orientation_tests: list[OrientationTest] = field(default_factory=list)  # GNSS/INS and prior EO observations

    @property
    def flagged_control(self) -> list[tuple[str, str]]:
        """Control coordinates rejected by data snooping: [(point, axis), ...], axis X, Y or Z."""
        return [(c.point_id, c.axis) for c in self.control_tests if c.flagged]

    @staticmethod
    def rmse(items: list[PointResidual]) -> list[Optional[float]]:
        if not items:
            return [None, None, None]
        d = np.array([[p.dX, p.dY, p.dZ] for p in items], float)
        return [float(v) for v in np.sqrt(np.nanmean(d * d, axis=0))]

    @property
    def check_rmse_m(self) -> list[Optional[float]]:
        return self.rmse(self.check_residuals)

    @property
    def control_rmse_m(self) -> list[Optional[float]]:
        return self.rmse(self.control_residuals)

    def brief(self) -> str:
        """A few lines for the console and the log."""
        status = "converged" if self.converged else "NOT converged"
        lines = [
            f"{self.method}: {status} in {self.iterations} iteration(s), sigma0 {self.sigma0:.4f}, "
            f"redundancy {self.redundancy}, {self.solve_seconds * 1e3:.1f} ms",
        ]
        if self.message:
            lines.append(f"  {self.message}")
        if self.details.get("count_table"):
            lines += ["  " + line for line in str(self.details["count_table"]).splitlines()]
        for label, items in (("control", self.control_residuals), ("check", self.check_residuals)):
            if items:
                r = self.rmse(items)
                lines.append(f"  {label} RMSE X {r[0]:.3f}  Y {r[1]:.3f}  Z {r[2]:.3f} m over {len(items)} points")
        if self.residuals.flagged_axes:
            shown = ", ".join(f"{p}/{q}/{a}" for p, q, a in self.residuals.flagged_axes[:8])
            lines.append(f"  flagged {len(self.residuals.flagged_axes)}: {shown}")
        if self.global_test is not None:
            lines.append("  " + self.global_test.line())
        if self.flagged_control:
            shown = ", ".join(f"{p}/{a}" for p, a in self.flagged_control[:8])
            lines.append(f"  flagged control {len(self.flagged_control)}: {shown}")
        lines += ["  " + line for line in (self.not_located_line(), self.snooping_line()) if line]
        for cam in self.cameras:  # self-calibration: the estimated camera with sigmas, tests, correlations
            lines += ["  " + line for line in cam.lines()]
        if self.orientation_tests:
            lines.append("  " + self.orientation_line())
        for w in self.warnings[:10]:
            lines.append(f"  warning: {w}")
        return "\n".join(lines)

    def not_located_line(self) -> str:
        """The strip methods' errors detected whose image cannot be told, counted ("" without any)."""
        removed, kept = self.counts.get("not_located_removed", 0), self.counts.get("not_located_kept", 0)
        if not (removed or kept):
            return ""
        return (f"detected, not located on one image: {removed} tie point(s) removed with all their images in that "
                f"window, {kept} control/check point(s) kept (see the warnings)")

    def snooping_line(self) -> str:
        """What data snooping did and why, where it removed something or the global test rejects ("" else)."""
        s = self.snooping
        if not s.get("test") or not (s.get("removed") or not (self.global_test is None or self.global_test.passed)):
            return ""
        crit = f", critical {s['critical']:.2f}" if isinstance(s.get("critical"), (int, float)) else ""
        return f"data snooping: {s['test']}-test{crit}, {s.get('removed', 0)} removed: {s.get('reason', '')}"

    def orientation_line(self) -> str:
        """One line on the direct observations of the orientation (GNSS/INS): RMS of v per element, flagged."""
        rms = self.details.get("orientation_rms", {})
        flagged = [t for t in self.orientation_tests if t.flagged]
        parts = ", ".join(f"{e} {v:.3f}" for e, v in rms.items())
        text = f"GNSS/INS observations: {len(self.orientation_tests)}, RMS of v {parts}"
        if flagged:
            text += "; flagged " + ", ".join(f"{t.photo_id}/{t.element}" for t in flagged[:8])
        return text

    def summary(self) -> dict:
        """JSON-ready summary (the `summary.json` contract plus counts)."""
        from .project_file import as_json_value

        return as_json_value({
            "method": self.method,
            "usable": self.usable,
            "message": self.message,
            "sigma0": self.sigma0,
            "iterations": self.iterations,
            "converged": self.converged,
            "redundancy": self.redundancy,
            "solve_seconds": self.solve_seconds,
            "check_rmse_m": self.check_rmse_m,
            "control_rmse_m": self.control_rmse_m,
            "flagged": [list(f) for f in self.residuals.flagged_axes],
            "flagged_control": [list(f) for f in self.flagged_control],
            "control_tests": [c.as_json() for c in self.control_tests],
            "orientation_tests": [t.as_json() for t in self.orientation_tests],
            "cameras": [c.as_json() for c in self.cameras],
            "global_test": self.global_test.as_json() if self.global_test else None,
            "snooping": self.snooping,
            "counts": self.counts,
            "warnings": self.warnings,
            "solved_at": _now(),
            # the solution itself, so that a saved project keeps its orientation
            "photos": {p: list(e.as_tuple()) for p, e in self.photos.items()},
            "points": {q: [float(v) for v in x] for q, x in self.points.items()},
        })


def _now() -> str:
    import datetime

    return datetime.datetime.now().isoformat(timespec="seconds")


def stored_solution(results: dict) -> tuple[Optional[str], dict[str, ExteriorOrientation], dict[str, np.ndarray]]:
    """The newest solve stored in a project's results: (method, photo EO, point coordinates).

    ``results`` is ``Project.results`` (method -> summary); entries without a solution (older files)
    are skipped. Returns (None, {}, {}) when there is none.
    """
    best = None
    for method, s in (results or {}).items():
        if isinstance(s, dict) and isinstance(s.get("photos"), dict):
            if best is None or str(s.get("solved_at", "")) >= str(best[1].get("solved_at", "")):  # later wins ties
                best = (method, s)
    if best is None:
        return None, {}, {}
    method, s = best
    photos = {}
    for p, v in s["photos"].items():
        if isinstance(v, list) and len(v) == 6 and all(isinstance(x, (int, float)) for x in v):
            photos[p] = ExteriorOrientation(*map(float, v))
    points = {}
    for q, v in (s.get("points") or {}).items():
        if isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v):
            points[q] = np.array(v, float)
    return method, photos, points


class SolveError(TripletError):
    """A solve that cannot be done or cannot converge; the message says why and names the photos."""

    def __init__(self, message: str, photos: Optional[list[str]] = None):
        self.photos = list(photos or [])
        super().__init__(message)
