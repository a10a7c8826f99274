"""The import guard's column checks (``clean_measurements``, ``clean_points``) accept only what the
loader's full record check accepts: whenever they say clean, ``validate_project`` (the full check,
record by record) finds no problem. Random records from good and bad values (hypothesis)."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from triplet_at.core.formats import FormatError
from triplet_at.core.formats.guard import checked_import
from triplet_at.core.model import Camera, GroundPoint, Measurement, Photo, Project
from triplet_at.core.project_file import ProjectFileError, clean_measurements, clean_points, validate_project

NUMBERS = st.one_of(st.floats(-1e4, 1e4), st.sampled_from([math.nan, math.inf, -math.inf, 1e300, 0.0, -1.0]),
                    st.integers(-3, 3), st.booleans(), st.none(), st.just("1.5"))
IDS = st.one_of(st.sampled_from(["a", "b", "c", "d"]), st.sampled_from(["", "  ", "\t"]), st.integers(0, 2))
measurement = st.builds(
    Measurement, point_id=IDS, x=NUMBERS, y=NUMBERS, unit=st.sampled_from(["px", "mm", "cm"]),
    sigma_um=st.one_of(st.none(), NUMBERS), active=st.sampled_from([True, False, 1, None]),
    kind=st.sampled_from(["tie", "control", "fiducial", "bogus"]), source=st.sampled_from(["manual", "automatic", "x"]),
    correlation=st.one_of(st.none(), NUMBERS), match_sigma_px=st.one_of(st.none(), NUMBERS))
point = st.builds(GroundPoint, id=IDS, X=NUMBERS, Y=NUMBERS, Z=NUMBERS,
                  sigma_m=st.one_of(st.tuples(NUMBERS, NUMBERS, NUMBERS), st.just([0.1, 0.1, 0.1]),
                                    st.just((0.1, 0.1))),
                  role=st.sampled_from(["control", "horizontal", "vertical", "check", "tie", "boss"]),
                  name=st.sampled_from(["", "n", 3]))


def project_of(measurements=(), points=()) -> Project:
    p = Project()
    p.cameras["c"] = Camera(id="c", focal_mm=100.0)
    p.photos.append(Photo(id="p1", camera_id="c", measurements=list(measurements)))
    for k, g in enumerate(points):
        p.points[f"key{k}"] = g
    return p


def full_check_passes(project) -> bool:
    try:
        validate_project(project)
    except (ProjectFileError, TypeError, ValueError):
        return False
    return True


@settings(max_examples=400, deadline=None)
@given(ms=st.lists(measurement, max_size=5))
def test_clean_measurements_only_what_the_full_check_accepts(ms):
    if clean_measurements(ms):
        assert full_check_passes(project_of(ms)), ms


@settings(max_examples=400, deadline=None)
@given(gs=st.lists(point, max_size=4))
def test_clean_points_only_what_the_full_check_accepts(gs):
    try:
        clean = clean_points(gs)
    except TypeError:  # an unhashable sigma list: the guard turns it into a message naming the file
        clean = False
    if clean:
        assert full_check_passes(project_of(points=gs)), gs


def test_clean_records_accept_the_common_case_and_the_guard_still_refuses_bad_ones():
    good = [Measurement("a", 1.0, 2.0, "mm"), Measurement("b", 3.0, 4.0, "mm", sigma_um=2.0)]
    assert clean_measurements(good) and clean_points([GroundPoint("a", 1.0, 2.0, 3.0, (0.0, 0.0, 0.0), "control")])
    assert not clean_measurements(good + [Measurement("a", 5.0, 6.0, "mm")])  # a point twice on a photo
    assert not clean_measurements([Measurement("a", math.nan, 2.0, "mm")])
    assert not clean_points([GroundPoint("a", 1.0, None, 3.0, (0.0, 0.0, 0.0), "control")])  # control needs Y
    with pytest.raises(FormatError, match="measured twice"):
        checked_import(project_of(good + [Measurement("a", 5.0, 6.0, "mm")]), "f.txt")
    with pytest.raises(FormatError, match="f.txt: the import would give a project that cannot be loaded"):
        checked_import(project_of(points=[GroundPoint("a", 1.0, 2.0, 3.0, (-1.0, 0.0, 0.0), "control")]), "f.txt")


def test_a_value_equal_to_another_of_another_type_is_not_hidden():
    """True == 1.0: a set of a column's values keeps one of them; the column checks look at the types,
    so that a True correlation or sigma next to a 1.0 is seen (the full check refuses it)."""
    ms = [Measurement("a", 1.0, 2.0, "mm", correlation=1.0), Measurement("b", 1.0, 2.0, "mm", correlation=True)]
    gs = [GroundPoint("a", 1.0, 2.0, 3.0, (1.0, 0.0, 0.0), "control"),
          GroundPoint("b", 1.0, 2.0, 3.0, (True, 0.0, 0.0), "control")]
    assert not full_check_passes(project_of(ms)) and not clean_measurements(ms)
    assert not full_check_passes(project_of(points=gs)) and not clean_points(gs)
    assert clean_measurements(ms[:1]) and clean_points(gs[:1])
    with pytest.raises(FormatError, match="correlation: not a number"):
        checked_import(project_of(ms), "f.txt")
