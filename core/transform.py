"""3D similarity (7-parameter) transformations: closed form and weighted least squares.

``x_dst = s R x_src + t``. The closed form is Umeyama's (SVD of the cross-covariance,
proper rotation enforced); the least-squares fit accepts per-coordinate weights
(zero weight: the coordinate is not given, e.g. X and Y of a height-only control
point) and returns residuals and sigma0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import rotation_matrix, rotation_with_derivatives


@dataclass
class Similarity:
    scale: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)

    def apply(self, x: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(x, float) @ self.rotation.T + self.translation

    def then(self, other: "Similarity") -> "Similarity":
        """other(self(x))."""
        return Similarity(other.scale * self.scale, other.rotation @ self.rotation,
                          other.scale * other.rotation @ self.translation + other.translation)

    @staticmethod
    def identity() -> "Similarity":
        return Similarity(1.0, np.eye(3), np.zeros(3))


def similarity_closed_form_batched(src: np.ndarray, dst: np.ndarray, group: np.ndarray, n: int,
                                   weights: np.ndarray | None = None):
    """Umeyama's least-squares similarity for ``n`` independent point sets at once (rows grouped by
    ``group``, weights per row): scale (n,), R (n, 3, 3), t (n, 3), number of points (n,)."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    cnt = np.bincount(group, minlength=n).astype(float)
    sw = np.bincount(group, weights=w, minlength=n)
    c = np.where(sw > 0, sw, 1.0)[:, None]
    ms = np.stack([np.bincount(group, weights=w * src[:, i], minlength=n) for i in range(3)], 1) / c
    md = np.stack([np.bincount(group, weights=w * dst[:, i], minlength=n) for i in range(3)], 1) / c
    a = src - ms[group]
    b = dst - md[group]
    cov = np.zeros((n, 3, 3))
    for i in range(3):
        for j in range(3):
            cov[:, i, j] = np.bincount(group, weights=w * b[:, i] * a[:, j], minlength=n)
    var = np.bincount(group, weights=w * (a * a).sum(1), minlength=n)
    U, S, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones((n, 3))
    D[:, 2] = d
    R = (U * D[:, None, :]) @ Vt
    scale = (S * D).sum(1) / np.where(var > 0, var, 1.0)
    scale = np.where(var > 0, scale, 1.0)
    t = md - scale[:, None] * (R @ ms[..., None])[..., 0]
    return scale, R, t, cnt


def similarity_closed_form(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> Similarity:
    """Umeyama's least-squares similarity from >= 3 non-collinear point pairs (weights per point)."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    scale, R, t, _ = similarity_closed_form_batched(src, dst, np.zeros(len(src), np.intp), 1, weights)
    return Similarity(float(scale[0]), R[0], t[0])


def _start_from_plan_and_heights(src, dst, W) -> Similarity:
    """Start values from partial control (near-vertical models): a 2D similarity of the points
    with X and Y, a rotation about Z only, and the height shift from the points with Z."""
    plan = (W[:, 0] > 0) & (W[:, 1] > 0)
    height = W[:, 2] > 0
    if plan.sum() < 2 or height.sum() < 1:
        raise ValueError(f"a 3D similarity needs 3 points with X, Y and Z, or 2 with X and Y and 3 with Z "
                         f"(have {int(plan.sum())} with X and Y, {int(height.sum())} with Z)")
    a = src[plan, :2] - src[plan, :2].mean(0)
    b = dst[plan, :2] - dst[plan, :2].mean(0)
    ang = np.arctan2((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(), (a * b).sum())
    scale = float(np.sqrt((b * b).sum() / max((a * a).sum(), 1e-300)))
    c, s_ = np.cos(ang), np.sin(ang)
    R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.zeros(3)
    t[:2] = dst[plan, :2].mean(0) - scale * (R[:2, :2] @ src[plan, :2].mean(0))
    t[2] = float(np.mean(dst[height, 2] - scale * src[height, 2]))
    return Similarity(scale, R, t)


@dataclass
class SimilarityFit:
    transform: Similarity
    residuals: np.ndarray  # (n, 3) dst - transformed src (nan where not given)
    sigma0: float
    redundancy: int
    iterations: int


def fit_similarity(src: np.ndarray, dst: np.ndarray, weights: np.ndarray, start: Similarity | None = None,
                   iterations: int = 20) -> SimilarityFit:
    """Weighted least-squares 7-parameter fit; ``weights`` (n, 3) per coordinate, 0 = not given.

    Parameters are (log scale, omega, phi, kappa of R, translation); Gauss-Newton from ``start``
    (default: the closed form on the fully given points).
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    W = np.asarray(weights, float)
    full = (W > 0).all(axis=1)
    n_eq = int((W > 0).sum())
    if n_eq < 7:
        raise ValueError(f"a 3D similarity needs at least 7 coordinates (have {n_eq})")
    if start is None:
        if full.sum() >= 3:
            start = similarity_closed_form(src[full], dst[full], W[full].mean(axis=1))
        else:
            start = _start_from_plan_and_heights(src, dst, W)
    # parametrise the rotation as a correction to the start rotation: R = M(a)^T R0
    R0 = start.rotation
    ang = np.zeros(3)
    ls = np.log(start.scale)
    t = start.translation.copy()
    dst0 = np.where(W > 0, dst, 0.0)
    y = src @ R0.T  # rotated by the start
    w = W.reshape(-1)
    J = np.zeros((len(src), 3, 7))
    J[:, :, 4:] = np.eye(3)
    it = 0
    for it in range(1, iterations + 1):
        # y @ [M(a) | dM/domega | dM/dphi | dM/dkappa]: the prediction (M^T y as row vectors) and its partials
        rot = rotation_with_derivatives(ang)[0]  # (4, 3, 3)
        yM = (np.exp(ls) * y @ rot.transpose(1, 0, 2).reshape(3, 12)).reshape(-1, 4, 3)
        pred = yM[:, 0] + t
        J[:, :, 0] = yM[:, 0]
        J[:, :, 1:4] = yM[:, 1:].transpose(0, 2, 1)
        v = np.where(W > 0, dst0 - pred, 0.0)
        A = J.reshape(-1, 7)
        N = A.T @ (A * w[:, None])
        b = A.T @ (w * v.reshape(-1))
        dx = np.linalg.solve(N, b)
        ls += dx[0]
        ang += dx[1:4]
        t += dx[4:]
        # converged when the step is at the rounding of the parameters (a translation of 1e6 m
        # carries 2e-10 m of it: an absolute 1e-12 is never reached there)
        if max(np.abs(dx[:4]).max(), np.abs(dx[4:]).max() / max(1.0, np.abs(t).max()) * 1e2) < 1e-12:
            break
    R = rotation_matrix(ang).T @ R0
    tr = Similarity(float(np.exp(ls)), R, t)
    res = np.where(W > 0, dst - tr.apply(src), np.nan)
    redundancy = n_eq - 7
    vv = float(np.nansum(W * np.nan_to_num(res) ** 2))
    sigma0 = float(np.sqrt(vv / redundancy)) if redundancy > 0 else float("nan")
    return SimilarityFit(tr, res, sigma0, redundancy, it)
