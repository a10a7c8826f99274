"""Predicted image positions (app.prediction) go through the whole refinement chain of core."""
import numpy as np

from triplet_at.app.view.prediction import photo_coordinates, predict
from triplet_at.core.geometry import project as collinearity_project
from triplet_at.core.model import Measurement
from triplet_at.core.refinement import refine_photo
from triplet_at.core.synthetic import make_strip


def test_prediction_puts_lens_distortion_back():
    s = make_strip(4, seed=41, pixel_size_mm=0.1)
    for ph in s.project.photos:
        ph.approx_eo = s.truth_eo[ph.id]
    cam = next(iter(s.project.cameras.values()))
    cam.distortion.k1 = 2e-8  # dr = k1 r^3: 20 um at r = 100 mm
    photo = s.project.photos[1]
    point = photo.points()[0].point_id
    px = predict(s.project, point)[photo.id]
    # measuring exactly at the prediction and refining gives back the projected photo coordinates
    e = s.truth_eo[photo.id]
    xy = collinearity_project(s.truth_points[point], np.array([e.X0, e.Y0, e.Z0]),
                              np.radians([e.omega_deg, e.phi_deg, e.kappa_deg]), cam.focal_mm)
    probe = type(photo)(id=photo.id, camera_id=photo.camera_id, measurements=photo.fiducials() + [
        Measurement(point, px[0], px[1], "px")])
    refined = refine_photo(s.project, probe).xy_mm[0]
    np.testing.assert_allclose(refined, xy, atol=1e-4)
    np.testing.assert_allclose(photo_coordinates(s.project, probe, probe.measurements[-1]), xy, atol=1e-4)
    # and the distortion is not negligible there: without it the prediction is elsewhere
    cam.distortion.k1 = 0.0
    px0 = predict(s.project, point)[photo.id]
    assert np.hypot(px[0] - px0[0], px[1] - px0[1]) > 0.05


def test_one_ray_and_the_terrain_height_predict_the_other_photos():
    """A point measured on one photo only is predicted on its neighbours from the terrain height;
    the prediction misses by the parallax of the height error only."""
    s = make_strip(3, seed=42, pixel_size_mm=0.1)
    p = s.project
    for ph in p.photos:
        ph.approx_eo = s.truth_eo[ph.id]
    p.results = {}
    middle = p.photos[1]
    point = next(m.point_id for m in middle.points() if all(q.find(m.point_id) for q in p.photos))
    for ph in (p.photos[0], p.photos[2]):
        ph.measurements = [m for m in ph.measurements if m.point_id != point]
    p.points.pop(point, None)
    p.settings.terrain_height_m = None
    assert predict(p, point) == {}, "one ray and no height: no prediction"
    true_z = float(s.truth_points[point][2])
    p.settings.terrain_height_m = true_z
    pred = predict(p, point)
    assert set(pred) >= {p.photos[0].id, p.photos[2].id}
    for ph in (p.photos[0], p.photos[2]):
        e = s.truth_eo[ph.id]
        cam = p.cameras[ph.camera_id]
        xy = collinearity_project(s.truth_points[point], np.array([e.X0, e.Y0, e.Z0]),
                                  np.radians([e.omega_deg, e.phi_deg, e.kappa_deg]), cam.focal_mm)
        probe = type(ph)(id=ph.id, camera_id=ph.camera_id, measurements=ph.fiducials() + [
            Measurement(point, *pred[ph.id], "px")])
        got = refine_photo(p, probe).xy_mm[0]
        assert np.hypot(*(got - xy)) < 0.05, "at the true height the one-ray prediction lands within 50 um"
    # 30 m wrong: the prediction moves along the base by the parallax (but is still on the photo)
    p.settings.terrain_height_m = true_z + 30.0
    off = predict(p, point)
    shift_px = np.hypot(off[p.photos[0].id][0] - pred[p.photos[0].id][0], off[p.photos[0].id][1] - pred[p.photos[0].id][1])
    assert 5 < shift_px < 500
