"""A stored solve knows whether it belongs to the document: its input digest (core.solve_state)."""
import pytest

from triplet_at.core.commands import MoveMeasurement, SetAttributes, SetMeasurementActive, SetResults
from triplet_at.core.project_file import dumps, loads
from triplet_at.core.solve import solve_project
from triplet_at.core.solve_state import describe, input_digest, is_stale, result_states, stamp
from triplet_at.core.synthetic import make_strip


def test_a_stamped_result_is_current_until_the_document_changes():
    s = make_strip(4, seed=5)
    p = s.project
    rep = solve_project(p, "triplets")
    SetResults("triplets", stamp(p, rep.summary())).do(p)
    assert is_stale(p, p.results["triplets"]) is False
    photo = p.photos[1]
    m = photo.points()[0]
    cmd = MoveMeasurement(photo.id, m.point_id, m.x + 0.5, m.y)
    cmd.do(p)
    assert is_stale(p, p.results["triplets"]) is True, "a re-measured point makes the stored solve stale"
    cmd.undo(p)
    assert is_stale(p, p.results["triplets"]) is False, "undo brings it back"
    SetMeasurementActive([(photo.id, m.point_id)], False).do(p)
    assert result_states(p) == {"triplets": True}
    assert "STALE" in describe(p)[0]


def test_what_does_not_change_a_solve_does_not_make_it_stale():
    p = make_strip(3, seed=6).project
    before = input_digest(p)
    p.name = "renamed"
    p.photos[0].image = "elsewhere.png"
    SetAttributes("settings", {"method": "bundle"}).do(p)
    assert input_digest(p) == before
    SetAttributes("settings", {"image_sigma_um": 3.0}).do(p)
    assert input_digest(p) != before


def test_the_digest_survives_the_project_file_and_old_results_are_unknown():
    p = make_strip(3, seed=7).project
    p.results["triplets"] = stamp(p, {"sigma0": 1.0})
    p.results["pairs"] = {"sigma0": 1.1}  # a file from before the digests
    q = loads(dumps(p))
    assert result_states(q) == {"triplets": False, "pairs": None}


def test_a_solve_defers_the_cyclic_collector_and_restores_it(monkeypatch):
    """During a solve Python's cyclic collector runs after SOLVE_GC_THRESHOLD new objects instead of 700 (its
    collections were 2 % of a long strip's solve); the thresholds are back as they were after it, also when the
    solve fails."""
    import gc

    from triplet_at.core import solve as solve_mod
    from triplet_at.core.report import SolveError

    before = gc.get_threshold()
    project = make_strip(6, seed=2).project
    solve_project(project, "triplets")  # (imports and registers the stage)
    real, seen = solve_mod.STAGES["triplets"], []

    def spy(*a, **k):
        seen.append(gc.get_threshold()[0])
        return real(*a, **k)

    def fails(*a, **k):
        seen.append(gc.get_threshold()[0])
        raise SolveError("planted")

    monkeypatch.setitem(solve_mod.STAGES, "triplets", spy)
    assert solve_project(project, "triplets").usable and gc.get_threshold() == before
    monkeypatch.setitem(solve_mod.STAGES, "triplets", fails)
    with pytest.raises(SolveError, match="planted"):
        solve_project(project, "triplets")
    assert gc.get_threshold() == before
    assert seen == [max(before[0], solve_mod.SOLVE_GC_THRESHOLD)] * 2
