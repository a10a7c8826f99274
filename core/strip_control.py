"""Control tested like every other observation in the strip fit (7-parameter similarity plus the
polynomial strip correction of ``core.strip``).

The fit is a small least-squares problem: observations are the given control coordinates (weights
1/sigma^2, sigma the control's own combined with the model point's), unknowns the similarity and
the polynomial's free terms. At its solution every control coordinate gets its residual
(given - adjusted), redundancy number r = (Q_vv P)_ii, standardised residual (Baarda's w with the
a-priori sigma, or Pope's tau with the fit's sigma0) and minimal detectable blunder. The Jacobian is
taken by central differences of the fitted mapping (the mapping is smooth and has at most 17
parameters), which is exact for the linear terms and to ~1e-10 for the rotation and scale.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import rotation_matrix
from .reliability import R_UNCHECKED, critical_value, minimal_detectable_blunder, tau_critical_value

AXES = "XYZ"


@dataclass
class FitStatistics:
    """The statistics of one strip fit at its solution (observations = (n, 3) coordinates)."""

    v: np.ndarray  # (n, 3) given minus adjusted (m); 0 where not observed
    r: np.ndarray  # (n, 3) redundancy numbers (0 where not observed)
    vpv: float  # v'Pv of the fit
    redundancy: int  # observed coordinates minus parameters
    n_parameters: int

    @property
    def sigma0(self) -> float:
        return float(np.sqrt(self.vpv / self.redundancy)) if self.redundancy > 0 else float("nan")


def _parameters(fit):
    """The fit's parameters as one vector and a function that maps a vector back to the mapping."""
    T = fit.similarity
    poly = fit.polynomial
    if poly is None:
        free_ab, free_cd = [], []
    else:
        d = poly.degree
        free_ab = list(range(2, d + 1)) + [d + 1 + i for i in range(2, d + 1)]
        free_cd = list(range(2, d + 1)) + [d + 2]
    p0 = np.concatenate([[np.log(T.scale)], np.zeros(3), T.translation,
                         poly.ab[free_ab] if poly is not None else [], poly.cd[free_cd] if poly is not None else []])

    def apply(p, model_xyz):
        Ma = rotation_matrix(p[1:4])
        g = np.exp(p[0]) * (model_xyz @ T.rotation.T) @ Ma + p[4:7]
        if poly is None:
            return g
        ab, cd = poly.ab.copy(), poly.cd.copy()
        ab[free_ab] = p[7:7 + len(free_ab)]
        cd[free_cd] = p[7 + len(free_ab):]
        saved = poly.ab, poly.cd
        poly.ab, poly.cd = ab, cd
        try:
            return g + poly.correction(g)
        finally:
            poly.ab, poly.cd = saved

    return p0, apply


def fit_statistics(fit, model_xyz: np.ndarray, ground: np.ndarray, W: np.ndarray) -> FitStatistics:
    """Residuals, redundancy numbers and v'Pv of a strip fit (``core.strip.ControlFit``) at its solution.

    ``W`` (n, 3) are the weights the fit used (0: coordinate not observed)."""
    p0, apply = _parameters(fit)
    pred = apply(p0, model_xyz)
    obs = W > 0
    v = np.where(obs, ground - pred, 0.0)
    u = len(p0)
    J = np.zeros((model_xyz.shape[0], 3, u))
    for j in range(u):
        h = 1e-6 if j < 4 else 1e-3
        dp = np.zeros(u)
        dp[j] = h
        J[:, :, j] = (apply(p0 + dp, model_xyz) - apply(p0 - dp, model_xyz)) / (2 * h)
    A = J.reshape(-1, u)[obs.ravel()]
    w = W[obs]
    N = A.T @ (A * w[:, None])
    Q = np.linalg.pinv(N)
    qll = np.einsum("ij,jk,ik->i", A, Q, A)  # cofactor of the adjusted observations
    r = np.zeros(W.shape)
    r[obs] = np.clip(1.0 - qll * w, 0.0, 1.0)
    red = int(obs.sum()) - u
    vpv = float((W * v * v).sum())
    return FitStatistics(v, r, vpv, red, u)


def standardised_control_residuals(stats: FitStatistics, sigma: np.ndarray, test: str, alpha: float):
    """(standardised residuals (n, 3), critical value): Baarda's w = v / (sigma sqrt r) against the
    normal quantile, or Pope's tau = w / sigma0 against ``tau_critical_value``. nan where r ~ 0."""
    with np.errstate(all="ignore"):
        w = np.where(stats.r > R_UNCHECKED, stats.v / (sigma * np.sqrt(stats.r)), np.nan)
    if test == "tau":
        s0 = stats.sigma0
        return (w / s0 if np.isfinite(s0) and s0 > 0 else np.full_like(w, np.nan)), \
            tau_critical_value(alpha, stats.redundancy)
    return w, critical_value(alpha)


def mdb(sigma: np.ndarray, r: np.ndarray, alpha: float) -> np.ndarray:
    return minimal_detectable_blunder(sigma, r, alpha)
