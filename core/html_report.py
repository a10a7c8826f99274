"""The self-contained HTML report of a solve (no Qt): project summary, the method's counts,
sigma0, flagged observations, control and check residuals, windows and joins, per-photo
figures, the method comparison and the full residual table.

The charts are inline SVG drawn here (histogram of standardised residuals with the expected
normal curve, sigma0 per window, check-point errors along the strip, the comparison);
pictures rendered elsewhere (the 3D strip model) come in as PNG bytes and are embedded as
base64 ``data:`` URIs. The file needs nothing but a browser.
"""
from __future__ import annotations

import base64
import datetime
import html
import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from . import diagnostics as dg
from .atomic import write_atomic
from .comparison import MethodResult, comparison_basis
from .model import Project
from .report import SolveReport

ROLE_COLOURS = {"control": "#e74c3c", "horizontal": "#e67e22", "vertical": "#d35400", "check": "#00a8cc",
                "tie": "#b7950b"}
AXIS_COLOURS = ("#c0392b", "#27ae60", "#2e86c1")  # X, Y, Z

CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 1.6em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }
th, td { border: 1px solid #ddd; padding: 2px 6px; text-align: right; }
th { background: #f2f3f4; } td.t, th.t { text-align: left; }
tr.blunder td { background: #fadbd8; } tr.inactive td { color: #888; background: #f4f4f4; }
tr.warn td { background: #fdebd0; }
.ok { color: #1e8449; } .bad { color: #c0392b; font-weight: bold; }
figure { display: inline-block; margin: 0.5em 1em 0.5em 0; vertical-align: top; }
figcaption { font-size: 0.8em; color: #555; }
.kv td:first-child { text-align: left; color: #555; }
"""


def _e(x) -> str:
    return html.escape(str(x))


def _f(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.{digits}f}"


def _table(headers: Sequence[str], rows: Sequence[Sequence], classes: Optional[Sequence[str]] = None,
           text_cols: int = 1, cls: str = "") -> str:
    out = [f'<table class="{cls}"><tr>' + "".join(
        f'<th class="{"t" if i < text_cols else ""}">{_e(h)}</th>' for i, h in enumerate(headers)) + "</tr>"]
    for k, r in enumerate(rows):
        c = classes[k] if classes else ""
        out.append(f'<tr class="{c}">' + "".join(
            f'<td class="{"t" if i < text_cols else ""}">{v if isinstance(v, _Raw) else _e(v)}</td>'
            for i, v in enumerate(r)) + "</tr>")
    out.append("</table>")
    return "".join(out)


class _Raw(str):
    """Already-escaped HTML in a table cell."""


# ----------------------------------------------------------------------------- SVG charts
class _Chart:
    """A minimal SVG plot area with linear axes, ticks and a title."""

    def __init__(self, title: str, xlim, ylim, width=520, height=260, xlabel="", ylabel=""):
        self.w, self.h = width, height
        self.l, self.r, self.t, self.b = 58, 12, 26, 40
        self.x0, self.x1 = xlim
        self.y0, self.y1 = ylim
        if self.x1 <= self.x0:
            self.x1 = self.x0 + 1
        if self.y1 <= self.y0:
            self.y1 = self.y0 + 1
        self.items: list[str] = []
        self.title, self.xlabel, self.ylabel = title, xlabel, ylabel

    def X(self, x):
        return self.l + (x - self.x0) / (self.x1 - self.x0) * (self.w - self.l - self.r)

    def Y(self, y):
        return self.h - self.b - (y - self.y0) / (self.y1 - self.y0) * (self.h - self.t - self.b)

    def rect(self, x0, y0, x1, y1, fill, title=""):
        xa, xb = sorted((self.X(x0), self.X(x1)))
        ya, yb = sorted((self.Y(y0), self.Y(y1)))
        tip = f"<title>{_e(title)}</title>" if title else ""
        self.items.append(f'<rect x="{xa:.1f}" y="{ya:.1f}" width="{max(xb - xa, 0.5):.1f}" '
                          f'height="{max(yb - ya, 0.5):.1f}" fill="{fill}">{tip}</rect>')

    def polyline(self, xs, ys, stroke, width=1.5, dash=""):
        pts = " ".join(f"{self.X(x):.1f},{self.Y(y):.1f}" for x, y in zip(xs, ys)
                       if math.isfinite(x) and math.isfinite(y))
        d = f' stroke-dasharray="{dash}"' if dash else ""
        self.items.append(f'<polyline points="{pts}" fill="none" stroke="{stroke}" stroke-width="{width}"{d}/>')

    def dot(self, x, y, fill, r=3.5, title=""):
        if math.isfinite(x) and math.isfinite(y):
            tip = f"<title>{_e(title)}</title>" if title else ""
            self.items.append(f'<circle cx="{self.X(x):.1f}" cy="{self.Y(y):.1f}" r="{r}" fill="{fill}">{tip}</circle>')

    def text(self, x, y, s, anchor="middle", size=10, colour="#333", rotate=0.0):
        tr = f' transform="rotate({rotate} {x:.1f} {y:.1f})"' if rotate else ""
        self.items.append(f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size}" text-anchor="{anchor}" '
                          f'fill="{colour}"{tr}>{_e(s)}</text>')

    def legend(self, entries):
        x = self.l + 8
        for label, colour in entries:
            self.items.append(f'<rect x="{x}" y="{self.t + 4}" width="10" height="10" fill="{colour}"/>')
            self.text(x + 14, self.t + 13, label, anchor="start")
            x += 24 + 7 * len(label)

    def svg(self, xticks=None, yticks=None) -> str:
        axes = [f'<rect x="{self.l}" y="{self.t}" width="{self.w - self.l - self.r}" '
                f'height="{self.h - self.t - self.b}" fill="none" stroke="#999"/>']
        for v, lab in (xticks if xticks is not None else _ticks(self.x0, self.x1)):
            x = self.X(v)
            axes.append(f'<line x1="{x:.1f}" y1="{self.h - self.b}" x2="{x:.1f}" y2="{self.h - self.b + 4}" stroke="#999"/>')
            axes.append(f'<text x="{x:.1f}" y="{self.h - self.b + 15}" font-size="9" text-anchor="middle">{_e(lab)}</text>')
        for v, lab in (yticks if yticks is not None else _ticks(self.y0, self.y1)):
            y = self.Y(v)
            axes.append(f'<line x1="{self.l}" y1="{y:.1f}" x2="{self.w - self.r}" y2="{y:.1f}" stroke="#eee"/>')
            axes.append(f'<text x="{self.l - 4}" y="{y + 3:.1f}" font-size="9" text-anchor="end">{_e(lab)}</text>')
        head = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{self.w}" height="{self.h}" '
                f'viewBox="0 0 {self.w} {self.h}" role="img" aria-label="{_e(self.title)}">'
                f'<text x="{self.w / 2}" y="16" font-size="12" text-anchor="middle" font-weight="bold">{_e(self.title)}</text>')
        labels = []
        if self.xlabel:
            labels.append(f'<text x="{(self.l + self.w - self.r) / 2}" y="{self.h - 6}" font-size="10" '
                          f'text-anchor="middle">{_e(self.xlabel)}</text>')
        if self.ylabel:
            yc = (self.t + self.h - self.b) / 2
            labels.append(f'<text x="12" y="{yc}" font-size="10" text-anchor="middle" '
                          f'transform="rotate(-90 12 {yc})">{_e(self.ylabel)}</text>')
        return head + "".join(axes) + "".join(self.items) + "".join(labels) + "</svg>"


def _ticks(a, b, n=6):
    span = b - a
    if span <= 0 or not math.isfinite(span):
        return []
    step = 10 ** math.floor(math.log10(span / n))
    for m in (1, 2, 5, 10):
        if span / (step * m) <= n:
            step *= m
            break
    start = math.ceil(a / step) * step
    out = []
    v = start
    while v <= b + 1e-9 * span:
        out.append((v, f"{v:g}" if abs(v) >= 1e-12 else "0"))
        v += step
    return out


def svg_histogram(w: np.ndarray, critical: float) -> str:
    """Histogram of standardised residuals, the expected N(0, 1) curve and the critical values."""
    edges, counts, _ = dg.histogram(w)
    bw = edges[1] - edges[0]
    lim = edges[-1]
    xs, ys = dg.normal_curve(len(w), bw, lim)
    top = max(counts.max() if len(counts) else 1, ys.max() if len(ys) else 1) * 1.1
    ch = _Chart(f"Standardised residuals ({len(w)} values)", (edges[0], edges[-1]), (0, top),
                xlabel="w", ylabel="count")
    for a, b, c in zip(edges[:-1], edges[1:], counts):
        if c:
            out = abs(a + bw / 2) > critical
            ch.rect(a + 0.04 * bw, 0, b - 0.04 * bw, c, "#e74c3c" if out else "#5dade2", f"{a:g}..{b:g}: {c}")
    ch.polyline(xs, ys, "#1b2631", 1.8)
    for c in (-critical, critical):
        ch.polyline([c, c], [0, top], "#c0392b", 1.0, "4 3")
    ch.legend([("observed", "#5dade2"), (f"|w| > {critical:.2f}", "#e74c3c"), ("N(0,1)", "#1b2631")])
    return ch.svg()


def svg_window_sigma(labels: list[str], sigma0: np.ndarray) -> str:
    n = len(labels)
    top = max(1.2, float(np.nanmax(sigma0)) * 1.15 if n else 1.2)
    ch = _Chart("σ0 per window along the strip", (0.4, n + 0.6), (0, top), xlabel="window", ylabel="σ0")
    for i, s in enumerate(sigma0):
        ch.rect(i + 1 - 0.35, 0, i + 1 + 0.35, s, "#e67e22" if s > 1.5 else "#48c9b0", f"{labels[i]}: {s:.3f}")
    ch.polyline([0.4, n + 0.6], [1, 1], "#555", 1.0, "4 3")
    step = max(1, n // 12)
    return ch.svg(xticks=[(i + 1, str(i + 1)) for i in range(0, n, step)])


def svg_check_errors(errors: list[dg.CheckError]) -> str:
    s = np.array([e.along_m for e in errors], float)
    d = np.array([e.d_m for e in errors], float)
    lim = float(np.nanmax(np.abs(d))) * 1.15 if d.size and np.isfinite(d).any() else 1.0
    pad = max(1.0, 0.03 * (s.max() - s.min())) if len(s) else 1.0
    ch = _Chart("Check-point errors along the strip", (s.min() - pad, s.max() + pad), (-lim, lim),
                xlabel="distance along the flight line (m)", ylabel="error (m)")
    ch.polyline([s.min() - pad, s.max() + pad], [0, 0], "#555", 1.0)
    for a, name in enumerate("XYZ"):
        for e, x, y in zip(errors, s, d[:, a]):
            ch.dot(x, y, AXIS_COLOURS[a], 3.0, f"{e.point} d{name} {y:+.3f} m")
    ch.legend([("dX", AXIS_COLOURS[0]), ("dY", AXIS_COLOURS[1]), ("dZ", AXIS_COLOURS[2])])
    return ch.svg()


def svg_comparison(results: list[MethodResult]) -> str:
    """Check RMSE X, Y, Z per method (bars; control RMSE without check points) and the solve time."""
    basis = comparison_basis(results)
    ok = [r for r in results if r.ok]
    rm = {r.method: (r.check_rmse_m if basis == "check" else r.control_rmse_m) for r in results}
    vals = [[v if isinstance(v, (int, float)) and v is not None else float("nan") for v in rm[r.method]] for r in ok]
    arr = np.array(vals, float) if vals else np.zeros((0, 3))
    top = float(np.nanmax(arr)) * 1.25 if arr.size and np.isfinite(arr).any() else 1.0
    n = len(results)
    ch = _Chart(f"Method comparison: {basis}-point RMSE", (0.4, n + 0.6), (0, top), ylabel="RMSE (m)")
    for i, r in enumerate(results):
        x = i + 1
        if not r.ok:
            ch.text(ch.X(x), ch.Y(top * 0.5), "failed", colour="#c0392b")
            continue
        for a in range(3):
            v = rm[r.method][a]
            if isinstance(v, (int, float)) and math.isfinite(v):
                ch.rect(x - 0.33 + a * 0.22, 0, x - 0.33 + (a + 1) * 0.22 - 0.02, v, AXIS_COLOURS[a],
                        f"{r.method} {'XYZ'[a]} {v:.3f} m")
    ch.legend([("X", AXIS_COLOURS[0]), ("Y", AXIS_COLOURS[1]), ("Z", AXIS_COLOURS[2])])
    return ch.svg(xticks=[(i + 1, r.method + ("" if r.seconds is None else f" · {r.seconds * 1e3:.0f} ms"))
                          for i, r in enumerate(results)])


# ----------------------------------------------------------------------------- the report
def html_report(project: Project, report: SolveReport, comparison: Optional[list[MethodResult]] = None,
                images: Optional[dict[str, bytes]] = None, title: Optional[str] = None) -> str:
    """The whole report as one HTML string. ``images``: caption -> PNG bytes to embed."""
    crit = dg.report_critical_value(project, report)
    obs = dg.observation_rows(project, report)
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{_e(title or project.name)}</title>"
             f"<style>{CSS}</style></head><body>"]
    parts.append(f"<h1>{_e(title or 'Aerotriangulation report: ' + project.name)}</h1>")
    parts.append(f"<p>Written {datetime.datetime.now():%Y-%m-%d %H:%M} by triplet-at.</p>")

    # project summary
    c = project.counts()
    parts.append("<h2>Project</h2>")
    parts.append(_table(["", ""], [
        ("name", project.name), ("photos", f"{c['photos']} in {c['strips']} strip(s)"),
        ("points", c["points"]), ("image measurements", c["measurements"]),
        ("control points", c["control"]), ("check points", c["check"]),
        ("control CRS", project.control_crs or "local"),
        ("a-priori image σ", f"{project.settings.image_sigma_um:g} µm"),
        ("data snooping", f"α = {project.settings.snooping_alpha:g} (|w| > {crit:.2f})"),
        ("cameras", ", ".join(f"{k}: c = {cam.focal_mm:g} mm" for k, cam in project.cameras.items())),
    ], text_cols=2, cls="kv"))

    # the solve
    status = '<span class="ok">usable</span>' if report.usable else '<span class="bad">NOT usable</span>'
    parts.append(f"<h2>Solve: {_e(report.method)}</h2>")
    flat_counts = [(k, v) for k, v in report.counts.items() if isinstance(v, (int, float, str))]
    parts.append(_table(["", ""], [
        ("status", _Raw(status + (" — converged" if report.converged else ' — <span class="bad">not converged</span>'))),
        ("σ0 (a posteriori / a priori)", _f(report.sigma0, 4)),
        ("redundancy", report.redundancy), ("iterations", report.iterations),
        ("solve time", f"{report.solve_seconds * 1e3:.1f} ms"), ("message", report.message or "—"),
        ("image coordinate pairs", len(report.residuals)),
        ("flagged by data snooping", len(report.residuals.flagged_axes)),
        *flat_counts,
    ], text_cols=2, cls="kv"))
    if report.details.get("count_table"):  # the paper's table for a typical window of the actual data
        parts.append(f"<p><b>The paper's count table</b></p><pre>{_e(report.details['count_table'])}</pre>")
    parts.append(_global_test_html(report))
    parts.append(_cameras_html(report))
    if report.warnings:
        parts.append("<p><b>Warnings</b></p><ul>" + "".join(f"<li>{_e(w)}</li>" for w in report.warnings[:50]) + "</ul>")

    # flagged
    flagged = [o for o in obs if dg.is_flagged(o, crit) or not o.active]
    parts.append(f"<h2>Flagged observations ({len(flagged)})</h2>")
    if flagged:
        parts.append(_obs_table(flagged, crit))
    else:
        parts.append(f"<p>No standardised residual above {crit:.2f} and no rejected observation.</p>")

    # control and check
    for label, items in (("Control", report.control_residuals), ("Check", report.check_residuals)):
        parts.append(f"<h2>{label} point residuals ({len(items)})</h2>")
        if not items:
            parts.append("<p>None.</p>")
            continue
        rm = report.rmse(items)
        rows = [(p.point_id, p.role, p.rays, _f(p.dX), _f(p.dY), _f(p.dZ)) for p in items]
        rows.append(("RMSE", "", "", _f(rm[0]), _f(rm[1]), _f(rm[2])))
        parts.append(_table(["point", "role", "rays", "dX (m)", "dY (m)", "dZ (m)"], rows, text_cols=2))

    parts.append(_control_tests_html(report))
    parts.append(_orientation_tests_html(report))

    # charts
    w = dg.finite_w(report)
    charts = []
    if len(w):
        charts.append(("Histogram of the standardised residuals of the accepted observations, x and y; "
                       "the curve is N(0, 1) for the same count.", svg_histogram(w, crit)))
    labels, s0 = dg.window_sigma_series(report)
    if labels:
        charts.append(("σ0 of every window; 1 is the a-priori image σ.", svg_window_sigma(labels, s0)))
    errors = dg.check_errors_along_strip(report)
    if errors:
        charts.append(("Check-point errors (derived minus given) along the flight line.", svg_check_errors(errors)))
    if comparison:
        charts.append((f"{comparison_basis(comparison).capitalize()}-point RMSE of every method; the label is the "
                       "solve time.", svg_comparison(comparison)))
    if charts or images:
        parts.append("<h2>Plots</h2>")
        for cap, svg in charts:
            parts.append(f"<figure>{svg}<figcaption>{_e(cap)}</figcaption></figure>")
        for cap, png in (images or {}).items():
            b64 = base64.b64encode(png).decode("ascii")
            parts.append(f'<figure><img alt="{_e(cap)}" src="data:image/png;base64,{b64}" style="max-width:100%">'
                         f"<figcaption>{_e(cap)}</figcaption></figure>")

    # comparison
    if comparison:
        parts.append("<h2>Method comparison</h2>")
        rows = []
        for r in comparison:
            rm = r.check_rmse_m
            rows.append((r.method, "yes" if r.ok else "no", _f(r.sigma0, 4), _f(rm[0]), _f(rm[1]), _f(rm[2]),
                         _f(r.check_rmse_3d_m), _f(r.control_rmse_3d_m), r.flagged, r.flagged_control,
                         {True: "passed", False: "rejected", None: "—"}[r.global_test_passed],
                         "—" if r.seconds is None else f"{r.seconds * 1e3:.1f}", r.message if not r.ok else ""))
        parts.append(_table(["method", "usable", "σ0", "check RMSE X (m)", "Y (m)", "Z (m)", "check 3D (m)",
                             "control 3D (m)", "flagged", "flagged control", "global test", "time (ms)", "note"], rows,
                            text_cols=1))

    # windows
    wins = dg.window_rows(project, report)
    if wins:
        parts.append(f"<h2>Windows ({len(wins)})</h2>")
        parts.append(_table(["#", "photos", "σ0", "redundancy", "iterations", "rejected", "join RMS (m)",
                             "join max (m)", "join scale"],
                            [(w_.index, ", ".join(w_.photos), _f(w_.sigma0, 3), w_.redundancy, w_.iterations,
                              w_.rejected, _f(w_.join_rms_m), _f(w_.join_max_m), _f(w_.join_scale, 5))
                             for w_ in wins],
                            classes=["warn" if w_.sigma0 > 1.5 or w_.rejected else "" for w_ in wins], text_cols=2))

    # photos
    photos = dg.photo_rows(project, report, crit)
    parts.append("<h2>Photos</h2>")
    parts.append(_table(["photo", "strip", "position", "points", "share of vᵀPv", "local σ0", "max |w|", "flagged",
                         "resection σ0"],
                        [(p.photo, p.strip, p.position, p.points, _f(100 * p.share, 1) + " %" if math.isfinite(p.share) else "—",
                          _f(p.sigma0), _f(p.max_abs_w, 2), p.flagged, _f(p.resection_sigma0))
                         for p in photos]))

    # all residuals
    parts.append(f"<h2>Residuals of every image point ({len(obs)})</h2>")
    parts.append(_obs_table(obs, crit))
    parts.append("</body></html>")
    return "".join(parts)


def _global_test_html(report: SolveReport) -> str:
    """The global test of sigma0 and what the data snooping did and why."""
    gt = report.global_test
    rows = []
    if gt is None:
        rows.append(("global test", "no redundancy"))
    else:
        verdict = '<span class="ok">passed</span>' if gt.passed else '<span class="bad">REJECTED</span>'
        rows += [("global test (χ²)", _Raw(verdict)), ("v'Pv", _f(gt.statistic, 2)), ("degrees of freedom", gt.redundancy),
                 ("bounds", f"[{gt.lower:.2f}, {gt.upper:.2f}] at α = {gt.alpha:g}")]
        if gt.suggested_sigma_image_um:
            rows.append(("image σ the data suggest", f"{gt.suggested_sigma_image_um:.2f} µm"))
    sn = report.snooping or {}
    if sn:
        crit = sn.get("critical")
        rows += [("data snooping", f"{'Pope τ' if sn.get('test') == 'tau' else 'Baarda w'}-test, α = {sn.get('alpha', 0):g}"
                  + (f", critical value {crit:.2f}" if isinstance(crit, (int, float)) else "")),
                 ("removed", f"{sn.get('removed', 0)}" + (f" ({sn.get('removed_images', 0)} image, "
                                                          f"{sn.get('removed_control', 0)} control)"
                                                          if "removed_control" in sn else "")),
                 ("why this test", sn.get("reason", ""))]
    return "<h2>Global test and data snooping</h2>" + _table(["", ""], rows, text_cols=2, cls="kv")


def _cameras_html(report: SolveReport) -> str:
    """Self-calibration: every estimated camera with its sigmas, the t-test of each change from the given value,
    the correlations above 95 % and the parameters held as not determinable."""
    out = []
    for cam in report.cameras:
        tests = {t.name: t for t in cam.tests}
        rows = []
        for n, u, v, s in zip(cam.names, cam.units, cam.values, cam.sigmas):
            if n in cam.estimated:
                t = tests.get(n)
                rows.append((n, u, f"{v:.8g}", f"{s:.3g}", f"{t.value:+.3g}" if t else "—", _f(t.t if t else None, 1),
                             "significant" if t and t.significant else "not significant"))
            elif n in cam.held:
                rows.append((n, u, f"{v:.8g}", "—", "—", "—", "held: not determinable by this block"))
        out.append(f"<h2>Estimated camera {_e(cam.camera_id)} ({_e(cam.model)})</h2>"
                   + _table(["parameter", "unit", "value", "σ", "change from given", "t", "test"], rows,
                            ["" if r[-1] == "significant" else "warn" for r in rows], text_cols=2))
        if cam.correlations:
            out.append("<p><b>Correlations above 95 %</b></p>" + _table(
                ["first", "second", "ρ (%)"], [(c.first, c.second, _f(100 * c.rho, 1)) for c in cam.correlations],
                text_cols=2))
        if cam.notes:
            out.append("<ul>" + "".join(f"<li>{_e(n)}</li>" for n in cam.notes) + "</ul>")
    return "".join(out)


def _test_order(report: SolveReport, tests):
    """The test's symbol (w or tau) and the tested observations flagged first, then by |w|."""
    name = "τ" if (report.snooping or {}).get("test") == "tau" else "w"
    return name, sorted(tests, key=lambda t: (not t.flagged, -abs(t.w) if np.isfinite(t.w) else 0.0))


def _orientation_tests_html(report: SolveReport) -> str:
    """The GNSS/INS (and prior) observations of the photos' orientation, tested like any observation."""
    tests = report.orientation_tests
    if not tests:
        return ""
    name, ordered = _test_order(report, tests)
    shown = ordered[:200]
    rows = [(t.photo_id, t.element, t.unit, _f(t.v), _f(t.sigma), _f(t.r, 3), _f(t.w, 2), _f(t.mdb),
             "rejected" if t.flagged else "") for t in shown]
    rms = ", ".join(f"{e} {v:.3f}" for e, v in report.details.get("orientation_rms", {}).items())
    gnss = report.details.get("gnss_parameters") or {}
    extra = ("<p><b>GNSS parameters</b></p>" + _table(["parameter", "value", "σ"], [
        (n, _f(v, 4), _f(s, 4)) for n, (v, s) in gnss.items()])) if gnss else ""
    return (f"<h2>GNSS/INS observations tested ({len(tests)}; flagged: {sum(t.flagged for t in tests)})</h2>"
            f"<p>RMS of v: {_e(rms)}" + (f"; the {len(shown)} largest shown" if len(shown) < len(tests) else "")
            + "</p>" + _table(["photo", "element", "unit", "v = observed − adjusted", "σ", "r", name, "MDB", "flag"],
                              rows, ["blunder" if t.flagged else "" for t in shown], text_cols=3) + extra)


def _control_tests_html(report: SolveReport) -> str:
    """Every control coordinate tested like an observation: v, sigma, r, w (or tau), MDB, flag."""
    tests = report.control_tests
    if not tests:
        return ""
    name, ordered = _test_order(report, tests)
    rows = [(c.point_id, c.axis, _f(c.v_m), _f(c.sigma_m), _f(c.r, 3), _f(c.w, 2), _f(c.mdb_m),
             "rejected" if c.flagged else "") for c in ordered]
    flagged = ", ".join(f"{p}/{a}" for p, a in report.flagged_control) or "none"
    return (f"<h2>Control coordinates tested ({len(tests)}; flagged: {_e(flagged)})</h2>"
            + _table(["point", "axis", "v = given − adjusted (m)", "σ (m)", "r", name, "MDB (m)", "flag"], rows,
                     ["blunder" if c.flagged else "" for c in ordered], text_cols=2))


def _obs_table(rows: list[dg.ObservationRow], crit: float) -> str:
    def cls(o):
        if not o.active:
            return "inactive"
        if o.flag == "blunder":
            return "blunder"
        return "warn" if dg.is_flagged(o, crit) else ""

    return _table(["photo", "point", "role", "vx (µm)", "vy (µm)", "wx", "wy", "rx", "ry", "MDB x (µm)",
                   "MDB y (µm)", "flag"],
                  [(o.photo, o.point, o.role, _f(o.v_um[0], 1), _f(o.v_um[1], 1), _f(o.w[0], 2), _f(o.w[1], 2),
                    *_redundancy_cells(o), _f(o.mdb_um[0], 0), _f(o.mdb_um[1], 0), o.state) for o in rows],
                  classes=[cls(o) for o in rows], text_cols=3)


def _redundancy_cells(o) -> tuple[str, str]:
    """A rejected or switched-off observation takes no part: its redundancy is undefined, not 0."""
    if o.flag == "blunder" or not o.active:
        return "—", "—"
    return _f(o.r[0], 3), _f(o.r[1], 3)


def write_html_report(path, project: Project, report: SolveReport, comparison=None, images=None) -> Path:
    """Write the report to ``path`` (UTF-8) and return the path."""
    path = Path(path)
    write_atomic(path, html_report(project, report, comparison, images))  # never a truncated report
    return path
