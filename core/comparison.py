"""The method comparison: pairs, triplets, quadruplets and the bundle on one project,
check-point RMSE and time side by side (the question the paper asks of its triplets).

``compare_methods`` solves each method in turn (a method that cannot run -- too few
photos for quadruplets, no control -- gives a row with its reason); ``from_results``
reads the summaries stored in ``project.results`` instead of solving.
"""
from __future__ import annotations

import importlib
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

from .model import METHODS, Project
from .report import SolveError, SolveReport

log = logging.getLogger(__name__)


@dataclass
class MethodResult:
    """One method's outcome; RMSE in metres (None where there are no such points)."""

    method: str
    ok: bool
    message: str
    sigma0: Optional[float] = None
    check_rmse_m: list = field(default_factory=lambda: [None, None, None])
    control_rmse_m: list = field(default_factory=lambda: [None, None, None])
    n_check: int = 0
    seconds: Optional[float] = None  # wall time of the solve
    flagged: int = 0  # image coordinates rejected by data snooping
    report: Optional[SolveReport] = field(default=None, repr=False, compare=False)
    flagged_control: int = 0  # control coordinates rejected by data snooping
    global_test_passed: Optional[bool] = None  # the chi-square test of sigma0 (None: not made)

    @property
    def check_rmse_3d_m(self) -> Optional[float]:
        """sqrt(RMSE_X^2 + RMSE_Y^2 + RMSE_Z^2), None without check points."""
        return _norm(self.check_rmse_m)

    @property
    def control_rmse_3d_m(self) -> Optional[float]:
        return _norm(self.control_rmse_m)


def comparison_basis(results: list[MethodResult]) -> str:
    """"check" when any method has check-point residuals, else "control" (compare those instead)."""
    return "check" if any(r.ok and r.check_rmse_3d_m is not None for r in results) else "control"


def _norm(rmse) -> Optional[float]:
    vals = [v for v in rmse if isinstance(v, (int, float)) and math.isfinite(v)]
    return math.sqrt(sum(v * v for v in vals)) if vals else None


def compare_methods(project: Project, methods=METHODS, progress: Optional[Callable] = None,
                    cancelled: Optional[Callable[[], bool]] = None, keep_reports: bool = False) -> list[MethodResult]:
    """Solve ``project`` with every method; failures become rows with their message."""
    from .solve import METHOD_MODULES, solve_project

    out = []
    for k, m in enumerate(methods):
        if cancelled is not None and cancelled():
            raise SolveError("cancelled")
        if progress is not None:
            progress(k / len(methods), f"comparison: {m}")
        try:  # import the method's module before the clock starts: the time is the solve's
            importlib.import_module(METHOD_MODULES[m])
        except ImportError:
            pass
        t0 = time.perf_counter()
        try:
            rep = solve_project(project, m, cancelled=cancelled)
        except SolveError as exc:
            if cancelled is not None and cancelled():
                raise
            out.append(MethodResult(m, False, str(exc), seconds=time.perf_counter() - t0))
            continue
        except Exception as exc:  # noqa: BLE001 - one broken method must not hide the others
            log.exception("comparison: %s failed", m)
            out.append(MethodResult(m, False, f"{type(exc).__name__}: {exc}", seconds=time.perf_counter() - t0))
            continue
        out.append(MethodResult(m, rep.usable, rep.message, rep.sigma0, rep.check_rmse_m, rep.control_rmse_m,
                                len(rep.check_residuals), time.perf_counter() - t0, len(rep.residuals.flagged_axes),
                                rep if keep_reports else None, len(rep.flagged_control),
                                None if rep.global_test is None else bool(rep.global_test.passed)))
    if progress is not None:
        progress(1.0, "comparison done")
    return out


def from_results(project: Project) -> list[MethodResult]:
    """The comparison from the summaries stored by earlier solves (no timing beyond the stored one)."""
    out = []
    for m in METHODS:
        s = project.results.get(m)
        if not isinstance(s, dict):
            continue
        out.append(MethodResult(m, bool(s.get("usable")), str(s.get("message", "")), s.get("sigma0"),
                                list(s.get("check_rmse_m") or [None] * 3), list(s.get("control_rmse_m") or [None] * 3),
                                0, s.get("solve_seconds"), len(s.get("flagged") or []), None,
                                len(s.get("flagged_control") or []),
                                (s.get("global_test") or {}).get("passed") if isinstance(s.get("global_test"), dict)
                                else None))
    return out
