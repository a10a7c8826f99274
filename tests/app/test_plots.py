"""The plots built from real reports: histogram counts, windows, check errors, the method
comparison, residual vectors and redundancy numbers on a photo."""
from __future__ import annotations

import numpy as np
import pytest

from triplet_at.core import diagnostics as dg
from triplet_at.core.comparison import compare_methods
from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic import make_strip


@pytest.fixture(scope="module")
def strip():
    return make_strip(10, n_blunders=2, extra_points=True, seed=0)


@pytest.fixture(scope="module")
def reports(strip):
    return {m: solve_project(strip.project, m) for m in ("pairs", "triplets")}


def test_histogram_counts_every_finite_standardised_residual(qtbot, strip, reports):
    from triplet_at.app.gui.plots import ResidualHistogramPlot

    h = ResidualHistogramPlot()
    qtbot.addWidget(h)
    rep = reports["triplets"]
    h.set_report(strip.project, rep)
    w = rep.residuals.w[[f != "inactive" for f in rep.residuals.flags]]
    assert h.counts.sum() == h.n_values == np.isfinite(w).sum() > 100
    # standardised residuals of a blunder-free adjustment are about N(0, 1): the central bins are the fullest
    centre = np.argmin(np.abs(0.5 * (h.edges[:-1] + h.edges[1:])))
    assert h.counts[centre - 2:centre + 2].sum() > 0.5 * h.counts.sum()
    h.set_report(strip.project, None)
    assert h.n_values == 0


def test_window_sigma_and_check_errors(qtbot, strip, reports):
    from triplet_at.app.gui.plots import CheckErrorPlot, WindowSigmaPlot

    rep = reports["triplets"]
    ws = WindowSigmaPlot()
    qtbot.addWidget(ws)
    ws.set_report(strip.project, rep)
    assert len(ws.values) == 8 and np.allclose(ws.values, [w["sigma0"] for w in rep.details["windows"]])
    ticks = [t for _, t in ws.plot.getPlotItem().getAxis("bottom")._tickLevels[0]]
    first = rep.details["windows"][0]["photos"]
    assert ticks[0] == f"{first[0]} … {first[-1]}", ticks  # ids with hyphens: not joined by a hyphen
    ce = CheckErrorPlot()
    qtbot.addWidget(ce)
    ce.set_report(strip.project, rep)
    assert len(ce.errors) == len(rep.check_residuals) > 5
    along = [e.along_m for e in ce.errors]
    assert along == sorted(along)
    # along the flight line: within the strip's length (9 bases)
    assert 0 <= along[0] and along[-1] <= 9.05 * strip.base_m


def test_method_comparison_plot(qtbot, strip):
    from triplet_at.app.gui.plots import MethodComparisonPlot

    results = compare_methods(strip.project, methods=("pairs", "triplets"))
    p = MethodComparisonPlot()
    qtbot.addWidget(p)
    p.set_results(results)
    assert [r.method for r in p.results] == ["pairs", "triplets"]
    assert "smallest check RMSE" in p.note.text()
    # the paper's claim on this strip: triplets check the x-parallax and beat the pairs on the check points
    assert results[1].check_rmse_3d_m < results[0].check_rmse_3d_m


def test_vectors_and_redundancy_on_a_photo(qtbot, strip, reports):
    from triplet_at.app.gui.plots import PhotoResidualPlot, photo_coordinates

    xy = photo_coordinates(strip.project)
    res = PhotoResidualPlot("residuals")
    rel = PhotoResidualPlot("reliability")
    for p in (res, rel):
        qtbot.addWidget(p)
    n_on_photo = sum(1 for ph in reports["triplets"].residuals.photo_ids if ph == "1-02")
    res.set_data(strip.project, reports["triplets"], "1-02", xy)
    assert res.drawn["points"] == n_on_photo
    assert res.drawn.get("vectors_-2") == 1  # the rejected blunder 1-03L, drawn apart
    assert sum(v for k, v in res.drawn.items() if k.startswith("vectors_")) == n_on_photo
    # reliability: with pairs no x coordinate is checked, with triplets the triple-overlap points are
    rel.set_data(strip.project, reports["pairs"], "1-05", xy)
    pairs_unchecked = rel.drawn["unchecked_x"]
    assert pairs_unchecked == sum(1 for o in dg.observation_rows(strip.project, reports["pairs"])
                                  if o.photo == "1-05" and o.flag != "blunder") > 0
    rel.set_data(strip.project, reports["triplets"], "1-05", xy)
    assert rel.drawn["unchecked_x"] < pairs_unchecked / 2
    assert rel.drawn["unchecked_y"] == 0


def test_analysis_plots_follow_the_current_photo(qtbot, strip, reports, tmp_path):
    from triplet_at.app.gui.controller import ProjectController
    from triplet_at.app.gui.plots import AnalysisPlots

    c = ProjectController()
    c.replace_project(strip.project.copy(), None)
    c.report = reports["triplets"]
    plots = AnalysisPlots(c)
    qtbot.addWidget(plots)
    plots.resize(900, 600)
    plots.show()
    c.report_changed.emit()
    c.set_current_photo("1-07")
    assert plots.residuals.photo_id == "1-07" and plots.reliability.photo_id == "1-07"
    plots.exaggeration.setValue(500)
    assert plots.residuals.exaggeration == 500
    plots.tabs.setCurrentWidget(plots.residuals)
    img = plots.grab().toImage()
    assert img.width() > 800
    plots.grab().save(str(tmp_path / "plots.png"))


def _data_under_legend(plot) -> list:
    """The drawn data (points of every curve and scatter, corners and tops of every bar) that lie
    in the plot area and under the legend, in scene coordinates."""
    import pyqtgraph as pg
    from PySide6.QtCore import QPointF, QRectF

    pi = plot.getPlotItem()
    vb = pi.getViewBox()
    legend = pi.legend
    assert legend is not None and legend.isVisible() and legend.items, "a legend to look at"
    box = legend.mapRectToScene(legend.boundingRect())
    area = vb.sceneBoundingRect()
    points = []
    for item in pi.listDataItems():
        xs, ys = item.getData()
        points += [(float(x), float(y)) for x, y in zip(xs if xs is not None else [], ys if ys is not None else [])]
    for item in vb.addedItems:
        if isinstance(item, pg.BarGraphItem):
            o = item.opts
            for x, h in zip(np.broadcast_to(o["x"], np.shape(o["height"])), o["height"]):
                w = float(o["width"])
                points += [(x - w / 2, h), (x, h), (x + w / 2, h), (x - w / 2, 0.0), (x + w / 2, 0.0)]
                r = QRectF(vb.mapViewToScene(QPointF(x - w / 2, h)), vb.mapViewToScene(QPointF(x + w / 2, 0.0)))
                if box.intersects(r.normalized() & area):
                    points.append(("bar", x, h))
    hits = []
    for p in points:
        if p[0] == "bar":
            hits.append(p)
            continue
        s = vb.mapViewToScene(QPointF(*p))
        if np.isfinite(p).all() and area.contains(s) and box.contains(s):
            hits.append(p)
    return hits


def test_legends_never_cover_data(qtbot, strip, reports):
    """Every plot with a legend, at a dock's size, on a case where the legend at the plot area's top
    left used to cover data (the photo's corner points and frame, the first method's bars)."""
    from PySide6.QtWidgets import QApplication

    from triplet_at.app.gui.plots import CheckErrorPlot, MethodComparisonPlot, PhotoResidualPlot, photo_coordinates

    xy = photo_coordinates(strip.project)
    plots = []
    for mode, photo in (("residuals", "1-02"), ("reliability", "1-05"), ("residuals", "1-01")):
        p = PhotoResidualPlot(mode)
        p.set_data(strip.project, reports["pairs" if mode == "reliability" else "triplets"], photo, xy)
        plots.append((p, p.plot))
    ce = CheckErrorPlot()
    ce.set_report(strip.project, reports["triplets"])
    plots.append((ce, ce.plot))
    mc = MethodComparisonPlot()
    mc.set_results(compare_methods(strip.project, methods=("pairs", "triplets")))
    plots.append((mc, mc.rmse_plot))
    for widget, plot in plots:
        qtbot.addWidget(widget)
        widget.resize(520, 380)
        widget.show()
        qtbot.waitExposed(widget)
    QApplication.processEvents()
    for widget, plot in plots:
        covered = _data_under_legend(plot)
        assert not covered, f"{type(widget).__name__}: the legend covers {covered[:5]}"
        # and the legend is inside the widget, not cut off at its right edge
        legend = plot.getPlotItem().legend
        right = plot.mapFromScene(legend.mapRectToScene(legend.boundingRect()).topRight()).x()
        assert right <= plot.width() + 1, type(widget).__name__


def test_a_legend_whose_plot_has_no_data_takes_no_room(qtbot, strip, reports):
    from triplet_at.app.gui.plots import CheckErrorPlot

    ce = CheckErrorPlot()
    qtbot.addWidget(ce)
    ce.set_report(strip.project, reports["triplets"])
    pi = ce.plot.getPlotItem()
    assert pi.legend.isVisible() and pi.layout.getContentsMargins()[2] > 20
    ce.set_report(strip.project, None)
    assert not pi.legend.isVisible() and pi.layout.getContentsMargins()[2] <= 1


def test_in_a_low_dock_the_legend_takes_columns_and_stays_whole(qtbot, strip, reports):
    """Six entries do not fit the height of a low dock: the legend goes to two or more columns, is
    seen whole (inside the widget) and still covers no data."""
    from PySide6.QtWidgets import QApplication

    from triplet_at.app.gui.plots import PhotoResidualPlot

    p = PhotoResidualPlot("reliability")
    qtbot.addWidget(p)
    p.set_data(strip.project, reports["pairs"], "1-05")
    p.resize(900, 400)
    p.show()
    qtbot.waitExposed(p)
    QApplication.processEvents()
    legend = p.plot.getPlotItem().legend
    assert legend.columnCount == 1 and len(legend.items) >= 4
    p.resize(900, 150)
    QApplication.processEvents()
    box = p.plot.mapFromScene(legend.mapRectToScene(legend.boundingRect())).boundingRect()
    assert legend.columnCount >= 2
    assert box.bottom() <= p.plot.height() + 1 and box.right() <= p.plot.width() + 1, box
    assert not _data_under_legend(p.plot)
