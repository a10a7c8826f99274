"""The format registry (Qt-free, self-describing), merging, and the import/export CLI end to end on Strasbourg."""
from __future__ import annotations

import subprocess
import sys

import pytest

from triplet_at.app.cli import main
from triplet_at.core.formats import FormatError
from triplet_at.core.formats.registry import EXPORTERS, IMPORTERS, parse_option
from triplet_at.core.merge import merge_projects
from triplet_at.core.model import Camera, ExteriorOrientation, Measurement, Photo, Project
from triplet_at.core.project_file import load_project, save_project
from triplet_at.core.samples import strasbourg_project


def test_entries_describe_themselves():
    assert set(EXPORTERS) == {"patb", "opk", "colmap", "control-csv", "photomodeler"}
    assert set(IMPORTERS) == {"patb", "opk", "control-csv", "photomodeler", "pmexport"}
    for table in (IMPORTERS, EXPORTERS):
        for name, e in table.items():
            assert e.name == name and e.description and e.file_filter and callable(e.function)
            assert all(isinstance(h, str) and h for _, h in e.options.values())
    assert EXPORTERS["patb"].file_filter == "PAT-B (*.im *.con *.ori)"
    assert IMPORTERS["opk"].needs_project and IMPORTERS["opk"].merges
    assert parse_option(IMPORTERS["patb"], "sigma_m", "0.02,0.02,0.04") == (0.02, 0.02, 0.04)
    with pytest.raises(FormatError, match="unknown option"):
        parse_option(IMPORTERS["patb"], "colour", "red")


def test_registry_imports_no_qt():
    code = "import sys, core.formats.registry; sys.exit(any(m.startswith(('PySide6', 'PyQt')) for m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_merge_shifts_mm_by_principal_point_and_renames_cameras():
    base = Project()
    base.cameras["c"] = Camera(id="c", focal_mm=150.0, principal_point_mm=(10.0, -20.0))
    base.photos.append(Photo(id="1", camera_id="c", measurements=[Measurement("A", 1.0, 1.0, "mm")]))
    piece = Project()
    piece.cameras["c"] = Camera(id="c", focal_mm=100.0)  # same id, another camera
    piece.photos.append(Photo(id="1", camera_id="c", measurements=[Measurement("A", 0.5, 0.25, "mm")]))
    piece.photos.append(Photo(id="2", camera_id="c", approx_eo=ExteriorOrientation(1, 2, 3)))
    new = merge_projects(base, piece)
    assert base.photos[0].measurements[0].x == 1.0  # base untouched
    m = new.photo("1").measurements
    assert len(m) == 1 and (m[0].x, m[0].y) == (10.5, -19.75)  # photo coordinates -> this camera's fiducial frame
    assert new.photo("2").camera_id == "c-2" and new.cameras["c-2"].focal_mm == 100.0


@pytest.fixture
def sample(tmp_path):
    p = strasbourg_project()
    for k, ph in enumerate(p.photos):
        ph.approx_eo = ExteriorOrientation(999660.0 + 150 * k, 112368.0, 1916.5, 0.8, -0.4, -89.9 + k)
    path = tmp_path / "sxb.tat"
    save_project(p, path, keep_backup=False)
    return path


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_export_and_import_round_trip(tmp_path, capsys, sample):
    for fmt, out in [("patb", tmp_path / "x" / "sxb"), ("opk", tmp_path / "eo.txt"), ("colmap", tmp_path / "cm"),
                     ("control-csv", tmp_path / "ref.csv"), ("photomodeler", tmp_path / "marks.txt")]:
        rc, text, err = run(capsys, "export", fmt, sample, out)
        assert rc == 0 and text.startswith("exported ") and not err, (fmt, err)
    assert (tmp_path / "cm" / "points3D.txt").is_file() and (tmp_path / "x" / "sxb.ori").is_file()

    rc, text, _ = run(capsys, "import", "patb", tmp_path / "x" / "sxb", "-o", tmp_path / "patb.tat")
    assert rc == 0 and "5 photos (5 with orientation)" in text and "16 control" in text
    assert load_project(tmp_path / "patb.tat").counts()["measurements"] == 47

    bare = strasbourg_project()
    save_project(bare, tmp_path / "bare.tat", keep_backup=False)
    rc, text, _ = run(capsys, "import", "opk", tmp_path / "eo.txt", "--into", tmp_path / "bare.tat",
                      "-o", tmp_path / "opk.tat")
    assert rc == 0 and "(5 with orientation)" in text
    assert load_project(tmp_path / "opk.tat").photo("8938").approx_eo.kappa_deg == pytest.approx(-86.9)
    assert all(p.approx_eo is None for p in load_project(tmp_path / "bare.tat").photos)

    rc, text, _ = run(capsys, "import", "control-csv", tmp_path / "ref.csv", "-o", tmp_path / "ctrl.tat")
    assert rc == 0 and "16 control" in text
    rc, text, _ = run(capsys, "import", "photomodeler", tmp_path / "marks.txt", "--into", tmp_path / "bare.tat",
                      "-o", tmp_path / "pm.tat")
    assert rc == 0 and "47 measurements" in text


def test_cli_export_a_fresh_solve(tmp_path, capsys):
    save_project(strasbourg_project(), tmp_path / "s.tat", keep_backup=False)  # the bundle finds its own start
    rc, text, err = run(capsys, "export", "opk", tmp_path / "s.tat", tmp_path / "b.txt", "--method", "bundle")
    if rc != 0 and "not available" in err:  # pragma: no cover
        pytest.skip(err)
    assert rc == 0 and "the bundle solution" in text
    row = [l for l in (tmp_path / "b.txt").read_text().splitlines() if l.startswith("8811")][0]
    X0, Y0, Z0 = (float(v) for v in row.split(",")[1:4])
    # DBAT's adjusted projection centre of 8811 is near the fake-camera position 999660.44 112368.17 1916.55
    assert abs(X0 - 999660.44) < 5 and abs(Y0 - 112368.17) < 5 and abs(Z0 - 1916.55) < 5


def test_cli_errors_are_one_line(tmp_path, capsys, sample):
    bad = tmp_path / "bad.txt"
    bad.write_text("8811 1 2 3 4 5 6\n8936 1 2 3 4 five 6\n")
    cases = [
        (["import", "opk", bad, "--into", sample, "-o", tmp_path / "o.tat"], "bad.txt:2:6"),
        (["import", "opk", bad, "-o", tmp_path / "o.tat"], "needs an existing project"),
        (["import", "patb", tmp_path / "none", "-o", tmp_path / "o.tat"], "no PAT-B file"),
        (["import", "control-csv", bad, "-o", sample], "exists"),
        (["export", "opk", sample, tmp_path / "e.txt", "--set", "colour=red"], "unknown option"),
        (["export", "patb", sample, tmp_path / "e", "--set", "help"], "options of patb: matrix"),
        (["export", "opk", tmp_path / "missing.tat", tmp_path / "e.txt"], "missing.tat"),
    ]
    for argv, what in cases:
        rc, out, err = run(capsys, *argv)
        assert rc == 1, (argv, out, err)
        assert err.count("\n") == 1 and err.startswith("triplet-at: error: ") and what in err, err
    assert not (tmp_path / "o.tat").exists()
