"""PhotoModeler marks: the writer round-trips the real Strasbourg export; the importer builds the sample."""
from __future__ import annotations

import json

import pytest

from triplet_at.core.formats import FormatError
from triplet_at.core.formats import photomodeler
from triplet_at.core.samples import STRASBOURG, STRASBOURG_PHOTOS, strasbourg_camera, strasbourg_project


@pytest.mark.parametrize("marks", ["op0", "op1"])
def test_round_trip_of_the_real_export(tmp_path, marks):
    src = STRASBOURG / "marks" / f"{marks}-2dpts.txt"
    original = photomodeler.read_marks(src, STRASBOURG_PHOTOS)
    p = strasbourg_project(marks=marks)
    out = photomodeler.write_marks(p, tmp_path / "marks.txt", STRASBOURG_PHOTOS)
    again = photomodeler.read_marks(out, STRASBOURG_PHOTOS)
    assert set(again) == set(original)
    for photo in original:
        a = {m.point_id: (m.x, m.y) for m in original[photo]}
        b = {m.point_id: (m.x, m.y) for m in again[photo]}
        assert a.keys() == b.keys()
        for k in a:  # the export has 6 decimals, as PhotoModeler's
            assert b[k] == pytest.approx(a[k], abs=5e-7)
    assert photomodeler.preamble_photo_names(out) == STRASBOURG_PHOTOS


def test_import_builds_the_sample(tmp_path):
    cam = strasbourg_camera()
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"id": cam.id, "focal_mm": cam.focal_mm, "principal_point_mm": list(cam.principal_point_mm),
                                  "pixel_size_mm": cam.pixel_size_mm, "image_size_px": list(cam.image_size_px)}))
    q = photomodeler.read(STRASBOURG / "marks" / "op0-2dpts.txt", photo_names=STRASBOURG_PHOTOS, camera=camera,
                          control=STRASBOURG / "control" / "ctrlpts-weighted.txt")
    p = strasbourg_project()
    assert q.counts()["measurements"] == p.counts()["measurements"]
    assert q.counts()["control"] == p.counts()["control"] == 16
    assert sorted(q.photo_ids()) == sorted(p.photo_ids())
    for ph in p.photos:
        assert [(m.point_id, m.x, m.y, m.kind) for m in ph.measurements] == \
               [(m.point_id, m.x, m.y, m.kind) for m in q.photo(ph.id).measurements]
    with pytest.raises(FormatError, match="needs a camera"):
        photomodeler.read(STRASBOURG / "marks" / "op0-2dpts.txt", photo_names=STRASBOURG_PHOTOS)


def test_import_into_adds_marks(tmp_path):
    p = strasbourg_project(marks="op1")
    out = photomodeler.write(p, None, tmp_path / "op1.txt")[0]
    base = strasbourg_project(marks="op0")
    merged = photomodeler.read(out, into=base)  # numbering from the written preamble
    assert merged.counts()["measurements"] == p.counts()["measurements"] > base.counts()["measurements"]


def test_malformed(tmp_path):
    f = tmp_path / "bad.txt"
    f.write_text("Photos: 1=a, 3=b\n\nObject Point ID,Photo #,X (pixels),Y (pixels)\n1,1,2.0,3.0\n")
    with pytest.raises(FormatError, match=r"bad.txt:1: Photos: numbers are not 1..2"):
        photomodeler.read(f, into=strasbourg_project())
    f.write_text("Object Point ID,Photo #,X (pixels),Y (pixels)\n1,1,2.0,3.0\n2,x,2.0,3.0\n3,1\n")
    with pytest.raises(FormatError) as err:
        photomodeler.read(f, into=strasbourg_project())
    assert "bad.txt:3:2" in str(err.value) and "bad.txt:4: 2 fields" in str(err.value)
