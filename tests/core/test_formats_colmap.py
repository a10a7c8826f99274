"""COLMAP text model: the exported model reprojects its 3D points onto its 2D points (1e-6 px),
the 2D points are the measured pixels, poses are world-to-camera with y down / z forward."""
from __future__ import annotations

import numpy as np
import pytest

from triplet_at.core.formats import FormatError
from triplet_at.core.formats import colmap
from triplet_at.core.geometry import project as project_points
from triplet_at.core.geometry import rotation_matrix
from triplet_at.core.model import Camera, ExteriorOrientation, GroundPoint, Measurement, Photo, Project
from triplet_at.core.samples import strasbourg_camera, strasbourg_project


def synthetic(camera: Camera, unit: str = "px") -> Project:
    """Three photos of a grid of ground points, marks computed exactly from the truth."""
    p = Project(name="synthetic")
    p.cameras[camera.id] = camera
    eos = [ExteriorOrientation(1000.0, 2000.0, 1800.0, 1.2, -0.8, 3.0),
           ExteriorOrientation(1250.0, 2010.0, 1805.0, -2.0, 1.5, 178.0),  # kappa ~ 180: quaternion branches
           ExteriorOrientation(1500.0, 1990.0, 1795.0, 0.5, 2.5, -91.0)]
    gx, gy = np.meshgrid(np.linspace(900, 1600, 8), np.linspace(1800, 2200, 5))
    ground = np.column_stack([gx.ravel(), gy.ravel(), 100 + 10 * np.sin(gx.ravel() / 50)])
    for k, gp in enumerate(ground):
        p.points[f"P{k}"] = GroundPoint(id=f"P{k}", X=gp[0], Y=gp[1], Z=gp[2], role="control" if k % 7 == 0 else "tie",
                                        sigma_m=(0.0, 0.0, 0.0))
    ppx, ppy = camera.principal_point_mm
    for i, eo in enumerate(eos):
        ph = Photo(id=f"img{i}", camera_id=camera.id, image=f"images/img{i}.tif", position=i, approx_eo=eo)
        xy = project_points(ground, np.array([eo.X0, eo.Y0, eo.Z0]),
                            np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg]), camera.focal_mm)
        for k, (x, y) in enumerate(xy):
            fx, fy = x + ppx, y + ppy  # fiducial frame: pp from the corner, y up
            if not (0 < fx < camera.format_mm[0] and -camera.format_mm[1] < fy < 0):
                continue
            if unit == "px":
                ph.measurements.append(Measurement(f"P{k}", fx / camera.pixel_size_mm, -fy / camera.pixel_size_mm, "px"))
            else:
                ph.measurements.append(Measurement(f"P{k}", fx, fy, "mm"))
        p.photos.append(ph)
    p.points["unseen"] = GroundPoint(id="unseen", X=0.0, Y=0.0, Z=0.0, role="check")
    return p


def reprojection(model: colmap.ColmapModel):
    """(image id, point2D index, observed xy, reprojected xy, camera-frame depth) for every 2D point with a 3D point."""
    out = []
    for iid, im in model.images.items():
        cam = model.cameras[im.camera_id]
        for j, (xy, pid) in enumerate(zip(im.xys, im.point3d_ids)):
            if pid < 0:
                continue
            Xc = im.R @ model.points[pid][0] + im.tvec
            out.append((iid, j, xy, cam.project(Xc)[0], Xc[2]))
    return out


def test_reprojects_to_the_exported_2d_points(tmp_path):
    p = synthetic(strasbourg_camera())
    colmap.write(p, None, tmp_path / "model")
    model = colmap.read_model(tmp_path / "model")
    rows = reprojection(model)
    assert len(rows) == sum(len(ph.measurements) for ph in p.photos) > 60
    err = max(np.hypot(*(obs - proj)) for _, _, obs, proj, _ in rows)
    assert err < 1e-6
    assert all(z > 0 for *_, z in rows)  # z forward: every point in front of its camera
    # the 2D points are the measured pixels (COLMAP's corner origin is the project's)
    for iid, im in model.images.items():
        ph = p.photo(im.name.split(".")[0])
        np.testing.assert_allclose(im.xys, [[m.x, m.y] for m in ph.measurements], atol=1e-9)
        # world-to-camera: the projection centre is -R^T t; y down: the camera y axis is minus the photo y axis
        eo = ph.approx_eo
        np.testing.assert_allclose(-im.R.T @ im.tvec, [eo.X0, eo.Y0, eo.Z0], atol=1e-8)
        M = rotation_matrix(np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg]))
        np.testing.assert_allclose(im.R, np.diag([1, -1, -1]) @ M, atol=1e-12)
        assert im.qvec[0] >= 0
    cam = model.cameras[1]
    assert (cam.width, cam.height) == (8858, 12996)
    assert (cam.fx, cam.cx, cam.cy) == pytest.approx((123.939 / 0.006, 26.577 / 0.006, 38.811 / 0.006))
    # tracks point back at their 2D points; an unseen point is not written
    for pid, (_, _, track) in model.points.items():
        assert all(model.images[i].point3d_ids[j] == pid for i, j in track)
    assert len(model.points) == len({m.point_id for _, m in p.iter_measurements()})


def test_fallback_pixel_without_pixel_size(tmp_path):
    cam = strasbourg_camera()
    cam.pixel_size_mm, cam.image_size_px = None, None
    p = synthetic(cam, unit="mm")
    colmap.write(p, None, tmp_path / "m")
    model = colmap.read_model(tmp_path / "m")
    c = model.cameras[1]
    assert c.fx == pytest.approx(123.939 / colmap.FALLBACK_PIXEL_MM)
    assert (c.width, c.height) == (53148, 77976)  # format / virtual 1 um pixel
    err = max(np.hypot(*(obs - proj)) for _, _, obs, proj, _ in reprojection(model))
    assert err < 1e-6


def test_bundle_solution_residuals_carry_over(tmp_path):
    """Exporting the Strasbourg bundle: each 2D point's reprojection error is its bundle residual / pixel."""
    from triplet_at.core.report import SolveError
    from triplet_at.core.solve import solve_project

    p = strasbourg_project()
    try:
        report = solve_project(p, "bundle")
    except SolveError as exc:  # pragma: no cover - only without the bundle module
        pytest.skip(str(exc))
    colmap.write(p, report, tmp_path / "b")
    model = colmap.read_model(tmp_path / "b")
    res = {(a, b): np.hypot(*v) / 6.0 for a, b, v in zip(report.residuals.photo_ids, report.residuals.point_ids,
                                                          report.residuals.v_um)}
    rows = reprojection(model)
    assert len(rows) == len(res) == 47
    point_of = dict(enumerate(sorted(report.points), 1))  # the writer numbers points in sorted id order
    for iid, j, obs, proj, _ in rows:
        im = model.images[iid]
        key = (im.name.split(".")[0], point_of[im.point3d_ids[j]])
        assert np.hypot(*(obs - proj)) == pytest.approx(res[key], abs=1e-6)
    rms = np.sqrt(np.mean([np.sum((o - q) ** 2) for _, _, o, q, _ in rows]))
    assert 0.9 < rms < 1.6  # about 1 px, as DBAT's sigma0 0.985 at 1 px says


def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    angles = list(rng.uniform(-np.pi, np.pi, (200, 3))) + [np.array([np.pi, 0, 0]), np.array([0, np.pi, 0]),
                                                          np.array([0, 0, np.pi]), np.zeros(3)]
    for a in angles:
        R = np.diag([1, -1, -1]) @ rotation_matrix(a)
        q = colmap.rotation_to_quaternion(R)
        assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(colmap.quaternion_to_rotation(q), R, atol=1e-12)


def test_errors(tmp_path):
    p = synthetic(strasbourg_camera())
    for ph in p.photos:
        ph.approx_eo = None
    with pytest.raises(FormatError, match="no orientation"):
        colmap.write(p, None, tmp_path / "none")
    (tmp_path / "f").write_text("")
    with pytest.raises(FormatError, match="is a file"):
        colmap.write(synthetic(strasbourg_camera()), None, tmp_path / "f")
    colmap.write(synthetic(strasbourg_camera()), None, tmp_path / "t")
    images = tmp_path / "t" / "images.txt"
    lines = images.read_text().splitlines()
    images.write_text("\n".join(lines[:-1]) + "\n")  # drop the last image's points line
    with pytest.raises(FormatError, match=r"images.txt:\d+: truncated"):
        colmap.read_model(tmp_path / "t")
