"""The reduced camera system of a bundle adjustment: Schur complement, sparse solve, selected inverse.

The unknowns are 6 per photo (X0, Y0, Z0, omega, phi, kappa) and 3 per ground point.
With the normal equations in blocks

    | U   W | | dc |   | g_c |
    | W^T V | | dp | = | g_p |

(U block diagonal 6x6 per photo, V block diagonal 3x3 per point, W one 6x3 block per
image observation) the points are eliminated: ``S = U - W V^-1 W^T`` (the reduced
camera system, one 6x6 block for every pair of photos that see a common point) is
solved, then ``dp = V^-1 (g_p - W^T dc)``. Nothing of the size of all unknowns is
ever dense: S is stored as its blocks, the photos reordered for a narrow band (``photo_order``:
reverse Cuthill-McKee, or Cuthill-McKee across a block from one of its sides, whichever is
narrower) and factorised as a band (LAPACK ``pbtrf``; a strip is banded) or, when the band
would be wide, by SuperLU with a minimum-degree ordering.

The covariance blocks needed for the statistics (``Q_cc`` on the pattern of S, from
which the point blocks and the per-observation blocks follow) are computed from the
factorisation, column block by column block, keeping only the blocks on the pattern.
"""
from __future__ import annotations

import dataclasses
import functools
import logging
from dataclasses import dataclass
from typing import Optional

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.linalg import lapack
from scipy.sparse.linalg import splu

from .batched import inverse_3x3_symmetric as _inverse_3x3

log = logging.getLogger(__name__)

CAM = 6  # unknowns per photo
PT = 3  # unknowns per point
BAND_STORAGE_FACTOR = 6.0  # use the band solver while its storage <= this x the nonzeros of S (+ a floor)
# the band's selected inverse works on dense blocks of at least BAND_INVERSE_MIN_BLOCK scalars, and of about
# BAND_INVERSE_BLOCK when the band is wider (several blocks below the diagonal); rounded up to whole photos.
# Measured (benchmarks/bench_photo_order.py cases, one thread): 64 / 32 is 4-20 % faster than 96 / 48 from
# kd 17 (strip of 1000) to kd 257 (20 x 50), a block of 258 (m = 1) 1.7x slower than 54 (m = 5)
BAND_INVERSE_MIN_BLOCK = 32
BAND_INVERSE_BLOCK = 64
PIVOT_RATIO = 1e-11  # a Cholesky pivot below this fraction of its diagonal: parameter not determined


_pbtrf = lapack.dpbtrf
_trtri = lapack.dtrtri
_pbtrs = lapack.dpbtrs
_I6, _I3 = np.arange(6), np.arange(3)
_A6, _B6 = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")  # row / column within a 6x6 block


class SingularSystem(Exception):
    """The reduced camera system is singular; ``parameters`` lists (photo index, element index)."""

    def __init__(self, message: str, parameters: list[tuple[int, int]]):
        self.parameters = parameters
        super().__init__(message)


SMALL_DENSE_OPERATOR = 4096  # summation operators with at most this many entries are dense matrices
RCM_MIN_PHOTOS = 32  # below this the photos keep their order (a band of at most 6 x 32 is cheap anyway)


def summation_operator(groups: np.ndarray, n_groups: int, order: Optional[np.ndarray] = None):
    """The (n_groups, n) 0/1 matrix that sums rows by group: dense when tiny, CSR otherwise (both support @).

    ``order``: the items sorted by group (stable), if already known.
    """
    groups = np.asarray(groups, dtype=np.intp)
    n = len(groups)
    if n_groups * n <= SMALL_DENSE_OPERATOR:
        out = np.zeros((n_groups, n))
        out[groups, np.arange(n)] = 1.0
        return out
    if order is None:
        order = np.argsort(groups, kind="stable")
    indptr = np.zeros(n_groups + 1, dtype=np.intp)
    np.cumsum(np.bincount(groups, minlength=n_groups), out=indptr[1:])
    return sp.csr_array((np.ones(n), order, indptr), shape=(n_groups, n))


# -- the elimination order of the photos ------------------------------------------------------
#
# The band's cost grows with the square of its width, so the photos are ordered to keep every pair
# of photos that share a point close together. Reverse Cuthill-McKee from one (pseudo-)peripheral
# photo numbers the photos by breadth-first levels; on a block that is about as wide as it is
# long in such steps (a 20 x 50 block: 20 strips, 25 steps of two photos along them) the levels
# from a corner are L-shaped and twice as wide as the block's short side. Started instead from
# the whole far level of that search (a short side of the block), the levels run straight across
# the block: the width of two columns of photos across the strips. Both orders are computed and the
# narrower band (then the smaller envelope) is kept; the order is the graph's, not the photo ids'.

def _distances(graph: sp.csr_matrix, sources: np.ndarray) -> np.ndarray:
    """Breadth-first steps from the nearest of ``sources`` to every photo (inf: not connected)."""
    return csgraph.dijkstra(graph, unweighted=True, indices=sources, min_only=True)


def _pseudo_peripheral(graph: sp.csr_matrix, start: int) -> tuple[int, np.ndarray]:
    """A photo at the end of a longest breadth-first search (George and Liu), with its distances."""
    degree = np.diff(graph.indptr)
    dist = _distances(graph, np.array([start]))
    while True:
        far = np.flatnonzero(dist == dist[np.isfinite(dist)].max())
        node = int(far[np.argmin(degree[far])])
        dist_node = _distances(graph, np.array([node]))
        if dist_node[np.isfinite(dist_node)].max() <= dist[np.isfinite(dist)].max():
            return start, dist
        start, dist = node, dist_node


def _cuthill_mckee(graph: sp.csr_matrix, first: np.ndarray) -> np.ndarray:
    """Cuthill-McKee numbering from the photos ``first`` (the first level, in their order): each next
    level is the unnumbered neighbours of the last, by their earliest-numbered neighbour, then degree.
    Only the photos connected to ``first`` are numbered."""
    degree = np.diff(graph.indptr)
    rank = np.full(graph.shape[0], -1)
    rank[first] = np.arange(len(first))
    levels, level, numbered = [first], first, len(first)
    while True:
        sub = graph[level]
        cols = sub.indices
        parent = np.repeat(rank[level], np.diff(sub.indptr))
        new = rank[cols] < 0
        cols, parent = cols[new], parent[new]
        if not len(cols):
            return np.concatenate(levels)
        cols = cols[np.lexsort((cols, degree[cols], parent))]
        _, at = np.unique(cols, return_index=True)
        level = cols[np.sort(at)]
        rank[level] = numbered + np.arange(len(level))
        numbered += len(level)
        levels.append(level)


def _side_order(graph: sp.csr_matrix) -> np.ndarray:
    """Reverse Cuthill-McKee of a connected graph from the far level of a search from a peripheral photo,
    that level itself numbered by Cuthill-McKee on its own graph (so it runs along the block's side)."""
    degree = np.diff(graph.indptr)
    _, dist = _pseudo_peripheral(graph, int(np.argmin(degree)))
    side = np.flatnonzero(dist == dist.max())
    dist = _distances(graph, side)  # and back: the far side of the far side
    side = np.flatnonzero(dist == dist.max())
    side_graph = graph[side][:, side]
    start, _ = _pseudo_peripheral(side_graph, int(np.argmin(np.diff(side_graph.indptr))))
    along = _cuthill_mckee(side_graph, np.array([start]))
    if len(along) < len(side):  # the side is not connected on its own: by degree
        along = np.argsort(np.diff(side_graph.indptr), kind="stable")
    return _cuthill_mckee(graph, side[along])[::-1]


def band_measures(graph: sp.csr_matrix, order: np.ndarray) -> tuple[int, int]:
    """(half-bandwidth, envelope) in photos of ``graph`` numbered by ``order`` (photo at each position)."""
    position = np.empty(len(order), dtype=np.intp)
    position[order] = np.arange(len(order))
    coo = graph.tocoo()
    hi, lo = np.maximum(position[coo.row], position[coo.col]), np.minimum(position[coo.row], position[coo.col])
    reach = np.zeros(len(order), dtype=np.intp)
    np.maximum.at(reach, hi, hi - lo)
    return int(reach.max(initial=0)), int(reach.sum())


def photo_order(n_cam: int, block_row: np.ndarray, block_col: np.ndarray) -> np.ndarray:
    """The elimination order of the photos (photo at each position) from the pattern of S: the narrower
    band of reverse Cuthill-McKee and of ``_side_order`` (each connected part of the graph in turn); reverse
    Cuthill-McKee alone when its band is already as narrow as half the largest number of neighbours."""
    graph = sp.csr_matrix((np.ones(len(block_row)), (block_row, block_col)), shape=(n_cam, n_cam))
    graph.setdiag(0)
    graph.eliminate_zeros()
    rcm = csgraph.reverse_cuthill_mckee(graph, symmetric_mode=True)
    rcm_measures = band_measures(graph, rcm)
    if rcm_measures[0] <= -(-np.diff(graph.indptr).max(initial=0) // 2):  # no band is narrower (a strip)
        return rcm
    n_parts, part = csgraph.connected_components(graph, directed=False)
    by_part = np.argsort(part, kind="stable")
    ends = np.cumsum(np.bincount(part, minlength=n_parts))
    side = np.concatenate([nodes[_side_order(graph[nodes][:, nodes])]
                           for nodes in np.split(by_part, ends[:-1])])
    candidates = {"reverse Cuthill-McKee": rcm, "from a side": side}
    measures = {"reverse Cuthill-McKee": rcm_measures, "from a side": band_measures(graph, side)}
    best = min(measures, key=measures.get)
    log.debug("photo order: %s", ", ".join(f"{name} band {m[0]} envelope {m[1]}" for name, m in measures.items()))
    return candidates[best]


@dataclass
class PairSums:
    """How the per-pair products of the Schur complement are summed into the S blocks, each unordered pair
    once: block (l, k) of S is block (k, l) transposed, so a pair of observations i < j of one point (on
    photos k, l) is multiplied once, summed into (k, l) and, transposed, into (l, k); an observation with
    itself into its photo's diagonal block (k, k). A third fewer products than all ordered pairs."""

    first: np.ndarray  # (n_u,) observation i of each pair i < j
    second: np.ndarray  # (n_u,) observation j
    into: object  # (nB, n_u) sums into block (k, l)
    into_transposed: object  # (nB, n_u) sums into block (l, k)
    diagonal: object  # (nB, n) each observation into its photo's diagonal block


@dataclass
class Structure:
    """Index arrays of one adjustment problem, computed once and reused every iteration.

    ``pair_first``/``pair_second``: every ordered pair of observations of the same point
    (including i with itself); ``pair_block``: the S block (photo k, photo l) of each pair.
    """

    n_cam: int
    n_pt: int
    cam: np.ndarray  # (n,) photo index of each observation
    pt: np.ndarray  # (n,) point index of each observation
    pair_first: np.ndarray
    pair_second: np.ndarray
    pair_block: np.ndarray
    block_row: np.ndarray  # (nB,) photo k of each S block
    block_col: np.ndarray  # (nB,) photo l
    diag_block: np.ndarray  # (n_cam,) index of block (k, k)
    sum_by_cam: object  # (n_cam, n) sums per photo (dense or CSR)
    sum_by_pt: object  # (n_pt, n) sums per point
    pair_sums: PairSums  # the pairs' products into the S blocks
    perm: np.ndarray  # (n_cam,) position of each photo in the elimination order
    scalar_perm: np.ndarray  # (6 n_cam,) position of each scalar unknown of S in the elimination order
    band: Optional[tuple[np.ndarray, np.ndarray, int]]  # (flat index into band storage, flat source index, kd)
    csc_order: Optional[tuple[np.ndarray, np.ndarray, np.ndarray]] = None  # for the SuperLU path
    _sum_pairs_by_first: object = None

    @property
    def sum_pairs_by_first(self):
        """(n, n_pairs) sums over the partners of each observation (built on first use: statistics only)."""
        if self._sum_pairs_by_first is None:
            self._sum_pairs_by_first = summation_operator(self.pair_first, len(self.cam))
        return self._sum_pairs_by_first


def build_structure(n_cam: int, n_pt: int, cam: np.ndarray, pt: np.ndarray) -> Structure:
    """Pairs, S pattern, summation operators and the fill-reducing order (all vectorised)."""
    cam = np.asarray(cam, dtype=np.intp)
    pt = np.asarray(pt, dtype=np.intp)
    order = np.argsort(pt, kind="stable")
    counts = np.bincount(pt, minlength=n_pt)
    starts = np.cumsum(counts) - counts
    rep = counts[pt[order]]
    first = np.repeat(order, rep)
    offs = np.arange(rep.sum()) - np.repeat(np.cumsum(rep) - rep, rep)
    second = order[np.repeat(starts[pt[order]], rep) + offs]
    keys = cam[first] * n_cam + cam[second]
    all_keys = np.concatenate([keys, np.arange(n_cam, dtype=np.intp) * (n_cam + 1)])
    uniq, inv = np.unique(all_keys, return_inverse=True)
    pair_block = inv[: len(keys)]
    block_row = uniq // n_cam
    block_col = uniq % n_cam
    diag_block = inv[len(keys):]
    nB = len(uniq)
    sum_by_cam = summation_operator(cam, n_cam)
    sum_by_pt = summation_operator(pt, n_pt, order)
    upper = first < second
    transposed = np.searchsorted(uniq, cam[second[upper]] * n_cam + cam[first[upper]])  # block (l, k)
    pair_sums = PairSums(first[upper], second[upper], summation_operator(pair_block[upper], nB),
                         summation_operator(transposed, nB), summation_operator(diag_block[cam], nB))

    # elimination order of the photos: the narrowest band found on the block graph (small problems keep theirs)
    perm = np.arange(n_cam)
    if n_cam >= RCM_MIN_PHOTOS:
        perm[photo_order(n_cam, block_row, block_col)] = np.arange(n_cam)
    scalar_perm = (perm[:, None] * CAM + np.arange(CAM)[None]).ravel()
    # band storage (lower): ab[i - j, j] = S[i, j] for i >= j, i, j scalar indices in the new order
    a, b = _A6, _B6
    gi = (perm[block_row] * CAM)[:, None, None] + a[None]
    gj = (perm[block_col] * CAM)[:, None, None] + b[None]
    lower = gi >= gj
    kd = int((gi - gj)[lower].max()) if lower.any() else 0
    N = n_cam * CAM
    band_size = (kd + 1) * N
    band = None
    if band_size <= BAND_STORAGE_FACTOR * nB * CAM * CAM + 200_000:
        src = np.flatnonzero(lower.ravel())
        dst = ((gi - gj).ravel()[src]) * N + gj.ravel()[src]
        band = (dst, src, kd)
    st = Structure(n_cam, n_pt, cam, pt, first, second, pair_block, block_row, block_col, diag_block,
                   sum_by_cam, sum_by_pt, pair_sums, perm, scalar_perm, band)
    if band is None:
        rows = (block_row * CAM)[:, None, None] + a[None]
        cols = (block_col * CAM)[:, None, None] + b[None]
        st.csc_order = (rows.ravel(), cols.ravel(), np.array([N, N]))
    log.debug("bundle structure: %d photos, %d points, %d obs, %d pairs, %d S blocks, %s", n_cam, n_pt, len(cam),
              len(first), nB, f"band kd={kd}" if band else "SuperLU")
    return st


class Factor:
    """A factorisation of S (in the structure's order) that solves and names undetermined parameters."""

    def __init__(self, st: Structure, blocks: np.ndarray):
        self.st = st
        N = st.n_cam * CAM
        self.N = N
        # scalar permutation: new scalar index of each old scalar index
        self.p = st.scalar_perm
        if st.band is not None:
            dst, src, kd = st.band
            ab = np.zeros((kd + 1) * N)
            ab[dst] = blocks.ravel()[src]
            ab = ab.reshape(kd + 1, N)
            diag = ab[0].copy()
            # LAPACK pbtrf directly (the scipy wrapper's checks cost more than the factorisation of a small S)
            cb, info = _pbtrf(ab, lower=1, overwrite_ab=1)
            if info > 0:  # the leading minor of order info is not positive definite: parameter info-1
                raise SingularSystem("the reduced camera system is singular", self._params_at([info - 1]))
            if info < 0 or not np.isfinite(cb[0]).all():
                raise SingularSystem("the reduced camera system is singular", [])
            self.cb = cb
            piv = cb[0] * cb[0]
            if (piv < PIVOT_RATIO * diag).any():
                bad = np.flatnonzero(piv < PIVOT_RATIO * np.maximum(diag, 1e-300))
                raise SingularSystem("the reduced camera system is (nearly) singular", self._params_at(bad))
            self.lu = None
        else:
            rows, cols, shape = st.csc_order
            A = sp.csc_matrix((blocks.ravel(), (rows, cols)), shape=tuple(shape))
            try:
                self.lu = splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                               options={"SymmetricMode": True})
            except RuntimeError as exc:
                raise SingularSystem(f"the reduced camera system is singular ({exc})", []) from None
            d = np.abs(self.lu.U.diagonal())
            dA = np.abs(A.diagonal())[self.lu.perm_c]
            bad = np.flatnonzero(d < PIVOT_RATIO * np.maximum(dA, 1e-300))
            if len(bad):
                inv_c = self.lu.perm_c[bad]
                raise SingularSystem("the reduced camera system is (nearly) singular",
                                     [(int(i) // CAM, int(i) % CAM) for i in inv_c])
            self.cb = None

    def _params_at(self, new_indices) -> list[tuple[int, int]]:
        inv = np.empty(self.N, dtype=np.intp)
        inv[self.p] = np.arange(self.N)
        return [(int(inv[i]) // CAM, int(inv[i]) % CAM) for i in new_indices]

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """S x = rhs for rhs (N,) or (N, m) in the original photo order."""
        if self.cb is not None:
            b = np.empty_like(rhs)
            b[self.p] = rhs
            x, info = _pbtrs(self.cb, b, lower=1)
            return x[self.p]
        return self.lu.solve(np.asarray(rhs, dtype=float))

    def inverse_blocks(self, chunk_columns: int = 1536) -> np.ndarray:
        """The 6x6 blocks of S^-1 on the pattern of S (nB, 6, 6).

        Band path: Takahashi's recurrence on the band Cholesky factor (the inverse
        within the band only, O(N kd^2)). SuperLU path: column-block solves, only
        ``chunk_columns`` columns of the inverse at a time. Nothing N x N is formed.
        """
        st = self.st
        if self.cb is not None:
            return self._band_inverse_blocks()
        nB = len(st.block_row)
        out = np.empty((nB, CAM, CAM))
        order = np.argsort(st.block_col, kind="stable")
        cams_per_chunk = max(1, chunk_columns // CAM)
        bc = st.block_col[order]
        for c0 in range(0, st.n_cam, cams_per_chunk):
            c1 = min(st.n_cam, c0 + cams_per_chunk)
            m = (c1 - c0) * CAM
            E = np.zeros((self.N, m))
            E[np.arange(c0 * CAM, c1 * CAM), np.arange(m)] = 1.0
            X = self.solve(E)  # columns c0*6 .. c1*6 of S^-1
            lo, hi = np.searchsorted(bc, [c0, c1])
            sel = order[lo:hi]
            r = st.block_row[sel][:, None, None] * CAM + np.arange(CAM)[None, :, None]
            c = (st.block_col[sel] - c0)[:, None, None] * CAM + np.arange(CAM)[None, None, :]
            out[sel] = X[r, c]
        return out


    def _band_inverse_blocks(self) -> np.ndarray:
        """Selected inverse Z = S^-1 within the band, by Takahashi's recurrence on dense blocks.

        The band factor L (half-bandwidth kd) is partitioned into blocks of b scalars (a multiple of
        the 6 unknowns of a photo), m = ceil(kd / b) of them below each diagonal block. From
        Z L = L^-T, for J = last .. 0, with Y_e = L_{J+e,J} L_JJ^-1:
            Z_{J+d,J} = -sum_{e=1..m} Z_{J+d,J+e} Y_e      (d = 1..m; one product with the known m x m blocks)
            Z_JJ      = L_JJ^-T L_JJ^-1 - sum_e Z_{J+e,J}^T Y_e
        -- the exact inverse on the band of blocks, which holds the band and so every block of S.
        About 2 N kd^2 (1 + 1/m) flops in BLAS-3 products, N / b Python steps, nothing N x N.
        """
        st = self.st
        N = self.N
        cb = self.cb
        kd = cb.shape[0] - 1
        m = max(1, -(-kd // BAND_INVERSE_BLOCK))
        b = min(N, max(-(-kd // m), BAND_INVERSE_MIN_BLOCK))
        b = -(-b // CAM) * CAM  # every photo's 6 x 6 block inside one block of the recurrence
        m = max(1, -(-kd // b))
        nblk = -(-N // b)  # the last block padded with the identity beyond N (decoupled, its own inverse)
        Zb = np.zeros((nblk + m, m + 1, b, b))  # Zb[J, d] = Z_{J+d, J}; zero blocks past the end
        ZZ = np.empty((m * b, m * b))
        col = np.zeros(((m + 1) * b, b))  # block column J of L: rows J*b .. J*b + (m+1)*b
        # L[J*b + c + d, J*b + c] = cb[d, J*b + c] lies at col[c + d, c], i.e. at d*b + c*(b+1) of col's
        # buffer: a strided view of col receives a slice of the band in one copy
        diagonals = np.lib.stride_tricks.as_strided(col, shape=(kd + 1, b), strides=(b * 8, (b + 1) * 8),
                                                    writeable=True)
        for J in range(nblk - 1, -1, -1):
            j0 = J * b
            width = min(b, N - j0)
            col[:] = 0.0
            diagonals[:, :width] = cb[:, j0:j0 + width]
            if j0 + (m + 1) * b > N:  # the last blocks: no rows beyond N, the identity on the padding
                col[N - j0:] = 0.0
                col[range(width, b), range(width, b)] = 1.0
            Linv = _trtri(col[:b], lower=1)[0]  # L_JJ^-1 (lower)
            Zjj = Linv.T @ Linv
            mm = min(m, nblk - 1 - J)  # blocks below J inside the matrix
            if mm:
                Y = col[b:(mm + 1) * b] @ Linv  # Y_e stacked, (mm b, b)
                # ZZ = Z[J+1 .. J+mm, J+1 .. J+mm] from the stored lower blocks (d >= e: Zb[J+e, d-e])
                for e in range(mm):
                    for d in range(e, mm):
                        blk = Zb[J + 1 + e, d - e]
                        ZZ[d * b:(d + 1) * b, e * b:(e + 1) * b] = blk
                        if d != e:
                            ZZ[e * b:(e + 1) * b, d * b:(d + 1) * b] = blk.T
                Zcol = -(ZZ[:mm * b, :mm * b] @ Y)  # Z_{J+d, J}, d = 1..mm, stacked
                Zjj -= Zcol.T @ Y
                Zb[J, 1:mm + 1] = Zcol.reshape(mm, b, b)
            Zb[J, 0] = 0.5 * (Zjj + Zjj.T)
        # the 6 x 6 block of photos (i, j) in the new order: Z_{max, min} from the stored lower blocks,
        # transposed where i < j (the diagonal blocks Zb[J, 0] are stored whole and symmetric)
        pi, pj = st.perm[st.block_row], st.perm[st.block_col]
        hi, lo = np.maximum(pi, pj), np.minimum(pi, pj)
        per = b // CAM  # photos per block
        Z6 = Zb.reshape(nblk + m, m + 1, per, CAM, per, CAM)
        out = Z6[lo // per, hi // per - lo // per, hi % per, :, lo % per, :]  # (nB, 6, 6)
        upper = pi < pj
        out[upper] = out[upper].transpose(0, 2, 1)
        return out


@dataclass
class NormalBlocks:
    """The normal equations in blocks at one linearisation point (before the solve)."""

    U: np.ndarray  # (n_cam, 6, 6)
    V: np.ndarray  # (n_pt, 3, 3)
    W: np.ndarray  # (n, 6, 3)
    g_c: np.ndarray  # (n_cam, 6)
    g_p: np.ndarray  # (n_pt, 3)


def normal_blocks(st: Structure, A_c: np.ndarray, A_p: np.ndarray, weight: np.ndarray, v: np.ndarray,
                  point_weight: np.ndarray, point_v: np.ndarray, cam_weight: np.ndarray,
                  cam_v: np.ndarray) -> NormalBlocks:
    """Blocks of A^T P A and A^T P v for image observations plus diagonal-weighted direct observations.

    ``A_c (n,2,6)``, ``A_p (n,2,3)``: partials of the photo coordinates; ``weight (n,2)``;
    ``v (n,2)`` observed minus computed. ``point_weight/point_v (n_pt,3)``: control
    pseudo-observations of the coordinates; ``cam_weight/cam_v (n_cam,6)``: prior EO.
    """
    return normal_equations(st, np.concatenate([A_c, A_p], axis=2), np.sqrt(weight), v, point_weight, point_v,
                            cam_weight, cam_v)


def normal_equations(st: Structure, J: np.ndarray, sqrt_weight: np.ndarray, v: np.ndarray,
                     point_weight: Optional[np.ndarray] = None, point_v: Optional[np.ndarray] = None,
                     cam_weight: Optional[np.ndarray] = None, cam_v: Optional[np.ndarray] = None) -> NormalBlocks:
    """``normal_blocks`` from the full rows ``J (n,2,9)`` (photo 6 | point 3) and ``sqrt_weight (n,2)``.

    One batched product of the weighted rows with the residual appended as a tenth column,
    [J v]^T P [J v], gives every observation's U, W, V, g_c and g_p blocks at once; None for
    the direct observations means there are none.
    """
    n = len(J)
    Jv = np.empty((n, 2, 10))
    np.multiply(J, sqrt_weight[:, :, None], out=Jv[:, :, :9])
    np.multiply(v, sqrt_weight, out=Jv[:, :, 9])
    Jvt = Jv.transpose(0, 2, 1)
    rows_c = Jvt[:, :6] @ Jv  # (n, 6, 10): the rows of the photo unknowns
    rows_p = Jvt[:, 6:9] @ Jv  # (n, 3, 10): the rows of the point unknowns
    by_cam = (st.sum_by_cam @ rows_c.reshape(n, 60)).reshape(-1, CAM, 10)
    by_pt = (st.sum_by_pt @ rows_p.reshape(n, 30)).reshape(-1, PT, 10)
    U = by_cam[:, :, :6]  # views into the fresh sums
    g_c = by_cam[:, :, 9]
    V = by_pt[:, :, 6:9]
    g_p = by_pt[:, :, 9]
    W = np.ascontiguousarray(rows_c[:, :, 6:9])
    if cam_weight is not None:
        g_c += cam_weight * cam_v
        U[:, _I6, _I6] += cam_weight
    if point_weight is not None:
        g_p += point_weight * point_v
        V[:, _I3, _I3] += point_weight
    return NormalBlocks(U, V, W, g_c, g_p)


def reduced_system(st: Structure, nb: NormalBlocks, damping: float = 0.0):
    """S blocks (nB,6,6), its right-hand side (n_cam*6,), V^-1 (n_pt,3,3) and Y = W V^-1 (n,6,3).

    ``damping`` (Levenberg-Marquardt) scales the diagonals of U and V by (1 + damping).
    """
    U, V = nb.U, nb.V
    if damping:
        U = U.copy()
        V = V.copy()
        ic, ip = np.arange(CAM), np.arange(PT)
        U[:, ic, ic] *= 1.0 + damping
        V[:, ip, ip] *= 1.0 + damping
    Vinv = inverse_3x3_symmetric(V)
    Y = nb.W @ Vinv[st.pt]
    Wt = np.ascontiguousarray(nb.W.transpose(0, 2, 1))  # contiguous: the gathers and products are 4x faster
    ps = st.pair_sums
    contrib = Y[ps.first] @ Wt[ps.second]  # Y_i W_j^T of the pairs i < j; Y_j W_i^T is its transpose
    sums = ps.into @ contrib.reshape(-1, 36)
    sums += ps.into_transposed @ contrib.transpose(0, 2, 1).reshape(-1, 36)
    sums += ps.diagonal @ (Y @ Wt).reshape(-1, 36)
    blocks = -sums.reshape(-1, CAM, CAM)
    blocks[st.diag_block] += U
    rhs = nb.g_c - st.sum_by_cam @ (Y @ nb.g_p[st.pt][:, :, None])[:, :, 0]
    return blocks, rhs.ravel(), Vinv, Y


def inverse_3x3_symmetric(V: np.ndarray) -> np.ndarray:
    """Inverses of the symmetric 3x3 point blocks (m, 3, 3) by cofactors (``core.batched``).

    Raises SingularSystem if a matrix is singular or not positive (a point not determined).
    """
    out, det = _inverse_3x3(V)
    if not (det > 0).all():
        bad = np.flatnonzero(~(det > 0))
        raise SingularSystem(f"{len(bad)} point(s) not determined (first index {bad[0]})", [])
    return out


def back_substitute(st: Structure, nb: NormalBlocks, Vinv: np.ndarray, dc: np.ndarray) -> np.ndarray:
    """dp = V^-1 (g_p - W^T dc) per point, (n_pt, 3)."""
    wt_dc = (dc.reshape(-1, CAM)[st.cam][:, None, :] @ nb.W)[:, 0, :]
    return (Vinv @ (nb.g_p - st.sum_by_pt @ wt_dc)[:, :, None])[:, :, 0]


@dataclass
class Covariance:
    """Cofactor blocks at the solution (multiply by sigma0^2 for covariances)."""

    cam: np.ndarray  # (n_cam, 6, 6) Q_cc diagonal blocks
    point: np.ndarray  # (n_pt, 3, 3) Q_pp diagonal blocks
    cam_point: np.ndarray  # (n, 6, 3) Q_cp block (photo k, point j) of each observation
    border: Optional[np.ndarray] = None  # (P, P) Q_tt of the border unknowns (camera, GNSS strip parameters)
    cam_border: Optional[np.ndarray] = None  # (n_cam, 6, P) Q_ct
    border_point: Optional[np.ndarray] = None  # (n_pt, P, 3) Q_tp
    cam_pairs: Optional[np.ndarray] = None  # (nB, 6, 6) Q_cc on the pattern of S (photos sharing a point)


def covariance_blocks(st: Structure, factor: Factor, nb: NormalBlocks, Vinv: np.ndarray,
                      border: Optional["BorderSolution"] = None) -> Covariance:
    """Diagonal and per-observation blocks of the inverse of the full normal matrix, from the Schur form.

    With Q_cc = S^-1:  Q_cp = -Q_cc W V^-1  and  Q_pp = V^-1 + V^-1 W^T Q_cc W V^-1.
    For observation i = (k, j): Z_i = sum over the observations i' of point j of
    Q_cc[k, k(i')] W_i' (only blocks on the pattern of S are needed), Q_cp(k, j) = -Z_i V_j^-1,
    Q_pp(j) = V_j^-1 + V_j^-1 (sum_{i in j} W_i^T Z_i) V_j^-1.

    With a ``border`` (the bordered reduced system [[S, B], [B^T, C]], ``Z = S^-1 B``, ``D = C - B^T Z``):
    Q_tt = D^-1, Q_ct = -Z D^-1, Q_cc = S^-1 + Z D^-1 Z^T (on the pattern of S), and the border's
    rows join the point blocks: Z_i += Q_ct[k] Wt_j, Zt_j = sum_i Q_ct[k_i]^T W_i + Q_tt Wt_j,
    Q_tp(j) = -Zt_j V_j^-1, Q_pp(j) += V_j^-1 Wt_j^T Zt_j V_j^-1.
    """
    Qb = factor.inverse_blocks()
    Qct = Qtt = Qtp = None
    if border is not None:
        P = border.D.shape[0]
        Zc = border.Z.reshape(st.n_cam, CAM, P)
        Qtt = border.Dinv
        ZD = Zc @ Qtt
        Qb = Qb + ZD[st.block_row] @ Zc[st.block_col].transpose(0, 2, 1)
        Qct = -ZD
    Qcc = Qb[st.diag_block]
    T = Qb[st.pair_block] @ nb.W[st.pair_second]  # batched products: matmul, 5-8x faster than einsum here
    Z = (st.sum_pairs_by_first @ T.reshape(-1, 18)).reshape(-1, CAM, PT)
    if border is not None:
        Wt = border.Wt
        Z = Z + Qct[st.cam] @ Wt[st.pt]
        Zt = (st.sum_by_pt @ (Qct[st.cam].transpose(0, 2, 1) @ nb.W).reshape(len(st.cam), P * PT)
              ).reshape(st.n_pt, P, PT)
        Zt = Zt + Qtt[None] @ Wt
    Vi = Vinv[st.pt]
    Qcp = -(Z @ Vi)
    WZ = (st.sum_by_pt @ (nb.W.transpose(0, 2, 1) @ Z).reshape(-1, 9)).reshape(-1, PT, PT)
    if border is not None:
        WZ = WZ + Wt.transpose(0, 2, 1) @ Zt
        Qtp = -(Zt @ Vinv)
    Qpp = Vinv + Vinv @ WZ @ Vinv
    return Covariance(Qcc, Qpp, Qcp, Qtt, Qct, Qtp, Qb)


def observation_cofactor(st: Structure, A_c: np.ndarray, A_p: np.ndarray, cov: Covariance,
                         A_t: Optional[np.ndarray] = None) -> np.ndarray:
    """diag(A Q_xx A^T) per image coordinate (n, 2): the cofactor of the adjusted observations.

    ``A_t (n, 2, P)``: the partials with respect to the border unknowns (self-calibration), if any.
    """
    Qcc = cov.cam[st.cam]
    Qpp = cov.point[st.pt]
    t_cc = ((A_c @ Qcc) * A_c).sum(axis=2)  # a_i^T Q a_i per row, by matmul (einsum is 3x slower here)
    t_pp = ((A_p @ Qpp) * A_p).sum(axis=2)
    t_cp = ((A_c @ cov.cam_point) * A_p).sum(axis=2)
    q = t_cc + t_pp + 2.0 * t_cp
    if A_t is not None and cov.border is not None:
        q += np.einsum("nai,ij,naj->na", A_t, cov.border, A_t)
        q += 2.0 * np.einsum("nai,nij,naj->na", A_c, cov.cam_border[st.cam], A_t)
        q += 2.0 * np.einsum("nai,nij,naj->na", A_t, cov.border_point[st.pt], A_p)
    return q


def observation_cross_cofactors(st: Structure, A_c: np.ndarray, A_p: np.ndarray, cov: Covariance, i: int,
                                A_t: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """The cofactors (A Q_xx A^T) between the two coordinates of observation ``i`` and those of every
    observation of its point (itself included): (partners (m,), q (m, 2, 2), q[:, a, b] between coordinate
    a of ``i`` and b of the partner). From the blocks the statistics have: Q_cc on the pattern of S
    (``cov.cam_pairs``), Q_cp of each observation, Q_pp, and the border's blocks when there is one."""
    sel = np.flatnonzero(st.pair_first == i)
    partners = st.pair_second[sel]
    k, j = st.cam[i], st.pt[i]
    Ac_i, Ap_i = A_c[i], A_p[i]  # (2, 6), (2, 3)
    Ac_o, Ap_o = A_c[partners], A_p[partners]
    T = lambda a: np.swapaxes(a, -1, -2)  # noqa: E731
    q = (Ac_i @ cov.cam_pairs[st.pair_block[sel]] @ T(Ac_o)  # camera k with camera k' of the partner
         + (Ac_i @ cov.cam_point[i]) @ T(Ap_o)  # Q_{k j}: observation i's own block
         + Ap_i @ T(cov.cam_point[partners]) @ T(Ac_o)  # Q_{j k'} = Q_{k' j}^T
         + (Ap_i @ cov.point[j]) @ T(Ap_o))
    if A_t is not None and cov.border is not None:
        At_i, At_o = A_t[i], A_t[partners]
        q = q + (At_i @ cov.border) @ T(At_o)
        q = q + (Ac_i @ cov.cam_border[k]) @ T(At_o) + At_i @ T(cov.cam_border[st.cam[partners]]) @ T(Ac_o)
        q = q + (At_i @ cov.border_point[j]) @ T(Ap_o) + (Ap_i @ T(cov.border_point[j])) @ T(At_o)
    return partners, q


def direct_cofactor(cov: Covariance, rows: "DirectRows") -> np.ndarray:
    """diag(a Q a^T) (R,) of direct observations of the photos (GNSS/INS) with border partials."""
    Qk = cov.cam[rows.photo]
    q = np.einsum("ri,rij,rj->r", rows.a, Qk, rows.a)
    if cov.border is not None and rows.at.shape[1]:
        q += np.einsum("ri,ij,rj->r", rows.at, cov.border, rows.at)
        q += 2.0 * np.einsum("ri,rij,rj->r", rows.a, cov.cam_border[rows.photo], rows.at)
    return q


# -- the bordered reduced system: global unknowns beside the photo blocks ---------------------
#
# Self-calibration adds a few unknowns shared by many photos (each camera's constant, principal
# point, distortion) and GNSS adds per-strip shifts and drifts: P "border" unknowns t. After the
# points are eliminated the reduced system is [[S, B], [B^T, C]] (dc, dt): S keeps its block/band
# structure, B is a dense (6 n_cam, P) border, C is (P, P). The border is eliminated in turn with
# P solves of the factorised S (Z = S^-1 B, D = C - B^T Z), so the photo system is factorised once
# and the fixed case (P = 0) never comes here.

@dataclass
class DirectRows:
    """Direct observations of the photos' orientation (GNSS positions, INS attitudes): one row each.

    Observation equation ``v = a . d(eo of photo) + at . dt`` with ``v`` observed minus computed.
    """

    photo: np.ndarray  # (R,) photo index
    a: np.ndarray  # (R, 6) partials with respect to the photo's X0, Y0, Z0, omega, phi, kappa
    at: np.ndarray  # (R, P) partials with respect to the border unknowns
    v: np.ndarray  # (R,) observed minus computed
    weight: np.ndarray  # (R,) 1 / sigma^2 (0: not used)


@dataclass
class BorderBlocks:
    """The border's normal-equation blocks before the points are eliminated."""

    B: np.ndarray  # (n_cam, 6, P) photo x border
    C: np.ndarray  # (P, P)
    g: np.ndarray  # (P,) A_t^T P v
    Wt: np.ndarray  # (n_pt, P, 3) border x point


@dataclass
class BorderSolution:
    """The border after the photos are eliminated: ``Z = S^-1 B``, ``D = C - B^T Z`` (the border's reduced
    normal matrix, e.g. the camera parameters' information after the orientations and points) and its inverse."""

    Z: np.ndarray  # (6 n_cam, P)
    D: np.ndarray  # (P, P)
    Dinv: np.ndarray  # (P, P)
    Wt: np.ndarray  # (n_pt, P, 3)
    C_diagonal: np.ndarray  # (P,) the diagonal of the border's own normal matrix (before any elimination)


class SingularBorder(SingularSystem):
    """The border unknowns are not determined (after the photos and points): ``border`` lists their indices."""

    def __init__(self, message: str, border: list[int]):
        self.border = border
        super().__init__(message, [])


def border_blocks(st: Structure, Jw: np.ndarray, Atw: np.ndarray, vw: np.ndarray) -> BorderBlocks:
    """Border blocks from the weighted rows ``Jw (n,2,9)``, border partials ``Atw (n,2,P)`` and ``vw (n,2)``."""
    n, _, P = Atw.shape
    B = (st.sum_by_cam @ (Jw[:, :, :CAM].transpose(0, 2, 1) @ Atw).reshape(n, CAM * P)).reshape(st.n_cam, CAM, P)
    Wt = (st.sum_by_pt @ (Atw.transpose(0, 2, 1) @ Jw[:, :, CAM:]).reshape(n, P * PT)).reshape(st.n_pt, P, PT)
    C = np.einsum("nap,naq->pq", Atw, Atw)
    g = np.einsum("nap,na->p", Atw, vw)
    return BorderBlocks(np.ascontiguousarray(B), C, g, np.ascontiguousarray(Wt))


def add_direct_rows(nb: NormalBlocks, bb: BorderBlocks, rows: DirectRows) -> None:
    """Add the normal-equation terms of direct observations of the photos (in place)."""
    wa = rows.a * rows.weight[:, None]
    np.add.at(nb.U, rows.photo, wa[:, :, None] * rows.a[:, None, :])
    np.add.at(nb.g_c, rows.photo, wa * rows.v[:, None])
    if rows.at.shape[1]:
        np.add.at(bb.B, rows.photo, wa[:, :, None] * rows.at[:, None, :])
        wt = rows.at * rows.weight[:, None]
        bb.C += wt.T @ rows.at
        bb.g += wt.T @ rows.v


def reduce_border(st: Structure, nb: NormalBlocks, bb: BorderBlocks, Vinv: np.ndarray, Y: np.ndarray,
                  damping: float = 0.0):
    """The border after the points are eliminated: B (6 n_cam, P), C (P, P), its right-hand side (P,)."""
    P = bb.C.shape[0]
    Bred = bb.B - (st.sum_by_cam @ (Y @ bb.Wt[st.pt].transpose(0, 2, 1)).reshape(len(st.cam), CAM * P)
                   ).reshape(st.n_cam, CAM, P)
    Yt = bb.Wt @ Vinv  # (n_pt, P, 3)
    C = bb.C * (1.0 + damping * np.eye(P)) if damping else bb.C
    Cred = C - np.einsum("pai,pbi->ab", Yt, bb.Wt)
    gred = bb.g - np.einsum("pai,pi->a", Yt, nb.g_p)
    return Bred.reshape(st.n_cam * CAM, P), 0.5 * (Cred + Cred.T), gred


def solve_border(factor: Factor, Bred: np.ndarray, Cred: np.ndarray, rhs_c: np.ndarray, rhs_t: np.ndarray):
    """(dc, dt, Z, D) of the bordered system [[S, B], [B^T, C]] [dc, dt] = [rhs_c, rhs_t] with S factorised."""
    P = Bred.shape[1]
    X = factor.solve(np.column_stack([Bred, rhs_c]))  # one solve for the border's columns and the right-hand side
    Z, x_c = X[:, :P], X[:, P]
    D = Cred - Bred.T @ Z
    D = 0.5 * (D + D.T)
    diag = np.diag(D).copy()
    try:
        L = np.linalg.cholesky(D)
    except np.linalg.LinAlgError:
        bad = [int(i) for i in np.flatnonzero(~(diag > PIVOT_RATIO * np.abs(np.diag(Cred))))] or list(range(len(D)))
        raise SingularBorder("the border (camera / GNSS parameters) is singular", bad) from None
    piv = np.diag(L) ** 2
    bad = np.flatnonzero(piv < PIVOT_RATIO * np.maximum(np.abs(np.diag(Cred)), 1e-300))
    if len(bad):
        raise SingularBorder("the border (camera / GNSS parameters) is (nearly) singular", [int(i) for i in bad])
    dt = np.linalg.solve(D, rhs_t - Z.T @ rhs_c)
    dc = x_c - Z @ dt
    return dc, dt, Z, D


# -- the linear systems behind the Gauss-Newton loop -----------------------------------------
#
# Both are given the weights of one adjustment (``prepare``), then the rows of each linearisation
# (``linearise``), and solve the normal equations with a Levenberg-Marquardt damping (``solve``) as
# many times as the step control needs.

class SparseSystem:
    """The sparse path: normal blocks, the Schur complement on the pattern of S, band or SuperLU solve."""

    def __init__(self, st: Structure):
        self.st = st
        self.nb: Optional[NormalBlocks] = None

    def prepare(self, sqrt_weight: np.ndarray, keep: Optional[np.ndarray], point_weight: np.ndarray,
                cam_weight: np.ndarray) -> None:
        """``sqrt_weight (n,2)`` of the image coordinates, ``keep (n,1,9)`` 0/1 mask of the adjusted columns
        (None: all), diagonal weights of the direct observations of points (n_pt,3) and photos (n_cam,6)."""
        self.sqrt_weight, self.keep, self.point_weight, self.cam_weight = sqrt_weight, keep, point_weight, cam_weight

    def linearise(self, J: np.ndarray, v: np.ndarray, point_v: Optional[np.ndarray],
                  cam_v: Optional[np.ndarray]) -> None:
        """Normal blocks of the rows ``J (n,2,9)`` and residuals ``v (n,2)``; direct residuals (None: zero)."""
        pv = np.zeros_like(self.point_weight) if point_v is None else point_v
        cv = np.zeros_like(self.cam_weight) if cam_v is None else cam_v
        self.nb = normal_equations(self.st, J if self.keep is None else J * self.keep, self.sqrt_weight, v,
                                   self.point_weight, pv, self.cam_weight, cv)

    def solve(self, damping: float) -> tuple[np.ndarray, np.ndarray]:
        """Corrections (dc (6 n_cam,), dp (n_pt, 3)); raises SingularSystem."""
        blocks, rhs, Vinv, _ = reduced_system(self.st, self.nb, damping)
        dc = Factor(self.st, blocks).solve(rhs)
        return dc, back_substitute(self.st, self.nb, Vinv, dc)


class BorderedSystem(SparseSystem):
    """The sparse path with P border unknowns (self-calibration, GNSS strip parameters) beside the photos."""

    def __init__(self, st: Structure, n_border: int):
        super().__init__(st)
        self.n_border = n_border
        self.bb: Optional[BorderBlocks] = None
        self._reduced_cache = None  # (damping, factor of S, rhs, V^-1, Y) of the current linearisation

    def prepare(self, sqrt_weight, keep, point_weight, cam_weight, border_keep: Optional[np.ndarray] = None) -> None:
        """As ``SparseSystem.prepare``; ``border_keep (P,)`` false for border unknowns held at their values."""
        super().prepare(sqrt_weight, keep, point_weight, cam_weight)
        self.border_keep = np.ones(self.n_border, bool) if border_keep is None else np.asarray(border_keep, bool)

    def linearise(self, J, v, point_v, cam_v, A_t: Optional[np.ndarray] = None,
                  direct: Optional[DirectRows] = None) -> None:
        """As ``SparseSystem.linearise``, with the border partials ``A_t (n,2,P)`` of the image coordinates and
        the direct observations of the photos (their border partials included)."""
        super().linearise(J, v, point_v, cam_v)
        Jk = J if self.keep is None else J * self.keep
        sw = self.sqrt_weight
        P = self.n_border
        At = np.zeros((len(J), 2, P)) if A_t is None else A_t * self.border_keep
        self.bb = border_blocks(self.st, Jk * sw[:, :, None], At * sw[:, :, None], v * sw)
        if direct is not None and len(direct.photo):  # held photos: the caller zeroes their partials
            add_direct_rows(self.nb, self.bb, dataclasses.replace(direct, at=direct.at * self.border_keep))
        self._reduced_cache = None
        self._hold_blocks(~self.border_keep)

    def _hold_blocks(self, held: np.ndarray) -> None:
        """Border unknowns ``held`` out of the border blocks: their rows and columns zero, their diagonal 1."""
        if held.any():
            bb = self.bb
            bb.B[:, :, held] = 0.0
            bb.Wt[:, held, :] = 0.0
            bb.C[held, :] = 0.0
            bb.C[:, held] = 0.0
            bb.C[held, held] = 1.0
            bb.g[held] = 0.0

    def hold(self, held: np.ndarray) -> None:
        """Hold the border unknowns ``held`` (P,) from now on, in the current linearisation too (the photo
        system S does not depend on the border: its factorisation is kept)."""
        held = np.asarray(held, bool)
        self.border_keep = self.border_keep & ~held
        self._hold_blocks(held)

    def _reduced(self, damping: float):
        """(factor of S, its right-hand side, V^-1, Y) at ``damping``, factorised once per linearisation."""
        c = self._reduced_cache
        if c is None or c[0] != damping:
            blocks, rhs, Vinv, Y = reduced_system(self.st, self.nb, damping)
            c = self._reduced_cache = (damping, Factor(self.st, blocks), rhs, Vinv, Y)
        return c[1:]

    def border_information(self) -> tuple[np.ndarray, np.ndarray]:
        """(D, diag C): the border's normal matrix with the photos and points eliminated, and the diagonal of
        its own normal matrix (``core.calibration_tests.determinability_reduced``); no check of D."""
        factor, _, Vinv, Y = self._reduced(0.0)
        Bred, Cred, _ = reduce_border(self.st, self.nb, self.bb, Vinv, Y, 0.0)
        return Cred - Bred.T @ factor.solve(Bred), np.diag(self.bb.C).copy()

    def solve(self, damping: float):
        """Corrections (dc (6 n_cam,), dp (n_pt, 3), dt (P,)); raises SingularSystem / SingularBorder."""
        dc, dp, dt, _ = self.solve_full(damping)
        return dc, dp, dt

    def solve_full(self, damping: float):
        """``solve`` and the ``BorderSolution`` (for the covariance at the solution)."""
        st, nb, bb = self.st, self.nb, self.bb
        factor, rhs, Vinv, Y = self._reduced(damping)
        Bred, Cred, gred = reduce_border(st, nb, bb, Vinv, Y, damping)
        dc, dt, Z, D = solve_border(factor, Bred, Cred, rhs, gred)
        dp = back_substitute(st, nb, Vinv, dc) - np.einsum("pij,pkj,k->pi", Vinv, bb.Wt, dt)
        sol = BorderSolution(Z, D, np.linalg.inv(D), bb.Wt, np.diag(bb.C).copy())
        return dc, dp, dt, (factor, Vinv, sol)


# Small problems: the per-observation products [J v]^T P [J v] without the residual's row are
# (n, 9, 10), flattened to 90 columns (row r, column c at 10 r + c; photo unknowns 0-5, point
# unknowns 6-8, the residual 9): the photo rows are columns 0-59, the point rows 60-89.
def _flat(r, c):
    return 10 * np.asarray(r) + np.asarray(c)


_U_COLS = _flat(_A6, _B6).ravel()  # the 6x6 photo block, within the photo rows
_U_DIAG = _flat(_I6, _I6)
_GC_COLS = _flat(_I6, 9)  # A^T P v, photo rows
_V_DIAG = _flat(_I3, 6 + _I3)  # within the point rows (columns 60-89)
_GP_COLS = _flat(_I3, 9)  # A^T P v, point rows


def _cofactor_columns() -> np.ndarray:
    """Columns (within the point rows) of V's entries for its cofactors C_ij = V[i+1,j+1] V[i+2,j+2] -
    V[i+1,j+2] V[i+2,j+1] (indices cyclic), as 4 groups of 9, then V's first row (det V = V[0] . C[0])."""
    i, j = np.meshgrid(_I3, _I3, indexing="ij")
    i1, i2, j1, j2 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
    groups = [_flat(i1, 6 + j1), _flat(i2, 6 + j2), _flat(i1, 6 + j2), _flat(i2, 6 + j1)]
    return np.concatenate([g.ravel() for g in groups] + [_flat(0, 6 + _I3)])


_COF_COLS = _cofactor_columns()
_posv = lapack.dposv
SMALL_PROBLEM_PHOTOS = 16  # up to this many photos the reduced camera system is one dense 6N x 6N matrix


@functools.lru_cache(maxsize=64)
def _w_offsets(N: int) -> np.ndarray:
    """(3, 6) offsets of W^T's entries (b, a) in a point's (3, N + 1) row block, flattened."""
    out = np.arange(PT)[:, None] * (N + 1) + np.arange(CAM)[None, :]
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=64)
def _u_index(n_cam: int) -> np.ndarray:
    """(n_cam, 36) flat positions of the photos' 6x6 diagonal blocks in the dense 6N x 6N S."""
    k = np.arange(n_cam)[:, None]
    out = (k * CAM + _A6.ravel()[None]) * (n_cam * CAM) + k * CAM + _B6.ravel()[None]
    out.flags.writeable = False
    return out


class SmallSystem:
    """The reduced camera system of a small problem as one dense 6N x 6N matrix (N photos), from block arrays.

    The same equations as ``SparseSystem`` (points eliminated by the Schur complement; no matrix of
    all unknowns): the per-photo and per-point sums are products with dense 0/1 summation matrices,
    each point's W^T is a (3, 6N) row block with the point's A^T P v appended as a last column, so
    ``S = U - sum_p W_p V_p^-1 W_p^T`` and its right-hand side are one matrix product; V^-1 by
    cofactors, S by one LAPACK Cholesky (``potrf``), the points back-substituted from the same
    products. Built once per problem; a few dozen numpy calls per solve, whatever the size --
    but the products grow as N^2 x points, so it is for small problems only.
    """

    def __init__(self, n_cam: int, n_pt: int, cam: np.ndarray, pt: np.ndarray):
        cam = np.asarray(cam, dtype=np.intp)
        pt = np.asarray(pt, dtype=np.intp)
        n = len(cam)
        self.n_cam, self.n_pt, self.N = n_cam, n_pt, n_cam * CAM
        cols = np.arange(n)
        self.sum_by_cam = np.zeros((n_cam, n))
        self.sum_by_cam[cam, cols] = 1.0
        self.sum_by_pt = np.zeros((n_pt, n))
        self.sum_by_pt[pt, cols] = 1.0
        # W^T (3 x 6) of observation i -> Wp[pt_i, b, 6 cam_i + a], Wp (n_pt, 3, 6N + 1) flattened
        self._w_index = (pt * (PT * (self.N + 1)) + cam * CAM)[:, None, None] + _w_offsets(self.N)
        self._u_index = _u_index(n_cam)
        self._cam_pt = cam * n_pt + pt
        self._bc = self._bp = self._Wp = None

    def prepare(self, sqrt_weight: np.ndarray, keep: Optional[np.ndarray], point_weight: Optional[np.ndarray],
                cam_weight: Optional[np.ndarray]) -> None:
        """As ``SparseSystem.prepare``; None for a direct weight: none."""
        self.sqrt_weight = sqrt_weight
        self.col_weight = sqrt_weight[:, :, None] if keep is None else sqrt_weight[:, :, None] * keep
        self.point_weight, self.cam_weight = point_weight, cam_weight
        # the direct weights' diagonals, added to every linearisation's sums in one operation
        self._bc_add = self._bp_add = None
        if cam_weight is not None:
            self._bc_add = np.zeros((self.n_cam, 60))
            self._bc_add[:, _U_DIAG] = cam_weight
        if point_weight is not None:
            self._bp_add = np.zeros((self.n_pt, 30))
            self._bp_add[:, _V_DIAG] = point_weight

    def linearise(self, J: np.ndarray, v: np.ndarray, point_v: Optional[np.ndarray],
                  cam_v: Optional[np.ndarray]) -> None:
        """As ``SparseSystem.linearise``."""
        n = len(J)
        Jv = np.empty((n, 2, 10))
        np.multiply(J, self.col_weight, out=Jv[:, :, :9])
        np.multiply(v, self.sqrt_weight, out=Jv[:, :, 9])
        M = (Jv.transpose(0, 2, 1)[:, :9] @ Jv).reshape(n, 90)
        bc = self.sum_by_cam @ M[:, :60]
        bp = self.sum_by_pt @ M[:, 60:]
        if self._bc_add is not None:
            bc += self._bc_add
            if cam_v is not None:
                bc[:, _GC_COLS] += self.cam_weight * cam_v
        if self._bp_add is not None:
            bp += self._bp_add
            if point_v is not None:
                bp[:, _GP_COLS] += self.point_weight * point_v
        Wp = np.zeros((self.n_pt, PT, self.N + 1))
        Wp.reshape(-1)[self._w_index] = M[:, 60:].reshape(n, PT, 10)[:, :, :CAM]
        Wp[:, :, self.N] = bp[:, _GP_COLS]
        self._bc, self._bp, self._Wp = bc, bp, Wp

    def solve(self, damping: float) -> tuple[np.ndarray, np.ndarray]:
        """Corrections (dc (6 n_cam,), dp (n_pt, 3)); raises SingularSystem as ``Factor`` does."""
        N = self.N
        bc, bp = self._bc, self._bp
        if damping:
            bc, bp = bc.copy(), bp.copy()
            bc[:, _U_DIAG] *= 1.0 + damping
            bp[:, _V_DIAG] *= 1.0 + damping
        G = bp[:, _COF_COLS]
        C = G[:, 0:9] * G[:, 9:18]
        C -= G[:, 18:27] * G[:, 27:36]
        det = np.einsum("pi,pi->p", G[:, 36:39], C[:, :3])
        if not det.min() > 0:  # (nan fails too)
            bad = np.flatnonzero(~(det > 0))
            raise SingularSystem(f"{len(bad)} point(s) not determined (first index {bad[0]})", [])
        C /= det[:, None]
        YT = (C.reshape(-1, PT, PT) @ self._Wp).reshape(-1, N + 1)  # V^-1 [W^T | A^T P v] per point
        T = self._Wp.reshape(-1, N + 1).T @ YT  # sum over the points of [W | g]^T V^-1 [W^T | g]
        S = np.negative(T[:N, :N])
        S.reshape(-1)[self._u_index] += bc[:, _U_COLS]
        rhs = bc[:, _GC_COLS].ravel() - T[:N, N]
        diag = S.diagonal() * PIVOT_RATIO
        # S.T: Fortran order, factorised in place; Cholesky and solve in one LAPACK call
        c, dc, info = _posv(S.T, rhs, lower=1, overwrite_a=1, overwrite_b=1)
        if info > 0:  # the leading minor of order info is not positive definite: parameter info-1
            raise SingularSystem("the reduced camera system is singular", [divmod(int(info) - 1, CAM)])
        d = c.diagonal()
        dd = d * d
        if not ((dd >= diag).all() and dd.max() < np.inf):  # a tiny pivot, or not finite
            if info < 0 or not np.isfinite(d).all():
                raise SingularSystem("the reduced camera system is singular", [])
            bad = np.flatnonzero(dd < np.maximum(diag, 1e-300 * PIVOT_RATIO))
            raise SingularSystem("the reduced camera system is (nearly) singular",
                                 [divmod(int(i), CAM) for i in bad])
        dp = YT[:, N] - YT[:, :N] @ dc  # V^-1 (g_p - W^T dc)
        return dc, dp.reshape(-1, PT)

    def photo_adjacency(self, use_obs: np.ndarray) -> np.ndarray:
        """(n_cam, n_cam) > 0 where two photos share a point through used observations."""
        inc = np.bincount(self._cam_pt[use_obs], minlength=self.n_cam * self.n_pt).reshape(self.n_cam, self.n_pt)
        inc = inc.astype(float)
        return inc @ inc.T
