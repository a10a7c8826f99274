"""The CSV exchange import and `triplet-at import-csv` / `info` on its contract."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from triplet_at.app.cli import main
from triplet_at.core.formats import FormatError
from triplet_at.core.formats.csv_import import import_csv
from triplet_at.core.project_file import load_project

OBS = """photo,point,x_mm,y_mm,sigma_um
p1,a,1.0,2.0,
p1,b,3.0,4.0,4
p1,c,-1,-2,
p2,a,1.5,2.0,
p2,b,3.5,4.0,
p3,c,0.5,0.5,
"""
CONTROL = """point,X,Y,Z,sX,sY,sZ,role
a,100,200,30,0.05,0.05,0.1,
b,110,210,31,1000,1000,0.1,
c,120,220,32,0.05,0.05,0.1,check
"""
CAMERA = {"focal_mm": 152.0, "principal_point_mm": [0.01, -0.02], "pixel_size_mm": 0.012}


def write(tmp_path, obs=OBS, control=CONTROL, camera=CAMERA, order=None):
    (tmp_path / "obs.csv").write_text(obs)
    (tmp_path / "ctl.csv").write_text(control)
    (tmp_path / "cam.json").write_text(json.dumps(camera) if isinstance(camera, dict) else camera)
    if order is not None:
        (tmp_path / "order.txt").write_text(order)
    return tmp_path / "obs.csv", tmp_path / "ctl.csv", tmp_path / "cam.json", (tmp_path / "order.txt" if order is not None else None)


def test_import_contract(tmp_path):
    p = import_csv(*write(tmp_path))
    assert [ph.id for ph in p.photos] == ["p1", "p2", "p3"]
    m = p.photo("p1").find("b")
    assert m.unit == "mm" and m.sigma_um == 4.0
    assert m.x == pytest.approx(3.01) and m.y == pytest.approx(3.98)  # stored in the fiducial frame
    assert p.points["a"].role == "control" and p.points["a"].sigma_m == (0.05, 0.05, 0.1)
    assert p.points["b"].role == "vertical" and p.points["b"].sigma_m == (None, None, 0.1)
    assert p.points["c"].role == "check"
    assert p.photo("p3").find("c").kind == "check"


def test_strip_order_with_blocks(tmp_path):
    p = import_csv(*write(tmp_path, order="p3\np2\n\n# second strip\np1\n"))
    assert [[ph.id for ph in s] for s in p.strips()] == [["p3", "p2"], ["p1"]]


def test_zero_sigma_holds_fixed(tmp_path):
    p = import_csv(*write(tmp_path, control="point,X,Y,Z,sX,sY,sZ\na,1,2,3,0,0,0\n"))
    assert p.points["a"].sigma_m == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("obs, control, camera, expect", [
    (OBS.replace("3.0,4.0", "3.0,4,0"), CONTROL, CAMERA, "obs.csv:3: 6 fields, the header has 5"),
    (OBS.replace("-1,-2", "-1,-2x"), CONTROL, CAMERA, "obs.csv:4:4: y_mm '-2x' is not a number"),
    (OBS.replace("photo,point", "foto,point"), CONTROL, CAMERA, "obs.csv:1: header lacks column(s) photo"),
    (OBS + "p1,a,9,9,\n", CONTROL, CAMERA, "obs.csv:8: point a on photo p1 already given on line 2"),
    (OBS, CONTROL.replace("110,210", "110,2l0"), CAMERA, "ctl.csv:3:3: Y '2l0' is not a number"),
    (OBS, CONTROL.replace(",check", ",chek"), CAMERA, "ctl.csv:4:8: role 'chek' is not one of"),
    (OBS, CONTROL.replace("0.05,0.05,0.1,\n", "-0.05,0.05,0.1,\n", 1), CAMERA, "ctl.csv:2:5: sX must not be negative"),
    (OBS, CONTROL, {"focal_mm": "152"}, "cam.json: camera.focal_mm: not a number"),
    (OBS, CONTROL, '{"focal_mm": 152,', "cam.json:1:"),
    (OBS, CONTROL, {"focal_mm": 152, "focal": 3}, "cam.json: camera.focal: unknown field"),
])
def test_bad_rows_are_reported_with_file_line_column(tmp_path, obs, control, camera, expect):
    with pytest.raises(FormatError) as e:
        import_csv(*write(tmp_path, obs, control, camera))
    assert any(expect in p for p in e.value.problems), e.value.problems


def test_all_problems_reported_together(tmp_path):
    obs = OBS.replace("1.0,2.0", "1.0,two", 1).replace("-1,-2", "x,-2")
    with pytest.raises(FormatError) as e:
        import_csv(*write(tmp_path, obs, CONTROL.replace("100,200", "1OO,200")))
    assert len(e.value.problems) == 3


def test_order_file_mismatch(tmp_path):
    with pytest.raises(FormatError) as e:
        import_csv(*write(tmp_path, order="p1\np2\np9\n"))
    text = "\n".join(e.value.problems)
    assert "photo p3 is not in" in text and "photo p9 has no observations" in text


def test_cli_import_and_info(tmp_path, capsys):
    obs, ctl, cam, _ = write(tmp_path)
    out = tmp_path / "proj.tat"
    rc = main(["import-csv", "--observations", str(obs), "--control", str(ctl), "--camera", str(cam),
               "--image-sigma-um", "4", "-o", str(out)])
    assert rc == 0 and out.exists()
    assert load_project(out).settings.image_sigma_um == 4.0
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    counts = json.loads(capsys.readouterr().out)
    assert counts["photos"] == 3 and counts["control"] == 2 and counts["check"] == 1
    assert counts["measurements_per_photo"] == {"p1": 3, "p2": 2, "p3": 1}


def test_cli_bad_input_writes_nothing_and_exits_nonzero(tmp_path):
    obs, ctl, cam, _ = write(tmp_path, OBS.replace("3.0,4.0", "3.0,four"))
    out = tmp_path / "proj.tat"
    r = subprocess.run([sys.executable, "-m", "triplet_at", "import-csv", "--observations", str(obs), "--control",
                        str(ctl), "--camera", str(cam), "-o", str(out)], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[2])
    assert r.returncode == 1
    assert not out.exists()
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "obs.csv:3:4: y_mm 'four' is not a number" in lines[0]


def test_cli_info_on_broken_file(tmp_path, capsys):
    f = tmp_path / "broken.tat"
    f.write_text('{"schema_version": 1, "photos": [{"id": 3}]}')
    assert main(["info", str(f)]) == 1
    err = capsys.readouterr().err
    assert "photos[0].id: not a string" in err and "cameras: missing" in err
