"""The grand adjustment against DBAT's published Strasbourg results, synthetic truth and a dense reference.

Angle convention: DBAT's omega, phi, kappa agree with ours in sign and order (M = R3(kappa)
R2(phi) R1(omega)); the adjusted angles match to the printed 1e-6 degree, so no conversion is
needed. DBAT's projection centres are in the control frame shifted by (999779.506, 112260.591,
139.832).

With the camera as printed in the reports (c = 123.939 mm) our projection centres are 2.75-2.80
mm lower in Z than DBAT's (and +0.3 mm in X), the same on all five photos and in op0 and op1,
while angles, adjusted control and standard deviations agree. The cause is the camera constant's
printed precision: a common Z0 offset of 1.56e-6 of the flying height is a 1.56e-6 change of c,
and c = 123.939193 mm (0.19 um more than printed, inside the rounding of "123.939") removes it
on both mark sets (Z0 within 0.01 mm; test below). PhotoModeler's own report of the same
adjustment (weighted-op0-pmreport.txt) has Zc within 4 um of DBAT's, so the offset is in the
camera both share, not in DBAT's solver. Ruled out: DBAT stopping early (4 iterations,
relative tolerance 1e-6: PhotoModeler's independent solution agrees with it; our v'Pv at DBAT's
EO is 2.7e-3 above our minimum, not at DBAT's reported value, so the models differ, not the
convergence), a half-pixel convention (moves X0, Y0 by 6-11 mm, Z0 hardly), the rounded
resolution 166.667 px/mm (a 2.0e-6 scale: +0.8 mm the other way), the format/image-size ratio
(53.148/8858 = 77.976/12996 = 0.006 exactly), the shift (the control matches to < 1 mm).
sigma0 stays 1.5e-6 relative below DBAT's (v'Pv 2e-4 lower) with either c.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from triplet_at.core.bundle import BundleConfig, _Problem, bundle_adjust, control_from_project
from triplet_at.core.observations import collect
from triplet_at.core.report import FLAG_BLUNDER, SolveError
from triplet_at.core.samples import RESOURCES, strasbourg_project
from triplet_at.core.solve import solve_project
from triplet_at.core.sparse_normal import (Factor, back_substitute, covariance_blocks, normal_blocks, observation_cofactor,
                                reduced_system)
from triplet_at.core.synthetic import make_strip

SHIFT = np.array([999779.506, 112260.591, 139.832])
REFERENCE = RESOURCES / "strasbourg" / "reference"
PHOTOS = ["8811", "8936", "8937", "8938", "9111"]


def parse_dbat(path: Path):
    """Photo values and deviations (X0 Y0 Z0 m, omega phi kappa deg), sigma0, redundancy, posterior control."""
    text = path.read_text()
    sigma0 = float(re.search(r"Sigma0:\s+([\d.]+)", text).group(1))
    redundancy = int(re.search(r"Redundancy\s+(\d+)", text).group(1))
    n_params = int(re.search(r"Number of params:\s+(\d+)", text).group(1))
    photos = {}
    for block in re.split(r"\n\s+Photo \d+: ", text)[1:]:
        pid = block.split(".jpg")[0]
        vals = {}
        for name in ("Omega", "Phi", "Kappa", "Xc", "Yc", "Zc"):
            m = re.search(name + r":\s+Value:\s+(-?[\d.]+) \w+\s+Deviation:\s+([\d.]+)", block)
            vals[name] = (float(m.group(1)), float(m.group(2)))
        order = ("Xc", "Yc", "Zc", "Omega", "Phi", "Kappa")
        photos[pid] = (np.array([vals[n][0] for n in order]), np.array([vals[n][1] for n in order]))
    post = text.split("Posterior")[1].split("Diff")[0]
    control = {}
    for line in post.splitlines()[2:]:
        f = [s.strip() for s in line.split(",")]
        if len(f) >= 8 and f[0].isdigit():
            control[f[0]] = (np.array([float(v) for v in f[1:4]]), np.array([float(v) for v in f[4:7]]))
    return sigma0, redundancy, n_params, photos, control


@pytest.mark.parametrize("marks", ["op0", "op1"])
def test_strasbourg_matches_dbat(marks):
    sigma0, redundancy, n_params, ref, ref_control = parse_dbat(REFERENCE / f"weighted-{marks}-dbatreport.txt")
    # DBAT does no data snooping (our snooping tests the control too and takes out 410 Y, w 3.7: see
    # tests/test_bundle_scale.py), so the same model as DBAT's is the adjustment without it
    report = solve_project(strasbourg_project(marks, "weighted"), "bundle", BundleConfig(snooping=False))
    assert report.converged and report.usable
    assert report.redundancy == redundancy
    assert report.sigma0 == pytest.approx(sigma0, abs=3e-6)
    assert report.counts["unknowns"] == n_params
    assert not report.details["removed"]  # DBAT rejects nothing either
    assert report.global_test.passed and report.global_test.redundancy == redundancy
    for pid in PHOTOS:
        value, dev = ref[pid]
        ours = np.array(report.photos[pid].as_tuple())
        ours[:3] -= SHIFT
        np.testing.assert_allclose(ours[3:], value[3:], atol=5e-6)  # degrees, printed to 1e-6
        np.testing.assert_allclose(ours[:2], value[:2], atol=1.0e-3)  # m
        assert abs(ours[2] - value[2]) < 3.0e-3  # the documented 2.75-2.80 mm of the printed camera constant
        np.testing.assert_allclose(report.photo_sigmas[pid], dev, rtol=0.01, atol=0.006 * dev.max() * 0)
        # DBAT's high correlations: Phi-Xc and Omega-Yc on every photo
        pairs = {(a, b): rho for a, b, rho in report.details["correlations"][pid]}
        assert pairs[("X0", "phi")] > 0.99 and pairs[("Y0", "omega")] < -0.99
    for pid, (xyz, std) in ref_control.items():
        ours = report.points[pid] - SHIFT
        np.testing.assert_allclose(ours, xyz, atol=1.2e-3)  # printed to 1 mm
        np.testing.assert_allclose(report.point_sigmas[pid], std, rtol=0.02, atol=3e-4)
    # redundancy numbers of all observations (image and control) add up to the redundancy
    r_img = np.nansum(report.residuals.r)
    r_ctrl = sum(np.nansum(v) for v in report.details["control_redundancy"].values())
    assert r_img + r_ctrl == pytest.approx(redundancy, abs=1e-6)


DBAT_CAMERA_CONSTANT_MM = 123.939193  # fitted to DBAT's op0 centres; prints as DBAT's "123.939 mm"


@pytest.mark.parametrize("marks", ["op0", "op1"])
def test_strasbourg_z_offset_is_the_printed_camera_constant(marks):
    """With c = 123.939193 mm instead of the printed 123.939 the centres match DBAT's to 0.5 mm (Z0 to 0.02 mm)."""
    _, _, _, ref, _ = parse_dbat(REFERENCE / f"weighted-{marks}-dbatreport.txt")
    project = strasbourg_project(marks, "weighted")
    project.cameras["sxb"].focal_mm = DBAT_CAMERA_CONSTANT_MM
    report = solve_project(project, "bundle", BundleConfig(tolerance=1e-14, snooping=False))  # DBAT: no snooping
    for pid in PHOTOS:
        ours = np.array(report.photos[pid].as_tuple())
        ours[:3] -= SHIFT
        value = ref[pid][0]
        assert abs(ours[2] - value[2]) < 2e-5  # m: the 2.8 mm offset is gone
        np.testing.assert_allclose(ours[:2], value[:2], atol=5e-4)
        np.testing.assert_allclose(ours[3:], value[3:], atol=3e-6)


def test_strasbourg_fixed_control_holds_the_points():
    report = solve_project(strasbourg_project("op0", "fixed"), "bundle")
    assert report.counts["unknowns"] == 30
    assert report.redundancy == 94 - 30
    for c in report.control_residuals:
        assert abs(c.dX) + abs(c.dY) + abs(c.dZ) == 0.0
    assert all(np.all(s == 0) for s in report.point_sigmas.values())
    assert report.sigma0 > 0.9


def _strip(n=10, seed=3, **kw):
    """A strip with the extra points and every third check point kept (the others made ties).

    make_strip makes half of the non-control points check points; check points stay out of
    the adjustment, and with so many of them left out a strip of 3-point columns can fall
    apart into pieces joined by single points (a real datum defect).
    """
    s = make_strip(n, seed=seed, extra_points=True, **kw)
    checks = sorted(g.id for g in s.project.points.values() if g.role == "check")
    for pid in checks[1::3] + checks[2::3]:
        s.project.points[pid].role = "tie"
        for ph in s.project.photos:
            for m in ph.measurements:
                if m.point_id == pid:
                    m.kind = "tie"
    return s


def test_synthetic_strip_recovers_truth_within_its_sigmas():
    s = _strip(10, seed=3)
    report = solve_project(s.project, "bundle")
    assert report.converged and not report.details["removed"]
    # sigma0 in the 99.9 % chi-square band of its redundancy
    red = report.redundancy
    assert red > 20
    assert 1 - 3.3 * math.sqrt(0.5 / red) < report.sigma0 < 1 + 3.3 * math.sqrt(0.5 / red)
    z = []
    for pid, eo in report.photos.items():
        d = np.array(eo.as_tuple()) - np.array(s.truth_eo[pid].as_tuple())
        d[3:] = (d[3:] + 180) % 360 - 180
        z.extend(d / report.photo_sigmas[pid])
    for pid, X in report.points.items():
        z.extend((X - s.truth_points[pid]) / report.point_sigmas[pid])
    z = np.abs(np.array(z))
    assert z.max() < 4.5
    assert 0.4 < np.sqrt(np.mean(z ** 2)) < 1.6
    # check points: intersected minus truth, small compared with the image noise at this scale
    assert report.check_residuals
    rmse = report.check_rmse_m
    assert max(rmse) < 0.5
    r = report.residuals.r
    assert np.all((r[np.isfinite(r)] >= 0) & (r[np.isfinite(r)] <= 1))


def test_kappa_anywhere_automatic_start():
    s = _strip(8, seed=5, heading_deg=137.0)
    report = solve_project(s.project, "bundle")
    assert report.converged
    for pid, eo in report.photos.items():
        dk = (eo.kappa_deg - s.truth_eo[pid].kappa_deg + 180) % 360 - 180
        assert abs(dk) < 0.05


def test_data_snooping_finds_a_planted_blunder():
    s = _strip(10, seed=7)
    project = s.project
    clean = solve_project(project, "bundle")
    res = clean.residuals
    # the best-checked image (largest redundancy number in y) of a tie point
    ties = [i for i in range(len(res)) if project.point_role(res.point_ids[i]) == "tie"]
    i = max(ties, key=lambda i: res.r[i, 1])
    assert res.r[i, 1] > 0.4
    photo, point = res.photo_ids[i], res.point_ids[i]
    m = project.photo(photo).find(point)
    m.y += 0.050  # 50 um on the film (measurements are fiducial-frame mm)
    report = solve_project(project, "bundle")
    removed = report.details["removed"]
    assert removed and (removed[0]["photo"], removed[0]["point"], removed[0]["axis"]) == (photo, point, "y")
    assert len(removed) <= 2
    k = [j for j in range(len(report.residuals)) if report.residuals.photo_ids[j] == photo
         and report.residuals.point_ids[j] == point][0]
    assert report.residuals.flags[k] == FLAG_BLUNDER
    assert report.residuals.v_um[k, 1] == pytest.approx(50.0, abs=15.0)  # the blunder shows in the residual
    assert report.sigma0 == pytest.approx(clean.sigma0, rel=0.25)
    # the robust option down-weights and removes the same observation
    robust = solve_project(project, "bundle", BundleConfig(robust="huber", snooping=False))
    low = min(robust.details["downweighted"], key=lambda d: d["factor"])
    assert (low["photo"], low["point"], low["axis"]) == (photo, point, "y") and low["factor"] < 0.6
    danish = solve_project(project, "bundle", BundleConfig(robust="danish"))
    assert (photo, point) in {(d["photo"], d["point"]) for d in danish.details["removed"]}


def test_datum_defects_are_named():
    s = _strip(6, seed=2)
    p = s.project.copy()
    for g in p.points.values():
        if g.role == "control":
            g.role = "tie"
    with pytest.raises(SolveError, match="datum defect"):
        solve_project(p, "bundle", BundleConfig(initial="given", initial_eo=s.truth_eo))
    # one photo with nothing usable
    p = s.project.copy()
    victim = p.photos[3]
    for m in victim.measurements:
        m.active = False
    with pytest.raises(SolveError) as err:
        solve_project(p, "bundle", BundleConfig(initial_eo=s.truth_eo))
    assert victim.id in str(err.value) and victim.id in err.value.photos


def test_photo_that_cannot_be_started_is_named():
    p = strasbourg_project("op0", "weighted")
    # no control on 9111 any more: only tie rays to nothing -> cannot start
    for g in list(p.points.values()):
        seen = [ph.id for ph in p.photos if ph.find(g.id)]
        if seen == ["9111"] or "9111" in seen:
            pass
    ph = p.photo("9111")
    ph.measurements = [m for m in ph.measurements][:1]
    with pytest.raises(SolveError, match="9111"):
        solve_project(p, "bundle")


def _small_problem():
    s = make_strip(4, seed=11, extra_points=True, control="all")
    obs = collect(s.project)
    ctrl = control_from_project(s.project, obs.point_ids, BundleConfig())
    ids = obs.photo_ids
    eo = np.array([[*s.truth_eo[p].as_tuple()[:3], *np.radians(s.truth_eo[p].as_tuple()[3:])] for p in ids])
    rng = np.random.default_rng(0)
    eo += np.concatenate([rng.normal(0, 2.0, (len(ids), 3)), rng.normal(0, 0.01, (len(ids), 3))], axis=1)
    X = np.array([s.truth_points[p] for p in obs.point_ids]) + rng.normal(0, 1.0, (len(obs.point_ids), 3))
    offset = np.round(np.nanmean(ctrl.xyz, axis=0))
    prob = _Problem(obs, ctrl, None, np.zeros((len(ids), 6), bool), offset)
    return prob, eo - np.r_[offset, 0, 0, 0], X - offset


def test_jacobian_matches_finite_differences():
    prob, eo, X = _small_problem()
    v, A_c, A_p, _ = prob.linearise(eo, X)
    h = 1e-6
    for k in range(2):
        for e in range(6):
            d = np.zeros_like(eo)
            d[k, e] = h
            num = -(prob.linearise(eo + d, X)[0] - prob.linearise(eo - d, X)[0]) / (2 * h)
            sel = prob.cam == k
            np.testing.assert_allclose(num[sel], A_c[sel, :, e], rtol=1e-5, atol=1e-7)
    for j in range(3):
        for a in range(3):
            d = np.zeros_like(X)
            d[j, a] = h
            num = -(prob.linearise(eo, X + d)[0] - prob.linearise(eo, X - d)[0]) / (2 * h)
            sel = prob.pt == j
            np.testing.assert_allclose(num[sel], A_p[sel, :, a], rtol=1e-5, atol=1e-7)


def test_schur_solution_and_covariance_match_a_dense_reference():
    prob, eo, X = _small_problem()
    st = prob.st
    v, A_c, A_p, _ = prob.linearise(eo, X)
    weight = np.repeat((1 / prob.sigma[:, :1] ** 2), 2, axis=1)
    pv, _ = prob.direct_residuals(eo, X)
    no_prior = np.zeros((prob.n_cam, 6))
    nb = normal_blocks(st, A_c, A_p, weight, v, prob.ctrl_weight, pv, no_prior, no_prior)
    blocks, rhs, Vinv, _ = reduced_system(st, nb)
    factor = Factor(st, blocks)
    dc = factor.solve(rhs)
    dp = back_substitute(st, nb, Vinv, dc)
    cov = covariance_blocks(st, factor, nb, Vinv)
    q = observation_cofactor(st, A_c, A_p, cov)
    # dense: all unknowns, image rows and control rows
    nc, npt, n = prob.n_cam, prob.n_pt, len(prob.cam)
    u = 6 * nc + 3 * npt
    A = np.zeros((2 * n + 3 * npt, u))
    for i in range(n):
        A[2 * i:2 * i + 2, 6 * prob.cam[i]:6 * prob.cam[i] + 6] = A_c[i]
        A[2 * i:2 * i + 2, 6 * nc + 3 * prob.pt[i]:6 * nc + 3 * prob.pt[i] + 3] = A_p[i]
    A[2 * n:, 6 * nc:] = np.eye(3 * npt)
    P = np.concatenate([weight.ravel(), prob.ctrl_weight.ravel()])
    l = np.concatenate([v.ravel(), pv.ravel()])
    N = A.T @ (P[:, None] * A)
    x = np.linalg.solve(N, A.T @ (P * l))
    np.testing.assert_allclose(dc, x[:6 * nc], rtol=1e-7, atol=1e-9 * np.abs(x).max())
    np.testing.assert_allclose(dp.ravel(), x[6 * nc:], rtol=1e-7, atol=1e-9 * np.abs(x).max())
    Q = np.linalg.inv(N)
    for k in range(nc):
        np.testing.assert_allclose(cov.cam[k], Q[6 * k:6 * k + 6, 6 * k:6 * k + 6], rtol=1e-6,
                                   atol=1e-9 * np.abs(Q[6 * k:6 * k + 6, 6 * k:6 * k + 6]).max())
    for j in range(npt):
        b = 6 * nc + 3 * j
        np.testing.assert_allclose(cov.point[j], Q[b:b + 3, b:b + 3], rtol=1e-6, atol=1e-12)
    for i in range(n):
        k, j = prob.cam[i], prob.pt[i]
        np.testing.assert_allclose(cov.cam_point[i], Q[6 * k:6 * k + 6, 6 * nc + 3 * j:6 * nc + 3 * j + 3],
                                   rtol=1e-6, atol=1e-9 * np.abs(Q).max())
    Qll = np.einsum("ij,jk,ik->i", A, Q, A)[:2 * n].reshape(n, 2)
    np.testing.assert_allclose(q, Qll, rtol=1e-6, atol=1e-15)


def test_superlu_path_agrees_with_band_path(monkeypatch):
    import triplet_at.core.sparse_normal as sn
    s = _strip(8, seed=4)
    band = solve_project(s.project, "bundle")
    monkeypatch.setattr(sn, "BAND_STORAGE_FACTOR", -1e9)
    lu = solve_project(s.project, "bundle")
    assert lu.sigma0 == pytest.approx(band.sigma0, rel=1e-9)
    for pid in band.photos:
        np.testing.assert_allclose(lu.photo_sigmas[pid], band.photo_sigmas[pid], rtol=1e-6)
        np.testing.assert_allclose(lu.photos[pid].as_tuple(), band.photos[pid].as_tuple(), atol=1e-7)


def test_array_interface_with_given_start():
    s = _strip(6, seed=9)
    obs = collect(s.project)
    ctrl = control_from_project(s.project, obs.point_ids, BundleConfig())
    eo = np.array([[*s.truth_eo[p].as_tuple()[:3], *np.radians(s.truth_eo[p].as_tuple()[3:])] for p in obs.photo_ids])
    res = bundle_adjust(obs, eo + 0.001, None, ctrl, BundleConfig(snooping=False))
    assert res.converged and res.redundancy > 0
    assert res.cam_cov.shape == (len(obs.photo_ids), 6, 6)
    assert np.isfinite(res.points[res.point_used]).all()


def test_band_selected_inverse_matches_column_solves():
    from triplet_at.core.sparse_normal import Factor as F

    prob, eo, X = _small_problem()
    st = prob.st
    v, A_c, A_p, _ = prob.linearise(eo, X)
    weight = np.repeat((1 / prob.sigma[:, :1] ** 2), 2, axis=1)
    pv, _ = prob.direct_residuals(eo, X)
    no_prior = np.zeros((prob.n_cam, 6))
    nb = normal_blocks(st, A_c, A_p, weight, v, prob.ctrl_weight, pv, no_prior, no_prior)
    blocks, _, _, _ = reduced_system(st, nb)
    f = F(st, blocks)
    assert f.cb is not None
    takahashi = f._band_inverse_blocks()
    E = np.eye(f.N)
    Sinv = f.solve(E)
    for b, (k, l) in enumerate(zip(st.block_row, st.block_col)):
        np.testing.assert_allclose(takahashi[b], Sinv[6 * k:6 * k + 6, 6 * l:6 * l + 6], rtol=1e-7,
                                   atol=1e-10 * np.abs(Sinv).max())


def test_correlation_warnings_one_line_per_pair_of_elements():
    """X0-phi and Y0-omega are correlated on every photo of a narrow-angle block: one line each, with the count
    and the strongest photos, not one line per photo burying the other warnings."""
    from triplet_at.core.bundle import correlation_warnings

    per_photo = {f"p{i}": [("X0", "phi", 0.990 + i / 1000), ("Y0", "omega", -0.980 - i / 1000)] for i in range(6)}
    per_photo["q"] = [("Z0", "kappa", 0.96)]
    lines = correlation_warnings(per_photo)
    assert len(lines) == 3
    assert lines[0] == ("correlation X0-phi above 95 % on 6 photos: p5 99.5 %, p4 99.4 %, p3 99.3 %, p2 99.2 % "
                        "and 2 more")
    assert lines[1].startswith("correlation Y0-omega above 95 % on 6 photos: p5 -98.5 %")
    assert lines[2] == "correlation Z0-kappa above 95 % on 1 photo: q 96.0 %"
    assert correlation_warnings({}) == []
