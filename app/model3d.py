"""The 3D strip model (pyvista): camera stations as frustums with their ids, rays to the
selected point, tie, control (downward cones) and check points coloured by role or by
residual, a terrain surface triangulated from the points (Delaunay 2D) and optional,
exaggerated error ellipsoids.

``build_scene(project, report, ...)`` returns a :class:`Scene` -- meshes with flat colours,
labels and the ids behind them -- with no window involved, so tests render it with an
off-screen ``pyvista.Plotter`` (``render_offscreen``) and look at the pixels. The dock
widget :class:`StripModelView` shows the same scene in a ``pyvistaqt.QtInteractor``,
created only when the dock is first shown; picking a point there makes it the current
point, and the current point chosen elsewhere is highlighted here.

Coordinates: ground metres minus ``Scene.origin`` (the centre of the block), so that
single-precision rendering stays exact near the points.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from core import diagnostics as dg
from core.geometry import rotation_matrix

log = logging.getLogger(__name__)

# flat (unlit) colours, 0-255; tests look for them in the rendered image
ROLE_RGB = {"control": (230, 40, 40), "horizontal": (230, 40, 40), "vertical": (230, 40, 40),
            "check": (0, 200, 230), "tie": (240, 200, 0)}
CAMERA_RGB = (40, 70, 220)
RAY_RGB = (255, 120, 0)
HIGHLIGHT_RGB = (255, 0, 255)
ELLIPSOID_RGB = (150, 60, 200)
BACKGROUND_RGB = (250, 250, 250)
# residual colours: |w| / critical from 0 (green) through 0.6 (yellow) to 1 and beyond (red)
RESIDUAL_STOPS = ((0.0, (30, 170, 80)), (0.6, (240, 200, 0)), (1.0, (230, 40, 40)))
UNCHECKED_RGB = (140, 140, 140)


@dataclass
class SceneItem:
    """One mesh of the scene with how to draw it."""

    name: str
    kind: str  # "frustum" | "station" | "points" | "terrain" | "rays" | "highlight" | "ellipsoids"
    mesh: object  # pyvista.PolyData
    rgb: Optional[tuple[int, int, int]] = None  # a flat colour; None: the mesh's "rgb" point array
    opacity: float = 1.0
    lighting: bool = False
    style: str = "surface"  # or "wireframe"
    line_width: float = 1.0
    pickable: bool = False


@dataclass
class Scene:
    items: list[SceneItem]
    origin: np.ndarray  # ground coordinates of the scene's (0, 0, 0)
    camera_ids: list[str]
    camera_xyz: np.ndarray  # (n, 3) scene coordinates of the projection centres
    point_ids: list[str]
    point_xyz: np.ndarray  # (m, 3) scene coordinates
    point_roles: list[str]
    extent_m: float  # size of the block (for glyphs, frustums)
    selected_point: str = ""
    labels: list[tuple[np.ndarray, list[str], tuple[int, int, int]]] = field(default_factory=list)

    def item(self, name: str) -> Optional[SceneItem]:
        return next((i for i in self.items if i.name == name), None)

    def nearest_point(self, xyz, max_distance: Optional[float] = None) -> str:
        """The id of the scene point nearest to ``xyz`` (scene coordinates), '' if none within reach."""
        if not len(self.point_ids):
            return ""
        d = np.linalg.norm(self.point_xyz - np.asarray(xyz, float), axis=1)
        i = int(np.argmin(d))
        reach = 0.05 * self.extent_m if max_distance is None else max_distance
        return self.point_ids[i] if d[i] <= reach else ""


def residual_rgb(absw: np.ndarray, critical: float) -> np.ndarray:
    """Colours (n, 3) uint8 for |w| values: green (0) - yellow - red (critical and above); grey for nan."""
    absw = np.asarray(absw, float)
    t = np.clip(absw / critical, 0.0, 1.0)
    stops = np.array([s for s, _ in RESIDUAL_STOPS])
    cols = np.array([c for _, c in RESIDUAL_STOPS], float)
    out = np.column_stack([np.interp(t, stops, cols[:, k]) for k in range(3)])
    out[~np.isfinite(absw)] = UNCHECKED_RGB
    return out.astype(np.uint8)


def _frustum(centre, M, focal_mm, fmt_mm, depth_m):
    """A pyramid from the projection centre to the format's corners at ``depth_m`` below it."""
    import pyvista as pv

    w, h = fmt_mm
    corners_img = np.array([[-w / 2, -h / 2, -focal_mm], [w / 2, -h / 2, -focal_mm],
                            [w / 2, h / 2, -focal_mm], [-w / 2, h / 2, -focal_mm]])
    ground_dirs = corners_img @ M  # rows: M^T (x, y, -c)
    ground_dirs *= depth_m / np.abs(ground_dirs[:, 2:3]).clip(1e-9)
    pts = np.vstack([centre, centre + ground_dirs])
    faces = np.hstack([[3, 0, 1, 2], [3, 0, 2, 3], [3, 0, 3, 4], [3, 0, 4, 1], [4, 1, 2, 3, 4]])
    return pv.PolyData(pts, faces)


def build_scene(project, report, selected_point: str = "", colour_by: str = "role", terrain: bool = True,
                ellipsoid_scale: float = 0.0, frustum_fraction: float = 0.22) -> Scene:
    """The scene of a solve. ``colour_by``: "role" or "residual" (max |w| of the point's images);
    ``ellipsoid_scale``: > 0 draws the points' error ellipsoids (report.point_sigmas) that many
    times enlarged; ``frustum_fraction``: frustum depth as a fraction of the flying height."""
    import pyvista as pv

    if colour_by not in ("role", "residual"):
        raise ValueError(f"colour_by must be 'role' or 'residual', not {colour_by!r}")
    cams = [p for p in project.photos if p.id in report.photos]
    centres = np.array([[report.photos[p.id].X0, report.photos[p.id].Y0, report.photos[p.id].Z0] for p in cams],
                       float).reshape(-1, 3)
    pids = [q for q in sorted(report.points, key=dg._natural) if np.all(np.isfinite(report.points[q]))]
    pxyz = np.array([report.points[q] for q in pids], float).reshape(-1, 3)
    every = np.vstack([centres, pxyz]) if len(pxyz) else centres
    if not len(every):
        raise ValueError("the solve has neither oriented photos nor points to show")
    origin = np.array([every[:, 0].mean(), every[:, 1].mean(), pxyz[:, 2].mean() if len(pxyz) else 0.0])
    C = centres - origin
    P = pxyz - origin
    span = np.ptp(every[:, :2], axis=0).max() if len(every) > 1 else 100.0
    height = float(np.median(C[:, 2] - (P[:, 2].mean() if len(P) else 0.0))) if len(C) else span / 4
    extent = max(span, abs(height), 1.0)
    items: list[SceneItem] = []
    labels = []

    # cameras: frustums + the station itself
    plan = np.ptp(P[:, :2], axis=0).max() if len(P) > 1 else span  # a small block under a high camera:
    depth = max(min(frustum_fraction * abs(height), 0.25 * max(plan, 1.0)), 1e-3 * extent)  # keep frustums small
    for p, c in zip(cams, C):
        eo = report.photos[p.id]
        M = rotation_matrix(np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg]))
        cam = project.cameras.get(p.camera_id)
        f = cam.focal_mm if cam else 150.0
        fmt = cam.format_mm if cam and cam.format_mm else (f * 1.5, f * 1.5)
        items.append(SceneItem(f"frustum:{p.id}", "frustum", _frustum(c, M, f, fmt, depth), CAMERA_RGB,
                               opacity=1.0, lighting=False, style="wireframe", line_width=2.0))
    if len(C):
        stations = pv.PolyData(C).glyph(geom=pv.Sphere(radius=0.012 * extent, theta_resolution=12,
                                                       phi_resolution=12), scale=False, orient=False)
        items.append(SceneItem("stations", "station", stations, CAMERA_RGB))
        labels.append((C + np.array([0, 0, 0.03 * extent]), [p.id for p in cams], (20, 40, 140)))

    # points by role, coloured by role or residual
    roles = [report.point_roles.get(q) or project.point_role(q) for q in pids]
    crit = dg.report_critical_value(project, report)
    point_w = {r.point: r.max_abs_w for r in dg.point_rows(project, report, crit)} if colour_by == "residual" else {}
    size = 0.012 * extent
    shapes = {"control": pv.Cone(direction=(0, 0, -1), height=2.6 * size, radius=1.3 * size, resolution=12,
                                 center=(0, 0, 1.3 * size)),
              "check": pv.Cube(x_length=1.8 * size, y_length=1.8 * size, z_length=1.8 * size),
              "tie": pv.Sphere(radius=0.8 * size, theta_resolution=10, phi_resolution=10)}
    for group in ("tie", "check", "control"):
        sel = [i for i, r in enumerate(roles) if (r if r in ("tie", "check") else "control") == group]
        if not sel:
            continue
        cloud = pv.PolyData(P[sel])
        if colour_by == "role":
            rgb = np.tile(np.array(ROLE_RGB[group], np.uint8), (len(sel), 1))
        else:
            rgb = residual_rgb(np.array([point_w.get(pids[i], np.nan) for i in sel]), crit)
        cloud["rgb"] = rgb
        cloud["point_index"] = np.array(sel)
        glyphs = cloud.glyph(geom=shapes[group], scale=False, orient=False)
        items.append(SceneItem(f"points:{group}", "points", glyphs, None, lighting=False, pickable=True))

    # terrain from the points' plan positions
    if terrain and len(P) >= 3 and np.linalg.matrix_rank(P[:, :2] - P[:, :2].mean(0)) >= 2:
        try:
            surf = pv.PolyData(P.copy()).delaunay_2d()
            z = surf.points[:, 2]
            t = (z - z.min()) / max(np.ptp(z), 1e-9)
            low, high = np.array([120, 170, 110], float), np.array([185, 160, 120], float)
            surf["rgb"] = (low + np.outer(t, high - low)).astype(np.uint8)
            items.append(SceneItem("terrain", "terrain", surf, None, opacity=0.55, lighting=True))
        except Exception as exc:  # noqa: BLE001 - a degenerate point set: no surface
            log.debug("no terrain surface: %s", exc)

    # the selected point: rays from the stations that see it, and a halo
    if selected_point and selected_point in pids:
        j = pids.index(selected_point)
        seen = {p.id for p in project.photos if (m := p.find(selected_point, "tie")) is not None and m.active}
        ends = [c for p, c in zip(cams, C) if p.id in seen]
        if ends:
            pts = np.vstack([[P[j]] + ends])
            lines = np.hstack([[2, 0, k + 1] for k in range(len(ends))])
            items.append(SceneItem("rays", "rays", pv.PolyData(pts, lines=lines), RAY_RGB, line_width=2.5))
        halo = pv.Sphere(radius=2.4 * size, center=P[j], theta_resolution=16, phi_resolution=16)
        items.append(SceneItem("highlight", "highlight", halo, HIGHLIGHT_RGB, style="wireframe", line_width=1.5))
        labels.append((P[j][None] + np.array([0, 0, 3 * size]), [selected_point], (150, 0, 150)))

    # error ellipsoids (bundle: report.point_sigmas), exaggerated
    if ellipsoid_scale > 0 and report.point_sigmas:
        meshes = []
        for q, x in zip(pids, P):
            s = report.point_sigmas.get(q)
            if s is None or not np.all(np.isfinite(s)) or np.max(s) <= 0:
                continue
            e = pv.ParametricEllipsoid(*(np.maximum(np.asarray(s, float), 1e-6) * ellipsoid_scale), u_res=16,
                                       v_res=16, w_res=8)
            meshes.append(e.translate(x, inplace=False))
        if meshes:
            items.append(SceneItem("ellipsoids", "ellipsoids", pv.merge(meshes), ELLIPSOID_RGB, opacity=0.45,
                                   lighting=True))
    return Scene(items, origin, [p.id for p in cams], C, pids, P, roles, float(extent), selected_point, labels)


def add_scene(plotter, scene: Scene, labels: bool = True) -> dict:
    """Add every item of ``scene`` to a pyvista plotter; returns name -> actor."""
    actors = {}
    for it in scene.items:
        kw = dict(opacity=it.opacity, lighting=it.lighting, style=it.style, line_width=it.line_width,
                  pickable=it.pickable, name=it.name, reset_camera=False)
        if it.rgb is not None:
            actors[it.name] = plotter.add_mesh(it.mesh, color=tuple(c / 255 for c in it.rgb), **kw)
        else:
            actors[it.name] = plotter.add_mesh(it.mesh, scalars="rgb", rgb=True, **kw)
    if labels:
        for k, (xyz, texts, rgb) in enumerate(scene.labels):
            plotter.add_point_labels(xyz, texts, font_size=11, text_color=tuple(c / 255 for c in rgb),
                                     shape=None, show_points=False, always_visible=True, name=f"labels:{k}")
    return actors


def set_view(plotter, scene: Scene, view: str = "oblique") -> None:
    """"top": looking down, north up, parallel projection; "oblique": from the south-west, above."""
    c = np.r_[scene.point_xyz, scene.camera_xyz].mean(axis=0) if len(scene.point_xyz) else scene.camera_xyz.mean(0)
    e = scene.extent_m
    if view == "top":
        plotter.enable_parallel_projection()
        plotter.camera_position = [(c[0], c[1], c[2] + 3 * e), tuple(c), (0, 1, 0)]
        plotter.reset_camera()
    else:
        plotter.disable_parallel_projection()
        plotter.camera_position = [(c[0] - 0.45 * e, c[1] - 0.9 * e, c[2] + 0.55 * e), tuple(c), (0, 0, 1)]
        plotter.reset_camera()
        plotter.camera.zoom(1.1)


def render_offscreen(scene: Scene, size=(900, 600), view: str = "oblique", labels: bool = True) -> np.ndarray:
    """Render the scene in an off-screen plotter; an RGB image (h, w, 3) uint8."""
    import pyvista as pv

    pl = pv.Plotter(off_screen=True, window_size=list(size))
    try:
        pl.set_background(tuple(c / 255 for c in BACKGROUND_RGB))
        add_scene(pl, scene, labels=labels)
        set_view(pl, scene, view)
        img = pl.screenshot(return_img=True)
    finally:
        pl.close()
    return np.asarray(img)[..., :3].copy()


def render_png(scene: Scene, size=(900, 600), view: str = "oblique") -> bytes:
    """The off-screen rendering as PNG bytes (the HTML report embeds them)."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(render_offscreen(scene, size, view)).save(buf, format="PNG")
    return buf.getvalue()


def colour_fraction(img: np.ndarray, rgb, tolerance: int = 30) -> float:
    """Fraction of the image's pixels within ``tolerance`` (per channel) of ``rgb``."""
    d = np.abs(img[..., :3].astype(int) - np.array(rgb, int)).max(axis=-1)
    return float((d <= tolerance).mean())


# ----------------------------------------------------------------------------- the dock widget
def _qt():
    from PySide6.QtCore import Qt, QTimer
    from PySide6.QtWidgets import (QCheckBox, QComboBox, QDoubleSpinBox, QHBoxLayout, QLabel, QPushButton,
                                   QVBoxLayout, QWidget)

    return Qt, QTimer, QCheckBox, QComboBox, QDoubleSpinBox, QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget


def make_view_class():
    """The Qt widget class (defined lazily: this module's scene functions need no Qt)."""
    Qt, QTimer, QCheckBox, QComboBox, QDoubleSpinBox, QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget = _qt()
    from .widgets import RefreshLater, panel_layout

    class StripModelView(QWidget):
        """The 3D strip model in a pyvistaqt interactor (created on first show)."""

        def __init__(self, controller, parent=None):
            super().__init__(parent)
            self.controller = controller
            self.interactor = None
            self.static = None  # a QLabel with an off-screen rendering where no OpenGL widget can be made
            self._unavailable = ""
            self.scene: Optional[Scene] = None
            self.colour_box = QComboBox()
            self.colour_box.addItem("colour by role", "role")
            self.colour_box.addItem("colour by residual |w|", "residual")
            self.terrain_box = QCheckBox("terrain")
            self.terrain_box.setChecked(True)
            self.ellipsoid_box = QCheckBox("error ellipsoids ×")
            self.ellipsoid_scale = QDoubleSpinBox()
            self.ellipsoid_scale.setRange(1, 100000)
            self.ellipsoid_scale.setDecimals(0)
            self.ellipsoid_scale.setValue(1000)
            self.ellipsoid_box.setToolTip("Exaggerated 1-σ ellipsoids of the points (bundle only)")
            self.reset_button = QPushButton("Reset view")
            self.top_button = QPushButton("Top")
            self.info = QLabel("")
            row = QHBoxLayout()
            row.setContentsMargins(0, 0, 0, 0)
            for w in (self.colour_box, self.terrain_box, self.ellipsoid_box, self.ellipsoid_scale, self.top_button,
                      self.reset_button):
                row.addWidget(w)
            row.addWidget(self.info, 1)
            self.placeholder = QLabel("The 3D model appears here after a solve.")
            self.placeholder.setAlignment(Qt.AlignmentFlag.AlignCenter)
            self.body = QVBoxLayout()
            self.body.addWidget(self.placeholder, 1)
            lay = panel_layout(self)
            lay.addLayout(row)
            lay.addLayout(self.body, 1)
            self.schedule_refresh = RefreshLater(self.refresh, self)
            self._fresh_view = True
            for sig in (self.colour_box.currentIndexChanged, self.terrain_box.toggled, self.ellipsoid_box.toggled,
                        self.ellipsoid_scale.valueChanged):
                sig.connect(lambda *_: self.schedule_refresh())
            self.reset_button.clicked.connect(lambda: self._view("oblique"))
            self.top_button.clicked.connect(lambda: self._view("top"))
            controller.report_changed.connect(self._on_new_report)
            controller.project_replaced.connect(self._on_new_report)
            controller.current_point_changed.connect(lambda _p: self.schedule_refresh())

        def showEvent(self, event):  # noqa: N802
            super().showEvent(event)
            self.ensure_interactor()
            self.schedule_refresh()

        def ensure_interactor(self) -> bool:
            """Create the VTK interactor (once); False where no OpenGL widget can be made (the
            off-screen platform, a remote display): the view then shows static off-screen renders."""
            if self.interactor is not None:
                return True
            if self._unavailable or getattr(self, "_creating", False):
                return False  # (the interactor's constructor shows widgets: no second one from showEvent)
            self._creating = True
            try:
                return self._make_interactor()
            finally:
                self._creating = False

        def _make_interactor(self) -> bool:
            from PySide6.QtGui import QGuiApplication

            if QGuiApplication.platformName() in ("offscreen", "minimal"):
                self._unavailable = f"no OpenGL widgets on the {QGuiApplication.platformName()} platform"
            else:
                # the interactor is made inside a holder: a constructor that fails half-way (no GLX on
                # the display) leaves a child widget behind, which is deleted with the holder
                holder = QWidget(self)
                try:
                    from pyvistaqt import QtInteractor

                    # no periodic re-render (pyvistaqt's default is 5 per second, ~10 % of a core at
                    # idle): the scene is rendered when it changes (render() below) and on paint
                    self.interactor = QtInteractor(holder, auto_update=False)
                    self.interactor.set_background(tuple(c / 255 for c in BACKGROUND_RGB))
                except Exception as exc:  # noqa: BLE001 - no OpenGL: static pictures instead
                    log.debug("no 3D interactor", exc_info=True)
                    self._unavailable = str(exc) or type(exc).__name__
                    self.interactor = None
                    holder.hide()
                    holder.deleteLater()
                else:
                    self.interactor.setParent(self)
                    holder.deleteLater()
            if self.interactor is None:
                log.info("3D view: static renderings (%s)", self._unavailable)
                self.placeholder.hide()
                self.static = QLabel()
                self.static.setAlignment(Qt.AlignmentFlag.AlignCenter)
                self.static.setMinimumSize(200, 150)
                self.static.setToolTip(f"static rendering: {self._unavailable}")
                self.body.addWidget(self.static, 1)
                return False
            self.placeholder.hide()
            self.body.addWidget(self.interactor, 1)
            try:
                self.interactor.enable_point_picking(self._picked, left_clicking=True, show_message=False,
                                                     show_point=False, pickable_window=False)
            except Exception as exc:  # noqa: BLE001
                log.debug("no picking: %s", exc)
            return True

        def resizeEvent(self, event):  # noqa: N802 - a static picture is rendered at the widget's size
            super().resizeEvent(event)
            if self.static is not None and self.scene is not None:
                if not hasattr(self, "_resize_timer"):
                    self._resize_timer = QTimer(self)
                    self._resize_timer.setSingleShot(True)
                    self._resize_timer.setInterval(200)
                    self._resize_timer.timeout.connect(self._render_static)
                self._resize_timer.start()

        def _on_new_report(self) -> None:
            self._fresh_view = True
            self.schedule_refresh()

        def build(self) -> Optional[Scene]:
            c = self.controller
            if c.report is None:
                return None
            return build_scene(c.project, c.report, c.current_point_id, self.colour_box.currentData(),
                               self.terrain_box.isChecked(),
                               self.ellipsoid_scale.value() if self.ellipsoid_box.isChecked() else 0.0)

        def refresh(self) -> None:
            if not self.isVisible():
                return
            try:
                self.scene = self.build()
            except Exception as exc:  # noqa: BLE001
                self.info.setText(f"cannot build the 3D model: {exc}")
                log.warning("cannot build the 3D model: %s", exc)
                return
            if self.scene is None:
                self.info.setText("no solve yet")
                return
            rep = self.controller.report
            self.info.setText(f"{rep.method}: {len(self.scene.camera_ids)} stations, {len(self.scene.point_ids)} points"
                              + (f"; selected {self.scene.selected_point}" if self.scene.selected_point else ""))
            if self.interactor is None:
                self._render_static()
                return
            cam = None if self._fresh_view else self.interactor.camera_position
            self.interactor.clear_actors()
            add_scene(self.interactor, self.scene)
            if cam is None:
                set_view(self.interactor, self.scene, "oblique")
                self._fresh_view = False
            else:
                self.interactor.camera_position = cam
            self.interactor.render()

        def _render_static(self, view: str = "oblique") -> None:
            if self.static is None or self.scene is None:
                return
            from PySide6.QtGui import QImage, QPixmap

            w, h = max(self.static.width(), 320), max(self.static.height(), 200)
            try:
                img = np.ascontiguousarray(render_offscreen(self.scene, size=(w, h), view=view))
            except Exception as exc:  # noqa: BLE001
                self.static.setText(f"3D view unavailable: {exc}")
                return
            self.static_image = img
            q = QImage(img.data, img.shape[1], img.shape[0], 3 * img.shape[1], QImage.Format.Format_RGB888).copy()
            self.static.setPixmap(QPixmap.fromImage(q))

        def _view(self, view: str) -> None:
            if self.interactor is not None and self.scene is not None:
                set_view(self.interactor, self.scene, view)
                self.interactor.render()
            elif self.static is not None:
                self._render_static(view)

        def _picked(self, point, *args) -> None:
            if self.scene is None or point is None:
                return
            q = self.scene.nearest_point(point)
            if q:
                self.controller.set_current_point(q)

        def closeEvent(self, event):  # noqa: N802
            if self.interactor is not None:
                self.interactor.close()
            super().closeEvent(event)

    return StripModelView
