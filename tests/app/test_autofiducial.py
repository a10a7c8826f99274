"""Automatic interior orientation (core.auto.fiducials) on the rendered synthetic strip, with known truth."""
import copy
import json
from pathlib import Path

import numpy as np
import pytest

from triplet_at.core import migrations
from triplet_at.core.auto.fiducials import FiducialConfig, fiducial_commands, measure_fiducials
from triplet_at.core.auto.images import ArrayImage, reduce2
from triplet_at.core.auto.templates import draw_template
from triplet_at.core.model import Camera, Measurement, Photo, Project
from triplet_at.core.project_file import dumps, load_project, loads

ROOT = Path(__file__).resolve().parents[2]
SYN = ROOT / "resources" / "synthetic"
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


@pytest.fixture(scope="module")
def synthetic():
    project = load_project(SYN / "synthetic-strip.tat")
    truth = json.loads((SYN / "truth.json").read_text())["images"]
    images = {p.id: ArrayImage.from_file(SYN / p.image) for p in project.photos}
    return project, truth, images


def _hand_fiducials_only_on_first(project):
    p = project.copy()
    for ph in p.photos[1:]:
        ph.measurements = [m for m in ph.measurements if m.kind != "fiducial"]
    return p


def test_cut_template_fiducials_within_a_tenth_of_a_pixel_of_the_truth(synthetic):
    project, truth, images = synthetic
    p = _hand_fiducials_only_on_first(project)
    run = measure_fiducials(p, lambda ph: images[ph.id], photo_ids=p.photo_ids()[1:])
    assert not run.cancelled and len(run.photos) == 9
    errors = []
    for res in run.photos:
        assert res.error is None and res.found == list(p.cameras["synthetic"].fiducials_mm), res.line()
        assert res.quarter_turns == 0 and not res.needs_review, res.line()
        for fid, m in res.matches.items():
            tx, ty = truth[f"{res.photo_id}/{fid}"]
            errors.append(np.hypot(m.x - tx, m.y - ty))
            assert 0.75 <= m.correlation <= 1 and 0 < m.sigma_px < 0.1
        assert res.rms_um is not None and res.rms_um < 10.0  # 0.1 px = 10 um, the scan affine absorbed
    assert max(errors) < 0.1, f"max {max(errors):.3f} px"
    # the IO rms is the JPEG noise of the marks, far below the warning level
    assert "0 photo(s) to review" in run.brief()


def test_drawn_cross_finds_the_marks_too(synthetic):
    project, truth, images = synthetic
    p = _hand_fiducials_only_on_first(project)
    cross = draw_template("cross", 0.1, 3.0, line_mm=0.12, dot_mm=0.5)
    run = measure_fiducials(p, lambda ph: images[ph.id], photo_ids=["1-05"],
                            templates={"synthetic": {f: cross for f in p.cameras["synthetic"].fiducials_mm}})
    res = run.photos[0]
    err = [np.hypot(m.x - truth[f"1-05/{f}"][0], m.y - truth[f"1-05/{f}"][1]) for f, m in res.matches.items()]
    assert len(res.found) == 8 and max(err) < 0.1


def test_drawn_marks_are_centred_and_turn_about_their_centre():
    for mark in ("cross", "dot", "circle", "dot_in_square"):
        t = draw_template(mark, 0.05, 2.0, line_mm=0.1, dot_mm=0.4)
        a = t.image
        assert a.shape[0] == a.shape[1] and a.shape[0] % 2 == 1 and a.max() > 0.9
        # symmetric marks: the centroid of the ink is the middle pixel centre
        rr, cc = np.mgrid[: a.shape[0], : a.shape[1]] + 0.5
        assert abs((a * cc).sum() / a.sum() - t.centre[0]) < 1e-6 and abs((a * rr).sum() / a.sum() - t.centre[1]) < 1e-6
    with pytest.raises(ValueError, match="unknown fiducial mark"):
        draw_template("star", 0.05, 2.0)


def _rectangular_scan(quarter_turns: int, rng):
    """A 600 x 400 px scan of a camera with 4 fiducials on a rectangle; an asymmetric mark (a cross with a
    dot in one quadrant) so that the scan's rotation can be told; turned by ``quarter_turns``."""
    cam = Camera("rect", 100.0, pixel_size_mm=0.05, image_size_px=(600, 400),
                 fiducials_mm={"A": (-13.0, 8.0), "B": (13.0, 8.0), "C": (13.0, -8.0), "D": (-13.0, -8.0)})
    mark = draw_template("cross", 0.05, 1.6, line_mm=0.15).image.copy()
    n = mark.shape[0] // 2
    mark[n - 9:n - 5, n + 5:n + 9] = 1.0  # the asymmetric dot, upper right
    img = 40 + rng.normal(0, 3, (400, 600))
    truth = {}
    for fid, (x, y) in cam.fiducials_mm.items():
        c, r = 300 + x / 0.05, 200 - y / 0.05  # pixel-centre aligned marks: c, r are integers
        img[int(r) - n:int(r) + n + 1, int(c) - n:int(c) + n + 1] += 180 * mark
        truth[fid] = (int(c) + 0.5, int(r) + 0.5)
    rot = np.rot90(img, quarter_turns)
    h, w = img.shape
    rot_truth = {}
    for fid, (c, r) in truth.items():
        u, v = c, r
        for _ in range(quarter_turns):
            u, v = v, w - u  # np.rot90: (col, row) -> (row, W - col), W the width before the turn
            w, h = h, w
        w, h = img.shape[1], img.shape[0]
        rot_truth[fid] = (u, v)
    return cam, img, rot, truth, rot_truth


@pytest.mark.parametrize("turns", [1, 2, 3])
def test_rotated_scans_are_found(turns):
    rng = np.random.default_rng(5)
    cam, img, rot, truth, rot_truth = _rectangular_scan(turns, rng)
    proj = Project(cameras={"rect": cam}, photos=[Photo("a", "rect", image="a"), Photo("b", "rect", image="b")])
    proj.photos[0].measurements = [Measurement(f, x, y, "px", kind="fiducial") for f, (x, y) in truth.items()]
    srcs = {"a": ArrayImage(img), "b": ArrayImage(rot)}
    run = measure_fiducials(proj, lambda ph: srcs[ph.id], photo_ids=["b"], config=FiducialConfig(search_radius_mm=2))
    res = run.photos[0]
    assert res.error is None, res.error
    assert res.quarter_turns == turns and not res.rotation_ambiguous, res.line()
    for fid, (x, y) in rot_truth.items():
        assert abs(res.matches[fid].x - x) < 0.1 and abs(res.matches[fid].y - y) < 0.1, (fid, res.matches[fid])


def test_bad_input_names_the_photo(synthetic):
    project, truth, images = synthetic
    p = _hand_fiducials_only_on_first(project)
    flat = ArrayImage(np.full((2420, 2420), 60.0))
    # a photo without texture (no marks): the template matches nothing
    run = measure_fiducials(p, lambda ph: flat if ph.id == "1-04" else images[ph.id], photo_ids=["1-04", "1-05"])
    assert "1-04" in run.photos[0].line() and "matches none of the 8 fiducials" in run.photos[0].error
    assert run.photos[1].error is None and len(run.photos[1].found) == 8  # the run goes on
    # a wrong camera: the image does not have the camera's size
    small = ArrayImage(np.zeros((1000, 700)))
    run = measure_fiducials(p, lambda ph: small if ph.id == "1-06" else images[ph.id], photo_ids=["1-06"])
    assert "wrong camera" in run.photos[0].error and "1-06" in run.photos[0].line()
    # a template that matches nothing: a dot where the marks are crosses with thin arms
    ring = draw_template("circle", 0.1, 3.0, line_mm=0.2)
    run = measure_fiducials(p, lambda ph: images[ph.id], photo_ids=["1-07"],
                            templates={"synthetic": {f: ring for f in p.cameras["synthetic"].fiducials_mm}})
    res = run.photos[0]
    assert res.needs_review and (res.error or res.missing), res.line()
    # no photo with hand-measured fiducials to cut a template from
    bare = p.copy()
    bare.photos[0].measurements = [m for m in bare.photos[0].measurements if m.kind != "fiducial"]
    run = measure_fiducials(bare, lambda ph: images[ph.id], photo_ids=["1-02"])
    assert "no photo of camera synthetic has hand-measured fiducials" in run.photos[0].error
    assert "1 photo(s) to review (1-02)" in run.brief()


def test_hand_measurements_win_and_the_command_undoes(synthetic):
    project, truth, images = synthetic
    p = _hand_fiducials_only_on_first(project)
    hand = Measurement("F3", 2000.0, 2000.0, "px", kind="fiducial")  # a deliberately wrong hand measurement
    p.photo("1-03").measurements.append(hand)
    run = measure_fiducials(p, lambda ph: images[ph.id], photo_ids=["1-02", "1-03"])
    r3 = run.photos[1]
    assert r3.kept_manual == ["F3"] and r3.needs_review  # the IO uses the hand mark, whose residual is huge
    before = copy.deepcopy(p.photos)
    cmd = fiducial_commands(p, run)
    cmd.do(p)
    f = p.photo("1-02").fiducials()
    assert len(f) == 8 and all(m.source == "automatic" and m.correlation > 0.75 for m in f)
    assert p.photo("1-03").find("F3", "fiducial") == hand  # not replaced
    assert len(p.photo("1-03").fiducials()) == 8
    # saved and loaded: the source, correlation and sigma survive
    q = loads(dumps(p))
    m = q.photo("1-02").find("F1", "fiducial")
    assert m.automatic and m.correlation == pytest.approx(f[0].correlation) and m.match_sigma_px > 0
    after = copy.deepcopy(p.photos)
    cmd.undo(p)
    assert p.photos == before
    cmd.do(p)
    assert p.photos == after
    # a second run replaces the automatic marks, keeps the hand one
    run2 = measure_fiducials(p, lambda ph: images[ph.id], photo_ids=["1-02"])
    fiducial_commands(p, run2).do(p)
    assert len(p.photo("1-02").fiducials()) == 8


def test_schema_2_migration_marks_old_measurements_manual():
    doc = json.loads((FIXTURES / "project_v1.json").read_text())
    new = migrations.migrate(doc)
    assert new["schema_version"] == migrations.CURRENT_VERSION
    assert all(m["source"] == "manual" for ph in new["photos"] for m in ph["measurements"])
    p2 = load_project(FIXTURES / "project_v2.json")
    auto = [m for ph in p2.photos for m in ph.measurements if m.automatic]
    assert len(auto) == 1 and auto[0].correlation == 0.93 and auto[0].match_sigma_px == 0.03
    bad = json.loads((FIXTURES / "project_v2.json").read_text())
    bad["photos"][0]["measurements"][0]["correlation"] = 1.5
    bad["photos"][0]["measurements"][1]["source"] = "robot"
    from triplet_at.core.project_file import ProjectFileError

    with pytest.raises(ProjectFileError) as err:
        loads(json.dumps(bad))
    assert "correlation" in str(err.value) and "source" in str(err.value)


def test_reduce2_matches_the_box_mean():
    a = np.arange(35, dtype=np.float32).reshape(5, 7)
    r = reduce2(a)
    assert r.shape == (3, 4) and r[0, 0] == pytest.approx(a[:2, :2].mean()) and r[2, 3] == a[4, 6]


def test_cli_fiducials_prints_rms_and_saves(tmp_path, capsys):
    from triplet_at.app.cli.main import main

    p = load_project(SYN / "synthetic-strip.tat")
    for ph in p.photos:
        ph.image = str(SYN / ph.image)
    p.photos = p.photos[:3]
    for ph in p.photos[1:]:
        ph.measurements = [m for m in ph.measurements if m.kind != "fiducial"]
    from triplet_at.core.project_file import save_project

    path = tmp_path / "syn.tat"
    save_project(p, path, keep_backup=False)
    assert main(["fiducials", str(path), "--photos", "1-02", "1-03", "-q"]) == 0
    out = capsys.readouterr().out
    assert "1-02: IO rms" in out and " um, 8/8 found" in out and "0 photo(s) to review" in out
    assert not any(m.automatic for ph in load_project(path).photos for m in ph.measurements)  # no --save
    assert main(["fiducials", str(path), "--photos", "1-02", "--mark", "cross", "--line-mm", "0.12", "--save",
                 "-q"]) == 0
    saved = load_project(path).photo("1-02").fiducials()
    assert len(saved) == 8 and all(m.automatic for m in saved)
    # a photo that is not in the project, one without texture: one line naming it, exit 1
    assert main(["fiducials", str(path), "--photos", "9-99"]) == 1
    assert "no photo 9-99" in capsys.readouterr().err
    from PIL import Image

    Image.fromarray(np.full((2420, 2420), 60, np.uint8)).save(tmp_path / "flat.png")
    q = load_project(path)
    q.photo("1-03").image = str(tmp_path / "flat.png")
    save_project(q, path, keep_backup=False)
    assert main(["fiducials", str(path), "--photos", "1-03", "-q"]) == 1
    assert "1-03: NOT MEASURED: the template" in capsys.readouterr().out


def _marks_with_surroundings(shift, rng):
    """A 600 x 600 px scan (0.05 mm) of 8 identical crosses, each with a bar of its own in its template's
    reach (a film edge, a number), shifted by ``shift`` px; returns the camera, the image and the truth."""
    from scipy import ndimage

    d = 12.0
    fids = {"F1": (-d, d), "F2": (d, d), "F3": (d, -d), "F4": (-d, -d), "F5": (0.0, d), "F6": (d, 0.0),
            "F7": (0.0, -d), "F8": (-d, 0.0)}
    cam = Camera("bars", 100.0, pixel_size_mm=0.05, image_size_px=(600, 600), fiducials_mm=fids)
    mark = draw_template("cross", 0.05, 1.6, line_mm=0.15).image
    n = mark.shape[0] // 2
    img = np.full((600, 600), 40.0)
    truth = {}
    for k, (fid, (x, y)) in enumerate(fids.items()):
        c, r = int(300 + x / 0.05), int(300 - y / 0.05)
        img[r - n:r + n + 1, c - n:c + n + 1] += 180 * mark
        a = np.radians(45 * k + 20)
        for t in range(18, 34):  # a bar of the mark's own surroundings
            bc, br = int(round(c + t * np.cos(a))), int(round(r - t * np.sin(a)))
            img[br - 3:br + 4, bc - 3:bc + 4] = 230.0
        truth[fid] = (c + 0.5 + shift[0], r + 0.5 + shift[1])
    img = ndimage.shift(img, (shift[1], shift[0]), order=3, mode="nearest") + rng.normal(0, 2, img.shape)
    return cam, img, truth


def test_two_hand_fiducials_are_enough_for_all_templates():
    """With two fiducials measured by hand the others are predicted on that photo (the similarity of the two),
    found by a local search and cut from where they are: every mark is found on the other photos, not only
    the two, even when each mark's surroundings differ (their mean matches none of the others)."""
    rng = np.random.default_rng(11)
    cam, img_a, truth_a = _marks_with_surroundings((0.0, 0.0), rng)
    _, img_b, truth_b = _marks_with_surroundings((2.3, -1.6), rng)
    proj = Project(cameras={"bars": cam}, photos=[Photo("a", "bars", image="a"), Photo("b", "bars", image="b")])
    proj.photos[0].measurements = [Measurement(f, *truth_a[f], "px", kind="fiducial") for f in ("F1", "F2")]
    srcs = {"a": ArrayImage(img_a), "b": ArrayImage(img_b)}
    run = measure_fiducials(proj, lambda ph: srcs[ph.id], photo_ids=["b"], config=FiducialConfig(search_radius_mm=1))
    res = run.photos[0]
    assert res.error is None, res.error
    assert res.found == list(cam.fiducials_mm), res.line()
    for fid, (x, y) in truth_b.items():
        assert np.hypot(res.matches[fid].x - x, res.matches[fid].y - y) < 0.1, (fid, res.matches[fid])


def _turned_truth(xy, turns, width, height):
    """Image coordinates after ``np.rot90(image, turns)``: (x, y) -> (y, W - x) per turn."""
    x, y = xy
    for _ in range(turns):
        x, y, width, height = y, width - x, height, width
    return x, y


@pytest.mark.parametrize("turns", [1, 2])
def test_symmetric_layout_scanned_turned_takes_the_rotation_from_its_neighbour(synthetic, turns):
    """Eight alike crosses on a square: every quarter turn of a scan correlates alike, so the marks cannot
    label it. The rotation comes from the neighbouring photo whose hand fiducials tell its own and from
    the image content between the two; F1 is found where the turned scan puts it."""
    project, truth, images = synthetic
    p = _hand_fiducials_only_on_first(project)
    turned = ArrayImage(np.rot90(images["1-02"].level(0), turns))
    srcs = dict(images, **{"1-02": turned})
    run = measure_fiducials(p, lambda ph: srcs[ph.id], photo_ids=["1-02"])
    res = run.photos[0]
    assert res.error is None, res.error
    assert res.quarter_turns == turns and res.rotation_ambiguous and "1-01" in res.rotation_decided_by, res.line()
    assert not res.needs_review, res.line()
    for fid, m in res.matches.items():
        tx, ty = _turned_truth(truth[f"1-02/{fid}"], turns, 2420, 2420)
        assert np.hypot(m.x - tx, m.y - ty) < 0.1, (fid, m)


def test_an_undecidable_rotation_is_listed_for_review(synthetic):
    """The same turned scan with no neighbour to tell its rotation (and a drawn, symmetric cross): the
    photo is listed for review with the reason, not silently labelled."""
    project, truth, images = synthetic
    cam = project.cameras["synthetic"]
    p = Project(cameras={cam.id: cam}, photos=[Photo("1-02", cam.id, image="x")])
    cross = draw_template("cross", 0.1, 3.0, line_mm=0.12, dot_mm=0.5)
    turned = ArrayImage(np.rot90(images["1-02"].level(0), 1))
    run = measure_fiducials(p, lambda ph: turned, templates={cam.id: {f: cross for f in cam.fiducials_mm}})
    res = run.photos[0]
    assert res.rotation_ambiguous and not res.rotation_decided_by
    assert res.needs_review and any("rotation cannot be told" in t for t in res.problems), res.line()
    assert "1-02" in run.brief() and "REVIEW" in res.line()
