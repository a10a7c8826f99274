"""core.formats.pmexport: PhotoModeler's full-project export (DBAT's *-pmexport.txt)."""
from pathlib import Path

import pytest

from triplet_at.core.formats import FormatError
from triplet_at.core.formats.pmexport import read_pmexport

DATA = Path(__file__).resolve().parents[1] / "data" / "dbat-camcal" / "camcal-pmexport.txt"


def test_reads_the_camera_calibration_export():
    e = read_pmexport(DATA)
    assert e.camera[:3] == (7.4653, 3.6173, 2.6128) and e.image_size_px == (2272, 1704)
    assert [p.index for p in e.photos] == list(range(21)) and e.photos[20].image.endswith("P8250041.JPG")
    assert e.points[1001] == (0.0, 1.0, 0.0) and len(e.points) == 100
    assert e.marks[0].tolist() == [0.0, 2.0, 1429.1871, 1456.4278, 0.1, 0.1]


def test_errors_name_the_file_and_line(tmp_path):
    lines = DATA.read_text().splitlines()
    bad = tmp_path / "bad.txt"
    bad.write_text("\n".join(lines[:3] + ["7.4 3.6 x 7.2 5.4 0 0 0 0 0"] + lines[4:]) + "\n")
    with pytest.raises(FormatError, match=r"bad.txt:4: expected numbers"):
        read_pmexport(bad)
    short = tmp_path / "short.txt"
    short.write_text("title\n")
    with pytest.raises(FormatError, match="too short"):
        read_pmexport(short)
    no_marks = tmp_path / "nomarks.txt"
    no_marks.write_text("\n".join(lines[:234]) + "\n")  # up to the object points
    with pytest.raises(FormatError, match="no photos or no marks"):
        read_pmexport(no_marks)
