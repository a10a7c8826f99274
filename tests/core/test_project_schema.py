"""The JSON Schema of the project file (``core/schema/project-v1.schema.json``): the bundled
samples, the v1 fixture and freshly saved projects conform to it; broken files are rejected by
the schema and by the loader alike; its vocabularies and settings are those of ``core.model``."""
import dataclasses
import json
from pathlib import Path

import pytest

jsonschema = pytest.importorskip("jsonschema")

from triplet_at.core import migrations  # noqa: E402
from triplet_at.core.commands import SetResults  # noqa: E402
from triplet_at.core.model import IO_MODELS, MEASUREMENT_KINDS, METHODS, POINT_ROLES, UNITS, Settings  # noqa: E402
from triplet_at.core.project_file import ProjectFileError, load_project, loads, project_to_dict, save_project  # noqa: E402
from triplet_at.core.samples import RESOURCES  # noqa: E402
from triplet_at.core.schema import project_schema  # noqa: E402

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
SAMPLES = sorted(RESOURCES.glob("*/*.tat"))


@pytest.fixture(scope="module")
def validator():
    """The schema of the version the program writes (core.migrations.CURRENT_VERSION)."""
    from triplet_at.core.migrations import CURRENT_VERSION

    schema = project_schema(CURRENT_VERSION)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def problems(validator, doc) -> list[str]:
    return [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(doc)]


def test_schema_version_matches_the_program():
    # a new schema version needs its own project-v<N>.schema.json
    from triplet_at.core.migrations import CURRENT_VERSION

    for v in range(1, CURRENT_VERSION + 1):
        assert project_schema(v)["properties"]["schema_version"]["const"] == v


def _validator_of(doc):
    return jsonschema.Draft202012Validator(project_schema(int(doc.get("schema_version", 1))))


def test_bundled_samples_conform(validator):
    assert len(SAMPLES) >= 3
    for path in SAMPLES:  # each against the schema of its own version
        doc = json.loads(path.read_text(encoding="utf-8"))
        assert problems(_validator_of(doc), doc) == [], path.name


def test_v1_fixture_conforms(validator):
    """Every version's fixture conforms to the schema of its version (the current one included)."""
    for path in sorted(FIXTURES.glob("project_v*.json")):
        doc = json.loads(path.read_text(encoding="utf-8"))
        assert problems(_validator_of(doc), doc) == [], path.name
    doc = json.loads((FIXTURES / f"project_v{migrations.CURRENT_VERSION}.json").read_text(encoding="utf-8"))
    assert problems(validator, doc) == []


def test_freshly_saved_projects_conform(validator, tmp_path):
    # every field of the format, written by the current saver
    project = load_project(FIXTURES / "project_v1.json")
    path = save_project(project, tmp_path / "fixture.tat")
    assert problems(validator, json.loads(path.read_text(encoding="utf-8"))) == []

    # a solved synthetic strip, with two stored solutions in its results
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic import make_strip

    strip = make_strip(n_photos=4, seed=1)
    for method in ("triplets", "bundle"):
        SetResults(method, solve_project(strip.project, method).summary()).do(strip.project)
    path = save_project(strip.project, tmp_path / "solved.tat")
    doc = json.loads(path.read_text(encoding="utf-8"))
    assert doc["results"]["triplets"]["photos"] and doc["results"]["bundle"]["photos"]
    assert problems(validator, doc) == []


def _fixture() -> dict:
    return json.loads((FIXTURES / "project_v1.json").read_text(encoding="utf-8"))


def _set(doc, path, value):
    *head, last = path
    for k in head:
        doc = doc[k]
    if value is _DELETE:
        del doc[last]
    else:
        doc[last] = value


_DELETE = object()

# (what is wrong, path in the fixture, new value): files the loader refuses, and so must the schema
BROKEN = [
    ("no schema version", ["schema_version"], _DELETE),
    ("a newer schema version", ["schema_version"], migrations.CURRENT_VERSION + 1),
    ("no cameras", ["cameras"], _DELETE),
    ("a negative focal length", ["cameras", 0, "focal_mm"], -153.0),
    ("a principal point of three numbers", ["cameras", 0, "principal_point_mm"], [0.0, 0.0, 0.0]),
    ("a fiducial as text", ["cameras", 0, "fiducials_mm", "1"], "-106, -106"),
    ("a radial table row of one number", ["cameras", 0, "distortion", "radial_table", 1], [50.0]),
    ("a photo without a camera", ["photos", 0, "camera"], _DELETE),
    ("a strip number as text", ["photos", 0, "strip"], "1"),
    ("an approximate orientation without kappa", ["photos", 0, "approx_eo", "kappa_deg"], _DELETE),
    ("a measurement in centimetres", ["photos", 0, "measurements", 1, "unit"], "cm"),
    ("a measurement without y", ["photos", 0, "measurements", 1, "y"], _DELETE),
    ("a measurement of a blank point", ["photos", 0, "measurements", 1, "point"], "  "),
    ("a zero image sigma", ["photos", 0, "measurements", 1, "sigma_um"], 0),
    ("an unknown kind", ["photos", 0, "measurements", 1, "kind"], "pass"),
    ("active as a number", ["photos", 0, "measurements", 1, "active"], 1),
    ("a control point without Z", ["points", 0, "Z"], None),
    ("a vertical point without Z", ["points", 2, "Z"], _DELETE),
    ("two sigmas for three axes", ["points", 0, "sigma_m"], [0.05, 0.1]),
    ("a negative sigma", ["points", 0, "sigma_m", 2], -0.1),
    ("an unknown role", ["points", 0, "role"], "benchmark"),
    ("an empty point id", ["points", 3, "id"], ""),
    ("alpha of 1.5", ["settings", "snooping_alpha"], 1.5),
    ("an unknown method", ["settings", "method"], "strips"),
    ("a polynomial of degree 4", ["settings", "strip_polynomial_degree"], 4),
    ("no iterations", ["settings", "max_iterations"], 0),
    ("a zero project image sigma", ["settings", "image_sigma_um"], 0.0),
    ("the name null", ["name"], None),
]


@pytest.mark.parametrize("what, path, value", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_files_are_rejected_by_schema_and_loader(validator, what, path, value):
    doc = _fixture()
    _set(doc, path, value)
    assert problems(validator, doc), f"the schema accepts {what}"
    with pytest.raises(ProjectFileError):
        loads(json.dumps(doc))


# stricter than the loader, which ignores unknown keys (and drops them when it saves)
UNKNOWN_KEYS = [
    ("a top-level key", [], "comment"),
    ("a misspelt setting", ["settings"], "image_sigma"),
    ("a camera key", ["cameras", 0], "focal"),
    ("a measurement key", ["photos", 0, "measurements", 0], "sigma"),
]


@pytest.mark.parametrize("what, path, key", UNKNOWN_KEYS, ids=[u[0] for u in UNKNOWN_KEYS])
def test_unknown_keys_are_rejected_by_the_schema_only(validator, what, path, key):
    doc = _fixture()
    obj = doc
    for k in path:
        obj = obj[k]
    obj[key] = 1
    assert problems(validator, doc)
    saved = project_to_dict(loads(json.dumps(doc)))  # the loader accepts the file and drops the key
    for k in path:
        saved = saved[k]
    assert key not in saved


def test_vocabularies_and_settings_match_the_model():
    from triplet_at.core.migrations import CURRENT_VERSION
    from triplet_at.core.model import MEASUREMENT_SOURCES

    schema = project_schema(CURRENT_VERSION)
    assert tuple(schema["$defs"]["measurement"]["properties"]["source"]["enum"]) == MEASUREMENT_SOURCES
    defs = schema["$defs"]
    assert tuple(defs["method"]["enum"]) == METHODS
    assert tuple(defs["settings"]["properties"]["io_model"]["enum"]) == IO_MODELS
    assert tuple(defs["measurement"]["properties"]["unit"]["enum"]) == UNITS
    assert tuple(defs["measurement"]["properties"]["kind"]["enum"]) == MEASUREMENT_KINDS
    assert tuple(defs["point"]["properties"]["role"]["enum"]) == POINT_ROLES
    assert set(defs["settings"]["properties"]) == {f.name for f in dataclasses.fields(Settings)}
    # every default the schema states is the dataclass's
    for f in dataclasses.fields(Settings):
        text = defs["settings"]["properties"][f.name]["description"]
        default = json.dumps(f.default) if not isinstance(f.default, float) or f.default >= 1e-3 else repr(f.default)
        assert f"(default {default})" in text or (f.default is None and "(default)" in text), (f.name, text)

