"""DBAT's camera calibration (tests/data/dbat-camcal) reproduced with core.camera_model's
backward models 1-5: sigma0, camera constant, principal point, K1-K3, P1-P2 and the aspect
term with their standard deviations, to the digits DBAT prints.

The self-calibrating bundle is the test harness ``_selfcal_reference`` (scipy's
least_squares with the analytic partials); the PhotoModeler export is read by
``core.formats.pmexport`` (``core.formats.photomodeler`` reads the "2D points" CSV
only), the control by ``core.formats.photomodeler.read_dbat_control``.
Run this file as a script to print the comparison table.
"""
from __future__ import annotations

import re
import sys
from decimal import Decimal
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _selfcal_reference import dbat_camcal_problem, solve  # noqa: E402

from triplet_at.core.camera_model import DBATBackward, camera_from_parameters  # noqa: E402
from triplet_at.core.formats import FormatError  # noqa: E402
from triplet_at.core.formats.photomodeler import read_dbat_control, read_marks  # noqa: E402
from triplet_at.core.formats.pmexport import read_pmexport  # noqa: E402
from triplet_at.core.model import Camera  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data" / "dbat-camcal"
MODELS = (1, 2, 3, 4, 5)
PARAMS = ("c", "px", "py", "K1", "K2", "K3", "P1", "P2", "as")
HEADS = {"c": "Camera Constant", "px": "px - principal point x", "py": "py - principal point y",
         "K1": "K1 - radial distortion 1", "K2": "K2 - radial distortion 2", "K3": "K3 - radial distortion 3",
         "P1": "P1 - decentering distortion 1", "P2": "P2 - decentering distortion 2",
         "as": "as - off-unit aspect parameter"}


def dbat_report(model: int) -> dict:
    """sigma0, redundancy and {parameter: (value text, deviation text or None)} of a DBAT report."""
    text = (DATA / f"camcal-dbatreport-model{model}.txt").read_text()
    out = {"sigma0": re.search(r"Sigma0:\s+(\S+)", text).group(1),
           "sigma0_px": re.search(r"Sigma0 \(pixels\):\s+(\S+)", text).group(1),
           "redundancy": int(re.search(r"Redundancy\s+(\d+)", text).group(1)),
           "calibration": re.search(r"Calibration: yes \(([^)]*)\)", text).group(1).split()}
    for name, head in HEADS.items():
        block = text.split(head + ":", 1)[1]
        value = re.search(r"Value:\s+(\S+)", block).group(1)
        dev = re.match(r"\s*Value:[^\n]*\n\s*Deviation:\s+(\S+)", block)
        out[name] = (value, dev.group(1) if dev else None)
    return out


def half_unit(printed: str) -> float:
    """Half a unit in the last printed digit of a %g-formatted number."""
    return float(Decimal(1).scaleb(Decimal(printed).as_tuple().exponent)) / 2.0


@lru_cache(maxsize=None)
def export():
    return read_pmexport(DATA / "camcal-pmexport.txt")


@lru_cache(maxsize=None)
def ours(model: int):
    control = {int(r[0]): r[2:5] for r in read_dbat_control(DATA / "camcal-fixed.txt")}
    e = export()
    pixel_mm = 5.43764 / e.image_size_px[1]  # DBAT: square pixels of the format height (0.0031911 mm)
    free = list(PARAMS) if model >= 3 else list(PARAMS[:-1])  # every parameter of the model but the skew
    return solve(dbat_camcal_problem(e, control, DBATBackward(model), free, pixel_mm))


def test_the_photomodeler_csv_reader_does_not_read_the_full_export():
    with pytest.raises(FormatError, match="no header line"):
        read_marks(DATA / "camcal-pmexport.txt")
    e = export()
    assert len(e.photos) == 21 and len(e.points) == 100 and e.marks.shape == (2074, 6)
    assert e.image_size_px == (2272, 1704)
    assert (e.photos[0].omega_deg, e.photos[0].phi_deg, e.photos[0].kappa_deg) == (-39.42, -1.181, -179.839)


@pytest.mark.parametrize("model", MODELS)
def test_dbat_camera_calibration(model):
    ref = dbat_report(model)
    res = ours(model)
    assert res.redundancy == ref["redundancy"]
    assert sorted(res.camera.free_names) == sorted({"cc": "c"}.get(n, n) for n in ref["calibration"])
    assert abs(res.sigma0 - float(ref["sigma0"])) <= half_unit(ref["sigma0"])
    assert abs(res.sigma0 * 0.1 - float(ref["sigma0_px"])) <= half_unit(ref["sigma0_px"])
    names = res.camera.model.names
    for p in PARAMS:
        value, dev = ref[p]
        k = names.index(p)
        assert abs(res.camera.values[k] - float(value)) <= half_unit(value), (model, p, res.camera.values[k], value)
        if dev is not None:
            assert abs(res.sigma_camera[k] - float(dev)) <= half_unit(dev), (model, p, res.sigma_camera[k], dev)


def test_dbat_estimated_camera_written_back():
    """Model 2's camera in the project's Camera: y-up principal point, distortion signs flipped,
    and refining the measured points with core.corrections gives DBAT's ideal coordinates."""
    from triplet_at.core.corrections import decentering_correction, radial_distortion_correction

    res = ours(2)
    base = Camera(id="C4040Z", focal_mm=7.3, pixel_size_mm=5.43764 / 1704, image_size_px=(2272, 1704))
    cam, notes = camera_from_parameters(res.camera.model, res.camera.values, base)
    assert notes == []
    assert cam.focal_mm == pytest.approx(7.4574, abs=5e-5)
    assert cam.principal_point_mm == pytest.approx((3.61589, -2.60842), abs=5e-6)
    assert cam.distortion.k1 == pytest.approx(-0.00457215, rel=1e-5)
    m = np.array([[0.5, -0.4], [6.8, -5.0], [3.6, -2.6]])
    w = m - np.array(cam.principal_point_mm)
    refined = w + radial_distortion_correction(w, cam.distortion) + decentering_correction(w, cam.distortion)
    np.testing.assert_allclose(refined, res.camera.model.ideal(m, res.camera.values)[0], atol=1e-12)
    _, notes = camera_from_parameters(ours(3).camera.model, ours(3).camera.values, base)
    assert notes and "aspect" in notes[0]


def test_dbat_high_correlation_k2_k3():
    """DBAT warns of K2-K3 at -97.9 % in every model; the covariance of the harness agrees."""
    for model in (2, 3):
        res = ours(model)
        free = res.camera.free_names
        C = res.covariance_camera
        i, j = free.index("K2"), free.index("K3")
        assert round(100 * C[i, j] / np.sqrt(C[i, i] * C[j, j]), 1) == -97.9


def comparison_table() -> str:
    rows = ["| model | quantity | DBAT | ours | DBAT sd | ours sd |", "|---|---|---|---|---|---|"]
    for model in MODELS:
        ref, res = dbat_report(model), ours(model)
        rows.append(f"| {model} | sigma0 | {ref['sigma0']} | {res.sigma0:.6g} | | |")
        for p in PARAMS:
            value, dev = ref[p]
            k = res.camera.model.names.index(p)
            if dev is None and float(value) == 0.0:
                continue
            rows.append(f"| {model} | {p} | {value} | {res.camera.values[k]:.6g} | {dev or ''} | "
                        f"{res.sigma_camera[k]:.3g} |" if dev else
                        f"| {model} | {p} | {value} | {res.camera.values[k]:.6g} | | |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(comparison_table())
