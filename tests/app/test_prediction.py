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
