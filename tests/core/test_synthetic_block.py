"""Synthetic blocks with block-style control (core.synthetic_block)."""
from __future__ import annotations

import numpy as np
import pytest

from triplet_at.core.synthetic import SyntheticError
from triplet_at.core.synthetic_block import make_block


def _seen(project):
    seen = {}
    for ph in project.photos:
        for m in ph.points():
            seen.setdefault(m.point_id, set()).add(ph.strip)
    return seen


def test_block_layout_roles_and_truth():
    s, layout = make_block(4, 12, seed=7, perimeter_every=4, height_every=4)
    proj = s.project
    assert len(proj.photos) == 48 and len(proj.strips()) == 4
    roles = {g.role for g in proj.points.values()}
    assert roles == {"control", "vertical", "check", "tie"}
    counts = {r: sum(g.role == r for g in proj.points.values()) for r in roles}
    assert (counts["control"], counts["vertical"], counts["check"], counts["tie"]) == \
        (layout.full_control, layout.height_control, layout.check, layout.ties)
    for q, g in proj.points.items():
        t = s.truth_points[q]
        if g.role in ("control", "check"):
            assert np.allclose([g.X, g.Y, g.Z], t)
        if g.role == "vertical":
            assert g.X is None and g.Y is None and g.Z == pytest.approx(t[2]) and g.sigma_m[2] == 0.1
    # full control on the perimeter only: every control point lies at the block's edge (outer rows or the
    # first/last column), the height control inside
    xy = np.array([s.truth_points[q][:2] for q in proj.points])
    ctrl = np.array([s.truth_points[q][:2] for q, g in proj.points.items() if g.role == "control"])
    hgt = np.array([s.truth_points[q][:2] for q, g in proj.points.items() if g.role == "vertical"])
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    edge = lambda p: np.minimum(np.abs(p - lo), np.abs(p - hi)).min(axis=1)
    assert (edge(ctrl) < 0.3 * s.base_m).all()
    assert (edge(hgt) > 0.5 * s.base_m).all()
    # neighbouring strips share points, alternate strips fly the other way
    seen = _seen(proj)
    assert sum(len(v) > 1 for v in seen.values()) >= 3 * 12
    st = proj.strips()
    x0 = [s.truth_eo[st[1][i].id].X0 for i in (0, -1)]
    assert x0[0] > x0[1]


def test_long_strip_control_every_n_photos_and_options():
    _, layout = make_block(1, 40, seed=8, perimeter_every=10, height_every=10)
    assert layout.full_control == 2 * 3 + 3 * 2  # both end columns (3 points) and stations 10, 20, 30 (2 edges)
    assert layout.height_control == 4 and layout.check > 50  # stations 5, 15, 25, 35 on the centre line
    same, _ = make_block(2, 6, seed=8, alternate_directions=False, sidelap=0.2)
    wide, _ = make_block(2, 6, seed=8, sidelap=0.3)
    assert same.strip_spacing_m > wide.strip_spacing_m
    st = same.project.strips()
    assert same.truth_eo[st[1][0].id].X0 < same.truth_eo[st[1][-1].id].X0


def test_bad_parameters_are_named():
    with pytest.raises(SyntheticError, match="perimeter_every"):
        make_block(2, 6, perimeter_every=0)
    with pytest.raises(SyntheticError, match="check_fraction"):
        make_block(2, 6, check_fraction=2.0)
