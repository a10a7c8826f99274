"""A project from nothing, in the GUI only: the synthetic strip's image files and its camera
certificate in, a triplets solve out (issue 10, section 1).

The operator's inputs are what a real job starts from: the image files
(resources/synthetic/images), the camera's calibration values, a surveyed control file
(written here from the strip's known control, as a surveyor would deliver it), and the
positions the operator aims at on the photos (the targets' true image positions, as
``core.synthetic`` rendered them). Nothing is loaded from a project file: the project is
built through the wizard, the fiducials and points are measured by clicks on the photo
view and by typed values in the image-points table, and the solve runs from the Solve
action. Screenshots of every dialog are rendered; with TRIPLET_AT_UPDATE_SCREENSHOTS=1 they are written to
resources/setup/ (the README shows them), otherwise to a temporary folder, so a test run leaves the checkout as it was.
"""
from __future__ import annotations

import json
import os
import struct
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from PySide6.QtCore import QMimeData, QPoint, QPointF, Qt, QUrl
from PySide6.QtGui import QDropEvent

ROOT = Path(__file__).resolve().parents[2]
SYNTHETIC = ROOT / "resources" / "synthetic"
SHOTS = (ROOT / "resources" / "setup" if os.environ.get("TRIPLET_AT_UPDATE_SCREENSHOTS") == "1"
         else Path(tempfile.gettempdir()) / "triplet-at-setup-shots")
PHOTOS = ["1-01", "1-02", "1-03"]

# the camera's calibration certificate (resources/synthetic/README.md): fiducials as printed
CERTIFICATE_FIDUCIALS = """Fiducial   x [mm]     y [mm]
F1  -116.997  116.998
F2   116.999  117.004
F3   117.002 -116.999
F4  -117.004 -117.003
F5     0.001  117.999
F6   117.998    0.002
F7     0.003 -117.997
F8  -118.001   -0.002
"""


def _truth():
    return json.loads((SYNTHETIC / "truth.json").read_text())


def _control_csv(path: Path, truth) -> Path:
    """The surveyor's control file (Metashape reference CSV) of the control the three photos see."""
    lines = ["# label, x, y, z, sx, sy, sz"]
    for pid in ("1-01U", "1-01C", "1-01L", "1-02U", "1-02C", "1-02L"):
        X, Y, Z = truth["points"][pid]
        lines.append(f"{pid}, {X:.3f}, {Y:.3f}, {Z:.3f}, 0.05, 0.05, 0.1")
    path.write_text("\n".join(lines) + "\n")
    return path


def _shot(widget, name: str) -> None:
    """A screenshot of a dialog for the README (rendered offscreen with grab())."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    image = widget.grab().toImage()
    assert not image.isNull() and image.width() > 100 and image.height() > 100, f"{name}: empty rendering"
    assert image.save(str(SHOTS / f"{name}.png"))


def _type(qtbot, field, text: str) -> None:
    """Type into a form field as an operator does: select all, type, leave."""
    field.edit.selectAll()
    qtbot.keyClicks(field.edit, text)


def _click(qtbot, view, x: float, y: float, zoom: float = 16.0) -> None:
    """Zoom on (x, y) and click the screen pixel that shows it."""
    view.centre_on(x, y, zoom)
    wx, wy = view.image_to_widget(x, y)
    qtbot.mouseClick(view, Qt.MouseButton.LeftButton, pos=QPoint(int(np.floor(wx)), int(np.floor(wy))))


def _drop(widget, files) -> None:
    mime = QMimeData()
    mime.setUrls([QUrl.fromLocalFile(str(f)) for f in files])
    event = QDropEvent(QPointF(10, 10), Qt.DropAction.CopyAction, mime, Qt.MouseButton.LeftButton,
                       Qt.KeyboardModifier.NoModifier)
    widget.dropEvent(event)


def test_a_project_from_image_files_to_a_triplets_solve(window, qtbot, tmp_path):
    truth = _truth()
    c = window.controller
    actions = 0  # what the operator does (clicks, typed fields, pastes, page changes)
    t0 = time.perf_counter()

    # -- New project (Ctrl+N): the wizard ---------------------------------------------------------
    window.act_new.trigger()
    actions += 1
    wiz = window.setup_wizard
    qtbot.waitExposed(wiz)

    # 1. the camera, typed from the certificate; a bad entry is refused next to its field
    cams = wiz.cameras_page.editor
    ed = cams.editor
    _type(qtbot, ed.id_field, "synthetic")
    _type(qtbot, ed.name_field, "metric camera c=152 mm")
    _type(qtbot, ed.focal, "152,0x")
    actions += 3
    wiz.next()
    assert wiz.currentPage() is wiz.cameras_page, "a refused entry keeps the page"
    assert ed.focal.problem.isVisibleTo(wiz) and "not a number" in ed.focal.problem.text()
    _type(qtbot, ed.focal, "152.0")
    for f, v in ((ed.ppx, "0"), (ed.ppy, "0"), (ed.pixel, "100"), (ed.format_w, "230"), (ed.format_h, "230")):
        _type(qtbot, f, v)
    actions += 6
    assert ed.paste_fiducials(CERTIFICATE_FIDUCIALS)  # the certificate's table, header line and all
    actions += 1
    assert ed.fiducials.rowCount() == 8
    _shot(wiz, "1-camera")
    wiz.next()
    actions += 1
    assert wiz.currentPage() is wiz.photos_page
    cam = c.project.cameras["synthetic"]
    assert cam.focal_mm == 152.0 and cam.pixel_size_mm == pytest.approx(0.1) and cam.fiducials_mm["F6"] == (117.998, 0.002)
    c.stack.undo()
    assert "synthetic" not in c.project.cameras, "the camera page is one undo step"
    c.stack.redo()

    # 2. the photos: two by the file dialog's list, one dropped on the page; ids editable
    pe = wiz.photos_page.editor
    images = [SYNTHETIC / "images" / f"{p}.jpg" for p in PHOTOS]
    assert pe.add_files(images[:2]) == 2
    _drop(pe, images[2:])
    actions += 2
    assert pe.row_count() == 3 and [pe._cell(r, 0) for r in range(3)] == PHOTOS
    pe.set_id(0, "1 01")  # a typo: an id with a blank is refused
    wiz.next()
    assert wiz.currentPage() is wiz.photos_page and "blanks" in pe.problem.text()
    pe.set_id(0, "1-01")
    actions += 2
    _shot(wiz, "2-photos")
    wiz.next()
    actions += 1
    assert c.project.photo_ids() == PHOTOS
    assert c.project.cameras["synthetic"].image_size_px == (2420, 2420), "the image size comes from the files"

    # 3. strips: one strip in file order; reversing twice is the same order
    se = wiz.strips_page.editor
    assert se.strips() == [PHOTOS]
    se.reverse_strip(0)
    assert se.strips() == [PHOTOS[::-1]]
    se.reverse_strip(0)
    actions += 2
    _shot(wiz, "3-strips")
    wiz.next()
    actions += 1

    # 4. settings: every field of Settings, a bad entry refused next to it
    st = wiz.settings_page.editor
    assert set(st.widgets) == {f.name for f in __import__("dataclasses").fields(c.project.settings)}
    _type(qtbot, st.widgets["image_sigma_um"], "-5")
    wiz.next()
    assert wiz.currentPage() is wiz.settings_page and "positive" in st.widgets["image_sigma_um"].problem.text()
    _type(qtbot, st.widgets["image_sigma_um"], "5")
    _type(qtbot, st.widgets["terrain_height_m"], "200")
    actions += 3
    _shot(wiz, "4-settings")
    wiz.next()
    actions += 1
    assert c.project.settings.terrain_height_m == 200.0

    # 5. control from the surveyor's CSV (a local system: no CRS), and where to save
    cp = wiz.control_page
    control = _control_csv(tmp_path / "control.csv", truth)
    cp.control.path_edit.setText(str(control))
    cp.control.run_preview()
    assert cp.control.preview.rowCount() == 6
    cp.control.crs.search.setText("CH1903+ LV95")
    assert cp.control.crs.run_search()[0][0] == "EPSG:2056"  # the search works (the job stays local)
    cp.control.crs.set_crs("")
    project_file = tmp_path / "job" / "synthetic.tat"
    project_file.parent.mkdir()
    _type(qtbot, cp.name, "synthetic job")
    cp.save_path.setText(str(project_file))
    actions += 4
    _shot(wiz, "5-control")
    wiz.next()  # the last page: Finish
    wiz.accept()
    actions += 1
    assert project_file.is_file() and c.path == project_file
    assert {g.id for g in c.project.control_points()} == {"1-01U", "1-01C", "1-01L", "1-02U", "1-02C", "1-02L"}
    setup_seconds = time.perf_counter() - t0

    # -- measuring: fiducials by clicks on the three photos --------------------------------------
    images_truth = truth["images"]
    window.act_fiducial.trigger()
    actions += 1
    for pid in PHOTOS:
        c.set_current_photo(pid)
        view = window.measure.view_for(pid)
        qtbot.waitUntil(lambda v=view: v.pyramid is not None and v.pyramid.finest_available is not None,
                        timeout=20000)
        for fid in cam.fiducials_mm:  # the wizard's camera order: F1..F8, the order the status bar asks for
            assert c.next_fiducial(pid) == fid
            x, y = images_truth[f"{pid}/{fid}"]
            _click(qtbot, view, x, y)
            actions += 1
        io, why = c.interior(pid)
        assert io is not None, why
    # -- points: clicks on the first two photos, typed values (a comparator's reading) on the third
    window.act_measure.trigger()
    actions += 1
    seen = {pid: [k.split("/")[1] for k in images_truth if k.startswith(pid + "/") and not k.split("/")[1].startswith("F")]
            for pid in PHOTOS}
    for pid in PHOTOS[:2]:
        c.set_current_photo(pid)
        view = window.measure.view_for(pid)
        qtbot.waitUntil(lambda v=view: v.pyramid is not None and v.pyramid.finest_available is not None,
                        timeout=20000)
        for point in seen[pid]:
            window.point_edit.setText(point)
            window.point_edit.editingFinished.emit()
            x, y = images_truth[f"{pid}/{point}"]
            _click(qtbot, view, x, y)
            actions += 2
            assert c.project.photo(pid).find(point) is not None
    c.set_current_photo(PHOTOS[2])
    panel = window.points
    for point in seen[PHOTOS[2]]:
        x, y = images_truth[f"{PHOTOS[2]}/{point}"]
        panel.entry_point.setText(point)
        panel.entry_x.setText(f"{x:.2f}")
        panel.entry_y.setText(f"{y:.2f}")
        assert panel.add_typed(), panel.status.text()
        actions += 4
    roles = {m.point_id: m.kind for _, m in c.project.iter_measurements()}
    assert roles["1-01U"] == "control" and roles["1-03C"] == "tie"

    # -- solve by triplets --------------------------------------------------------------------------
    i = window.results.method_box.findData("triplets")
    window.results.method_box.setCurrentIndex(i)
    window.act_solve.trigger()
    actions += 2
    qtbot.waitUntil(lambda: not window.results.is_running() and c.report is not None, timeout=60000)
    total_seconds = time.perf_counter() - t0
    rep = c.report
    assert rep.method == "triplets" and rep.usable, rep.brief()
    # the aims are the noise-free target positions: what is left is the click's 1/16 px and the typed 0.01 px
    assert rep.sigma0 < 0.3, rep.brief()
    # the solved points agree with the truth: the tie points of column 1-03 to a few decimetres
    for pid in ("1-03U", "1-03C", "1-03L"):
        err = np.asarray(rep.points[pid]) - np.asarray(truth["points"][pid])
        assert np.all(np.abs(err[:2]) < 0.5) and abs(err[2]) < 1.5, (pid, err)
    assert window.save()
    print(f"\nset-up to triplets solve: {actions} operator actions; wizard {setup_seconds:.1f} s, "
          f"everything {total_seconds:.1f} s in the test (3 photos, 24 fiducials, {sum(map(len, seen.values()))} points)")


def write_tiled_tiff(path, arr, tile=64, bigtiff=False):
    """A minimal uncompressed, tiled, 16-bit greyscale (Big)TIFF, written by hand (Pillow cannot write tiles)."""
    h, w = arr.shape
    tiles = []
    for ty in range(0, h, tile):
        for tx in range(0, w, tile):
            t = np.zeros((tile, tile), np.uint16)
            part = arr[ty:ty + tile, tx:tx + tile]
            t[:part.shape[0], :part.shape[1]] = part
            tiles.append(t.astype("<u2").tobytes())
    head = 16 if bigtiff else 8
    data_start = head
    offsets = []
    pos = data_start
    for t in tiles:
        offsets.append(pos)
        pos += len(t)
    n_t = len(tiles)
    # arrays stored after the tile data
    off_arr_pos = pos
    off_item = 8 if bigtiff else 4
    pos += n_t * off_item
    cnt_arr_pos = pos
    pos += n_t * off_item
    ifd_pos = pos
    SHORT, LONG, LONG8 = 3, 4, 16
    big = LONG8 if bigtiff else LONG
    entries = [(256, SHORT, 1, w), (257, SHORT, 1, h), (258, SHORT, 1, 16), (259, SHORT, 1, 1), (262, SHORT, 1, 1),
               (277, SHORT, 1, 1), (284, SHORT, 1, 1), (322, SHORT, 1, tile), (323, SHORT, 1, tile),
               (324, big, n_t, off_arr_pos), (325, big, n_t, cnt_arr_pos), (339, SHORT, 1, 1)]
    out = bytearray()
    out += b"II+\x00" + struct.pack("<HHQ", 8, 0, ifd_pos) if bigtiff else b"II*\x00" + struct.pack("<I", ifd_pos)
    for t in tiles:
        out += t
    fmt = "<Q" if bigtiff else "<I"
    for o in offsets:
        out += struct.pack(fmt, o)
    for t in tiles:
        out += struct.pack(fmt, len(t))
    assert len(out) == ifd_pos
    if bigtiff:
        out += struct.pack("<Q", len(entries))
        for tag, typ, count, value in entries:
            if count == 1 and typ == SHORT:
                out += struct.pack("<HHQHxxxxxx", tag, typ, count, value)
            else:
                out += struct.pack("<HHQQ", tag, typ, count, value)
        out += struct.pack("<Q", 0)
    else:
        out += struct.pack("<H", len(entries))
        for tag, typ, count, value in entries:
            if count == 1 and typ == SHORT:
                out += struct.pack("<HHIHxx", tag, typ, count, value)
            else:
                out += struct.pack("<HHII", tag, typ, count, value)
        out += struct.pack("<I", 0)
    with open(path, "wb") as fh:
        fh.write(out)


@pytest.mark.filterwarnings("ignore:Corrupt EXIF data")  # the broken file on purpose
def test_sixteen_bit_tiled_and_bigtiff_scans_are_added(window, qtbot, tmp_path):
    arr = (np.arange(300 * 200, dtype=np.uint32).reshape(200, 300) * 7 % 65535).astype(np.uint16)
    plain = tmp_path / "scan16.tif"
    Image.fromarray(arr).save(plain)
    tiled = tmp_path / "tiled16.tif"
    write_tiled_tiff(tiled, arr)
    big = tmp_path / "big16.tif"
    write_tiled_tiff(big, arr, bigtiff=True)
    with Image.open(big) as im:
        assert im.tag_v2.get(322) == 64 and np.array_equal(np.asarray(im), arr)
    broken = tmp_path / "broken.tif"
    broken.write_bytes(b"II*\x00 not really a tiff")
    window.controller.new_project()
    from triplet_at.core.commands import SetCamera
    from triplet_at.core.model import Camera

    window.controller.push(SetCamera("c", Camera("c", 152.0)))
    dlg = window.add_photos([plain, tiled, big, broken])
    ed = dlg.editor
    assert ed.row_count() == 3 and ed.sizes() == [(300, 200)] * 3
    assert "broken.tif" in ed.problem.text()
    _shot(dlg, "photos-dialog")
    dlg._ok()
    assert window.controller.project.photo_ids() == ["scan16", "tiled16", "big16"]
    for pid in ("tiled16", "big16"):  # the photo view shows them (the pyramid reads the tiles)
        window.controller.set_current_photo(pid)
        view = window.measure.view_for(pid)
        qtbot.waitUntil(lambda v=view: v.pyramid is not None and v.pyramid.finest_available is not None,
                        timeout=10000)
    window.controller.stack.undo()
    assert window.controller.project.photos == []


def test_settings_with_a_closed_vocabulary_are_chosen_from_a_list(qtbot):
    """Literal-typed settings (method, io_model, snooping_test, robust, start, check_points) are combo
    boxes with exactly their words, not free text."""
    import typing

    from PySide6.QtWidgets import QComboBox

    from triplet_at.app.gui.settings_dialog import SettingsEditor
    from triplet_at.core.model import Settings

    ed = SettingsEditor(Settings())
    qtbot.addWidget(ed)
    hints = typing.get_type_hints(Settings)
    literal = [n for n, t in hints.items() if typing.get_origin(t) is typing.Literal]
    assert {"method", "io_model", "snooping_test", "robust", "start", "check_points"} <= set(literal)
    for name in literal:
        w = ed.widgets[name]
        assert isinstance(w, QComboBox), name
        assert tuple(w.itemText(i) for i in range(w.count())) == typing.get_args(hints[name])
    ed.set_value("snooping_test", "tau")
    assert ed.values()["snooping_test"] == "tau"
