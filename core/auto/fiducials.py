"""Automatic interior orientation: find every fiducial mark, fit the IO, flag what needs review.

For each photo (``measure_fiducials``):

1. *Where to look*: the camera's calibrated fiducial coordinates (mm) placed on the image
   by its pixel size about the image centre, for each quarter turn of the scan allowed
   (film loaded 90 / 180 / 270 degrees); the image size must fit the camera.
2. *Coarse*: normalised cross-correlation (``core.matching.ncc_surface``) of the template,
   box-reduced like the image, over a search window of ``search_radius_mm`` on a reduced
   level chosen so that the reduced template still has ``coarse_template_px`` pixels.
   The quarter turn with the highest total correlation wins. A symmetric layout of a
   symmetric mark cannot tell the rotation (every turn correlates alike, noise decides):
   then fiducials measured by hand on the photo decide, else a neighbouring photo of the
   strip whose rotation is known and the rotation the image content shows between the two
   (``ties.relative_quarter_turns``); when nothing decides, the photo is listed for review.
3. *Fine*: at full resolution, NCC in a few pixels around the coarse peak, then the
   project's least-squares matching (``core.matching.transfer_point``: affine shape and
   radiometry, sigma from ``sigma0^2 (J^T J)^-1``).
4. *IO*: the project's interior orientation (``core.interior``) fitted to the marks
   found (a hand measurement wins over an automatic one); the photo needs review when a
   mark is missing, a correlation is low, or a residual exceeds the warning level.

``FiducialRun`` explains itself (``brief()``, per photo ``PhotoFiducials.line()``);
``fiducial_commands`` turns it into one undoable step.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional

import numpy as np

from ..commands import AddMeasurement, Command, Macro, RemoveMeasurement
from ..interior import InteriorOrientation, RefinementError, interior_orientation
from ..matching import MatchConfig, ncc_surface, transfer_point
from ..model import Camera, Measurement, Photo, Project
from .images import ImageSource, level_grey, window
from .templates import FiducialTemplate

log = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int, str], None]  # (done, total, what)


class AutoError(ValueError):
    """Automatic measurement that cannot start (the message names the photo or camera)."""


@dataclass
class FiducialConfig:
    """Options of the automatic interior orientation. Lengths in mm of the film, px of the scan."""

    search_radius_mm: Optional[float] = None  # around the nominal position (None: 5 % of the format, >= 3 mm)
    coarse_template_px: int = 15  # the template on the reduced level keeps at least this width
    min_correlation: float = 0.75  # the least-squares correlation a mark must reach
    quarter_turns: tuple[int, ...] = (0, 1, 2, 3)  # scan rotations tried (x 90 deg counter-clockwise)
    rotation_margin: float = 0.01  # a turn must raise the mean full-resolution correlation this much over another
    io_model: Optional[str] = None  # None: the project's setting
    warning_um: Optional[float] = None  # None: the project's io_warning_um
    size_tolerance: float = 0.03  # the image may differ this much (relative) from the camera's image size


@dataclass
class FiducialMatch:
    """One mark found (or not) on one photo."""

    fiducial_id: str
    status: str  # "ok", or why not (core.matching statuses, "not_searched")
    message: str
    x: float = math.nan  # px, core.model convention
    y: float = math.nan
    correlation: float = math.nan
    sigma_px: float = math.nan  # the larger of LSM's sigma_x, sigma_y
    coarse_correlation: float = math.nan
    residual_um: Optional[tuple[float, float]] = None  # IO residual (vx, vy) when the mark was used

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass
class PhotoFiducials:
    """The automatic interior orientation of one photo."""

    photo_id: str
    camera_id: str
    template: str = ""
    quarter_turns: int = 0  # the scan's rotation found (x 90 deg counter-clockwise)
    rotation_ambiguous: bool = False  # the marks cannot tell the rotation (symmetric layout and marks, equal scores)
    rotation_decided_by: str = ""  # what told an ambiguous rotation ("" when nothing did: the photo needs review)
    matches: dict[str, FiducialMatch] = field(default_factory=dict)
    kept_manual: list[str] = field(default_factory=list)  # fiducials measured by hand: kept, not replaced
    io: Optional[InteriorOrientation] = None
    problems: list[str] = field(default_factory=list)  # why the photo needs review (sentences)
    error: Optional[str] = None  # the photo could not be processed at all
    seconds: float = 0.0

    @property
    def found(self) -> list[str]:
        return [f for f, m in self.matches.items() if m.ok]

    @property
    def missing(self) -> list[str]:
        return [f for f, m in self.matches.items() if not m.ok]

    @property
    def rms_um(self) -> Optional[float]:
        """RMS of the IO residuals over the fiducials (um, both axes), None without a fit."""
        if self.io is None or not self.io.residuals_um:
            return None
        v = np.array(list(self.io.residuals_um.values()))
        return float(np.sqrt((v ** 2).sum(axis=1).mean()))

    @property
    def needs_review(self) -> bool:
        return bool(self.error or self.problems)

    def line(self) -> str:
        """One line for the operator: RMS, rotation, what was not found."""
        if self.error:
            return f"{self.photo_id}: NOT MEASURED: {self.error}"
        rms = f"{self.rms_um:6.2f} um" if self.rms_um is not None else "   -    "
        rot = f" rotated {90 * self.quarter_turns} deg" if self.quarter_turns else ""
        if self.rotation_ambiguous and self.rotation_decided_by:
            rot += f" (rotation told by {self.rotation_decided_by})"
        text = f"{self.photo_id}: IO rms {rms}, {len(self.found)}/{len(self.matches)} found{rot}"
        if self.missing:
            text += "; not found: " + ", ".join(f"{f} ({self.matches[f].message})" for f in self.missing)
        if self.problems:
            text += "; REVIEW: " + "; ".join(self.problems)
        return text


@dataclass
class FiducialRun:
    """All photos of one run of ``measure_fiducials``."""

    photos: list[PhotoFiducials] = field(default_factory=list)
    cancelled: bool = False
    warning_um: float = 15.0

    def needing_review(self) -> list[PhotoFiducials]:
        return [p for p in self.photos if p.needs_review]

    def brief(self) -> str:
        n = len(self.photos)
        found = sum(len(p.found) for p in self.photos)
        total = sum(len(p.matches) for p in self.photos)
        rms = [p.rms_um for p in self.photos if p.rms_um is not None]
        worst = f", worst photo rms {max(rms):.2f} um" if rms else ""
        review = self.needing_review()
        text = (f"automatic fiducials: {n} photo(s), {found}/{total} marks found{worst}; "
                f"{len(review)} photo(s) to review" + (f" ({', '.join(p.photo_id for p in review)})" if review else ""))
        return text + (" -- CANCELLED" if self.cancelled else "")


# -- placing the marks -------------------------------------------------------------------
def nominal_positions(camera: Camera, image_size: tuple[int, int], quarter_turns: int) -> dict[str, tuple[float, float]]:
    """Where the calibrated fiducials fall on the scan (px) with the fiducial frame centred on the image."""
    ps = camera.pixel_size_mm
    w, h = image_size
    out = {}
    for fid, (x, y) in camera.fiducials_mm.items():
        u, v = x / ps, -y / ps  # offsets right / down from the centre, unrotated
        for _ in range(quarter_turns % 4):
            u, v = v, -u  # a quarter turn counter-clockwise (as np.rot90)
        out[fid] = (w / 2 + u, h / 2 + v)
    return out


def check_camera(photo: Photo, camera: Camera, image_size: tuple[int, int], tolerance: float) -> list[int]:
    """The quarter-turn parities the image size allows; AutoError when it fits the camera in neither."""
    if not camera.fiducials_mm:
        raise AutoError(f"photo {photo.id}: camera {camera.id} has no calibrated fiducials")
    if not camera.pixel_size_mm:
        raise AutoError(f"photo {photo.id}: camera {camera.id} has no pixel size (mm) to place the fiducials")
    w, h = image_size
    if camera.image_size_px:
        cw, ch = camera.image_size_px
    else:
        span = np.ptp(np.array(list(camera.fiducials_mm.values())), axis=0) / camera.pixel_size_mm
        cw, ch = span  # the fiducials must at least fit on the image
        if (w >= cw and h >= ch) or (w >= ch and h >= cw):
            return [0, 1]
        raise AutoError(f"photo {photo.id}: the image ({w} x {h} px) is smaller than the fiducial layout of camera "
                        f"{camera.id} ({cw:.0f} x {ch:.0f} px): wrong camera or pixel size?")

    def fits(a, b):
        return abs(w - a) <= tolerance * a and abs(h - b) <= tolerance * b

    parities = [p for p, (a, b) in enumerate([(cw, ch), (ch, cw)]) if fits(a, b)]
    if not parities:
        raise AutoError(f"photo {photo.id}: the image is {w} x {h} px but camera {camera.id} scans {cw} x {ch} px: "
                        "wrong camera?")
    return parities


def _coarse_level(template: FiducialTemplate, cfg: FiducialConfig) -> int:
    width = template.image.shape[0]
    return max(0, int(math.floor(math.log2(max(1.0, width / cfg.coarse_template_px)))))


def _coarse_search(level_image: np.ndarray, level: int, tmpl_small: np.ndarray, xy: tuple[float, float],
                   radius_px: float) -> tuple[float, float, float]:
    """NCC peak (x, y level-0 px, correlation) of the reduced template around level-0 ``xy``."""
    s = 2 ** level
    m = tmpl_small.shape[0] // 2
    cx, cy = xy[0] / s, xy[1] / s
    r = int(math.ceil(radius_px / s)) + m + 1
    rows, cols = level_image.shape
    c0, c1 = max(0, int(cx) - r), min(cols, int(cx) + r + 1)
    r0, r1 = max(0, int(cy) - r), min(rows, int(cy) + r + 1)
    if c1 - c0 < tmpl_small.shape[1] + 2 or r1 - r0 < tmpl_small.shape[0] + 2:
        return math.nan, math.nan, math.nan
    surf = ncc_surface(tmpl_small, level_image[r0:r1, c0:c1])
    i, j = np.unravel_index(int(np.argmax(surf)), surf.shape)
    # placement (i, j) puts the template centre on level pixel (r0 + i + m, c0 + j + m)
    return (c0 + j + m + 0.5) * s, (r0 + i + m + 0.5) * s, float(surf[i, j])


def _symmetric_turns(camera: Camera, templates: dict[str, FiducialTemplate], first: FiducialTemplate,
                     tolerance_mm: float, min_correlation: float = 0.98) -> list[int]:
    """The quarter turns (1..3) that map the fiducial layout onto itself, each mark onto one that looks
    alike turned (correlation >= ``min_correlation``: the difference is the scan's noise): under them the
    marks cannot tell the scan's rotation (a symmetric layout of one symmetric mark type)."""
    fids = list(camera.fiducials_mm)
    xy = np.array([camera.fiducials_mm[f] for f in fids], dtype=np.float64)
    xy -= xy.mean(axis=0)

    def alike(a: np.ndarray, b: np.ndarray) -> bool:
        if a.shape != b.shape:
            return False
        a0, b0 = a - a.mean(), b - b.mean()
        den = math.sqrt(float((a0 * a0).sum() * (b0 * b0).sum()))
        return den > 0 and float((a0 * b0).sum()) / den >= min_correlation

    out = []
    for d in (1, 2, 3):
        turned = xy.copy()
        for _ in range(d):
            turned = np.column_stack([-turned[:, 1], turned[:, 0]])  # counter-clockwise, y up (the film frame)
        ok = True
        for i, f in enumerate(fids):
            j = int(np.argmin(np.hypot(*(xy - turned[i]).T)))
            if (math.hypot(*(xy[j] - turned[i])) > tolerance_mm
                    or not alike(templates.get(f, first).rotated(d).image, templates.get(fids[j], first).image)):
                ok = False
                break
        if ok:
            out.append(d)
    return out


def _turn_from_hand(photo: Photo, camera: Camera, size: tuple[int, int], turns: list[int],
                    radius_px: float) -> Optional[int]:
    """The one quarter turn of ``turns`` whose nominal positions agree (within ``radius_px``) with the
    fiducials measured by hand on ``photo`` (at least two), else None."""
    hand = [m for m in photo.fiducials() if m.unit == "px" and not m.automatic and m.active
            and m.point_id in camera.fiducials_mm]
    if len(hand) < 2:
        return None
    fits = []
    for q in turns:
        nominal = nominal_positions(camera, size, q)
        if max(math.hypot(m.x - nominal[m.point_id][0], m.y - nominal[m.point_id][1]) for m in hand) <= radius_px:
            fits.append(q)
    return fits[0] if len(fits) == 1 else None


def _full_resolution_score(source: ImageSource, templates: dict[str, FiducialTemplate], first: FiducialTemplate,
                           coarse: dict[str, tuple[float, float, float]], q: int, level: int) -> float:
    """Sum over the marks of the full-resolution NCC peak near the coarse positions of quarter turn ``q``."""
    total = 0.0
    for fid, (x, y, c) in coarse.items():
        if math.isnan(c):
            continue
        t = templates.get(fid, first).rotated(q)
        n, reach = t.half_size_px, 2 ** level + 2
        win, off = window(source, x - n - reach, y - n - reach, x + n + reach + 1, y + n + reach + 1)
        if win.shape[0] > t.image.shape[0] and win.shape[1] > t.image.shape[1]:
            total += float(ncc_surface(t.image, win).max())
    return total


def _fine_match(source: ImageSource, template: FiducialTemplate, xy: tuple[float, float], level: int,
                cfg: FiducialConfig) -> FiducialMatch:
    n = template.half_size_px
    reach = 2 ** level + 3
    win, off = window(source, xy[0] - n - reach - 4, xy[1] - n - reach - 4, xy[0] + n + reach + 5,
                      xy[1] + n + reach + 5)
    mcfg = MatchConfig(half_size_px=template.match_half_size_px, search_radius_px=reach,
                       min_correlation=cfg.min_correlation)
    res = transfer_point(template.image, template.centre, win, xy, mcfg, offset_to=off)
    return FiducialMatch("", res.status, res.message, res.x, res.y, res.correlation,
                         float(max(res.sigma_x_px, res.sigma_y_px)))


def measure_photo_fiducials(photo: Photo, camera: Camera, source: ImageSource,
                            templates: dict[str, FiducialTemplate], settings_model: str, warning_um: float,
                            cfg: FiducialConfig, turn_hint: Optional[tuple[int, str]] = None) -> PhotoFiducials:
    """Find the fiducials of one photo and fit its IO (see the module docstring).

    ``turn_hint``: (quarter turns, why) from elsewhere (a neighbouring photo), used only when the marks
    cannot tell the rotation."""
    t0 = time.perf_counter()
    out = PhotoFiducials(photo.id, camera.id)
    size = source.level_size(0)
    parities = check_camera(photo, camera, size, cfg.size_tolerance)
    turns = [q for q in cfg.quarter_turns if q % 2 in parities] or [0]
    first = next(iter(templates.values()))
    out.template = first.source
    level = _coarse_level(first, cfg)
    while level > 0 and min(source.level_size(level)) < 64:
        level -= 1
    small_image = level_grey(source, level).astype(np.float64)
    fmt = max(np.ptp(np.array(list(camera.fiducials_mm.values())), axis=0))
    radius_mm = cfg.search_radius_mm if cfg.search_radius_mm is not None else max(3.0, 0.05 * fmt)
    radius_px = radius_mm / camera.pixel_size_mm
    reduced = {}  # (template id, turns) -> reduced array
    candidates = {}
    coarse_of = {}  # turns -> coarse positions
    for q in turns:
        nominal = nominal_positions(camera, size, q)
        found = {}
        for fid, xy in nominal.items():
            t = templates.get(fid, first).rotated(q)
            key = (id(templates.get(fid, first)), q)
            if key not in reduced:
                reduced[key] = t.reduced(2 ** level)
            found[fid] = _coarse_search(small_image, level, reduced[key], xy, radius_px)
        score = sum(c for _, _, c in found.values() if not math.isnan(c))
        candidates[q] = (score, found)
        coarse_of[q] = found
    # a turn must beat the unrotated scan clearly (mean correlation + rotation_margin): with a
    # symmetric layout and mark every turn correlates alike and the ids cannot be told apart
    # turns the coarse level cannot tell apart are compared by NCC at full resolution
    nf = len(camera.fiducials_mm)
    top = max(c[0] for c in candidates.values())
    close = [q for q in candidates if candidates[q][0] >= top - 0.05 * nf]
    if len(close) > 1:
        fine_scores = {q: _full_resolution_score(source, templates, first, candidates[q][1], q, level) for q in close}
        log.debug("photo %s: full-resolution scores %s", photo.id, {q: round(v, 3) for q, v in fine_scores.items()})
        candidates = {q: (fine_scores[q], candidates[q][1]) for q in close}
    margin = cfg.rotation_margin * nf
    best = max(candidates, key=lambda q: candidates[q][0])
    if 0 in candidates and best != 0 and candidates[0][0] >= candidates[best][0] - margin:
        best = 0
    ties = [q for q in candidates if q != best and candidates[q][0] >= candidates[best][0] - margin]
    # turns under which layout and marks look alike correlate alike whatever the scores say (noise decides)
    alike = {(best + d) % 4 for d in _symmetric_turns(camera, templates, first, 0.5 * radius_mm)} & set(turns)
    ambiguous = sorted(set(ties) | alike | {best})
    if len(ambiguous) > 1:
        out.rotation_ambiguous = True
        by_hand = _turn_from_hand(photo, camera, size, ambiguous, radius_px)
        if by_hand is not None:
            best, out.rotation_decided_by = by_hand, "the fiducials measured by hand"
        elif turn_hint is not None and turn_hint[0] in ambiguous:
            best, out.rotation_decided_by = turn_hint
        else:
            best = 0 if 0 in ambiguous else best
            out.problems.append(
                "the scan's rotation cannot be told (the marks look alike turned by "
                + ", ".join(f"{90 * ((q - best) % 4)}" for q in ambiguous if q != best)
                + f" deg): {90 * best} deg assumed; check that fiducial {next(iter(camera.fiducials_mm))} is where the "
                "camera puts it, or measure two fiducials by hand")
    out.quarter_turns = best
    coarse = coarse_of[best]
    for fid, (x, y, c) in coarse.items():
        if math.isnan(c):
            out.matches[fid] = FiducialMatch(fid, "out_of_image", "its search window leaves the image")
            continue
        t = templates.get(fid, first).rotated(best)
        m = _fine_match(source, t, (x, y), level, cfg)
        m.fiducial_id = fid
        m.coarse_correlation = c
        if m.status == "ok" and math.hypot(m.x - x, m.y - y) > 2 ** level + 3:
            m.status, m.message = "no_convergence", "the fine match left the coarse peak"
        out.matches[fid] = m
    if not out.found:
        best_c = max((m.coarse_correlation for m in out.matches.values() if not math.isnan(m.coarse_correlation)),
                     default=math.nan)
        raise AutoError(f"photo {photo.id}: the template ({first.source}) matches none of the "
                        f"{len(out.matches)} fiducials (best correlation {best_c:.2f}): wrong template or camera?")
    # the IO of the marks found; a hand measurement wins
    trial = Photo(photo.id, photo.camera_id)
    manual = {m.point_id: m for m in photo.fiducials() if not m.automatic and m.active}
    out.kept_manual = [f for f in out.matches if f in manual]
    for fid, m in out.matches.items():
        if fid in manual:
            trial.measurements.append(manual[fid])
        elif m.ok:
            trial.measurements.append(Measurement(fid, m.x, m.y, "px", kind="fiducial"))
    try:
        out.io = interior_orientation(camera, trial, settings_model)
    except RefinementError as exc:
        out.problems.append(str(exc))
    if out.io is not None:
        for fid, v in out.io.residuals_um.items():
            if fid in out.matches:
                out.matches[fid].residual_um = v
        worst = max(out.io.residuals_um.items(), key=lambda kv: math.hypot(*kv[1]), default=None)
        if worst is not None and math.hypot(*worst[1]) > warning_um:
            out.problems.append(f"residual {math.hypot(*worst[1]):.1f} um at {worst[0]} exceeds {warning_um:g} um")
    if out.missing:
        out.problems.append("not found: " + ", ".join(out.missing))
    out.seconds = time.perf_counter() - t0
    return out


def measure_fiducials(project: Project, images: Callable[[Photo], ImageSource],
                      photo_ids: Optional[Iterable[str]] = None, config: FiducialConfig | None = None,
                      templates: Optional[dict[str, dict[str, FiducialTemplate]]] = None,
                      progress: Optional[ProgressCallback] = None,
                      cancelled: Optional[Callable[[], bool]] = None) -> FiducialRun:
    """Automatic interior orientation of ``photo_ids`` (default all photos).

    ``images(photo)`` opens a photo's image (an ``ImageSource``). ``templates``: per camera
    id, ``{fiducial id: template}``; by default cut from the photo of that camera with the
    most hand-measured fiducials (``templates.templates_from_photo``). A photo that cannot
    be processed gets ``error`` (one sentence naming it) and the run goes on.
    """
    from .templates import TemplateError, template_photo, templates_from_photo

    cfg = config or FiducialConfig()
    s = project.settings
    model = cfg.io_model or s.io_model
    warning = cfg.warning_um if cfg.warning_um is not None else s.io_warning_um
    ids = list(photo_ids) if photo_ids is not None else project.photo_ids()
    run = FiducialRun(warning_um=warning)
    templates = dict(templates or {})
    for k, pid in enumerate(ids):
        if cancelled is not None and cancelled():
            run.cancelled = True
            break
        if progress is not None:
            progress(k, len(ids), f"fiducials of {pid}")
        try:
            photo = project.photo(pid)
        except KeyError:
            run.photos.append(PhotoFiducials(pid, "", error=f"photo {pid}: not in the project"))
            continue
        camera = project.cameras.get(photo.camera_id)
        try:
            if camera is None:
                raise AutoError(f"photo {pid}: camera {photo.camera_id!r} is not in the project")
            if camera.id not in templates:
                src_photo = template_photo(project.photos, camera)
                if src_photo is None:
                    raise AutoError(f"photo {pid}: no photo of camera {camera.id} has hand-measured fiducials to cut "
                                    "a template from; measure one photo's fiducials or give a drawn template")
                half = default_template_half_size(camera)
                templates[camera.id] = templates_from_photo(images(src_photo), src_photo, camera, half)
            result = measure_photo_fiducials(photo, camera, images(photo), templates[camera.id], model, warning, cfg)
        except (AutoError, TemplateError, OSError, ValueError) as exc:
            result = PhotoFiducials(pid, photo.camera_id, error=_strip_photo(str(exc), pid))
        run.photos.append(result)
    _rotations_from_neighbours(project, images, run, templates, model, warning, cfg)
    for result in run.photos:
        log.info("%s", result.line())
    if progress is not None:
        progress(len(run.photos), len(ids), "fiducials done")
    return run


def _rotations_from_neighbours(project: Project, images: Callable[[Photo], ImageSource], run: FiducialRun,
                               templates: dict[str, dict[str, FiducialTemplate]], model: str, warning: float,
                               cfg: FiducialConfig) -> None:
    """Photos whose marks cannot tell the scan's rotation take it from a neighbour of their strip whose
    rotation is known (told by its marks, or by fiducials measured by hand), turned by the rotation the
    image content shows between the two (``ties.relative_quarter_turns``); the rest stay listed for review."""
    from .ties import relative_quarter_turns, rotation_features

    features: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def feats(photo: Photo):
        if photo.id not in features:
            features[photo.id] = rotation_features(images(photo))
        return features[photo.id]

    known: dict[str, int] = {r.photo_id: r.quarter_turns for r in run.photos
                             if not r.error and (not r.rotation_ambiguous or r.rotation_decided_by)}
    open_ = {r.photo_id: k for k, r in enumerate(run.photos)
             if not r.error and r.rotation_ambiguous and not r.rotation_decided_by}
    if not open_:
        return
    for photo in project.photos:  # photos outside the run whose hand-measured fiducials tell their rotation
        cam = project.cameras.get(photo.camera_id)
        if photo.id in known or photo.id in open_ or cam is None or not cam.fiducials_mm or not cam.pixel_size_mm:
            continue
        hand = sum(1 for m in photo.fiducials() if m.unit == "px" and not m.automatic and m.active)
        if hand >= 2:
            try:
                size = images(photo).level_size(0)
            except (OSError, ValueError):
                continue
            fmt = max(np.ptp(np.array(list(cam.fiducials_mm.values())), axis=0))
            radius = (cfg.search_radius_mm if cfg.search_radius_mm is not None else max(3.0, 0.05 * fmt)) \
                / cam.pixel_size_mm
            q = _turn_from_hand(photo, cam, size, list(cfg.quarter_turns), radius)
            if q is not None:
                known[photo.id] = q
    strip_of = {p.id: (k, i) for k, strip in enumerate(project.strips()) for i, p in enumerate(strip)}
    strips = project.strips()
    changed = True
    while changed and open_:
        changed = False
        for pid in list(open_):
            if pid not in strip_of:
                continue
            k, i = strip_of[pid]
            near = sorted((p for p in strips[k] if p.id in known), key=lambda p: abs(strip_of[p.id][1] - i))
            for nb in near[:2]:
                try:
                    rel = relative_quarter_turns(feats(nb), feats(project.photo(pid)))
                except (OSError, ValueError):
                    rel = None
                if rel is None:
                    continue
                photo = project.photo(pid)
                hint = ((known[nb.id] + rel) % 4, f"photo {nb.id}'s rotation and the image content between the two")
                result = measure_photo_fiducials(photo, project.cameras[photo.camera_id], images(photo),
                                                 templates[photo.camera_id], model, warning, cfg, turn_hint=hint)
                if result.rotation_decided_by:
                    run.photos[open_.pop(pid)] = result
                    known[pid] = result.quarter_turns
                    changed = True
                    break


def _strip_photo(msg: str, pid: str) -> str:
    prefix = f"photo {pid}: "
    return msg[len(prefix):] if msg.startswith(prefix) else msg


def default_template_half_size(camera: Camera, mark_mm: float = 3.0) -> int:
    """Half size (px) of a template cut around a fiducial: a ``mark_mm`` mark plus margin, 12..200 px."""
    return int(min(200, max(12, math.ceil(0.5 * mark_mm / camera.pixel_size_mm) + 6)))


def fiducial_commands(project: Project, run: FiducialRun, only_ok: bool = True) -> Optional[Command]:
    """One undoable step that stores the marks found as automatic fiducial measurements.

    A fiducial measured by hand is kept; an earlier automatic one is replaced. Photos with
    an error are skipped. None when there is nothing to change.
    """
    cmds: list[Command] = []
    for res in run.photos:
        if res.error:
            continue
        photo = project.photo(res.photo_id)
        for fid, m in res.matches.items():
            if not m.ok and only_ok:
                continue
            old = photo.find(fid, "fiducial")
            if old is not None and not old.automatic:
                continue
            if old is not None:
                cmds.append(RemoveMeasurement(res.photo_id, fid, fiducial=True))
            cmds.append(AddMeasurement(res.photo_id, Measurement(
                fid, float(m.x), float(m.y), "px", kind="fiducial", source="automatic",
                correlation=float(np.clip(m.correlation, -1, 1)),
                match_sigma_px=float(m.sigma_px) if m.sigma_px > 0 and math.isfinite(m.sigma_px) else None)))
    if not cmds:
        return None
    n = len(run.photos)
    return Macro(cmds, f"automatic fiducials on {n} photo{'s' if n != 1 else ''}")
