"""Camera parameters as estimable unknowns: the image-coordinate models of self-calibration.

A camera model maps a *measured* image point ``m`` (fiducial-frame millimetres, x right,
y up: for a camera without calibrated fiducials ``m = (col, -row) * pixel_size_mm``, see
``core.model``) to the *ideal* photo coordinates that the collinearity equations
predict (``core.geometry``: ``x = -c u / w``, principal point at the origin). The
observation equation of a self-calibrating bundle is then

    v = collinearity(X, X0, angles, c) - ideal(m; theta)        ("backward" form)

with ``theta`` the camera's parameter vector, ``theta[0] = c`` the camera constant (it
enters only the collinearity side: ``d collinearity / dc = xy / c``, see
:func:`collinearity_partial_c`). ``observed`` inverts the model (ideal -> measured,
Newton's method) for predictions and for a "forward" bundle whose residuals are in the
measured image.

Models (each parameter switchable through :class:`CameraParameters`):

* :class:`DBATBackward` ``model=1..5``: DBAT's (and PhotoModeler's) "backward
  (photogrammetry)" lens models, parameters in *DBAT's printed convention* (Börlin &
  Grussenmeyer 2014; DBAT's ``res_euler_brown_0..3``): ``c, px, py, K1, K2, K3, P1, P2,
  as, sk``. ``px, py`` are the principal point in mm from the top-left corner of the
  sensor, ``py`` *down* (so the fiducial-frame principal point is ``(px, -py)``). The
  distortion terms are a *correction added* to the measured coordinates,
  ``ideal = w + D(w)``, with the Brown form ``D(w) = w (K1 r^2 + K2 r^4 + K3 r^6) +
  (P1 (r^2 + 2x^2) + 2 P2 x y, 2 P1 x y + P2 (r^2 + 2y^2))`` -- the opposite sign of the
  project's :class:`core.model.Distortion` (distorted minus ideal, which
  ``core.corrections`` subtracts). The models differ in where the affine terms
  ``A = [[1 + as, sk], [0, 1]]`` act:

  - 1, 2: ``w = m - pp``, ``ideal = w + D(w)`` (1 is DBAT's legacy code of the same model;
    no affine terms);
  - 3: ``w = A (m - pp)``, ``ideal = w + D(w)`` (aspect and skew before the distortion);
  - 4: ``w = m - pp``, ``ideal = A (w + D(w))`` (after it);
  - 5: ``w = diag(1 + as, 1) m - pp``, ``ideal = [[1, sk], [0, 1]] (w + D(w))`` (aspect
    before the principal point -- so ``px`` is in the scaled frame, ``px = (1 + as) x0`` --
    and skew after the distortion).

* :class:`Brown`: the same Brown model in the *project's* convention, the parameters
  of :class:`core.model.Camera` directly: ``c, x0, y0`` (fiducial frame, y up), ``k1,
  k2, k3, p1, p2`` (distorted minus ideal): ``w = m - pp``, ``ideal = w - D(w; k, p)``.
  DBAT model 2 with ``K = -k``, ``P = -p``, ``px = x0``, ``py = -y0``.

* :class:`Ebner`: the 12 additional parameters of Ebner (1976) for aerial blocks,
  orthogonal on the 3 x 3 Grüber grid of spacing ``b`` (the photo base, 0.4 format for
  60 % overlap), with ``c, x0, y0``: ``w = m - pp``, ``ideal = w - E(w)``, ``E`` the
  image error (observed minus ideal, the project's sign) in micrometres at the
  normalised coordinates ``xi = x / b, eta = y / b``:

      Ex = b1 xi + b2 eta - b3 (2 xi^2 - 4/3) + b4 xi eta + b5 (eta^2 - 2/3) + b7 xi (eta^2 - 2/3)
           + b9 eta (xi^2 - 2/3) + b11 (xi^2 - 2/3)(eta^2 - 2/3)
      Ey = -b1 eta + b2 xi + b3 xi eta - b4 (2 eta^2 - 4/3) + b6 (xi^2 - 2/3) + b8 eta (xi^2 - 2/3)
           + b10 xi (eta^2 - 2/3) + b12 (xi^2 - 2/3)(eta^2 - 2/3)

Every ``ideal`` returns the ideal coordinates with the exact partials d ideal / d theta
(n, 2, k) and d ideal / d m (n, 2, 2); the tests compare them with central differences.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .model import Camera


# -- the Brown kernel ----------------------------------------------------------------------
def brown_terms(w: np.ndarray, K: Sequence[float], P: Sequence[float]):
    """``D(w)`` (n, 2) of the Brown form, dD/dw (n, 2, 2), dD/dK (n, 2, 3), dD/dP (n, 2, 2).

    ``D = w (K1 r^2 + K2 r^4 + K3 r^6) + (P1 (r^2 + 2x^2) + 2 P2 x y, 2 P1 x y + P2 (r^2 + 2y^2))``.
    """
    w = np.asarray(w, float).reshape(-1, 2)
    k1, k2, k3 = (float(v) for v in K)
    p1, p2 = (float(v) for v in P)
    x, y = w[:, 0], w[:, 1]
    r2 = x * x + y * y
    rad = r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)  # d rad / d r2
    d = np.empty_like(w)
    d[:, 0] = x * rad + p1 * (r2 + 2 * x * x) + 2 * p2 * x * y
    d[:, 1] = y * rad + p2 * (r2 + 2 * y * y) + 2 * p1 * x * y
    dw = np.empty((len(w), 2, 2))
    dw[:, 0, 0] = rad + 2 * x * x * drad + 6 * p1 * x + 2 * p2 * y
    dw[:, 0, 1] = 2 * x * y * drad + 2 * p1 * y + 2 * p2 * x
    dw[:, 1, 0] = 2 * x * y * drad + 2 * p2 * x + 2 * p1 * y
    dw[:, 1, 1] = rad + 2 * y * y * drad + 6 * p2 * y + 2 * p1 * x
    dk = np.empty((len(w), 2, 3))
    dk[:, :, 0] = w * r2[:, None]
    dk[:, :, 1] = w * (r2 * r2)[:, None]
    dk[:, :, 2] = w * (r2 * r2 * r2)[:, None]
    dp = np.empty((len(w), 2, 2))
    dp[:, 0, 0] = r2 + 2 * x * x
    dp[:, 1, 0] = 2 * x * y
    dp[:, 0, 1] = 2 * x * y
    dp[:, 1, 1] = r2 + 2 * y * y
    return d, dw, dk, dp


def collinearity_partial_c(xy_collinearity: np.ndarray, c: float) -> np.ndarray:
    """d(x, y)/dc (n, 2) of the collinearity equations ``x = -c u / w``: the coordinates over c."""
    return np.asarray(xy_collinearity, float) / float(c)


# -- the models -------------------------------------------------------------------------------
class CameraModel:
    """Interface of a camera model: ``names``, ``units``, ``ideal`` and its inverse ``observed``."""

    names: tuple[str, ...] = ()
    units: tuple[str, ...] = ()
    estimable: tuple[bool, ...] = ()  # parameters the model can estimate at all
    label: str = ""

    @property
    def size(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def ideal(self, m: np.ndarray, theta: np.ndarray):
        """Ideal photo coordinates (n, 2) of measured ``m`` (n, 2), d/dtheta (n, 2, k), d/dm (n, 2, 2)."""
        raise NotImplementedError

    def observed(self, xy_ideal: np.ndarray, theta: np.ndarray, iterations: int = 30, tolerance_mm: float = 1e-13):
        """The inverse: measured coordinates (n, 2) whose ideal ones are ``xy_ideal``, with
        d m / d theta (n, 2, k) and d m / d xy_ideal (n, 2, 2) by the implicit-function theorem.
        """
        target = np.asarray(xy_ideal, float).reshape(-1, 2)
        theta = np.asarray(theta, float)
        m = self._first_guess(target, theta)
        for _ in range(iterations):
            xi, _, dm = self.ideal(m, theta)
            step = np.linalg.solve(dm, (xi - target)[:, :, None])[:, :, 0]
            m = m - step
            if np.max(np.abs(step), initial=0.0) < tolerance_mm:
                break
        _, dth, dm = self.ideal(m, theta)
        inv = np.linalg.inv(dm)
        return m, -inv @ dth, inv

    def _first_guess(self, target: np.ndarray, theta: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def initial(self, camera: Camera) -> np.ndarray:
        """The parameter vector of ``camera`` (see :func:`parameters_from_camera`)."""
        return parameters_from_camera(self, camera)[0]


@dataclass(frozen=True)
class DBATBackward(CameraModel):
    """DBAT's backward lens model 1..5, parameters in DBAT's printed convention (module docstring)."""

    model: int = 2
    names = ("c", "px", "py", "K1", "K2", "K3", "P1", "P2", "as", "sk")
    units = ("mm", "mm", "mm", "mm^-2", "mm^-4", "mm^-6", "mm^-1", "mm^-1", "1", "1")

    def __post_init__(self):
        if self.model not in (1, 2, 3, 4, 5):
            raise ValueError(f"DBAT backward model {self.model}: only 1..5 exist")

    @property
    def label(self) -> str:  # type: ignore[override]
        return f"DBAT backward model {self.model}"

    @property
    def estimable(self) -> tuple[bool, ...]:  # type: ignore[override]
        affine = self.model >= 3
        return (True,) * 8 + (affine, affine)

    def ideal(self, m, theta):
        m = np.asarray(m, float).reshape(-1, 2)
        th = np.asarray(theta, float)
        _, px, py = th[0], th[1], th[2]
        K, P = th[3:6], th[6:8]
        a_s, s_k = (th[8], th[9]) if self.model >= 3 else (0.0, 0.0)
        n = len(m)
        J = np.zeros((n, 2, 10))
        pp = np.array([px, -py])
        dpp = np.array([[1.0, 0.0], [0.0, -1.0]])  # d pp / d(px, py)
        A = np.array([[1.0 + a_s, s_k], [0.0, 1.0]])
        if self.model in (1, 2, 3):
            t = m - pp
            w = t @ A.T if self.model == 3 else t
            d, dw, dk, dp = brown_terms(w, K, P)
            xy = w + d
            jl = dw + np.eye(2)  # d ideal / d w
            jw_m = A if self.model == 3 else np.eye(2)
            dm = jl @ jw_m
            J[:, :, 1:3] = -dm @ dpp
            J[:, :, 3:6] = dk
            J[:, :, 6:8] = dp
            if self.model == 3:
                J[:, :, 8] = jl[:, :, 0] * t[:, 0:1]  # dw/das = (t_x, 0)
                J[:, :, 9] = jl[:, :, 0] * t[:, 1:2]  # dw/dsk = (t_y, 0)
            return xy, J, dm
        if self.model == 4:
            w = m - pp
            d, dw, dk, dp = brown_terms(w, K, P)
            l = w + d
            xy = l @ A.T
            jl = A @ (dw + np.eye(2))
            J[:, :, 1:3] = -jl @ dpp
            J[:, :, 3:6] = A @ dk
            J[:, :, 6:8] = A @ dp
            J[:, 0, 8] = l[:, 0]
            J[:, 0, 9] = l[:, 1]
            return xy, J, jl
        # model 5: aspect on the measured coordinates, skew after the distortion
        S = np.diag([1.0 + a_s, 1.0])
        Sk = np.array([[1.0, s_k], [0.0, 1.0]])
        w = m @ S.T - pp
        d, dw, dk, dp = brown_terms(w, K, P)
        l = w + d
        xy = l @ Sk.T
        jl = Sk @ (dw + np.eye(2))  # d ideal / d w
        dm = jl @ S
        J[:, :, 1:3] = -jl @ dpp
        J[:, :, 3:6] = Sk @ dk
        J[:, :, 6:8] = Sk @ dp
        J[:, :, 8] = jl[:, :, 0] * m[:, 0:1]
        J[:, 0, 9] = l[:, 1]
        return xy, J, dm

    def _first_guess(self, target, theta):
        th = np.asarray(theta, float)
        a_s = th[8] if self.model >= 3 else 0.0
        guess = target + np.array([th[1], -th[2]])
        if self.model == 5:
            guess = (target + np.array([th[1], -th[2]])) / np.array([1.0 + a_s, 1.0])
        return guess


@dataclass(frozen=True)
class Brown(CameraModel):
    """The Brown model in the project's convention: the fields of :class:`core.model.Camera`."""

    names = ("c", "x0", "y0", "k1", "k2", "k3", "p1", "p2")
    units = ("mm", "mm", "mm", "mm^-2", "mm^-4", "mm^-6", "mm^-1", "mm^-1")
    estimable = (True,) * 8
    label = "Brown (project convention)"

    def ideal(self, m, theta):
        m = np.asarray(m, float).reshape(-1, 2)
        th = np.asarray(theta, float)
        w = m - th[1:3]
        d, dw, dk, dp = brown_terms(w, th[3:6], th[6:8])
        xy = w - d
        dm = np.eye(2) - dw
        J = np.zeros((len(m), 2, 8))
        J[:, :, 1:3] = -dm
        J[:, :, 3:6] = -dk
        J[:, :, 6:8] = -dp
        return xy, J, dm

    def _first_guess(self, target, theta):
        return target + np.asarray(theta, float)[1:3]


EBNER_TERMS = 12


def ebner_basis(xi: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """(n, 2, 12): the image error (um) of a unit b1..b12 at normalised coordinates (xi, eta)."""
    xi = np.asarray(xi, float)
    eta = np.asarray(eta, float)
    n = xi.shape[0]
    B = np.zeros((n, 2, EBNER_TERMS))
    qx, qy = xi * xi - 2.0 / 3.0, eta * eta - 2.0 / 3.0
    B[:, 0, 0], B[:, 1, 0] = xi, -eta
    B[:, 0, 1], B[:, 1, 1] = eta, xi
    B[:, 0, 2], B[:, 1, 2] = -(2 * xi * xi - 4.0 / 3.0), xi * eta
    B[:, 0, 3], B[:, 1, 3] = xi * eta, -(2 * eta * eta - 4.0 / 3.0)
    B[:, 0, 4] = qy
    B[:, 1, 5] = qx
    B[:, 0, 6] = xi * qy
    B[:, 1, 7] = eta * qx
    B[:, 0, 8] = eta * qx
    B[:, 1, 9] = xi * qy
    B[:, 0, 10] = qx * qy
    B[:, 1, 11] = qx * qy
    return B


def ebner_basis_gradient(xi: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """(n, 2, 12, 2): d basis / d(xi, eta)."""
    xi = np.asarray(xi, float)
    eta = np.asarray(eta, float)
    n = xi.shape[0]
    G = np.zeros((n, 2, EBNER_TERMS, 2))
    qx, qy = xi * xi - 2.0 / 3.0, eta * eta - 2.0 / 3.0
    one, zero = np.ones(n), np.zeros(n)
    G[:, 0, 0] = np.stack([one, zero], -1)
    G[:, 1, 0] = np.stack([zero, -one], -1)
    G[:, 0, 1] = np.stack([zero, one], -1)
    G[:, 1, 1] = np.stack([one, zero], -1)
    G[:, 0, 2] = np.stack([-4 * xi, zero], -1)
    G[:, 1, 2] = np.stack([eta, xi], -1)
    G[:, 0, 3] = np.stack([eta, xi], -1)
    G[:, 1, 3] = np.stack([zero, -4 * eta], -1)
    G[:, 0, 4] = np.stack([zero, 2 * eta], -1)
    G[:, 1, 5] = np.stack([2 * xi, zero], -1)
    G[:, 0, 6] = np.stack([qy, 2 * xi * eta], -1)
    G[:, 1, 7] = np.stack([2 * xi * eta, qx], -1)
    G[:, 0, 8] = np.stack([2 * xi * eta, qx], -1)
    G[:, 1, 9] = np.stack([qy, 2 * xi * eta], -1)
    G[:, 0, 10] = np.stack([2 * xi * qy, 2 * eta * qx], -1)
    G[:, 1, 11] = np.stack([2 * xi * qy, 2 * eta * qx], -1)
    return G


@dataclass(frozen=True)
class Ebner(CameraModel):
    """Ebner's 12 additional parameters (um at the Grüber points, grid spacing ``base_mm``) with c, x0, y0."""

    base_mm: float = 92.0  # b: the photo base, 0.4 x format for 60 % overlap (23 cm: 92 mm)
    names = ("c", "x0", "y0") + tuple(f"b{i}" for i in range(1, EBNER_TERMS + 1))
    units = ("mm", "mm", "mm") + ("um",) * EBNER_TERMS
    estimable = (True,) * (3 + EBNER_TERMS)
    label = "Ebner (1976) 12 additional parameters"

    @classmethod
    def for_format(cls, format_mm: float, overlap: float = 0.6) -> "Ebner":
        """The grid spacing of a square format at the given forward overlap: ``b = (1 - overlap) format``."""
        return cls(base_mm=(1.0 - overlap) * float(format_mm))

    def ideal(self, m, theta):
        m = np.asarray(m, float).reshape(-1, 2)
        th = np.asarray(theta, float)
        b = float(self.base_mm)
        w = m - th[1:3]
        xi, eta = w[:, 0] / b, w[:, 1] / b
        B = ebner_basis(xi, eta) * 1e-3  # um -> mm
        err = B @ th[3:]
        G = ebner_basis_gradient(xi, eta) * 1e-3
        derr = np.einsum("nikj,k->nij", G, th[3:]) / b  # d err / d w
        xy = w - err
        dm = np.eye(2) - derr
        J = np.zeros((len(m), 2, self.size))
        J[:, :, 1:3] = -dm
        J[:, :, 3:] = -B
        return xy, J, dm

    def _first_guess(self, target, theta):
        return target + np.asarray(theta, float)[1:3]


def dbat_model(number: int) -> DBATBackward:
    """DBAT's backward model ``number`` (1..5)."""
    return DBATBackward(model=int(number))


# -- parameters, switchable ---------------------------------------------------------------------
@dataclass
class CameraParameters:
    """A camera's parameter vector in a model, with the switch of each parameter.

    ``estimate[i]`` true: the parameter is an unknown of the adjustment; false: held at
    ``values[i]``. Names and units come from the model.
    """

    model: CameraModel
    values: np.ndarray
    estimate: np.ndarray = field(default=None)  # type: ignore[assignment]
    camera_id: str = ""

    def __post_init__(self):
        self.values = np.asarray(self.values, float).copy()
        if self.values.shape != (self.model.size,):
            raise ValueError(f"{self.model.label}: {self.values.size} values, expected {self.model.size}")
        if self.estimate is None:
            self.estimate = np.zeros(self.model.size, bool)
        self.estimate = np.asarray(self.estimate, bool).copy()
        bad = [n for n, e, ok in zip(self.model.names, self.estimate, self.model.estimable) if e and not ok]
        if bad:
            raise ValueError(f"{self.model.label} cannot estimate {', '.join(bad)}")

    @classmethod
    def switched(cls, model: CameraModel, values, free: Sequence[str], camera_id: str = "") -> "CameraParameters":
        """Parameters with the named ones free (``"all"`` in ``free``: every estimable one)."""
        if "all" in free:
            est = np.array(model.estimable, bool)
        else:
            unknown = [n for n in free if n not in model.names]
            if unknown:
                raise ValueError(f"{model.label} has no parameter {', '.join(unknown)} (it has {', '.join(model.names)})")
            est = np.array([n in free for n in model.names])
        return cls(model=model, values=values, estimate=est, camera_id=camera_id)

    @property
    def free_names(self) -> list[str]:
        return [n for n, e in zip(self.model.names, self.estimate) if e]

    @property
    def free_indices(self) -> np.ndarray:
        return np.flatnonzero(self.estimate)

    def free_values(self) -> np.ndarray:
        return self.values[self.estimate]

    def with_free(self, free_values: np.ndarray) -> "CameraParameters":
        v = self.values.copy()
        v[self.estimate] = free_values
        return dataclasses.replace(self, values=v)

    def as_dict(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.model.names, self.values)}


# -- to and from the project's Camera ------------------------------------------------------------
def parameters_from_camera(model: CameraModel, camera: Camera) -> tuple[np.ndarray, list[str]]:
    """(theta, notes): ``camera``'s values in ``model``'s convention; ``notes`` names what the model cannot hold.

    The principal point is the camera's fiducial-frame one (y up); DBAT's ``py`` is its
    negative and DBAT's ``K, P`` the negatives of the project's ``k, p``.
    """
    d = camera.distortion
    notes = []
    if d.k0:
        notes.append(f"k0 = {d.k0:g} (a linear radial term: absorb it into c before self-calibration)")
    if d.radial_table:
        notes.append("the certificate's radial distortion table")
    x0, y0 = camera.principal_point_mm
    if isinstance(model, DBATBackward):
        theta = np.array([camera.focal_mm, x0, -y0, -d.k1, -d.k2, -d.k3, -d.p1, -d.p2, 0.0, 0.0])
    elif isinstance(model, Brown):
        theta = np.array([camera.focal_mm, x0, y0, d.k1, d.k2, d.k3, d.p1, d.p2])
    elif isinstance(model, Ebner):
        theta = np.zeros(model.size)
        theta[:3] = (camera.focal_mm, x0, y0)
        if d.k1 or d.k2 or d.k3 or d.p1 or d.p2:
            notes.append("the Brown distortion (Ebner's set replaces it: apply it to the coordinates first)")
    else:
        raise TypeError(f"unknown camera model {model!r}")
    return theta, notes


def camera_from_parameters(model: CameraModel, theta: np.ndarray, camera: Camera) -> tuple[Camera, list[str]]:
    """(camera, notes): ``camera`` with the estimated values written back; ``notes`` names the
    estimated terms that :class:`core.model.Camera` cannot hold (DBAT's aspect and skew,
    Ebner's b1..b12), which are then left out.
    """
    th = np.asarray(theta, float)
    notes: list[str] = []
    d = camera.distortion
    if isinstance(model, DBATBackward):
        px, py = th[1], th[2]
        a_s, s_k = (th[8], th[9]) if model.model >= 3 else (0.0, 0.0)
        if model.model == 5:
            px = px / (1.0 + a_s)
        if a_s or s_k:
            notes.append(f"aspect as = {a_s:.6g} and skew sk = {s_k:.6g} (the Camera has no affine terms)")
        dist = dataclasses.replace(d, k1=-th[3], k2=-th[4], k3=-th[5], p1=-th[6], p2=-th[7])
        cam = dataclasses.replace(camera, focal_mm=float(th[0]), principal_point_mm=(float(px), float(-py)),
                                  distortion=dist)
    elif isinstance(model, Brown):
        dist = dataclasses.replace(d, k1=th[3], k2=th[4], k3=th[5], p1=th[6], p2=th[7])
        cam = dataclasses.replace(camera, focal_mm=float(th[0]), principal_point_mm=(float(th[1]), float(th[2])),
                                  distortion=dist)
    elif isinstance(model, Ebner):
        if np.any(th[3:]):
            notes.append("Ebner's b1..b12 (the Camera holds no additional parameters)")
        cam = dataclasses.replace(camera, focal_mm=float(th[0]), principal_point_mm=(float(th[1]), float(th[2])))
    else:
        raise TypeError(f"unknown camera model {model!r}")
    return cam, notes


__all__ = ["CameraModel", "DBATBackward", "Brown", "Ebner", "CameraParameters", "brown_terms", "ebner_basis",
           "collinearity_partial_c", "dbat_model", "parameters_from_camera", "camera_from_parameters"]
