"""Control CRS <-> local tangent plane (core.crs), checked against hand geodesy and pyproj's own factors."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pyproj import Proj, Transformer

from triplet_at.core.crs import CRSError, LocalFrame, orientation_to_crs, orientation_to_local
from triplet_at.core.geometry import rotation_matrix
from triplet_at.core.model import GroundPoint

A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)


def meridian_radius(lat_deg):
    s = math.sin(math.radians(lat_deg))
    return A * (1 - E2) / (1 - E2 * s * s) ** 1.5


def prime_vertical_radius(lat_deg):
    s = math.sin(math.radians(lat_deg))
    return A / math.sqrt(1 - E2 * s * s)


@pytest.mark.parametrize("crs, pts", [
    ("EPSG:4326+5773", [[8.0, 47.0, 500.0], [8.05, 47.02, 620.0], [7.97, 46.98, 410.0]]),
    ("EPSG:2056+5728", [[2600000.0, 1200000.0, 500.0], [2605000.0, 1203000.0, 800.0], [2598000.0, 1196000.0, 430.0]]),
    ("EPSG:32632+5773", [[500000.0, 5200000.0, 500.0], [530000.0, 5210000.0, 1500.0]]),
])
def test_round_trip_to_a_micrometre(crs, pts):
    frame = LocalFrame.from_control(crs, np.array(pts))
    rng = np.random.default_rng(0)
    local = rng.uniform(-20000, 20000, (500, 3)) * [1, 1, 0.1]
    back = frame.to_local(frame.to_crs(local))
    assert np.abs(back - local).max() < 1e-6
    crs_pts = np.array(pts)
    again = frame.to_crs(frame.to_local(crs_pts))
    scale = np.array([111e3, 111e3, 1.0]) if frame.geographic else 1.0  # degrees -> ~metres
    assert (np.abs(again - crs_pts) * scale).max() < 1e-6


def test_origin_at_the_centroid_of_the_control():
    pts = [GroundPoint("a", 2600000.0, 1200000.0, 500.0, role="control"),
           GroundPoint("b", 2602000.0, 1200000.0, 500.0, role="control"),
           GroundPoint("h", 2601000.0, 1201000.0, None, role="horizontal")]  # Z filled with the mean (500)
    frame = LocalFrame.from_control("EPSG:2056+5728", pts)
    local = frame.to_local(np.array([[g.X, g.Y, g.Z or 500.0] for g in pts]))
    # the geocentric centroid: horizontal mean at zero, a little below the surface (chord)
    np.testing.assert_allclose(local.mean(axis=0)[:2], 0.0, atol=1e-6)
    assert abs(local.mean(axis=0)[2]) < 1e-6


def test_frame_for_a_project():
    from triplet_at.core.model import Project

    p = Project()
    assert LocalFrame.for_project(p) is None
    p.control_crs = "EPSG:2056+5728"
    p.points = {"a": GroundPoint("a", 2600000.0, 1200000.0, 500.0, role="control"),
                "b": GroundPoint("b", 2601000.0, 1200000.0, 500.0, role="check"),
                "t": GroundPoint("t")}  # a tie without coordinates is skipped
    frame = LocalFrame.for_project(p)
    local = frame.to_local([[2600000.0, 1200000.0, 500.0], [2601000.0, 1200000.0, 500.0]])
    assert local[1, 0] - local[0, 0] == pytest.approx(1000.0, abs=0.5) and abs(local[:, 1].sum()) < 1e-3


def test_a_point_one_kilometre_north_by_hand():
    """ENU of the point 1 km north along the meridian, at the same ellipsoidal height."""
    lat0, h0 = 47.0, 500.0
    frame = LocalFrame.at("EPSG:4979", (8.0, lat0, h0))
    m = meridian_radius(lat0) + h0
    dlat = math.degrees(1000.0 / m)
    e, n, u = frame.to_local([[8.0, lat0 + dlat, h0]])[0]
    assert abs(e) < 1e-6
    assert n == pytest.approx(1000.0, abs=0.005)  # chord vs arc: 1000 (1 - s^2/(6 m^2)) = 1000 - 4e-6
    assert u == pytest.approx(-1000.0 ** 2 / (2 * m), abs=0.002)  # -0.0785 m
    # and pyproj's geocentric coordinates rotated by hand give the same
    ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    p0 = np.array(ecef.transform(8.0, lat0, h0))
    p1 = np.array(ecef.transform(8.0, lat0 + dlat, h0))
    lam, phi = math.radians(8.0), math.radians(lat0)
    r = np.array([[-math.sin(lam), math.cos(lam), 0],
                  [-math.sin(phi) * math.cos(lam), -math.sin(phi) * math.sin(lam), math.cos(phi)],
                  [math.cos(phi) * math.cos(lam), math.cos(phi) * math.sin(lam), math.sin(phi)]])
    np.testing.assert_allclose(r @ (p1 - p0), [e, n, u], atol=1e-6)


def test_ten_kilometre_utm_strip_shows_earth_curvature():
    start = [500000.0, 5200000.0, 500.0]
    frame = LocalFrame.at("EPSG:32632+5773", start)
    strip = np.array([[500000.0 + d, 5200000.0, 500.0] for d in np.linspace(0, 10000, 11)])
    local = frame.to_local(strip)
    lat = frame.origin_geodetic[1]
    d_ground = local[-1, 0]
    # grid distance / UTM scale on the central meridian, raised to 500 m above the ellipsoid (+0.78 m)
    assert d_ground == pytest.approx(10000 / 0.9996 * (1 + 500 / prime_vertical_radius(lat)), abs=0.01)
    drop = d_ground ** 2 / (2 * prime_vertical_radius(lat))  # east-west: the prime-vertical radius
    assert drop == pytest.approx(7.83, abs=0.01)
    assert local[-1, 2] == pytest.approx(-drop, abs=0.01)
    # the drop grows with the square of the distance
    np.testing.assert_allclose(local[:, 2], -local[:, 0] ** 2 / (2 * prime_vertical_radius(lat)), atol=0.01)


def test_rotation_between_frames_is_the_meridian_convergence():
    frame = LocalFrame.at("EPSG:32632+5773", (650000.0, 5200000.0, 500.0))  # 2 deg east of the central meridian
    r = frame.rotation_to_crs([0.0, 0.0, 0.0])[0]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    gamma = math.degrees(math.atan2(r[1, 0], r[0, 0]))
    lon, lat = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True).transform(650000.0, 5200000.0)
    expected = Proj("EPSG:32632").get_factors(lon, lat).meridian_convergence
    assert gamma == pytest.approx(expected, abs=1e-6)
    assert gamma == pytest.approx(math.degrees(math.atan(math.tan(math.radians(lon - 9)) * math.sin(math.radians(lat)))), abs=0.002)
    assert abs(r[2, 2] - 1) < 1e-12  # at the origin the up axes coincide


def test_vertical_photo_away_from_the_origin_is_vertical_in_the_crs_frame():
    """A photo 8 km from the tangent point looking along its own plumb line: tilted in the
    local frame by d/R, level (omega = phi = 0) in the CRS frame; and back."""
    frame = LocalFrame.at("EPSG:2056+5728", (2600000.0, 1200000.0, 400.0))
    centre_crs = np.array([[2608000.0, 1200000.0, 2000.0]])
    c = frame.to_local(centre_crs)
    up = frame.to_local(centre_crs + [0, 0, 1.0])[0] - c[0]
    east = frame.to_local(centre_crs + [1.0, 0, 0])[0] - c[0]
    m3 = up / np.linalg.norm(up)
    m1 = east - m3 * (east @ m3)
    m1 /= np.linalg.norm(m1)
    m_local = np.array([m1, np.cross(m3, m1), m3])
    from triplet_at.core.geometry import angles_from_matrix

    angles_local = angles_from_matrix(m_local)
    assert abs(angles_local[1]) == pytest.approx(8000 / 6.38e6, rel=0.01)  # phi: the tangent-plane tilt
    centre_back, angles_crs = orientation_to_crs(frame, c, angles_local)
    np.testing.assert_allclose(centre_back, centre_crs, atol=1e-6)
    np.testing.assert_allclose(angles_crs[0], [0.0, 0.0, 0.0], atol=1e-8)
    c2, angles_again = orientation_to_local(frame, centre_back, angles_crs)
    np.testing.assert_allclose(c2, c, atol=1e-6)
    np.testing.assert_allclose(rotation_matrix(angles_again[0]), m_local, atol=1e-9)


def test_vectorised_and_fast():
    import time

    frame = LocalFrame.from_control("EPSG:2056+5728", np.array([[2600000.0, 1200000.0, 500.0]]))
    pts = np.column_stack([np.random.default_rng(1).uniform(2590000, 2610000, 100000),
                           np.random.default_rng(2).uniform(1190000, 1210000, 100000), np.full(100000, 500.0)])
    t0 = time.perf_counter()
    local = frame.to_local(pts)
    back = frame.to_crs(local)
    dt = time.perf_counter() - t0
    assert np.abs(back - pts).max() < 1e-6
    assert dt < 2.0  # ~0.1 s for 100 000 points both ways


def test_bad_input_is_named():
    with pytest.raises(CRSError, match="'EPSG:999999' is not understood"):
        LocalFrame.from_control("EPSG:999999", np.zeros((1, 3)))
    with pytest.raises(CRSError, match="no control points"):
        LocalFrame.from_control("EPSG:2056+5728", [])
    with pytest.raises(CRSError, match=r"\(n, 3\)"):
        LocalFrame.from_control("EPSG:2056+5728", np.zeros((2, 2)))
    frame = LocalFrame.at("EPSG:4979", (8.0, 47.0, 0.0))
    with pytest.raises(CRSError, match="could not be transformed"):
        frame.to_local([[8.0, 147.0, 0.0]])
