"""The photo order of the bundle's band (issue 14): bandwidth and the band's cost, chosen order against
reverse Cuthill-McKee alone.

    .venv/bin/python benchmarks/bench_photo_order.py                    # 10x50, 20x50, 50x20, strip1000
    .venv/bin/python benchmarks/bench_photo_order.py --cases 20x50 --repeat 9

For each case (``core.synthetic_block.make_block``, as ``bench_block.py`` and ``bench_cli.py`` lay
them out; "KxN" is K strips of N photos) the reduced camera system S of one linearisation at the
truth is formed, and for the order ``core.sparse_normal.photo_order`` chooses and for reverse
Cuthill-McKee alone (the order before) it prints: the half-bandwidth in photos and in unknowns
(``kd``), the envelope in photos, the CPU seconds of building the structure (the order included), of
one band factorisation and of one selected inverse (Takahashi's recurrence, the statistics), medians
of ``--repeat`` runs, and the largest difference between the two orders' selected inverses (both exact:
it is rounding only). The band's cost grows with N kd^2.
"""
from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from scipy.sparse import csgraph  # noqa: E402

from triplet_at.core import sparse_normal  # noqa: E402
from triplet_at.core.bundle import BundleConfig, _Problem, control_from_project  # noqa: E402
from triplet_at.core.observations import collect  # noqa: E402
from triplet_at.core.synthetic_block import make_block  # noqa: E402

CASES = {"10x50": (10, 50), "20x50": (20, 50), "50x20": (50, 20), "strip1000": (1, 1000)}


def _reverse_cuthill_mckee(n_cam, block_row, block_col):
    """The order before: reverse Cuthill-McKee of the block graph (scipy's start)."""
    graph = sp.csr_matrix((np.ones(len(block_row)), (block_row, block_col)), shape=(n_cam, n_cam))
    return csgraph.reverse_cuthill_mckee(graph, symmetric_mode=True)


@contextlib.contextmanager
def _order(function):
    """``build_structure`` with ``function`` as its photo order (restored after)."""
    chosen = sparse_normal.photo_order
    sparse_normal.photo_order = function
    try:
        yield
    finally:
        sparse_normal.photo_order = chosen


def _problem(n_strips: int, n_photos: int, seed: int):
    """The bundle problem of the case and its S blocks at the truth."""
    kw = dict(perimeter_every=10, height_every=10) if n_strips == 1 else {}
    s, _ = make_block(n_strips=n_strips, n_photos=n_photos, seed=seed, **kw)
    obs = collect(s.project)
    ctrl = control_from_project(s.project, obs.point_ids, BundleConfig())
    eo = np.array([[*s.truth_eo[p].as_tuple()[:3], *np.radians(s.truth_eo[p].as_tuple()[3:])] for p in obs.photo_ids])
    X = np.array([s.truth_points[p] for p in obs.point_ids])
    offset = np.round(np.nanmean(ctrl.xyz, axis=0))
    prob = _Problem(obs, ctrl, None, np.zeros((len(eo), 6), bool), offset)
    return prob, eo - np.r_[offset, 0, 0, 0], X - offset


def _median_cpu(func, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        t = time.process_time()
        out = func()
        times.append(time.process_time() - t)
    return statistics.median(times), out


def measure(prob, eo, X, function, repeat: int) -> dict:
    """Band, envelope and CPU seconds with the photo order ``function``."""
    with _order(function):
        build_s, st = _median_cpu(lambda: sparse_normal.build_structure(prob.n_cam, prob.n_pt, prob.cam, prob.pt),
                                  repeat)
    prob._st = st
    v, A_c, A_p, _ = prob.linearise(eo, X)
    pv, _ = prob.direct_residuals(eo, X)
    no_prior = np.zeros((prob.n_cam, 6))
    nb = sparse_normal.normal_blocks(st, A_c, A_p, 1.0 / prob.sigma ** 2, v, prob.ctrl_weight, pv, no_prior,
                                     no_prior)
    blocks = sparse_normal.reduced_system(st, nb)[0]
    graph = sp.csr_matrix((np.ones(len(st.block_row)), (st.block_row, st.block_col)), shape=(prob.n_cam,) * 2)
    band, envelope = sparse_normal.band_measures(graph, np.argsort(st.perm))
    out = dict(band=band, envelope=envelope, kd=st.band[2] if st.band else None, build=build_s)
    if st.band is None:
        return out  # SuperLU: not this benchmark's subject
    out["factor"], factor = _median_cpu(lambda: sparse_normal.Factor(st, blocks), repeat)
    out["inverse"], out["Q"] = _median_cpu(factor.inverse_blocks, repeat)
    out["order"] = st.block_row * prob.n_cam + st.block_col
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma separated, of {', '.join(CASES)}")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    print(f"{'case':10} {'order':22} {'band':>5} {'kd':>5} {'envelope':>9} {'build s':>8} {'factor s':>9} "
          f"{'inverse s':>10}")
    for name in filter(None, args.cases.split(",")):
        prob, eo, X = _problem(*CASES[name], args.seed)
        rows = {"reverse Cuthill-McKee": measure(prob, eo, X, _reverse_cuthill_mckee, args.repeat),
                "chosen (photo_order)": measure(prob, eo, X, sparse_normal.photo_order, args.repeat)}
        for label, r in rows.items():
            cost = (f"{r['factor']:9.4f} {r['inverse']:10.4f}" if "factor" in r else "  (SuperLU path)")
            print(f"{name:10} {label:22} {r['band']:5d} {r['kd'] or '-':>5} {r['envelope']:9d} {r['build']:8.4f} {cost}")
        a, b = rows.values()
        if "Q" in a and "Q" in b:  # the same blocks in both (the pattern of S does not depend on the order)
            assert np.array_equal(a["order"], b["order"])
            scale = np.abs(a["Q"]).max()
            print(f"{'':10} selected inverses differ by at most {np.abs(a['Q'] - b['Q']).max() / scale:.1e} "
                  f"of their largest entry")


if __name__ == "__main__":
    main()
