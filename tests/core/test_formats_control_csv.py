"""Control CSV with a CRS: OpenDroneMap gcp_list.txt and Metashape reference CSV round trips, errors."""
from __future__ import annotations

import pytest

from triplet_at.core.formats import FormatError
from triplet_at.core.formats import control_csv
from triplet_at.core.samples import strasbourg_project


def with_roles():
    p = strasbourg_project()
    p.control_crs = "EPSG:2056"
    ids = sorted(p.points)
    p.points[ids[0]].role, p.points[ids[0]].Z, p.points[ids[0]].sigma_m = "horizontal", None, (0.02, 0.03, None)
    p.points[ids[1]].role, p.points[ids[1]].X, p.points[ids[1]].Y = "vertical", None, None
    p.points[ids[1]].sigma_m = (None, None, 0.05)
    p.points[ids[2]].role, p.points[ids[2]].sigma_m = "check", (None, None, None)
    return p, ids


def without_control():
    p = strasbourg_project()
    for ph in p.photos:
        ph.measurements = [m for m in ph.measurements if m.point_id not in p.points]
    p.points = {}
    return p


def test_metashape_round_trip(tmp_path):
    p, ids = with_roles()
    out = control_csv.write(p, None, tmp_path / "ref.csv")[0]
    assert out.read_text().startswith("# CRS: EPSG:2056\n")
    q = control_csv.read(out)
    assert q.control_crs == "EPSG:2056" and set(q.points) == set(p.points)
    for g in p.points.values():
        h = q.points[g.id]
        assert (h.X, h.Y, h.Z, h.role, h.sigma_m) == (g.X, g.Y, g.Z, g.role, g.sigma_m)


def test_odm_round_trip_with_marks(tmp_path):
    p, ids = with_roles()
    out = control_csv.write(p, None, tmp_path / "gcp_list.txt")[0]
    lines = out.read_text().splitlines()
    assert lines[0] == "EPSG:2056" and lines[1].split("\t")[5] == "8811.jpg"
    q = control_csv.read(out, into=without_control())
    assert q.control_crs == "EPSG:2056"
    full = {g.id for g in p.points.values() if g.has_xyz()}  # a gcp_list holds X, Y and Z
    assert set(q.points) == full
    for pid in full:
        g, h = p.points[pid], q.points[pid]
        assert (h.X, h.Y, h.Z) == (g.X, g.Y, g.Z) and h.role == g.role
    for a, b in zip(p.photos, q.photos):
        want = {m.point_id: (m.x, m.y) for m in a.points() if m.point_id in full}
        got = {m.point_id: (m.x, m.y) for m in b.points() if m.point_id in full}
        assert got == want
        assert all(m.kind == ("check" if q.points[m.point_id].role == "check" else "control")
                   for m in b.points() if m.point_id in full)
    assert q.counts()["measurements"] == sum(
        1 for _, m in p.iter_measurements() if m.point_id not in p.points or m.point_id in full)


def test_odm_unnamed_points_and_proj_string(tmp_path):
    f = tmp_path / "gcp_list.txt"
    f.write_text("+proj=utm +zone=32 +ellps=WGS84 +datum=WGS84 +units=m +no_defs\n"
                 "999604.58 112344.443 139.453 5007.5 7275.5 8811.jpg\n"
                 "999604.58 112344.443 139.453 1453.5 1012.5 8936.jpg\n"
                 "1000134.5 112591.16 138.01 2158.0 1135.0 8811.jpg\n")
    q = control_csv.read(f, into=without_control(), sigma_m=(0.02, 0.02, 0.05))
    assert sorted(q.points) == ["gcp1", "gcp2"] and q.points["gcp1"].sigma_m == (0.02, 0.02, 0.05)
    assert q.control_crs.startswith("+proj=utm")
    assert q.photo("8936").find("gcp1").x == 1453.5


def test_metashape_coordinate_system_comment(tmp_path):
    f = tmp_path / "markers.txt"
    f.write_text("#CoordinateSystem: WGS 84 / UTM zone 32N (EPSG::32632)\n#Label,X,Y,Z\nA,1,2,3\nB\t4\t5\t6\n")
    q = control_csv.read(f, flavour="metashape", sigma_m=(0.1, 0.1, 0.2))
    assert q.control_crs == "EPSG:32632" and q.points["B"].Z == 6.0 and q.points["A"].sigma_m == (0.1, 0.1, 0.2)


@pytest.mark.parametrize("text, where, what", [
    ("1 2 3 4 5 img.jpg\n", "g.txt:1", "must be its CRS"),
    ("EPSG:2056\n1 2 3 4 5\n", "g.txt:2", "5 fields"),
    ("EPSG:2056\n1 2 3 4 x5 8811.jpg a\n", "g.txt:2:5", "im_y 'x5' is not a number"),
    ("EPSG:2056\n1 2 3 4 5 8811.jpg a\n1 2 3.5 6 7 8936.jpg a\n", "g.txt:3", "differs by 0.500 from line 2"),
    ("EPSG:2056\n1 2 3 4 5 8811.jpg a\n1 2 3 6 7 8811.jpg a\n", "g.txt:3", "marked twice"),
])
def test_odm_malformed(tmp_path, text, where, what):
    f = tmp_path / "g.txt"
    f.write_text(text)
    with pytest.raises(FormatError) as err:
        control_csv.read(f, into=without_control(), flavour="odm")
    assert where in str(err.value) and what in str(err.value), str(err.value)


@pytest.mark.parametrize("text, where, what", [
    ("A, 1, 2, 3, 0.1\n", "m.csv:1", "5 fields"),
    ("A, 1, 2, 3\nB, 1, two, 3\n", "m.csv:2:3", "y 'two' is not a number"),
    ("A, 1, 2, 3, 0.1, 0.1, 0.1, maybe\n", "m.csv:1:8", "enabled"),
    ("A, 1, , 3\n", "m.csv:1", "coordinates must be"),
    ("A, 1, 2, 3\nA, 1, 2, 3\n", "m.csv:2", "listed twice"),
])
def test_metashape_malformed(tmp_path, text, where, what):
    f = tmp_path / "m.csv"
    f.write_text(text)
    with pytest.raises(FormatError) as err:
        control_csv.read(f, flavour="metashape")
    assert where in str(err.value) and what in str(err.value), str(err.value)


def test_crs_conflicts_and_local_systems(tmp_path):
    p, _ = with_roles()
    out = control_csv.write(p, None, tmp_path / "ref.csv")[0]
    other = strasbourg_project()
    other.control_crs = "EPSG:4326"
    with pytest.raises(FormatError, match="CRS EPSG:2056 is not the project's EPSG:4326"):
        control_csv.read(out, into=other)
    with pytest.raises(FormatError, match="needs a CRS"):
        control_csv.write(strasbourg_project(), None, tmp_path / "gcp_list.txt")
    with pytest.raises(FormatError, match="need a project"):
        control_csv.read(control_csv.write(p, None, tmp_path / "g.txt")[0])


def test_dbat_control_list_read_by_name_and_by_detection(tmp_path):
    """DBAT's / PhotoModeler's 'id, name, X, Y, Z[, sX, sY, sZ]' (the Strasbourg ctrlpts-*.txt): flavour dbat,
    and what auto falls back to when the Metashape reader refuses the name column; names and sigmas kept."""
    from triplet_at.core.samples import STRASBOURG

    src = STRASBOURG / "control" / "ctrlpts-weighted.txt"
    for flavour in ("dbat", "auto"):
        p = control_csv.read(str(src), flavour=flavour)
        assert len(p.points) == 16 and all(g.role == "control" for g in p.points.values())
        g = next(iter(p.points.values()))
        assert g.name and g.name != g.id and min(g.sigma_m) > 0
    fixed = control_csv.read(str(STRASBOURG / "control" / "ctrlpts-fixed.txt"), flavour="dbat")
    assert all(g.sigma_m == (0.0, 0.0, 0.0) for g in fixed.points.values())
    given = control_csv.read(str(STRASBOURG / "control" / "ctrlpts-fixed.txt"), flavour="dbat", sigma_m=(0.02, 0.02, 0.05))
    assert all(g.sigma_m == (0.02, 0.02, 0.05) for g in given.points.values())
    # a file that is neither: the Metashape reader's message, not DBAT's
    bad = tmp_path / "bad.csv"
    bad.write_text("p1, B2.16, 2.0, 3.0, 4.0, 5.0, 6.0\n")  # 7 fields: neither a Metashape nor a DBAT row
    with pytest.raises(FormatError) as e:
        control_csv.read(str(bad))
    assert "bad.csv:1" in str(e.value)
    # a first row with a word where x goes is a row in error, not a header to skip: every bad line is named
    bad.write_text("p1, B2.16, 2.0, 3.0\np2, B2.17, 2.0, 3.0\n")
    with pytest.raises(FormatError) as e:
        control_csv.read(str(bad), flavour="metashape")
    assert "bad.csv:1:2" in str(e.value) and "bad.csv:2:2" in str(e.value)
    header = tmp_path / "header.csv"
    header.write_text("Label, X, Y, Z\np1, 1.0, 2.0, 3.0\n")
    assert list(control_csv.read(str(header)).points) == ["p1"]


def test_import_control_csv_dbat_from_the_command_line(tmp_path, capsys):
    from triplet_at.app.cli import main
    from triplet_at.core.project_file import load_project
    from triplet_at.core.samples import STRASBOURG

    out = tmp_path / "c.tat"
    assert main(["import", "control-csv", str(STRASBOURG / "control" / "ctrlpts-weighted.txt"), "-o", str(out)]) == 0
    assert len(load_project(out).points) == 16
