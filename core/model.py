"""The project document: everything an operator works with, as typed objects.

Conventions (used everywhere in ``core``):

* Image measurements are stored in the unit they were taken in: ``"px"``
  (column, row of the scanned image; origin at the top-left corner of the image,
  row down: pixel (c, r) covers [c, c+1) x [r, r+1), its centre is (c + 0.5, r + 0.5)) or ``"mm"`` (the camera's calibrated *fiducial frame*: x right,
  y up, the frame in which ``Camera.principal_point_mm`` and the calibrated
  fiducial coordinates are given).
* For a camera without calibrated fiducials the fiducial frame is the pixel grid
  scaled by ``pixel_size_mm``: origin at the top-left corner of the image, x right,
  y *up* (so ``y = -row * pixel_size_mm``). Strasbourg's principal point, given by
  DBAT as 26.577 mm right and 38.811 mm down from the top-left corner, is therefore
  ``(26.577, -38.811)`` here.
* Photo coordinates (what the solvers use) are fiducial-frame millimetres minus the
  principal point, corrected for lens distortion and refraction (``core.refinement``).
* Ground coordinates in metres; angles of exterior orientation stored in degrees
  (omega, phi, kappa; sequential about X, Y, Z, see ``core.geometry``).

The document emits :class:`Change` events through ``Project.events``; every
modification made by the GUI goes through the command objects of ``core.commands``.
"""
from __future__ import annotations

import dataclasses
import enum
import itertools
import operator
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator, Literal, Optional, get_args

from .methods import METHODS, Method  # noqa: F401 - re-exported: the names come from the registry (core.methods)

MeasurementKind = Literal["tie", "control", "check", "fiducial"]
PointRole = Literal["control", "horizontal", "vertical", "check", "tie"]
Unit = Literal["px", "mm"]
IOModel = Literal["similarity", "affine", "projective"]
MEASUREMENT_KINDS = get_args(MeasurementKind)
MeasurementSource = Literal["manual", "automatic"]  # who placed a measurement: the operator or image matching
MEASUREMENT_SOURCES = get_args(MeasurementSource)
POINT_ROLES = get_args(PointRole)
UNITS = get_args(Unit)
IO_MODELS = get_args(IOModel)
CONTROL_ROLES = ("control", "horizontal", "vertical")


@dataclass
class Distortion:
    """Lens distortion of a camera (the Brown form, r in mm), distorted minus ideal.

    Radial: dr = k0 r + k1 r^3 + k2 r^5 + k3 r^7 (mm), i.e. dx = x (k0 + k1 r^2 + k2 r^4
    + k3 r^6); ``k0`` is the linear ("balanced") term some certificates give: the
    Calgary camera's "K0, K1, K2" are ``k0, k1, k2`` here. Decentering P1, P2:
    dx = P1 (r^2 + 2 x^2) + 2 P2 x y, dy = P2 (r^2 + 2 y^2) + 2 P1 x y.
    ``radial_table`` is a calibration-certificate table ``[(r_mm, dr_um), ...]``
    interpolated linearly; it adds to the polynomial. ``core.corrections`` subtracts
    the distortion.
    """

    k0: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    radial_table: list[tuple[float, float]] = field(default_factory=list)

    def is_zero(self) -> bool:
        return not (self.k0 or self.k1 or self.k2 or self.k3 or self.p1 or self.p2 or self.radial_table)


@dataclass
class Camera:
    """A calibrated metric camera (or a scanner set-up of one)."""

    id: str
    focal_mm: float
    principal_point_mm: tuple[float, float] = (0.0, 0.0)
    format_mm: Optional[tuple[float, float]] = None
    pixel_size_mm: Optional[float] = None
    image_size_px: Optional[tuple[int, int]] = None  # (width, height)
    fiducials_mm: dict[str, tuple[float, float]] = field(default_factory=dict)
    distortion: Distortion = field(default_factory=Distortion)
    name: str = ""


@dataclass(slots=True)
class ExteriorOrientation:
    """Projection centre (m, ground system) and omega, phi, kappa (degrees)."""

    X0: float
    Y0: float
    Z0: float
    omega_deg: float = 0.0
    phi_deg: float = 0.0
    kappa_deg: float = 0.0

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.X0, self.Y0, self.Z0, self.omega_deg, self.phi_deg, self.kappa_deg)


@dataclass(slots=True)
class Measurement:
    """One image of a point (or fiducial) on one photo. Slots: a large import holds millions of them
    (half the memory and the time to build)."""

    point_id: str
    x: float
    y: float
    unit: Unit = "px"
    sigma_um: Optional[float] = None  # None: the project's image sigma
    active: bool = True
    kind: MeasurementKind = "tie"
    source: MeasurementSource = "manual"  # "manual" (the operator) or "automatic" (core.auto matching); a hand measurement wins
    correlation: Optional[float] = None  # matching correlation coefficient (automatic measurements)
    match_sigma_px: Optional[float] = None  # least-squares matching sigma (the larger of x, y; px), automatic

    @property
    def automatic(self) -> bool:
        return self.source == "automatic"

    def copy(self) -> "Measurement":
        """A copy (every field is immutable: as deep as ``copy.deepcopy``, a fraction of its time)."""
        return Measurement(*_MEASUREMENT_FIELDS(self))


@dataclass(slots=True)
class Photo:
    """One photograph of a strip."""

    id: str
    camera_id: str
    image: Optional[str] = None  # path relative to the project file
    strip: int = 0
    position: int = 0  # order within its strip (flight order)
    approx_eo: Optional[ExteriorOrientation] = None
    measurements: list[Measurement] = field(default_factory=list)

    def find(self, point_id: str, kind: Optional[str] = None) -> Optional[Measurement]:
        for m in self.measurements:
            if m.point_id == point_id and (kind is None or (m.kind == "fiducial") == (kind == "fiducial")):
                return m
        return None

    def points(self) -> list[Measurement]:
        """Measurements of ground points (everything but fiducials)."""
        return list(itertools.compress(self.measurements,
                                       map(operator.ne, itertools.repeat("fiducial"), map(_KIND, self.measurements))))

    def fiducials(self) -> list[Measurement]:
        return [m for m in self.measurements if m.kind == "fiducial"]

    def copy(self) -> "Photo":
        """A deep copy (its orientation and measurements copied too)."""
        eo = ExteriorOrientation(*_EO_FIELDS(self.approx_eo)) if self.approx_eo is not None else None
        return Photo(self.id, self.camera_id, self.image, self.strip, self.position, eo,
                     [Measurement(*f) for f in map(_MEASUREMENT_FIELDS, self.measurements)] if self.measurements else [])


@dataclass(slots=True)
class GroundPoint:
    """A ground point: control, check or tie.

    ``sigma_m`` per axis: ``None`` for an axis that is not controlled, ``0`` holds
    the coordinate fixed. Coordinates are in the project's control CRS.
    """

    id: str
    X: Optional[float] = None
    Y: Optional[float] = None
    Z: Optional[float] = None
    sigma_m: tuple[Optional[float], Optional[float], Optional[float]] = (None, None, None)
    role: PointRole = "tie"
    name: str = ""

    def has_xyz(self) -> bool:
        return self.X is not None and self.Y is not None and self.Z is not None

    def copy(self) -> "GroundPoint":
        """A copy (every field is immutable, ``sigma_m`` a tuple: as deep as ``copy.deepcopy``)."""
        return GroundPoint(*_POINT_FIELDS(self))


SnoopingTest = Literal["auto", "w", "tau"]
RobustMethod = Literal["none", "huber", "danish"]
StartMethod = Literal["auto", "triplets", "similarity", "approximate"]
CheckPointUse = Literal["ties", "independent"]
SNOOPING_TESTS = get_args(SnoopingTest)
ROBUST_CHOICES = get_args(RobustMethod)
START_CHOICES = get_args(StartMethod)
CHECK_POINT_CHOICES = get_args(CheckPointUse)
InteriorChoice = Literal["fixed", "self-calibration"]
CameraModelChoice = Literal["brown", "dbat1", "dbat2", "dbat3", "dbat4", "dbat5", "ebner"]
GnssDrift = Literal["none", "shift", "shift+drift"]


NUMBER_LIST_SETTINGS = {  # the Settings that are comma-separated numbers: (allowed counts, non-negative)
    "prior_eo_sigma": ((3, 6), True),
    "gnss_lever_arm_m": ((3,), False),
}


def number_list(text: str, sizes: tuple[int, ...], name: str, non_negative: bool = True) -> Optional[tuple[float, ...]]:
    """A setting of comma-separated numbers ("0.05, 0.05, 0.1"; "" or "none": None), with one of ``sizes``
    counts; "nan" for an element not given. Raises ValueError naming the setting and the problem."""
    t = (text or "").strip()
    if t.lower() in ("", "none"):
        return None
    parts = [p for p in t.replace(";", ",").replace(" ", ",").split(",") if p]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"{name}: {text!r} is not a list of numbers") from None
    if len(values) not in sizes:
        raise ValueError(f"{name}: {len(values)} numbers, expected {' or '.join(map(str, sizes))}")
    if non_negative and any(v < 0 for v in values):
        raise ValueError(f"{name}: {text!r} has a negative value")
    return values


@dataclass
class Settings:
    """Options of the solves. One comment an option, units in the name."""

    image_sigma_um: float = 5.0  # a-priori sigma of an image coordinate
    method: Method = "triplets"  # default method of `solve` (core.methods)
    io_model: IOModel = "affine"  # interior orientation from fiducials
    io_warning_um: float = 15.0  # warn when a fiducial residual exceeds this
    snooping_alpha: float = 0.001  # significance level of Baarda's data snooping
    snooping: bool = True  # data snooping (iterative removal of the worst observation above the critical value)
    snooping_test: SnoopingTest = "auto"  # "w": Baarda's w-test with the a-priori sigma; "tau": Pope's tau-test with
    #                                       sigma0; "auto": w while the global test accepts the a-priori sigma, else tau
    #                                       (re-decided every round: the bundle by its global test, the strip
    #                                       windows by theirs, the model stage by the windows')
    global_test_alpha: float = 0.05  # significance level of the chi-square global test of sigma0
    robust: RobustMethod = "none"  # bundle: "none", "huber" or "danish" down-weighting before the snooping
    start: StartMethod = "auto"  # bundle initial values: "auto", "triplets", "similarity" or "approximate"
    check_points: CheckPointUse = "ties"  # check points' images tie the photos ("ties") or stay out ("independent")
    max_iterations: int = 30  # Gauss-Newton iterations before giving up
    convergence_tolerance: float = 1e-10  # ends the iterations: the bundle at this relative change of v'Pv, the
    #                                       windows at a largest correction of 1000 x this (model units, rad)
    apply_refraction: bool = False  # atmospheric refraction correction
    apply_earth_curvature: bool = False  # image-space curvature (control not local)
    strip_polynomial_degree: int = 3  # cantilever adjustment: 0 none (1 = the similarity itself), 2 or 3;
    #                                   lowered automatically to what the control along the strip determines
    terrain_height_m: Optional[float] = None  # mean terrain height above the datum (refraction, curvature)
    flying_height_m: Optional[float] = None  # above the datum, for photos without approximate Z0 (refraction)
    interior: InteriorChoice = "fixed"  # bundle: the camera "fixed", or "self-calibration" (its parameters estimated)
    camera_model: CameraModelChoice = "brown"  # self-calibration: "brown" (the Camera's fields c, x0, y0, k1-k3,
    #                                            p1, p2), DBAT's backward models "dbat1".."dbat5", "ebner" (12 APs)
    calibrate: str = "c,pp,k1"  # self-calibration: the parameters estimated, comma-separated ("pp": principal point)
    prior_eo_sigma: str = ""  # bundle GNSS/INS: sigmas of the photos' approximate orientation as observations,
    #                           "sX,sY,sZ[,s_omega,s_phi,s_kappa]" (m, deg; nan: not observed); "" none
    gnss_lever_arm_m: str = "0,0,0"  # GNSS antenna minus projection centre in the image axes x, y, z (m)
    gnss_drift: GnssDrift = "none"  # per-strip GNSS errors as unknowns: "none", "shift", "shift+drift"


class ChangeKind(str, enum.Enum):
    """What changed in the document: the vocabulary of the change events (a str, so that views
    may compare with the plain names too)."""

    MEASUREMENT_ADDED = "measurement_added"
    MEASUREMENT_REMOVED = "measurement_removed"
    MEASUREMENT_MOVED = "measurement_moved"
    MEASUREMENT_STATE = "measurement_state"  # switched on/off (rejected)
    MEASUREMENT_RENAMED = "measurement_renamed"
    POINT_CHANGED = "point_changed"
    SETTINGS_CHANGED = "settings_changed"
    CAMERA_CHANGED = "camera_changed"
    PHOTO_CHANGED = "photo_changed"
    RESULTS_CHANGED = "results_changed"
    PHOTOS_CHANGED = "photos_changed"  # photos added, removed or reordered (the strip structure)
    CAMERAS_CHANGED = "cameras_changed"  # cameras added, removed or replaced
    CONTENT_REPLACED = "content_replaced"  # an import replaced points or orientations in one step

    def __str__(self) -> str:
        return self.value


@dataclass
class Change:
    """A change of the document: ``what`` names it (a :class:`ChangeKind`), ids locate it."""

    what: ChangeKind
    photo_id: Optional[str] = None
    point_id: Optional[str] = None

    def __post_init__(self):
        self.what = ChangeKind(self.what)  # an unknown name is a programming error, caught at once


class Events:
    """A minimal Qt-free signal: ``connect(callback)``, ``emit(change)``."""

    def __init__(self) -> None:
        self._callbacks: list[Callable[[Change], None]] = []

    def connect(self, callback: Callable[[Change], None]) -> None:
        self._callbacks.append(callback)

    def disconnect(self, callback: Callable[[Change], None]) -> None:
        self._callbacks.remove(callback)

    def emit(self, change: Change) -> None:
        for cb in list(self._callbacks):
            cb(change)


@dataclass
class Project:
    """The whole document. Photos are kept sorted by (strip, position)."""

    name: str = "untitled"
    control_crs: Optional[str] = None  # e.g. "EPSG:2056+5728"; None: a local system
    cameras: dict[str, Camera] = field(default_factory=dict)
    photos: list[Photo] = field(default_factory=list)
    points: dict[str, GroundPoint] = field(default_factory=dict)
    settings: Settings = field(default_factory=Settings)
    results: dict[str, dict] = field(default_factory=dict)  # method -> summary of the last solve
    events: Events = field(default_factory=Events, repr=False, compare=False)

    # -- lookup -------------------------------------------------------------
    def photo(self, photo_id: str) -> Photo:
        for p in self.photos:
            if p.id == photo_id:
                return p
        raise KeyError(f"no photo {photo_id!r}")

    def photo_ids(self) -> list[str]:
        return [p.id for p in self.photos]

    def strips(self) -> list[list[Photo]]:
        """Photos grouped by strip, each in flight order."""
        out: dict[int, list[Photo]] = {}
        for p in sorted(self.photos, key=lambda p: (p.strip, p.position)):
            out.setdefault(p.strip, []).append(p)
        return [out[k] for k in sorted(out)]

    def sort_photos(self) -> None:
        self.photos.sort(key=lambda p: (p.strip, p.position))

    def iter_measurements(self, include_fiducials: bool = False) -> Iterator[tuple[Photo, Measurement]]:
        for p in self.photos:
            for m in p.measurements:
                if include_fiducials or m.kind != "fiducial":
                    yield p, m

    def point_role(self, point_id: str) -> str:
        gp = self.points.get(point_id)
        return gp.role if gp is not None else "tie"

    def control_points(self) -> list[GroundPoint]:
        """Points that constrain the datum: full, horizontal or vertical control."""
        return [g for g in self.points.values() if g.role in CONTROL_ROLES and _controlled(g)]

    def check_points(self) -> list[GroundPoint]:
        return [g for g in self.points.values() if g.role == "check" and g.has_xyz()]

    def counts(self) -> dict:
        """The figures `triplet-at info` prints."""
        per_photo = {p.id: len(p.points()) for p in self.photos}
        return {
            "photos": len(self.photos),
            "strips": len(self.strips()),
            "points": len({m.point_id for _, m in self.iter_measurements()} | set(self.points)),
            "measurements": sum(per_photo.values()),
            "measurements_per_photo": per_photo,
            "fiducial_measurements": sum(len(p.fiducials()) for p in self.photos),
            "control": sum(1 for g in self.points.values() if g.role in CONTROL_ROLES),
            "check": sum(1 for g in self.points.values() if g.role == "check"),
        }

    def copy(self) -> "Project":
        """A deep copy without the event listeners: photos, measurements and points by their own
        ``copy`` (``copy.deepcopy`` of a large import's millions of measurements took seconds)."""
        from copy import deepcopy

        return Project(name=self.name, control_crs=self.control_crs, cameras=deepcopy(self.cameras),
                       photos=[p.copy() for p in self.photos],
                       points={k: g.copy() for k, g in self.points.items()},
                       settings=dataclasses.replace(self.settings), results=deepcopy(self.results))


# every field of a measurement (of a ground point), in order: the copies' one C-level call
_MEASUREMENT_FIELDS = operator.attrgetter(*(f.name for f in dataclasses.fields(Measurement)))
_POINT_FIELDS = operator.attrgetter(*(f.name for f in dataclasses.fields(GroundPoint)))
_EO_FIELDS = operator.attrgetter(*(f.name for f in dataclasses.fields(ExteriorOrientation)))
_KIND = operator.attrgetter("kind")


def _controlled(g: GroundPoint) -> bool:
    """Whether a control point has the coordinates its role needs."""
    if g.role == "horizontal":
        return g.X is not None and g.Y is not None
    if g.role == "vertical":
        return g.Z is not None
    return g.has_xyz()


def unique_ids(items: Iterable[str]) -> list[str]:
    """Duplicates in ``items`` (each reported once, in order)."""
    seen: set[str] = set()
    dup: list[str] = []
    for i in items:
        if i in seen and i not in dup:
            dup.append(i)
        seen.add(i)
    return dup
