"""Reliability of least-squares adjustments (Baarda): redundancy numbers,
standardised residuals, data snooping, minimal detectable blunders.

For observations l with weights P and the design matrix A, the cofactor of the
residuals is Q_vv = P^-1 - A (A^T P A)^-1 A^T; the redundancy number of an
observation is r_i = (Q_vv P)_ii (between 0: not checked, and 1: fully checked;
they sum to the redundancy n - u). The standardised residual
w_i = v_i / (sigma_i sqrt(r_i)) is N(0, 1) without blunders (Baarda uses the
a-priori sigma; the operator may also look at the a-posteriori version).
"""
from __future__ import annotations

from functools import lru_cache
from statistics import NormalDist

import numpy as np

R_UNCHECKED = 1e-3  # redundancy numbers below this count as "cannot be checked"
INSEPARABLE_RHO = 0.95  # |correlation| of two w-tests from which on their alternatives cannot be told apart
#                         (Baarda's separability): the error is detected, its observation not located


def critical_value(alpha: float) -> float:
    """Two-sided normal quantile for data snooping (alpha 0.001 -> 3.29)."""
    return float(NormalDist().inv_cdf(1.0 - alpha / 2.0))


def non_centrality(alpha: float, power: float = 0.80) -> float:
    """Baarda's delta0 for a test of size alpha and the given power (0.001, 0.8 -> 4.13)."""
    return critical_value(alpha) + float(NormalDist().inv_cdf(power))


def standardised_residuals(v: np.ndarray, sigma: np.ndarray, r: np.ndarray) -> np.ndarray:
    """w = v / (sigma sqrt(r)); nan where r is ~0 (the observation is not checked)."""
    v, sigma, r = np.broadcast_arrays(np.asarray(v, float), np.asarray(sigma, float), np.asarray(r, float))
    out = np.full(v.shape, np.nan)
    ok = r > R_UNCHECKED
    out[ok] = v[ok] / (sigma[ok] * np.sqrt(r[ok]))
    return out


def minimal_detectable_blunder(sigma: np.ndarray, r: np.ndarray, alpha: float, power: float = 0.80) -> np.ndarray:
    """MDB = delta0 sigma / sqrt(r): the smallest blunder data snooping finds with that power."""
    sigma, r = np.broadcast_arrays(np.asarray(sigma, float), np.asarray(r, float))
    out = np.full(sigma.shape, np.nan)
    ok = r > R_UNCHECKED
    out[ok] = non_centrality(alpha, power) * sigma[ok] / np.sqrt(r[ok])
    return out


def worst_outlier(w: np.ndarray, alpha: float, eligible: np.ndarray | None = None):
    """Index (flat) of the largest |w| above the critical value, or None."""
    a = np.abs(np.asarray(w, float))
    if eligible is not None:
        a = np.where(eligible, a, np.nan)
    if not np.isfinite(a).any():
        return None
    i = int(np.nanargmax(a))
    return i if a.flat[i] > critical_value(alpha) else None


def global_test(sigma0: float, redundancy: int, alpha: float = 0.05, sigma_image_um: float | None = None):
    """The chi-square test of v'Pv = sigma0^2 * redundancy against its a-priori expectation.

    Two-sided at ``alpha``; returns a :class:`core.report.GlobalTest` (None without redundancy).
    ``sigma_image_um``: the a-priori image sigma, to suggest the one the data support.
    """
    from .report import GlobalTest

    if redundancy <= 0 or not np.isfinite(sigma0):
        return None
    stat = float(sigma0) ** 2 * redundancy
    lower, upper = chi2_quantile(alpha / 2.0, redundancy), chi2_quantile(1.0 - alpha / 2.0, redundancy)
    suggested = float(sigma_image_um * sigma0) if sigma_image_um else None
    return GlobalTest(stat, int(redundancy), lower, upper, float(alpha), bool(lower <= stat <= upper),
                      float(sigma0), suggested)


def tau_critical_value(alpha: float, redundancy):
    """Pope's tau-test: the critical value of tau = v / (sigma0_hat sqrt(q_vv)) for redundancy f.

    tau^2 (f - 1) / (f - tau^2) is Fisher-distributed; equivalently
    tau_c = sqrt(f) t / sqrt(f - 1 + t^2) with t Student's t quantile (1 - alpha/2, f - 1).
    ``redundancy`` may be an array (one value each); f <= 1 gives infinity (nothing can be tested).
    """
    from scipy.special import stdtrit

    f = np.asarray(redundancy, float)
    with np.errstate(all="ignore"):
        tq = stdtrit(np.maximum(f - 1, 1), 1.0 - alpha / 2.0)
        tau = np.where(f > 1, np.sqrt(f) * tq / np.sqrt(f - 1 + tq * tq), np.inf)
    return float(tau) if tau.ndim == 0 else tau


def t_critical_value(alpha: float, dof):
    """Two-sided Student's t quantile (1 - alpha/2, ``dof``): the critical value of a residual standardised
    with a sigma0 estimated independently of it from ``dof`` degrees of freedom (an array: one each)."""
    from scipy.special import stdtrit

    t = stdtrit(np.maximum(np.asarray(dof, float), 1.0), 1.0 - alpha / 2.0)
    return float(t) if np.ndim(t) == 0 else t


def robust_sigma0(w) -> float:
    """sigma0 from standardised residuals (Baarda's w, unit variance when the a-priori sigma is right) by
    their median absolute value, 1.4826 median |w|: robust to a few gross errors. nan without any."""
    a = np.abs(np.asarray(w, float).ravel())
    return float(1.482602218505602 * np.median(a)) if a.size else float("nan")


def chi2_quantile(p: float, dof):
    """The p-quantile of the chi-square distribution with ``dof`` degrees of freedom (an array: one each).

    Through ``scipy.special`` (chi2 = 2 Gamma(dof / 2)): importing ``scipy.stats`` costs a second.
    """
    if np.ndim(dof) == 0:
        return _chi2_quantile_scalar(float(p), float(dof))
    from scipy.special import gammaincinv

    return 2.0 * gammaincinv(np.asarray(dof, float) / 2.0, p)


@lru_cache(maxsize=4096)
def _chi2_quantile_scalar(p: float, dof: float) -> float:
    """``chi2_quantile`` of one redundancy, remembered: the windows' global tests ask for the same few
    (each window's own redundancy, and the rest of the strip's) every snooping round, and the inverse of the
    incomplete gamma function takes about 0.1 ms at a redundancy of thousands."""
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2.0, p))


def above_upper_bound(sigma0, redundancy, alpha: float = 0.05) -> np.ndarray:
    """Where v'Pv = sigma0^2 * redundancy is above the upper bound of the two-sided global test at ``alpha``
    (one adjustment, or an array of independent ones): gross errors or an optimistic a-priori sigma.
    False without redundancy or sigma0."""
    s0, f = np.broadcast_arrays(np.asarray(sigma0, float), np.asarray(redundancy, float))
    ok = (f > 0) & np.isfinite(s0)
    with np.errstate(all="ignore"):
        return ok & (np.where(ok, s0, 0.0) ** 2 * f > _chi2_quantiles(1.0 - alpha / 2.0, np.maximum(f, 1.0)))


def _chi2_quantiles(p: float, dof: np.ndarray) -> np.ndarray:
    """``chi2_quantile`` of many redundancies, once per distinct value where they are few (many
    adjustments of one layout share a few)."""
    values, which = np.unique(dof, return_inverse=True)
    if len(values) > 64:
        return chi2_quantile(p, dof)
    return np.array([_chi2_quantile_scalar(p, float(f)) for f in values])[which].reshape(dof.shape)


def round_test(gt) -> str:
    """The test of one snooping round under "auto", from the global test ``gt`` on the current sigma0.

    Pope's tau (sigma0 estimated) only while v'Pv is above the upper bound (gross errors or an optimistic
    a-priori sigma); Baarda's w with the a-priori sigma while the global test accepts it, and also below
    the lower bound: a sigma0 under 1 is no sign of gross errors, and tau there would judge the sound
    observations by a sigma0 that shrinks with every removal (each round's removals shave the tail of
    the residuals, and sigma0 falls further). ``above_upper_bound`` gives it for many adjustments at once.
    """
    return "tau" if gt is not None and bool(above_upper_bound(gt.sigma0, gt.redundancy, gt.alpha)) else "w"


PESSIMISTIC_SIGMA0 = ("sigma0 is below the lower bound (the a-priori sigma is pessimistic), so Baarda's w-test with "
                      "the a-priori sigma, which then removes less rather than more")


def auto_snooping_reason(before: str, removed_by_test: dict, tau_used: str, gt1, subject: str, after: str,
                         tau_judged: str) -> str:
    """Why "auto" snooping used the tests it used, as the bundle and the windows say it: ``before`` (the global
    test before snooping), the removals by test (``tau_used``: how the tau-test judged while the global test
    rejected the a-priori sigma), and what ``subject`` (the global test after) says, ``after`` its figures;
    ``tau_judged`` names the tau-test where the a-priori sigma still looks optimistic."""
    used = []
    if removed_by_test.get("tau"):
        used.append(f"{tau_used} ({removed_by_test['tau']} removed)")
    if removed_by_test.get("w"):
        used.append(f"Baarda's w-test with the a-priori sigma while it did not ({removed_by_test['w']} removed)")
    text = before + "; " + ("; ".join(used) if used else "no observation failed its test")
    if gt1 is None:
        return text
    if gt1.passed:
        return text + f"; after snooping {subject} accepts the a-priori sigma ({after})"
    if round_test(gt1) == "tau":
        return text + (f"; after snooping {subject} still rejects the a-priori sigma ({after}): the a-priori sigma "
                       f"looks too optimistic, so {tau_judged} judged the observations by the precision the data show")
    text += f"; after snooping {after}: {PESSIMISTIC_SIGMA0}"
    if gt1.suggested_sigma_image_um:
        text += (f" (and misses blunders it would find with the image sigma the data suggest, "
                 f"{gt1.suggested_sigma_image_um:.2f} um: solve again with it to test at that precision)")
    return text
