"""The project file: round trip, versions, validation with locations, atomic save."""
import json
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from triplet_at.core import migrations
from triplet_at.core.model import Measurement
from triplet_at.core.project_file import ProjectFileError, dumps, load_project, loads, save_project
from triplet_at.core.samples import STRASBOURG_PROJECT, strasbourg_project

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


def test_every_version_fixture_loads():
    files = sorted(FIXTURES.glob("project_v*.json"))
    versions = {int(f.stem.split("_v")[1]) for f in files}
    assert versions == set(range(1, migrations.CURRENT_VERSION + 1)), "a fixture of every schema version must exist"
    for f in files:
        p = load_project(f)
        assert p.photos and p.cameras


def test_fixture_v1_content():
    p = load_project(FIXTURES / "project_v1.json")
    assert p.control_crs == "EPSG:32632+5773"
    cam = p.cameras["rc30"]
    assert cam.focal_mm == 153.358 and cam.fiducials_mm["2"] == (106.004, 106.008)
    assert cam.distortion.radial_table == [(0.0, 0.0), (50.0, 2.0), (100.0, -1.5)]
    ph = p.photo("27")
    assert ph.approx_eo.kappa_deg == 90.0
    assert [m.kind for m in ph.measurements] == ["fiducial", "tie", "control"]
    assert ph.measurements[2].active is False and ph.measurements[2].unit == "mm"
    assert p.points["v1"].sigma_m == (None, None, 0.0) and p.points["v1"].role == "vertical"
    assert p.settings.io_model == "projective" and p.settings.terrain_height_m == 1100.0


def test_round_trip_identical(tmp_path):
    for src in (FIXTURES / "project_v1.json", STRASBOURG_PROJECT):
        p1 = load_project(src)
        out = tmp_path / "p.tat"
        save_project(p1, out)
        p2 = load_project(out)
        assert p1 == p2
        assert dumps(p1) == dumps(p2)


def test_bundled_sample_is_current():
    from triplet_at.core.samples import CALGARY_PROJECT, calgary_project

    assert load_project(STRASBOURG_PROJECT) == strasbourg_project()
    assert load_project(CALGARY_PROJECT) == calgary_project()


def test_newer_version_refused(tmp_path):
    doc = json.loads((FIXTURES / "project_v1.json").read_text())
    doc["schema_version"] = migrations.CURRENT_VERSION + 1
    f = tmp_path / "new.tat"
    f.write_text(json.dumps(doc))
    with pytest.raises(ProjectFileError, match="newer triplet-at"):
        load_project(f)


def test_migration_registry_applies_in_order():
    calls = []
    reg = {1: lambda d: calls.append(1) or {**d, "a": 1}, 2: lambda d: calls.append(2) or {**d, "b": d["a"] + 1}}
    out = migrations.migrate({"schema_version": 1}, registry=reg, current=3)
    assert calls == [1, 2] and out == {"schema_version": 3, "a": 1, "b": 2}
    with pytest.raises(migrations.MigrationError, match="no migration from version 1"):
        migrations.migrate({"schema_version": 1}, registry={}, current=2)


def test_every_problem_reported_with_location(tmp_path):
    doc = json.loads((FIXTURES / "project_v1.json").read_text())
    doc["photos"][0]["measurements"][1]["x"] = "12,5"
    doc["photos"][1]["measurements"][0]["unit"] = "inch"
    doc["photos"][1]["camera"] = "nope"
    doc["points"][0]["sigma_m"] = [0.1, -1, 0.1]
    doc["cameras"][0]["focal_mm"] = -3
    doc["settings"]["snooping_alpha"] = 2
    f = tmp_path / "bad.tat"
    original = json.dumps(doc)
    f.write_text(original)
    with pytest.raises(ProjectFileError) as e:
        load_project(f)
    probs = e.value.problems
    for expected in ("photos[0].measurements[1].x: not a number",
                     "photos[1].measurements[0].unit: 'inch' is not one of px, mm",
                     "photos[1].camera: no camera 'nope'",
                     "points[0].sigma_m[1]: must not be negative",
                     "cameras[0].focal_mm: must be positive",
                     "settings.snooping_alpha: must lie between 0 and 1"):
        assert expected in probs, probs
    assert f.read_text() == original  # a failed load never touches the file


def test_duplicates_and_missing_fields():
    doc = json.loads((FIXTURES / "project_v1.json").read_text())
    doc["photos"][1]["id"] = "27"
    doc["photos"][0]["measurements"].append(dict(doc["photos"][0]["measurements"][1]))
    del doc["points"][0]["role"]
    doc["points"][1]["X"] = None  # a check point needs X
    with pytest.raises(ProjectFileError) as e:
        loads(json.dumps(doc))
    text = "\n".join(e.value.problems)
    assert "photos[1].id: duplicate photo id '27'" in text
    assert "photos[0].measurements[3].point: point '100' measured twice on photo '27'" in text
    assert "points[0].role: missing" in text
    assert "points[1].X: a check point needs this coordinate" in text


@pytest.mark.parametrize("raw, msg", [
    (b"", "invalid JSON"),
    (b"\xff\xfe\x00", "not UTF-8"),
    (b"[1, 2]", "top level is not a JSON object"),
    (b'{"photos": []}', "schema_version: missing"),
    (b'{"schema_version": "1"}', "not an integer"),
    (b'{"schema_version": 1, "cameras": [], "photos": [], "points": [], "x": NaN}', "NaN is not allowed"),
    (b'{"schema_version": 1, "cameras": [{"id": "c", "focal_mm": 1' + b"0" * 400 + b'}], "photos": [], "points": []}',
     "cameras\\[0\\].focal_mm: not a finite number"),
])
def test_garbage_gives_clear_error(raw, msg):
    with pytest.raises(ProjectFileError, match=msg):
        loads(raw)


def test_atomic_save_keeps_backup_and_survives_failure(tmp_path, monkeypatch):
    p = strasbourg_project()
    f = tmp_path / "s.tat"
    save_project(p, f)
    first = f.read_bytes()
    p.photos[0].measurements.append(Measurement("999", 1.0, 2.0))
    save_project(p, f)
    assert (tmp_path / "s.tat.bak").read_bytes() == first
    second = f.read_bytes()

    # A full disk (or a crash) in the middle of writing: the old file stays whole, no temp file is left.
    real_fsync = os.fsync

    def failing_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    p.photos[0].measurements.append(Measurement("1000", 1.0, 2.0))
    with pytest.raises(ProjectFileError, match="No space left on device"):
        save_project(p, f)
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert f.read_bytes() == second
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.tat", "s.tat.bak"]
    assert load_project(f).photos[0].measurements[-1].point_id == "999"


def test_save_refuses_nan(tmp_path):
    p = strasbourg_project()
    p.points["317"].X = float("nan")
    with pytest.raises(ProjectFileError, match="cannot save"):
        save_project(p, tmp_path / "x.tat")
    assert not list(tmp_path.iterdir())


VALID = (FIXTURES / "project_v1.json").read_bytes()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_random_corruption_loads_or_raises_project_file_error(data):
    raw = bytearray(VALID)
    for _ in range(data.draw(st.integers(1, 6))):
        op = data.draw(st.sampled_from(["flip", "delete", "insert", "truncate"]))
        if not raw:
            break
        i = data.draw(st.integers(0, len(raw) - 1))
        if op == "flip":
            raw[i] = data.draw(st.integers(0, 255))
        elif op == "delete":
            del raw[i:i + data.draw(st.integers(1, 20))]
        elif op == "insert":
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=8))
        else:
            del raw[i:]
    try:
        project = loads(bytes(raw))
    except ProjectFileError as exc:
        assert exc.problems and all(isinstance(s, str) for s in exc.problems)
    else:
        assert project is not None
        loads(dumps(project))  # whatever loads can be saved and loaded again


@settings(max_examples=150, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | st.text(max_size=5),
                    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
                    max_leaves=20),
       st.sampled_from(["photos", "cameras", "points", "settings", "results", "name", "control_crs"]))
def test_wrong_types_anywhere_give_project_file_error(value, key):
    doc = json.loads(VALID)
    doc[key] = value
    try:
        loads(json.dumps(doc))
    except ProjectFileError:
        pass


def test_the_fast_path_of_the_loader_reads_what_the_full_check_reads():
    """The loader's shortcut for clean measurement records builds the same Measurement as the
    field-by-field check, every field included (a new field must reach both)."""
    import dataclasses

    from triplet_at.core.model import Measurement
    from triplet_at.core.project_file import _clean_measurement, _Validator

    records = [
        {"point": "P1", "x": 10.5, "y": -3.25, "unit": "px"},
        {"point": "P2", "x": 1.0, "y": 2.0, "unit": "mm", "sigma_um": 3.0, "active": False, "kind": "control"},
        {"point": "A7", "x": 5.0, "y": 6.0, "unit": "px", "kind": "tie", "source": "automatic",
         "correlation": 0.93, "match_sigma_px": 0.02},
    ]
    for rec in records:
        fast = _clean_measurement(rec)
        full = _Validator().measurement(dict(rec), "m")
        assert fast is not None and full is not None and fast == full
        assert {f.name for f in dataclasses.fields(Measurement)} <= set(dataclasses.asdict(fast))
    # what the shortcut leaves to the full check: integers, nan, a sigma out of range, an unknown kind
    for rec, problem in (({"point": "P3", "x": 5, "y": 6, "unit": "px"}, None),
                         ({"point": "P4", "x": float("nan"), "y": 6.0, "unit": "px"}, "x: not a finite number"),
                         ({"point": "P5", "x": 1.0, "y": 6.0, "unit": "px", "sigma_um": 0.0}, "sigma_um: must be positive"),
                         ({"point": "P6", "x": 1.0, "y": 6.0, "unit": "px", "kind": "gcp"}, "kind: 'gcp' is not one of")):
        v = _Validator()
        assert _clean_measurement(rec) is None
        full = v.measurement(rec, "m")
        if problem is None:
            assert full == Measurement("P3", 5.0, 6.0, "px") and not v.problems
        else:
            assert full is None and len(v.problems) == 1 and problem in v.problems[0], v.problems


def test_saved_text_is_the_document_with_one_record_a_line():
    from triplet_at.core.project_file import json_text, project_to_dict

    p = strasbourg_project()
    p.photos[0].measurements[0].point_id = 'a"}, {"b'  # the record separator inside a string
    text = dumps(p)
    doc = project_to_dict(p)
    assert json.loads(text) == json.loads(json.dumps(doc))
    lines = text.splitlines()
    m = p.photos[1].measurements[0]
    record = json.dumps(project_to_dict(p)["photos"][1]["measurements"][0], ensure_ascii=False)
    assert sum(line.strip().rstrip(",") == record for line in lines) == 1, "a measurement is one line"
    assert f'"point": "{m.point_id}"' in record
    assert '  "image_sigma_um": ' in text, "the settings (too long for a line) have one key a line"
    assert loads(text) == p
    for value in ({"k": [1, {"a": None}], 2: 1.5, True: "é"}, [[1, 2]] * 50, [{"x": "}, {"}] * 3, [], {}):
        assert json.loads(json_text(value)) == json.loads(json.dumps(value))
    with pytest.raises(ValueError):
        json_text({"x": [float("nan")]})


def test_update_with_a_known_project_reads_the_file_only_when_it_changed(tmp_path):
    from triplet_at.core.project_file import load_project_with_fingerprint, update_project

    path = tmp_path / "p.tat"
    save_project(strasbourg_project(), path)
    project, fingerprint = load_project_with_fingerprint(path)
    seen = []
    update_project(path, seen.append, known=(fingerprint, project))
    assert seen[-1] is project, "the file is unchanged: the project read before is updated"
    other = load_project(path)
    other.name = "edited elsewhere"
    save_project(other, path)
    update_project(path, seen.append, known=(fingerprint, project))
    assert seen[-1] is not project and seen[-1].name == "edited elsewhere", "changed on disk: read again"


def test_clean_photos_passes_only_what_the_loader_passes():
    """An import whose photos all pass ``clean_photos`` skips the loader's photo check: each photo field
    the loader refuses must fail ``clean_photos`` and still be refused by the import check."""
    import math

    from triplet_at.core.formats import FormatError
    from triplet_at.core.formats.guard import checked_import
    from triplet_at.core.model import Camera, ExteriorOrientation, Photo, Project
    from triplet_at.core.project_file import clean_photos

    def block(**change):
        photos = [Photo(id=str(k), camera_id="c", approx_eo=ExteriorOrientation(1.0, 2.0, 3.0)) for k in range(3)]
        for key, value in change.items():
            setattr(photos[1], key, value)
        return Project(cameras={"c": Camera(id="c", focal_mm=100.0)}, photos=photos)

    good = block()
    assert clean_photos(good.photos, {"c"}) and checked_import(good, "f") is good
    assert clean_photos(block(camera_id="").photos, {"c"})  # the loader accepts a photo without a camera
    for change in ({"id": ""}, {"id": "0"}, {"camera_id": "nope"}, {"strip": True}, {"position": 1.5},
                   {"image": 3}, {"approx_eo": ExteriorOrientation(math.nan, 2.0, 3.0)},
                   {"approx_eo": ExteriorOrientation(1.0, 2.0, math.inf)}):
        project = block(**change)
        assert not clean_photos(project.photos, {"c"}), change
        with pytest.raises(FormatError, match="cannot be loaded"):
            checked_import(project, "f")
