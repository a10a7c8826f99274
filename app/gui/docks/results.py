"""Solving from the window: method, Solve / Cancel, progress, and the stored results.

The solve runs in a worker thread (``app.solve_worker``) on a copy of the project;
the window stays responsive. The result is stored through ``SetResults`` and
summarised here (sigma0, control and check RMSE per method); a failure is shown as
a message naming the problem.
"""
from __future__ import annotations

import logging
from typing import Callable, Optional

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QComboBox,
    QHBoxLayout,
    QLabel,
    QMessageBox,
    QProgressBar,
    QPushButton,
    QTextBrowser,
    QWidget,
)

from triplet_at.core.model import ChangeKind
from triplet_at.core.model import METHODS

from triplet_at.app.gui.solve_worker import SolveRunner
from triplet_at.app.gui.widgets import panel_layout

log = logging.getLogger(__name__)


def available_methods() -> dict[str, str]:
    """method -> "" if it can run, else why not (its module is missing or registers nothing)."""
    import importlib

    from triplet_at.core import solve

    out = {}
    for m in METHODS:
        if m in solve.STAGES:
            out[m] = ""
            continue
        try:
            importlib.import_module(solve.METHOD_MODULES[m])
        except ImportError as exc:
            out[m] = f"not available in this build ({exc.name or exc})"
            continue
        except Exception as exc:  # noqa: BLE001 - a broken module must not take the window down
            out[m] = f"cannot load: {exc}"
            continue
        out[m] = "" if m in solve.STAGES else "not available in this build"
    return out


def _esc(text) -> str:
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def report_html(report) -> str:
    """A solve report for the Solve dock: the verdict line, the method's count table (monospace,
    as the paper prints it), control/check RMSE, the calibrated cameras and the GNSS/INS observations
    (one line each, the details in their dock and tab), the flagged observations and every warning
    (wrapped, in colour: they are what the operator must act on)."""
    usable = getattr(report, "usable", True)
    status = "converged" if report.converged else "NOT converged"
    colour = "#1e8449" if usable and report.converged else "#c0392b"
    out = [f"<p style='margin:2px 0'><b>{_esc(report.method)}</b>: <span style='color:{colour}'>{status}"
           f"{'' if usable else ', NOT usable'}</span> in {report.iterations} iteration(s), "
           f"<b>σ0 {report.sigma0:.4f}</b>, redundancy {report.redundancy}, {report.solve_seconds * 1e3:.1f} ms</p>"]
    if report.message and report.message.strip().lower() not in ("converged", status.lower()):
        out.append(f"<p style='margin:2px 0'>{_esc(report.message)}</p>")
    lines = []
    table = report.details.get("count_table") if isinstance(report.details, dict) else None
    if table:
        lines += str(table).splitlines()
    for label, items in (("control", report.control_residuals), ("check", report.check_residuals)):
        if items:
            r = report.rmse(items)
            lines.append(f"{label} RMSE  X {r[0]:.3f}  Y {r[1]:.3f}  Z {r[2]:.3f} m over {len(items)} points")
    if lines:
        out.append("<pre style='margin:4px 0'>" + _esc("\n".join(lines)) + "</pre>")
    for cam in getattr(report, "cameras", None) or []:  # self-calibration: the table is in the Camera dock
        held = f", held {', '.join(cam.held)} (not determinable)" if cam.held else ""
        out.append(f"<p style='margin:2px 0'>camera {_esc(cam.camera_id)} ({_esc(cam.model)}): estimated "
                   f"{_esc(', '.join(cam.estimated) or 'nothing')}{_esc(held)}; the table is in the Camera dock</p>")
    tests = getattr(report, "orientation_tests", None) or []
    if tests:
        rms = ", ".join(f"{e} {v:.3f}" for e, v in report.details.get("orientation_rms", {}).items())
        out.append(f"<p style='margin:2px 0'>{len(tests)} GNSS/INS observations, RMS of v {_esc(rms)} "
                   "(the GNSS/INS tab of the residuals)</p>")
    flagged = report.residuals.flagged_axes
    if flagged:
        shown = ", ".join(f"{p}/{q} {a}" for p, q, a in flagged[:12]) + (" …" if len(flagged) > 12 else "")
        out.append(f"<p style='margin:2px 0;color:#c0392b'><b>flagged {len(flagged)}</b>: {_esc(shown)}</p>")
    fc = getattr(report, "flagged_control", None) or []
    if fc:
        shown = ", ".join(f"{p}/{a}" for p, a in fc[:12]) + (" …" if len(fc) > 12 else "")
        out.append(f"<p style='margin:2px 0;color:#c0392b'><b>flagged control {len(fc)}</b>: {_esc(shown)} "
                   "(the Points tab of the residuals)</p>")
    gt = getattr(report, "global_test", None)
    if gt is not None:
        out.append(f"<p style='margin:2px 0;color:{'#1e8449' if gt.passed else '#a04000'}'>{_esc(gt.line())}</p>")
    not_located, snooping = report.not_located_line(), report.snooping_line()
    if not_located:
        out.append(f"<p style='margin:2px 0;color:#a04000'>{_esc(not_located)}</p>")
    if snooping:
        out.append(f"<p style='margin:2px 0'>{_esc(snooping)}</p>")
    rejected = [t for t in tests if t.flagged]
    if rejected:
        shown = ", ".join(f"{t.photo_id} {t.element}" for t in rejected[:12]) + (" …" if len(rejected) > 12 else "")
        out.append(f"<p style='margin:2px 0;color:#c0392b'><b>GNSS/INS rejected {len(rejected)}</b>: "
                   f"{_esc(shown)}</p>")
    if report.warnings:
        items = "".join(f"<li>{_esc(w)}</li>" for w in report.warnings)
        out.append(f"<p style='margin:4px 0 0 0;color:#a04000'><b>{len(report.warnings)} warning(s)</b></p>"
                   f"<ul style='margin:0;color:#784212'>{items}</ul>")
    return "".join(out)


class ResultsPanel(QWidget):
    state_changed = Signal(str)  # "idle", "solving <method> 40%: text", "failed", ...
    solved = Signal(object)  # the report of a solve the operator started (not the automatic re-solves)

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.solve_function: Optional[Callable] = None  # tests install a fake stage
        self.ask: Callable[[str, str], None] = self._show_message
        self.method_box = QComboBox()
        self.solve_button = QPushButton("Solve")
        self.solve_button.setToolTip("Solve with the chosen method (F5)")
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setValue(0)
        self.progress.setTextVisible(True)
        self.progress.setFormat("idle")
        self.text = QTextBrowser()
        row = QHBoxLayout()
        row.addWidget(QLabel("Method"))
        row.addWidget(self.method_box, 1)
        row.addWidget(self.solve_button)
        row.addWidget(self.cancel_button)
        lay = panel_layout(self)
        lay.addLayout(row)
        lay.addWidget(self.progress)
        lay.addWidget(self.text, 1)
        self.solve_button.clicked.connect(lambda: self.solve())
        self.cancel_button.clicked.connect(self.cancel)
        self.runner: Optional[SolveRunner] = None
        self.last_error = ""
        controller.project_replaced.connect(self._on_project)
        controller.document_changed.connect(lambda ch: ch.what == ChangeKind.RESULTS_CHANGED and self.show_results())
        controller.report_changed.connect(lambda: self.show_results())  # the automatic re-solves too
        self._on_project()

    def _on_project(self) -> None:
        self.method_box.clear()
        self._availability = available_methods()
        for m in METHODS:
            why = self._availability.get(m, "")
            self.method_box.addItem(m if not why else f"{m} (unavailable)", m)
        from triplet_at.core.report import stored_solution

        stored, _photos, _points = stored_solution(self.controller.project.results)
        default = stored or self.controller.project.settings.method  # reopened: the method that was shown
        i = self.method_box.findData(default)
        self.method_box.setCurrentIndex(max(i, 0))
        self.show_results()

    def method(self) -> str:
        return self.method_box.currentData() or self.controller.project.settings.method

    def is_running(self) -> bool:
        return self.runner is not None and self.runner.running

    def solve(self, method: Optional[str] = None) -> bool:
        method = method or self.method()
        if self.is_running():
            return False
        if self.solve_function is None:
            why = available_methods().get(method, "")
            if why:
                self._fail(method, f"method {method} is {why}")
                return False
        if not self.controller.project.photos:
            self._fail(method, "the project has no photos")
            return False
        self.runner = SolveRunner(self.controller.project, method, self.solve_function, self)
        self.runner.progress.connect(self._on_progress)
        self.runner.succeeded.connect(self._on_success)
        self.runner.failed.connect(self._fail)
        self.runner.cancelled.connect(self._on_cancelled)
        self.runner.done.connect(self._on_done)
        self.solve_button.setEnabled(False)
        self.cancel_button.setEnabled(True)
        self.progress.setValue(0)
        self.progress.setFormat(f"{method}: starting")
        self.state_changed.emit(f"solving {method}")
        log.info("solving with %s", method)
        self.runner.start()
        return True

    def cancel(self) -> None:
        if self.is_running():
            self.runner.cancel()
            self.progress.setFormat("cancelling…")

    def _on_progress(self, fraction: float, text: str) -> None:
        self.progress.setValue(int(max(0.0, min(1.0, fraction)) * 1000))
        label = f"{self.runner.method if self.runner else ''}: {text} %p%"
        self.progress.setFormat(label)
        self.state_changed.emit(f"solving {int(fraction * 100)}% {text}")

    def _on_success(self, method: str, report) -> None:
        self.controller.store_report(method, report)
        self.progress.setValue(1000)
        self.progress.setFormat(f"{method}: done")
        log.info("%s", report.brief())
        gnss = sum(t.flagged for t in getattr(report, "orientation_tests", None) or [])
        self.state_changed.emit(f"{method}: σ0 {report.sigma0:.3f}, {len(report.residuals.flagged_axes)} flagged"
                                + (f", {gnss} GNSS/INS rejected" if gnss else "")
                                + ("" if report.usable else " (NOT usable)"))
        self.show_results(report)
        self.solved.emit(report)

    def _fail(self, method: str, text: str) -> None:
        self.last_error = text
        self.progress.setFormat(f"{method}: failed")
        log.error("solve %s failed: %s", method, text)
        self.state_changed.emit(f"{method}: failed")
        self.ask("Solve failed", f"The {method} solve failed:\n{text}")

    def _on_cancelled(self, method: str) -> None:
        self.progress.setFormat(f"{method}: cancelled")
        self.progress.setValue(0)
        log.info("solve %s cancelled", method)
        self.state_changed.emit(f"{method}: cancelled")

    def _on_done(self) -> None:
        self.solve_button.setEnabled(True)
        self.cancel_button.setEnabled(False)

    def _show_message(self, title: str, text: str) -> None:
        box = QMessageBox(QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok, self)
        box.setTextFormat(Qt.TextFormat.PlainText)  # the reason names ids and paths
        box.exec()

    def show_results(self, report=None) -> None:
        """The stored summaries, one block per method, and the last report's brief."""
        results = self.controller.project.results
        states = self.controller.result_states()
        html = []
        stale = [m for m, st in states.items() if st]
        if stale:
            html.append(f"<p style='color:#c0392b'><b>Stored result{'s' if len(stale) > 1 else ''} of "
                        f"{', '.join(stale)} out of date</b>: the document changed after that solve "
                        f"(Solve, F5, brings it up to date).</p>")
        if report is None:
            report = self.controller.report
        if report is not None:
            html.append(report_html(report))
            if any(isinstance(v, dict) and m != report.method for m, v in results.items()):
                html.append("<hr><p style='color:#555'>Stored results of the other methods:</p>")
        for method, s in results.items():
            if not isinstance(s, dict) or (report is not None and method == report.method):
                continue  # (the report shown above is the current one of that method)
            rm = s.get("check_rmse_m") or [None, None, None]
            cm = s.get("control_rmse_m") or [None, None, None]

            def fmt(v, digits=3):
                return "—" if not isinstance(v, (int, float)) else f"{v:.{digits}f}"

            mark = {True: " <span style=color:#c0392b>(stale)</span>", None: " (state unknown)"}.get(states.get(method), "")
            html.append(
                f"<p><b>{_esc(str(method))}</b>{mark}: {'usable' if s.get('usable') else '<span style=color:#c0392b>not usable</span>'}, "
                f"σ0 {fmt(s.get('sigma0'), 4)}, {s.get('iterations', '?')} iterations, "
                f"redundancy {s.get('redundancy', '?')}<br>"
                + (f"check RMSE X {fmt(rm[0])} Y {fmt(rm[1])} Z {fmt(rm[2])} m; "
                   if any(isinstance(v, (int, float)) for v in rm) else "no check points; ")
                + f"control RMSE X {fmt(cm[0])} Y {fmt(cm[1])} Z {fmt(cm[2])} m</p>")
        if not html:
            html.append("<p>No solve yet. Choose a method and press Solve (F5).</p>")
        self.text.setHtml("".join(html))

    def shutdown(self) -> None:
        if self.runner is not None and self.runner.running:
            self.runner.wait(5000)
