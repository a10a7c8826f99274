"""Self-calibration in the grand adjustment (``core.bundle`` with ``interior="self-calibration"``).

DBAT's camera calibration of a PhotoModeler calibration sheet (tests/data/dbat-camcal, 21 photos)
through the product's own path: the PhotoModeler export imported as a project
(``core.formats.pmexport.project_from_pmexport``), the control fixed, solved by ``core.bundle.run``
with DBAT's backward lens models 1-5; sigma0, the camera constant, the principal point, K1-K3, P1-P2
and the aspect term with their standard deviations agree with DBAT's reports to the printed digits.
"""
from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_camera_model_dbat import DATA, MODELS, PARAMS, dbat_report, half_unit  # noqa: E402

from triplet_at.core.bundle import BundleConfig, run  # noqa: E402
from triplet_at.core.formats.photomodeler import read_dbat_control  # noqa: E402
from triplet_at.core.formats.registry import IMPORTERS  # noqa: E402
from triplet_at.core.formats.pmexport import project_from_pmexport, read_pmexport  # noqa: E402
from triplet_at.core.report import SolveError  # noqa: E402


def dbat_project():
    """The product's import: ``triplet-at import pmexport camcal-pmexport.txt --set control=camcal-fixed.txt``."""
    return IMPORTERS["pmexport"].read(DATA / "camcal-pmexport.txt", control=str(DATA / "camcal-fixed.txt"))


def test_the_import_is_the_export_read_by_hand():
    project = dbat_project()
    direct = project_from_pmexport(read_pmexport(DATA / "camcal-pmexport.txt"),
                                   read_dbat_control(DATA / "camcal-fixed.txt"))
    assert project.cameras == direct.cameras and [p.id for p in project.photos] == [p.id for p in direct.photos]
    assert len(project.photos) == 21 and sum(len(p.points()) for p in project.photos) == 2074
    assert sorted(g.id for g in project.control_points()) == ["1001", "1002", "1003", "1004"]
    cam = project.cameras["camera"]
    assert cam.principal_point_mm == (3.6173, -2.6128) and cam.distortion.k1 == -0.00498


def dbat_config(model: int, **kw) -> BundleConfig:
    free = PARAMS if model >= 3 else PARAMS[:-1]  # every parameter of the model but the skew, as DBAT
    return BundleConfig(interior="self-calibration", camera_model=f"dbat{model}", calibrate=free, initial="approx",
                        snooping=False, tolerance=1e-14, max_iterations=50, **kw)


@lru_cache(maxsize=None)
def solved(model: int):
    return run(dbat_project(), dbat_config(model))


@pytest.mark.parametrize("model", MODELS)
def test_bundle_reproduces_dbat_camera_calibration(model):
    ref = dbat_report(model)
    rep = solved(model)
    assert rep.usable and rep.converged
    assert rep.redundancy == ref["redundancy"]
    assert abs(rep.sigma0 - float(ref["sigma0"])) <= half_unit(ref["sigma0"])
    cam, = rep.cameras
    assert sorted(cam.estimated) == sorted({"cc": "c"}.get(n, n) for n in ref["calibration"])
    for p in PARAMS:
        value, dev = ref[p]
        assert abs(cam.value(p) - float(value)) <= half_unit(value), (model, p, cam.value(p), value)
        if dev is not None:
            assert abs(cam.sigma(p) - float(dev)) <= half_unit(dev), (model, p, cam.sigma(p), dev)


def test_dbat_report_statistics_of_the_camera():
    """DBAT warns of K2-K3 at -97.9 %; every parameter is determinable on the sheet; the t-tests of the changes
    from PhotoModeler's camera: c (-8.3 um, t 7.9), px, K1-K3 and the aspect are significant; py and the
    decentering P1, P2 differ from PhotoModeler's insignificantly."""
    cam, = solved(3).cameras
    assert [(c.first, c.second, round(100 * c.rho, 1)) for c in cam.correlations] == [("K2", "K3", -97.9)]
    t = {x.name: x for x in cam.tests}
    assert t["c"].value == pytest.approx(7.457 - 7.4653, abs=1e-5) and t["c"].significant
    assert [n for n in t if t[n].significant] == ["c", "px", "K1", "K2", "K3", "as"]
    assert t["K2"].t == pytest.approx(20.7, abs=0.1)
    assert not cam.held
    assert all(d.determinable for d in cam.determinability) and len(cam.determinability) == 9
    assert any("K2 and K3 correlate at -97.9 %" in w for w in solved(3).warnings)
    # the redundancy numbers (with the camera's border terms in every cofactor) sum to the redundancy
    assert float(np.nansum(solved(3).residuals.r)) == pytest.approx(3725, rel=1e-8)
    # the write-back: the project's camera with the estimated constant, principal point (y up) and distortion
    assert cam.camera.focal_mm == pytest.approx(cam.value("c"))
    assert cam.camera.principal_point_mm[1] == pytest.approx(-cam.value("py"))
    assert cam.camera.distortion.k1 == pytest.approx(-cam.value("K1"))


def test_fixed_interior_is_the_start_camera():
    """interior="fixed" on the same project holds the export's camera (PhotoModeler's, printed to 4-5 digits):
    sigma0 1.815 against 1.689 with model 2's self-calibration, and no camera in the report."""
    fixed = run(dbat_project(), BundleConfig(initial="approx", snooping=False))
    assert fixed.redundancy == solved(2).redundancy + 8
    assert fixed.sigma0 > 1.05 * solved(2).sigma0
    assert fixed.cameras == []


def test_unknown_parameter_is_named():
    with pytest.raises(SolveError, match="no parameter 'k9'"):
        run(dbat_project(), BundleConfig(interior="self-calibration", camera_model="dbat2", calibrate=("c", "k9"),
                                         initial="approx"))
    with pytest.raises(SolveError, match="cannot estimate as"):
        run(dbat_project(), BundleConfig(interior="self-calibration", camera_model="dbat2", calibrate=("as",),
                                         initial="approx"))
    with pytest.raises(SolveError, match="interior must be one of"):
        BundleConfig(interior="calibrate").check()


def comparison_table() -> str:
    rows = ["| model | quantity | DBAT | bundle | DBAT sd | bundle sd |", "|---|---|---|---|---|---|"]
    for model in MODELS:
        ref, rep = dbat_report(model), solved(model)
        cam = rep.cameras[0]
        rows.append(f"| {model} | sigma0 | {ref['sigma0']} | {rep.sigma0:.5g} | | |")
        for p in PARAMS:
            value, dev = ref[p]
            if dev is None and float(value) == 0.0:
                continue
            rows.append(f"| {model} | {p} | {value} | {cam.value(p):.6g} | {dev or ''} | "
                        + (f"{cam.sigma(p):.3g} |" if dev else " |"))
    return "\n".join(rows)


if __name__ == "__main__":
    print(comparison_table())


def test_write_back_is_an_undoable_command_and_reaches_the_exports(tmp_path):
    import copy

    from triplet_at.core.commands import CommandStack
    from triplet_at.core.formats.registry import EXPORTERS
    from triplet_at.core.self_calibration import calibrated_project, write_back_command

    project = dbat_project()
    rep = solved(2)
    before = copy.deepcopy(project.cameras)
    stack = CommandStack(project)
    stack.push(write_back_command(rep))
    cam = project.cameras["camera"]
    est = rep.cameras[0]
    assert cam.focal_mm == pytest.approx(est.value("c")) and cam.principal_point_mm[0] == pytest.approx(est.value("px"))
    assert cam.distortion.k1 == pytest.approx(-est.value("K1")) and cam.pixel_size_mm == before["camera"].pixel_size_mm
    after = copy.deepcopy(project.cameras)
    stack.undo()
    assert project.cameras == before
    stack.redo()
    assert project.cameras == after
    assert write_back_command(run(dbat_project(), BundleConfig(initial="approx", snooping=False))) is None
    # COLMAP's PINHOLE camera carries the estimated constant and principal point (pixels)
    written = EXPORTERS["colmap"].write(dbat_project(), rep, tmp_path / "colmap")
    line = next(x for x in (tmp_path / "colmap" / "cameras.txt").read_text().splitlines() if not x.startswith("#"))
    fx, cx = float(line.split()[4]), float(line.split()[6])
    assert fx == pytest.approx(est.value("c") / cam.pixel_size_mm, rel=1e-9) and written
    assert cx == pytest.approx(calibrated_project(dbat_project(), rep).cameras["camera"].principal_point_mm[0]
                               / cam.pixel_size_mm, abs=1.0)
