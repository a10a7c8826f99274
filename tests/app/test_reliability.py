"""Every reader and writer as safe as the project file (issue 16).

* Readers: random mutations of a valid file of every format (hypothesis) never give a
  traceback: the import is accepted (and then loads as a project) or ends in one line
  naming the file.
* Writers: a simulated ENOSPC / EACCES at any single file operation of any writer leaves
  every output file either as it was or complete, and no temporary file behind.
* Saving like a careful editor: symbolic links followed, read-only files refused,
  orphan temporaries cleaned, a file changed on disk not overwritten, two writers keep
  both results, the .bak temporary removed on failure.
"""
from __future__ import annotations

import errno
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from triplet_at.core import atomic
from triplet_at.core.project_file import (
    ProjectChangedError,
    ProjectFileError,
    file_fingerprint,
    load_project,
    save_project,
    validate_project,
)
from tests.format_cases import (
    READERS,
    WRITERS,
    base_inputs,
    classify,
    mutated_inputs,
    mutation_strategy,
    snapshot,
    stray_temporaries,
)



def test_every_valid_input_is_accepted():
    for name, case in READERS.items():
        assert classify(lambda: case.read(base_inputs())) == ("accepted", ""), name


mutation = mutation_strategy()


@pytest.mark.parametrize("reader", list(READERS))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(m=mutation)
def test_mutated_input_is_accepted_or_one_clear_line(reader, m):
    case = READERS[reader]
    with mutated_inputs(case, m) as (d, f):
        result = {}

        def run():
            result["project"] = case.read(d)

        kind, msg = classify(run, path_hint=str(d))
        assert kind in ("accepted", "clear"), (reader, m[0], msg)
        if kind == "accepted":  # whatever an importer accepts, the loader accepts
            validate_project(result["project"], f)


def test_long_line_and_deep_json_name_the_file():
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        shutil.copytree(base_inputs(), d, dirs_exist_ok=True)
        (d / "obs.csv").write_text("photo,point,x_mm,y_mm\n" + "p," + "a" * 200_000 + ",1,2\n")
        kind, msg = classify(lambda: READERS["csv observations"].read(d), str(d))
        assert kind == "clear" and "obs.csv" in msg and len(msg) < 1000, msg
        (d / "camera.json").write_text("[" * 100_000)
        kind, msg = classify(lambda: READERS["csv camera"].read(d), str(d))
        assert kind == "clear" and "camera.json" in msg and "nested too deeply" in msg, msg
        (d / "block.ori").write_text("1 " + "9" * 400 + " 2 3\n")
        kind, msg = classify(lambda: READERS["patb .ori"].read(d), str(d))
        assert kind == "clear" and "(400 characters)" in msg and len(msg) < 300, msg


def test_import_never_writes_what_the_loader_refuses():
    """An empty id or a negative sigma in a DBAT control file; --set sigma_m=-1 on a PAT-B import."""
    from triplet_at.core.formats import FormatError
    from triplet_at.core.formats.registry import importer

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        shutil.copytree(base_inputs(), d, dirs_exist_ok=True)
        text = (d / "dbat.txt").read_text().splitlines()
        (d / "dbat.txt").write_text("\n".join(text[:1] + [", x, 1, 2, 3, 0.1, -0.1, 0.1"] + text[1:]) + "\n")
        with pytest.raises(FormatError) as e:
            READERS["photomodeler dbat control"].read(d)
        assert "dbat.txt:2:1: empty point id" in str(e.value) and "dbat.txt:2:7: sY must not be negative" in str(e.value)
        with pytest.raises(FormatError, match="cannot be loaded: point .*sigma_m.*must not be negative"):
            importer("patb").read(d / "block", sigma_m=(-1.0, -1.0, -1.0))


def test_extreme_sigma_is_refused_naming_the_point(tmp_path):
    p = load_project(base_inputs() / "project.tat")
    g = next(g for g in p.points.values() if g.role == "control")
    g.sigma_m = (1e200, 0.01, 0.01)
    with pytest.raises(ProjectFileError, match=rf"point '{g.id}' sigma_m\[0\]: 1e\+200 m is beyond"):
        validate_project(p, "x")
    save_project(p, tmp_path / "p.tat")  # the save writes it; the load names the setting
    with pytest.raises(ProjectFileError, match=r"points\[\d+\]\.sigma_m\[0\]: 1e\+200 m is beyond"):
        load_project(tmp_path / "p.tat")


def test_refraction_with_flying_height_zero_names_the_photo():
    from triplet_at.core.corrections import photo_corrections
    from triplet_at.core.refinement import RefinementError

    p = load_project(base_inputs() / "project.tat")
    p.settings.apply_refraction = True
    p.settings.terrain_height_m = -50.0
    ph = p.photos[0]
    ph.approx_eo.Z0 = 0.0
    cam = p.cameras[ph.camera_id]
    with pytest.raises(RefinementError, match=f"photo {ph.id}: flying height 0 m: settings.apply_refraction"):
        photo_corrections(p, cam, [[1.0, 2.0]], ph)


# ----------------------------------------------------------------------------- writers
class Faults:
    """Counts the writer's file operations and fails the ``fail_at``-th with ``err``."""

    OPS = ("open", "write", "fsync", "replace", "chmod")

    def __init__(self, monkeypatch, fail_at: int = 0, err: int = errno.ENOSPC):
        self.count = 0
        self.fail_at = fail_at
        self.failed = False
        for name in self.OPS:
            real = getattr(type(atomic._ops), name)
            monkeypatch.setattr(atomic._ops, name, self._wrap(real))
        self.err = err

    def _wrap(self, real):
        def op(*args):
            self.count += 1
            if self.count == self.fail_at:
                self.failed = True
                raise OSError(self.err, os.strerror(self.err))
            return real(atomic._ops, *args)

        return op


def _ops_count(name, folder, monkeypatch) -> int:
    with monkeypatch.context() as m:
        f = Faults(m)
        WRITERS[name](folder)
        return f.count


@pytest.mark.parametrize("writer", list(WRITERS))
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(where=st.floats(0, 0.999), err=st.sampled_from([errno.ENOSPC, errno.EACCES]), again=st.booleans())
def test_failure_at_any_write_leaves_old_or_complete_output_and_no_temporary(writer, where, err, again, monkeypatch):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if again:  # a previous output exists: it must survive
            WRITERS[writer](folder)
        before = snapshot(folder)
        with tempfile.TemporaryDirectory() as ref:
            WRITERS[writer](Path(ref)) if again else None
            n = _ops_count(writer, Path(ref), monkeypatch)
            complete = snapshot(Path(ref))
        with monkeypatch.context() as m:
            f = Faults(m, fail_at=1 + int(where * n), err=err)
            with pytest.raises((atomic.OutputError, ProjectFileError)) as e:
                WRITERS[writer](folder)
            assert f.failed
        assert "\n" not in str(e.value) and os.strerror(err) in str(e.value)
        after = snapshot(folder)
        assert not stray_temporaries(folder), stray_temporaries(folder)
        for k, data in after.items():
            if k.endswith(".bak"):
                continue
            assert data == before.get(k) or data == complete.get(k), f"{writer}: {k} is partial"
        for k in before:
            assert k in after, f"{writer}: {k} was removed"


def test_symlink_is_followed_and_read_only_refused(tmp_path):
    from triplet_at.core.formats.registry import exporter

    p = load_project(base_inputs() / "project.tat")
    real = tmp_path / "real" / "p.tat"
    real.parent.mkdir()
    save_project(p, real)
    link = tmp_path / "link.tat"
    link.symlink_to(real)
    p.name = "through the link"
    save_project(p, link)
    assert link.is_symlink() and load_project(real).name == "through the link"
    out = tmp_path / "o.txt"
    exporter("opk").write(p, None, out)
    os.chmod(out, 0o444)
    old = out.read_bytes()
    with pytest.raises(atomic.OutputError, match="read-only"):
        exporter("opk").write(p, None, out)
    assert out.read_bytes() == old
    os.chmod(real, 0o444)
    with pytest.raises(ProjectFileError, match="read-only"):
        save_project(p, real)


def test_read_only_folder_is_a_message(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    folder = tmp_path / "ro"
    folder.mkdir()
    os.chmod(folder, 0o555)
    with pytest.raises(ProjectFileError, match="read-only"):
        save_project(load_project(base_inputs() / "project.tat"), folder / "p.tat")


def test_orphan_temporaries_of_a_crash_are_cleaned(tmp_path):
    p = load_project(base_inputs() / "project.tat")
    save_project(p, tmp_path / "p.tat")
    dead = 2 ** 22 + 12345  # beyond pid_max of a default kernel: no such process
    orphan = tmp_path / f".p.tat.{dead}.0123abcd.tmp"
    orphan.write_bytes(b"x" * 1000)
    orphan_bak = tmp_path / f".p.tat.bak.{dead}.89abcdef.tmp"
    orphan_bak.write_bytes(b"y")
    live = tmp_path / f".p.tat.{os.getppid()}.01234567.tmp"  # a writer still running: kept
    live.write_bytes(b"z")
    save_project(p, tmp_path / "p.tat")
    assert not orphan.exists() and not orphan_bak.exists() and live.exists()


def test_changed_on_disk_is_not_overwritten(tmp_path):
    path = tmp_path / "p.tat"
    p = load_project(base_inputs() / "project.tat")
    save_project(p, path)
    seen = file_fingerprint(path)
    other = load_project(path)
    other.name = "saved by someone else"
    save_project(other, path)
    with pytest.raises(ProjectChangedError, match="changed on disk"):
        save_project(p, path, expect_fingerprint=seen)
    assert load_project(path).name == "saved by someone else"
    save_project(p, path, expect_fingerprint=file_fingerprint(path))


def test_bak_temporary_removed_when_the_backup_fails(tmp_path, monkeypatch):
    path = tmp_path / "p.tat"
    p = load_project(base_inputs() / "project.tat")
    save_project(p, path)
    old = path.read_bytes()
    with monkeypatch.context() as m:
        n = Faults(m)
        save_project(p, path)
        total = n.count
    for k in range(1, total + 1):
        with monkeypatch.context() as m:
            Faults(m, fail_at=k)
            with pytest.raises(ProjectFileError):
                save_project(p, path)
        assert not stray_temporaries(tmp_path)
        assert path.read_bytes() == old


# ----------------------------------------------------------------------------- command line limits
SAMPLE = Path(__file__).resolve().parents[2] / "resources" / "synthetic" / "synthetic-strip.tat"


def test_max_seconds_stops_the_solve_and_writes_nothing(tmp_path, capsys):
    from triplet_at.app.cli.main import main

    p = tmp_path / "p.tat"
    shutil.copy(SAMPLE, p)
    before = p.read_bytes()
    code = main(["solve", str(p), "--method", "bundle", "--save", "--export", str(tmp_path / "out"),
                 "--max-seconds", "0.001"])
    err = capsys.readouterr().err
    assert code == 1 and "ran past --max-seconds 0.001 s" in err and err.count("\n") == 1
    assert p.read_bytes() == before and not (tmp_path / "out").exists()


def test_solve_save_refuses_a_project_edited_meanwhile(tmp_path):
    from triplet_at.app.cli.guard import store_results
    from triplet_at.core.project_file import content_without_results

    p = tmp_path / "p.tat"
    shutil.copy(SAMPLE, p)
    loaded = content_without_results(load_project(p))
    edited = load_project(p)
    edited.points[next(iter(edited.points))].X = 1.0
    save_project(edited, p)
    with pytest.raises(ProjectChangedError, match="changed on disk while it was being solved"):
        store_results(p, loaded, "triplets", {"usable": True})
    assert "triplets" not in load_project(p).results
    store_results(p, content_without_results(load_project(p)), "triplets", {"usable": True})
    assert load_project(p).results["triplets"] == {"usable": True}


def test_input_over_the_size_limit_is_refused(tmp_path, monkeypatch):
    from triplet_at.core.formats import FormatError, lines
    from triplet_at.core.formats.registry import importer

    f = tmp_path / "huge.txt"
    f.write_text("# nothing\n")
    monkeypatch.setattr(lines, "MAX_INPUT_BYTES", 5)
    with pytest.raises(FormatError, match="huge.txt: 0.0 GB is far larger than any real input"):
        importer("opk").read(f, into=load_project(SAMPLE))


def test_solve_save_of_the_solved_project_still_refuses_an_edit_meanwhile(tmp_path):
    from triplet_at.app.cli.guard import store_results
    from triplet_at.core.project_file import content_without_results, load_project_with_fingerprint

    p = tmp_path / "p.tat"
    shutil.copy(SAMPLE, p)
    solved, fingerprint = load_project_with_fingerprint(p)
    loaded = content_without_results(solved)
    solved.settings.image_sigma_um = 7.0  # an expert option of this solve: stored with its results
    edited = load_project(p)
    edited.points[next(iter(edited.points))].X = 1.0
    save_project(edited, p)
    with pytest.raises(ProjectChangedError, match="changed on disk while it was being solved"):
        store_results(p, loaded, "triplets", {"usable": True}, settings=solved.settings, solved=(fingerprint, solved))
    assert "triplets" not in load_project(p).results
    solved, fingerprint = load_project_with_fingerprint(p)
    loaded = content_without_results(solved)
    solved.settings.image_sigma_um = 7.0
    store_results(p, loaded, "triplets", {"usable": True}, settings=solved.settings, solved=(fingerprint, solved))
    back = load_project(p)
    assert back.results["triplets"] == {"usable": True} and back.settings.image_sigma_um == 7.0
    assert back.points[next(iter(back.points))].X == 1.0
