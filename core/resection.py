"""Space resection (step 9 of the paper): each photo's exterior orientation from
ground coordinates of the points it sees, by least squares over the collinearity
equations, batched over all photos (a 6 x 6 normal system per photo).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .batched import SUBSET_SHARE, GroupStack
from .geometry import collinearity_jacobian, collinearity_staged


@dataclass
class ResectionResult:
    eo: np.ndarray  # (m, 6) X0 Y0 Z0 omega phi kappa (rad)
    sigma0: np.ndarray  # (m,) per photo
    redundancy: np.ndarray  # (m,)
    sigmas: np.ndarray  # (m, 6) standard deviations (sigma0 a posteriori)
    v_mm: np.ndarray  # (n, 2) residuals of the observations used
    iterations: int
    converged: np.ndarray  # (m,) bool


def resect(photo: np.ndarray, xy_mm: np.ndarray, points: np.ndarray, focal_mm: np.ndarray, start_eo: np.ndarray,
           sigma_mm: np.ndarray | None = None, max_iterations: int = 30, tolerance: float = 1e-9) -> ResectionResult:
    """Resect ``m = len(start_eo)`` photos. ``photo`` (n,) indexes start_eo; ``points`` (n, 3) ground
    coordinates of each observation's point; ``focal_mm`` (m,) per photo."""
    m = len(start_eo)
    eo = np.array(start_eo, float)
    w = np.ones(len(photo)) if sigma_mm is None else 1.0 / np.asarray(sigma_mm, float) ** 2
    converged = np.zeros(m, bool)
    it = 0
    groups = GroupStack(photo, m)
    N = np.zeros((m, 6, 6))  # every photo's normal matrix of its last iteration
    todo, rows, sub = np.arange(m), slice(None), groups  # the photos iterated, their rows and stack
    for it in range(1, max_iterations + 1):
        still = np.flatnonzero(~converged)
        if len(still) <= SUBSET_SHARE * len(todo):  # most have converged: only the others from here on
            todo = still
            renumber = np.full(m, -1)
            renumber[todo] = np.arange(len(todo))
            rows = np.flatnonzero(renumber[photo] >= 0)
            sub = GroupStack(renumber[photo[rows]], len(todo))
        ph = photo[rows]
        xy_c, J, _ = collinearity_jacobian(eo[todo], points[rows], sub.index, focal_mm[ph], photo_only=True)
        v = xy_mm[rows] - xy_c  # J: by X0 Y0 Z0 omega phi kappa
        Nb = sub.gram(J * w[rows, None, None], np.concatenate([J, v[..., None]], axis=2))  # N | b, (todo, 6, 7)
        dx = np.linalg.solve(Nb[..., :6] + np.eye(6) * 1e-12, Nb[..., 6, None])[..., 0]  # solvable without points
        dx[converged[todo]] = 0.0
        N[todo] = Nb[..., :6]
        eo[todo] += dx
        converged[todo] |= np.abs(dx).max(axis=1) < tolerance
        if converged.all():
            break
    if converged.all():  # the last normal matrix, its step below the tolerance, serves the sigmas
        v = xy_mm - collinearity_staged(eo, points, photo, focal_mm[photo])[0]
    else:
        xy_c, J, _ = collinearity_jacobian(eo, points, photo, focal_mm[photo], photo_only=True)
        v = xy_mm - xy_c
        N = groups.gram(J * w[:, None, None], J)
    nobs = np.bincount(photo, minlength=m)
    red = 2 * nobs - 6
    vv = np.bincount(photo, weights=(w[:, None] * v * v).sum(1), minlength=m)
    with np.errstate(all="ignore"):
        s0 = np.where(red > 0, np.sqrt(vv / np.maximum(red, 1)), np.nan)
        Q = np.linalg.inv(N + np.eye(6) * 1e-12)
        sig = np.sqrt(np.abs(np.diagonal(Q, axis1=1, axis2=2))) * np.where(np.isfinite(s0), s0, 1.0)[:, None]
    return ResectionResult(eo, s0, red, sig, v, it, converged)
