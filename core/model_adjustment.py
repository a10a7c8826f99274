"""Block adjustment by independent models (the PAT-M tradition) applied to the windows of the
strip methods: pairs, Mikhail's triplets and quadruplets, all strips of a block at once.

Every window's model -- its oriented rays intersected into model points, plus its projection
centres, in the model system of ``core.window`` (base = 1) -- gets a 7-parameter similarity to
the ground, ``X = s R (x - c) + t`` (``c`` the model's centroid, which keeps the unknowns well
conditioned). All models of all strips, their common points (tie points shared by models of a
strip and of neighbouring strips), the projection centres (shared by consecutive overlapping
models) and the control (weighted or fixed, per axis; height-only control) are adjusted at
once by least squares: Gauss-Newton, the rotation corrected by small angles
(``R <- (I + [d theta]x) R`` re-orthogonalised), the scale as ``ln s``. Unknowns: 7 per model and
3 per ground point (points and projection centres). The observations are the model coordinates,
expressed in the ground system (``v = X - (s R (x - c) + t)``, metres), and the control
coordinates (``v = X - X_given``).

Weights (they decide sigma0, so the choice is documented): by default (``weights="window"``) each
window's own covariance of its model points and centres -- all its collinearity equations with the
image sigmas, linearised at its solution, the points eliminated, the orientation system inverted --
S-transformed to the model's inner datum (the seven similarity directions, which this adjustment
estimates, removed), a full 3 x 3 block per point, turned into the ground system by the model's
start similarity. The alternative ``weights="simple"``: image sigma x photo scale ``m = d / c``
(``d`` the depth below the window's centres), ``sigma_XY = m sigma_image / sqrt(n)`` for ``n`` rays
and ``sigma_Z = (d / b) m sigma_image sqrt(12 (n-1) / (n (n+1)))`` with ``b = n - 1`` bases (two
rays: the normal case's ``(d / B) m sqrt(2) sigma_image``), centres ``m sigma_image``; it gave check
points 20-50 % worse than the window covariances on the simulated blocks. Correlations between
models are neglected, as in the classic method, with one correction: every image of a strip is
used by k windows, so each model's covariance is multiplied by k (``shared_images``) and the models
together count every image once. Measured on simulated strips and blocks this brings the check
points to within 2-25 % of the bundle's and stops false alarms on control; the price is a sigma0
well below 1 (about 0.7 for pairs, 0.3-0.45 for triplets and quads): overlapping models agree
better than independent ones would, because they share images, so sigma0 and the global test
measure the models' agreement, not the image sigma (the windows' sigma0, in the details, does).

The point unknowns are eliminated (a 3 x 3 normal block each); the reduced model
system (one 7 x 7 block for every pair of models sharing a point) is ordered in breadth-first
levels from one end of the block -- every pair of coupled models lies in the same or adjacent
levels -- and solved as a block-tridiagonal system, dense per level. The same factorisation gives
the selected inverse on the levels (Rauch-Tung-Striebel recursion), from which the cofactors of
every observation follow exactly: redundancy numbers, standardised residuals (Baarda's w),
minimal detectable blunders, point sigmas. Data snooping removes several observations a round
where they are independent (no shared model or point, and |w| within half of the round's largest),
then re-adjusts from the current solution.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from itertools import compress, repeat
from collections.abc import Sequence
from typing import Optional

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.linalg.blas import dsyrk as _syrk
from scipy.linalg.blas import dtrsm as _trsm
from scipy.linalg.lapack import dpbtrf as _pbtrf
from scipy.linalg.lapack import dpbtrs as _pbtrs
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotri as _potri
from scipy.linalg.lapack import dtrtri as _trtri
from scipy.linalg.lapack import dtrtrs as _trtrs

from .batched import first_seen_order, inv3, skew, sum_by
from .sparse_normal import summation_operator
from .geometry import rotation_matrix
from .reliability import (
    INSEPARABLE_RHO,
    R_UNCHECKED,
    critical_value,
    global_test,
    minimal_detectable_blunder,
    non_centrality,
    tau_critical_value,
)
from .report import ControlTest, SolveError
from .transform import similarity_closed_form_batched
from .window import reference_photo, stage_test, window_label, windows_global_test

log = logging.getLogger(__name__)

NP = 7  # unknowns per model: ln s, three small angles, three translations
CENTRE_PREFIX = "C:"  # ground-point name of a projection centre (photo id after it)


@dataclass
class ModelAdjustmentConfig:
    """Options of the simultaneous model adjustment."""

    max_iterations: int = 15  # Gauss-Newton iterations (each adjustment round)
    tolerance_m: float = 1e-5  # converged when the largest ground correction is below this (m)
    snooping: bool = True  # Baarda data snooping on model points and control coordinates
    alpha: float = 1e-5  # its significance level: stricter than the windows' (0.001), because the models'
    #                      w are approximate (the correlation of overlapping models, which share images, is
    #                      neglected); at 0.001 a true control point or model point was rejected in 6 of 18
    #                      simulated runs (strip of 300, blocks 4 x 25 and 6 x 20, pairs/triplets/quads)
    test: str = "w"  # "w": Baarda's w with the a-priori weights; "tau": w over tau_sigma0 (the model stage's
    #                  sigma0 without it) against Pope's critical value (the strip's snooping test, under "auto"
    #                  chosen by the windows' global test: core.window.stage_test)
    tau_sigma0: Optional[float] = None  # the a-posteriori scale of the tau-test: the strip passes the windows'
    #                                     sigma0 (the image observations'): the model stage's own is no estimate of
    #                                     it (0.3-0.7 by design, overlapping models share images), and tau with it
    #                                     removed sound control at w 4.6 when the windows' sigma0 was 1.09
    tau_redundancy: Optional[int] = None  # the redundancy behind tau_sigma0 (its critical value)
    max_snooping_rounds: int = 10  # rounds (each removes every independent observation above the critical value)
    variance_components: int = 0  # iterations of the variance-component estimation of the model-row groups (0: off)
    start_tie_sigma: float = 10.0  # start: a point placed by another strip weighs, in the fit of a strip, as a
    #                                control coordinate with this many times the median planimetric control
    #                                sigma (a ratio, so the start -- and the models' weights, turned by it --
    #                                scale with the a-priori sigmas; 0.5 m for the usual 5 cm control)
    polynomial_degree: int = 3  # start: polynomial strip correction of the cantilever chain (lowered as needed)
    shared_images: float = 1.0  # the models' covariances x (1 + this x (k - 1)): every image of a strip is in k
    #                             windows, so the models together hold it k times; 1 counts it once (0: as if
    #                             the models were independent -- worse check points and false alarms on control)
    weights: str = "window"  # model-coordinate weights: "window" (each window's own covariance, inner datum)
    #                          or "simple" (image sigma x photo scale, depth-dependent in Z; see the module text)


DEFAULTS = ModelAdjustmentConfig()  # the options the strip methods use (alpha and degree from the project)


@dataclass
class ModelProblem:
    """The adjustment problem: observations, weights and start values (all arrays, ground metres).

    Model rows ``o``: model ``mw[o]`` observes ground point ``mg[o]`` at model coordinates
    ``mx[o]`` (relative to the model's centroid), weight matrix ``mp[o]`` (3, 3) in the ground axes.
    Control rows ``c``: ground point ``cg[c]`` given at ``cx[c]`` with weights ``cp[c]`` (3,)
    (0 where the axis is not controlled). Ground coordinates are relative to ``offset``.
    """

    n_models: int
    ground_ids: list[str]
    mw: np.ndarray
    mg: np.ndarray
    mx: np.ndarray
    mp: np.ndarray
    cg: np.ndarray
    cx: np.ndarray
    cp: np.ndarray
    offset: np.ndarray
    scale: np.ndarray  # (M,) start
    rotation: np.ndarray  # (M, 3, 3) start
    translation: np.ndarray  # (M, 3) start (= the centroid's ground position)
    points: np.ndarray  # (G, 3) start
    model_names: Sequence[str] = field(default_factory=list)  # (``ModelNames``)
    msigma: Optional[np.ndarray] = None  # (n, 3) the a-priori sigmas of the model rows (m)
    mgroup: Optional[np.ndarray] = None  # (n,) variance-component group of every model row
    group_names: list[str] = field(default_factory=list)
    start: Optional[object] = None  # how the start was made (the strips' chains and fits), for the report
    csigma: Optional[np.ndarray] = None  # (c, 3) of the control rows (m, nan: not controlled)
    msuspect: Optional[np.ndarray] = None  # (n,) bool: model rows of a point whose images hold an error that the
    #                                        windows detected but could not locate (``WindowRun.not_located``)
    is_centre: Optional[np.ndarray] = None  # (G,) bool: the ground points that are projection centres
    mcov: Optional[np.ndarray] = None  # (n, 3, 3) the model rows' covariances, of which ``mp`` are the inverses
    #                                    (change them together: ``adjust`` checks a sample and else ignores mcov)

    def centre_mask(self) -> np.ndarray:
        """(G,) bool: the ground points that are projection centres (their ids start with ``CENTRE_PREFIX``)."""
        if self.is_centre is None:
            self.is_centre = np.array([q.startswith(CENTRE_PREFIX) for q in self.ground_ids], bool)
        return self.is_centre


class ModelNames(Sequence):
    """Every model's name, its window's photos (``window_label``), formed when asked for (messages and the
    report's largest residuals name a few of a strip's thousand)."""

    def __init__(self, windows):
        self._windows = windows

    def __len__(self) -> int:
        return len(self._windows)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [window_label(w.photo_ids) for w in self._windows[i]]
        return window_label(self._windows[i].photo_ids)


@dataclass
class ModelSolution:
    """The adjusted models and points with their statistics."""

    scale: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    points: np.ndarray  # (G, 3) ground (offset added back)
    determined: np.ndarray  # (G,) bool
    sigma0: float
    redundancy: int
    iterations: int
    converged: bool
    last_change_m: float
    v_model: np.ndarray  # (n, 3) residuals of the model coordinates, ground axes (m)
    r_model: np.ndarray  # (n, 3) redundancy numbers
    w_model: np.ndarray  # (n, 3) standardised residuals (nan: not tested)
    mdb_model: np.ndarray  # (n, 3) m
    v_control: np.ndarray  # (c, 3) given minus adjusted (m)
    r_control: np.ndarray
    w_control: np.ndarray
    mdb_control: np.ndarray
    model_used: np.ndarray  # (n,) bool: in the final adjustment
    control_used: np.ndarray  # (c, 3) bool
    point_cofactor: np.ndarray  # (G, 3, 3) Q (sigma0 = 1)
    rejected: list[dict] = field(default_factory=list)  # snooping removals in order
    rounds: int = 0
    seconds: float = 0.0
    sigma0_apriori: float = float("nan")  # sigma0 with the a-priori weights (before the variance components)
    variance_factors: dict = field(default_factory=dict)  # group -> factor on its a-priori sigma
    levels: int = 0
    largest_level: int = 0
    band: int = 0  # the half-bandwidth (scalars) of the reduced system when a factorisation of it was a band, else 0


# ----------------------------------------------------------------------------- linear algebra
class LevelSystem:
    """A symmetric system with 7 x 7 blocks between models, in breadth-first levels: block tridiagonal.

    ``pairs`` (a, b) are the coupled models (both orders, and (a, a)); levels are found by a
    breadth-first search from the models at one end of the block (``position``: a coordinate per
    model along the block's long axis), so coupled models are at most one level apart; consecutive levels are
    merged while together they hold at most ``merged_models`` models.

    A system narrow in the level order (a strip: half-bandwidth ``kd`` at most ``BAND_MAX_KD``, or ``band``
    forced) is factorised and solved as a band (LAPACK ``pbtrf``/``pbtrs``, one call each instead of one per
    level); its selected inverse takes the band factor's blocks on the levels, which are the block
    factorisation's (a block-tridiagonal matrix has no fill outside its blocks).
    """

    def __init__(self, n_models: int, pair_a: np.ndarray, pair_b: np.ndarray, position: np.ndarray,
                 merged_models: int = 1, band: Optional[bool] = None):
        M = n_models
        adj = sp.csr_matrix((np.ones(len(pair_a)), (pair_a, pair_b)), shape=(M, M))
        self.level = _merge_small_levels(_bfs_levels(adj, position), merged_models)
        L = int(self.level.max()) + 1 if M else 0
        self.n_levels = L
        order = np.argsort(self.level, kind="stable")
        self.order = order
        sizes = np.bincount(self.level, minlength=L)
        self.sizes = sizes
        starts = np.r_[0, np.cumsum(sizes)[:-1]]
        local = np.empty(M, np.intp)
        local[order] = np.arange(M) - np.repeat(starts, sizes)
        self.local = local
        n = NP * sizes
        self.n = n
        self.vstart = NP * starts
        d_len = n * n
        o_len = np.r_[n[:-1] * n[1:], 0] if L else np.zeros(0, int)
        self.d_off = np.r_[0, np.cumsum(d_len)[:-1]] if L else np.zeros(0, int)
        self.o_off = int(d_len.sum()) + (np.r_[0, np.cumsum(o_len)[:-1]] if L else np.zeros(0, int))
        self.size = int(d_len.sum() + o_len.sum())
        # the half-bandwidth (scalars) of the system in the level order: coupled models at most this far apart
        position_of = np.empty(M, np.intp)
        position_of[order] = np.arange(M)
        self.kd = NP * int(np.abs(position_of[pair_a] - position_of[pair_b]).max(initial=0)) + NP - 1
        self.banded = bool(M) and (self.kd <= BAND_MAX_KD if band is None else band)
        self._level_runs: Optional[tuple] = None  # (``_runs``)
        self.band_factors = 0  # the factorisations made as a band
        self._masks: dict = {}  # (``_band_mask``)

    def flat_index(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat buffer indices (k, 7, 7) of the blocks (a, b), and a mask of the pairs stored
        (level(a) == level(b), or level(b) == level(a) + 1; the others are the transposes)."""
        keep = self.stored(a, b)
        a, b = a[keep], b[keep]
        la, lb = self.level[a], self.level[b]
        r = NP * self.local[a][:, None, None] + np.arange(NP)[None, :, None]
        c = NP * self.local[b][:, None, None] + np.arange(NP)[None, None, :]
        same = (la == lb)[:, None, None]
        base = np.where(same[:, 0, 0], self.d_off[la], self.o_off[la])
        width = np.where(same[:, 0, 0], self.n[la], self.n[np.minimum(lb, self.n_levels - 1)])
        return base[:, None, None] + r * width[:, None, None] + c, keep

    def stored(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Which blocks (a, b) the buffer holds: level(a) == level(b) or level(b) == level(a) + 1."""
        la, lb = self.level[a], self.level[b]
        return (la == lb) | (lb == la + 1)

    def blocks(self, buf: np.ndarray):
        L = self.n_levels
        D = [buf[self.d_off[i]:self.d_off[i] + self.n[i] ** 2].reshape(self.n[i], self.n[i]) for i in range(L)]
        B = [buf[self.o_off[i]:self.o_off[i] + self.n[i] * self.n[i + 1]].reshape(self.n[i], self.n[i + 1])
             for i in range(L - 1)]
        return D, B

    def factor(self, buf: np.ndarray, names=None):
        """The factorisation of the system in ``buf``: as a band (``_BandFactor``, ``buf`` kept) where the system
        is narrow and the band's pivots pass the same test as the levels' (they are never larger: the same pivots,
        scaled by the original diagonal instead of the updated one); else by levels (``factor_levels``, in place)."""
        if self.banded:
            ab = self._band_from_levels(buf)  # (N, kd + 1): column j's band, the diagonal last (LAPACK's storage)
            kd = self.kd
            d = np.sqrt(np.abs(ab[:, kd]))
            d[d == 0] = 1.0
            padded = np.r_[np.ones(kd), d]
            ab /= np.lib.stride_tricks.as_strided(padded, shape=ab.shape, strides=(8, 8))  # d of the row j - kd + r
            ab /= d[:, None]
            c, info = _pbtrf(ab.T, lower=0, overwrite_ab=1)
            if info == 0 and c[-1].min(initial=1.0) >= 1e-7:
                self.band_factors += 1
                return _BandFactor(c, d, buf)
        return self.factor_levels(buf, names)

    def _runs(self):
        """The levels in runs of equal size (first level, count, size) and the pairs of consecutive levels in
        runs of equal sizes (first level, count, size, size of the next)."""
        if self._level_runs is None:
            n = self.n.tolist()
            diag, off = [], []
            for i, ni in enumerate(n):
                if diag and diag[-1][2] == ni and diag[-1][0] + diag[-1][1] == i:
                    diag[-1][1] += 1
                else:
                    diag.append([i, 1, ni])
                if i + 1 < len(n):
                    if off and off[-1][2:] == [ni, n[i + 1]]:
                        off[-1][1] += 1
                    else:
                        off.append([i, 1, ni, n[i + 1]])
            self._level_runs = diag, off
        return self._level_runs

    def _band_view(self, flat: np.ndarray, level: int, count: int, rows: int, cols: int, shift: int) -> np.ndarray:
        """(count, rows, cols): the blocks S[v + r, v + shift + c] of ``count`` levels of one size from ``level``
        (v each one's first unknown) in upper band storage (``flat``, column-major (kd + 1, N): S[i, j] at
        kd + i + j kd). Entries outside the band alias others: read or write them masked (``_band_mask``)."""
        kd, v = self.kd, int(self.vstart[level])
        start = kd + v + (v + shift) * kd
        return np.lib.stride_tricks.as_strided(flat[start:], shape=(count, rows, cols),
                                               strides=(8 * rows * (kd + 1), 8, 8 * kd))

    def _band_mask(self, rows: int, cols: int, shift: int) -> np.ndarray:
        """The entries (rows, cols) of a block (``_band_view``) inside the upper band: 0 <= shift + c - r <= kd."""
        key = (rows, cols, shift)
        if key not in self._masks:
            t = shift + np.arange(cols)[None, :] - np.arange(rows)[:, None]
            self._masks[key] = (t >= 0) & (t <= self.kd)
        return self._masks[key]

    def _band_from_levels(self, buf: np.ndarray) -> np.ndarray:
        """The upper band storage (N, kd + 1) of the system in the level buffer (C order: LAPACK's column-major
        (kd + 1, N)), zeros outside the level blocks."""
        kd, N = self.kd, int(self.n.sum())
        ab = np.zeros((N, kd + 1))
        flat = ab.ravel()
        diag, off = self._runs()
        for i, cnt, n in diag:
            src = buf[self.d_off[i]:self.d_off[i] + cnt * n * n].reshape(cnt, n, n)
            np.copyto(self._band_view(flat, i, cnt, n, n, 0), src, where=self._band_mask(n, n, 0))
        for i, cnt, n, m in off:
            src = buf[self.o_off[i]:self.o_off[i] + cnt * n * m].reshape(cnt, n, m)
            np.copyto(self._band_view(flat, i, cnt, n, m, n), src, where=self._band_mask(n, m, n))
        return ab

    def _levels_from_band(self, fac: "_BandFactor"):
        """The level factorisation (``factor_levels``' form) from the band factor, written into its buffer:
        U_i the band factor's diagonal block of level i (the Jacobi scales d the band's), Y_i its block
        (level i, level i + 1) x diag(d_i+1) (the band factor is of D^-1 S D^-1)."""
        c, d, buf = fac.c, fac.d, fac.buf
        flat = c.ravel(order="F")
        diag, off = self._runs()
        buf.fill(0.0)  # (the entries outside the band: only those inside are copied, never the views' aliases)
        for i, cnt, n in diag:  # U_i column-major where D_i was: D_i[a, b] = U_i[b, a], zeros below U's diagonal
            dst = buf[self.d_off[i]:self.d_off[i] + cnt * n * n].reshape(cnt, n, n)
            np.copyto(dst.transpose(0, 2, 1), self._band_view(flat, i, cnt, n, n, 0), where=self._band_mask(n, n, 0))
        for i, cnt, n, m in off:
            dst = buf[self.o_off[i]:self.o_off[i] + cnt * n * m].reshape(cnt, n, m)
            np.copyto(dst, self._band_view(flat, i, cnt, n, m, n), where=self._band_mask(n, m, n))
            dst *= np.lib.stride_tricks.as_strided(d[int(self.vstart[i]) + n:], shape=(cnt, 1, m),
                                                   strides=(8 * n, 0, 8))  # the columns' d: level i + 1's
        D, B = self.blocks(buf)
        U = [Di.T for Di in D]  # (``factor_levels``' layout)
        scales = [d[v:v + n] for v, n in zip(self.vstart.tolist(), self.n.tolist())]
        return U, scales, B, buf

    def factor_levels(self, buf: np.ndarray, names=None):
        """Block LDL^T in place of ``buf`` (which it overwrites): D~_0 = D_0, G_i = D~_i^-1 B_i,
        D~_{i+1} = D_{i+1} - B_i^T G_i; every D~_i kept as the Cholesky factor of its Jacobi-scaled form,
        D~_i = diag(d_i) U_i^T U_i diag(d_i) (U_i upper triangular, stored column-major where D_i was: its
        lower triangle row-major), and B_i as Y_i = U_i^-T diag(d_i)^-1 B_i where B_i was: then
        B_i^T G_i = Y_i^T Y_i (a symmetric product) and G_i = diag(d_i)^-1 U_i^-1 Y_i (formed only for the
        selected inverse)."""
        D, B = self.blocks(buf)
        L = self.n_levels
        U, scales = [None] * L, [None] * L
        for i in range(L):
            # Jacobi scaling keeps the Cholesky test meaningful across the parameters' units
            d = np.sqrt(np.abs(np.diagonal(D[i])))
            d[d == 0] = 1.0
            D[i] /= d[:, None]
            D[i] /= d[None, :]
            # the column-major view of D_i: its upper triangle is D_i's lower, which alone holds D~_i
            Ui, info = _potrf(D[i].T, lower=0, clean=1, overwrite_a=1)
            if info != 0 or np.diagonal(Ui).min() < 1e-7:
                models = self.order[self.vstart[i] // NP: self.vstart[i] // NP + self.sizes[i]]
                shown = ", ".join(str(names[m]) if names is not None else str(m) for m in models[:6])
                raise SolveError("model adjustment: the similarities of the models are not determined near "
                                 f"{shown}: too little control (a block needs 3 full control points, or 2 with "
                                 "X and Y and 3 heights) or a model with too few points common with its "
                                 "neighbours")
            U[i], scales[i] = _stored(Ui, D[i].T), d
            if i < L - 1:
                B[i] /= d[:, None]
                # Y_i^T = B_i^T U_i^-1 (column-major: B_i's memory), then D_i+1 -= Y_i^T Y_i on its lower triangle
                _stored(_trsm(1.0, U[i], B[i].T, side=1, lower=0, overwrite_b=1), B[i].T)
                _stored(_syrk(-1.0, B[i].T, beta=1.0, c=D[i + 1].T, lower=0, overwrite_c=1), D[i + 1].T)
        return U, scales, B, buf

    def solve(self, fac, rhs: np.ndarray) -> np.ndarray:
        """x for S x = rhs, rhs (M * 7,) in model order: forward u_i = U_i^-T (y_i / d_i),
        y_{i+1} -= Y_i^T u_i; backward x_i = diag(d_i)^-1 U_i^-1 (u_i - Y_i x_{i+1})."""
        y = rhs.reshape(-1, NP)[self.order].ravel()
        if isinstance(fac, _BandFactor):
            x, info = _pbtrs(fac.c, y / fac.d, lower=0)
            x /= fac.d
        else:
            x = self._solve_levels(fac, y)
        out = np.empty_like(x)
        out.reshape(-1, NP)[self.order] = x.reshape(-1, NP)
        return out

    def _solve_levels(self, fac, y: np.ndarray) -> np.ndarray:
        U, scales, Y, _ = fac
        L = self.n_levels
        seg = [slice(self.vstart[i], self.vstart[i] + self.n[i]) for i in range(L)]
        u = [None] * L
        for i in range(L):
            yi = y[seg[i]]
            if i:
                yi = yi - Y[i - 1].T @ u[i - 1]
            u[i] = _trtrs(U[i], yi / scales[i], lower=0, trans=1)[0]
        x = np.empty_like(y)
        for i in range(L - 1, -1, -1):
            t = u[i] if i == L - 1 else u[i] - Y[i] @ x[seg[i + 1]]
            x[seg[i]] = _trtrs(U[i], t, lower=0)[0] / scales[i]
        return x

    def selected_inverse(self, fac, overwrite: bool = False) -> np.ndarray:
        """The inverse on the level blocks (diagonal and first off-diagonal), same buffer layout:
        Z_LL = D~_L^-1, Z_i,i+1 = -G_i Z_i+1,i+1, Z_ii = D~_i^-1 + G_i Z_i+1,i+1 G_i^T. With ``overwrite``
        in place of the factorisation (which it uses up, from the last level: no new memory but a chunk's).

        The levels' own parts, D~_i^-1 = diag(d_i)^-1 U_i^-1 U_i^-T diag(d_i)^-1 and G_i = diag(d_i)^-1 U_i^-1 Y_i,
        are independent of each other: formed for a chunk of up to ``INVERSE_CHUNK_LEVELS`` levels of one size at
        once, then the recursion runs through the chunk (a strip's 250 levels: 4 ms instead of 10)."""
        if isinstance(fac, _BandFactor):
            fac = self._levels_from_band(fac)
        U, scales, Y, buf = fac
        L = self.n_levels
        Z = buf if overwrite else np.empty(self.size)  # every block is written
        zd, zo = self.blocks(Z)
        for i0, cnt, n in reversed(self._runs()[0]):
            per = min(INVERSE_CHUNK_LEVELS, max(1, INVERSE_CHUNK_BYTES // (32 * n * n)))  # (4 arrays of n x n)
            for hi in range(i0 + cnt, i0, -per):
                lo = max(i0, hi - per)
                if hi - lo == 1:  # one level (a large one): LAPACK's triangular solve and inverse
                    self._inverse_level(lo, U, scales, Y, zd, zo)
                    continue
                Ui = np.stack([_trtri(U[i], lower=0)[0] for i in range(lo, hi)])  # (c, n, n): U_i^-1
                d = np.stack(scales[lo:hi])  # (c, n)
                Dinv = Ui @ Ui.transpose(0, 2, 1)
                Dinv /= d[:, :, None]
                Dinv /= d[:, None, :]
                inner = [i for i in range(lo, hi) if i < L - 1 and self.n[i + 1] == n]  # (Y_i square: batched)
                G = {}
                if inner:
                    Gs = Ui[:len(inner)] @ np.stack([Y[i] for i in inner])
                    Gs /= d[:len(inner), :, None]
                    G = dict(zip(inner, Gs))
                if hi - 1 < L - 1 and hi - 1 not in G:  # (the chunk's last level, before one of another size)
                    G[hi - 1] = (Ui[-1] @ Y[hi - 1]) / d[-1][:, None]
                for i in range(hi - 1, lo - 1, -1):
                    if i == L - 1:
                        zd[i][:] = Dinv[i - lo]
                        continue
                    np.matmul(G[i], zd[i + 1], out=zo[i])  # G_i Z_i+1,i+1 (negated below, once for the chunk)
                    np.matmul(zo[i], G[i].T, out=zd[i])
                    zd[i] += Dinv[i - lo]
                end = self.o_off[hi - 1] + self.n[hi - 1] * (self.n[hi] if hi < L else 0)
                Z[self.o_off[lo]:end] *= -1.0
        return Z

    def _inverse_level(self, i: int, U, scales, Y, zd, zo) -> None:
        """The selected inverse's step at level i alone (``selected_inverse``)."""
        d = scales[i]
        if i == self.n_levels - 1:
            zd[i][:] = _cho_inverse(U[i], d)
            return
        G = _trtrs(U[i], Y[i], lower=0)[0] / d[:, None]
        np.matmul(G, zd[i + 1], out=zo[i])
        zo[i] *= -1.0
        inv = _cho_inverse(U[i], d)
        np.matmul(zo[i], G.T, out=zd[i])
        np.subtract(inv, zd[i], out=zd[i])


INVERSE_CHUNK_LEVELS = 64  # levels of one size whose own inverse parts are formed together (their memory: a chunk's)
INVERSE_CHUNK_BYTES = 4 << 20  # ... and at most this much of it (four n x n arrays a level): a block's large levels
#                                (20 x 50: 287 unknowns) one at a time, by LAPACK's triangular solve and inverse as
#                                before (no time nor memory more)


def _cho_inverse(U, d):
    """D~^-1, full (symmetric), from its factor (U upper triangular, column-major, zeros below)."""
    inv = _potri(U, lower=0)[0]  # the upper triangle (zeros below)
    inv = inv + inv.T
    inv[np.diag_indices_from(inv)] *= 0.5
    inv /= d[:, None]
    inv /= d[None, :]
    return inv


BAND_MAX_KD = 64  # a level system at most this many scalars wide in the level order is factorised as a band: a
#                   strip's (half-bandwidth 13-27) in 1.5 ms instead of 7 ms over its 250 levels, its solves in
#                   0.3 ms instead of 2.4; a block's (20 x 50: 150-660) stays with the levels


@dataclass
class _BandFactor:
    """A band Cholesky factor (``LevelSystem.factor``): c (kd + 1, N) the upper factor of D^-1 S D^-1 in LAPACK's
    band storage, d (N,) the Jacobi scales, buf the level buffer of S (kept: the selected inverse writes there)."""

    c: np.ndarray
    d: np.ndarray
    buf: np.ndarray


def _stored(result: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``target`` holding ``result`` (LAPACK works in place on a column-major view; copied if it did not)."""
    if not np.shares_memory(result, target):
        target[...] = result
    return target


CHORD_RATE = 0.25  # the normal matrix is kept while every step is at most this fraction of the one before
CHORD_LIMIT_M = 1.0  # ... and, where a factorisation is cheap, renewed after a fresh step larger than this (m)
STATISTICS_REUSE = 1e-4  # the statistics reuse a normal matrix formed within this x the models' size (their
#                          rotations, and so the Jacobians, then differ from the solution's by about as much)
CHEAP_LEVEL_MODELS = 16  # a factorisation is cheap (about a chord iteration) when no level has more models:
#                          a strip (levels of 2-4 models) then converges in 3 iterations instead of 5 (the chord
#                          steps after the first large one contract slowly there); a block (levels of 40 models
#                          on 20 x 50) saves a factorisation (50-60 ms) for two or three chord steps (10 ms each)


MERGED_LEVEL_MODELS = 4  # consecutive levels are merged up to this many models: below it a level's dense
#                          algebra costs less than the calls around it (a 1000-photo strip has 499 levels of 2)


def _merge_small_levels(level: np.ndarray, most: int) -> np.ndarray:
    """Consecutive levels merged while together they hold at most ``most`` models (a level larger than that
    stays alone): coupled models stay in the same or adjacent levels, the system block tridiagonal."""
    sizes = np.bincount(level)
    group, total, g = np.zeros(len(sizes), np.intp), 0, 0
    for i, n in enumerate(sizes.tolist()):
        if total and total + n > most:
            g, total = g + 1, 0
        group[i] = g
        total += n
    return group[level]


def _bfs_levels(adj: sp.csr_matrix, position: np.ndarray, width: Optional[float] = None) -> np.ndarray:
    """Breadth-first levels from the models at the low end of ``position`` (the first ``width``),
    per connected component; coupled models end up in the same or adjacent levels."""
    M = adj.shape[0]
    level = np.full(M, -1, np.intp)
    base = 0
    if width is None:
        coo = adj.tocoo()
        width = 0.5 * float(np.abs(position[coo.row] - position[coo.col]).max(initial=0.0))
    while (level < 0).any():
        free = np.flatnonzero(level < 0)
        p = position[free]
        frontier = np.zeros(M, bool)
        frontier[free[p <= p.min() + 1e-9 + width]] = True
        # breadth-first hops from the frontier (a multi-source shortest path with unit lengths)
        hops = csgraph.dijkstra(adj, indices=np.flatnonzero(frontier), unweighted=True, min_only=True)
        reached = np.isfinite(hops) & (level < 0)
        level[reached] = base + hops[reached].astype(np.intp)
        base = int(level.max()) + 1
    return level


# ----------------------------------------------------------------------------- the adjustment
def _summed(operator, values: np.ndarray) -> np.ndarray:
    """The rows of ``values`` (m, ...) summed by a ``core.sparse_normal.summation_operator`` (n, m): (n, ...)."""
    return np.asarray(operator @ values.reshape(len(values), -1)).reshape((operator.shape[0],) + values.shape[1:])


ROW_CHUNK = 4096  # model rows a chunk in the statistics: their (chunk, 7, 7) blocks stay small
PAIR_CHUNK = 4096  # point pairs a chunk: their (chunk, 7, 7) products stay in the cache, no large temporaries


@dataclass
class _PairChunk:
    """A run of point pairs (sorted by model pair) covering whole model pairs ``models`` (a slice of them)."""

    pairs: slice
    models: slice
    model_sum: object  # (models, pairs) summation operator
    rows: np.ndarray  # the model rows of the chunk's pairs
    row_sum: object  # (rows, 2 pairs) summation operator: the pairs' a, then their b
    same: np.ndarray  # (models,) bool: the model pairs of one level
    transposed: np.ndarray  # their transposed blocks' places in the level system (``_Adjuster.flat_transposed``)


def _pairs(mg: np.ndarray, G: int):
    """All ordered pairs (o_a, o_b) of model rows on the same ground point (including o_a == o_b)."""
    order = np.argsort(mg, kind="stable")
    cnt = np.bincount(mg, minlength=G)
    start = np.r_[0, np.cumsum(cnt)[:-1]]
    rows = order
    n_of = cnt[mg[rows]]
    a = np.repeat(rows, n_of)
    within = np.arange(len(a)) - np.repeat(np.cumsum(n_of) - n_of, n_of)
    b = order[start[mg[a]] + within]
    return a, b


class _Adjuster:
    def __init__(self, prob: ModelProblem):
        self.prob = prob
        M, G = prob.n_models, len(prob.ground_ids)
        self.M, self.G = M, G
        self.pa, self.pb = _pairs(prob.mg, G)
        wa, wb = prob.mw[self.pa], prob.mw[self.pb]
        position = self._positions()
        self.levels = LevelSystem(M, wa, wb, position, MERGED_LEVEL_MODELS)
        ii = np.arange(M)
        self.flat_diag, _ = self.levels.flat_index(ii, ii)
        # the pairs of rows of different models on a point, once each, in the orientation (a, b) the level system
        # stores (level(a) < level(b), or the same level and a < b; there (b, a) is stored as well, transposed),
        # sorted by their pair of models: the Schur blocks of a model pair are summed over its common points (a
        # sparse sum), then scattered once per model pair; in chunks. A row's pair with itself is the model's own.
        lv = self.levels.level
        la, lb = lv[wa], lv[wb]
        one = (self.pa != self.pb) & ((la < lb) | ((la == lb) & ((wa < wb) | ((wa == wb) & (self.pa < self.pb)))))
        ka, kb = self.pa[one], self.pb[one]
        key = prob.mw[ka].astype(np.int64) * M + prob.mw[kb]
        pair_order = np.argsort(key, kind="stable")
        sk = key[pair_order]
        keys, segment = np.unique(sk, return_inverse=True)
        self.pair_segment = segment
        self.flat_models, _ = self.levels.flat_index(keys // M, keys % M)
        same = lv[keys // M] == lv[keys % M]
        self.flat_transposed = self.levels.flat_index(keys[same] % M, keys[same] // M)[0]
        self.same_level = same
        self.pa_sorted, self.pb_sorted = ka[pair_order], kb[pair_order]
        self.by_model = summation_operator(prob.mw, M)
        # the models' typical size in the ground (m): the median of their rows' RMS distance from the centre
        size = np.sqrt(np.bincount(prob.mw, weights=(prob.mx ** 2).sum(axis=1), minlength=M)
                       / np.maximum(np.bincount(prob.mw, minlength=M), 1)) * prob.scale
        self.extent_m = float(np.median(size)) if M else 0.0
        self.by_point = summation_operator(prob.mg, G)
        self.buffer: Optional[np.ndarray] = None  # the level system's (``normals``)
        self._point_blocks: Optional[tuple] = None  # (``point_blocks``)
        self.chunks = self._chunks(np.searchsorted(segment, np.arange(len(keys) + 1)))
        self.row_chunks = [(slice(r, r + ROW_CHUNK), summation_operator(prob.mw[r:r + ROW_CHUNK], M))
                           for r in range(0, len(prob.mw), ROW_CHUNK)]  # the rows by model, a chunk at a time

    def _chunks(self, seg_start: np.ndarray) -> list[_PairChunk]:
        """The pairs in chunks of about ``PAIR_CHUNK`` that end where a model pair ends."""
        out, m0 = [], 0
        transposed_at = np.cumsum(self.same_level) - 1  # a same-level model pair's row of flat_transposed
        n_models = len(seg_start) - 1
        while m0 < n_models:
            m1 = max(int(np.searchsorted(seg_start, seg_start[m0] + PAIR_CHUNK, side="right")) - 1, m0 + 1)
            m1 = min(m1, n_models)
            sl = slice(int(seg_start[m0]), int(seg_start[m1]))
            rows, local = np.unique(np.r_[self.pa_sorted[sl], self.pb_sorted[sl]], return_inverse=True)
            same = self.same_level[m0:m1]
            out.append(_PairChunk(sl, slice(m0, m1), summation_operator(self.pair_segment[sl] - m0, m1 - m0), rows,
                                  summation_operator(local, len(rows)), same,
                                  self.flat_transposed[transposed_at[m0:m1][same]]))
            m0 = m1
        return out

    def _positions(self) -> np.ndarray:
        """Every model's position along the long axis of the block (start values)."""
        t = self.prob.translation
        if len(t) < 2:
            return np.zeros(len(t))
        d = t[:, :2] - t[:, :2].mean(axis=0)
        _, spread, vt = np.linalg.svd(d, full_matrices=False)
        # start from the end whose levels are smallest: try both principal axes, keep the cheaper (a strip, ten
        # times longer than wide, along its length)
        if spread[0] > 10.0 * spread[-1]:
            return d @ vt[0]  # (one axis to try)
        best, cost = None, np.inf
        adj = sp.csr_matrix((np.ones(len(self.pa)), (self.prob.mw[self.pa], self.prob.mw[self.pb])),
                            shape=(len(t), len(t)))
        for axis in vt:
            pos = d @ axis
            lv = _bfs_levels(adj, pos)
            c = float((np.bincount(lv).astype(float) ** 3).sum())
            if c < cost:
                best, cost = pos, c
        return best

    def point_blocks(self, mwt, cwt) -> tuple[np.ndarray, np.ndarray]:
        """The points' inverse normal blocks V^-1 (G, 3, 3) and which coordinates they determine: sums of the
        weights alone, the same at every linearisation. Formed from ``mwt`` and ``cwt`` at the first call and kept:
        whoever changes the weights calls ``weights_changed``."""
        if self._point_blocks is None:
            V = _summed(self.by_point, mwt)
            V[:, [0, 1, 2], [0, 1, 2]] += sum_by(cwt, self.prob.cg, self.G)
            Vinv = inv3(V)
            self._point_blocks = Vinv, np.diagonal(Vinv, axis1=1, axis2=2) > 0
        return self._point_blocks

    def weights_changed(self) -> None:
        self._point_blocks = None

    def linearise(self, s, R, t, X, mwt, cwt):
        """(e, y, ec): the model rows' computed minus "observed" ground positions, y = s R x (the Jacobian
        [y, -[y]x, I] of a row, ``_jacobian``) and the control rows' X - X_given."""
        p = self.prob
        y = s[p.mw, None] * (R[p.mw] @ p.mx[..., None])[..., 0]  # s R x
        e = y + t[p.mw] - X[p.mg]  # computed minus "observed" ground position: e = -v
        ec = np.where(p.cp > 0, X[p.cg] - p.cx, 0.0)
        return e, y, ec

    def normals(self, e, y, ec, mwt, cwt, matrix=None):
        """The reduced normal equations at (e, J); with ``matrix`` (an earlier result) only the new
        right-hand side, reduced with that matrix's blocks (for the chord iterations)."""
        p = self.prob
        Pe = (mwt @ e[..., None])[..., 0]
        bw = -_jt(y, Pe)
        bg = _summed(self.by_point, Pe) - sum_by(cwt * ec, p.cg, self.G)
        if matrix is not None:
            rhs = _summed(self.by_model, bw - (matrix["WV"] @ bg[p.mg][..., None])[..., 0])
            return dict(matrix, rhs=rhs.ravel(), bg=bg)
        J = _jacobian(y)
        JtP = np.transpose(J, (0, 2, 1)) @ mwt  # (n, 7, 3)
        Vinv, determined = self.point_blocks(mwt, cwt)
        # reduced system S = U - sum W V^-1 W^T over pairs on a point, W = -J^T P the block of (model, point);
        # rhs = b_w - sum W V^-1 b_g
        WV = -(JtP @ Vinv[p.mg])
        # one buffer for every normal matrix of the adjustment (a matrix is factorised in place and, for the
        # statistics, inverted in place: the earlier one is no longer needed when a new one is formed)
        if self.buffer is None:
            self.buffer = np.zeros(self.levels.size)
        buf = self.buffer
        buf.fill(0.0)
        for ch in self.chunks:  # -W_a V^-1 W_b^T of the point pairs, summed by model pair, into their blocks
            blocks = WV[self.pa_sorted[ch.pairs]] @ JtP[self.pb_sorted[ch.pairs]].transpose(0, 2, 1)
            part = (ch.model_sum @ blocks.reshape(-1, NP * NP)).reshape(-1, NP, NP)
            buf[self.flat_models[ch.models].ravel()] = part.ravel()
            if len(ch.transposed):  # (model pairs of one level: their other triangle too)
                buf[ch.transposed.ravel()] += np.transpose(part[ch.same], (0, 2, 1)).ravel()
        # every row's own: U - W V^-1 W^T = J^T P (J - V^-1 P J), a chunk of rows at a time
        own = np.zeros((self.M, NP * NP))
        for sl, by_model in self.row_chunks:
            JtPs = JtP[sl]
            own += by_model @ (JtPs @ (J[sl] - Vinv[p.mg[sl]] @ np.transpose(JtPs, (0, 2, 1)))).reshape(-1, NP * NP)
        buf[self.flat_diag.ravel()] += own.ravel()
        rhs = _summed(self.by_model, bw - (WV @ bg[p.mg][..., None])[..., 0])
        return dict(buf=buf, rhs=rhs.ravel(), Vinv=Vinv, bg=bg, WV=WV, determined=determined, y=y, P=mwt, J=J)

    def step(self, ne, fac):
        """The corrections of the models (M, 7) and points (G, 3): d from the reduced system, then
        dX = V^-1 (b_g - sum W^T d) with W^T d = -P J d per row (J and P those of the matrix)."""
        p = self.prob
        d = self.levels.solve(fac, ne["rhs"]).reshape(-1, NP)
        dm, y = d[p.mw], ne["y"]
        Jd = y * dm[:, :1] + np.cross(dm[:, 1:4], y) + dm[:, 4:]  # [y, -[y]x, I] d
        WtD = -(ne["P"] @ Jd[..., None])[..., 0]
        dX = (ne["Vinv"] @ (ne["bg"] - _summed(self.by_point, WtD))[..., None])[..., 0]
        return d, dX


def _jacobian(y: np.ndarray) -> np.ndarray:
    """The model rows' Jacobians (n, 3, 7) of e = s R x + t - X by (ln s, small angles, t): [y, -[y]x, I]."""
    J = np.empty((len(y), 3, NP))
    J[:, :, 0] = y
    J[:, :, 1:4] = -skew(y)
    J[:, :, 4:] = np.eye(3)
    return J


def _jt(y: np.ndarray, v: np.ndarray) -> np.ndarray:
    """J^T v (n, 7) for the model-row Jacobians J = [y, -[y]x, I] (``linearise``) and vectors v (n, 3)."""
    return np.concatenate([(y * v).sum(axis=1)[:, None], np.cross(y, v), v], axis=1)


def _update(s, R, t, X, d, dX):
    """The corrections applied: R <- polar(I + [d theta]x) R, the polar factor (the nearest rotation, what an
    SVD gives) in closed form: c (I + [theta]x) + b theta theta^T, c = 1 / sqrt(1 + |theta|^2), b = (1 - c) / |theta|^2
    (a rotation by atan |theta| about theta)."""
    s = s * np.exp(d[:, 0])
    th = d[:, 1:4]
    r = np.sqrt(1.0 + (th * th).sum(axis=1))
    c, b = 1.0 / r, 1.0 / (r * (1.0 + r))
    Q = c[:, None, None] * (np.eye(3) + skew(th)) + b[:, None, None] * (th[:, :, None] * th[:, None, :])
    return s, Q @ R, t + d[:, 4:], X + dX


def adjust(prob: ModelProblem, config: Optional[ModelAdjustmentConfig] = None) -> ModelSolution:
    """The simultaneous adjustment of all models with statistics and data snooping."""
    t0 = time.perf_counter()
    cfg = config or ModelAdjustmentConfig()
    A = _Adjuster(prob)
    s, R, t, X = prob.scale.copy(), prob.rotation.copy(), prob.translation.copy(), prob.points.copy()
    mwt = prob.mp.copy()
    cwt = prob.cp.copy()
    model_used = np.ones(len(prob.mw), bool)
    control_used = cwt > 0
    rejected: list[dict] = []
    crit = critical_value(cfg.alpha)
    total_it, rounds = 0, 0
    converged, change = False, np.inf
    sigma0_apriori = float("nan")
    factors = np.ones(int(prob.mgroup.max()) + 1 if prob.mgroup is not None and prob.mgroup.size else 0)

    def gauss_newton(s, R, t, X):
        """Gauss-Newton with the normal matrix of the first linearisation kept while it contracts well
        (the chord method: the problem is nearly linear once the rotations are close), refactored when
        a step is more than ``CHORD_RATE`` of the one before (at that rate the last step, below the
        tolerance, is within a third of the remaining error) and, on systems cheap to factorise, after
        a step above ``CHORD_LIMIT_M``."""
        nonlocal total_it, final
        final = None  # (set only where this round converges: never a factorisation of an earlier round)
        change, previous, fixed, fresh = np.inf, np.inf, None, False
        cheap = A.levels.n_levels == 0 or int(A.levels.sizes.max()) <= CHEAP_LEVEL_MODELS
        moved = 0.0  # the ground corrections (m, the largest of each step) since the matrix kept was formed
        for it in range(cfg.max_iterations):
            total_it += 1
            e, y, ec = A.linearise(s, R, t, X, mwt, cwt)
            fresh = fixed is None
            if fresh:
                moved, ne = 0.0, None  # (the memory of the one before free for this one's)
                ne = A.normals(e, y, ec, mwt, cwt)  # (its Jacobians kept for the statistics, with the factors)
                fixed = (ne, A.levels.factor(ne.pop("buf"), prob.model_names or None))
            else:
                ne = A.normals(e, y, ec, mwt, cwt, matrix=fixed[0])
            d, dX = A.step(ne, fixed[1])
            change = float(max(np.abs(dX).max(initial=0.0), np.abs(d[:, 4:]).max(initial=0.0)))
            if not fresh and not change <= previous:
                fixed = None  # a chord step that does not contract is not taken: a fresh linearisation here
                continue
            s, R, t, X = _update(s, R, t, X, d, dX)
            if not np.isfinite(change) or change > 1e7:
                raise SolveError("model adjustment: the solution diverged (too little control to fix the block's "
                                 "datum, or models that do not fit together: check the control and the strips' "
                                 "common points)")
            moved += max(change, float(np.abs(d[:, :4]).max(initial=0.0)) * A.extent_m)  # (turns and scales as well)
            if change < cfg.tolerance_m:
                # the statistics reuse the factorisation kept when it was made near enough to the solution that
                # its Jacobians are those of the solution to STATISTICS_REUSE (relative): the cofactors and
                # tests to 4 digits and more; else they linearise once more at the solution
                final = fixed if fresh or moved <= STATISTICS_REUSE * A.extent_m else None
                return s, R, t, X, True, change
            if change > CHORD_RATE * previous or (fresh and cheap and change > CHORD_LIMIT_M):
                fixed = None  # not contracting fast enough, or far off and cheap to refactor: a fresh linearisation
            previous = change
        return s, R, t, X, False, change

    # the model rows' covariances, when kept and still the inverses of the weights (a sample of rows checked:
    # whoever changes ``mp`` without ``mcov`` gets the weights inverted again, not wrong statistics)
    sample = np.linspace(0, len(prob.mw) - 1, min(len(prob.mw), 16)).astype(np.intp)
    mcov = prob.mcov if prob.mcov is not None and np.allclose(
        prob.mcov[sample] @ prob.mp[sample], np.eye(3), rtol=0.0, atol=1e-6) else None

    def row_covariances():
        """The model rows' covariances, the inverses of ``mwt`` (the variance factors applied), when kept."""
        if mcov is None or not (factors != 1.0).any():
            return mcov
        return mcov * factors[prob.mgroup][:, None, None]

    final = None
    for round_ in range(cfg.max_snooping_rounds + 1 if cfg.snooping else 1):
        rounds = round_
        s, R, t, X, converged, change = gauss_newton(s, R, t, X)
        stats = _statistics(A, s, R, t, X, mwt, cwt, cfg.alpha, final, row_covariances())
        if round_ == 0:
            sigma0_apriori = stats["sigma0"]
            # Foerstner's variance components of the model-row groups: sigma_j^2 = v'Pv_j / r_j
            for _ in range(cfg.variance_components if prob.mgroup is not None else 0):
                f = _variance_components(prob.mgroup, stats, mwt, len(factors))
                factors *= f
                mwt /= f[prob.mgroup][:, None, None]
                A.weights_changed()
                s, R, t, X, converged, change = gauss_newton(s, R, t, X)
                stats = _statistics(A, s, R, t, X, mwt, cwt, cfg.alpha, final, row_covariances())
        if not cfg.snooping or round_ == cfg.max_snooping_rounds:
            break
        tested, limit = stats, crit
        scale, f = _tau_scale(cfg, stats)
        if cfg.test == "tau" and f > 1 and scale > 0:
            tested = dict(stats, w_model=stats["w_model"] / scale, w_control=stats["w_control"] / scale)
            limit = float(tau_critical_value(cfg.alpha, f))
        removed = _snoop(prob, tested, mwt, cwt, model_used, control_used, limit, round_ + 1)
        A.weights_changed()
        if not removed:
            break
        rejected += removed
    st = stats
    return ModelSolution(scale=s, rotation=R, translation=t, points=X + prob.offset, determined=st["determined"],
                         sigma0=st["sigma0"], redundancy=st["redundancy"], iterations=total_it, converged=converged,
                         last_change_m=change, v_model=st["v_model"], r_model=st["r_model"], w_model=st["w_model"],
                         mdb_model=st["mdb_model"], v_control=st["v_control"], r_control=st["r_control"],
                         w_control=st["w_control"], mdb_control=st["mdb_control"], model_used=model_used,
                         control_used=control_used, point_cofactor=st["Qgg"], rejected=rejected, rounds=rounds,
                         seconds=time.perf_counter() - t0, levels=A.levels.n_levels,
                         largest_level=int(A.levels.sizes.max()) if A.levels.n_levels else 0,
                         band=A.levels.kd if A.levels.band_factors else 0,
                         sigma0_apriori=sigma0_apriori,
                         variance_factors={(prob.group_names[j] if j < len(prob.group_names) else str(j)):
                                           float(np.sqrt(factors[j])) for j in range(len(factors))})


def _tau_scale(cfg: ModelAdjustmentConfig, stats: dict) -> tuple[float, int]:
    """(sigma0, redundancy) that standardise the tau-test: ``cfg.tau_sigma0`` when given, else the stage's own."""
    if cfg.tau_sigma0 is not None and np.isfinite(cfg.tau_sigma0):
        return float(cfg.tau_sigma0), int(cfg.tau_redundancy or stats["redundancy"])
    return float(stats["sigma0"]), int(stats["redundancy"])


MIN_GROUP_REDUNDANCY = 10.0  # a variance component is estimated only from a group with this much redundancy


def _variance_components(group: np.ndarray, st: dict, mwt: np.ndarray, n_groups: int) -> np.ndarray:
    """Factors on the variances of every group: v'Pv of the group over its redundancy (sum of r)."""
    use = st["row_used"]
    vpv = np.bincount(group[use], weights=st["vpv_rows"][use], minlength=n_groups)
    red = np.bincount(group[use], weights=st["r_model"][use].sum(axis=1), minlength=n_groups)
    with np.errstate(all="ignore"):
        f = np.where(red >= MIN_GROUP_REDUNDANCY, vpv / red, 1.0)
    return np.where(np.isfinite(f) & (f > 0), f, 1.0)


def _statistics(A: _Adjuster, s, R, t, X, mwt, cwt, alpha, linearised=None, qll=None) -> dict:
    """Residuals, sigma0, redundancy numbers, w and MDB from the selected inverse (of ``linearised``, when
    given: the normal equations, their factorisation and Jacobians of a linearisation within STATISTICS_REUSE
    of the models' size from the solution; else of one at the solution). ``qll``: the model rows' covariances
    (n, 3, 3), the inverses of ``mwt`` where a row is used (else they are inverted here)."""
    p = A.prob
    e, y, ec = A.linearise(s, R, t, X, mwt, cwt)
    if linearised is not None:  # the normals, their factors and Jacobians of a linearisation near the solution
        ne, fac = linearised
        J = ne["J"]  # (with the matrix's own Jacobians the redundancy numbers sum to the redundancy)
    else:
        ne = A.normals(e, y, ec, mwt, cwt)
        fac = A.levels.factor(ne.pop("buf"), p.model_names or None)
        J = ne["J"]
    Z = A.levels.selected_inverse(fac, overwrite=True)  # the factorisation is not needed after it
    Vinv = ne["Vinv"]
    # Q_ag = -sum_b Z_ab W_bg V^-1 (model row o_a = (a, g)): the row's own model's block, then the point pairs
    # (a, b) in chunks, each for both its rows (Z_ba = Z_ab^T)
    Zm = Z[A.flat_models]  # (model pairs, 7, 7)
    WVn = ne["WV"]  # (n, 7, 3): W_og V_g^-1 for every model row
    Zd = Z[A.flat_diag]  # (M, 7, 7): every model's own block
    n = len(p.mw)
    Qwg, JQJ = np.empty((n, NP, 3)), np.empty((n, 3, 3))
    for r0 in range(0, n, ROW_CHUNK):  # the rows' own model block, gathered a chunk at a time (not (n, 7, 7))
        sl = slice(r0, r0 + ROW_CHUNK)
        Qww = Zd[p.mw[sl]]
        np.matmul(Qww, WVn[sl], out=Qwg[sl])
        np.matmul(J[sl] @ Qww, np.transpose(J[sl], (0, 2, 1)), out=JQJ[sl])  # J Q_ww J^T
    np.negative(Qwg, out=Qwg)
    for ch in A.chunks:
        a, b = A.pa_sorted[ch.pairs], A.pb_sorted[ch.pairs]
        Zab = Zm[A.pair_segment[ch.pairs]]
        ZW = np.concatenate([Zab @ WVn[b], np.transpose(Zab, (0, 2, 1)) @ WVn[a]])
        Qwg[ch.rows] -= _summed(ch.row_sum, ZW)
    # Q_gg = V^-1 + V^-1 sum_ab W_ag^T Z_ab W_bg V^-1 = V^-1 - sum_a (W_ag V^-1)^T Q_ag
    Qgg = Vinv - _summed(A.by_point, np.transpose(WVn, (0, 2, 1)) @ Qwg)
    row_used = mwt[:, 0, 0] > 0  # (a row's weights are positive definite, a removed row's zero)
    r_model, PQP, Jq = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3, 3))
    for r0 in range(0, n, ROW_CHUNK):  # the rows' residual cofactors, a chunk at a time
        sl = slice(r0, r0 + ROW_CHUNK)
        np.matmul(J[sl], Qwg[sl], out=Jq[sl])  # (rows, 3, 3)
        q = JQJ[sl] - Jq[sl] - np.transpose(Jq[sl], (0, 2, 1)) + Qgg[p.mg[sl]]
        # the cofactors of the model coordinates: P^-1 (the covariance the weights came from, when kept; a removed
        # row's do not count)
        Qll = inv3(mwt[sl]) if qll is None else qll[sl]
        Qvv = np.where(row_used[sl, None, None], Qll - q, 0.0)
        r_model[sl] = np.where(row_used[sl, None], np.clip(np.diagonal(Qvv @ mwt[sl], axis1=1, axis2=2), 0.0, 1.0), 0.0)
        PQP[sl] = np.diagonal(mwt[sl] @ Qvv @ mwt[sl], axis1=1, axis2=2)
    qc = np.diagonal(Qgg[p.cg], axis1=1, axis2=2) if len(p.cg) else np.zeros((0, 3))
    r_control = np.where(cwt > 0, np.clip(1.0 - qc * cwt, 0.0, 1.0), 0.0)
    v_model = -e
    v_control = -ec
    Pv = (mwt @ v_model[..., None])[..., 0]
    vpv_rows = (v_model * Pv).sum(axis=1)
    vpv = float(vpv_rows.sum() + (cwt * v_control ** 2).sum())
    n_obs = int(3 * row_used.sum() + (cwt > 0).sum())
    determined = ne["determined"].all(axis=1)
    n_unk = NP * A.M + int(ne["determined"].sum())
    redundancy = n_obs - n_unk
    sigma0 = float(np.sqrt(vpv / redundancy)) if redundancy > 0 else float("nan")
    d0 = non_centrality(alpha)
    with np.errstate(all="ignore"):
        sig_c = np.where(cwt > 0, 1.0 / np.sqrt(cwt), np.nan)
        ok_m = (r_model > R_UNCHECKED) & row_used[:, None] & (PQP > 0)
        ok_c = (r_control > R_UNCHECKED) & (cwt > 0)
        # correlated coordinates: w_i = (P v)_i / sqrt((P Qvv P)_ii), MDB_i = delta0 / sqrt((P Qvv P)_ii)
        w_model = np.where(ok_m, Pv / np.sqrt(PQP), np.nan)
        mdb_model = np.where(ok_m, d0 / np.sqrt(PQP), np.nan)
        w_control = np.where(ok_c, v_control / (sig_c * np.sqrt(r_control)), np.nan)
    pair_c, pair_o, rho = _control_model_correlation(p, Qgg, Jq, mwt, cwt, r_control, PQP, row_used)
    return dict(pair_c=pair_c, pair_o=pair_o, rho=rho, v_model=v_model, r_model=r_model, w_model=w_model, mdb_model=mdb_model,
                v_control=v_control, r_control=r_control, w_control=w_control,
                mdb_control=minimal_detectable_blunder(np.nan_to_num(sig_c), r_control, alpha),
                sigma0=sigma0, redundancy=redundancy, Qgg=Qgg, determined=determined, vpv=vpv,
                vpv_rows=vpv_rows, row_used=row_used)


def _control_model_correlation(p: ModelProblem, Qgg, Jq, mwt, cwt, r_control, PQP, row_used):
    """The correlation of every control coordinate's w-test with those of its point's model coordinates (same
    axis): pairs (control row, model row) and rho (m, 3), nan where either is not tested.

    Q_vv between a control row (v = X_given - X) and a model row (v = X - s R x - t) of one ground point g is
    Q_gg - (J Q_wg)^T; the w's are e_i^T P v / sqrt(e_i^T P Q_vv P e_i). |rho| ~ 1 (a point in one model, its
    control and model coordinate fully correlated): the two alternatives cannot be told apart."""
    ctrl_of = np.full(len(p.ground_ids), -1)
    ctrl_of[p.cg] = np.arange(len(p.cg))
    po = np.flatnonzero((ctrl_of[p.mg] >= 0) & row_used) if len(p.cg) else np.zeros(0, int)
    pc = ctrl_of[p.mg[po]]
    cross = cwt[pc][:, :, None] * ((Qgg[p.mg[po]] - np.transpose(Jq[po], (0, 2, 1))) @ mwt[po])
    with np.errstate(all="ignore"):
        rho = np.diagonal(cross, axis1=1, axis2=2) / np.sqrt(cwt[pc] * r_control[pc] * PQP[po])
    return pc, po, np.where((cwt[pc] > 0) & (r_control[pc] > R_UNCHECKED) & (PQP[po] > 0), rho, np.nan)


SNOOP_RATIO = 0.5  # a round removes only observations with |w| >= this x the round's largest


def _snoop(prob: ModelProblem, st: dict, mwt, cwt, model_used, control_used, crit, round_) -> list[dict]:
    """One round of data snooping: every observation with |w| above the critical value whose model
    and point are not touched by a larger one of this round is removed (a model point with all
    three coordinates, a control point on its axis)."""
    am = np.where(np.isfinite(st["w_model"]), np.abs(st["w_model"]), 0.0)
    ac = np.where(np.isfinite(st["w_control"]), np.abs(st["w_control"]), 0.0)
    cand = [(float(am[o].max()), "m", int(o), int(np.argmax(am[o]))) for o in np.flatnonzero(am.max(axis=1) > crit)]
    cand += [(float(ac[c, a]), "c", int(c), int(a)) for c, a in zip(*np.nonzero(ac > crit))]
    if not cand:
        return []
    # A control coordinate whose test cannot be told from a model coordinate's of its point (|rho| ~ 1: a
    # point in one model) is not separable by this adjustment. Usually the model coordinate comes from rays
    # already tested in its window, so the control coordinate is the one to doubt; but where the windows
    # detected an error in the point's images without locating it (``msuspect``) the model coordinate is
    # the doubtful one: it is removed and the control coordinate kept, both reported.
    tied_row: dict = {}  # (control row, axis) -> the model rows inseparable from it
    if len(st["pair_c"]):
        for j, a in zip(*np.nonzero(np.abs(np.nan_to_num(st["rho"])) >= INSEPARABLE_RHO)):
            tied_row.setdefault((int(st["pair_c"][j]), int(a)), []).append(int(st["pair_o"][j]))
    suspect = prob.msuspect if prob.msuspect is not None else np.zeros(len(prob.mw), bool)

    def rank(c):
        w, k, i, a = c
        if k == "c" and (i, a) in tied_row:
            rows = tied_row[(i, a)]
            if suspect[rows].any():  # the model coordinate takes the control's place
                return (w * (1 + 1e-9), "m", int(rows[int(np.argmax(am[rows, a]))]), a, i)
            return (max(w, float(am[rows, a].max())) * (1 + 1e-9), k, i, a, None)  # ahead of its model coordinate
        return (w, k, i, a, None)

    cand = [rank(c) for c in cand]
    # the largest |w| first; values equal to 10 digits (the two model coordinates of a point in two models,
    # fully correlated) in row order, not in the order their rounding happens to give
    cand.sort(key=lambda x: -float(f"{x[0]:.10g}"))
    cand = [c for c in cand if c[0] >= SNOOP_RATIO * cand[0][0]]
    by_point = np.argsort(prob.mg, kind="stable")  # the rows of every point, in row order
    bounds = np.searchsorted(prob.mg[by_point], np.arange(len(prob.ground_ids) + 1))

    def used_rows(g: int) -> np.ndarray:
        rows = by_point[bounds[g]:bounds[g + 1]]
        return rows[st["row_used"][rows]]

    touched_models: set = set()
    touched_points: set = set()
    out = []
    for w_abs, kind, i, axis, ctrl in cand:
        g = int(prob.mg[i] if kind == "m" else prob.cg[i])
        near = set(prob.mw[used_rows(g)].tolist())
        mods = {int(prob.mw[i])} if kind == "m" else set()
        if g in touched_points or (mods | near) & touched_models:
            continue
        touched_points.add(g)
        touched_models |= mods | near
        if kind == "m":
            mwt[i] = 0.0
            model_used[i] = False
            entry = {"kind": "model", "row": i, "model": int(prob.mw[i]), "point": prob.ground_ids[g],
                     "axis": "XYZ"[axis], "w": float(st["w_model"][i, axis]), "v_m": float(st["v_model"][i, axis]),
                     "round": round_}
            if ctrl is not None:  # in place of its control coordinate, with which it is not separable
                entry.update(control_w=float(st["w_control"][ctrl, axis]), not_located=True)
            out.append(entry)
        else:
            cwt[i, axis] = 0.0
            control_used[i, axis] = False
            entry = {"kind": "control", "row": i, "point": prob.ground_ids[g], "axis": "XYZ"[axis],
                     "w": float(st["w_control"][i, axis]), "v_m": float(st["v_control"][i, axis]), "round": round_}
            rows = tied_row.get((i, axis)) or [o_ for o_ in used_rows(g).tolist() if am[o_, axis] > crit]
            o = rows[int(np.argmax(am[rows, axis]))] if rows else None
            if o is not None:  # found through its own model coordinate (the pair's statistic)
                entry.update(w_pair=float(st["w_model"][o, axis]), r_pair=float(st["r_model"][o, axis]),
                             mdb_pair=float(st["mdb_model"][o, axis]))
            out.append(entry)
    return out


# ----------------------------------------------------------------------------- from windows to a problem
def _window_rows(obs, wrun):
    """The window rows that take part, with their window, slot and model point (internal)."""
    wins = wrun.windows
    W = len(wins)
    n_pt = np.array([len(w.point_ids) for w in wins])
    Pm = int(n_pt.max())
    pid = {q: i for i, q in enumerate(obs.point_ids)}
    phid = {p: i for i, p in enumerate(obs.photo_ids)}
    photos = np.array([[phid[p] for p in w.photo_ids] for w in wins])  # (W, k)
    keys = np.concatenate([wi * len(obs.point_ids) + np.array([pid[q] for q in w.point_ids], np.int64)
                           for wi, w in enumerate(wins)])
    local = np.concatenate([np.arange(len(w.point_ids)) for w in wins])
    order = np.argsort(keys)
    win, oi = wrun.win, wrun.obs_index
    rk = win.astype(np.int64) * len(obs.point_ids) + obs.point_index[oi]
    pos = np.minimum(np.searchsorted(keys[order], rk), len(keys) - 1)
    hit = keys[order][pos] == rk
    use = hit & ~wrun.rejected & ~wrun.inactive
    win, oi, pl = win[use], oi[use], local[order[pos[use]]]
    slot = np.argmax(photos[win] == obs.photo_index[oi][:, None], axis=1)
    eo = np.stack([w.eo for w in wins])  # (W, k, 6)
    pts = np.zeros((W, Pm, 3))
    for wi, w in enumerate(wins):
        pts[wi, :len(w.point_ids)] = w.points
    return W, n_pt, Pm, win, oi, pl, slot, eo, pts


def window_covariances_dense(obs, wrun) -> list[tuple[np.ndarray, np.ndarray]]:
    """The covariance (model units^2, a-priori sigma0 = 1) of every window's model points (P, 3, 3)
    and projection centres (k, 3, 3), from the window's own least squares: all collinearity
    equations linearised at the window's solution, the normal matrix of orientation and points
    (with the window's datum) inverted, then S-transformed to the model's inner datum (the
    minimum-trace solution over its points and centres: the 7 similarity parameters, which the
    model adjustment estimates, removed). All windows at once, padded to the largest."""
    from .geometry import collinearity, rotation_matrix_derivatives
    from .window import datum_mask

    k = wrun.k
    if not wrun.windows:
        return []
    W, n_pt, Pm, win, oi, pl, slot, eo, pts = _window_rows(obs, wrun)
    u = 6 * k + 3 * Pm
    ang = eo[win, slot, 3:]
    _, d_ang, d_cen, d_pt, _ = collinearity(pts[win, pl], eo[win, slot, :3], ang, obs.focal_mm[obs.photo_index[oi]],
                                            rotation=rotation_matrix(ang),
                                            rotation_derivatives=rotation_matrix_derivatives(ang))
    J = np.concatenate([d_cen, d_ang, d_pt], axis=2)  # (n, 2, 9): X0 Y0 Z0 omega phi kappa | X Y Z
    wgt = 1.0 / obs.sigma_mm[oi] ** 2
    JtJ = np.einsum("nai,naj->nij", J, J) * wgt[:, None, None]  # (n, 9, 9)
    cols = np.concatenate([6 * slot[:, None] + np.arange(6), 6 * k + 3 * pl[:, None] + np.arange(3)], axis=1)
    flat = (win[:, None, None] * u + cols[:, :, None]) * u + cols[:, None, :]
    N = np.bincount(flat.ravel(), weights=JtJ.ravel(), minlength=W * u * u).reshape(W, u, u)
    fixed = np.zeros((W, u), bool)
    fixed[:, :6 * k] = datum_mask(k).ravel()
    fixed[:, 6 * k:] = (np.arange(Pm)[None, :] >= n_pt[:, None]).repeat(3, axis=1)
    N = np.where(fixed[:, :, None] | fixed[:, None, :], 0.0, N)
    idx = np.arange(u)
    N[:, idx, idx] = np.where(fixed, 1.0, N[:, idx, idx])
    Q = np.linalg.inv(N)
    Q = np.where(fixed[:, :, None] | fixed[:, None, :], 0.0, Q)
    # the coordinates: points, then centres
    ci = np.concatenate([6 * k + np.arange(3 * Pm), (6 * np.arange(k)[:, None] + np.arange(3)).ravel()])
    C = Q[:, ci[:, None], ci[None, :]]  # (W, 3 (Pm + k), 3 (Pm + k))
    xyz = np.concatenate([pts, eo[:, :, :3]], axis=1)  # (W, Pm + k, 3)
    valid = np.concatenate([np.arange(Pm)[None, :] < n_pt[:, None], np.ones((W, k), bool)], axis=1)
    cen = (xyz * valid[..., None]).sum(axis=1) / valid.sum(axis=1)[:, None]
    x = (xyz - cen[:, None, :]) * valid[..., None]
    H = np.zeros((W, Pm + k, 3, NP))
    H[..., 0] = x
    H[..., 1:4] = -skew(x)
    H[..., 4:] = np.eye(3) * valid[..., None, None]
    H = H.reshape(W, 3 * (Pm + k), NP)
    HtH = np.transpose(H, (0, 2, 1)) @ H
    S = np.eye(3 * (Pm + k))[None] - H @ np.linalg.solve(HtH, np.transpose(H, (0, 2, 1)))
    C = S @ C @ np.transpose(S, (0, 2, 1))
    blocks = C.reshape(W, Pm + k, 3, Pm + k, 3)
    diag = blocks[:, np.arange(Pm + k), :, np.arange(Pm + k), :].transpose(1, 0, 2, 3)  # (W, Pm + k, 3, 3)
    return [(diag[wi, :n_pt[wi]], diag[wi, Pm:]) for wi in range(W)]


def model_sigmas(points: np.ndarray, rays: np.ndarray, window: np.ndarray, centres: np.ndarray, focal_mm: np.ndarray,
                 sigma_image_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """A-priori sigmas (model units) of the windows' model points (n, 3; ``window`` (n,) their window,
    sorted) and centres (W, k, 3), ``focal_mm`` (W,) per window: see the module docstring (image sigma x
    photo scale, depth-dependent in Z)."""
    W = len(centres)
    zc = centres[:, :, 2].mean(axis=1)
    depth = np.maximum(zc[window] - points[:, 2], 1e-6)
    m = depth / focal_mm[window]  # model units per mm of image
    n = np.maximum(rays, 2).astype(float)
    s_xy = m * sigma_image_mm / np.sqrt(n)
    s_z = (depth / (n - 1)) * m * sigma_image_mm * np.sqrt(12.0 * (n - 1) / (n * (n + 1)))
    pts = np.column_stack([s_xy, s_xy, s_z])
    # the centres: the median depth of the window's points at the photo scale
    cnt = np.bincount(window, minlength=W)
    start = np.r_[0, np.cumsum(cnt)[:-1]]
    d = depth[np.lexsort((depth, window))]
    mid = start + cnt // 2
    lo = np.where(cnt % 2 == 0, mid - 1, mid)
    med = np.where(cnt > 0, 0.5 * (d[np.minimum(lo, len(d) - 1)] + d[np.minimum(mid, len(d) - 1)]), focal_mm)
    mc = med / focal_mm
    cen = np.broadcast_to((mc * sigma_image_mm)[:, None, None], centres.shape).copy()
    return pts, cen


def build_problem(project, obs, wrun, strips_windows: list[list[int]], config: ModelAdjustmentConfig,
                  warnings: list[str]) -> ModelProblem:
    """The models of the oriented windows (``strips_windows``: the window indices of every strip),
    the control of the project and start values (cantilever chain of every strip fitted to the
    control and to the strips already placed, then a closed-form similarity of every model)."""
    from .strip import control_weights

    wins = wrun.windows
    a = wrun.arrays
    M = len(wins)
    sigma_img = float(np.median(obs.sigma_mm)) if obs.n else 0.005
    # the rows: every window's model points, then its projection centres
    k = wrun.k
    n_pt = np.diff(a.point_start)
    pw = np.repeat(np.arange(M), n_pt)
    mpts = a.points
    rays = a.point_rays.astype(int)
    cen = a.eo[:, :, :3]  # (M, k, 3)
    focal_w = np.median(obs.focal_mm[a.photos], axis=1)
    ps, cs = model_sigmas(mpts, rays, pw, cen, focal_w, sigma_img)
    n_rows = n_pt + k
    first = np.r_[0, np.cumsum(n_rows)[:-1]]  # the first row of every window
    row_pt = np.arange(len(pw)) + k * pw  # the rows of the points (the centres follow each window's points)
    row_cen = (first + n_pt)[:, None] + np.arange(k)  # (M, k)
    mw = np.repeat(np.arange(M), n_rows)
    xyz = np.zeros((len(mw), 3))
    xyz[row_pt] = mpts
    xyz[row_cen.ravel()] = cen.reshape(-1, 3)
    msig = np.zeros((len(mw), 3))
    msig[row_pt] = ps
    msig[row_cen.ravel()] = cs.reshape(-1, 3)
    centroid = np.stack([np.bincount(mw, weights=xyz[:, i], minlength=M) for i in range(3)], axis=1) / n_rows[:, None]
    mx = xyz - centroid[mw]
    # ground points: model points and projection centres, numbered in the order first seen
    # every row's ground point: a model point's point, a centre's photo (after all points), numbered in the order
    # they first come
    P = len(a.point_ids)
    key = np.empty(len(mw), np.intp)
    key[row_pt] = a.point_index
    key[row_cen.ravel()] = P + a.photos.ravel()
    keys, mg = first_seen_order(key)
    ground_ids = [a.point_ids[q] if q < P else CENTRE_PREFIX + a.photo_ids[q - P] for q in keys.tolist()]
    gid: dict[str, int] = {q: i for i, q in enumerate(ground_ids)}
    # variance-component groups: points with 2 / 3 / 4+ rays, centres
    mgroup = np.full(len(mw), 3, np.intp)
    mgroup[row_pt] = np.clip(rays, 2, 4) - 2
    group_names = ["points 2 rays", "points 3 rays", "points 4+ rays", "centres"]
    G = len(ground_ids)
    is_centre = np.zeros(G, bool)
    is_centre[mg[row_cen.ravel()]] = True
    # control
    controlled = {q for q, g in project.points.items() if g.role in ("control", "horizontal", "vertical")}
    ctrl = [q for q in ground_ids if q in controlled and not q.startswith(CENTRE_PREFIX)]
    cxyz, cW = control_weights(project, ctrl)
    keep = (cW > 0).any(axis=1)
    ctrl = [q for q, k in zip(ctrl, keep) if k]
    cxyz, cW = cxyz[keep], cW[keep]
    cg = np.array([gid[q] for q in ctrl], np.intp)
    given = cW > 0
    offset = np.nanmean(np.where(given, cxyz, np.nan), axis=0) if len(ctrl) else np.zeros(3)
    offset = np.where(np.isfinite(offset), offset, 0.0)
    cx = np.where(given, cxyz - offset, 0.0)
    # start values
    X0 = _start_points(project, wrun, strips_windows, ctrl, cxyz, cW, config, warnings)
    start_info = X0
    X0.values = X0.values - offset
    Xg = np.full((G, 3), np.nan)
    at = np.fromiter(map(X0.index.get, ground_ids, repeat(-1)), np.intp, G)
    Xg[at >= 0] = X0.values[at[at >= 0]]
    src_rows = np.isfinite(Xg[mg]).all(axis=1)
    sc, Rm, tm, cnt = similarity_closed_form_batched(mx[src_rows], Xg[mg[src_rows]], mw[src_rows], M)
    if (cnt < 3).any():
        bad = int(np.flatnonzero(cnt < 3)[0])
        raise SolveError(f"model adjustment: model {window_label(wins[bad].photo_ids)} has no start", wins[bad].photo_ids)
    # points without a start position: from their first model
    miss = ~np.isfinite(Xg).all(axis=1)
    if miss.any():
        first = np.full(G, -1)
        first[mg[::-1]] = np.arange(len(mg))[::-1]
        o = first[miss]
        Xg[miss] = sc[mw[o], None] * (Rm[mw[o]] @ mx[o][..., None])[..., 0] + tm[mw[o]]
    # weights: the model covariance (model units) into the ground system with the start similarity
    if config.weights == "window":
        if wrun.model_covariances is None:
            raise ValueError("model adjustment: the windows were oriented without their model covariances "
                             "(WindowConfig.model_covariances)")
        CS, n_pt = wrun.model_covariances, np.diff(a.point_start)  # the windows' own
        Pm = CS.shape[1] - wrun.k
        valid = np.concatenate([np.arange(Pm)[None, :] < n_pt[:, None], np.ones((len(n_pt), wrun.k), bool)], axis=1)
        Cm = CS[valid]  # every window's points, then its centres
    elif config.weights == "simple":
        Cm = np.zeros((len(msig), 3, 3))
        Cm[:, [0, 1, 2], [0, 1, 2]] = msig ** 2
    else:
        raise SolveError(f"model adjustment: weights must be 'window' or 'simple' (got {config.weights!r})")
    Cm[:, [0, 1, 2], [0, 1, 2]] += ((0.05 * msig.min(axis=1)) ** 2)[:, None]  # a floor: never an infinite weight
    Rw = Rm[mw]
    Cg = (sc[mw] ** 2)[:, None, None] * (Rw @ Cm @ np.transpose(Rw, (0, 2, 1)))
    Cg *= 1.0 + config.shared_images * (wrun.k - 1)
    P = inv3(Cg)
    msig_g = np.sqrt(np.diagonal(Cg, axis1=1, axis2=2))
    with np.errstate(divide="ignore"):
        csig = np.where(given, 1.0 / np.sqrt(np.where(given, cW, 1.0)), np.nan)
    not_located = {e["point"] for e in wrun.not_located if e["action"] == "kept"}
    msuspect = np.isin(mg, [gid[q] for q in not_located if q in gid])
    return ModelProblem(n_models=M, ground_ids=ground_ids, mw=mw, mg=mg, mx=mx, mp=P,
                        cg=cg, cx=cx, cp=cW, offset=offset, scale=sc, rotation=Rm, translation=tm, points=Xg,
                        model_names=ModelNames(wins), msigma=msig_g, csigma=csig,
                        mgroup=mgroup, group_names=group_names, start=start_info, msuspect=msuspect,
                        is_centre=is_centre, mcov=Cg)


@dataclass
class _Positions:
    index: dict
    values: np.ndarray
    models: list = field(default_factory=list)  # the strips' cantilever chains (core.strip.StripModel)
    fits: list = field(default_factory=list)  # their fits to control and placed points (core.strip.ControlFit)
    ties: Optional[dict] = None  # how the placed strips agreed at their shared points (before the adjustment)


def start_tie_sigma_m(control_weights: np.ndarray, config: ModelAdjustmentConfig) -> float:
    """The sigma (m) of a point placed by another strip in the start's fit of a strip: ``start_tie_sigma`` x
    the median sigma of the planimetric control coordinates (of all control coordinates where there is no
    planimetric control); ``control_weights`` (n, 3), 0 where not controlled."""
    w = control_weights[:, :2][control_weights[:, :2] > 0]
    if not w.size:
        w = control_weights[control_weights > 0]
    return config.start_tie_sigma * (float(np.median(1.0 / np.sqrt(w))) if w.size else 0.05)


def _start_points(project, wrun, strips_windows, ctrl, cxyz, cW, config, warnings) -> _Positions:
    """Ground start positions of every point and centre: each strip's cantilever chain fitted
    (similarity + polynomial) to its control and to the points of strips already placed, the
    strips taken in the order of how much they see of what is known."""
    from .strip import apply_fit, chain_windows, fit_to_control

    models = [chain_windows(wrun, ids) for ids in strips_windows if ids]
    index: dict[str, int] = {}  # every point and centre of every strip
    strips = []  # per strip: the indices of its points then its centres, their model coordinates
    for m in models:
        names = [*m.point_ids, *(CENTRE_PREFIX + p for p in m.photo_ids)]
        strips.append((np.array([index.setdefault(q, len(index)) for q in names], np.intp),
                       np.concatenate([m.point_xyz, m.centre_xyz]).reshape(-1, 3)))
    G = len(index)
    ctrl_of = np.full(G, -1, np.intp)  # the control row of a point (centres are never control)
    for c, q in enumerate(ctrl):
        if q in index:
            ctrl_of[index[q]] = c
    is_centre = np.zeros(G, bool)
    for m, (ids, _) in zip(models, strips):
        is_centre[ids[len(m.point_ids):]] = True  # every strip's rows: its points, then its centres
    total, count = np.zeros((G, 3)), np.zeros(G, np.intp)  # the sum and number of the positions placed
    placed = np.zeros(len(models), bool)
    fits = [None] * len(models)
    tie_sigma = start_tie_sigma_m(cW, config)
    tie_w = 1.0 / tie_sigma ** 2
    n_ctrl_of = np.array([int((ctrl_of[ids] >= 0).sum()) for ids, _ in strips])
    order = []
    for _ in range(len(models)):
        score = [-1 if placed[i] else n_ctrl_of[i] * 10 + int(((count[ids] > 0) & ~is_centre[ids]).sum())
                 for i, (ids, _) in enumerate(strips)]
        si = int(np.argmax(score))
        m, (ids, xyz) = models[si], strips[si]
        c = ctrl_of[ids]
        is_c = c >= 0
        known = ~is_c & (count[ids] > 0)
        use = is_c | known  # control, then points and centres of strips already placed (as they come)
        n_ctrl = int(is_c.sum())
        if use.sum() < 3:
            raise SolveError(f"too little control to place the strip {m.photo_ids[0]}..{m.photo_ids[-1]}: it sees "
                             f"{n_ctrl} control point(s) (a 3D similarity needs 3 with X, Y and Z, or 2 with X and Y "
                             f"and 3 with Z) and {int(use.sum()) - n_ctrl} point(s) of strips already placed",
                             m.photo_ids)
        with np.errstate(invalid="ignore", divide="ignore"):
            dst = np.where(is_c[:, None], cxyz[c], total[ids] / count[ids, None])[use]
        W = np.where(is_c[:, None], cW[c], tie_w)[use]
        try:
            fit = fit_to_control(xyz[use], dst, W, m.centre_xyz,
                                 config.polynomial_degree if n_ctrl else 0)
        except SolveError as exc:
            raise SolveError(f"strip of photos {m.photo_ids[0]}..{m.photo_ids[-1]}: {exc}", m.photo_ids) from None
        fits[si] = fit
        g = apply_fit(fit, xyz)
        total[ids] += g
        count[ids] += 1
        order.append((ids, g))
        placed[si] = True
    values = total / np.maximum(count, 1)[:, None]
    return _Positions(index, values, models, fits, _start_ties(order, values, count, ctrl_of, is_centre, index,
                                                               tie_sigma))


def _start_ties(placed: list[tuple[np.ndarray, np.ndarray]], mean: np.ndarray, count: np.ndarray, ctrl_of, is_centre,
                index: dict[str, int], tie_sigma: float) -> Optional[dict]:
    """How the placed strips agree at the points they share (not control, not centres): the RMS of the
    positions' deviations from their mean x sqrt(2) (a difference's) and the worst point's spread."""
    ids = np.concatenate([i for i, _ in placed])
    g = np.concatenate([x for _, x in placed])
    multi = (count > 1) & (ctrl_of < 0) & ~is_centre
    rows = multi[ids]
    if not rows.any():
        return None
    ids, g = ids[rows], g[rows]
    dev = g - mean[ids]
    hi = np.full((len(mean), 3), -np.inf)
    lo = np.full((len(mean), 3), np.inf)
    np.maximum.at(hi, ids, g)
    np.minimum.at(lo, ids, g)
    spread = np.where(multi, (hi - lo).max(axis=1), -np.inf)
    names = list(index)
    w = int(np.argmax(spread))
    return {"points": int(multi.sum()), "rms_m": (np.sqrt((dev ** 2).mean(axis=0)) * np.sqrt(2)).tolist(),
            "worst": names[w], "worst_m": float(spread[w]), "sigma_m": [tie_sigma] * 3,
            "stage": "start (before the model adjustment)"}


# ----------------------------------------------------------------------------- the stage
def solve_models(project, obs, wrun, strips_windows, method, strip_config, t0, warnings, step=None,
                 all_obs=None, obs_check=None):
    """Models -> ground by the simultaneous adjustment, then resection and the report (the
    default path of ``core.strip.run``)."""
    import dataclasses

    from .strip import _report, _resect_all

    windows_gt = windows_global_test(wrun, strip_config.global_alpha)
    cfg = dataclasses.replace(DEFAULTS, polynomial_degree=max(strip_config.polynomial_degree, 0),
                              snooping=DEFAULTS.snooping and strip_config.window.snooping,  # one switch for both
                              test=stage_test(strip_config.window.test, wrun, strip_config.global_alpha),
                              tau_sigma0=windows_gt.sigma0 if windows_gt else None,
                              tau_redundancy=windows_gt.redundancy if windows_gt else None)
    if step:
        step(0.5, "adjusting the models together")
    prob = build_problem(project, obs, wrun, strips_windows, cfg, warnings)
    sol = adjust(prob, cfg)
    if not sol.converged:
        warnings.append(f"model adjustment: not converged in {cfg.max_iterations} iterations "
                        f"(last change {sol.last_change_m * 1e3:.1f} mm)")
    is_centre = prob.centre_mask()
    at_point, at_centre = sol.determined & ~is_centre, sol.determined & is_centre
    ground = dict(zip(compress(prob.ground_ids, at_point.tolist()), sol.points[at_point]))
    centres_g = {q[len(CENTRE_PREFIX):]: x for q, x in zip(compress(prob.ground_ids, at_centre.tolist()),
                                                           sol.points[at_centre])}
    # every photo's ground rotation from the window in which it is the reference photo, else the first it is in
    a = wrun.arrays
    M_all = (rotation_matrix(a.eo[:, :, 3:]) @ np.transpose(sol.rotation, (0, 2, 1))[:, None]).reshape(-1, 3, 3)
    flat = a.photos.ravel()
    photos, first = np.unique(flat, return_index=True)
    choice = np.full(len(a.photo_ids), -1)
    choice[photos] = first
    ref = np.flatnonzero(np.arange(len(flat)) % wrun.k == reference_photo(wrun.k))
    choice[flat[ref]] = ref
    rot_g = dict(zip([a.photo_ids[i] for i in photos.tolist()], M_all[choice[photos]]))
    if step:
        step(0.85, "resection")
    eo_ground, res_info = _resect_all(project, obs, ground, centres_g, rot_g, warnings)
    if obs_check is not None:  # independent check points: intersected from the resected photos
        from .strip import _intersect_check_points

        _intersect_check_points(all_obs, obs_check, eo_ground, ground, warnings)
    st = prob.start
    report = _report(project, obs, wrun, st.models, st.fits, ground, eo_ground, res_info, method, strip_config,
                     time.perf_counter() - t0, warnings)
    report.details["strip_ties"] = st.ties
    report.details["start"] = "cantilever chain of every strip fitted to its control and to the strips placed before"
    report.solve_seconds = time.perf_counter() - t0
    report.warnings.extend(wrun.snooping_notes)
    report.warnings.extend(wrun.iteration_notes)
    _add_statistics(report, prob, sol, cfg, wrun, project, strip_config)
    return report


def _add_statistics(report, prob: ModelProblem, sol: ModelSolution, cfg: ModelAdjustmentConfig, wrun, project,
                    strip_config):
    """The report's statistics. sigma0 and the global test are those of the image observations (the windows'
    adjustments, sigma0 ~ 1 when the a-priori image sigma is right): the model stage's own v'Pv is no
    chi-square test, because overlapping models share images and that correlation is neglected (its
    sigma0, 0.3-0.7 by design, is reported beside). Point sigmas scale the model stage's cofactors by the
    windows' sigma0 (on simulated blocks the check points' errors are then 0.7-0.8 of their sigmas, like
    the bundle's; scaled by the model stage's sigma0 they were 1.6-1.9, too optimistic)."""
    crit = critical_value(cfg.alpha)
    window_sigma0 = report.sigma0
    window_redundancy = report.redundancy
    report.converged = report.converged and sol.converged
    report.iterations = max(report.iterations, sol.iterations)
    report.global_test = global_test(window_sigma0, window_redundancy, project.settings.global_test_alpha,
                                     project.settings.image_sigma_um)
    paired = {(rj["point"], rj["axis"]): rj for rj in sol.rejected if rj["kind"] == "control" and "w_pair" in rj}
    tests = []
    rows, axes = np.nonzero(prob.cp > 0)
    for c, a, v, sigma, r, w, mdb, used in zip(
            rows.tolist(), axes.tolist(), *(x[rows, axes].tolist() for x in (
                sol.v_control, prob.csigma, sol.r_control, sol.w_control, sol.mdb_control, sol.control_used))):
        q = prob.ground_ids[prob.cg[c]]
        rj = paired.get((q, "XYZ"[a]))
        if rj is not None and not np.isfinite(w):
            # a control coordinate not checked on its own (its point in one model): the statistic that
            # found it is its model coordinate's, with which it is fully correlated
            r, w, mdb = rj["r_pair"], rj["w_pair"], rj["mdb_pair"]
        tests.append(ControlTest(q, "XYZ"[a], v, sigma, r, w, mdb, flagged=not used))
    report.control_tests = tests
    from .strip import snooping_reason

    wcfg = strip_config.window
    w_crit, w_reason = snooping_reason(project, report, wcfg, wrun, window_sigma0, strip_config.global_alpha)
    n_img = len(report.residuals.flagged_axes)
    n_control = sum(1 for rj in sol.rejected if rj["kind"] == "control")
    tau_sigma0, tau_f = _tau_scale(cfg, {"sigma0": sol.sigma0, "redundancy": sol.redundancy})
    model_crit = crit if cfg.test == "w" else float(tau_critical_value(cfg.alpha, tau_f))
    if cfg.test == "tau":
        model_test = (f"the tau-test, Baarda's w over the windows' sigma0 ({tau_sigma0:.3f}; the model stage's own "
                      f"is no estimate of the image sigma), at alpha {cfg.alpha:g} (critical {model_crit:.2f})")
    else:
        model_test = (f"Baarda's w with the windows' own covariances and the control sigmas at alpha {cfg.alpha:g} "
                      f"(critical {crit:.2f}): stricter than the windows' because the correlation of overlapping "
                      "models is neglected")
    if wcfg.test == "auto":
        model_test += (", as the windows' global test after their snooping decides (the model stage's own sigma0 "
                       "is no chi-square statistic)")
    report.snooping = {
        "test": cfg.test, "alpha": wcfg.alpha, "critical": w_crit, "removed_by_test": dict(wrun.removed_by_test),
        "removed": n_img + len(sol.rejected), "removed_images": n_img, "removed_control": n_control,
        "removed_model_points": len(sol.rejected) - n_control, "enabled": bool(wcfg.snooping),
        "reason": (w_reason + ("" if not wcfg.snooping else
                   f"; in the model adjustment, model coordinates and control by {model_test}")),
        "model_stage": {"test": cfg.test, "alpha": cfg.alpha, "rounds": sol.rounds, "critical": model_crit}}
    if report.global_test is not None and not report.global_test.passed:
        report.warnings.append(report.global_test.line() + f"; snooping: {w_reason}")
    sd = window_sigma0 * np.sqrt(np.diagonal(sol.point_cofactor, axis1=1, axis2=2))
    at_point = sol.determined & ~prob.centre_mask()
    report.point_sigmas = dict(zip(compress(prob.ground_ids, at_point.tolist()), sd[at_point]))
    for rj in sol.rejected:
        if rj["kind"] == "control":
            report.warnings.append(f"control {rj['point']} {rj['axis']}: {rj['v_m']:+.3f} m from the adjusted "
                                   f"position (|w| {abs(rj['w']):.1f} > {crit:.2f}), rejected: check its coordinates")
        elif rj.get("not_located"):
            report.warnings.append(f"model point {rj['point']} in model {prob.model_names[rj['model']]}: "
                                   f"{rj['axis']} {rj['v_m']:+.3f} m (|w| {abs(rj['w']):.1f}), rejected in place of "
                                   f"control {rj['point']} {rj['axis']} (|w| {abs(rj['control_w']):.1f}): the two "
                                   f"tests are not separable and the windows found an error in {rj['point']}'s "
                                   "images that they could not locate; the control coordinate is kept")
        else:
            report.warnings.append(f"model point {rj['point']} in model {prob.model_names[rj['model']]}: "
                                   f"{rj['axis']} {rj['v_m']:+.3f} m (|w| {abs(rj['w']):.1f}), rejected")
    if sol.sigma0 > 1.5:
        report.warnings.append(f"model adjustment: sigma0 {sol.sigma0:.2f} -- the models agree worse than their "
                               "own covariances predict: look at the largest model residuals and the joins")
    used = sol.model_used
    report.message = (f"{len(wrun.windows)} {_kind(wrun.k)} models adjusted together (7 unknowns each, "
                      f"{len(prob.ground_ids)} points and centres), redundancy {sol.redundancy}, model-stage sigma0 "
                      f"{sol.sigma0:.3f} (no chi-square test: overlapping models share images); sigma0 of the "
                      f"image observations {window_sigma0:.3f}; " + report.message.split("; ", 1)[-1])
    report.details["sigma0_parts"] = {
        "windows": {"sigma0": window_sigma0, "redundancy": int(window_redundancy),
                    "vpv": float(window_sigma0 ** 2 * window_redundancy)},
        "model_stage": {"sigma0": sol.sigma0, "redundancy": int(sol.redundancy),
                        "vpv": float(sol.sigma0 ** 2 * sol.redundancy)}}
    report.details["model_adjustment"] = {
        "models": prob.n_models, "ground_points": len(prob.ground_ids), "model_rows": int(len(prob.mw)),
        "control_coordinates": int((prob.cp > 0).sum()), "sigma0": sol.sigma0, "redundancy": sol.redundancy,
        "iterations": sol.iterations, "converged": sol.converged, "last_change_m": sol.last_change_m,
        "snooping_rounds": sol.rounds, "sigma0_apriori_weights": sol.sigma0_apriori,
        "variance_factors": sol.variance_factors, "rejected": sol.rejected, "seconds": sol.seconds,
        "levels": sol.levels, "largest_level_models": sol.largest_level,
        "band_half_width": sol.band,
        "rms_model_residual_m": np.sqrt(np.mean(sol.v_model[used] ** 2, axis=0)).tolist() if used.any() else None,
        "redundancy_numbers_model": float(sol.r_model.sum()), "redundancy_numbers_control": float(sol.r_control.sum()),
        "largest_w": _largest_w(prob, sol),
    }
    report.details["window_sigma0"] = window_sigma0


def _largest_w(prob: ModelProblem, sol: ModelSolution, n: int = 20) -> list[dict]:
    """The model coordinates with the largest |w| (point, model, axis, v m, r, w, MDB m), for the operator."""
    aw = np.where(np.isfinite(sol.w_model), np.abs(sol.w_model), -1.0)
    # by |w| to 8 digits, equal ones (the model coordinates of a point in two models) in row order, not in
    # the order their rounding happens to give
    with np.errstate(divide="ignore"):
        e = 10.0 ** np.floor(np.log10(np.where(aw > 0, aw, 1.0)))
    key = (-np.round(aw / e, 7) * e).ravel()
    if key.size > n:  # the n largest (and any equal to the n-th), then in order
        cand = np.flatnonzero(key <= np.partition(key, n - 1)[n - 1])
    else:
        cand = np.arange(key.size)
    flat = cand[np.argsort(key[cand], kind="stable")][:n]
    out = []
    for f in flat:
        o, a = divmod(int(f), 3)
        if aw[o, a] < 0:
            break
        out.append({"point": prob.ground_ids[prob.mg[o]], "model": prob.model_names[prob.mw[o]] if prob.model_names
                    else int(prob.mw[o]), "axis": "XYZ"[a], "v_m": float(sol.v_model[o, a]),
                    "r": float(sol.r_model[o, a]), "w": float(sol.w_model[o, a]), "mdb_m": float(sol.mdb_model[o, a])})
    return out


def _kind(k):
    from .window import WINDOW_NAMES

    return WINDOW_NAMES.get(k, f"{k}-photo")
