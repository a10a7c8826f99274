"""GNSS/INS observations of the projection centres (and attitudes) for the grand adjustment (Qt-free).

Each photo may carry an observed antenna position ``X_gnss`` (ground system, m) with its
sigmas and, from an INS, observed angles (omega, phi, kappa, degrees, ``core.geometry``'s
convention) with theirs. The observation equations, ready for the bundle:

    position:  v = X0 + M^T e + s_k + d_k (t - t_k) - X_gnss           (m)
    attitude:  v = (omega, phi, kappa) - observed                       (rad, kappa wrapped)

``M = M(omega, phi, kappa)`` maps ground to image axes, so ``M^T e`` is the lever arm ``e``
(antenna minus projection centre, in the camera's image axes x, y, z, m) in the ground
system. ``s_k``, ``d_k`` are the optional shift and drift of strip ``k`` (``DriftModel``:
"none", "shift", "shift+drift"); ``t`` is the record's time (s) -- or, without times, its
position in the strip's flight order -- and ``t_k`` the mean over the strip, so shift and
drift do not correlate. Attitudes carry no boresight misalignment here.

:meth:`GnssObservations.evaluate` returns the residuals and their exact partials with
respect to the photo's orientation (X0, Y0, Z0, omega, phi, kappa in radians), the lever
arm and the strip parameters; :meth:`GnssObservations.parameter_names` names the extra
unknowns. Records come from the photos' ``approx_eo`` (:func:`from_approx_eo`) or an
omega-phi-kappa file (:func:`from_opk`, ``core.formats.opk``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Optional, Sequence

import numpy as np

from .geometry import rotation_matrix, rotation_matrix_derivatives
from .model import Project

DriftModel = Literal["none", "shift", "shift+drift"]
DRIFT_MODELS = ("none", "shift", "shift+drift")
DEFAULT_POSITION_SIGMA_M = (0.1, 0.1, 0.15)  # a differential GNSS solution of a film-era flight
AXES = ("X", "Y", "Z")


@dataclass
class GnssRecord:
    """One photo's observed antenna position (m) and optional attitude (degrees) with their sigmas."""

    photo_id: str
    position_m: tuple[float, float, float]
    sigma_m: tuple[float, float, float] = DEFAULT_POSITION_SIGMA_M
    attitude_deg: Optional[tuple[float, float, float]] = None  # omega, phi, kappa observed by the INS
    attitude_sigma_deg: Optional[tuple[float, float, float]] = None
    strip: int = 0
    time_s: Optional[float] = None  # None: the photo's position in its strip (flight order)


@dataclass
class GnssEvaluation:
    """Residuals and partials of every record (``n`` records, ``a`` of them with attitudes)."""

    v_position: np.ndarray  # (n, 3) m
    d_eo: np.ndarray  # (n, 3, 6) d v / d(X0, Y0, Z0, omega, phi, kappa [rad])
    d_lever: np.ndarray  # (n, 3, 3) d v / d lever arm
    d_strip: np.ndarray  # (n, 3, p) d v / d strip parameters (p = parameter count, 0 for "none")
    sigma_position: np.ndarray  # (n, 3) m
    attitude_rows: np.ndarray  # (a,) indices of the records with attitudes
    v_attitude: np.ndarray  # (a, 3) rad; d v / d(omega, phi, kappa) is the identity
    sigma_attitude: np.ndarray  # (a, 3) rad

    def weighted(self) -> np.ndarray:
        """Every residual over its sigma, positions then attitudes: (3 n + 3 a,)."""
        return np.concatenate([(self.v_position / self.sigma_position).ravel(),
                               (self.v_attitude / self.sigma_attitude).ravel()])


@dataclass
class GnssObservations:
    """The GNSS/INS records of a block with their lever arm and strip model."""

    records: list[GnssRecord]
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # antenna minus projection centre, image axes
    estimate_lever_arm: bool = False
    drift: DriftModel = "none"
    strips: list[int] = field(default_factory=list)  # strip numbers in parameter order (filled when empty)

    def __post_init__(self):
        if self.drift not in DRIFT_MODELS:
            raise ValueError(f"drift model {self.drift!r}: one of {', '.join(DRIFT_MODELS)}")
        if not self.strips:
            self.strips = sorted({r.strip for r in self.records})
        ids = [r.photo_id for r in self.records]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"GNSS records given twice for photo(s) {', '.join(dup)}")
        for r in self.records:
            if any(not s > 0 for s in r.sigma_m):
                raise ValueError(f"photo {r.photo_id}: GNSS position sigmas must be positive, got {r.sigma_m}")
            if r.attitude_deg is not None and (r.attitude_sigma_deg is None or any(not s > 0 for s in r.attitude_sigma_deg)):
                raise ValueError(f"photo {r.photo_id}: an INS attitude needs positive sigmas")

    # -- the strip parameters -----------------------------------------------------------------
    @property
    def per_strip(self) -> int:
        return {"none": 0, "shift": 3, "shift+drift": 6}[self.drift]

    @property
    def n_strip_parameters(self) -> int:
        return self.per_strip * len(self.strips)

    def parameter_names(self) -> list[str]:
        """Names of the extra unknowns: the lever arm (if estimated), then per strip shift and drift."""
        names = [f"lever arm {a}" for a in ("x", "y", "z")] if self.estimate_lever_arm else []
        for k in self.strips:
            if self.per_strip >= 3:
                names += [f"strip {k} shift {a} (m)" for a in AXES]
            if self.per_strip == 6:
                names += [f"strip {k} drift {a} (m per time unit)" for a in AXES]
        return names

    def times(self) -> np.ndarray:
        """Each record's time, centred on its strip's mean (the drift's lever)."""
        t = np.array([np.nan if r.time_s is None else r.time_s for r in self.records], float)
        strip = np.array([r.strip for r in self.records])
        missing = np.isnan(t)
        if missing.any():
            raise ValueError("records without a time: give time_s or build them with from_approx_eo/from_opk")
        out = t.copy()
        for k in set(strip.tolist()):
            sel = strip == k
            out[sel] -= t[sel].mean()
        return out

    # -- residuals and partials ---------------------------------------------------------------------
    def evaluate(self, eo: np.ndarray, photo_index: Sequence[int], lever_arm_m=None,
                 strip_parameters=None) -> GnssEvaluation:
        """Residuals and partials at ``eo`` (m photos, 6: X0, Y0, Z0, omega, phi, kappa radians);
        ``photo_index[i]`` is the row of record ``i``'s photo in ``eo``."""
        eo = np.asarray(eo, float).reshape(-1, 6)
        idx = np.asarray(photo_index, int)
        n = len(self.records)
        if len(idx) != n:
            raise ValueError(f"{len(idx)} photo indices for {n} records")
        e = np.asarray(self.lever_arm_m if lever_arm_m is None else lever_arm_m, float)
        p = np.zeros(self.n_strip_parameters) if strip_parameters is None else np.asarray(strip_parameters, float)
        if p.shape != (self.n_strip_parameters,):
            raise ValueError(f"{p.size} strip parameters, the {self.drift!r} model has {self.n_strip_parameters}")
        ang = eo[idx, 3:]
        M = rotation_matrix(ang)  # (n, 3, 3)
        dM = rotation_matrix_derivatives(ang)  # (n, 3 angles, 3, 3)
        obs = np.array([r.position_m for r in self.records], float)
        v = eo[idx, :3] + np.einsum("nji,j->ni", M, e) - obs
        d_eo = np.zeros((n, 3, 6))
        d_eo[:, :, :3] = np.eye(3)
        d_eo[:, :, 3:] = np.einsum("naji,j->nia", dM, e)
        d_lever = M.transpose(0, 2, 1).copy()
        d_strip = np.zeros((n, 3, self.n_strip_parameters))
        if self.per_strip:
            col = {k: j * self.per_strip for j, k in enumerate(self.strips)}
            t = self.times() if self.per_strip == 6 else np.zeros(n)
            for i, r in enumerate(self.records):
                c = col[r.strip]
                d_strip[i, :, c:c + 3] = np.eye(3)
                if self.per_strip == 6:
                    d_strip[i, :, c + 3:c + 6] = np.eye(3) * t[i]
            v = v + np.einsum("nik,k->ni", d_strip, p)
        att_rows = np.array([i for i, r in enumerate(self.records) if r.attitude_deg is not None], int)
        if len(att_rows):
            observed = np.radians([self.records[i].attitude_deg for i in att_rows])
            va = ang[att_rows] - observed
            va = (va + math.pi) % (2 * math.pi) - math.pi
            sa = np.radians([self.records[i].attitude_sigma_deg for i in att_rows])
        else:
            va = np.zeros((0, 3))
            sa = np.zeros((0, 3))
        return GnssEvaluation(v_position=v, d_eo=d_eo, d_lever=d_lever, d_strip=d_strip,
                              sigma_position=np.array([r.sigma_m for r in self.records], float),
                              attitude_rows=att_rows, v_attitude=va, sigma_attitude=sa)

    def photo_index(self, photo_ids: Sequence[str]) -> np.ndarray:
        """Rows of the records' photos in ``photo_ids`` (the bundle's photo order)."""
        pos = {p: k for k, p in enumerate(photo_ids)}
        missing = [r.photo_id for r in self.records if r.photo_id not in pos]
        if missing:
            raise ValueError(f"GNSS records of photos not in the adjustment: {', '.join(missing[:5])}")
        return np.array([pos[r.photo_id] for r in self.records], int)


# -- where the records come from ---------------------------------------------------------------------
def from_approx_eo(project: Project, sigma_m: Sequence[float] = DEFAULT_POSITION_SIGMA_M,
                   attitude_sigma_deg: Optional[Sequence[float]] = None, lever_arm_m=(0.0, 0.0, 0.0),
                   drift: DriftModel = "none", photos: Optional[Sequence[str]] = None) -> GnssObservations:
    """Records of every photo with an approximate orientation (``Photo.approx_eo``): its centre as the
    observed position, its angles as INS attitudes when ``attitude_sigma_deg`` is given. The strip
    is the photo's strip, the time its position in the strip."""
    wanted = set(photos) if photos is not None else None
    recs = []
    for p in project.photos:
        if p.approx_eo is None or (wanted is not None and p.id not in wanted):
            continue
        a = p.approx_eo
        recs.append(GnssRecord(photo_id=p.id, position_m=(a.X0, a.Y0, a.Z0), sigma_m=tuple(float(s) for s in sigma_m),
                               attitude_deg=(a.omega_deg, a.phi_deg, a.kappa_deg) if attitude_sigma_deg else None,
                               attitude_sigma_deg=tuple(float(s) for s in attitude_sigma_deg) if attitude_sigma_deg else None,
                               strip=p.strip, time_s=float(p.position)))
    if not recs:
        raise ValueError("no photo has an approximate orientation to take as GNSS observation")
    return GnssObservations(records=recs, lever_arm_m=tuple(float(v) for v in lever_arm_m), drift=drift)


def from_opk(path, project: Project, sigma_m: Sequence[float] = DEFAULT_POSITION_SIGMA_M,
             attitude_sigma_deg: Optional[Sequence[float]] = None, lever_arm_m=(0.0, 0.0, 0.0),
             drift: DriftModel = "none") -> GnssObservations:
    """Records from an omega-phi-kappa file (``core.formats.opk``); names match photos as the OPK
    importer matches them; names matching no photo are skipped (an error if none matches)."""
    from .formats import FormatError
    from .formats.lines import match_photo
    from .formats.opk import read_orientations

    rows, _ = read_orientations(path)
    recs = []
    for name, eo, _line in rows:
        photo = match_photo(project, name)
        if photo is None:
            continue
        recs.append(GnssRecord(photo_id=photo.id, position_m=(eo.X0, eo.Y0, eo.Z0), sigma_m=tuple(map(float, sigma_m)),
                               attitude_deg=(eo.omega_deg, eo.phi_deg, eo.kappa_deg) if attitude_sigma_deg else None,
                               attitude_sigma_deg=tuple(map(float, attitude_sigma_deg)) if attitude_sigma_deg else None,
                               strip=photo.strip, time_s=float(photo.position)))
    if not recs:
        raise FormatError(f"{path}: no image name matches a photo of the project")
    return GnssObservations(records=recs, lever_arm_m=tuple(float(v) for v in lever_arm_m), drift=drift)


# -- the rows of the bundle ------------------------------------------------------------------------
EO_ELEMENTS = ("X0", "Y0", "Z0", "omega", "phi", "kappa")


@dataclass
class DirectEO:
    """Every direct observation of the photos' orientation in a bundle, one row each: GNSS positions (with
    the lever arm and the strip shift/drift, :class:`GnssObservations`), their INS attitudes, and single
    elements observed directly (``elements``: photo row, element 0-5, value (m or rad), sigma).

    The extra unknowns (the lever arm if estimated, then the strip parameters) are border columns
    ``border_start ..`` of the bundle's reduced system. Positions are in the bundle's local frame
    (``offset`` subtracted from the ground system).
    """

    n_photos: int
    gnss: Optional[GnssObservations] = None
    gnss_photo: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # (records,) photo rows
    element_photo: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    element_index: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    element_value: np.ndarray = field(default_factory=lambda: np.zeros(0))
    element_sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    border_start: int = 0
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def n_parameters(self) -> int:
        """Border unknowns of the GNSS model: the lever arm (if estimated), the strip shifts and drifts."""
        if self.gnss is None:
            return 0
        return (3 if self.gnss.estimate_lever_arm else 0) + self.gnss.n_strip_parameters

    def parameter_names(self) -> list[str]:
        return [] if self.gnss is None else ["GNSS " + n for n in self.gnss.parameter_names()]

    def labels(self) -> list[tuple[int, str]]:
        """(photo row, what) of every row, in row order: positions, attitudes, elements."""
        out = []
        if self.gnss is not None:
            for k in self.gnss_photo:
                out += [(int(k), f"{a} (GNSS)") for a in ("X0", "Y0", "Z0")]
            for i, r in enumerate(self.gnss.records):
                if r.attitude_deg is not None:
                    out += [(int(self.gnss_photo[i]), f"{a} (INS)") for a in ("omega", "phi", "kappa")]
        out += [(int(k), f"{EO_ELEMENTS[e]} (prior)") for k, e in zip(self.element_photo, self.element_index)]
        return out

    @property
    def n_rows(self) -> int:
        return len(self.labels())

    def sigmas(self) -> np.ndarray:
        """(R,) the a-priori sigma of every row (m or rad)."""
        parts = []
        if self.gnss is not None:
            parts.append(np.array([r.sigma_m for r in self.gnss.records], float).reshape(-1))
            att = [np.radians(r.attitude_sigma_deg) for r in self.gnss.records if r.attitude_deg is not None]
            parts.append(np.array(att, float).reshape(-1))
        parts.append(np.asarray(self.element_sigma, float))
        return np.concatenate(parts) if parts else np.zeros(0)

    def rows(self, eo: np.ndarray, border: np.ndarray, border_size: int):
        """(photo (R,), a (R, 6), at (R, border_size), v (R,) observed minus computed) at ``eo`` (local frame)
        and the border unknowns ``border`` (the whole vector)."""
        photo, a, at, v = [], [], [], []
        if self.gnss is not None:
            g = self.gnss
            col = self.border_start
            lever = None
            if g.estimate_lever_arm:
                lever = border[col:col + 3]
                col += 3
            strip = border[col:col + g.n_strip_parameters]
            eo_g = np.array(eo, float)
            eo_g[:, :3] += self.offset
            ev = g.evaluate(eo_g, self.gnss_photo, lever, strip)
            n = len(g.records)
            photo.append(np.repeat(self.gnss_photo, 3))
            a.append(ev.d_eo.reshape(-1, 6))
            atp = np.zeros((n, 3, border_size))
            c = self.border_start
            if g.estimate_lever_arm:
                atp[:, :, c:c + 3] = ev.d_lever
                c += 3
            atp[:, :, c:c + g.n_strip_parameters] = ev.d_strip
            at.append(atp.reshape(3 * n, border_size))
            v.append(-ev.v_position.reshape(-1))
            rows = ev.attitude_rows
            if len(rows):
                photo.append(np.repeat(self.gnss_photo[rows], 3))
                ai = np.zeros((len(rows), 3, 6))
                ai[:, [0, 1, 2], [3, 4, 5]] = 1.0
                a.append(ai.reshape(-1, 6))
                at.append(np.zeros((3 * len(rows), border_size)))
                v.append(-ev.v_attitude.reshape(-1))
        if len(self.element_photo):
            photo.append(self.element_photo)
            ae = np.zeros((len(self.element_photo), 6))
            ae[np.arange(len(ae)), self.element_index] = 1.0
            a.append(ae)
            at.append(np.zeros((len(ae), border_size)))
            d = self.element_value - np.asarray(eo, float)[self.element_photo, self.element_index]
            ang = self.element_index >= 3
            d[ang] = (d[ang] + math.pi) % (2 * math.pi) - math.pi
            v.append(d)
        if not photo:
            return np.zeros(0, int), np.zeros((0, 6)), np.zeros((0, border_size)), np.zeros(0)
        return np.concatenate(photo), np.concatenate(a), np.concatenate(at), np.concatenate(v)
