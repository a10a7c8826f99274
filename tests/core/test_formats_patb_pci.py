"""PAT-B as PCI OrthoEngine names its files: patb_img.im, patb_cntl.con, patb_eo.txt, AT_point_map.txt
in one folder import with the orientation and the point ids (issue 12), or say what could not be read."""
from __future__ import annotations

import pytest

from triplet_at.core.formats import FormatError, patb
from triplet_at.core.formats.registry import importer

from tests.core.test_formats_patb import oriented_strasbourg


def pci_folder(tmp_path):
    """The Strasbourg block written as PCI would: numeric point ids in the files and a point map."""
    p = oriented_strasbourg()
    patb.write(p, None, tmp_path / "x")
    numbers = {pid: str(1000 + k) for k, pid in enumerate(sorted(p.points) + sorted(
        {m.point_id for ph in p.photos for m in ph.points()} - set(p.points)))}
    folder = tmp_path / "pci"
    folder.mkdir()

    def renumber(text):
        out = []
        for line in text.splitlines():
            f = line.split()
            if f and f[0] in numbers and len(f) in (3, 5):  # an image point or a control record
                line = line.replace(f[0], numbers[f[0]], 1)
            out.append(line)
        return "\n".join(out) + "\n"

    (folder / "patb_img.im").write_text(renumber((tmp_path / "x.im").read_text()))
    (folder / "patb_cntl.con").write_text(renumber((tmp_path / "x.con").read_text()))
    (folder / "patb_eo.txt").write_text((tmp_path / "x.ori").read_text())
    (folder / "AT_point_map.txt").write_text("".join(f"{n} {pid}\n" for pid, n in numbers.items()))
    return p, folder


def test_pci_folder_imports_orientation_and_point_ids(tmp_path):
    p, folder = pci_folder(tmp_path)
    files = patb.patb_files(folder)
    assert {k: v.name for k, v in files.items()} == {"im": "patb_img.im", "con": "patb_cntl.con",
                                                     "ori": "patb_eo.txt", "map": "AT_point_map.txt"}
    q = importer("patb").read(folder)
    assert sum(1 for ph in q.photos if ph.approx_eo is not None) == len(p.photos) == 5
    for a, b in zip(p.photos, q.photos):
        assert b.approx_eo.X0 == pytest.approx(a.approx_eo.X0, abs=1e-5)
        assert b.approx_eo.kappa_deg == pytest.approx(a.approx_eo.kappa_deg, abs=1e-8)
        assert {m.point_id for m in b.measurements} == {m.point_id for m in a.points() if m.active}
    assert set(q.points) == set(p.points)  # the map gave back the ids, not the numbers


def test_pci_eo_file_that_is_not_ori_records_is_named(tmp_path):
    _, folder = pci_folder(tmp_path)
    (folder / "patb_eo.txt").write_text("Photo X Y Z Omega Phi Kappa\n8811 1 2 3 0.1 0.2 0.3\n")
    with pytest.raises(FormatError) as e:
        importer("patb").read(folder)
    assert "patb_eo.txt:1" in str(e.value) and "\n" not in str(e.value)


def test_pci_eo_file_without_records_is_not_silent(tmp_path):
    _, folder = pci_folder(tmp_path)
    (folder / "patb_eo.txt").write_text("-99\n")
    with pytest.raises(FormatError, match="patb_eo.txt: no orientation record"):
        importer("patb").read(folder)


def test_point_map_matching_nothing_is_an_error(tmp_path):
    _, folder = pci_folder(tmp_path)
    (folder / "AT_point_map.txt").write_text("5 a\n6 b\n")
    with pytest.raises(FormatError, match="AT_point_map.txt: none of its 2 numbers is a point"):
        importer("patb").read(folder)
