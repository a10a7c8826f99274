"""PAT-B: write -> read round trips, the rotation-matrix convention, malformed files name file and line."""
from __future__ import annotations

import numpy as np
import pytest

from triplet_at.core.formats import FormatError
from triplet_at.core.formats import patb
from triplet_at.core.geometry import rotation_matrix
from triplet_at.core.model import ExteriorOrientation
from triplet_at.core.refinement import refine_photo
from triplet_at.core.samples import strasbourg_project


def oriented_strasbourg():
    p = strasbourg_project()
    for k, ph in enumerate(p.photos):
        ph.approx_eo = ExteriorOrientation(999660.0 + 150 * k, 112368.0 - 40 * k, 1916.5 - k, 0.8 - 0.3 * k,
                                           -0.4 + 0.2 * k, -89.9 + 1.7 * k)
    return p


def test_round_trip_measurements_control_orientation(tmp_path):
    p = oriented_strasbourg()
    written = patb.write(p, None, tmp_path / "sxb")
    assert [w.name for w in written] == ["sxb.im", "sxb.con", "sxb.ori"]
    q = patb.read(tmp_path / "sxb.im")  # any of the files names the set
    assert q.photo_ids() == p.photo_ids()
    for a, b in zip(p.photos, q.photos):
        ref = refine_photo(p, a)
        got = {m.point_id: (m.x, m.y) for m in b.measurements}
        assert set(got) == {m.point_id for m in ref.measurements}
        for m, xy in zip(ref.measurements, ref.xy_mm):
            assert got[m.point_id] == pytest.approx(tuple(xy), abs=1e-6)  # 6 decimals of mm
        assert q.cameras[b.camera_id].focal_mm == pytest.approx(123.939)
        assert q.cameras[b.camera_id].principal_point_mm == (0.0, 0.0)
        e, f = a.approx_eo, b.approx_eo
        assert (f.X0, f.Y0, f.Z0) == pytest.approx((e.X0, e.Y0, e.Z0), abs=1e-5)
        assert (f.omega_deg, f.phi_deg, f.kappa_deg) == pytest.approx((e.omega_deg, e.phi_deg, e.kappa_deg), abs=1e-8)
    assert set(q.points) == set(p.points)
    for g in p.points.values():
        h = q.points[g.id]
        assert (h.X, h.Y, h.Z) == pytest.approx((g.X, g.Y, g.Z), abs=1e-4)
        assert h.role == "control"
    # refined coordinates of the imported project are the written ones (camera pp 0, no distortion)
    r2 = refine_photo(q, q.photos[0])
    r1 = refine_photo(p, p.photos[0])
    np.testing.assert_allclose(r2.xy_mm, r1.xy_mm, atol=1e-6)


def test_matrix_maps_image_to_object(tmp_path):
    """The .ori matrix R satisfies X - X0 = lambda R (x, y, -c): R = M^T of core.geometry."""
    p = oriented_strasbourg()
    patb.write(p, None, tmp_path / "b")
    lines = (tmp_path / "b.ori").read_text().splitlines()
    R = np.array([float(v) for v in (lines[1] + lines[2]).split()]).reshape(3, 3)
    eo = p.photos[0].approx_eo
    angles = np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg])
    np.testing.assert_allclose(R, rotation_matrix(angles).T, atol=1e-12)
    # a ground point, projected by core.geometry, goes back along R (x, y, -c)
    from triplet_at.core.geometry import project

    X = np.array([999700.0, 112300.0, 140.0])
    C = np.array([eo.X0, eo.Y0, eo.Z0])
    x, y = project(X, C, angles, 123.939)
    ray = R @ np.array([x, y, -123.939])
    lam = (X - C)[2] / ray[2]
    np.testing.assert_allclose(C + lam * ray, X, atol=1e-6)
    # PCI's fixed layout: I16,16X,3F16.5 then 5F16.12 and 4F16.12
    assert len(lines[0]) == 80 and lines[0][:16].strip() == "8811" and lines[0][16:32].strip() == ""
    assert len(lines[1]) == 80 and len(lines[2]) == 64


def test_object_to_image_option_transposes(tmp_path):
    p = oriented_strasbourg()
    patb.write(p, None, tmp_path / "a", matrix="object_to_image")
    lines = (tmp_path / "a.ori").read_text().splitlines()
    M = np.array([float(v) for v in (lines[1] + lines[2]).split()]).reshape(3, 3)
    eo = p.photos[0].approx_eo
    np.testing.assert_allclose(M, rotation_matrix(np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg])), atol=1e-12)
    q = patb.read(tmp_path / "a", matrix="object_to_image")
    assert q.photos[0].approx_eo.kappa_deg == pytest.approx(eo.kappa_deg, abs=1e-8)
    wrong = patb.read(tmp_path / "a").photos[0].approx_eo  # read with the other convention: the inverse rotation
    w = rotation_matrix(np.radians([wrong.omega_deg, wrong.phi_deg, wrong.kappa_deg]))
    np.testing.assert_allclose(w, M.T, atol=1e-10)
    assert abs(wrong.kappa_deg - eo.kappa_deg) > 100


def test_roles_and_photo_map_round_trip(tmp_path):
    p = oriented_strasbourg()
    ids = list(p.points)
    p.points[ids[0]].role, p.points[ids[0]].Z, p.points[ids[0]].sigma_m = "horizontal", None, (0.02, 0.02, None)
    p.points[ids[1]].role, p.points[ids[1]].X, p.points[ids[1]].Y = "vertical", None, None
    p.points[ids[2]].role = "check"
    for ph in p.photos:  # non-integer photo ids need the .map
        ph.id = "IMG_" + ph.id
    written = patb.write(p, None, tmp_path / "m")
    assert tmp_path / "m.map" in written
    q = patb.read(tmp_path / "m", sigma_m=(0.05, 0.05, 0.1))
    assert q.photo_ids() == p.photo_ids()
    assert q.points[ids[0]].role == "horizontal" and q.points[ids[0]].Z is None
    assert q.points[ids[0]].sigma_m == (0.05, 0.05, None)
    assert q.points[ids[1]].role == "vertical" and q.points[ids[1]].X is None
    assert q.points[ids[1]].Z == pytest.approx(p.points[ids[1]].Z, abs=1e-4)
    assert q.points[ids[2]].role == "check"
    kinds = {m.point_id: m.kind for _, m in q.iter_measurements()}
    assert kinds[ids[2]] == "check" and kinds[ids[0]] == "control"


def test_orientation_alone_merges_into_a_project(tmp_path):
    p = oriented_strasbourg()
    patb.write(p, None, tmp_path / "o")
    for ext in ("im", "con"):
        (tmp_path / f"o.{ext}").unlink()
    base = strasbourg_project()
    merged = patb.read(tmp_path / "o.ori", into=base)
    assert all(ph.approx_eo is None for ph in base.photos)  # the base is not modified
    assert merged.photos[3].approx_eo.X0 == pytest.approx(p.photos[3].approx_eo.X0, abs=1e-5)
    assert merged.counts() == base.counts()
    with pytest.raises(FormatError, match="needs a project"):
        patb.read(tmp_path / "o.ori")


def _expect(path, text, line, match, reader=patb.read_image_coordinates):
    path.write_text(text)
    with pytest.raises(FormatError) as err:
        reader(path)
    assert f"{path}:{line}" in str(err.value), str(err.value)
    assert match in str(err.value)


def test_malformed_image_coordinates(tmp_path):
    f = tmp_path / "bad.im"
    _expect(f, "1 150.0\n 10 1.0 2.0\n 11 1.0\n-99\n", 3, "2 fields, expected 3")
    _expect(f, "1 150.0\n 10 1.0 2.0\n 11 1.0 abc\n-99\n", "3:3", "is not a number")
    _expect(f, "1 150.0\n 10 1.0 2.0\n-99\n2 150.0\n 10 3.0 4.0\n", 4, "truncated block")
    _expect(f, "A1 150.0\n 10 1.0 2.0\n-99\n", 1, "not an integer")
    _expect(f, "1 150.0\n 10 1.0 2.0\n 10 1.0 2.0\n-99\n", 3, "twice")


def test_malformed_control_and_orientation(tmp_path):
    c = tmp_path / "bad.con"
    _expect(c, "10 1.0 2.0 3.0 3\n11 1.0 2.0\n", 2, "3 fields", patb.read_control)
    _expect(c, "10 1.0 2.0 3.0 7\n", "1:5", "point code", patb.read_control)
    _expect(c, "10 1.0 2.O 3.0\n", "1:3", "not a number", patb.read_control)
    o = tmp_path / "bad.ori"
    R = rotation_matrix(np.radians([1.0, 2.0, 3.0])).T.ravel()
    rec = lambda n: f"{n} 100.0 200.0 1500.0\n" + " ".join(map(str, R[:5])) + "\n" + " ".join(map(str, R[5:])) + "\n"
    assert set(patb.read_orientations(_write(o, rec(1) + rec(2)))) == {"1", "2"}
    _expect(o, rec(1) + "2 100.0 200.0 1500.0\n" + " ".join(map(str, R[:5])) + "\n", 4, "truncated block",
            patb.read_orientations)
    _expect(o, rec(1).replace(str(R[0]), "2.0", 1), 1, "not a rotation", patb.read_orientations)
    _expect(o, "1 100.0 200.0\n", 1, "3 fields", patb.read_orientations)
    _expect(o, rec(1).replace(" ".join(map(str, R[5:])), " ".join(map(str, R[5:])) + " 0.5"), 3, "10 elements",
            patb.read_orientations)


def _write(path, text):
    path.write_text(text)
    return path


def test_no_files_and_bad_options(tmp_path):
    with pytest.raises(FormatError, match="no PAT-B file"):
        patb.read(tmp_path / "nothing")
    with pytest.raises(FormatError, match="matrix convention"):
        patb.write(oriented_strasbourg(), None, tmp_path / "x", matrix="columns")
    (tmp_path / "n.im").write_text("1\n 10 1.0 2.0\n-99\n")
    with pytest.raises(FormatError, match=r"n.im:1: photo 1 has no camera constant"):
        patb.read(tmp_path / "n")
    assert patb.read(tmp_path / "n", focal_mm=152.0).cameras["patb-1"].focal_mm == 152.0


def test_refined_coordinates_merged_into_a_camera_with_distortion_are_not_corrected_twice(tmp_path):
    """PAT-B image coordinates are refined: merged into a project whose camera has lens distortion,
    they are stored as what would have been measured, so refining them gives the file's values back."""
    from triplet_at.core.model import Photo

    p = oriented_strasbourg()
    patb.write(p, None, tmp_path / "sxb")
    imported = patb.read(tmp_path / "sxb.im")
    base = strasbourg_project()
    cam = base.cameras["sxb"]
    cam.distortion.k1 = 1e-7  # dr = k1 r^3: 10 um at r = 47 mm, the corner of the format
    for ph in base.photos:
        ph.measurements = []
    merged = patb.read(tmp_path / "sxb.im", into=base)
    for a, b in zip(imported.photos, merged.photos):
        want = refine_photo(imported, a)
        got = refine_photo(merged, Photo(id=b.id, camera_id=b.camera_id, measurements=b.measurements))
        assert [m.point_id for m in got.measurements] == [m.point_id for m in want.measurements]
        np.testing.assert_allclose(got.xy_mm, want.xy_mm, atol=1e-9)
        stored = np.array([[m.x, m.y] for m in b.measurements]) - cam.principal_point_mm
        assert np.abs(stored - want.xy_mm).max() > 1e-3  # stored as measured: distortion put back
