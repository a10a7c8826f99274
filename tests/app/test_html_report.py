"""The HTML report: counts, sigma0, residual tables, flagged observations, control/check
residuals, the method comparison and the embedded charts; `triplet-at report` end to end."""
from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from triplet_at.core import diagnostics as dg
from triplet_at.core.comparison import compare_methods, from_results
from triplet_at.core.html_report import html_report, write_html_report
from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic import make_strip


@pytest.fixture(scope="module")
def strip():
    """Ten photos, extra points, two 50 um blunders that the triplets find (seed 0)."""
    return make_strip(10, n_blunders=2, extra_points=True, seed=0)


@pytest.fixture(scope="module")
def solved(strip):
    return strip.project, solve_project(strip.project, "triplets")


def _cells(html: str, row_first: str) -> list[str]:
    m = re.search(r"<tr[^>]*><td[^>]*>" + re.escape(row_first) + r"</td>(.*?)</tr>", html)
    assert m, f"no row starting with {row_first}"
    return [re.sub("<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", m.group(1))]


def test_the_triplets_flag_both_synthetic_blunders(strip, solved):
    """The premise of the report tests: the two planted blunders are the flagged observations."""
    _, rep = solved
    flagged_points = {pt for _, pt, _ in rep.residuals.flagged_axes}
    assert flagged_points == {b[1] for b in strip.blunders}


def test_report_contains_counts_sigma0_flagged_and_ground_residuals(solved):
    project, rep = solved
    html = html_report(project, rep)
    c = project.counts()
    assert _cells(html, "photos")[0] == f"{c['photos']} in 1 strip(s)"
    assert _cells(html, "image measurements")[0] == str(c["measurements"])
    assert _cells(html, "σ0 (a posteriori / a priori)")[0] == f"{rep.sigma0:.4f}"
    assert _cells(html, "redundancy")[0] == str(rep.redundancy)
    # flagged observations: both blunders, highlighted as such -- the y error on its photo, the x error of the
    # three-ray tie point 1-07U detected but not located, so its three images together
    section = html.split("<h2>Flagged observations")[1].split("<h2>")[0]
    assert section.startswith(" (4)") and len(rep.residuals.flagged_axes) == 4
    for ph, pt, _ in rep.residuals.flagged_axes:
        assert re.search(rf'<tr class="blunder"><td class="t">{ph}</td><td class="t">{pt}</td>', section)
        row = re.search(rf"<tr[^>]*><td[^>]*>{ph}</td><td[^>]*>{pt}</td>(.*?)</tr>", section).group(1)
        assert [re.sub("<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", row)][5:7] == ["—", "—"]
    # the paper's count table of a typical window
    assert "count table</b></p><pre>" in html and "Total" in html.split("<pre>")[1].split("</pre>")[0]
    # every check point with its residual to the millimetre, and the RMSE row
    checks = html.split("<h2>Check point residuals")[1].split("<h2>")[0]
    for p in rep.check_residuals:
        cells = _cells(checks, p.point_id)
        assert cells[2:5] == [f"{p.dX:.3f}", f"{p.dY:.3f}", f"{p.dZ:.3f}"]
    assert _cells(checks, "RMSE")[2:5] == [f"{v:.3f}" for v in rep.check_rmse_m]
    assert f"Control point residuals ({len(rep.control_residuals)})" in html
    # the full residual table: a row per image coordinate pair
    table = html.split("<h2>Residuals of every image point")[1]
    assert table.count("<tr") == len(rep.residuals) + 1
    # windows with their join discrepancies
    wins = html.split("<h2>Windows")[1].split("<h2>")[0]
    assert wins.count("<tr") == rep.counts["windows"] + 1


def test_comparison_and_charts_are_embedded(solved):
    project, rep = solved
    cmp = compare_methods(project)
    assert [r.method for r in cmp] == ["pairs", "triplets", "quads", "bundle"] and all(r.ok for r in cmp)
    # the triplets of the comparison are the report's solve
    tri = next(r for r in cmp if r.method == "triplets")
    assert tri.check_rmse_m == pytest.approx(rep.check_rmse_m)
    png = b"\x89PNG\r\n\x1a\n" + b"0" * 40
    html = html_report(project, rep, cmp, images={"3D model": png})
    section = html.split("<h2>Method comparison</h2>")[1].split("<h2>")[0]
    for r in cmp:
        cells = _cells(section, r.method)
        assert cells[2] == f"{r.check_rmse_m[0]:.3f}" and cells[5] == f"{r.check_rmse_3d_m:.3f}"
    svgs = re.findall(r"<svg.*?</svg>", html, re.S)
    assert len(svgs) == 4  # histogram, sigma0 per window, check errors, comparison
    # histogram bars add up to the number of finite standardised residuals
    w = dg.finite_w(rep)
    bars = [int(t.split(": ")[1]) for t in re.findall(r"<title>([^<]*: \d+)</title>", svgs[0])]
    assert sum(bars) == len(w) and len(w) > 100
    # one bar per window in the sigma0 chart
    assert svgs[1].count("<rect") - 1 == rep.counts["windows"]  # minus the frame
    src = re.search(r'src="data:image/png;base64,([^"]+)"', html).group(1)
    assert base64.b64decode(src) == png


def test_report_of_a_bundle_without_windows_and_stored_results(tmp_path, solved):
    project, _ = solved
    rep = solve_project(project, "bundle")
    path = write_html_report(tmp_path / "r.html", project, rep, from_results(project))
    html = path.read_text(encoding="utf-8")
    assert "<h2>Solve: bundle</h2>" in html and "<h2>Windows" not in html
    assert html.startswith("<!DOCTYPE html>") and html.endswith("</html>")
    assert "http://" not in html.replace("http://www.w3.org/2000/svg", "")  # self-contained


def test_cli_report_end_to_end(tmp_path, strip, capsys):
    from triplet_at.app.cli import main
    from triplet_at.core.project_file import save_project

    path = tmp_path / "strip.tat"
    save_project(strip.project, path, keep_backup=False)
    out = tmp_path / "report.html"
    assert main(["report", str(path), "-o", str(out), "--method", "triplets", "--no-3d"]) == 0
    text = capsys.readouterr().out
    assert "triplets" in text and "bundle" in text and f"wrote {out}" in text
    html = out.read_text(encoding="utf-8")
    assert "<h2>Solve: triplets</h2>" in html and "<h2>Method comparison</h2>" in html
    assert main(["report", str(tmp_path / "missing.tat"), "-o", str(out)]) == 1
    assert "missing.tat" in capsys.readouterr().err


def test_cli_report_embeds_the_3d_picture(tmp_path, strip):
    pytest.importorskip("pyvista")
    from triplet_at.app.cli import main
    from triplet_at.core.project_file import save_project

    path = tmp_path / "strip.tat"
    save_project(strip.project, path, keep_backup=False)
    out = tmp_path / "report.html"
    assert main(["report", str(path), "-o", str(out), "--no-comparison"]) == 0
    html = out.read_text(encoding="utf-8")
    src = re.search(r'src="data:image/png;base64,([^"]+)"', html)
    assert src is not None, "the 3D picture is missing"
    from io import BytesIO

    from PIL import Image

    img = np.asarray(Image.open(BytesIO(base64.b64decode(src.group(1)))).convert("RGB"))
    assert img.shape[0] > 300 and img.std() > 5


def test_report_shows_the_global_test_and_the_control_tests():
    from triplet_at.core.html_report import html_report
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic_cases import control_blunder

    s, q = control_blunder()
    rep = solve_project(s.project, "pairs")
    page = html_report(s.project, rep)
    assert "<h2>Global test and data snooping</h2>" in page and "passed" in page
    assert f"Control coordinates tested (36; flagged: {q}/Z)" in page
    assert "why this test" in page and "Baarda" in page
    i = page.index("Control coordinates tested")
    assert f'<tr class="blunder"><td class="t">{q}</td><td class="t">Z</td>' in page[i:]


def test_window_sigma_chart_names_windows_as_messages_do(solved):
    """Photo ids hold hyphens ('1-02'): the chart's window labels are comma-joined, as every message names a
    window, so '1-01, 1-02, 1-03' cannot be misread as five photos."""
    from triplet_at.core.window import window_label

    _, rep = solved
    labels, s0 = dg.window_sigma_series(rep)
    windows = rep.details["windows"]
    assert labels == [window_label(w["photos"]) for w in windows]
    assert all(", " in lab and lab.count(", ") == 2 for lab in labels)
    assert len(s0) == len(labels) and np.isfinite(s0).all()
