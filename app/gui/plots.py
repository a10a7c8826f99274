"""Plots of a solve (pyqtgraph): residual vectors and redundancy numbers on each photo, the
histogram of standardised residuals with the expected normal curve, sigma0 per window,
check-point errors along the strip and the method comparison.

Every plot takes the controller's project and report (``set_report``) and draws from the
rows of ``core.diagnostics``. Photo plots are in photo coordinates (mm, principal point at
the origin, x right, y up, the frame of the solvers), so that vectors point the way the
residual does: v = observed - computed.
"""
from __future__ import annotations

import html  # pyqtgraph titles are HTML: ids escaped (never markup Qt would load)
import logging
import math
from typing import Optional

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QFont
from PySide6.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSizePolicy,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from triplet_at.core.model import ChangeKind
from triplet_at.core import diagnostics as dg
from triplet_at.core.reliability import R_UNCHECKED

from triplet_at.app.gui.plain_text import plain, tip
from triplet_at.app.gui.widgets import panel_layout, window_label

log = logging.getLogger(__name__)

AXIS_COLOURS = ((192, 57, 43), (39, 174, 96), (46, 134, 193))  # X, Y, Z
ROLE_COLOURS = {"control": (231, 76, 60), "horizontal": (230, 126, 34), "vertical": (211, 84, 0),
                "check": (0, 168, 204), "tie": (183, 149, 11)}
# classes of |w| for residual vectors: (upper bound as a fraction of the critical value, colour, label)
# (legend labels are HTML in pyqtgraph: "<" escaped)
W_CLASSES = ((1.0 / 3.29, (39, 174, 96), "|w| &lt; 1"), (2.0 / 3.29, (212, 172, 13), "|w| &lt; 2"),
             (1.0, (230, 126, 34), "|w| &lt; crit"), (math.inf, (231, 76, 60), "|w| &gt; crit"))
BLUNDER_COLOUR = (192, 0, 0)
UNCHECKED_COLOUR = (150, 150, 150)


class _PlotTitle(pg.LabelItem):
    """A plot's title that does not set the plot's minimum width: a long title reaches over the
    axis and the legend's margin instead of widening the plot past its dock (where it is cut)."""

    def sizeHint(self, hint, constraint):  # noqa: N802 - Qt's name
        size = super().sizeHint(hint, constraint)
        if hint == Qt.SizeHint.MinimumSize:
            size.setWidth(0)
        return size

    def updateMin(self) -> None:  # noqa: N802 - pyqtgraph's name
        super().updateMin()
        self.setMinimumWidth(0)


def _plot_widget(title: str, xlabel: str = "", ylabel: str = "") -> pg.PlotWidget:
    w = pg.PlotWidget(background="w")
    pi = w.getPlotItem()
    pi.layout.removeItem(pi.titleLabel)
    pi.titleLabel.setParentItem(None)
    pi.titleLabel = _PlotTitle("", size="11pt", parent=pi)
    pi.layout.addItem(pi.titleLabel, 0, 1)
    w.setTitle(title, color="#222", size="10pt")
    for side, label in (("bottom", xlabel), ("left", ylabel)):
        ax = pi.getAxis(side)
        ax.setPen(pg.mkPen("#666"))
        ax.setTextPen(pg.mkPen("#333"))
        ax.enableAutoSIPrefix(False)  # metres stay metres
        if label:
            pi.setLabel(side, label, color="#333")
    pi.showGrid(x=True, y=True, alpha=0.2)
    return w


LEGEND_GAP_PX = 6  # between the plot area (its right edge) and the legend


def _legend_outside(plot: pg.PlotWidget) -> pg.LegendItem:
    """The plot's legend, in a margin right of the plot area, so that it never covers data
    (``_fit_legend`` sizes the margin after a redraw). Plots drawn with ``name=`` enter it."""
    pi = plot.getPlotItem()
    legend = pg.LegendItem(offset=None, labelTextColor="#222", brush=pg.mkBrush(255, 255, 255, 230),
                           pen=pg.mkPen("#bbb"))
    legend.setParentItem(pi)
    pi.legend = legend
    pi.geometryChanged.connect(lambda: _fit_legend(plot))  # a dock resized: columns and margin again
    return legend


def _fit_legend(plot: pg.PlotWidget) -> None:
    """Make room right of the plot area for the legend as it is now (no room and no frame when empty)."""
    pi = plot.getPlotItem()
    legend = pi.legend
    legend.setColumnCount(1)
    legend.updateSize()
    room = pi.geometry().height() - 34  # below the title
    if legend.items and room > 20 and legend.boundingRect().height() > room:  # a low dock: side by side columns
        legend.setColumnCount(min(len(legend.items), math.ceil(legend.boundingRect().height() / room)))
        legend.updateSize()
    width = legend.boundingRect().width() + LEGEND_GAP_PX if legend.items else 0.0
    pi.layout.setContentsMargins(1, 1, 1 + width, 1)
    legend.anchor(itemPos=(1, 0), parentPos=(1, 0), offset=(-2, 30))  # top right, below the title (its size now)
    legend.setVisible(bool(legend.items))


def _bucket(absw: float, crit: float) -> int:
    if not math.isfinite(absw):
        return -1
    for k, (frac, _, _) in enumerate(W_CLASSES):
        if absw < frac * crit:
            return k
    return len(W_CLASSES) - 1


def photo_coordinates(project) -> dict[tuple[str, str], tuple[float, float]]:
    """(photo, point) -> refined photo coordinates (mm) of every measured image point."""
    from triplet_at.core.observations import collect

    try:
        obs = collect(project)
    except Exception as exc:  # noqa: BLE001 - a camera without interior orientation: no photo plots
        log.debug("no photo coordinates: %s", exc)
        return {}
    return {obs.key(i): (float(obs.xy_mm[i, 0]), float(obs.xy_mm[i, 1])) for i in range(obs.n)}


class PhotoResidualPlot(QWidget):
    """One photo in photo coordinates: its points and, by ``mode``, the residual vectors
    (exaggerated, coloured by |w|) or the redundancy numbers rx, ry as a cross whose arms
    are proportional to them (a missing arm: that coordinate is not checked). A click on a
    point emits ``point_clicked(photo, point)``."""

    point_clicked = Signal(str, str)

    def __init__(self, mode: str = "residuals", parent=None):
        super().__init__(parent)
        self.mode = mode
        self.exaggeration = 3000.0  # mm drawn per mm of residual
        self.photo_id = ""
        self.plot = _plot_widget("", "x (mm)", "y (mm)")
        self.plot.setAspectLocked(True)
        _legend_outside(self.plot)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.plot)
        self._xy: dict = {}
        self._shown_points: list[tuple[str, float, float]] = []  # (point, x mm, y mm) drawn (for clicks)
        self.drawn: dict[str, int] = {}  # what the last draw showed (tests): points, vectors per class, ...
        self.plot.scene().sigMouseClicked.connect(self._on_click)

    def point_at(self, x_mm: float, y_mm: float, tolerance_mm: Optional[float] = None) -> str:
        """The drawn point nearest to (x, y) mm within ``tolerance_mm`` (default 2 % of the view), or ''."""
        if not self._shown_points:
            return ""
        if tolerance_mm is None:
            (x0, x1), _ = self.plot.getPlotItem().viewRange()
            tolerance_mm = 0.02 * abs(x1 - x0)
        d = [(np.hypot(px - x_mm, py - y_mm), pid) for pid, px, py in self._shown_points]
        best = min(d)
        return best[1] if best[0] <= tolerance_mm else ""

    def _on_click(self, event) -> None:
        """A click on a point selects it everywhere (``point_clicked``), as in the 3D view."""
        vb = self.plot.getPlotItem().getViewBox()
        if not vb.sceneBoundingRect().contains(event.scenePos()):
            return
        p = vb.mapSceneToView(event.scenePos())
        pid = self.point_at(p.x(), p.y())
        if pid:
            self.point_clicked.emit(self.photo_id, pid)

    def set_data(self, project, report, photo_id: str, xy: Optional[dict] = None) -> None:
        self.photo_id = photo_id
        self._project, self._report = project, report
        self._xy = photo_coordinates(project) if xy is None else xy
        self.redraw()

    def set_exaggeration(self, factor: float) -> None:
        self.exaggeration = float(factor)
        self.redraw()

    def redraw(self) -> None:
        self._draw()
        _fit_legend(self.plot)

    def _draw(self) -> None:
        pi = self.plot.getPlotItem()
        pi.clear()
        pi.legend.clear()
        self.drawn = {}
        self._shown_points = []
        project = getattr(self, "_project", None)
        report = getattr(self, "_report", None)
        if project is None or not self.photo_id:
            self.plot.setTitle("no photo", color="#222")
            return
        try:
            photo = project.photo(self.photo_id)
        except KeyError:
            return
        cam = project.cameras.get(photo.camera_id)
        if cam is not None and cam.format_mm:
            fw, fh = cam.format_mm
            pi.plot([-fw / 2, fw / 2, fw / 2, -fw / 2, -fw / 2], [-fh / 2, -fh / 2, fh / 2, fh / 2, -fh / 2],
                    pen=pg.mkPen("#888", width=1, style=Qt.PenStyle.DashLine))
        rows = [o for o in (dg.observation_rows(project, report) if report is not None else []) if o.photo == self.photo_id]
        crit = dg.report_critical_value(project, report) if report is not None else 3.29
        pts = [(o, self._xy.get((o.photo, o.point))) for o in rows]
        pts = [(o, xy) for o, xy in pts if xy is not None]
        if not pts:  # no solve: the measured points only
            xy = [v for (ph, _), v in self._xy.items() if ph == self.photo_id]
            if xy:
                a = np.array(xy)
                pi.plot(a[:, 0], a[:, 1], pen=None, symbol="o", symbolSize=6, symbolBrush="#b7950b")
            self.drawn["points"] = len(xy)
            self.plot.setTitle(f"Photo {html.escape(self.photo_id)}: no solve yet", color="#222")
            return
        # points by role
        for role, colour in ROLE_COLOURS.items():
            sel = [xy for o, xy in pts if o.role == role]
            if sel:
                a = np.array(sel)
                symbol = {"control": "t", "horizontal": "t", "vertical": "t", "check": "s"}.get(role, "o")
                pi.plot(a[:, 0], a[:, 1], pen=None, symbol=symbol, symbolSize=8,
                        symbolBrush=pg.mkBrush(*colour), symbolPen=pg.mkPen("k", width=0.5), name=role)
        off = [xy for o, xy in pts if not o.active]
        if off:
            a = np.array(off)
            pi.plot(a[:, 0], a[:, 1], pen=None, symbol="x", symbolSize=12, symbolBrush=pg.mkBrush(90, 90, 90),
                    symbolPen=pg.mkPen(90, 90, 90, width=2), name="switched off")
        self.drawn["points"] = len(pts)
        self._shown_points = [(o.point, float(xy[0]), float(xy[1])) for o, xy in pts]
        if self.mode == "residuals":
            self._draw_vectors(pi, pts, crit)
            self.plot.setTitle(f"Photo {html.escape(self.photo_id)}: residuals × {self.exaggeration:g} ({report.method})",
                               color="#222")
        else:
            self._draw_redundancy(pi, pts)
            self.plot.setTitle(f"Photo {html.escape(self.photo_id)}: redundancy numbers rx (—), ry (|) ({report.method})",
                               color="#222")
        if cam is not None and cam.format_mm:  # the photo, not the longest (rejected) vector
            fw, fh = cam.format_mm
            self.plot.setRange(xRange=(-0.6 * fw, 0.6 * fw), yRange=(-0.6 * fh, 0.6 * fh), padding=0)
        labels = len(pts) <= 150
        if labels:
            for o, (x, y) in pts:
                t = pg.TextItem(o.point, color="#333", anchor=(-0.1, 1.1))
                t.setFont(QFont("Sans", 7))
                t.setPos(x, y)
                pi.addItem(t)

    def _draw_vectors(self, pi, pts, crit) -> None:
        f = self.exaggeration * 1e-3  # um -> mm, exaggerated
        buckets: dict[int, list] = {}
        for o, (x, y) in pts:
            v = np.asarray(o.v_um, float)
            if not np.isfinite(v).all():
                continue
            k = -2 if o.flag == "blunder" and o.active else _bucket(o.max_abs_w, crit) if o.active else -1
            buckets.setdefault(k, []).append((x, y, x + v[0] * f, y + v[1] * f))
        for k in sorted(buckets):
            seg = np.array(buckets[k])
            xs = np.column_stack([seg[:, 0], seg[:, 2]]).ravel()
            ys = np.column_stack([seg[:, 1], seg[:, 3]]).ravel()
            colour = W_CLASSES[k][1] if k >= 0 else BLUNDER_COLOUR if k == -2 else UNCHECKED_COLOUR
            name = (W_CLASSES[k][2] if k >= 0 else "rejected (data snooping)" if k == -2
                    else "not checked / off").replace("crit", f"{crit:.2f}")
            pi.plot(xs, ys, connect="pairs", pen=pg.mkPen(colour, width=3.0 if k == -2 else 2.2), name=name)
            pi.plot(seg[:, 2], seg[:, 3], pen=None, symbol="o", symbolSize=4, symbolBrush=pg.mkBrush(*colour),
                    symbolPen=None)
            self.drawn[f"vectors_{k}"] = len(seg)

    def _draw_redundancy(self, pi, pts) -> None:
        arm = 30.0  # mm for r = 1
        fmt = getattr(self._project.cameras.get(self._project.photo(self.photo_id).camera_id), "format_mm", None)
        if fmt:
            arm = 0.15 * max(fmt)
        checked, weak, unchecked = [], [], []
        rejected = [xy for o, xy in pts if o.active and o.flag == "blunder"]
        if rejected:
            a = np.array(rejected)
            pi.plot(a[:, 0], a[:, 1], pen=None, symbol="x", symbolSize=14, symbolBrush=pg.mkBrush(*BLUNDER_COLOUR),
                    symbolPen=pg.mkPen(*BLUNDER_COLOUR, width=2), name="rejected (data snooping)")
        for o, (x, y) in pts:
            if not o.active or o.flag == "blunder":
                continue
            for axis, r in enumerate(o.r):
                r = float(r) if math.isfinite(r) else 0.0
                if axis == 0:
                    seg = (x - r * arm, y, x + r * arm, y)
                else:
                    seg = (x, y - r * arm, x, y + r * arm)
                (unchecked if r < R_UNCHECKED else weak if r < 0.1 else checked).append((seg, axis, o))
        for items, colour, name in ((checked, (39, 174, 96), "r ≥ 0.1"), (weak, (230, 126, 34), "r &lt; 0.1")):
            if items:
                seg = np.array([s for s, _, _ in items])
                pi.plot(np.column_stack([seg[:, 0], seg[:, 2]]).ravel(), np.column_stack([seg[:, 1], seg[:, 3]]).ravel(),
                        connect="pairs", pen=pg.mkPen(colour, width=3), name=name)
        for axis, symbol, name in ((0, "t1", "x not checked (▲)"), (1, "t2", "y not checked (▶)")):
            xy = np.array([self._xy[(o.photo, o.point)] for _, a, o in unchecked if a == axis]).reshape(-1, 2)
            if len(xy):  # one symbol a plot item: a list of symbols crashes pyqtgraph's legend
                pi.plot(xy[:, 0], xy[:, 1], pen=None, symbol=symbol, symbolSize=15,
                        symbolBrush=pg.mkBrush(231, 76, 60, 170), symbolPen=pg.mkPen(160, 30, 20), name=name)
        self.drawn["checked"] = len(checked)
        self.drawn["weak"] = len(weak)
        self.drawn["unchecked_x"] = sum(1 for _, a, _ in unchecked if a == 0)
        self.drawn["unchecked_y"] = sum(1 for _, a, _ in unchecked if a == 1)


class ResidualHistogramPlot(QWidget):
    """Histogram of the standardised residuals (x and y of the accepted observations) with the
    N(0, 1) curve for the same count and the critical values of data snooping."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.plot = _plot_widget("Standardised residuals", "w", "count")
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.plot)
        self.counts = np.zeros(0, int)
        self.edges = np.zeros(0)
        self.n_values = 0

    def set_report(self, project, report) -> None:
        pi = self.plot.getPlotItem()
        pi.clear()
        if report is None:
            self.counts, self.edges, self.n_values = np.zeros(0, int), np.zeros(0), 0
            self.plot.setTitle("Standardised residuals: no solve yet", color="#222")
            return
        w = dg.finite_w(report)
        crit = dg.report_critical_value(project, report)
        self.n_values = len(w)
        edges, counts, _ = dg.histogram(w)
        self.edges, self.counts = edges, counts
        bw = edges[1] - edges[0]
        centres = 0.5 * (edges[:-1] + edges[1:])
        inside = np.abs(centres) <= crit
        for sel, colour in ((inside, (93, 173, 226)), (~inside, (231, 76, 60))):
            if sel.any():
                pi.addItem(pg.BarGraphItem(x=centres[sel], height=counts[sel], width=0.92 * bw,
                                           brush=pg.mkBrush(*colour), pen=pg.mkPen("w")))
        x, y = dg.normal_curve(len(w), bw, edges[-1])
        pi.plot(x, y, pen=pg.mkPen("#1b2631", width=2))
        for c in (-crit, crit):
            pi.addItem(pg.InfiniteLine(c, angle=90, pen=pg.mkPen((192, 57, 43), width=1, style=Qt.PenStyle.DashLine)))
        rms = float(np.sqrt(np.mean(w * w))) if len(w) else float("nan")
        self.plot.setTitle(f"Standardised residuals: {len(w)} values, RMS {rms:.2f}, "
                           f"{int((np.abs(w) > crit).sum())} beyond ±{crit:.2f} ({report.method})", color="#222")


class WindowSigmaPlot(QWidget):
    """sigma0 of every window along the strip (1 = the a-priori image sigma) and the RMS of the
    join discrepancies onto the next window (m, right axis)."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.plot = _plot_widget("σ0 per window", "window", "σ0")
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.plot)
        self.values = np.zeros(0)

    def set_report(self, project, report) -> None:
        pi = self.plot.getPlotItem()
        pi.clear()
        self.values = np.zeros(0)
        if report is None:
            self.plot.setTitle("σ0 per window: no solve yet", color="#222")
            return
        rows = dg.window_rows(project, report)
        if not rows:
            self.plot.setTitle(f"σ0 per window: the {report.method} has no windows "
                               f"(σ0 {report.sigma0:.3f} for the whole block)", color="#222")
            return
        s0 = np.array([r.sigma0 for r in rows])
        self.values = s0
        x = np.arange(1, len(rows) + 1)
        bad = (s0 > 1.5) | np.array([r.rejected > 0 for r in rows])
        for sel, colour in ((~bad, (72, 201, 176)), (bad, (230, 126, 34))):
            if sel.any():
                pi.addItem(pg.BarGraphItem(x=x[sel], height=s0[sel], width=0.7, brush=pg.mkBrush(*colour)))
        pi.addItem(pg.InfiniteLine(1.0, angle=0, pen=pg.mkPen("#555", style=Qt.PenStyle.DashLine)))
        ax = pi.getAxis("bottom")
        step = max(1, len(rows) // 10)
        ax.setTicks([[(int(i), window_label(rows[i - 1].photos, short=True)) for i in x[::step]]])
        self.plot.setTitle(f"σ0 per window along the strip ({report.method}; orange: σ0 > 1.5 or rejections)",
                           color="#222")


class CheckErrorPlot(QWidget):
    """Check-point errors dX, dY, dZ (m, derived minus given) against the distance along the strip."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.plot = _plot_widget("Check-point errors", "distance along the flight line (m)", "error (m)")
        _legend_outside(self.plot)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.plot)
        self.errors: list = []

    def set_report(self, project, report) -> None:
        self._draw(report)
        _fit_legend(self.plot)

    def _draw(self, report) -> None:
        pi = self.plot.getPlotItem()
        pi.clear()
        pi.legend.clear()
        self.errors = dg.check_errors_along_strip(report) if report is not None else []
        if not self.errors:
            self.plot.setTitle("Check-point errors: no check points" if report is not None else
                               "Check-point errors: no solve yet", color="#222")
            return
        s = np.array([e.along_m for e in self.errors])
        d = np.array([e.d_m for e in self.errors], float)
        for a, name in enumerate("XYZ"):
            pi.plot(s, d[:, a], pen=None, symbol="o", symbolSize=7,
                    symbolBrush=pg.mkBrush(*AXIS_COLOURS[a]), symbolPen=None, name=f"d{name}")
        pi.addItem(pg.InfiniteLine(0.0, angle=0, pen=pg.mkPen("#555")))
        rm = report.check_rmse_m
        self.plot.setTitle("Check-point errors along the strip (" + report.method + "): RMSE "
                           + ", ".join(f"{n} {v:.3f}" for n, v in zip("XYZ", rm) if v is not None) + " m", color="#222")


class MethodComparisonPlot(QWidget):
    """Check-point RMSE (X, Y, Z, 3D) and the solve time of every method, side by side."""

    compare_requested = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        self.rmse_plot = _plot_widget("Check-point RMSE", "", "RMSE (m)")
        _legend_outside(self.rmse_plot)
        self.time_plot = _plot_widget("Solve time", "", "time (ms)")
        self.button = QPushButton("Compare all methods")
        self.button.setToolTip("Solve with pairs, triplets, quadruplets and the bundle in the background")
        self.button.clicked.connect(self.compare_requested.emit)
        self.note = plain(QLabel(""))
        # one line (the reasons of failures in its tooltip): a word-wrapped label gives the tab a
        # height-for-width, and the dock's scroll area would then size it to its full size hint
        self.note.setWordWrap(False)
        self.note.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        row = QHBoxLayout()
        row.addWidget(self.button)
        row.addWidget(self.note, 1)
        plots = QHBoxLayout()
        plots.addWidget(self.rmse_plot, 3)
        plots.addWidget(self.time_plot, 2)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addLayout(row)
        lay.addLayout(plots, 1)
        self.results: list = []

    def set_results(self, results) -> None:
        self.results = list(results or [])
        self._draw()
        _fit_legend(self.rmse_plot)

    def _draw(self) -> None:
        for p in (self.rmse_plot, self.time_plot):
            p.getPlotItem().clear()
        self.rmse_plot.getPlotItem().legend.clear()
        if not self.results:
            self.note.setText("No comparison yet.")
            return
        from triplet_at.core.comparison import comparison_basis

        basis = comparison_basis(self.results)
        self.rmse_plot.setTitle(f"{basis.capitalize()}-point RMSE", color="#222")
        n = len(self.results)
        x = np.arange(n, dtype=float)
        ticks = [[(i, r.method if r.ok else f"{r.method} (failed)") for i, r in enumerate(self.results)]]
        width = 0.2
        series = [("X", AXIS_COLOURS[0]), ("Y", AXIS_COLOURS[1]), ("Z", AXIS_COLOURS[2]), ("3D", (90, 90, 90))]
        pi = self.rmse_plot.getPlotItem()
        for k, (name, colour) in enumerate(series):
            vals = []
            for r in self.results:
                if basis == "check":
                    v = r.check_rmse_3d_m if name == "3D" else r.check_rmse_m[k]
                else:
                    v = r.control_rmse_3d_m if name == "3D" else r.control_rmse_m[k]
                vals.append(v if r.ok and isinstance(v, (int, float)) and v is not None and math.isfinite(v) else 0.0)
            bar = pg.BarGraphItem(x=x - 1.5 * width + k * width, height=vals, width=0.9 * width,
                                  brush=pg.mkBrush(*colour), name=name)
            pi.addItem(bar)
        pi.getAxis("bottom").setTicks(ticks)
        pt = self.time_plot.getPlotItem()
        times = [1e3 * r.seconds if r.seconds is not None else 0.0 for r in self.results]
        pt.addItem(pg.BarGraphItem(x=x, height=times, width=0.6, brush=pg.mkBrush(93, 109, 126)))
        pt.getAxis("bottom").setTicks(ticks)
        failed = [f"{r.method}: {r.message}" for r in self.results if not r.ok]
        key = (lambda r: r.check_rmse_3d_m) if basis == "check" else (lambda r: r.control_rmse_3d_m)
        best = min((r for r in self.results if r.ok and key(r) is not None), key=key, default=None)
        text = (f"smallest {basis} RMSE: {best.method} {key(best):.3f} m (3D)" if best else "no RMSE to compare")
        if basis == "control":
            text = "no check points: control residuals compared. " + text
        # one line: the failures' reasons (long: every window that failed) go to the tooltip
        short = [r.method for r in self.results if not r.ok]
        self.note.setText(text + (f"; failed: {', '.join(short)} (hover for why)" if short else ""))
        self.note.setToolTip(tip("\n".join(failed)))


class AnalysisPlots(QWidget):
    """The plots of the last solve in tabs, following the current photo."""

    exaggeration_changed = Signal(float)
    point_selected = Signal(str, str)  # a point clicked in a plot (photo, point): the window centres the views

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.residuals = PhotoResidualPlot("residuals")
        self.reliability = PhotoResidualPlot("reliability")
        self.histogram = ResidualHistogramPlot()
        self.windows = WindowSigmaPlot()
        self.checks = CheckErrorPlot()
        self.comparison = MethodComparisonPlot()
        for plot in (self.residuals, self.reliability):  # a click on a point selects it everywhere
            plot.point_clicked.connect(self._point_clicked)
        self.tabs = QTabWidget()
        for w, label in ((self.residuals, "Residuals on photo"), (self.reliability, "Reliability"),
                         (self.histogram, "Histogram"), (self.windows, "σ0 per window"),
                         (self.checks, "Check errors"), (self.comparison, "Methods")):
            self.tabs.addTab(w, label)
        self.photo_box = QComboBox()
        self.photo_box.setToolTip("The photo of the residual and reliability plots (follows the current photo)")
        self.photo_box.currentIndexChanged.connect(self._photo_chosen)
        self.exaggeration = QDoubleSpinBox()
        self.exaggeration.setRange(1.0, 1e6)
        self.exaggeration.setDecimals(0)
        self.exaggeration.setValue(3000.0)
        self.exaggeration.setSingleStep(100.0)
        self.exaggeration.setPrefix("× ")
        self.exaggeration.setToolTip("Exaggeration of the residual vectors (1000: 1 µm drawn as 1 mm on the photo)")
        self.exaggeration.valueChanged.connect(self._set_exaggeration)
        row = QHBoxLayout()
        row.setContentsMargins(0, 0, 0, 0)
        row.addWidget(QLabel("Photo"))
        row.addWidget(self.photo_box, 1)
        row.addWidget(QLabel("Vectors"))
        row.addWidget(self.exaggeration)
        lay = panel_layout(self)
        lay.addLayout(row)
        lay.addWidget(self.tabs, 1)
        self._xy = None
        self._filling = False
        controller.report_changed.connect(self.refresh)
        controller.project_replaced.connect(self._on_project)
        controller.current_photo_changed.connect(self._follow_photo)
        controller.document_changed.connect(self._on_document)
        self.refresh()

    def _on_document(self, change) -> None:
        if change.what in (ChangeKind.MEASUREMENT_STATE, ChangeKind.MEASUREMENT_MOVED, ChangeKind.MEASUREMENT_ADDED, ChangeKind.MEASUREMENT_REMOVED):
            self._xy = None
            self._draw_photo()
        elif change.what == ChangeKind.RESULTS_CHANGED and self._stored:
            self.comparison.set_results(_stored_comparison(self.controller.project))

    _stored = True  # the comparison shown comes from project.results (not a fresh run)

    def _on_project(self) -> None:
        self._stored = True  # another project: a comparison run on the previous one is not shown
        self.refresh()

    def refresh(self) -> None:
        c = self.controller
        self._xy = None
        self._filling = True
        self.photo_box.clear()
        for p in c.project.photos:
            self.photo_box.addItem(p.id, p.id)
        i = self.photo_box.findData(c.current_photo_id)
        self.photo_box.setCurrentIndex(max(i, 0))
        self._filling = False
        self._draw_photo()
        self.histogram.set_report(c.project, c.report)
        self.windows.set_report(c.project, c.report)
        self.checks.set_report(c.project, c.report)
        if self._stored:
            self.comparison.set_results(_stored_comparison(c.project))

    def set_comparison(self, results) -> None:
        """A fresh comparison (from ``app.analysis``'s background run)."""
        self._stored = False
        self.comparison.set_results(results)

    def _follow_photo(self, photo_id: str) -> None:
        i = self.photo_box.findData(photo_id)
        if i >= 0 and i != self.photo_box.currentIndex():
            self.photo_box.setCurrentIndex(i)

    def _photo_chosen(self, _i) -> None:
        if not self._filling:
            self._draw_photo()

    def _draw_photo(self) -> None:
        c = self.controller
        pid = self.photo_box.currentData() or ""
        if self._xy is None:
            self._xy = photo_coordinates(c.project)
        for plot in (self.residuals, self.reliability):
            plot.set_data(c.project, c.report, pid, self._xy)

    def _point_clicked(self, photo_id: str, point_id: str) -> None:
        c = self.controller
        if photo_id:
            c.set_current_photo(photo_id)
        c.set_current_point(point_id)
        self.point_selected.emit(photo_id, point_id)

    def _set_exaggeration(self, v: float) -> None:
        self.residuals.set_exaggeration(v)
        self.exaggeration_changed.emit(v)


def _stored_comparison(project):
    from triplet_at.core.comparison import from_results

    return from_results(project)
