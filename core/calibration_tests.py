"""Is an estimated camera parameter significant, correlated, determinable? (Qt-free)

Three checks of a self-calibration, on what an adjustment produces:

* :func:`significance_tests` -- Student's t-test of every parameter against zero,
  ``t = |value| / sigma`` against the two-sided critical value at ``alpha`` with the
  adjustment's redundancy as degrees of freedom (the normal distribution without one);
  an insignificant additional parameter is a candidate to switch off.
* :func:`high_correlations` -- the pairs whose correlation exceeds a threshold (95 %, as
  DBAT reports them), from a covariance block that may include other unknowns (the
  camera constant with the projection-centre heights, say).
* :func:`determinability` -- a parameter column (nearly) dependent on the others: from
  the normal matrix, the orientations and points eliminated first (the Schur complement,
  exact for sparse or dense input), then the camera parameters in order, each one's
  remaining information ``1 - R^2`` in the equilibrated matrix compared with a
  tolerance. The principal point of a single flat strip of vertical photos is the
  classic case: a shift of it is a shift of every projection centre. Such parameters are
  reported by name -- with the parameters they depend on -- instead of being estimated
  from noise.

:func:`assess` runs the three and returns a :class:`CalibrationAssessment` that explains
itself (``brief()``, ``warnings``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.special import ndtri, stdtrit  # not scipy.stats: it costs the CLI's start-up a third of a second

DEFAULT_ALPHA = 0.05  # significance level of the parameter t-tests
CORRELATION_THRESHOLD = 0.95  # |correlation| above which a pair is warned of (DBAT's 95 %)
DETERMINABILITY_TOLERANCE = 1e-4  # 1 - R^2 below which a parameter counts as not determinable


@dataclass
class ParameterTest:
    """The t-test of one parameter against zero."""

    name: str
    value: float
    sigma: float
    t: float
    critical: float
    significant: bool
    unit: str = ""

    def line(self) -> str:
        verdict = "significant" if self.significant else "not significant"
        return (f"{self.name} = {self.value:.6g} {self.unit} +- {self.sigma:.3g}: t = {self.t:.2f} "
                f"({verdict}, critical {self.critical:.2f})").replace("  ", " ")


@dataclass
class Correlation:
    first: str
    second: str
    rho: float

    def line(self) -> str:
        return f"{self.first} and {self.second} correlate at {100 * self.rho:.1f} %"


@dataclass
class Determinability:
    """How much of a parameter's information is left when the others are estimated with it."""

    name: str
    information: float  # 1 - R^2 against every other unknown (equilibrated), in [0, 1]
    information_from_orientation: float  # 1 - R^2 against the orientations and points alone
    determinable: bool
    depends_on: list[str] = field(default_factory=list)

    def line(self) -> str:
        if self.determinable:
            return f"{self.name}: determinable (1 - R^2 = {self.information:.2e})"
        on = ", ".join(self.depends_on) if self.depends_on else "the other unknowns"
        return f"{self.name}: not determinable by this block (1 - R^2 = {self.information:.2e}; depends on {on})"


@dataclass
class CalibrationAssessment:
    tests: list[ParameterTest]
    correlations: list[Correlation]
    determinability: list[Determinability]
    alpha: float
    threshold: float

    @property
    def undeterminable(self) -> list[str]:
        return [d.name for d in self.determinability if not d.determinable]

    @property
    def insignificant(self) -> list[str]:
        return [t.name for t in self.tests if not t.significant]

    @property
    def warnings(self) -> list[str]:
        out = [d.line() for d in self.determinability if not d.determinable]
        out += [c.line() for c in self.correlations]
        return out

    def brief(self) -> str:
        lines = [t.line() for t in self.tests] + self.warnings
        return "\n".join(lines)


def significance_tests(names: Sequence[str], values, covariance, alpha: float = DEFAULT_ALPHA,
                       redundancy: Optional[int] = None, units: Optional[Sequence[str]] = None) -> list[ParameterTest]:
    """t-test of every parameter against zero (two-sided, level ``alpha``)."""
    values = np.asarray(values, float)
    sig = np.sqrt(np.diag(np.asarray(covariance, float)))
    if redundancy is not None and redundancy > 0:
        crit = float(stdtrit(redundancy, 1.0 - alpha / 2.0))  # Student's t quantile
    else:
        crit = float(ndtri(1.0 - alpha / 2.0))  # normal quantile
    units = list(units) if units is not None else [""] * len(names)
    out = []
    for n, v, s, u in zip(names, values, sig, units):
        t = abs(v) / s if s > 0 else float("inf")
        out.append(ParameterTest(name=n, value=float(v), sigma=float(s), t=float(t), critical=crit,
                                 significant=bool(t > crit), unit=u))
    return out


def correlation_matrix(covariance) -> np.ndarray:
    c = np.asarray(covariance, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(np.diag(c))
        r = c / np.outer(d, d)
    return np.nan_to_num(r)


def high_correlations(names: Sequence[str], covariance, threshold: float = CORRELATION_THRESHOLD,
                      among: Optional[Sequence[str]] = None) -> list[Correlation]:
    """Pairs with ``|rho| > threshold``, largest first; with ``among`` only pairs that involve one of them."""
    r = correlation_matrix(covariance)
    keep = set(among) if among is not None else None
    out = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if abs(r[i, j]) > threshold and (keep is None or names[i] in keep or names[j] in keep):
                out.append(Correlation(first=names[i], second=names[j], rho=float(r[i, j])))
    return sorted(out, key=lambda c: -abs(c.rho))


def equilibrate(normal):
    """``D N D`` with ``D = diag(N)^-1/2`` (a zero diagonal stays zero): unit diagonal, the same
    dependencies, and a condition number that no longer mixes metres, radians and millimetres."""
    diag = np.asarray(normal.diagonal() if sp.issparse(normal) else np.diag(np.asarray(normal)), float)
    d = np.zeros_like(diag)
    d[diag > 0] = 1.0 / np.sqrt(diag[diag > 0])
    if sp.issparse(normal):
        D = sp.diags(d)
        return (D @ normal @ D).tocsc()
    return np.asarray(normal, float) * np.outer(d, d)


def covariance_from_normal(normal, sigma0: float = 1.0) -> np.ndarray:
    """``sigma0^2 N^-1`` (dense), inverted in the equilibrated form."""
    diag = np.asarray(normal.diagonal() if sp.issparse(normal) else np.diag(np.asarray(normal)), float)
    d = np.zeros_like(diag)
    d[diag > 0] = 1.0 / np.sqrt(diag[diag > 0])
    E = equilibrate(normal)
    E = E.toarray() if sp.issparse(E) else E
    return sigma0 ** 2 * np.linalg.inv(E) * np.outer(d, d)


def reduce_normal(normal, keep: Sequence[int], regression: bool = False):
    """The Schur complement of ``normal`` onto the columns ``keep`` (dense result), the others eliminated.

    With ``regression``: also ``(other, X)``, the eliminated columns and ``X = N_oo^-1 N_ok``, the
    coefficients of the kept columns regressed on them.
    """
    keep = np.asarray(keep, int)
    n = normal.shape[0]
    other = np.setdiff1d(np.arange(n), keep)
    if sp.issparse(normal):
        N = normal.tocsc()
        Nkk = N[keep][:, keep].toarray()
        if not len(other):
            return (Nkk, other, np.zeros((0, len(keep)))) if regression else Nkk
        Noo = N[other][:, other].tocsc()
        Nok = N[other][:, keep].toarray()
        X = spla.splu(Noo).solve(Nok)
        S = Nkk - Nok.T @ X
        return (S, other, X) if regression else S
    N = np.asarray(normal, float)
    Nkk = N[np.ix_(keep, keep)]
    if not len(other):
        return (Nkk.copy(), other, np.zeros((0, len(keep)))) if regression else Nkk.copy()
    Nok = N[np.ix_(other, keep)]
    X = np.linalg.lstsq(N[np.ix_(other, other)], Nok, rcond=None)[0]
    S = Nkk - Nok.T @ X
    return (S, other, X) if regression else S


def determinability(names: Sequence[str], normal, columns: Optional[Sequence[int]] = None,
                    tolerance: float = DETERMINABILITY_TOLERANCE, nuisance: str = "the orientations and points",
                    nuisance_groups: Optional[dict[str, Sequence[int]]] = None) -> list[Determinability]:
    """Which of the parameters ``names`` (columns ``columns`` of ``normal``; all columns by default)
    the normal matrix determines.

    Every other column is eliminated first; then the parameters are taken in order, each
    one's information left after the orientations, points and the *determinable* earlier
    parameters, relative to its own diagonal: ``1 - R^2``. Below ``tolerance`` the
    parameter is reported as not determinable, with the earlier parameters it leans on
    (coefficients of the regression on them) or ``nuisance`` -- or, with ``nuisance_groups``
    ({label: columns of ``normal``}, e.g. ``{"Z0": [...], "X0": [...]}``), the groups that
    explain most of it. The default tolerance 1e-4 flags a parameter whose standard deviation
    is more than 100 times what it would be were the other unknowns known.
    """
    n = normal.shape[0]
    cols = np.arange(n) if columns is None else np.asarray(columns, int)
    if len(cols) != len(names):
        raise ValueError(f"{len(names)} names for {len(cols)} columns")
    Ne = equilibrate(normal)
    E, other, X = reduce_normal(Ne, cols, regression=True)  # E_ii = 1 - R^2 against the nuisance unknowns
    share = None
    if nuisance_groups and len(other):
        Nok = (Ne.tocsc()[other][:, cols].toarray() if sp.issparse(Ne) else np.asarray(Ne)[np.ix_(other, cols)])
        explained = X * Nok  # (other, k): each eliminated column's share of 1 - E_ii
        pos = {c: r for r, c in enumerate(other)}
        share = {g: explained[[pos[c] for c in cs if c in pos]].sum(axis=0) for g, cs in nuisance_groups.items()}
    return _sequential_determinability(names, E, tolerance, nuisance, share)


def determinability_reduced(names: Sequence[str], reduced, diagonal, tolerance: float = DETERMINABILITY_TOLERANCE,
                            nuisance: str = "the orientations and points") -> list[Determinability]:
    """:func:`determinability` from the parameters' normal matrix with every other unknown already
    eliminated (``reduced``, e.g. the border of a bordered bundle system) and the diagonal of their own
    normal matrix before the elimination (``diagonal``): ``E = D^-1/2 reduced D^-1/2``."""
    diag = np.asarray(diagonal, float)
    d = np.zeros_like(diag)
    d[diag > 0] = 1.0 / np.sqrt(diag[diag > 0])
    E = np.asarray(reduced, float) * np.outer(d, d)
    return _sequential_determinability(names, E, tolerance, nuisance, None)


def _sequential_determinability(names, E, tolerance, nuisance, share) -> list[Determinability]:
    """Take the parameters in order: each one's information 1 - R^2 left after the earlier determinable ones."""
    out: list[Determinability] = []
    accepted: list[int] = []
    for i, name in enumerate(names):
        from_orientation = float(E[i, i])
        if accepted:
            A = E[np.ix_(accepted, accepted)]
            b = E[accepted, i]
            coef = np.linalg.solve(A, b)
            info = float(E[i, i] - b @ coef)
        else:
            coef = np.zeros(0)
            info = from_orientation
        ok = info > tolerance
        depends: list[str] = []
        if not ok:
            if from_orientation <= max(10 * tolerance, 2 * info):
                if share:
                    best = max(v[i] for v in share.values())
                    depends += [g for g, v in sorted(share.items(), key=lambda kv: -kv[1][i]) if v[i] > 0.1 * best]
                else:
                    depends.append(nuisance)
            if len(coef):
                weight = np.abs(coef) * np.sqrt(np.diag(E)[accepted] / max(E[i, i], 1e-300))
                depends = [names[accepted[k]] for k in np.argsort(-weight) if weight[k] > 0.1] + depends
        else:
            accepted.append(i)
        out.append(Determinability(name=name, information=max(info, 0.0),
                                   information_from_orientation=max(from_orientation, 0.0), determinable=ok,
                                   depends_on=depends))
    return out


def assess(names: Sequence[str], values, covariance, normal=None, columns: Optional[Sequence[int]] = None,
           alpha: float = DEFAULT_ALPHA, redundancy: Optional[int] = None, units: Optional[Sequence[str]] = None,
           threshold: float = CORRELATION_THRESHOLD, tolerance: float = DETERMINABILITY_TOLERANCE,
           covariance_names: Optional[Sequence[str]] = None, full_covariance=None) -> CalibrationAssessment:
    """The three checks of an estimated camera. ``covariance`` is the camera block; correlations are
    taken from ``full_covariance`` (with ``covariance_names``, e.g. the camera and the projection
    centres) when given, pairs involving a camera parameter only. ``normal`` (with ``columns``, the
    camera's columns in it) gives the determinability; without it that list is empty.
    """
    tests = significance_tests(names, values, covariance, alpha, redundancy, units)
    if full_covariance is not None:
        corr = high_correlations(list(covariance_names), full_covariance, threshold, among=names)
    else:
        corr = high_correlations(list(names), covariance, threshold)
    det = determinability(names, normal, columns, tolerance) if normal is not None else []
    return CalibrationAssessment(tests=tests, correlations=corr, determinability=det, alpha=alpha, threshold=threshold)
