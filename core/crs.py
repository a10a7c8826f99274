"""Step 3 of the paper: control in a coordinate reference system <-> a local tangent plane.

Ground control given in a CRS (``Project.control_crs``, an EPSG code or anything
pyproj understands: geographic + height such as ``"EPSG:4326+5773"``, projected +
height such as ``"EPSG:2056+5728"``) is transformed for the solve into a *local
geocentric* system: east, north, up (metres) on the tangent plane of the CRS's
ellipsoid at the centroid of the control. In that Cartesian frame collinearity
holds without an earth-curvature correction; results are transformed back.

All geodesy is pyproj's: CRS -> its own geodetic 3D CRS (longitude, latitude,
ellipsoidal height) by ``Transformer.from_crs``, then PROJ's ``cart`` and
``topocentric`` conversions on the same ellipsoid. Conventions:

* Coordinates are in "xy" order (``always_xy``): X = easting or longitude (deg),
  Y = northing or latitude (deg), Z = the CRS's height (m).
* A gravity-related height (e.g. EGM96, LN02) becomes ellipsoidal with a geoid grid
  when PROJ has one; without, PROJ's ballpark step takes it as ellipsoidal. Both
  directions use the same pipeline, so the round trip is exact either way; the
  ignored undulation N shifts the tangent plane by N and scales the local frame by
  N / R (8 ppm for 50 m), negligible for photogrammetry.
* A 2D CRS (no height axis) takes Z as ellipsoidal height (a warning is logged).

Photo attitude: the angles of a photo in the local frame and in the CRS frame (map
grid east, north, up at the photo, or east, north, up for a geographic CRS) differ
by the meridian (grid) convergence and by the tilt of the tangent plane.
:meth:`LocalFrame.rotation_to_crs` gives the rotation between the frames at any
point, and :func:`orientation_to_crs` / :func:`orientation_to_local` convert
exterior orientations with it (``M_crs = M_local R^T``, ``core.geometry``'s M).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Iterable, Optional, Sequence, Union

import numpy as np

from .errors import TripletError
from .geometry import angles_from_matrix, rotation_matrix
from .model import GroundPoint

log = logging.getLogger(__name__)


class CRSError(TripletError, ValueError):
    """A control CRS, or coordinates in it, that cannot be transformed; the message says which."""


Points = Union[np.ndarray, Sequence[Sequence[float]], Iterable[GroundPoint]]


@dataclass
class LocalFrame:
    """A local east-north-up frame (m) tangent to the ellipsoid of ``crs`` at ``origin_ecef``."""

    crs: str
    origin_ecef: np.ndarray  # (3,) geocentric origin on the CRS's own datum, m
    origin_geodetic: np.ndarray  # (3,) longitude, latitude (deg), ellipsoidal height (m) of the origin
    _to_geodetic: object = field(repr=False, default=None)  # pyproj Transformer: crs -> geodetic 3D
    _to_enu: object = field(repr=False, default=None)  # pyproj Transformer: geodetic 3D -> local ENU
    geographic: bool = False  # X, Y are longitude, latitude (degrees)

    # -- construction --------------------------------------------------------------
    @classmethod
    def from_control(cls, crs: str, points: Points) -> "LocalFrame":
        """The frame at the centroid (in geocentric space) of the control ``points``.

        ``points``: (n, 3) coordinates in ``crs`` or ground points (those with X and Y;
        a missing Z takes the mean of the known ones, or 0).
        """
        xyz = _as_xyz(points)
        if len(xyz) == 0:
            raise CRSError(f"control CRS {crs}: no control points with coordinates to place the local frame")
        to_geo, ellps, geographic = _geodetic_transformer(crs)
        cart = _pipeline(f"+proj=cart {ellps}")
        geo = _transform(to_geo, xyz, crs, "to its geodetic coordinates")
        ecef = _transform(cart, geo, crs, "to geocentric coordinates")
        return cls._at_ecef(crs, ecef.mean(axis=0), to_geo, ellps, geographic)

    @classmethod
    def for_project(cls, project) -> Optional["LocalFrame"]:
        """The frame of a project's control (all points with coordinates), or None without a control CRS."""
        if not project.control_crs:
            return None
        pts = [g for g in project.points.values() if g.X is not None and g.Y is not None]
        return cls.from_control(project.control_crs, pts)

    @classmethod
    def at(cls, crs: str, point: Sequence[float]) -> "LocalFrame":
        """The frame tangent at one point given in ``crs`` (e.g. a chosen project origin)."""
        return cls.from_control(crs, np.asarray(point, float).reshape(1, 3))

    @classmethod
    def _at_ecef(cls, crs: str, origin: np.ndarray, to_geo, ellps: str, geographic: bool) -> "LocalFrame":
        x0, y0, z0 = (float(v) for v in origin)
        cart = _pipeline(f"+proj=cart {ellps}")
        lon, lat, h = cart.transform(x0, y0, z0, direction="INVERSE")
        enu = _pipeline(f"+proj=pipeline +step +proj=cart {ellps} "
                        f"+step +proj=topocentric {ellps} +X_0={x0!r} +Y_0={y0!r} +Z_0={z0!r}")
        return cls(crs, np.array([x0, y0, z0]), np.array([lon, lat, h]), to_geo, enu, geographic)

    # -- transformations ----------------------------------------------------------
    def to_local(self, xyz_crs: np.ndarray) -> np.ndarray:
        """CRS coordinates (n, 3) -> local east, north, up (n, 3), m."""
        geo = _transform(self._to_geodetic, _as_array(xyz_crs), self.crs, "to its geodetic coordinates")
        return _transform(self._to_enu, geo, self.crs, "to the local frame")

    def to_crs(self, xyz_local: np.ndarray) -> np.ndarray:
        """Local east, north, up (n, 3), m -> CRS coordinates (n, 3)."""
        geo = _transform(self._to_enu, _as_array(xyz_local), self.crs, "from the local frame", inverse=True)
        return _transform(self._to_geodetic, geo, self.crs, "from its geodetic coordinates", inverse=True)

    def rotation_to_crs(self, xyz_local: np.ndarray, step_m: float = 10.0) -> np.ndarray:
        """Rotation R (n, 3, 3) taking local-frame vectors at ``xyz_local`` to the CRS frame there.

        The CRS frame at a point is (grid east, grid north, up) for a projected CRS and
        (east, north, up) for a geographic one. R is the Jacobian of ``to_crs`` by
        central differences, each row normalised (removing the map scale and the
        degrees-to-metres factors) and made exactly orthonormal.
        """
        p = _as_array(xyz_local)
        n = len(p)
        steps = np.eye(3) * step_m
        plus = self.to_crs(np.concatenate([p + s for s in steps]))
        minus = self.to_crs(np.concatenate([p - s for s in steps]))
        d = (plus - minus).reshape(3, n, 3)  # [local axis, point, crs axis]
        if self.geographic:
            d[..., 0] = _wrap_degrees(d[..., 0])  # a step across the antimeridian
        j = np.transpose(d, (1, 2, 0))  # [point, crs axis, local axis]
        j = j / np.linalg.norm(j, axis=2, keepdims=True)
        u, _, vt = np.linalg.svd(j)
        r = u @ vt
        if np.any(np.linalg.det(r) < 0):
            raise CRSError(f"control CRS {self.crs}: its axes are not right-handed (east, north, up)")
        return r


def orientation_to_crs(frame: LocalFrame, centre_local: np.ndarray, angles_local_rad: np.ndarray):
    """Exterior orientations (n photos) from the local frame to the CRS frame.

    Returns ``(centre_crs (n, 3), angles_crs_rad (n, 3))``; angles are omega, phi,
    kappa of ``core.geometry`` and ``M_crs = M_local R^T`` with R at each centre.
    """
    c = _as_array(centre_local)
    r = frame.rotation_to_crs(c)
    m = rotation_matrix(np.asarray(angles_local_rad, float).reshape(-1, 3))
    return frame.to_crs(c), angles_from_matrix(m @ np.transpose(r, (0, 2, 1)))


def orientation_to_local(frame: LocalFrame, centre_crs: np.ndarray, angles_crs_rad: np.ndarray):
    """The inverse of :func:`orientation_to_crs`: ``M_local = M_crs R``."""
    c = frame.to_local(_as_array(centre_crs))
    r = frame.rotation_to_crs(c)
    m = rotation_matrix(np.asarray(angles_crs_rad, float).reshape(-1, 3))
    return c, angles_from_matrix(m @ r)


# -- helpers -----------------------------------------------------------------------
def _as_array(xyz) -> np.ndarray:
    a = np.asarray(xyz, dtype=float)
    if a.ndim == 1:
        a = a.reshape(1, -1)
    if a.shape[-1] != 3:
        raise CRSError(f"coordinates must be (n, 3) X, Y, Z; got shape {a.shape}")
    return a


def _as_xyz(points: Points) -> np.ndarray:
    if isinstance(points, np.ndarray) or (isinstance(points, (list, tuple)) and points and not isinstance(points[0], GroundPoint)):
        return _as_array(points)
    gps = [g for g in points if g.X is not None and g.Y is not None]
    zs = [g.Z for g in gps if g.Z is not None]
    z_fill = float(np.mean(zs)) if zs else 0.0
    return np.array([[g.X, g.Y, g.Z if g.Z is not None else z_fill] for g in gps], dtype=float).reshape(-1, 3)


def _pipeline(text: str):
    from pyproj import Transformer

    return Transformer.from_pipeline(text)


def _geodetic_transformer(crs: str):
    """crs -> its own geodetic 3D CRS (lon, lat, ellipsoidal h), the PROJ ellipsoid parameters, geographic?"""
    from pyproj import CRS, Transformer
    from pyproj.exceptions import CRSError as ProjCRSError

    try:
        c = CRS.from_user_input(crs)
    except ProjCRSError as e:
        raise CRSError(f"control CRS {crs!r} is not understood by pyproj: {e}") from None
    geodetic = c.geodetic_crs
    if geodetic is None:
        raise CRSError(f"control CRS {crs!r} ({c.name}) has no geodetic datum; a local engineering system needs no transformation (set control_crs to none)")
    ell = geodetic.ellipsoid
    if ell is None:
        raise CRSError(f"control CRS {crs!r} ({c.name}) has no ellipsoid")
    if not any(a.direction == "up" for a in c.axis_info):
        log.warning("control CRS %s (%s) has no height axis: Z is taken as height above the ellipsoid", crs, c.name)
    ellps = f"+a={ell.semi_major_metre!r} " + (f"+rf={ell.inverse_flattening!r}" if ell.inverse_flattening else f"+b={ell.semi_minor_metre!r}")
    target = geodetic.to_3d()
    try:
        t = Transformer.from_crs(c, target, always_xy=True)
    except Exception as e:  # pyproj raises several types here
        raise CRSError(f"control CRS {crs!r}: no transformation to its geodetic coordinates: {e}") from None
    horizontal = c.sub_crs_list[0] if c.is_compound else c
    return t, ellps, bool(horizontal.is_geographic)


def _transform(t, xyz: np.ndarray, crs: str, what: str, inverse: bool = False) -> np.ndarray:
    a = np.asarray(xyz, dtype=float)
    x, y, z = t.transform(a[:, 0], a[:, 1], a[:, 2], direction="INVERSE" if inverse else "FORWARD")
    out = np.column_stack([np.atleast_1d(x), np.atleast_1d(y), np.atleast_1d(z)])
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        rows = ", ".join(str(i) for i in np.flatnonzero(bad)[:5])
        raise CRSError(f"control CRS {crs}: coordinates (rows {rows}) could not be transformed {what}; outside the CRS's area?")
    return out


def _wrap_degrees(d: np.ndarray) -> np.ndarray:
    return (d + 180.0) % 360.0 - 180.0
