"""The readers' fast path (column by column over ``lines.table``) gives what the line-by-line
reader gives: on every valid input and on random mutations of it (hypothesis), the same project
or the same message. The fast path only declines; the slow one names every problem."""
from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from triplet_at.core import model
from triplet_at.core.formats import lines
from tests.format_cases import READERS, base_inputs, mutated_inputs, mutation_strategy

FAST_READERS = [n for n in READERS if n not in ("project file", "csv camera", "photomodeler camera")]


def outcome(read, folder: Path):
    """('project', the project's fields) or ('error', the message) of a reader."""
    try:
        p = read(folder)
    except Exception as exc:  # noqa: BLE001 - compared, whatever it is
        return "error", f"{type(exc).__name__}: {exc}"
    return "project", (p.name, p.control_crs, p.cameras, p.photos, p.points, p.settings)


def both_ways(read, folder: Path, monkeypatch):
    fast = outcome(read, folder)
    with monkeypatch.context() as m:
        m.setattr(lines, "FAST_PATH", False)
        slow = outcome(read, folder)
    return fast, slow


@pytest.mark.parametrize("reader", FAST_READERS)
def test_valid_input_same_both_ways(reader, monkeypatch):
    fast, slow = both_ways(READERS[reader].read, base_inputs(), monkeypatch)
    assert fast[0] == "project" and fast == slow, reader


mutation = mutation_strategy()


@pytest.mark.parametrize("reader", FAST_READERS)
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(m=mutation)
def test_mutated_input_same_both_ways(reader, m, monkeypatch):
    case = READERS[reader]
    with mutated_inputs(case, m) as (d, _):
        fast, slow = both_ways(case.read, d, monkeypatch)
        assert fast == slow, (reader, m)


def test_table_rows_fields_and_line_numbers():
    t = lines.table("a b\n\n  c\td e  \n \nf\r\n", first_line=3)
    assert t.tokens.tolist() == ["a", "b", "c", "d", "e", "f"]
    assert t.lineno.tolist() == [3, 5, 7] and t.count.tolist() == [2, 3, 1] and t.column(1, [0, 1]) == ["b", "d"]
    c = lines.table("x, y,z\n\n   \n1,2\n", sep=",")
    assert c.tokens.tolist() == ["x", " y", "z", "1", "2"] and c.lineno.tolist() == [1, 4]
    assert lines.table("a\rb") is None and lines.table('"a",b', sep=",") is None  # the slow reader's cases
    assert lines.floats(["1", "2.5e3", " 7 "]).tolist() == [1.0, 2500.0, 7.0]
    assert lines.floats(["1", "nan"]) is None and lines.floats(["1", "0x10"]) is None


def test_project_copy_is_deep_and_equal():
    from tests.format_cases import strasbourg_oriented

    p = strasbourg_oriented()
    p.results = {"bundle": {"sigma0": 1.0, "photos": [1, 2]}}
    c = p.copy()
    assert c == p
    assert all(a is not b and a.measurements is not b.measurements for a, b in zip(p.photos, c.photos))
    assert all(a is not b for a, b in zip(p.photos[0].measurements, c.photos[0].measurements))
    assert all(p.points[k] is not c.points[k] for k in p.points) and c.results["bundle"] is not p.results["bundle"]
    c.photos[0].measurements[0].x += 1.0
    c.photos[0].approx_eo.X0 += 1.0
    assert c != p and isinstance(c.photos[0].measurements[0], model.Measurement)
