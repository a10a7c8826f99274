"""The synthetic strip generator: geometry against its own truth, the paper's counts, variants."""
import time

import numpy as np
import pytest

from triplet_at.core.geometry import project as project_points
from triplet_at.core.model import CONTROL_ROLES
from triplet_at.core.observations import collect
from triplet_at.core.project_file import dumps, loads
from triplet_at.core.synthetic import SyntheticError, calibrated_fiducials, make_strip


def _angle_diff(a, b):
    """|a - b| in degrees, modulo 360."""
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _truth_xy(strip, photo_id, point_id):
    eo = strip.truth_eo[photo_id]
    return project_points(strip.truth_points[point_id], np.array(eo.as_tuple()[:3]),
                          np.radians(eo.as_tuple()[3:]), strip.camera.focal_mm)


def test_noise_free_measurements_reproduce_the_truth():
    s = make_strip(image_sigma_um=0.0)
    obs = collect(s.project)  # through the project's own refinement (mm, principal point subtracted)
    assert obs.n == 84
    for i in range(obs.n):
        ph, pt = obs.key(i)
        np.testing.assert_allclose(obs.xy_mm[i], _truth_xy(s, ph, pt), atol=1e-9)
    for ph in s.project.photos:
        for m in ph.fiducials():
            assert (m.x, m.y) == pytest.approx(s.camera.fiducials_mm[m.point_id], abs=1e-12)


def test_noise_has_the_requested_sigma_and_truth_is_kept():
    s = make_strip(n_photos=200, image_sigma_um=5.0)
    d = np.array([[m.x, m.y] for ph in s.project.photos for m in ph.points()]) - np.array(
        [s.truth_image[(ph.id, m.point_id)] for ph in s.project.photos for m in ph.points()])
    assert abs(d.mean()) < 0.3e-3
    assert d.std() == pytest.approx(5e-3, rel=0.05)
    for (ph, pt), xy in list(s.truth_image.items())[:50]:
        if pt in s.truth_points:
            np.testing.assert_allclose(xy, _truth_xy(s, ph, pt), atol=1e-9)


def test_counts_per_photo_and_columns_on_three_photos():
    s = make_strip(n_photos=12)
    per = [len(p.points()) for p in s.project.photos]
    assert per == [6] + [9] * 10 + [6]
    assert len(s.project.points) == 36
    ids = s.project.photo_ids()
    for k, pid in enumerate(ids):
        for pt in s.columns[pid]:
            on = [i for i, p in enumerate(s.project.photos) if p.find(pt)]
            assert on == [i for i in (k - 1, k, k + 1) if 0 <= i < len(ids)]
    assert all(len(p.fiducials()) == 8 for p in s.project.photos)
    assert set(s.camera.fiducials_mm) == {f"F{i}" for i in range(1, 9)}


def test_triplet_count_table_of_the_paper():
    """Photo 1: 6 images, photo 2: 9, photo 3: 6 -- 21 images, 42 equations (Mikhail 1961)."""
    s = make_strip(n_photos=10)
    photos = s.project.photos
    for k in range(1, len(photos) - 1):
        trip = photos[k - 1:k + 2]
        seen = [{m.point_id for m in p.points()} for p in trip]
        common = {pt for pt in set().union(*seen) if sum(pt in ss for ss in seen) >= 2}
        counts = [len(ss & common) for ss in seen]
        assert counts == [6, 9, 6], (k, counts)
        assert 2 * sum(counts) == 42
        assert all(sum(pt in ss for ss in seen) == 3 for pt in s.columns[photos[k].id])


def test_deterministic_by_seed():
    a = dumps(make_strip(seed=3, n_blunders=2, pixel_size_mm=0.02).project)
    b = dumps(make_strip(seed=3, n_blunders=2, pixel_size_mm=0.02).project)
    c = dumps(make_strip(seed=4, n_blunders=2, pixel_size_mm=0.02).project)
    assert a == b
    assert a != c
    # blunders come from their own stream: the noise does not change with them
    x0 = make_strip(seed=3).project.photos[4].points()
    x1 = make_strip(seed=3, n_blunders=3).project.photos[4].points()
    same = sum((m0.x, m0.y) == (m1.x, m1.y) for m0, m1 in zip(x0, x1))
    assert same >= len(x0) - 3


def test_layout_scale_base_and_terrain():
    s = make_strip(terrain_relief_m=50.0, position_sigma_m=0.0, omega_phi_sigma_deg=0.0, kappa_sigma_deg=0.0)
    assert s.scale == pytest.approx(1500 / 0.152)
    eos = [s.truth_eo[p] for p in s.project.photo_ids()]
    bases = np.diff([e.X0 for e in eos])
    np.testing.assert_allclose(bases, 0.4 * 0.230 * s.scale)
    assert all(e.Z0 == pytest.approx(1700.0) and e.kappa_deg == 0.0 for e in eos)
    z = np.array([v[2] for v in s.truth_points.values()])
    assert z.min() >= 200 - 25 - 1e-9 and z.max() <= 200 + 25 + 1e-9 and z.std() > 3.0
    for pid, xyz in s.truth_points.items():
        assert xyz[2] == pytest.approx(float(s.terrain.height(xyz[0], xyz[1])))
    up, centre, low = (s.truth_points[p] for p in s.columns["1-05"])
    assert up[1] - centre[1] == pytest.approx(0.35 * 0.230 * s.scale)
    assert centre[1] - low[1] == pytest.approx(0.35 * 0.230 * s.scale)
    assert centre[0] == pytest.approx(eos[4].X0)


@pytest.mark.parametrize("heading, kappa", [(0, 0), (-90, 35), (180, 90), (90, 200), (-90, 270), (45, 137)])
def test_heading_and_kappa_variants(heading, kappa):
    s = make_strip(heading_deg=heading, kappa_deg=kappa, image_sigma_um=0.0)
    assert [len(p.points()) for p in s.project.photos] == [6] + [9] * 8 + [6]
    eos = [s.truth_eo[p] for p in s.project.photo_ids()]
    want = (heading + kappa + 180) % 360 - 180
    for e in eos:
        assert _angle_diff(e.kappa_deg, want) < 5.0
        assert -180 < e.kappa_deg <= 180
    flight = np.array([eos[-1].X0 - eos[0].X0, eos[-1].Y0 - eos[0].Y0])
    assert _angle_diff(np.degrees(np.arctan2(flight[1], flight[0])), heading) < 0.5
    # on photo k the next column's centre point lies along the flight, at -kappa_deg in photo axes
    ph = s.project.photos[4]
    nxt = s.columns[s.project.photos[5].id][1]
    m = ph.find(nxt)
    assert _angle_diff(np.degrees(np.arctan2(m.y, m.x)), -kappa) < 4.0
    assert np.hypot(m.x, m.y) == pytest.approx(0.4 * 230, rel=0.05)


def test_block_has_strips_sidelap_ties_and_alternating_directions():
    s = make_strip(n_photos=8, n_strips=3)
    strips = s.project.strips()
    assert [len(st) for st in strips] == [8, 8, 8]
    assert [{p.strip for p in st} for st in strips] == [{0}, {1}, {2}]
    assert all([p.position for p in st] == list(range(8)) for st in strips)
    x0 = [[s.truth_eo[p.id].X0 for p in st] for st in strips]
    assert np.all(np.diff(x0[0]) > 0) and np.all(np.diff(x0[1]) < 0) and np.all(np.diff(x0[2]) > 0)
    for st, want in zip(strips, (0, 180, 0)):
        assert all(_angle_diff(s.truth_eo[p.id].kappa_deg, want) < 5 for p in st)
    y0 = [np.mean([s.truth_eo[p.id].Y0 for p in st]) for st in strips]
    np.testing.assert_allclose(np.diff(y0), 0.7 * 0.230 * s.scale, atol=10)
    # with 30 % sidelap a strip's upper points are the next strip's lower points: seen on 6 photos
    shared = s.columns[strips[0][3].id][0]
    assert s.columns[strips[1][8 - 1 - 3].id][2] == shared
    on = [p for p in s.project.photos if p.find(shared)]
    assert sorted({p.strip for p in on}) == [0, 1] and len(on) == 6
    assert [len(p.points()) for p in s.project.photos] == ([6] + [9] * 6 + [6]) * 3
    same = make_strip(n_photos=8, n_strips=2, alternate_directions=False)
    assert all(np.diff([same.truth_eo[p.id].X0 for p in st]).min() > 0 for st in same.project.strips())


def test_control_variants():
    s = make_strip(n_photos=10, control="ends")
    ids = s.project.photo_ids()
    ends = {pt for pid in ids[:2] + ids[-2:] for pt in s.columns[pid]}
    ctrl = {g.id for g in s.project.control_points()}
    assert ctrl == ends
    for g in s.project.control_points():
        assert g.sigma_m == (0.05, 0.05, 0.1)
        np.testing.assert_allclose([g.X, g.Y, g.Z], s.truth_points[g.id])
    others = set(s.truth_points) - ends
    checks = {g.id for g in s.project.check_points()}
    assert checks <= others and len(checks) == len(others) // 2
    for g in s.project.check_points():
        np.testing.assert_allclose([g.X, g.Y, g.Z], s.truth_points[g.id])
    ties = [g for g in s.project.points.values() if g.role == "tie"]
    assert ties and all(g.X is None and g.Z is None for g in ties)
    for ph in s.project.photos:
        for m in ph.points():
            assert m.kind == {"control": "control", "check": "check", "tie": "tie"}[s.project.point_role(m.point_id)]
    assert len(make_strip(control="all").project.control_points()) == 30
    none = make_strip(control="none").project
    assert not none.control_points() and len(none.check_points()) == 15
    noisy = make_strip(control_noise=True).project
    g = noisy.control_points()[0]
    assert 0 < np.linalg.norm(np.array([g.X, g.Y, g.Z]) - s.truth_points[g.id]) < 1.0
    assert all(g.role in CONTROL_ROLES for g in noisy.control_points())


def test_blunders_are_listed_and_applied():
    clean = make_strip(image_sigma_um=0.0, seed=7)
    s = make_strip(image_sigma_um=0.0, seed=7, n_blunders=6, blunder_um=80.0)
    assert len(s.blunders) == 6 and len({(b[0], b[1], b[2]) for b in s.blunders}) == 6
    hit = {}
    for ph, pt, axis, size in s.blunders:
        assert abs(size) == 80.0 and axis in "xy"
        hit[(ph, pt, axis)] = size
    for ph, ph0 in zip(s.project.photos, clean.project.photos):
        for m, m0 in zip(ph.points(), ph0.points()):
            for axis in "xy":
                d_um = (getattr(m, axis) - getattr(m0, axis)) * 1e3
                assert d_um == pytest.approx(hit.get((ph.id, m.point_id, axis), 0.0), abs=1e-6)


def test_pixel_measurements_with_scan_affine():
    s = make_strip(pixel_size_mm=0.02, image_sigma_um=0.0, seed=2)
    cam = s.camera
    assert cam.pixel_size_mm == 0.02 and cam.image_size_px == (12100, 12100)
    for ph in s.project.photos:
        assert all(m.unit == "px" for m in ph.measurements)
        fid_px = np.array([[m.x, m.y] for m in ph.fiducials()])
        fid_mm = np.array([cam.fiducials_mm[m.point_id] for m in ph.fiducials()])
        assert np.all((fid_px > 0) & (fid_px < 12100))
        # an affine fitted to the fiducials (the interior orientation) maps the points to the truth
        design = np.column_stack([fid_px, np.ones(len(fid_px))])
        coef, *_ = np.linalg.lstsq(design, fid_mm, rcond=None)
        np.testing.assert_allclose(design @ coef, fid_mm, atol=1e-9)
        assert not np.allclose(coef[:2].T, [[0.02, 0], [0, -0.02]], atol=1e-8, rtol=0)  # really distorted
        for m in ph.points():
            xy = np.array([m.x, m.y, 1.0]) @ coef - np.asarray(cam.principal_point_mm)
            np.testing.assert_allclose(xy, _truth_xy(s, ph.id, m.point_id), atol=1e-9)
    # without fiducials the fiducial frame is the pixel grid (what core.refinement then assumes)
    nf = make_strip(pixel_size_mm=0.02, image_sigma_um=0.0, with_fiducials=False)
    obs = collect(nf.project)
    for i in range(obs.n):
        np.testing.assert_allclose(obs.xy_mm[i], _truth_xy(nf, *obs.key(i)), atol=1e-9)


def test_extra_points_between_columns():
    s = make_strip(extra_points=True)
    extras = [p for p in s.truth_points if p[-1] in "ab"]
    assert len(extras) == 18
    for pt in extras:
        assert sum(1 for p in s.project.photos if p.find(pt)) == 2


def test_round_trip_through_the_project_file():
    s = make_strip(n_strips=2, pixel_size_mm=0.05, n_blunders=2, with_approximations=True)
    back = loads(dumps(s.project))
    assert dumps(back) == dumps(s.project)
    assert back.photos[3].approx_eo is not None


def test_fiducials_lie_in_the_margin():
    f = calibrated_fiducials(230.0)
    assert len(f) == 8
    for x, y in f.values():
        assert max(abs(x), abs(y)) > 115.0 and max(abs(x), abs(y)) < 121.0


def test_bad_parameters_are_named():
    with pytest.raises(SyntheticError, match="overlap"):
        make_strip(overlap=1.2)
    with pytest.raises(SyntheticError, match="control"):
        make_strip(control="some")
    with pytest.raises(SyntheticError, match="n_photos"):
        make_strip(n_photos=1)
    with pytest.raises(SyntheticError, match="n_blunders"):
        make_strip(n_photos=2, n_blunders=1000)


def test_a_thousand_photo_strip_is_fast():
    make_strip(n_photos=20)
    t = time.perf_counter()
    s = make_strip(n_photos=1000)
    dt = time.perf_counter() - t
    print(f"1000-photo strip: {dt * 1e3:.0f} ms")
    assert len(s.project.photos) == 1000 and sum(len(p.points()) for p in s.project.photos) == 3 * 3 * 1000 - 6
    assert dt < 1.0


# --------------------------------------------------------------------------- rendered photos
from pathlib import Path  # noqa: E402

from triplet_at.core.synthetic import (GRAY_BLACK, GRAY_MARGIN, SAMPLE_PARAMETERS, ground_texture, render_photo,  # noqa: E402
                            sample_strip)

SAMPLE_DIR = Path(__file__).resolve().parents[2] / "resources" / "synthetic"


def _centroid(img, col0, row0, centre_px, radius_px, floor):
    """Intensity-weighted centroid (px, model convention) of ``img`` (window at col0, row0) near centre_px."""
    rows, cols = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    c = cols + col0 + 0.5
    r = rows + row0 + 0.5
    w = np.clip(img.astype(float) - floor, 0, None) * (np.hypot(c - centre_px[0], r - centre_px[1]) <= radius_px)
    return np.array([(w * c).sum() / w.sum(), (w * r).sum() / w.sum()])


def _window(xy, half):
    c, r = int(round(xy[0])), int(round(xy[1]))
    return c - half, r - half, c + half + 1, r + half + 1


@pytest.fixture(scope="module")
def rendered_strip():
    return make_strip(n_photos=4, seed=5, pixel_size_mm=0.1)


def test_target_centroids_land_on_the_projected_truth(rendered_strip):
    s = rendered_strip
    disc_px = 2.5 / (s.scale * 1e-3) / 0.1  # 5 m disc: ~2.5 px radius
    ring_px = 5.0 / (s.scale * 1e-3) / 0.1
    errors = []
    for ph in s.project.photos:
        for m in ph.points():
            truth = s.truth_image[(ph.id, m.point_id)]
            region = _window(truth, 9)
            img = render_photo(s, ph.id, region=region)
            got = _centroid(img, region[0], region[1], truth, (disc_px + ring_px) / 2, GRAY_BLACK)
            errors.append(np.hypot(*(got - truth)))
    errors = np.array(errors)
    print(f"target centroid error: max {errors.max():.3f} px, rms {np.sqrt(np.mean(errors ** 2)):.3f} px")
    assert len(errors) == 30 and errors.max() < 0.3


def test_fiducial_centroids_land_on_the_calibration(rendered_strip):
    s = rendered_strip
    errors = []
    for ph in s.project.photos[:2]:
        for f in s.camera.fiducials_mm:
            truth = s.truth_image[(ph.id, f)]
            region = _window(truth, 20)
            img = render_photo(s, ph.id, region=region)
            got = _centroid(img, region[0], region[1], truth, 19.0, GRAY_MARGIN)
            errors.append(np.hypot(*(got - truth)))
    print(f"fiducial centroid error: max {max(errors):.3f} px")
    assert max(errors) < 0.3


def test_region_equals_the_same_part_of_the_whole_and_timing():
    s = make_strip(n_photos=3, seed=5, pixel_size_mm=0.2)
    pid = s.project.photos[1].id
    t = time.perf_counter()
    whole = render_photo(s, pid, chunk_rows=97)
    dt = time.perf_counter() - t
    print(f"rendered {whole.shape[1]} x {whole.shape[0]} px in {dt:.2f} s")
    assert whole.shape == (1210, 1210) and whole.dtype == np.uint8
    part = render_photo(s, pid, region=(500, 550, 564, 630))
    np.testing.assert_array_equal(part, whole[550:630, 500:564])
    # the film margin is black except for the fiducials; the picture has texture
    assert whole[:4, 300:500].max() <= GRAY_MARGIN + 1 and whole[30:100, 2:20].max() <= GRAY_MARGIN + 1
    pic = whole[150:1050, 150:1050].astype(float)
    assert pic.std() > 25 and np.abs(np.diff(pic, axis=1)).mean() > 3
    rgb = render_photo(s, pid, color=True, region=(500, 550, 564, 630))
    assert rgb.shape == (80, 64, 3)


def test_texture_is_a_function_of_the_ground_only():
    X = np.linspace(10000, 12000, 500)
    Y = np.full_like(X, 20500.0)
    a = ground_texture(X, Y, seed=5)
    b = ground_texture(X[::-1], Y, seed=5)[::-1]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ground_texture(X[100:300], Y[100:300], seed=5), a[100:300])
    assert not np.array_equal(a, ground_texture(X, Y, seed=6))


def test_mm_strip_renders_with_a_chosen_pixel():
    s = make_strip(n_photos=3, seed=1)
    img = render_photo(s, "1-2", pixel_size_mm=0.25, region=(0, 0, 40, 40))
    assert img.shape == (40, 40)
    with pytest.raises(SyntheticError, match="empty region"):
        render_photo(s, "1-2", region=(5000, 5000, 6000, 6000))


# --------------------------------------------------------------------------- the bundled sample
@pytest.mark.skipif(not (SAMPLE_DIR / "synthetic-strip.tat").exists(), reason="sample not generated")
def test_bundled_sample_matches_its_truth_and_images():
    import json

    from PIL import Image

    from triplet_at.core.project_file import load_project

    project = load_project(SAMPLE_DIR / "synthetic-strip.tat")
    truth = json.loads((SAMPLE_DIR / "truth.json").read_text())
    strip = sample_strip()
    assert len(project.photos) == 10 and SAMPLE_PARAMETERS["n_photos"] == 10
    assert [len(p.points()) for p in project.photos] == [6] + [9] * 8 + [6]
    assert dumps(project).count('"unit": "px"') == sum(len(p.measurements) for p in project.photos)
    for pid, eo in truth["photos"].items():
        assert eo["X0"] == pytest.approx(strip.truth_eo[pid].X0) and eo["kappa_deg"] == pytest.approx(
            strip.truth_eo[pid].kappa_deg)
    size = sum(f.stat().st_size for f in SAMPLE_DIR.rglob("*") if f.is_file())
    assert size < 15e6
    # the JPEG images show every measured target at its true position (5 um noise aside)
    disc_px = 2.5 / (strip.scale * 1e-3) / 0.1
    ring_px = 5.0 / (strip.scale * 1e-3) / 0.1
    worst = 0.0
    for ph in project.photos[::3]:
        img = np.asarray(Image.open(SAMPLE_DIR / ph.image))
        assert img.shape == (2420, 2420)
        for m in ph.points():
            t = np.array(truth["images"][f"{ph.id}/{m.point_id}"])
            c0, r0, c1, r1 = _window(t, 9)
            got = _centroid(img[r0:r1, c0:c1], c0, r0, t, (disc_px + ring_px) / 2, GRAY_BLACK + 10)
            worst = max(worst, float(np.hypot(*(got - t))))
            blunder = any(b["photo"] == ph.id and b["point"] == m.point_id for b in truth["blunders"])
            if not blunder:  # the stored measurement: truth + 5 um (0.05 px) noise
                assert np.hypot(m.x - t[0], m.y - t[1]) < 0.3
    print(f"sample JPEG target centroid error: max {worst:.3f} px")
    assert worst < 0.3
