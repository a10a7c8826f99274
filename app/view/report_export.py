"""The HTML report written from a solve: the core's self-contained page
(``triplet_at.core.html_report``) with the 3D strip model rendered off-screen (pyvista) and
embedded as a PNG; where no off-screen OpenGL is available the report goes without it.
Shared by the GUI's File menu and ``triplet-at report``; no Qt.
"""
from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)


def render_3d_png(project, report, size=(1000, 620)) -> bytes | None:
    """The oblique view of the strip model as PNG bytes, or None where it cannot be rendered."""
    try:
        from triplet_at.app.view.scene3d import build_scene, render_png

        return render_png(build_scene(project, report), size=size)
    except Exception as exc:  # noqa: BLE001 - the report goes on without the picture
        log.warning("no 3D picture in the report: %s", exc)
        return None


def write_report(project, report, path, comparison=None, with_3d: bool = True) -> Path:
    """Write the HTML report of ``report`` to ``path``; ``comparison``: MethodResults or None."""
    from triplet_at.core.html_report import write_html_report

    images = {}
    if with_3d:
        png = render_3d_png(project, report)
        if png is not None:
            images[f"3D strip model ({report.method}): stations, rays, control (red cones), "
                   "check (cyan cubes) and tie points (yellow)"] = png
    return write_html_report(path, project, report, comparison, images)
