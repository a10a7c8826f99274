"""Step 3: control in a projected CRS is solved in a local tangent plane and reported back."""
import numpy as np
import pytest

from triplet_at.core.crs import LocalFrame
from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic import make_strip

CRS = "EPSG:32632+5773"  # UTM 32N + EGM96 heights
ORIGIN = np.array([440000.0, 5380000.0, 500.0])


def _strip_in_crs(n, seed=31, image_sigma_um=0.0):
    """A synthetic strip made on a curved earth (in a local frame at ORIGIN), its control and truth in UTM."""
    s = make_strip(n, seed=seed, origin_m=(0.0, 0.0), terrain_mean_m=0.0, image_sigma_um=image_sigma_um)
    frame = LocalFrame.at(CRS, ORIGIN)
    for g in s.project.points.values():
        if g.has_xyz():
            g.X, g.Y, g.Z = frame.to_crs(np.array([[g.X, g.Y, g.Z]]))[0]
    truth = {q: frame.to_crs(x[None])[0] for q, x in s.truth_points.items()}
    s.project.control_crs = CRS
    s.project.settings.strip_polynomial_degree = 0  # no polynomial to absorb the curvature
    return s, truth


@pytest.mark.parametrize("method", ["triplets", "bundle"])
def test_control_in_utm_solved_in_a_local_frame(method):
    s, truth = _strip_in_crs(20)
    rep = solve_project(s.project, method)
    assert rep.converged and "local tangent plane" in rep.message
    assert max(rep.check_rmse_m) < 0.005
    for q, x in rep.points.items():
        assert np.linalg.norm(x - truth[q]) < 0.01
    # the same strip with UTM taken as a plane: the 18 km strip bends by metres (d^2 / 2R)
    s.project.control_crs = None
    flat = solve_project(s.project, method)
    assert flat.check_rmse_m[2] > 1.0


def test_noisy_strip_in_utm_and_eo_back_in_the_crs():
    s, truth = _strip_in_crs(10, image_sigma_um=5.0)
    rep = solve_project(s.project, "bundle")
    assert max(rep.check_rmse_m) < 0.6
    z = [rep.photos[p].Z0 for p in rep.photos]
    assert 1950 < min(z) and max(z) < 2050  # 1500 m above the frame origin at 500 m: CRS heights, not local


def test_height_only_control_in_a_crs():
    """Vertical control in UTM: placed at its solved position for the curvature, and used for Z only."""
    s, truth = _strip_in_crs(12)
    ids = [q for q, g in s.project.points.items() if g.role == "control"]
    for q in ids[::3]:
        g = s.project.points[q]
        g.role, g.X, g.Y, g.sigma_m = "vertical", None, None, (None, None, 0.1)
    rep = solve_project(s.project, "bundle")
    assert rep.converged
    vert = [r for r in rep.control_residuals if r.role == "vertical"]
    assert vert and all(np.isnan(r.dX) and abs(r.dZ) < 0.01 for r in vert)
    assert max(rep.check_rmse_m) < 0.01


GEOGRAPHIC = "EPSG:4326+5773"  # WGS84 longitude, latitude + EGM96 heights
GEO_ORIGIN = np.array([7.75, 48.58, 500.0])  # degrees, degrees, m


@pytest.mark.parametrize("initial", ["triplets", "auto"])
def test_bundle_with_a_triplet_start_in_a_geographic_crs(initial):
    """The bundle's triplet start runs on the project already in the local frame (stage calls stage), so
    longitude/latitude control is not read a second time as if the local metres were degrees."""
    from triplet_at.core.bundle import BundleConfig

    s = make_strip(12, seed=5, origin_m=(0.0, 0.0), terrain_mean_m=0.0, image_sigma_um=0.0)
    frame = LocalFrame.at(GEOGRAPHIC, GEO_ORIGIN)
    for g in s.project.points.values():
        if g.has_xyz():
            g.X, g.Y, g.Z = frame.to_crs(np.array([[g.X, g.Y, g.Z]]))[0]
    truth = {q: frame.to_crs(x[None])[0] for q, x in s.truth_points.items()}
    s.project.control_crs = GEOGRAPHIC
    s.project.settings.strip_polynomial_degree = 0
    rep = solve_project(s.project, "bundle", BundleConfig(initial=initial))
    assert rep.converged
    assert rep.details["initial_values"] == "triplet strip solution"
    for q in rep.check_residuals:
        x = rep.points[q.point_id]
        lon_m = (x[0] - truth[q.point_id][0]) * 111320.0 * np.cos(np.radians(GEO_ORIGIN[1]))
        lat_m = (x[1] - truth[q.point_id][1]) * 111320.0
        assert abs(lon_m) < 0.01 and abs(lat_m) < 0.01 and abs(x[2] - truth[q.point_id][2]) < 0.01
