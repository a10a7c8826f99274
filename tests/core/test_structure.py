"""The package's structure (issue 13): one error base class that the front ends catch, one method
registry that every front end reads, a settings validator driven by the type hints."""
from __future__ import annotations

import dataclasses
import json
from typing import Literal, Optional

import pytest

from triplet_at.core import project_file
from triplet_at.core.errors import TripletError, format_problems
from triplet_at.core.methods import METHODS, REGISTRY
from triplet_at.core.model import Settings


def test_every_user_facing_error_derives_from_the_base():
    from triplet_at.core.commands import CommandError
    from triplet_at.core.crs import CRSError
    from triplet_at.core.formats import FormatError
    from triplet_at.core.interior import RefinementError
    from triplet_at.core.migrations import MigrationError
    from triplet_at.core.project_file import ProjectFileError
    from triplet_at.core.report import SolveError
    from triplet_at.core.window import WindowError

    for cls in (CommandError, CRSError, FormatError, RefinementError, MigrationError, ProjectFileError, SolveError,
                WindowError):
        assert issubclass(cls, TripletError), cls


def test_problems_are_cut_after_five():
    e = TripletError(problems=[f"line {i}: bad" for i in range(1, 9)])
    assert str(e) == "line 1: bad; line 2: bad; line 3: bad; line 4: bad; line 5: bad (and 3 more)"
    assert len(e.problems) == 8
    assert format_problems(["a"]) == "a"


def test_the_method_registry_is_what_the_dispatcher_knows():
    from triplet_at.core import solve

    assert METHODS == tuple(REGISTRY) == ("pairs", "triplets", "quads", "bundle")
    assert set(solve.METHOD_MODULES) == set(METHODS)
    for module in solve.METHOD_MODULES.values():
        assert module.startswith("triplet_at.core.")


def test_an_unknown_method_is_a_user_error(tmp_path):
    from triplet_at.core.report import SolveError
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic import make_strip

    with pytest.raises(SolveError, match="unknown method 'fives'"):
        solve_project(make_strip(3).project, "fives")


def _writer(tmp_path):
    """A saved project and a function that loads it with some settings changed."""
    from triplet_at.core.synthetic import make_strip

    base = tmp_path / "base.tat"
    project_file.save_project(make_strip(3).project, base, keep_backup=False)
    doc0 = json.loads(base.read_text())

    def load(values: dict):
        doc = json.loads(json.dumps(doc0))
        doc["settings"].update(values)
        path = tmp_path / "p.tat"
        path.write_text(json.dumps(doc))
        return project_file.load_project(path)

    return load


@dataclasses.dataclass
class _MoreSettings(Settings):
    window_limit: Optional[int] = None  # a new Optional[int] setting is checked as a number
    test_kind: Literal["w", "tau"] = "w"


def test_the_validator_reads_the_type_hints(monkeypatch, tmp_path):
    load = _writer(tmp_path)
    monkeypatch.setattr(project_file, "Settings", _MoreSettings)
    p = load({"window_limit": 7, "test_kind": "tau"})
    assert p.settings.window_limit == 7 and p.settings.test_kind == "tau"
    p = load({"window_limit": None})
    assert p.settings.window_limit is None
    with pytest.raises(project_file.ProjectFileError, match="settings.window_limit"):
        load({"window_limit": "seven"})
    with pytest.raises(project_file.ProjectFileError, match="settings.test_kind"):
        load({"test_kind": "chi"})
    with pytest.raises(project_file.ProjectFileError, match="settings.method"):
        load({"method": "fives"})


def test_change_kinds_are_a_closed_vocabulary():
    from triplet_at.core.model import Change, ChangeKind

    assert Change("photo_changed").what is ChangeKind.PHOTO_CHANGED
    assert Change(ChangeKind.RESULTS_CHANGED).what == "results_changed"  # views may compare with names
    with pytest.raises(ValueError):
        Change("photo_chnaged")


def test_set_attributes_targets_are_typed():
    from triplet_at.core.commands import CommandError, SetAttributes, Target
    from triplet_at.core.model import ChangeKind
    from triplet_at.core.samples import strasbourg_project

    p = strasbourg_project(with_images=False)
    seen = []
    p.events.connect(lambda ch: seen.append((ch.what, ch.photo_id)))
    cam = next(iter(p.cameras))
    for target, kind, ident in ((Target("settings"), ChangeKind.SETTINGS_CHANGED, None),
                                (f"camera:{cam}", ChangeKind.CAMERA_CHANGED, cam),
                                (Target("photo", "8811"), ChangeKind.PHOTO_CHANGED, "8811")):
        cmd = SetAttributes(target, {"name": "x"} if "camera" in str(target) else
                            ({"image_sigma_um": 2.0} if str(target) == "settings" else {"strip": 9}))
        assert isinstance(cmd.target, Target)
        cmd.do(p)
        cmd.undo(p)
        assert seen[-2:] == [(kind, ident), (kind, ident)]
    for bad in ("camera", "photos:8811", "settings:x"):
        with pytest.raises(CommandError, match="unknown target"):
            SetAttributes(bad, {})


def test_every_package_folder_is_in_the_wheel():
    """A subpackage of core/ or app/ that pyproject.toml does not list would be missing from the wheel."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    for top, name in (("core", "triplet_at.core"), ("app", "triplet_at.app")):
        for init in (root / top).rglob("__init__.py"):
            rel = init.parent.relative_to(root / top).parts
            assert ".".join((name, *rel)) in listed, f"{init.parent} is not in pyproject.toml's packages"


def test_one_mapping_from_the_settings_to_each_solver_config():
    """core.solve.config_from_settings: the windows take the convergence tolerance, the iteration cap, the
    snooping switch, level and test from the settings; the bundle its snooping and start."""
    from triplet_at.core.bundle import BundleConfig
    from triplet_at.core.solve import config_from_settings
    from triplet_at.core.strip import StripConfig
    from triplet_at.core.synthetic import make_strip

    p = make_strip(3).project
    s = p.settings
    s.convergence_tolerance, s.max_iterations, s.snooping_alpha, s.snooping_test = 1e-8, 7, 0.01, "tau"
    s.snooping, s.start = False, "similarity"
    strip = config_from_settings(p, "triplets")
    assert isinstance(strip, StripConfig)
    w = strip.window
    assert (w.tolerance, w.max_iterations, w.alpha, w.test, w.snooping) == (1e-8, 7, 0.01, "tau", False)
    bundle = config_from_settings(p, "bundle")
    assert isinstance(bundle, BundleConfig)
    assert (bundle.snooping, bundle.snooping_alpha, bundle.snooping_test, bundle.initial) == (False, 0.01, "tau",
                                                                                             "similarity")
