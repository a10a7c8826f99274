"""Omega-phi-kappa text: Pix4D's angle convention is core.geometry's; round trips; malformed files."""
from __future__ import annotations

import numpy as np
import pytest

from triplet_at.core.formats import FormatError
from triplet_at.core.formats import opk
from triplet_at.core.geometry import rotation_matrix
from triplet_at.core.model import ExteriorOrientation
from triplet_at.core.samples import strasbourg_project


def pix4d_matrix(omega, phi, kappa):
    """R = Rx(omega) Ry(phi) Rz(kappa), elementary right-handed rotations, mapping image to object (Pix4D)."""
    co, so, cp, sp, ck, sk = np.cos(omega), np.sin(omega), np.cos(phi), np.sin(phi), np.cos(kappa), np.sin(kappa)
    Rx = np.array([[1, 0, 0], [0, co, -so], [0, so, co]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[ck, -sk, 0], [sk, ck, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def test_pix4d_convention_is_core_geometry():
    rng = np.random.default_rng(7)
    for _ in range(50):
        a = rng.uniform([-0.5, -0.5, -np.pi], [0.5, 0.5, np.pi])
        np.testing.assert_allclose(pix4d_matrix(*a), rotation_matrix(a).T, atol=1e-14)
    # kappa is the direction of the image x axis, counter-clockwise from ground +X (nadir photo)
    x_axis = pix4d_matrix(0.0, 0.0, np.radians(90.0))[:, 0]
    np.testing.assert_allclose(x_axis, [0.0, 1.0, 0.0], atol=1e-15)


def oriented():
    p = strasbourg_project()
    for k, ph in enumerate(p.photos):
        ph.approx_eo = ExteriorOrientation(999660.123 + 150 * k, 112368.456, 1916.5, 0.78578872, -0.41781551,
                                           -89.91633605 + k)
    return p


@pytest.mark.parametrize("separator", ["comma", "tab", "space"])
def test_round_trip(tmp_path, separator):
    p = oriented()
    out = opk.write(p, None, tmp_path / "eo.txt", separator=separator)[0]
    q = opk.read(out, into=strasbourg_project())
    for a, b in zip(p.photos, q.photos):
        assert b.approx_eo.as_tuple() == pytest.approx(a.approx_eo.as_tuple(), abs=1e-8)


def test_image_names_and_crs(tmp_path):
    p = oriented()
    p.control_crs = "EPSG:2056"
    out = opk.write(p, None, tmp_path / "eo.csv", names="image")[0]
    text = out.read_text()
    assert text.splitlines()[0] == "# CRS: EPSG:2056" and "8811.jpg," in text
    q = opk.read(out, into=strasbourg_project())
    assert q.control_crs == "EPSG:2056"
    assert q.photo("8938").approx_eo.X0 == pytest.approx(p.photo("8938").approx_eo.X0, abs=1e-4)


def test_metashape_and_pix4d_layouts(tmp_path):
    R = rotation_matrix(np.radians([1.0, 2.0, 3.0])).ravel()
    meta = tmp_path / "meta.txt"
    meta.write_text("# Cameras (5)\n# PhotoID, X, Y, Z, Omega, Phi, Kappa, r11, r12, r13, r21, r22, r23, r31, r32, r33\n"
                    "8811.jpg\t999660.1\t112368.2\t1916.3\t1.0\t2.0\t3.0\t" + "\t".join(map(str, R)) + "\n")
    q = opk.read(meta, into=strasbourg_project())
    assert q.photo("8811").approx_eo.as_tuple() == pytest.approx((999660.1, 112368.2, 1916.3, 1.0, 2.0, 3.0))
    pix = tmp_path / "pix4d.txt"
    pix.write_text("imageName X Y Z Omega Phi Kappa\n8936 1000062.21 112625.18 1916.50 0.1 -0.2 -90.5\n"
                   "other.jpg 1 2 3 0 0 0\n")
    q = opk.read(pix, into=strasbourg_project())
    assert q.photo("8936").approx_eo.kappa_deg == -90.5
    assert sum(ph.approx_eo is not None for ph in q.photos) == 1
    with pytest.raises(FormatError, match=r"pix4d.txt:3: image other.jpg matches no photo"):
        opk.read(pix, into=strasbourg_project(), strict="yes")


def test_malformed(tmp_path):
    f = tmp_path / "bad.txt"
    base = strasbourg_project()
    for text, where, what in [
        ("8811 1 2 3 4 5\n", "bad.txt:1", "6 fields"),
        ("8811, 1, 2, 3, 4, x5, 6\n", "bad.txt:1:6", "phi 'x5' is not a number"),
        ("8811 1 2 3 4 5 6\n8811 1 2 3 4 5 6\n", "bad.txt:2", "already given at line 1"),
        ("nope 1 2 3 4 5 6\n", "bad.txt", "no image name matches"),
    ]:
        f.write_text(text)
        with pytest.raises(FormatError) as err:
            opk.read(f, into=base)
        assert where in str(err.value) and what in str(err.value), str(err.value)
    with pytest.raises(FormatError, match="existing project"):
        opk.read(f)
    with pytest.raises(FormatError, match="no orientation"):
        opk.write(strasbourg_project(), None, tmp_path / "x.txt")


def test_report_orientation_preferred(tmp_path):
    class Report:  # the attributes exporters read from a SolveReport
        photos = {"8937": ExteriorOrientation(1.0, 2.0, 3.0, 0.0, 0.0, 45.0)}
        points = {}

    out = opk.write(oriented(), Report(), tmp_path / "r.txt")[0]
    rows = [l for l in out.read_text().splitlines() if not l.startswith("#")]
    assert rows == ["8937, 1.0000, 2.0000, 3.0000, 0.00000000, 0.00000000, 45.00000000"]
