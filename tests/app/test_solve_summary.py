"""The Solve dock's summary says what the command line says first: the global test, the control coordinates
snooping rejected, and why snooping used the test it used (it said nothing of a rejected control point)."""
from __future__ import annotations

import re

from triplet_at.core.project_file import load_project
from triplet_at.core.samples import STRASBOURG_PROJECT
from triplet_at.core.solve import solve_project


def _text(html: str) -> str:
    return re.sub(r"\s+", " ", re.sub("<[^>]+>", " ", html)).replace("&lt;", "<").replace("&gt;", ">")


def test_bundle_summary_names_the_rejected_control_and_the_global_test():
    from triplet_at.app.gui.docks.results import report_html

    rep = solve_project(load_project(STRASBOURG_PROJECT), "bundle")
    assert rep.flagged_control == [("410", "Y")]  # the premise (the command line prints the same)
    text = _text(report_html(rep))
    assert "flagged control 1 : 410/Y" in text, text
    assert rep.global_test.line() in text
    assert "data snooping: w-test, critical 3.29, 1 removed" in text


def test_a_clean_solve_shows_the_global_test_but_no_snooping_line():
    from triplet_at.app.gui.docks.results import report_html
    from triplet_at.core.synthetic import make_strip

    rep = solve_project(make_strip(8, seed=2).project, "triplets")
    assert rep.global_test.passed and not rep.snooping.get("removed") and not rep.flagged_control  # the premise
    text = _text(report_html(rep))
    assert rep.global_test.line() in text
    assert "data snooping:" not in text and "flagged control" not in text
