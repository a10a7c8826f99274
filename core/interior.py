"""Interior orientation: measured fiducials (pixels) -> the camera's fiducial frame (mm).

The transformation is fitted by least squares to the photo's measurements of kind
``"fiducial"`` (in px, ``point_id`` = the id in ``Camera.fiducials_mm``):

* ``similarity`` (4 parameters: scale, rotation, two shifts; at least 2 fiducials),
* ``affine`` (6: two scales, rotation, non-orthogonality, shifts; at least 3),
* ``projective`` (8, the plane homography; at least 4).

Pixels are (column, row) with the row *down*; the fiducial frame has y *up*. The
fit works on ``w = (column, -row)`` -- the right-handed frame a comparator reads
(the Calgary ``ComparatorFiducialObs.csv`` has exactly these negative rows) -- so
that a similarity can map it without a reflection. Internally the pixels are
centred and scaled on the fiducials for conditioning; every model is kept as a 3x3
homography ``H`` (last row ``0 0 1`` for similarity and affine) so that the forward
and the inverse transform are the same few vectorised operations.

Residuals are ``transform(measured) - calibrated`` per fiducial in micrometres;
``sigma0_um`` is the rms of the residuals over the redundancy ``2 n - u``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .errors import TripletError
from .model import IO_MODELS, Camera, Photo


class RefinementError(TripletError):
    """A photo whose measurements cannot be turned into photo coordinates.

    Defined here, the first stage of the refinement, so that ``core.corrections`` and
    ``core.refinement`` (which re-exports it) can raise it without an import cycle.
    """

#: number of parameters and minimum number of fiducials of each model
IO_PARAMETERS = {"similarity": 4, "affine": 6, "projective": 8}
IO_MIN_FIDUCIALS = {"similarity": 2, "affine": 3, "projective": 4}


@dataclass
class InteriorOrientation:
    """A fitted pixel -> fiducial-frame transformation of one photo, with its statistics."""

    photo_id: str
    model: str  # "similarity", "affine" or "projective"
    homography: np.ndarray  # (3, 3): normalised pixels (u', v', 1) -> mm (homogeneous)
    centre_px: np.ndarray  # (2,) centroid of the fiducials in w = (col, -row)
    scale_px: float  # rms distance of the fiducials from centre_px (normalisation)
    fiducial_ids: list[str]  # the fiducials used, in measurement order
    residuals_um: dict[str, tuple[float, float]]  # id -> (vx, vy), transform(measured) - calibrated
    sigma0_um: Optional[float]  # None when the redundancy is zero
    redundancy: int  # 2 n - u
    unknown_fiducials: list[str] = field(default_factory=list)  # measured ids the camera does not know
    _inverse: Optional[np.ndarray] = field(default=None, repr=False)

    # -- the transformation ---------------------------------------------------
    def __post_init__(self) -> None:
        # similarity and affine: fold normalisation and the row flip into one 2x2 matrix on raw pixels
        (a, b, tx), (c, d, ty) = self.homography[:2].tolist()
        cu, cv = self.centre_px.tolist()
        k = 1.0 / self.scale_px
        self._linear = np.array([[a * k, c * k], [-b * k, -d * k]])
        self._offset = np.array([tx - (a * cu + b * cv) * k, ty - (c * cu + d * cv) * k])

    def transform(self, xy_px: np.ndarray) -> np.ndarray:
        """Pixels (n, 2) = (column, row) -> fiducial-frame mm (n, 2), x right, y up."""
        xy = np.asarray(xy_px, dtype=float).reshape(-1, 2)
        if self.model != "projective":
            return xy @ self._linear + self._offset
        u = (xy[:, 0] - self.centre_px[0]) / self.scale_px
        v = (-xy[:, 1] - self.centre_px[1]) / self.scale_px
        h = self.homography
        d = h[2, 0] * u + h[2, 1] * v + h[2, 2]
        return np.column_stack([(h[0, 0] * u + h[0, 1] * v + h[0, 2]) / d,
                                (h[1, 0] * u + h[1, 1] * v + h[1, 2]) / d])

    def inverse(self, xy_mm: np.ndarray) -> np.ndarray:
        """Fiducial-frame mm (n, 2) -> pixels (n, 2) = (column, row); e.g. to draw predicted points."""
        if self._inverse is None:
            self._inverse = np.linalg.inv(self.homography)
        g = self._inverse
        xy = np.asarray(xy_mm, dtype=float).reshape(-1, 2)
        x, y = xy[:, 0], xy[:, 1]
        d = g[2, 0] * x + g[2, 1] * y + g[2, 2]
        u = (g[0, 0] * x + g[0, 1] * y + g[0, 2]) / d
        v = (g[1, 0] * x + g[1, 1] * y + g[1, 2]) / d
        return np.column_stack([u * self.scale_px + self.centre_px[0], -(v * self.scale_px + self.centre_px[1])])

    # -- statistics -------------------------------------------------------------
    def max_residual_um(self) -> float:
        """The largest residual length (um) over the fiducials."""
        if not self.residuals_um:
            return 0.0
        return max(math.hypot(vx, vy) for vx, vy in self.residuals_um.values())

    def warnings(self, threshold_um: float) -> list[str]:
        """One message per fiducial whose residual length exceeds ``threshold_um``."""
        out = []
        for fid, (vx, vy) in self.residuals_um.items():
            length = math.hypot(vx, vy)
            if length > threshold_um:
                out.append(f"photo {self.photo_id}: fiducial {fid} residual {length:.1f} um "
                           f"(vx {vx:.1f}, vy {vy:.1f}) exceeds {threshold_um:g} um ({self.model} interior orientation)")
        for fid in self.unknown_fiducials:
            out.append(f"photo {self.photo_id}: fiducial {fid} is not among the calibrated fiducials of the camera; ignored")
        return out

    def describe(self) -> str:
        s0 = f"{self.sigma0_um:.2f} um" if self.sigma0_um is not None else "n/a (no redundancy)"
        return (f"photo {self.photo_id}: {self.model} interior orientation from {len(self.fiducial_ids)} fiducials, "
                f"redundancy {self.redundancy}, sigma0 {s0}, largest residual {self.max_residual_um():.1f} um")


def interior_orientation(camera: Camera, photo: Photo, model: str) -> InteriorOrientation:
    """Fit the ``model`` interior orientation of ``photo`` to its measured fiducials.

    Raises :class:`RefinementError` naming the photo for an unknown model, fiducials
    not in pixels, too few fiducials for the model, or a degenerate configuration.
    """
    if model not in IO_MODELS:
        raise RefinementError(f"photo {photo.id}: unknown interior orientation model {model!r} (one of {', '.join(IO_MODELS)})")
    known = camera.fiducials_mm
    fids = [m for m in photo.measurements if m.kind == "fiducial" and m.active]
    unknown = [m.point_id for m in fids if m.point_id not in known]
    if unknown:
        fids = [m for m in fids if m.point_id in known]
    ids = [m.point_id for m in fids]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise RefinementError(f"photo {photo.id}: fiducial {dup} is measured twice")
    for m in fids:
        if m.unit != "px":
            raise RefinementError(f"photo {photo.id}: fiducial {m.point_id} is measured in {m.unit!r}; fiducials are measured in pixels")
    meas = [(m.x, m.y) for m in fids]
    cal = [known[i] for i in ids]
    need = IO_MIN_FIDUCIALS[model]
    if len(ids) < need:
        have = ", ".join(ids) if ids else "none"
        raise RefinementError(f"photo {photo.id}: the {model} interior orientation needs at least {need} measured fiducials; "
                              f"{len(ids)} measured ({have})")
    n = len(ids)
    # w = (col, -row), centred on the fiducials and scaled to unit rms radius
    cu = sum(c for c, _ in meas) / n
    cv = -sum(r for _, r in meas) / n
    uv = [(c - cu, -r - cv) for c, r in meas]
    scale = math.sqrt(sum(a * a + b * b for a, b in uv) / n)
    if not scale > 0:
        raise RefinementError(f"photo {photo.id}: the measured fiducials all coincide")
    uv = [(a / scale, b / scale) for a, b in uv]
    if model == "projective":
        h = _fit_projective(np.array(uv), np.array(cal, dtype=float), photo.id)
    else:
        h = _fit_linear(model, uv, cal, photo.id)
    io = InteriorOrientation(photo.id, model, h, np.array([cu, cv]), scale, ids, {}, None,
                             2 * n - IO_PARAMETERS[model], unknown)
    v_um = ((io.transform(np.array(meas, dtype=float)) - np.array(cal, dtype=float)) * 1000.0).tolist()
    io.residuals_um = dict(zip(ids, map(tuple, v_um)))
    if io.redundancy > 0:
        io.sigma0_um = math.sqrt(sum(a * a + b * b for a, b in v_um) / io.redundancy)
    return io


def _fit_linear(model: str, uv: list[tuple[float, float]], xy: list[tuple[float, float]], photo_id: str) -> np.ndarray:
    """Least-squares similarity or affine (as a homography) from centred normalised ``uv`` to mm ``xy``.

    With ``uv`` centred the shifts are the means of the targets and the linear part is a
    2x2 normal system; in plain floats, which for a handful of fiducials is several times
    faster than numpy's small-array calls.
    """
    n = len(uv)
    mx = sum(x for x, _ in xy) / n
    my = sum(y for _, y in xy) / n
    suu = svv = suv = sux = suy = svx = svy = 0.0
    for (u, v), (x, y) in zip(uv, xy):
        x -= mx
        y -= my
        suu += u * u
        svv += v * v
        suv += u * v
        sux += u * x
        suy += u * y
        svx += v * x
        svy += v * y
    if model == "similarity":
        # x = a u - b v + tx, y = b u + a v + ty
        q = suu + svv
        a, b = (sux + svy) / q, (suy - svx) / q
        return np.array([[a, -b, mx], [b, a, my], [0.0, 0.0, 1.0]])
    det = suu * svv - suv * suv
    if det < 1e-10 * (suu + svv) ** 2:
        raise RefinementError(f"photo {photo_id}: the measured fiducials do not determine a {model} interior "
                              f"orientation (collinear or coincident)")
    return np.array([[(svv * sux - suv * svx) / det, (suu * svx - suv * sux) / det, mx],
                     [(svv * suy - suv * svy) / det, (suu * svy - suv * suy) / det, my],
                     [0.0, 0.0, 1.0]])


def _fit_projective(uv: np.ndarray, xy: np.ndarray, photo_id: str) -> np.ndarray:
    """Least-squares plane homography from normalised pixels ``uv`` to mm ``xy``."""
    model = "projective"
    n = len(uv)
    u, v = uv[:, 0], uv[:, 1]
    # projective: linear (DLT) start, then Gauss-Newton on the true residuals in mm
    x, y = xy[:, 0], xy[:, 1]
    one, zero = np.ones(n), np.zeros(n)
    a = np.zeros((2 * n, 8))
    a[0::2] = np.column_stack([u, v, one, zero, zero, zero, -u * x, -v * x])
    a[1::2] = np.column_stack([zero, zero, zero, u, v, one, -u * y, -v * y])
    p = _solve(a, xy.reshape(-1), photo_id, model)
    for _ in range(10):
        d = p[6] * u + p[7] * v + 1.0
        fx = (p[0] * u + p[1] * v + p[2]) / d
        fy = (p[3] * u + p[4] * v + p[5]) / d
        j = np.zeros((2 * n, 8))
        j[0::2, 0:3] = np.column_stack([u, v, one]) / d[:, None]
        j[1::2, 3:6] = np.column_stack([u, v, one]) / d[:, None]
        j[0::2, 6:8] = -np.column_stack([u, v]) * (fx / d)[:, None]
        j[1::2, 6:8] = -np.column_stack([u, v]) * (fy / d)[:, None]
        r = np.column_stack([x - fx, y - fy]).reshape(-1)
        dp = _solve(j, r, photo_id, model)
        p = p + dp
        if np.abs(dp).max() < 1e-12 * max(1.0, np.abs(p).max()):
            break
    return np.array([[p[0], p[1], p[2]], [p[3], p[4], p[5]], [p[6], p[7], 1.0]])


def _solve(a: np.ndarray, b: np.ndarray, photo_id: str, model: str) -> np.ndarray:
    """Least squares with a rank check, so that collinear fiducials give a clear error."""
    sol, _, rank, sv = np.linalg.lstsq(a, b, rcond=None)
    if rank < a.shape[1] or sv[-1] < 1e-10 * sv[0]:
        raise RefinementError(f"photo {photo_id}: the measured fiducials do not determine a {model} interior "
                              f"orientation (collinear or coincident)")
    return sol
