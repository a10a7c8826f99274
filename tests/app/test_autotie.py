"""Automatic tie points (core.auto.ties) on the rendered synthetic strip, against the truth; bad input."""
import copy
from pathlib import Path

import numpy as np
import pytest

from triplet_at.core.auto.fiducials import AutoError
from triplet_at.core.auto.images import ArrayImage
from triplet_at.core.auto.ties import TieConfig, find_tie_points, tie_commands
from triplet_at.core.project_file import dumps, load_project, loads

ROOT = Path(__file__).resolve().parents[2]
SYN = ROOT / "resources" / "synthetic"
TRIPLET = ["1-04", "1-05", "1-06"]


@pytest.fixture(scope="module")
def synthetic():
    project = load_project(SYN / "synthetic-strip.tat")
    images = {p: ArrayImage.from_file(SYN / f"images/{p}.jpg") for p in TRIPLET + ["1-08"]}
    return project, images


@pytest.fixture(scope="module")
def triplet_run(synthetic):
    project, images = synthetic
    cfg = TieConfig(features_per_photo=3000)
    return find_tie_points(project, lambda ph: images[ph.id], cfg, photo_ids=TRIPLET)


def _truth_errors(run):
    import sys

    sys.path.insert(0, str(ROOT))
    from benchmarks.bench_auto import tie_truth_errors
    from triplet_at.core.synthetic import sample_strip

    return tie_truth_errors(run, sample_strip())


def test_tie_points_match_the_truth_and_cover_the_von_gruber_areas(triplet_run):
    run = triplet_run
    assert not run.problems and not run.cancelled
    e = _truth_errors(run)
    d = np.hypot(e[:, 0], e[:, 1])
    assert len(d) >= 40
    assert np.sqrt((d ** 2).mean()) < 0.2 and d.max() < 1.0, f"rms {np.sqrt((d ** 2).mean()):.3f} max {d.max():.3f}"
    # the triple overlap (60 % forward overlap: the middle third of 1-05) is one column of von Gruber areas,
    # each filled with 5 three-ray points; the rest of 1-05's areas take two-ray points
    mid = [t for t in run.points if "1-05" in t.rays]
    three = [t for t in mid if t.n_rays == 3]
    assert len(three) >= 12
    cells = {}
    for t in mid:
        x, y = t.rays["1-05"]
        c = (min(2, int(x / 2420 * 3)), min(2, int(y / 2420 * 3)))
        cells[c] = cells.get(c, 0) + 1
    assert len(cells) == 9 and max(cells.values()) <= 5 * 3  # a point counts in the areas of all its photos
    assert all(t.min_correlation >= 0.8 for t in run.points)
    assert all(0 < s < 0.5 for t in run.points for s in t.sigma_px.values())


def test_no_point_twice(triplet_run):
    """SIFT gives a keypoint with two orientations twice at one place: chained as one feature, so no two
    automatic points share a ray (a duplicate would count twice in the adjustment)."""
    rays = [(pid, round(x, 3), round(y, 3)) for t in triplet_run.points for pid, (x, y) in t.rays.items()]
    assert len(rays) == len(set(rays))


def test_density_options(synthetic):
    project, images = synthetic
    cfg = TieConfig(features_per_photo=3000, per_area=1, max_per_photo=6, detect_max_px=1300)  # level 1: quick
    run = find_tie_points(project, lambda ph: images[ph.id], cfg, photo_ids=TRIPLET)
    per = run.per_photo()
    assert max(per.values()) <= 6 and min(per.values()) >= 3


def test_commands_add_automatic_points_undoably(synthetic, triplet_run):
    project, _ = synthetic
    p = project.copy()
    before = copy.deepcopy(p.photos)
    cmd = tie_commands(p, triplet_run)
    cmd.do(p)
    auto = [m for _, m in p.iter_measurements() if m.automatic]
    assert len(auto) == sum(t.n_rays for t in triplet_run.points)
    assert all(m.kind == "tie" and 0.8 <= m.correlation <= 1 for m in auto)
    assert not set(t.point_id for t in triplet_run.points) & set(project.points)  # new ids
    q = loads(dumps(p))
    assert sum(1 for _, m in q.iter_measurements() if m.automatic) == len(auto)
    after = copy.deepcopy(p.photos)
    cmd.undo(p)
    assert p.photos == before
    cmd.do(p)
    assert p.photos == after


def test_bad_input_names_the_photo(synthetic):
    project, images = synthetic
    flat = ArrayImage(np.full((2420, 2420), 90.0))
    cfg = TieConfig(features_per_photo=2000, detect_max_px=1300)  # level 1: quick
    run = find_tie_points(project, lambda ph: flat if ph.id == "1-05" else images[ph.id], cfg,
                          photo_ids=["1-04", "1-05"])
    assert any("photo 1-05" in p and "without texture" in p for p in run.problems), run.problems
    assert any("photos 1-04 and 1-05" in p for p in run.problems)
    # photos out of order: 1-08 listed next to 1-04 (no overlap)
    q = project.copy()
    q.photo("1-08").position = q.photo("1-04").position + 0.5
    q.sort_photos()
    run = find_tie_points(q, lambda ph: images[ph.id], cfg, photo_ids=["1-04", "1-08", "1-05"])
    assert any("photos 1-04 and 1-08" in p and "out of order" in p for p in run.problems), run.problems
    # a photo without an image file
    r = project.copy()
    r.photo("1-05").image = None
    run = find_tie_points(r, lambda ph: images[ph.id], cfg, photo_ids=["1-04", "1-05", "1-06"])
    assert "photo 1-05: no image file" in run.problems
    with pytest.raises(AutoError, match="at least two photos"):
        find_tie_points(project, lambda ph: images[ph.id], cfg, photo_ids=["1-04"])


def _two_photo_project(tmp_path):
    """The synthetic strip's photos 1-01 and 1-02 with their images, saved as tmp_path/two.tat."""
    from triplet_at.core.project_file import save_project

    p = load_project(SYN / "synthetic-strip.tat")
    p.photos = [ph for ph in p.photos if ph.id in ("1-01", "1-02")]
    for ph in p.photos:
        ph.image = str(SYN / ph.image)
    path = tmp_path / "two.tat"
    save_project(p, path, keep_backup=False)
    return path


def test_cli_autotie_progress_and_save(tmp_path, capsys):
    from triplet_at.app.cli.main import main

    path = _two_photo_project(tmp_path)
    assert main(["autotie", str(path), "--per-area", "2", "--max-per-photo", "12", "--save"]) == 0
    cap = capsys.readouterr()
    assert "[1/4] features of 1-01" in cap.err and "tie points done" in cap.err  # the progress line
    assert "automatic tie points:" in cap.out and "saved" in cap.out
    q = load_project(path)
    auto = [m for _, m in q.iter_measurements() if m.automatic]
    assert 6 <= len(auto) // 2 <= 12 and all(m.correlation >= 0.8 for m in auto)


def test_ties_between_neighbouring_strips_flown_the_other_way():
    """A 2 x 3 block (the second strip flown the opposite way: its photos turned 180 degrees): points
    join the strips and their rays on the turned photos match the truth."""
    from triplet_at.core.auto.images import ArrayImage
    from triplet_at.core.synthetic import make_strip, render_photo

    strip = make_strip(n_photos=3, n_strips=2, seed=4, pixel_size_mm=0.2)
    project = strip.project
    images = {p.id: ArrayImage(render_photo(strip, p.id)) for p in project.photos}
    for p in project.photos:
        p.image = p.id
    run = find_tie_points(project, lambda ph: images[ph.id], TieConfig(features_per_photo=3000, half_size_px=10))
    assert not run.problems, run.problems
    strip_of = {p.id: p.strip for p in project.photos}
    joining = [t for t in run.points if len({strip_of[p] for p in t.rays}) == 2]
    assert len(joining) >= 10, run.brief()
    import sys

    sys.path.insert(0, str(ROOT))
    from benchmarks.bench_auto import tie_truth_errors

    class Joining:
        points = joining

    e = tie_truth_errors(Joining, strip)
    d = np.hypot(e[:, 0], e[:, 1])
    assert np.sqrt((d ** 2).mean()) < 0.2 and d.max() < 1.0, f"rms {np.sqrt((d ** 2).mean()):.3f} max {d.max():.3f}"


def _blobs(shape, rng, n=10):
    """A grey image of Gaussian blobs at known sub-pixel centres (core.model convention)."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    img = np.full(shape, 60.0)
    truth = []
    for i in range(n):
        for j in range(n):
            cx, cy = (i + 0.5) * w / n + rng.uniform(-1, 1), (j + 0.5) * h / n + rng.uniform(-1, 1)
            s = rng.uniform(2.5, 4.0)
            img += 150 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s * s))
            truth.append((cx, cy))
    return img, np.array(truth)


@pytest.mark.parametrize("level", [0, 1])
def test_sift_features_have_no_quarter_pixel_bias(level):
    """OpenCV's SIFT doubles the image for its first octave; without the precise upscale its keypoints lie
    +0.25 px (of the detection level) off in x and y, and every automatic point (its reference ray) with
    them. The features, brought to level-0 coordinates, must be unbiased at every detection level."""
    from triplet_at.core.auto.ties import TieConfig, _detect, detection_to_full

    img, truth = _blobs((1200, 1200), np.random.default_rng(3))
    src = ArrayImage(img)
    level_img = src.level(level)
    xy, _, _ = _detect(level_img, np.full(level_img.shape, 255, np.uint8), TieConfig())
    full = detection_to_full(xy, level)
    d = full[:, None, :] - truth[None]
    e = full - truth[np.argmin((d ** 2).sum(-1), axis=1)]
    e = e[np.hypot(e[:, 0], e[:, 1]) < 1.5 * 2 ** level]
    assert len(e) >= 80
    assert np.all(np.abs(np.median(e, axis=0)) < 0.02), np.median(e, axis=0)


def test_one_place_is_one_point(synthetic, triplet_run):
    """Features of other scales or neighbouring pixels that least-squares matching brings onto one place are
    one point (no two automatic points within half a pixel on a photo); a second run adds nothing where the
    first run's points are, nor where a hand measurement is."""
    from triplet_at.core.auto.ties import TiePoint, merge_duplicate_points

    rays = [(pid, x, y) for t in triplet_run.points for pid, (x, y) in t.rays.items()]
    for i, (p, x, y) in enumerate(rays):
        for q, u, v in rays[i + 1:]:
            assert p != q or np.hypot(x - u, y - v) > 0.5, (p, x, y, u, v)
    a = TiePoint("A1", "b", {"a": (10.0, 10.0), "b": (20.0, 20.0)}, {"a": 0.9, "b": 0.9}, {"a": 0.05})
    b = TiePoint("A2", "b", {"b": (20.2, 20.1), "c": (30.0, 30.0)}, {"b": 0.95, "c": 0.95}, {"c": 0.04})
    c = TiePoint("A3", "b", {"a": (50.0, 10.0), "b": (60.0, 20.0)}, {"a": 0.9, "b": 0.9}, {"a": 0.05})
    merged = merge_duplicate_points([a, b, c], 0.5)
    assert [t.point_id for t in merged] == ["A1", "A3"]
    assert merged[0].rays == {"a": (10.0, 10.0), "b": (20.2, 20.1), "c": (30.0, 30.0)}
    project, images = synthetic
    p = project.copy()
    tie_commands(p, triplet_run).do(p)
    pair = TRIPLET[:2]
    again = find_tie_points(p, lambda ph: images[ph.id], TieConfig(features_per_photo=3000), photo_ids=pair)
    assert again.already_measured >= sum(1 for t in triplet_run.points if set(pair) <= set(t.rays)) // 2
    old = [(ph.id, m.x, m.y) for ph in p.photos for m in ph.measurements if m.kind != "fiducial"]
    for t in again.points:
        for pid, (x, y) in t.rays.items():
            assert all(q != pid or np.hypot(x - u, y - v) > 1.0 for q, u, v in old), (t.point_id, pid)


def test_cli_autotie_save_refuses_a_file_edited_while_measuring(tmp_path, capsys, monkeypatch):
    """autotie --save stores like solve --save: if another program changed the project's data while the
    photos were being matched, nothing is written and the other program's edit is kept."""
    import triplet_at.core.auto.ties as ties
    from triplet_at.app.cli.main import main
    from triplet_at.core.project_file import save_project

    path = _two_photo_project(tmp_path)
    before = load_project(path).photos[0].measurements[0].x
    real = ties.find_tie_points

    def edited_meanwhile(*args, **kwargs):
        run = real(*args, **kwargs)
        other = load_project(path)
        other.photos[0].measurements[0].x += 0.5  # the operator's edit, saved by the GUI meanwhile
        save_project(other, path, keep_backup=False)
        return run

    monkeypatch.setattr(ties, "find_tie_points", edited_meanwhile)
    assert main(["autotie", str(path), "--per-area", "2", "--max-per-photo", "12", "--save"]) == 1
    errors = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("triplet-at: error")]
    assert len(errors) == 1 and "changed on disk while the photos were being measured" in errors[0]
    q = load_project(path)
    assert not [m for _, m in q.iter_measurements() if m.automatic]
    assert q.photos[0].measurements[0].x == pytest.approx(before + 0.5)
