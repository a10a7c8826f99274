"""The 3D strip model rendered off-screen: not blank, the role colours present, one camera
station per photo, rays to the selected point, colour by residual, ellipsoids, picking."""
from __future__ import annotations

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from triplet_at.app.view.scene3d import (CAMERA_RGB, HIGHLIGHT_RGB, RAY_RGB, ROLE_RGB, build_scene, colour_fraction,  # noqa: E402
                         render_offscreen, residual_rgb)
from triplet_at.core.solve import solve_project  # noqa: E402
from triplet_at.core.synthetic import make_strip  # noqa: E402


@pytest.fixture(scope="module")
def strip():
    return make_strip(10, n_blunders=2, extra_points=True, seed=0)


@pytest.fixture(scope="module")
def report(strip):
    return solve_project(strip.project, "triplets")


def _components(mask) -> int:
    from scipy import ndimage

    labels, n = ndimage.label(ndimage.binary_dilation(mask, iterations=3))  # close anti-aliased line gaps
    sizes = np.bincount(labels.ravel())[1:]
    return int((sizes > 20).sum())


def test_scene_description(strip, report):
    scene = build_scene(strip.project, report, selected_point="1-05C")
    assert scene.camera_ids == strip.project.photo_ids()
    assert len([i for i in scene.items if i.kind == "frustum"]) == 10
    assert set(scene.point_ids) == set(report.points)
    # scene coordinates are the ground minus the origin: the truth is reproduced to the solve's accuracy
    j = scene.point_ids.index("1-05C")
    assert np.allclose(scene.point_xyz[j] + scene.origin, strip.truth_points["1-05C"], atol=1.0)
    rays = scene.item("rays")
    seen = [p.id for p in strip.project.photos if p.find("1-05C") is not None]
    assert rays.mesh.n_lines == len(seen) == 3
    assert scene.nearest_point(scene.point_xyz[j] + 1.0) == "1-05C"
    assert scene.nearest_point(scene.point_xyz[j] + [0, 0, 5 * scene.extent_m]) == ""
    assert scene.item("terrain").mesh.n_cells > len(scene.point_ids)


def test_render_shows_the_role_colours_the_rays_and_the_highlight(strip, report):
    img = render_offscreen(build_scene(strip.project, report, selected_point="1-05C"), size=(800, 500))
    assert img.shape == (500, 800, 3) and img.std() > 10  # not blank
    for role in ("control", "check", "tie"):
        assert colour_fraction(img, ROLE_RGB[role], 12) > 5e-4, role
    for rgb in (CAMERA_RGB, RAY_RGB, HIGHLIGHT_RGB):
        assert colour_fraction(img, rgb, 12) > 1e-4, rgb
    # without a selection: no rays, no highlight
    plain = render_offscreen(build_scene(strip.project, report), size=(800, 500))
    assert colour_fraction(plain, RAY_RGB, 12) == 0 and colour_fraction(plain, HIGHLIGHT_RGB, 12) == 0


def test_the_camera_count_seen_from_above(strip, report):
    """Looking down, each station with its frustum is one blob of the camera colour."""
    scene = build_scene(strip.project, report, terrain=False)
    img = render_offscreen(scene, size=(1200, 500), view="top", labels=False)
    assert _components(colour_fraction_mask(img, CAMERA_RGB)) == 10
    three = make_strip(4, seed=2)
    rep = solve_project(three.project, "triplets")
    img = render_offscreen(build_scene(three.project, rep, terrain=False), size=(900, 500), view="top", labels=False)
    assert _components(colour_fraction_mask(img, CAMERA_RGB)) == 4


def colour_fraction_mask(img, rgb, tol=60):
    return np.abs(img.astype(int) - np.array(rgb)).max(axis=-1) <= tol


def test_colour_by_residual_and_ellipsoids(strip, report):
    assert (residual_rgb(np.array([0.0, 10.0, np.nan]), 3.29) == [[30, 170, 80], [230, 40, 40], [140, 140, 140]]).all()
    img = render_offscreen(build_scene(strip.project, report, colour_by="residual", terrain=False), size=(800, 500))
    # the role colours are gone: points are green to yellow (no accepted |w| reaches the critical value)
    assert colour_fraction(img, ROLE_RGB["check"], 12) == 0
    assert colour_fraction(img, (30, 170, 80), 60) > 5e-4
    bundle = solve_project(strip.project, "bundle")
    scene = build_scene(strip.project, bundle, ellipsoid_scale=2000.0)
    assert scene.item("ellipsoids") is not None
    # one point's ellipsoid: its half-axes are the point's sigmas X, Y, Z times the exaggeration
    from dataclasses import replace

    q, sig = next((q, s) for q, s in bundle.point_sigmas.items() if q in scene.point_ids)
    one = build_scene(strip.project, replace(bundle, point_sigmas={q: sig}), ellipsoid_scale=2000.0)
    half = np.ptp(one.item("ellipsoids").mesh.points, axis=0) / 2
    assert half == pytest.approx(2000.0 * np.asarray(sig), rel=0.02)
    centre = one.item("ellipsoids").mesh.points.mean(axis=0)
    assert np.linalg.norm(centre - one.point_xyz[one.point_ids.index(q)]) < 0.05 * half.max()
    # a report without point sigmas draws no ellipsoids
    assert build_scene(strip.project, replace(report, point_sigmas={}), ellipsoid_scale=2000.0).item("ellipsoids") is None
    with pytest.raises(ValueError, match="colour_by"):
        build_scene(strip.project, report, colour_by="height")


def test_strasbourg_scene(tmp_path):
    from triplet_at.core.samples import strasbourg_project

    project = strasbourg_project(with_images=False)
    rep = solve_project(project, "bundle")
    scene = build_scene(project, rep, selected_point=rep.control_residuals[0].point_id)
    assert len(scene.camera_ids) == 5
    img = render_offscreen(scene, size=(800, 500))
    assert colour_fraction(img, ROLE_RGB["control"], 12) > 5e-4
    assert colour_fraction(img, RAY_RGB, 12) > 0
