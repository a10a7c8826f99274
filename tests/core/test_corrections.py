"""Image-coordinate corrections (core.corrections) and their place in refine_photo.

Hand values use the Calgary camera (f = 153.358 mm; K0 = 0.8878e-4, K1 = -0.1528e-7,
K2 = 0.5256e-12 -- the terms of r^0, r^2, r^4 in dx = x (K0 + K1 r^2 + K2 r^4),
i.e. ``Distortion(k0, k1, k2)``; P1 = 0.1346e-6, P2 = 0.1224e-7; H = 1860 m, h = 1100 m).

What the published Calgary refined coordinates tell: their points were re-measured
(quarter-pixel comparator readings) after ``image_2?_obs.txt`` was made, so only
photo 27's x of point 100 is the same reading. But taken back through our inverse
chain with the csv fiducials, *every* published refined x lands on the comparator's
quarter-pixel grid to 0.05 um exactly when lens radial + decentering + refraction
(and no earth curvature) are applied -- any other combination scatters over the grid.
The published y values are on no grid (read otherwise) and cannot be checked this way.
"""
from __future__ import annotations

import time
from itertools import product

import numpy as np
import pytest

from triplet_at.core.corrections import (correct_photo_coordinates, decentering_correction, distort_photo_coordinates,
                              earth_curvature_correction, radial_distortion_correction, radial_table_correction,
                              refraction_coefficient, refraction_correction)
from triplet_at.core.interior import interior_orientation
from triplet_at.core.model import Camera, Distortion, ExteriorOrientation, Measurement, Photo, Project
from triplet_at.core.refinement import RefinementError, predict_pixels, refine_photo
from test_interior import DATA, calgary_camera, calgary_photo

CALGARY = Distortion(k0=0.8878e-4, k1=-0.1528e-7, k2=0.5256e-12, p1=0.1346e-6, p2=0.1224e-7)
F = 153.358


def test_radial_polynomial_hand_value_and_sign():
    # r = 100: K0 + K1 r^2 + K2 r^4 = 8.878e-5 - 1.528e-4 + 5.256e-5 = -1.146e-5 -> distortion -1.146 um (inwards)
    c = radial_distortion_correction(np.array([[100.0, 0.0], [0.0, -100.0]]), CALGARY)
    np.testing.assert_allclose(c * 1e3, [[1.146, 0.0], [0.0, -1.146]], atol=1e-9)
    assert radial_distortion_correction(np.zeros((1, 2)), CALGARY).tolist() == [[0.0, 0.0]]
    # a pure r^3 term: dr = k1 r^3 = 1e-8 * 1e6 = 0.01 mm outwards -> correction inwards
    c = radial_distortion_correction(np.array([[60.0, 80.0]]), Distortion(k1=1e-8))
    np.testing.assert_allclose(c, [[-0.006, -0.008]], atol=1e-15)


def test_decentering_hand_value():
    # (100, 50): r^2 = 12500; dx = P1 (r^2 + 2x^2) + 2 P2 x y = 4.3745e-3 + 1.224e-4 mm
    #                         dy = P2 (r^2 + 2y^2) + 2 P1 x y = 2.142e-4 + 1.346e-3 mm
    c = decentering_correction(np.array([[100.0, 50.0]]), CALGARY)
    np.testing.assert_allclose(c * 1e3, [[-4.4969, -1.5602]], atol=1e-9)


def test_radial_table_interpolation_and_extension():
    table = [(50.0, 2.0), (100.0, -3.0)]  # (r_mm, dr_um); dr(0) = 0 implied
    xy = np.array([[25.0, 0.0], [0.0, 75.0], [-120.0, 0.0], [0.0, 0.0]])
    c = radial_table_correction(xy, table) * 1e3  # um
    # r 25: dr 1 um -> -1 along +x; r 75: dr -0.5 -> +0.5 along +y; r 120: -3 - 0.1*20 = -5 -> +5 along -x
    np.testing.assert_allclose(c, [[-1.0, 0.0], [0.0, 0.5], [-5.0, 0.0], [0.0, 0.0]], atol=1e-12)


def test_refraction_coefficient_and_correction_hand_values():
    # 2410 H/(H^2 - 6H + 250) = 18.50024, 2410 h^2/((h^2 - 6h + 250) H) = 6.40937 (H = 1.86, h = 1.1 km)
    k = refraction_coefficient(1860.0, 1100.0)
    assert k == pytest.approx(12.09087e-6, abs=1e-11)
    # r = 100 mm: dr = K (r + r^3/f^2) = 12.09087e-6 * 142.5198 = 1.72318 um, inwards
    c = refraction_correction(np.array([[0.0, 100.0], [-60.0, 80.0]]), F, k) * 1e3
    np.testing.assert_allclose(c, [[0.0, -1.72318], [0.6 * 1.72318, -0.8 * 1.72318]], atol=2e-5)
    assert refraction_coefficient(1000.0, 0.0) == pytest.approx(2410 / 245 * 1e-6)  # h = 0: the first term alone
    with pytest.raises(ValueError, match="not above"):
        refraction_coefficient(500.0, 600.0)


def test_earth_curvature_matches_the_ground_drop():
    """Image shift of a ground point lowered by D^2 / 2R, seen from H' above the terrain."""
    r, hp, radius = 100.0, 760.0, 6_371_000.0
    d_ground = r * hp / F  # m, horizontal distance from the nadir
    drop = d_ground ** 2 / (2 * radius)
    expected_mm = r * drop / hp  # the image moves inwards by this much; the correction is outwards
    c = earth_curvature_correction(np.array([[r, 0.0]]), F, hp)
    assert c[0, 0] == pytest.approx(expected_mm, rel=1e-12) and c[0, 0] > 0
    assert expected_mm * 1e3 == pytest.approx(2.536, abs=0.001)


def calgary_project(refraction=True, curvature=False) -> tuple[Project, Camera]:
    cam = calgary_camera()
    cam.distortion = Distortion(**vars(CALGARY))
    project = Project(cameras={"rc": cam}, photos=[calgary_photo("27"), calgary_photo("28")])
    s = project.settings
    s.io_model, s.apply_refraction, s.apply_earth_curvature = "affine", refraction, curvature
    s.terrain_height_m, s.flying_height_m = 1100.0, 1860.0
    return project, cam


def published_refined() -> tuple[list[str], np.ndarray]:
    ids = [f"t{i}" for i in range(6)] + ["200", "202", "105"] + ["100", "201", "102", "104", "203"]
    rows = [np.loadtxt(DATA / f"{k}_refined_mm.txt", delimiter=",") for k in ("tie_points", "control_points", "check_points")]
    return ids, np.vstack(rows)


def implied_comparator_columns(project, cam, refraction, curvature, lens=True):
    """Published refined coordinates taken back to comparator pixels through our inverse chain."""
    s = project.settings
    s.apply_refraction, s.apply_earth_curvature = refraction, curvature
    if not lens:
        cam.distortion = Distortion()
    _, ref = published_refined()
    cols = []
    for k, photo in enumerate(project.photos):
        io = interior_orientation(cam, photo, "affine")
        xy = distort_photo_coordinates(project, cam, ref[:, 2 * k:2 * k + 2], photo) + np.array(cam.principal_point_mm)
        cols.append(io.inverse(xy)[:, 0])
    return np.concatenate(cols)


def quarter_grid_offset(cols):
    q = cols * 4.0
    return np.abs(q - np.round(q))  # in quarter pixels


def test_published_refined_x_lie_on_the_quarter_pixel_grid_with_the_classic_corrections():
    project, cam = calgary_project()
    off = quarter_grid_offset(implied_comparator_columns(project, cam, refraction=True, curvature=False))
    assert len(off) == 28 and off.max() < 0.02  # 0.005 px = 0.06 um
    for lens, refr, curv in product([True, False], [True, False], [False, True]):
        if (lens, refr, curv) == (True, True, False):
            continue
        project, cam = calgary_project()
        other = quarter_grid_offset(implied_comparator_columns(project, cam, refr, curv, lens))
        assert other.max() > 0.3, (lens, refr, curv)  # no grid: these are not the corrections used


def test_point_100_on_photo_27_reproduces_published_refined_x():
    project, cam = calgary_project()
    refined = refine_photo(project, project.photos[0])
    i = [m.point_id for m in refined.measurements].index("100")
    ids, ref = published_refined()
    assert refined.xy_mm[i, 0] == pytest.approx(ref[ids.index("100"), 0], abs=1e-5)  # -9.43308 mm
    # its y was re-read (1.46 px away) so it only agrees to the reading
    assert refined.xy_mm[i, 1] == pytest.approx(ref[ids.index("100"), 1], abs=0.02)


def test_refine_photo_applies_the_switches():
    project, cam = calgary_project(refraction=False)
    photo = project.photos[0]
    base = refine_photo(project, photo).xy_mm
    project.settings.apply_refraction = True
    with_refr = refine_photo(project, photo).xy_mm
    np.testing.assert_allclose(with_refr - base, refraction_correction(base, F, refraction_coefficient(1860, 1100)), atol=1e-6)
    project.settings.apply_earth_curvature = True
    with_both = refine_photo(project, photo).xy_mm
    np.testing.assert_allclose(with_both - with_refr, earth_curvature_correction(base, F, 760.0), atol=1e-6)
    # the photo's approximate Z0 wins over settings.flying_height_m
    photo.approx_eo = ExteriorOrientation(0.0, 0.0, 2100.0)
    higher = refine_photo(project, photo).xy_mm
    assert np.abs(higher - with_both).max() > 1e-4


def test_missing_heights_are_named():
    project, _ = calgary_project(refraction=True)
    project.settings.terrain_height_m = None
    with pytest.raises(RefinementError, match="photo 27: .*terrain_height_m"):
        refine_photo(project, project.photos[0])
    project.settings.terrain_height_m, project.settings.flying_height_m = 1100.0, None
    with pytest.raises(RefinementError, match="photo 27: .*flying height"):
        refine_photo(project, project.photos[0])
    project.settings.flying_height_m = 900.0
    with pytest.raises(RefinementError, match="photo 27: flying height 900 m is not above"):
        refine_photo(project, project.photos[0])


def test_distort_inverts_correct():
    project, cam = calgary_project(refraction=True, curvature=True)
    cam.distortion.radial_table = [(40.0, 3.0), (80.0, 5.0), (120.0, -4.0)]
    xy = np.random.default_rng(3).uniform(-115, 115, (200, 2))
    back = correct_photo_coordinates(project, cam, distort_photo_coordinates(project, cam, xy, project.photos[0]), project.photos[0])
    np.testing.assert_allclose(back, xy, atol=1e-11)
    px = predict_pixels(project, project.photos[0], refine_photo(project, project.photos[0]).xy_mm)
    np.testing.assert_allclose(px, [[m.x, m.y] for m in project.photos[0].points()], atol=1e-6)


def test_refining_1000_photos_is_fast():
    """The solvers refine every photo: 1000 photos of 8 fiducials and 20 points, all corrections on."""
    project, cam = calgary_project(refraction=True, curvature=True)
    cam.distortion.radial_table = [(40.0, 3.0), (80.0, 5.0), (120.0, -4.0)]
    template = project.photos[0]
    rng = np.random.default_rng(0)
    photos = []
    for i in range(1000):
        ms = [Measurement(m.point_id, m.x + rng.normal(0, 0.3), m.y, "px", kind="fiducial") for m in template.fiducials()]
        ms += [Measurement(f"p{j}", rng.uniform(800, 19000), rng.uniform(1000, 19000), "px") for j in range(20)]
        photos.append(Photo(f"ph{i}", "rc", measurements=ms))
    project.photos = photos
    from triplet_at.core import refinement

    def timed(clear):
        if clear:
            refinement._IO_CACHE.clear()
        t0 = time.process_time()  # CPU time: robust against other jobs on a shared machine
        for p in photos:
            refine_photo(project, p)
        return time.process_time() - t0

    cold = min(timed(True) for _ in range(3))  # every interior orientation fitted
    warm = min(timed(False) for _ in range(3))  # interior orientations reused (later solves, GUI)
    print(f"refine_photo: 1000 photos in {cold * 1e3:.1f} ms CPU (first), {warm * 1e3:.1f} ms (interior orientations cached)")
    assert cold < 0.3 and warm < 0.2  # generous bounds for CI; measured 90-100 and 42 ms on the loaded 2-core development machine


def test_fused_corrections_equal_the_sum_of_the_single_ones():
    from triplet_at.core.corrections import photo_corrections

    project, cam = calgary_project(refraction=True, curvature=True)
    cam.distortion.k3 = 3e-17
    cam.distortion.radial_table = [(40.0, 3.0), (80.0, 5.0), (120.0, -4.0)]
    xy = np.random.default_rng(5).uniform(-115, 115, (50, 2))
    k = refraction_coefficient(1860.0, 1100.0)
    expected = (radial_distortion_correction(xy, cam.distortion) + radial_table_correction(xy, cam.distortion.radial_table)
                + decentering_correction(xy, cam.distortion) + refraction_correction(xy, F, k)
                + earth_curvature_correction(xy, F, 760.0))
    np.testing.assert_allclose(photo_corrections(project, cam, xy), expected, rtol=0, atol=1e-15)
    project.settings.apply_refraction = project.settings.apply_earth_curvature = False
    cam.distortion = Distortion()
    assert not photo_corrections(project, cam, xy).any()


def test_refining_photos_together_equals_photo_by_photo():
    """refine_photos (one pass over the rows of a camera and flying height, as collect uses it) gives the
    values, interior orientations and warnings of refine_photo photo by photo: two cameras (one without
    fiducials, its principal point off the centre), pixels and mm mixed, photos at different heights, a
    photo without points and one without measured fiducials."""
    import dataclasses

    from triplet_at.core.refinement import refine_photos

    project, cam = calgary_project(refraction=True, curvature=True)
    cam.distortion.radial_table = [(40.0, 3.0), (80.0, 5.0), (120.0, -4.0)]
    cam.pixel_size_mm = 0.012  # for its photo without measured fiducials (a warning)
    other = dataclasses.replace(calgary_camera(), id="px", fiducials_mm={}, pixel_size_mm=0.012,
                                principal_point_mm=(0.02, -0.015), distortion=Distortion(k1=1e-8, p1=2e-7))
    project.cameras["px"] = other
    template = project.photos[0]
    rng = np.random.default_rng(4)
    photos = []
    for i in range(7):
        camera_id = "px" if i % 3 == 2 else "rc"
        ms = [] if camera_id == "px" or i == 4 else [dataclasses.replace(m) for m in template.fiducials()]
        ms += [Measurement(f"p{j}", rng.uniform(800, 19000), rng.uniform(1000, 19000), "px") for j in range(6)]
        if i % 2:  # some points already in the fiducial frame (mm)
            ms += [Measurement(f"q{j}", rng.uniform(-100, 100), rng.uniform(-100, 100), "mm") for j in range(3)]
        if i == 5:
            ms = []
        eo = ExteriorOrientation(0.0, 0.0, 1800.0 + 100 * (i % 2)) if i != 1 else None
        photos.append(Photo(f"ph{i}", camera_id, measurements=ms, approx_eo=eo))
    project.photos = photos
    together = refine_photos(project, photos)
    singles = [refine_photo(project, p) for p in photos]
    assert np.array_equal(together.xy_mm, np.concatenate([s.xy_mm for s in singles]))
    assert np.array_equal(together.measured_mm, np.concatenate([s.measured_mm for s in singles]))
    assert together.warnings == [w for s in singles for w in s.warnings] and together.warnings
    assert [io is None for io in together.interiors] == [s.interior is None for s in singles] == \
        [p.camera_id == "px" or p.id == "ph4" or p.id == "ph5" for p in photos]
    assert [len(ms) for ms in together.measurements] == [len(s.measurements) for s in singles]
    # the corrections differ by height and camera: a grouping error would have shown above
    assert len({tuple(s.xy_mm[0]) for s in singles if len(s.xy_mm)}) > 1
