"""The measurement view (app.photo_view) and its image pyramid (app.image_pyramid), offscreen."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from PySide6.QtCore import QEvent, QPoint, QPointF, Qt
from PySide6.QtGui import QImage, QMouseEvent, QWheelEvent
from PySide6.QtWidgets import QApplication

from triplet_at.app.view.image_pyramid import ImagePyramid, ImagePyramidError, TileCache
from triplet_at.app.gui.photo_view import PhotoView, PointMark, TripletView

ROOT = Path(__file__).resolve().parents[2]
STRASBOURG = ROOT / "resources" / "strasbourg" / "images" / "8937.jpg"


@pytest.fixture(autouse=True)
def isolated_cache(tmp_path, monkeypatch):
    """Every test gets its own pyramid cache and a fresh registry of open pyramids."""
    monkeypatch.setenv("TRIPLET_AT_CACHE_DIR", str(tmp_path / "cache"))
    ImagePyramid.forget_open()
    yield tmp_path / "cache" / "pyramids"  # the pyramids' folder in the one cache folder (app.view.paths)
    ImagePyramid.forget_open()


def send_mouse(widget, kind, pos, button=Qt.MouseButton.LeftButton, buttons=None,
               mods=Qt.KeyboardModifier.NoModifier):
    if buttons is None:
        buttons = Qt.MouseButton.NoButton if kind == QEvent.Type.MouseButtonRelease else button
    if kind == QEvent.Type.MouseMove:
        button = Qt.MouseButton.NoButton
    p = QPointF(*pos)
    ev = QMouseEvent(kind, p, QPointF(widget.mapToGlobal(p)), button, buttons, mods)
    QApplication.sendEvent(widget, ev)


def press(w, pos, **kw):
    send_mouse(w, QEvent.Type.MouseButtonPress, pos, **kw)


def move(w, pos, buttons=Qt.MouseButton.LeftButton):
    send_mouse(w, QEvent.Type.MouseMove, pos, buttons=buttons)


def release(w, pos, **kw):
    send_mouse(w, QEvent.Type.MouseButtonRelease, pos, **kw)


def wheel(w, pos, notches=1):
    p = QPointF(*pos)
    ev = QWheelEvent(p, QPointF(w.mapToGlobal(p)), QPoint(0, 0), QPoint(0, 120 * notches),
                     Qt.MouseButton.NoButton, Qt.KeyboardModifier.NoModifier, Qt.ScrollPhase.NoScrollPhase, False)
    QApplication.sendEvent(w, ev)


def recorder(signal):
    calls = []
    signal.connect(lambda *args: calls.append(args))
    return calls


@pytest.fixture
def blank_view(qtbot):
    """A 400 x 300 view of a missing 1000 x 800 photo: the geometry without any pixels."""
    v = PhotoView()
    qtbot.addWidget(v)
    v.resize(400, 300)
    v.show()
    v.set_image(None, (1000, 800))
    return v


def test_click_places_at_the_subpixel_image_coordinate(blank_view):
    v = blank_view
    v.set_mode("measure")
    v.centre_on(500.0, 400.0, zoom=8.0)
    ox, oy = 500.0 - 200 / 8, 400.0 - 150 / 8  # image coordinates of the widget's top-left corner
    placed = recorder(v.place_requested)
    for px, py in [(123, 77), (0, 0), (399, 299)]:
        press(v, (px, py))
        release(v, (px, py))
        x, y = placed[-1]
        # the click designates the centre of the screen pixel (px, py): 1/8 image px resolution
        assert x == pytest.approx(ox + (px + 0.5) / 8, abs=0.01)
        assert y == pytest.approx(oy + (py + 0.5) / 8, abs=0.01)
    assert len(placed) == 3


def test_a_click_lands_in_the_image_pixel_drawn_under_it(qtbot, tmp_path):
    """End to end: draw a photo with one bright pixel (c, r) = (37, 21), find it on the screen,
    click its middle: the placed point is (37.5, 21.5), the pixel's centre (core.model convention)."""
    arr = np.full((64, 96), 40, np.uint8)
    arr[21, 37] = 250
    path = tmp_path / "dot.png"
    Image.fromarray(arr).save(path)
    v = PhotoView()
    qtbot.addWidget(v)
    v.resize(300, 200)
    v.show()
    v.set_image(str(path))
    v.pyramid.wait(10)
    v.centre_on(40.0, 20.0, zoom=8.0)
    v.set_mode("measure")
    shot = v.grab().toImage().convertToFormat(QImage.Format.Format_Grayscale8)
    grey = np.array([[shot.pixelColor(x, y).red() for x in range(shot.width())] for y in range(shot.height())])
    ys, xs = np.nonzero(grey > 200)
    assert len(xs) == 64  # one image pixel = 8 x 8 screen pixels, nearest-neighbour
    assert xs.max() - xs.min() == 7 and ys.max() - ys.min() == 7
    placed = recorder(v.place_requested)
    cx, cy = (xs.min() + xs.max()) // 2, (ys.min() + ys.max()) // 2
    press(v, (cx, cy))
    release(v, (cx, cy))
    x, y = placed[0]
    assert 37.0 < x < 38.0 and 21.0 < y < 22.0
    assert x == pytest.approx(37.5, abs=1 / 16) and y == pytest.approx(21.5, abs=1 / 16)


def test_drag_requests_moves_final_only_at_release(blank_view):
    v = blank_view
    v.set_mode("measure")
    v.centre_on(500.0, 400.0, zoom=4.0)
    v.set_marks([PointMark("P1", 510.25, 402.5, "tie")])
    wx, wy = v.image_to_widget(510.25, 402.5)
    moves = recorder(v.move_requested)
    selects = recorder(v.select_requested)
    placed = recorder(v.place_requested)
    start = (int(wx), int(wy))
    press(v, start)
    for k in range(1, 6):
        move(v, (start[0] + 4 * k, start[1] + 2 * k))
    release(v, (start[0] + 20, start[1] + 10))
    assert selects == [("P1",)]
    assert placed == []
    assert len(moves) >= 2
    assert all(m[0] == "P1" for m in moves)
    assert [m[3] for m in moves[:-1]] == [False] * (len(moves) - 1) and moves[-1][3] is True
    # the mark moved by the cursor's displacement: 20 x 10 screen px at zoom 4
    assert moves[-1][1] == pytest.approx(510.25 + 5.0, abs=0.01)
    assert moves[-1][2] == pytest.approx(402.5 + 2.5, abs=0.01)


def test_a_press_on_a_mark_without_moving_only_selects(blank_view):
    v = blank_view
    v.set_mode("measure")
    v.centre_on(500.0, 400.0, zoom=2.0)
    v.set_marks([PointMark("P1", 500.0, 400.0, "control"), PointMark("P2", 520.0, 400.0, "tie", predicted=True)])
    moves, selects, placed = recorder(v.move_requested), recorder(v.select_requested), recorder(v.place_requested)
    press(v, (201, 151))
    release(v, (201, 151))
    assert selects == [("P1",)] and moves == [] and placed == []
    # a predicted mark is not a measurement: a click on it measures the point there
    wx, wy = v.image_to_widget(520.0, 400.0)
    press(v, (int(wx), int(wy)))
    release(v, (int(wx), int(wy)))
    assert selects == [("P1",)] and len(placed) == 1


def test_navigate_mode_does_not_place_and_left_drag_pans(blank_view):
    v = blank_view
    v.centre_on(500.0, 400.0, zoom=2.0)
    placed = recorder(v.place_requested)
    changed = recorder(v.view_changed)
    press(v, (100, 100))
    release(v, (100, 100))
    assert placed == []
    press(v, (100, 100))
    move(v, (140, 120))
    release(v, (140, 120))
    c = v.view_state()["centre"]
    assert c[0] == pytest.approx(500.0 - 20.0) and c[1] == pytest.approx(400.0 - 10.0)
    assert placed == [] and changed


def test_middle_drag_pans_in_measure_mode_without_placing(blank_view):
    v = blank_view
    v.set_mode("measure")
    v.centre_on(500.0, 400.0, zoom=1.0)
    placed = recorder(v.place_requested)
    press(v, (200, 150), button=Qt.MouseButton.MiddleButton)
    move(v, (150, 100), buttons=Qt.MouseButton.MiddleButton)
    release(v, (150, 100), button=Qt.MouseButton.MiddleButton)
    assert placed == []
    assert v.view_state()["centre"] == pytest.approx([550.0, 450.0])


def test_arrow_keys_nudge_the_selected_mark_delete_and_rename(qtbot, blank_view):
    v = blank_view
    v.set_marks([PointMark("P7", 300.0, 200.0, "tie", selected=True), PointMark("P8", 310.0, 200.0, "tie")])
    nudges, deletes, renames = recorder(v.nudge_requested), recorder(v.delete_requested), recorder(v.rename_requested)
    qtbot.keyClick(v, Qt.Key.Key_Right)
    qtbot.keyClick(v, Qt.Key.Key_Up)
    qtbot.keyClick(v, Qt.Key.Key_Left, Qt.KeyboardModifier.ShiftModifier)
    qtbot.keyClick(v, Qt.Key.Key_Down, Qt.KeyboardModifier.ShiftModifier)
    assert nudges == [("P7", 0.1, 0.0), ("P7", 0.0, -0.1), ("P7", -1.0, 0.0), ("P7", 0.0, 1.0)]
    qtbot.keyClick(v, Qt.Key.Key_Delete)
    qtbot.keyClick(v, Qt.Key.Key_F2)
    assert deletes == [("P7",)] and renames == [("P7",)]
    # nothing selected: arrows pan instead, Delete does nothing
    v.set_marks([PointMark("P7", 300.0, 200.0, "tie")])
    before = v.view_state()["centre"]
    qtbot.keyClick(v, Qt.Key.Key_Right)
    qtbot.keyClick(v, Qt.Key.Key_Delete)
    assert len(nudges) == 4 and len(deletes) == 1
    assert v.view_state()["centre"][0] > before[0]


def test_wheel_zoom_keeps_the_point_under_the_cursor(blank_view):
    v = blank_view
    v.centre_on(480.0, 390.0, zoom=0.9)
    pos = (97, 211)
    under = v.widget_to_image(pos[0] + 0.5, pos[1] + 0.5)
    s0 = v.scale
    wheel(v, pos, 1)
    assert v.scale == pytest.approx(s0 * 1.25)
    assert v.widget_to_image(pos[0] + 0.5, pos[1] + 0.5) == pytest.approx(under, abs=1e-9)
    wheel(v, pos, -3)
    assert v.scale == pytest.approx(s0 * 1.25 ** -2)
    assert v.widget_to_image(pos[0] + 0.5, pos[1] + 0.5) == pytest.approx(under, abs=1e-9)


def test_keys_zoom_fit_and_loupe(qtbot, blank_view):
    v = blank_view
    v.centre_on(100.0, 100.0, zoom=3.0)
    qtbot.keyClick(v, Qt.Key.Key_F)
    # fit: the whole 1000 x 800 photo inside 400 x 300
    assert v.scale == pytest.approx(0.98 * min(400 / 1000, 300 / 800))
    assert v.view_state()["centre"] == pytest.approx([500.0, 400.0])
    s = v.scale
    qtbot.keyClick(v, Qt.Key.Key_Plus)
    assert v.scale == pytest.approx(s * 1.25)
    qtbot.keyClick(v, Qt.Key.Key_Minus)
    assert v.scale == pytest.approx(s)
    assert not v.loupe.enabled
    qtbot.keyClick(v, Qt.Key.Key_L)
    assert v.loupe.enabled and v.view_state()["loupe"] is True


def test_view_state_round_trip(qtbot, blank_view):
    v = blank_view
    v.centre_on(321.5, 654.25, zoom=2.5)
    state = v.view_state()
    other = PhotoView()
    qtbot.addWidget(other)
    other.resize(250, 180)
    other.show()
    other.set_image(None, (1000, 800))
    other.set_view_state(state)
    assert other.scale == pytest.approx(2.5)
    assert other.view_state()["centre"] == pytest.approx([321.5, 654.25])


def test_missing_image_shows_a_blank_canvas(blank_view, tmp_path):
    v = blank_view
    v.set_image(str(tmp_path / "gone.jpg"), (1200, 900))
    assert v.note is not None and "image missing" in v.note and "gone.jpg" in v.note
    assert v.image_size == (1200, 900) and v.pyramid is None
    v.set_marks([PointMark("F1", 50.0, 50.0, "fiducial"), PointMark("T1", 600.0, 450.0, "tie", active=False)])
    shot = v.grab().toImage()
    assert shot.width() == 400 and shot.height() == 300
    # numeric work goes on: a click still requests a point at the right place
    v.set_mode("fiducial")
    placed = recorder(v.place_requested)
    press(v, (100, 100))
    release(v, (100, 100))
    assert placed[0] == pytest.approx(v.widget_to_image(100.5, 100.5))
    v.set_image(None)
    assert v.note == "image missing" and v.image_size == (1200, 900)


def test_unreadable_image_says_so(blank_view, tmp_path):
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"this is not a JPEG")
    blank_view.set_image(str(bad), (640, 480))
    assert blank_view.note is not None and "bad.jpg" in blank_view.note and blank_view.pyramid is None
    blank_view.grab()


def test_unknown_mode_is_refused(blank_view):
    with pytest.raises(ValueError, match="bogus"):
        blank_view.set_mode("bogus")


# -- the pyramid --------------------------------------------------------------------
def _test_image(w=1300, h=900, rgb=True) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    r = (x * 7 + y * 3) % 256
    g = (x ^ y) % 256
    b = (np.hypot(x - w / 2, y - h / 2) * 2) % 256
    img = np.stack([r, g, b], axis=2) if rgb else r
    return img.astype(np.uint8)


def test_pyramid_builds_and_tiles_have_the_right_content(tmp_path, isolated_cache):
    arr = _test_image()
    path = tmp_path / "photo.png"
    Image.fromarray(arr).save(path)
    pyr = ImagePyramid.open(path, tile_size=256, background=False)
    assert pyr.is_complete and pyr.size == (1300, 900) and pyr.mode == "RGB"
    assert pyr.n_levels == 4  # 1300 -> 650 -> 325 -> 163 (one tile)
    assert [pyr.level_size(k) for k in range(4)] == [(1300, 900), (650, 450), (325, 225), (163, 113)]
    np.testing.assert_array_equal(pyr.region(0, 0, 0, 1300, 900), arr)  # lossless
    np.testing.assert_array_equal(pyr.region(0, 250, 240, 530, 520), arr[240:520, 250:530])  # across tiles
    np.testing.assert_array_equal(pyr.tile(0, 5, 3), arr[768:900, 1280:1300])  # an edge tile
    # level 1 is the 2 x 2 box mean (Pillow rounds)
    box = arr.reshape(450, 2, 650, 2, 3).astype(float).mean(axis=(1, 3))
    assert np.abs(pyr.region(1, 0, 0, 650, 450) - box).max() <= 1.0
    assert pyr.region(3, 0, 0, 163, 113).shape == (113, 163, 3)
    # clipped outside the level
    assert pyr.region(0, -10, -10, 5, 5).shape == (5, 5, 3)
    assert pyr.level_for_scale(1.5) == 0 and pyr.level_for_scale(0.5) == 1 and pyr.level_for_scale(0.3) == 1
    assert pyr.level_for_scale(0.25) == 2 and pyr.level_for_scale(1e-4) == 3
    # the second open reads the disk cache; a changed file gets a new pyramid
    ImagePyramid.forget_open()
    again = ImagePyramid.open(path, tile_size=256, background=False)
    assert again.from_cache and again.key == pyr.key
    np.testing.assert_array_equal(again.region(2, 10, 20, 300, 200), pyr.region(2, 10, 20, 300, 200))
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    ImagePyramid.forget_open()
    changed = ImagePyramid.open(path, tile_size=256, background=False)
    assert not changed.from_cache and changed.key != pyr.key
    assert len([d for d in isolated_cache.iterdir() if (d / "meta.json").is_file()]) == 2


def test_grey_image_and_16_bit_scan(tmp_path):
    grey = _test_image(300, 200, rgb=False)
    Image.fromarray(grey).save(tmp_path / "g.png")
    pyr = ImagePyramid.open(tmp_path / "g.png", tile_size=128, background=False)
    assert pyr.mode == "L" and pyr.channels == 1
    np.testing.assert_array_equal(pyr.region(0, 0, 0, 300, 200), grey)
    deep = (np.arange(300 * 200, dtype=np.uint16).reshape(200, 300) % 4096) * 16
    Image.fromarray(deep).save(tmp_path / "d.png")
    pyr16 = ImagePyramid.open(tmp_path / "d.png", tile_size=128, background=False)
    out = pyr16.region(0, 0, 0, 300, 200)
    assert out.dtype == np.uint8 and out.max() == 255
    np.testing.assert_allclose(out, deep * (255.0 / deep.max()), atol=1.0)


def test_jpeg_overview_comes_from_draft_mode(tmp_path, isolated_cache):
    arr = _test_image(1024, 768)
    path = tmp_path / "scan.jpg"
    Image.fromarray(arr).save(path, quality=95)
    pyr = ImagePyramid(path, cache_dir=isolated_cache, tile_size=64, tile_cache=TileCache())
    pyr._read_overview()  # what open() shows before the background build finishes
    assert not pyr.is_complete and pyr.finest_available == 3
    over = pyr.region(3, 0, 0, 128, 96)
    assert over.shape == (96, 128, 3)
    box = arr.reshape(96, 8, 128, 8, 3).astype(float).mean(axis=(1, 3))
    assert np.abs(over - box).mean() < 6.0  # the DCT's 8 x 8 mean, through JPEG
    with pytest.raises(ImagePyramidError, match="not available"):
        pyr.region(0, 0, 0, 10, 10)


def test_tile_cache_is_bounded(tmp_path):
    arr = _test_image(1024, 1024)
    Image.fromarray(arr).save(tmp_path / "big.png")
    cache = TileCache(max_bytes=3 * 128 * 128 * 3)  # three tiles
    pyr = ImagePyramid.open(tmp_path / "big.png", tile_size=128, tile_cache=cache, background=False)
    for ty in range(8):
        for tx in range(8):
            t = pyr.tile(0, tx, ty)
            np.testing.assert_array_equal(t, arr[ty * 128:(ty + 1) * 128, tx * 128:(tx + 1) * 128])
            assert cache.nbytes <= cache.max_bytes
    assert cache.misses == 64
    pyr.tile(0, 7, 7)
    assert cache.hits == 1


def test_missing_file_raises_a_clear_error(tmp_path):
    with pytest.raises(ImagePyramidError, match="not found.*nope.tif"):
        ImagePyramid.open(tmp_path / "nope.tif")


# -- triplet -----------------------------------------------------------------------------
def test_triplet_view_synchronises_selection(qtbot):
    tv = TripletView()
    qtbot.addWidget(tv)
    tv.resize(900, 300)
    tv.set_photos([("8936", None, (2000, 3000)), ("8937", None, (2000, 3000)), ("8938", None, (2000, 3000))])
    tv.show()
    assert tv.photo_ids() == ["8936", "8937", "8938"]
    tv.set_marks("8936", [PointMark("101", 1500.0, 1000.0, "tie")])
    tv.set_marks("8937", [PointMark("101", 900.0, 1100.0, "tie")])
    tv.set_marks("8938", [PointMark("101", 300.0, 1200.0, "tie", predicted=True), PointMark("102", 50, 50, "check")])
    tv.set_mode("measure")
    left = tv.view("8936")
    left.centre_on(1500.0, 1000.0, zoom=1.0)
    selects, placed = recorder(tv.select_requested), recorder(tv.place_requested)
    wx, wy = left.image_to_widget(1500.0, 1000.0)
    press(left, (int(wx), int(wy)))
    release(left, (int(wx), int(wy)))
    assert selects == [("8936", "101")]
    assert tv.view("8937").view_state()["centre"] == pytest.approx([900.0, 1100.0])
    assert tv.view("8938").view_state()["centre"] == pytest.approx([300.0, 1200.0])  # predicted: shown too
    mid = tv.view("8937")
    press(mid, (10, 10))
    release(mid, (10, 10))
    assert placed and placed[0][0] == "8937"
    assert tv.current_photo_id() == "8937"
    assert tv.show_point("102") == ["8938"]


def test_triplet_sync_zoom(qtbot):
    tv = TripletView()
    qtbot.addWidget(tv)
    tv.resize(600, 200)
    tv.set_photos([("a", None, (500, 500)), ("b", None, (500, 500))])
    tv.show()
    tv.sync_zoom = True
    tv.view("a").centre_on(100, 100, zoom=3.0)
    assert tv.view("b").scale == pytest.approx(3.0)


# -- a real scan ---------------------------------------------------------------------------
@pytest.mark.skipif(not STRASBOURG.is_file(), reason="Strasbourg sample not present")
def test_screenshot_of_a_strasbourg_photo(qtbot, tmp_path):
    """Open an 8858 x 12996 scan: the overview is there at once, the pyramid builds behind;
    the screenshot shows the photo (textured), the marks, the crosshair and the loupe."""
    v = PhotoView()
    qtbot.addWidget(v)
    v.resize(800, 600)
    v.show()
    v.set_image(str(STRASBOURG), (8858, 12996))
    assert v.pyramid is not None and v.pyramid.finest_available == 3  # the JPEG draft overview
    fit = v.grab().toImage()
    centre = fit.pixelColor(400, 300)
    assert fit.pixelColor(5, 300).red() == 48  # the dark background beside the portrait photo
    assert (centre.red(), centre.green(), centre.blue()) != (48, 48, 48)
    assert v.pyramid.wait(60) and v.pyramid.is_complete and v.pyramid.error is None
    v.set_marks([PointMark("101", 4430.5, 6500.5, "tie", selected=True, residual_px=(0.4, -0.2)),
                 PointMark("C7", 4500.0, 6470.0, "control"), PointMark("K2", 4380.0, 6540.0, "check"),
                 PointMark("102", 4470.0, 6560.0, "tie", predicted=True)])
    v.set_mode("measure")
    v.centre_on(4440.0, 6510.0, zoom=4.0)
    move(v, (300, 320), buttons=Qt.MouseButton.NoButton)
    qtbot.keyClick(v, Qt.Key.Key_L)
    img = v.grab()
    img.save(str(tmp_path / "photo_view.png"))
    arr = np.array([[img.toImage().pixelColor(x, y).green() for x in range(0, 800, 7)] for y in range(0, 600, 7)])
    assert arr.std() > 10  # photo texture, not a flat canvas


def test_clicking_a_target_on_a_rendered_synthetic_photo_lands_within_half_a_pixel(qtbot, tmp_path):
    """Render a window of a synthetic photo around a signalised target, find the white disc
    on the screen, click its middle: the point lands within 0.5 px of the true image position."""
    synthetic = pytest.importorskip("triplet_at.core.synthetic")
    strip = synthetic.sample_strip()
    truth = strip.truth_image[("1-03", "1-03C")]
    c0, r0 = int(truth[0]) - 80, int(truth[1]) - 80
    img = synthetic.render_photo(strip, "1-03", region=(c0, r0, c0 + 160, r0 + 160))
    Image.fromarray(img).save(tmp_path / "window.png")
    tx, ty = truth[0] - c0, truth[1] - r0  # the truth in the window's pixel frame
    v = PhotoView()
    qtbot.addWidget(v)
    v.resize(320, 320)
    v.show()
    v.set_image(str(tmp_path / "window.png"))
    assert v.pyramid.wait(10)
    v.set_mode("measure")
    v.centre_on(80.0, 80.0, zoom=4.0)
    shot = v.grab().toImage().convertToFormat(QImage.Format.Format_Grayscale8)
    ptr = shot.constBits()
    grey = np.frombuffer(ptr, np.uint8).reshape(shot.height(), shot.bytesPerLine())[:, :shot.width()].astype(float)
    win = grey[100:220, 100:220]  # around the centre, where the target is
    ys, xs = np.nonzero(win > 200)
    assert len(xs) > 20, "no white target disc on the screen"
    cx, cy = 100 + xs.mean(), 100 + ys.mean()
    placed = recorder(v.place_requested)
    press(v, (int(cx), int(cy)))
    release(v, (int(cx), int(cy)))
    x, y = placed[0]
    assert np.hypot(x - tx, y - ty) < 0.5, (x - tx, y - ty)


def test_the_residual_legend_names_the_vectors_only_when_drawn(qtbot):
    """The legend text (for the pane's header, outside the image): none without vectors, the short
    form in a narrow pane."""
    view = PhotoView()
    qtbot.addWidget(view)
    view.set_marks([PointMark("P1", 100.0, 100.0, "tie")])
    view.set_residual_scale(20.0)
    assert view.residual_legend() == "", "no vector drawn"
    view.set_marks([PointMark("P1", 100.0, 100.0, "tie", residual_px=(0.3, -0.2))])
    view.legend_px_per_um = 5.0
    full = view.residual_legend(2000)
    assert "measured" in full and "adjusted" in full and "5 screen px per µm" in full
    short = view.residual_legend(120)
    assert "5 px/µm" in short and len(short) < len(full)
    view.set_residual_scale(0.0)
    assert view.residual_legend() == "", "vectors off"


def test_marks_at_one_place_get_one_label_that_counts_them(qtbot):
    """Three measurements on one target (a duplicate found twice by matching): one readable label
    'P3 (+2 here)' instead of three written over each other; a point a pixel away keeps its own."""
    view = PhotoView()
    qtbot.addWidget(view)
    view.resize(400, 300)
    view.show()
    qtbot.waitExposed(view)
    view.set_marks([PointMark("P1", 500.0, 500.0, "tie"), PointMark("P2", 500.1, 499.9, "tie"),
                    PointMark("P3", 500.0, 500.0, "control"), PointMark("Q", 501.5, 500.0, "tie")])
    view.grab()
    assert sorted(view.label_texts) == ["P3 (+2 here)", "Q"]
    view.set_marks([PointMark("P1", 500.0, 500.0, "tie"), PointMark("P2", 500.0, 500.0, "tie", selected=True)])
    view.grab()
    assert view.label_texts == ["P2 (+1 here)"], "the selected one is on top and names the place"


def _intersect(a, b) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def test_labels_of_close_marks_are_placed_clear_of_each_other(qtbot):
    """375 and 317 on Strasbourg photo 8811, 14 screen px apart at fit-to-window zoom: 375's label was written
    over 317's mark and against 317's label. Each label now goes where it covers no other label and no mark."""
    view = PhotoView()
    qtbot.addWidget(view)
    view.resize(404, 593)
    view.show()
    qtbot.waitExposed(view)
    view.set_image(None, (8858, 12996))
    view.fit()
    marks = [PointMark("317", 5007.9, 7276.0, "control"), PointMark("375", 4700.1, 7105.9, "control"),
             PointMark("492", 5012.0, 7330.0, "control")]
    view.set_marks(marks)
    view.grab()
    assert sorted(view.label_texts) == ["317", "375", "492"]
    rects = view.label_rects
    for a in rects:
        for b in rects:
            assert a == b or not _intersect(rects[a], rects[b]), (a, b)
    for m in marks:
        x, y = view.image_to_widget(m.x, m.y)
        symbol = (x - 7, y - 7, 14, 14)
        for text, rect in rects.items():
            assert not _intersect(rect, symbol), (text, "covers the mark of", m.point_id)


def test_label_placement_keeps_labels_inside_and_apart():
    """The placement on its own: a label at the right edge goes left; a crowd still gets a place each,
    and the usual place (right above) when it is free."""
    from triplet_at.app.view.label_placement import candidate_rects, place_labels

    (r,) = place_labels([(395.0, 100.0, 7.0)], [(30.0, 14.0)], (0.0, 0.0, 400.0, 300.0))
    assert r[0] + r[2] <= 400.0 and r[0] < 395.0
    (r,) = place_labels([(100.0, 100.0, 7.0)], [(30.0, 14.0)], (0.0, 0.0, 400.0, 300.0))
    assert r[0] == 110.0 and r[1] + r[3] < 107.0
    marks = [(100.0 + 12 * i, 100.0 + 6 * (i % 2), 7.0) for i in range(4)]
    rects = place_labels(marks, [(24.0, 14.0)] * 4, (0.0, 0.0, 400.0, 300.0))
    assert all(not _intersect(a, b) for i, a in enumerate(rects) for b in rects[i + 1:])
    crowd = [(float(i % 50) * 8, float(i // 50) * 8, 7.0) for i in range(1000)]  # beyond MAX_PLACED: usual place
    assert place_labels(crowd, [(24.0, 14.0)] * 1000, (0.0, 0.0, 400.0, 300.0)) == [
        candidate_rects(x, y, 24.0, 14.0, r)[0] for x, y, r in crowd]


def test_a_lone_label_keeps_the_usual_place_whatever_the_rounding():
    """403 on 8811 (alone at the bottom-left) was written on the left: the area 'outside the pane' of its usual
    place came out 1e-12, not 0, and another place won."""
    from triplet_at.app.view.label_placement import candidate_rects, place_labels

    for x, y in ((225.8, 566.8), (0.1 + 0.2, 100.3), (410.4, 337.4)):
        assert place_labels([(x, y, 7.0)], [(22.875, 13.95)], (0.0, 0.0, 768.0, 605.0)) == [
            candidate_rects(x, y, 22.875, 13.95, 7.0)[0]]
