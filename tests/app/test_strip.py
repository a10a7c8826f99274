"""The strip methods end to end: windows -> cantilever extension -> control -> resection."""
import csv
import json

import numpy as np
import pytest

from triplet_at.app.cli import main
from triplet_at.core.project_file import save_project
from triplet_at.core.report import SolveError
from triplet_at.core.samples import strasbourg_project
from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic import make_strip

DBAT_SHIFT = np.array([999779.506, 112260.591, 139.832])
# DBAT's bundle adjustment of op0 (weighted control): Xc Yc Zc (shifted), omega phi kappa (deg), sigmas of Xc Yc Zc
DBAT = {"8936": ([281.961723, 365.024164, 1776.478311, -0.128861, -0.015204, 92.623615], [0.875, 1.61, 0.221]),
        "8937": ([296.924234, 157.249352, 1770.582550, -0.171386, -0.022798, 94.401670], [0.776, 1.18, 0.111]),
        "8938": ([314.156512, -60.473052, 1767.097443, -0.114120, 0.121112, 96.144964], [0.904, 3.28, 0.241])}


def _eo_errors(report, truth):
    e = np.array([np.subtract(report.photos[p].as_tuple(), truth[p].as_tuple()) for p in report.photos])
    e[:, 3:] = (e[:, 3:] + 180) % 360 - 180
    return e


@pytest.mark.parametrize("method", ["pairs", "triplets", "quads"])
def test_noise_free_strip_is_recovered_exactly(method):
    s = make_strip(8, seed=21, image_sigma_um=0.0, control="all")
    rep = solve_project(s.project, method)
    assert rep.converged and rep.sigma0 < 1e-5
    e = _eo_errors(rep, s.truth_eo)
    assert np.abs(e[:, :3]).max() < 1e-4 and np.abs(e[:, 3:]).max() < 1e-6
    for q, x in rep.points.items():
        np.testing.assert_allclose(x, s.truth_points[q], atol=1e-4)


@pytest.mark.parametrize("method", ["pairs", "triplets", "quads"])
def test_noisy_strip_within_bands(method):
    """5 um noise, 1:9868, control at both ends: the check points within the expected error band."""
    s = make_strip(10, seed=22)
    rep = solve_project(s.project, method)
    # the windows' sigma0 is the image residuals'; the model adjustment's is lower: overlapping models
    # share images and agree better than independent ones (see core.model_adjustment)
    assert rep.converged and 0.7 < rep.details.get("window_sigma0", rep.sigma0) < 1.3 and 0.15 < rep.sigma0 < 1.3
    rmse = rep.check_rmse_m
    assert len(rep.check_residuals) >= 5
    assert max(rmse[:2]) < 0.5 and rmse[2] < 0.8, rmse
    e = _eo_errors(rep, s.truth_eo)
    assert np.sqrt((e[:, :3] ** 2).mean()) < 1.0 and np.abs(e[:, 3:]).max() < 0.05
    # counts and datum visible in the report
    k = {"pairs": 2, "triplets": 3, "quads": 4}[method]
    assert rep.counts["k"] == k and rep.counts["windows"] == 10 - k + 1
    assert rep.counts["unknowns_per_window"] == 5 + 6 * (k - 2)
    assert len(rep.details["joins"]) == 10 - k


def test_any_direction_strip_and_block():
    s = make_strip(8, seed=23, n_strips=2, kappa_deg=90, heading_deg=-90)
    rep = solve_project(s.project, "triplets")
    assert rep.converged and len(rep.details["control_fit"]) == 2
    assert max(rep.check_rmse_m) < 0.8, rep.check_rmse_m
    e = _eo_errors(rep, s.truth_eo)
    assert np.abs(e[:, 3:]).max() < 0.1


def test_blunder_reported_and_exported(tmp_path):
    s = make_strip(10, seed=24)
    photo = s.project.photos[4]
    target = s.columns[s.project.photos[5].id][1]
    photo.find(target).x += 0.060
    path = tmp_path / "s.tat"
    save_project(s.project, path)
    out = tmp_path / "exp"
    assert main(["solve", str(path), "--method", "triplets", "--export", str(out), "--save"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "triplets" and [target, "x"] in [f[1:] for f in summary["flagged"]]
    assert set(summary) >= {"method", "sigma0", "iterations", "solve_seconds", "check_rmse_m", "flagged"}
    rows = list(csv.DictReader(open(out / "residuals.csv")))
    assert list(rows[0]) == ["photo", "point", "vx_um", "vy_um", "wx", "wy", "rx", "ry", "flag"]
    flagged = [r for r in rows if r["flag"] == "blunder"]
    # three rays, one x condition: the error is detected but not located, so the tie point's three images go
    # together (each shown from the window that found it) and the summary says why
    rows_t = [r for r in flagged if r["point"] == target]
    assert len(rows_t) == 3 and max(abs(float(r["vx_um"])) for r in rows_t) > 10
    photos = list(csv.DictReader(open(out / "photos.csv")))
    assert [r["photo"] for r in photos] == [p.id for p in s.project.photos]
    assert list(photos[0]) == ["photo", "X0", "Y0", "Z0", "omega_deg", "phi_deg", "kappa_deg"]
    points = list(csv.DictReader(open(out / "points.csv")))
    assert {r["role"] for r in points} == {"control", "check", "tie"}
    from triplet_at.core.project_file import load_project

    saved = load_project(path).results["triplets"]
    assert saved["flagged"] == summary["flagged"]
    assert any(w.startswith(f"point {target}:") and "not located" in w for w in saved["warnings"])


def test_strasbourg_real_triplet_against_dbat():
    p = strasbourg_project()
    p.photos = [ph for ph in p.photos if ph.strip == 1]  # 8936, 8937, 8938: one real strip
    rep = solve_project(p, "triplets")
    assert rep.converged and rep.counts["windows"] == 1
    table = rep.counts["paper_table_first_window"]
    assert [c["unknowns"] for c in table] == [5, 0, 6]
    for pid, (ref, sig) in DBAT.items():
        e = rep.photos[pid]
        d = np.array([e.X0, e.Y0, e.Z0]) - DBAT_SHIFT - ref[:3]
        assert (np.abs(d) < 3.5 * np.array(sig)).all(), (pid, d)
        assert abs(e.kappa_deg - ref[5]) < 0.05 and abs(e.omega_deg - ref[3]) < 0.2 and abs(e.phi_deg - ref[4]) < 0.2
    # three rays: x is checked on the points of the triple overlap
    r = rep.residuals.r
    assert r[:, 0].max() > 0.2


def test_too_little_control_is_a_clear_error():
    s = make_strip(6, seed=25, control="none")
    with pytest.raises(SolveError, match="too little control"):
        solve_project(s.project, "triplets")


def test_solve_cli_errors_are_one_line(tmp_path, capsys):
    s = make_strip(6, seed=26)
    for m in s.project.photos[2].points()[:-2]:
        m.active = False
    path = tmp_path / "s.tat"
    save_project(s.project, path)
    assert main(["solve", str(path), "--method", "triplets"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the strip breaks between" in err[0] and s.project.photos[2].id in err[0]


def test_bundled_synthetic_sample_blunders_found_by_triplets():
    """The sample's two 150 um gross errors (measured in px, through the fiducials) are found by the
    triplets, and not by the pairs, which cannot check x-parallax: the y error on its photo; the x error of
    the three-ray control point 1-09C is detected but not located (one x condition), so the point is kept
    and named with its three photos."""
    import json

    from triplet_at.core.project_file import load_project
    from triplet_at.core.samples import SYNTHETIC_PROJECT

    truth = json.loads((SYNTHETIC_PROJECT.parent / "truth.json").read_text())
    planted = {(b["photo"], b["point"], b["axis"]) for b in truth["blunders"]}
    project = load_project(SYNTHETIC_PROJECT)
    tri = solve_project(project, "triplets")
    assert set(tri.residuals.flagged_axes) == {("1-06", "1-06U", "y")} == {b for b in planted if b[2] == "y"}
    assert any(w.startswith("point 1-09C: an error in x") and "not located" in w and "1-08, 1-09, 1-10" in w
               for w in tri.warnings)
    assert ("1-08", "1-09C", "x") in planted and not tri.flagged_control
    assert max(tri.check_rmse_m) < 0.5
    pairs = solve_project(project, "pairs")
    assert not planted & set(pairs.residuals.flagged_axes)


def test_divergence_names_the_bad_photo():
    s = make_strip(8, seed=5)
    rng = np.random.default_rng(0)
    bad = s.project.photos[3]
    for m in bad.points():
        m.x, m.y = rng.uniform(-100, 100, 2)
    with pytest.raises(SolveError) as e:
        solve_project(s.project, "triplets")
    assert "diverged" in str(e.value) and f"photo(s) {bad.id} in every failing triplet" in str(e.value)


def test_photos_out_of_flight_order_are_reported():
    s = make_strip(8, seed=5)
    ph = s.project.photos
    ph[2].position, ph[5].position = ph[5].position, ph[2].position
    s.project.sort_photos()
    with pytest.raises(SolveError, match="photos 1-2 and 1-6 share no point: the strip breaks between 1-2 and 1-6.*"
                                         "check the flight order"):
        solve_project(s.project, "triplets")


def test_partial_control_two_plan_and_height_points():
    """2 full control points + 3 height-only points (9 coordinates) determine the 7-parameter fit."""
    s = make_strip(8, seed=27, control="all")
    ids = list(s.project.points)
    ctrl = [q for q in ids if s.project.points[q].role == "control"]
    keep_full, keep_z = {ctrl[0], ctrl[-1]}, {ctrl[len(ctrl) // 3], ctrl[len(ctrl) // 2], ctrl[2 * len(ctrl) // 3]}
    for q in ctrl:
        g = s.project.points[q]
        if q in keep_z:
            g.role, g.X, g.Y, g.sigma_m = "vertical", None, None, (None, None, 0.1)
        elif q not in keep_full:
            g.role, g.X, g.Y, g.Z, g.sigma_m = "tie", None, None, None, (None, None, None)
    s.project.settings.strip_polynomial_degree = 0
    rep = solve_project(s.project, "triplets")
    assert rep.converged
    e = _eo_errors(rep, s.truth_eo)
    assert np.abs(e[:, :3]).max() < 5.0


def test_polynomial_weights_follow_the_axes():
    """A strip flown at 45 deg, its control bent by a known strip polynomial, X well known (1 cm) and Y
    poorly (2 m): the weighted fit in X and Y recovers the bend and keeps the X residuals at noise level."""
    from triplet_at.core.strip import StripPolynomial, apply_fit, fit_to_control

    rng = np.random.default_rng(3)
    n = 16
    model = np.column_stack([np.linspace(-1000, 1000, n), rng.uniform(-300, 300, n), rng.normal(0, 20, n)])
    c, sn = np.cos(np.pi / 4), np.sin(np.pi / 4)
    R = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
    flat = model @ R.T + [5000, 7000, 100]
    axis = np.array([c, sn])
    poly = StripPolynomial(2, flat[:, :2].mean(0), axis, 1000.0, np.array([0, 0, 3.0, 0, 0, -2.0]),
                           np.array([0, 0, 1.5, 0, 0.8]))
    noise = np.column_stack([rng.normal(0, 0.01, n), rng.normal(0, 2.0, n), rng.normal(0, 0.01, n)])
    ground = flat + poly.correction(flat) + noise
    W = np.column_stack([np.full(n, 1 / 0.01 ** 2), np.full(n, 1 / 2.0 ** 2), np.full(n, 1 / 0.01 ** 2)])
    centres = np.column_stack([np.linspace(-1000, 1000, 6), np.zeros(6), np.full(6, 1500)])
    fit = fit_to_control(model, ground, W, centres, 2)
    assert fit.degree == 2
    res = ground - apply_fit(fit, model)
    assert np.abs(res[:, 0]).max() < 0.05 and np.abs(res[:, 2]).max() < 0.05


def test_photos_of_too_short_strips_are_resected():
    """Strasbourg: 8811 and 9111 are alone in their strips; they are resected from the adjusted
    points of the triplet strip, and say so."""
    rep = solve_project(strasbourg_project(), "triplets")
    assert set(rep.photos) == {"8811", "8936", "8937", "8938", "9111"}
    assert sum("too few for a window) was resected" in w for w in rep.warnings) == 2
    ref = {"8811": [-118.602027, 109.300619, 1776.749771, -89.916336],
           "9111": [704.516117, 110.230524, 1797.090050, -92.543303]}
    for pid, v in ref.items():
        e = rep.photos[pid]
        assert np.linalg.norm(np.array([e.X0, e.Y0, e.Z0]) - DBAT_SHIFT - v[:3]) < 10.0
        assert abs(e.kappa_deg - v[3]) < 0.1


def test_a_photo_that_cannot_be_oriented_is_reported():
    s = make_strip(6, seed=28, n_strips=1)
    from triplet_at.core.model import Measurement, Photo

    s.project.photos.append(Photo(id="lonely", camera_id=s.project.photos[0].camera_id, strip=7,
                                  measurements=[Measurement("nowhere", 1.0, 2.0, unit="mm")]))
    rep = solve_project(s.project, "triplets")
    assert "lonely" not in rep.photos
    assert any("photo lonely is not oriented" in w for w in rep.warnings)


def test_bundle_through_the_cli_export_contract(tmp_path):
    """`solve --method bundle --export` on the real Strasbourg sample: the same files and columns, DBAT's sigma0."""
    out = tmp_path / "exp"
    from triplet_at.core.samples import STRASBOURG_PROJECT

    assert main(["solve", str(STRASBOURG_PROJECT), "--method", "bundle", "--export", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    # DBAT's sigma0 is the adjustment's before snooping; the snooping tests the control too and takes out
    # 410 Y (w 3.69 > 3.29), which DBAT does not test
    assert summary["method"] == "bundle"
    assert summary["snooping"]["global_test_before"]["sigma0"] == pytest.approx(0.984904, abs=2e-5)
    assert summary["flagged_control"] == [["410", "Y"]]
    photos = list(csv.DictReader(open(out / "photos.csv")))
    assert [r["photo"] for r in photos] == ["8811", "8936", "8937", "8938", "9111"]
    ref = DBAT["8937"][0]
    r = photos[2]
    # without 410 Y the centre moves 1.7 cm (DBAT's sigma of X0: 0.78 m)
    assert float(r["X0"]) - DBAT_SHIFT[0] == pytest.approx(ref[0], abs=0.03)
    assert float(r["kappa_deg"]) == pytest.approx(ref[5], abs=1e-4)
    rows = list(csv.DictReader(open(out / "residuals.csv")))
    assert len(rows) == 47 and all(r["flag"] == "" for r in rows)
    rs = sum(float(r["rx"]) + float(r["ry"]) for r in rows)
    assert 0 < rs < 64  # image redundancy numbers: the rest of the 64 sits in the control observations


@pytest.mark.parametrize("method, band", [("pairs", (0.10, 0.10, 0.20)), ("bundle", (0.10, 0.10, 0.15))])
def test_calgary_real_pair_check_points(method, band):
    """The real Calgary pair: oriented (C&GS pair, or the bundle) and fitted to its 3 control points,
    the 5 independent check points come within a decimetre or two of their surveyed coordinates
    (pairs: 0.059 0.052 0.130 m RMSE, bundle 0.067 0.022 0.076 m measured)."""
    from triplet_at.core.samples import calgary_project

    rep = solve_project(calgary_project(), method)
    assert rep.converged and len(rep.check_residuals) == 5
    assert all(r < b for r, b in zip(rep.check_rmse_m, band)), rep.check_rmse_m
    for pid in ("27", "28"):
        assert 1820 < rep.photos[pid].Z0 < 1860  # flown about 1860 m above the datum
    if method == "pairs":
        assert rep.counts["unchecked_x"] == 28  # two rays: no x-parallax check at all


def test_block_strip_without_control_is_tied_by_its_neighbours():
    """Three parallel strips (alternate directions); the middle one loses its own control and is
    fitted through the points it shares with the other two."""
    s = make_strip(8, seed=29, n_strips=3)
    middle = {ph.id for ph in s.project.strips()[1]}
    others = {ph.id for k, st in enumerate(s.project.strips()) if k != 1 for ph in st}
    seen = {}
    for ph in s.project.photos:
        for m in ph.points():
            seen.setdefault(m.point_id, set()).add(ph.id)
    for q, g in s.project.points.items():
        if g.role == "control" and seen.get(q, set()) & middle:
            g.role, g.X, g.Y, g.Z, g.sigma_m = "tie", None, None, None, (None, None, None)
    assert not any(g.role == "control" and seen[q] & middle for q, g in s.project.points.items() if q in seen)
    rep = solve_project(s.project, "triplets")
    assert rep.converged and len(rep.details["control_fit"]) == 3
    ties = rep.details["strip_ties"]
    assert ties["points"] > 10 and max(ties["rms_m"]) < 0.5
    e = _eo_errors(rep, s.truth_eo)
    mid = [i for i, p in enumerate(rep.photos) if p in middle]
    assert np.abs(e[mid, :3]).max() < 2.0 and others


def test_saved_results_keep_the_solution(tmp_path):
    from triplet_at.core.project_file import load_project
    from triplet_at.core.report import stored_solution

    s = make_strip(6, seed=30)
    path = tmp_path / "s.tat"
    save_project(s.project, path)
    assert main(["solve", str(path), "--method", "triplets", "--save"]) == 0
    assert main(["solve", str(path), "--method", "bundle", "--save"]) == 0
    project = load_project(path)
    method, photos, points = stored_solution(project.results)
    assert method == "bundle"  # the newest (the later of equal timestamps)
    assert set(photos) == {p.id for p in project.photos}
    e = _eo_errors(type("R", (), {"photos": photos})(), s.truth_eo)
    assert np.abs(e[:, :3]).max() < 2.0
    assert set(points) >= {q for q, g in project.points.items() if g.role in ("control", "check")}
    assert stored_solution({}) == (None, {}, {})
