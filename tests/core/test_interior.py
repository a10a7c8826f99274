"""Interior orientation from fiducials (core.interior) on the Calgary pair and on synthetic scans.

The Calgary comparator readings (``ComparatorFiducialObs.csv``, ``image_2?_obs.txt``)
are in scanner pixels of about 11.9 um with the *row negated* (x = column,
y = -row: every y is negative); here they become (column, row) pixels by flipping y.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from triplet_at.core.interior import RefinementError, interior_orientation
from triplet_at.core.model import Camera, Measurement, Photo, Project
from triplet_at.core.refinement import RefinementError as ReexportedError
from triplet_at.core.refinement import predict_pixels, refine_photo

DATA = Path(__file__).resolve().parents[2] / "resources" / "calgary_pair"


def calgary_camera() -> Camera:
    cal = np.genfromtxt(DATA / "ImageFiducialObs.csv", delimiter=",", skip_header=1, encoding="utf-8-sig")
    return Camera("rc", 153.358, (-0.006, 0.006), fiducials_mm={str(int(r[0])): (r[1], r[2]) for r in cal})


def calgary_photo(photo: str) -> Photo:
    """Photo 27 or 28 with its 8 fiducials and points 100-105 as (column, row) pixels."""
    comp = np.genfromtxt(DATA / "ComparatorFiducialObs.csv", delimiter=",", skip_header=1, encoding="utf-8-sig")
    cx, cy = (1, 2) if photo == "27" else (3, 4)
    assert (comp[:, cy] < 0).all()  # the comparator's y is -row
    ms = [Measurement(str(int(r[0])), r[cx], -r[cy], "px", kind="fiducial") for r in comp]
    obs = np.loadtxt(DATA / f"image_{photo}_obs.txt")
    ms += [Measurement(str(int(r[0])), r[1], -r[2], "px", kind="tie") for r in obs]
    return Photo(photo, "rc", measurements=ms)


@pytest.mark.parametrize("photo_id, sigma0", [("27", 4.742), ("28", 5.107)])
def test_calgary_affine_against_published_fiducial_coordinates(photo_id, sigma0):
    cam, photo = calgary_camera(), calgary_photo(photo_id)
    io = interior_orientation(cam, photo, "affine")
    assert io.redundancy == 10
    assert io.sigma0_um == pytest.approx(sigma0, abs=0.005)  # independent hand fit, see the docstring
    assert max(np.hypot(*v) for v in io.residuals_um.values()) < 10.0
    obs = np.loadtxt(DATA / f"image_{photo_id}_obs.txt")
    published = np.loadtxt(DATA / f"image_{photo_id}_fid.txt")
    ours = io.transform(np.column_stack([obs[:, 1], -obs[:, 2]]))
    # The published file was transformed with another operator's fiducial readings (integer
    # pixels, 0.25-2 px from the csv ones); the difference is a smooth affine of ~10 um,
    # the size of the fiducials' own residuals -- not the 0.01 um of the printed digits.
    diff_um = (ours - published[:, 1:]) * 1e3
    assert np.abs(diff_um).max() < 20.0
    assert diff_um.std(axis=0).max() < 3.0  # nearly one shift over the points: a datum, not noise


def test_affine_reproduces_published_file_to_its_digits_when_fitted_to_it():
    """The published (obs -> fid) pairs are one exact affine: our fit finds it to 0.005 um."""
    obs = np.loadtxt(DATA / "image_27_obs.txt")
    fid = np.loadtxt(DATA / "image_27_fid.txt")
    cam = Camera("c", 153.358, fiducials_mm={str(int(r[0])): (r[1], r[2]) for r in fid})
    photo = Photo("27", "c", measurements=[Measurement(str(int(r[0])), r[1], -r[2], "px", kind="fiducial") for r in obs])
    io = interior_orientation(cam, photo, "affine")
    assert max(abs(c) for v in io.residuals_um.values() for c in v) < 0.005


def test_calgary_models_ordered_and_inverse_round_trip():
    cam, photo = calgary_camera(), calgary_photo("27")
    fits = {m: interior_orientation(cam, photo, m) for m in ("similarity", "affine", "projective")}
    assert [fits[m].redundancy for m in fits] == [12, 10, 8]
    # more parameters: a smaller residual sum of squares (nested models)
    ss = {m: sum(vx * vx + vy * vy for vx, vy in f.residuals_um.values()) for m, f in fits.items()}
    assert ss["similarity"] > ss["affine"] >= ss["projective"]
    px = np.array([[9460.0, 2292.0], [100.0, 20000.0], [19000.0, 500.0]])
    for f in fits.values():
        np.testing.assert_allclose(f.inverse(f.transform(px)), px, atol=1e-8)
    # the scan is about 11.9 um a pixel
    d = fits["similarity"].transform(np.array([[0.0, 0.0], [1000.0, 0.0]]))
    assert np.hypot(*(d[1] - d[0])) == pytest.approx(11.9, abs=0.05)


def synthetic_scan(model: str, noise_um: float = 0.0, seed: int = 1):
    """A camera with 8 fiducials and a photo whose scan follows a known transformation."""
    fids = {"1": (-106, -106), "2": (106, 106), "3": (-106, 106), "4": (106, -106),
            "5": (-112, 0), "6": (112, 0), "7": (0, 112), "8": (0, -112)}
    cam = Camera("c", 153.0, fiducials_mm=fids)
    rng = np.random.default_rng(seed)
    xy = np.array(list(fids.values()), float) + rng.normal(0, noise_um * 1e-3, (8, 2))
    # truth: mm -> pixels with 12.5 um, rotation 0.7 deg, shear, offset, (a tilt for the projective)
    a = np.array([[80.0, 0.98], [-1.1, -80.3]])
    t = np.array([10000.0, 9800.0])
    px = xy @ a.T + t
    if model == "projective":
        px = px / (1.0 + 2e-5 * xy[:, :1] - 1e-5 * xy[:, 1:])
    if model == "similarity":
        a = np.array([[80.0, 1.0], [1.0, -80.0]])
        px = xy @ a.T + t
    photo = Photo("p1", "c", measurements=[Measurement(k, u, v, "px", kind="fiducial") for k, (u, v) in zip(fids, px)])
    return cam, photo


@pytest.mark.parametrize("model", ["similarity", "affine", "projective"])
def test_each_model_recovers_its_own_truth_exactly(model):
    cam, photo = synthetic_scan(model)
    io = interior_orientation(cam, photo, model)
    assert max(abs(c) for v in io.residuals_um.values() for c in v) < 1e-6
    assert io.sigma0_um < 1e-6


def test_affine_cannot_absorb_a_projective_scan():
    cam, photo = synthetic_scan("projective")
    io = interior_orientation(cam, photo, "affine")
    assert io.max_residual_um() > 5.0
    assert interior_orientation(cam, photo, "projective").max_residual_um() < 1e-6


def test_sigma0_estimates_fiducial_noise():
    s = [interior_orientation(*synthetic_scan("affine", 3.0, seed), "affine").sigma0_um for seed in range(40)]
    assert np.mean(s) == pytest.approx(3.0, rel=0.15)


def test_warnings_name_photo_and_fiducial_over_threshold():
    cam, photo = synthetic_scan("affine")
    photo.measurements[2].x += 4.0  # 4 px (50 um) on fiducial 3
    io = interior_orientation(cam, photo, "affine")
    msgs = io.warnings(15.0)
    assert msgs and all("photo p1" in m for m in msgs)
    assert any("fiducial 3 " in m for m in msgs)
    assert io.warnings(1000.0) == []


@pytest.mark.parametrize("model, need", [("similarity", 2), ("affine", 3), ("projective", 4)])
def test_too_few_fiducials_is_a_clear_error(model, need):
    cam, photo = synthetic_scan(model)
    photo.measurements = photo.measurements[: need - 1]
    with pytest.raises(RefinementError, match=rf"photo p1: the {model} .* at least {need} .*{need - 1} measured"):
        interior_orientation(cam, photo, model)
    assert RefinementError is ReexportedError


def test_collinear_fiducials_are_a_clear_error():
    cam, photo = synthetic_scan("affine")
    photo.measurements = [m for m in photo.measurements if m.point_id in ("5", "6", "1")]
    photo.measurements[2].x, photo.measurements[2].y = 0.5 * (photo.measurements[0].x + photo.measurements[1].x), \
        0.5 * (photo.measurements[0].y + photo.measurements[1].y)
    with pytest.raises(RefinementError, match="photo p1: .*collinear"):
        interior_orientation(cam, photo, "affine")


def test_inactive_and_unknown_fiducials():
    cam, photo = synthetic_scan("affine")
    photo.measurements[0].active = False
    photo.measurements.append(Measurement("F9", 5.0, 5.0, "px", kind="fiducial"))
    io = interior_orientation(cam, photo, "affine")
    assert io.fiducial_ids == ["2", "3", "4", "5", "6", "7", "8"]
    assert any("F9" in w for w in io.warnings(15.0))


def test_refine_photo_uses_interior_orientation_and_predict_inverts_it():
    cam, photo = calgary_camera(), calgary_photo("28")
    project = Project(cameras={"rc": cam}, photos=[photo])
    project.settings.io_model = "affine"
    refined = refine_photo(project, photo)
    assert refined.interior is not None and refined.interior.model == "affine"
    assert [m.point_id for m in refined.measurements] == ["100", "101", "102", "103", "104", "105"]
    fid = refined.interior.transform(np.array([[m.x, m.y] for m in refined.measurements]))
    np.testing.assert_allclose(refined.xy_mm, fid - np.array([-0.006, 0.006]), atol=1e-12)  # no distortion set
    back = predict_pixels(project, photo, refined.xy_mm)
    np.testing.assert_allclose(back, [[m.x, m.y] for m in refined.measurements], atol=1e-7)


def test_refine_photo_reports_fiducial_warnings_and_missing_fiducials():
    cam, photo = synthetic_scan("affine")
    cam.pixel_size_mm = 0.0125
    photo.measurements[2].x += 4.0
    photo.measurements.append(Measurement("P1", 10000.0, 9800.0, "px"))
    project = Project(cameras={"c": cam}, photos=[photo])
    refined = refine_photo(project, photo)
    assert any("fiducial 3 " in w for w in refined.warnings)
    np.testing.assert_allclose(refined.xy_mm, [[0.0, 0.0]], atol=0.05)  # the scan's centre is the fiducial centre
    photo.measurements = [m for m in photo.measurements if m.kind != "fiducial"]
    refined = refine_photo(project, photo)
    assert refined.interior is None and any("no fiducials measured" in w for w in refined.warnings)
    photo.measurements.append(Measurement("1", 100.0, 100.0, "px", kind="fiducial"))
    with pytest.raises(RefinementError, match="photo p1: the affine .* 1 measured \\(1\\)"):
        refine_photo(project, photo)
