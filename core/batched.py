"""Small vectorised helpers shared by the solvers (sums by group, many small inverses)."""
from __future__ import annotations

import numpy as np


def sum_by(values: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """Sum the rows of ``values`` (m, ...) into ``n`` bins by ``index`` (m,) by bincount: one per column
    for a few columns, else one over all (an index of m x columns entries costs more than a few passes)."""
    shape = values.shape[1:]
    flat = values.reshape(len(values), -1)
    size = flat.shape[1]
    index = np.asarray(index)
    if size <= 9:
        columns = np.ascontiguousarray(flat.T)
        out = np.empty((size, n))
        for k in range(size):
            out[k] = np.bincount(index, weights=columns[k], minlength=n)
        return out.T.reshape((n,) + shape)
    out = np.bincount((index[:, None] * size + np.arange(size)).ravel(), weights=flat.ravel(), minlength=n * size)
    return out.reshape((n,) + shape)


def concatenated_ranges(starts: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The indices of the ranges ``starts[i] .. starts[i] + lengths[i]``, one after the other, and for each the
    number ``i`` of its range."""
    lengths = np.asarray(lengths)
    owner = np.repeat(np.arange(len(lengths)), lengths)
    within = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    return np.asarray(starts)[owner] + within, owner


SUBSET_SHARE = 0.5  # a batched iteration (windows, resections) linearises only the items not yet converged once
#                     they are this share or fewer of those it linearised last


def first_seen_order(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct ``keys`` in the order they first come, and every key's number among them:
    ``distinct[number] == keys``."""
    distinct, first_at, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first_at, kind="stable")
    rank = np.empty(len(distinct), np.intp)
    rank[order] = np.arange(len(distinct))
    return distinct[order], rank[inverse.reshape(-1)]


def skew(y: np.ndarray) -> np.ndarray:
    """The cross-product matrices [y]x of vectors y (..., 3): [y]x z = y x z."""
    S = np.zeros(y.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -y[..., 2], y[..., 1], -y[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = y[..., 2], -y[..., 1], y[..., 0]
    return S


def inverse_3x3_symmetric(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses of symmetric 3x3 matrices (m, 3, 3) by cofactors (5x faster than np.linalg.inv on many),
    and their determinants; the caller decides what a non-positive determinant means."""
    a = V.reshape(-1, 9).T
    (c00, c01, c02, c11, c12, c22), det = _cofactors(a[0], a[1], a[2], a[4], a[5], a[8])
    out = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        out /= det[:, None]
    return out.reshape(-1, 3, 3), det


def _cofactors(a00, a01, a02, a11, a12, a22):
    """The cofactors (c00, c01, c02, c11, c12, c22) and the determinant of symmetric 3x3 matrices given by
    their six elements (arrays of any one shape)."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    return (c00, c01, c02, c11, c12, c22), det


def _regular(det, scale):
    """inv3's test of a block with determinant ``det`` and largest |element| ``scale``: a block of one ray
    is singular up to rounding."""
    return np.isfinite(det) & (det > 1e-12 * scale ** 3)


def inv3(m: np.ndarray) -> np.ndarray:
    """Inverse of many symmetric 3x3 normal blocks; singular ones (e.g. a point with < 2 rays) give zeros."""
    inv, det = inverse_3x3_symmetric(m)
    # relative test: a block of one ray is singular up to rounding
    scale = np.abs(m).reshape(len(m), -1).max(axis=1) if len(m) else np.zeros(0)
    inv[~_regular(det, scale)] = 0.0
    return inv


def cholesky3_components(a00, a01, a02, a11, a12, a22) -> list[np.ndarray]:
    """The Cholesky factors R (A = R^T R, R upper triangular) of symmetric 3x3 blocks given by their six
    elements (arrays of one shape): (r01, r02, r12, 1 / r00, 1 / r11, 1 / r22), the diagonal as reciprocals
    (the solves multiply). All zeros where a block is singular by ``inv3``'s test (its inverse R^-1 R^-T is
    then zero, as ``inv3`` gives)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        i00 = 1.0 / np.sqrt(a00)
        r01, r02 = a01 * i00, a02 * i00
        p1 = a11 - r01 * r01
        i11 = 1.0 / np.sqrt(p1)
        r12 = (a12 - r01 * r02) * i11
        p2 = a22 - r02 * r02 - r12 * r12
        i22 = 1.0 / np.sqrt(p2)
        det = a00 * p1 * p2
    scale = np.abs(a00)
    for a in (a01, a02, a11, a12, a22):
        scale = np.maximum(scale, np.abs(a))
    ok = _regular(det, scale) & (a00 > 0) & (p1 > 0) & (p2 > 0)
    return [np.where(ok, c, 0.0) for c in (r01, r02, r12, i00, i11, i22)]


class GroupStack:
    """Sums of products ``A_i^T B_i`` over the rows i of every group as one batched matrix product: the
    rows of each group laid out in a zero-padded stack (n groups, largest group, ...), so the sums run
    in BLAS instead of over a (rows, a, b) array of products (the layout is reused every iteration)."""

    def __init__(self, index: np.ndarray, n: int):
        index = np.asarray(index, np.intp)
        counts = np.bincount(index, minlength=n)
        order = np.argsort(index, kind="stable")
        start = np.r_[0, np.cumsum(counts)[:-1]]
        self.pos = np.empty(len(index), np.intp)
        self.pos[order] = np.arange(len(index)) - start[index[order]]
        self.index, self.n, self.size = index, n, int(counts.max(initial=0))

    def stack(self, A: np.ndarray) -> np.ndarray:
        """(m, r, a) rows -> (n, size * r, a), zeros where a group has fewer rows."""
        out = np.zeros((self.n, self.size) + A.shape[1:])
        out[self.index, self.pos] = A
        return out.reshape(self.n, self.size * A.shape[1], A.shape[2])

    def gram(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """(n, a, b): the sum of A_i^T B_i (A (m, r, a), B (m, r, b)) over the rows of every group."""
        return np.swapaxes(self.stack(A), -1, -2) @ self.stack(B)
