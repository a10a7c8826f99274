"""Rotation matrices and the collinearity equations, batched, with analytic partials.

Convention (the paper's a-matrix, the classic photogrammetric one of Schmid and
Tewinkel): the rotation ``M(omega, phi, kappa) = R3(kappa) R2(phi) R1(omega)`` --
omega about X first, then phi about the once-rotated Y, then kappa about the
twice-rotated Z -- maps ground differences to image space:

    (u, v, w) = M (X - X0, Y - Y0, Z - Z0)
    x = -c u / w,   y = -c v / w        (photo coordinates, mm)

Photo axes: x right (the direction of flight for the classic set-up), y up in the
image, z towards the projection centre, principal point at the origin, the image
at z = -c. ``M`` rows are image axes in the ground system (``m3`` points from the
ground up to the camera for a vertical photo).

All functions accept arrays of shape (..., 3) and broadcast; derivatives are exact.
"""
from __future__ import annotations

import numpy as np


def rotation_matrix(angles: np.ndarray) -> np.ndarray:
    """M for angles (..., 3) = (omega, phi, kappa) in radians; shape (..., 3, 3)."""
    a = np.asarray(angles, dtype=float)
    so, sp, sk = np.sin(a[..., 0]), np.sin(a[..., 1]), np.sin(a[..., 2])
    co, cp, ck = np.cos(a[..., 0]), np.cos(a[..., 1]), np.cos(a[..., 2])
    m = np.empty(a.shape[:-1] + (3, 3))
    m[..., 0, 0] = cp * ck
    m[..., 0, 1] = so * sp * ck + co * sk
    m[..., 0, 2] = -co * sp * ck + so * sk
    m[..., 1, 0] = -cp * sk
    m[..., 1, 1] = -so * sp * sk + co * ck
    m[..., 1, 2] = co * sp * sk + so * ck
    m[..., 2, 0] = sp
    m[..., 2, 1] = -so * cp
    m[..., 2, 2] = co * cp
    return m


def rotation_matrix_derivatives(angles: np.ndarray) -> np.ndarray:
    """dM/d(omega, phi, kappa): shape (..., 3, 3, 3), the first 3 indexing the angle (from
    ``rotation_with_derivatives``: one matrix product, whatever the shape)."""
    a = np.asarray(angles, dtype=float)
    return rotation_with_derivatives(a.reshape(-1, 3))[:, 1:].reshape(a.shape[:-1] + (3, 3, 3))


def angles_from_matrix(m: np.ndarray) -> np.ndarray:
    """(omega, phi, kappa) in radians from M (..., 3, 3); phi in [-pi/2, pi/2]."""
    m = np.asarray(m, dtype=float)
    phi = np.arcsin(np.clip(m[..., 2, 0], -1.0, 1.0))
    omega = np.arctan2(-m[..., 2, 1], m[..., 2, 2])
    kappa = np.arctan2(-m[..., 1, 0], m[..., 0, 0])
    return np.stack([omega, phi, kappa], axis=-1)


def project(points: np.ndarray, centre: np.ndarray, angles: np.ndarray, focal_mm) -> np.ndarray:
    """Photo coordinates (..., 2) in mm of ground ``points`` (..., 3)."""
    m = rotation_matrix(angles)
    uvw = np.einsum("...ij,...j->...i", m, np.asarray(points, float) - np.asarray(centre, float))
    c = np.asarray(focal_mm, float)
    return np.stack([-c * uvw[..., 0] / uvw[..., 2], -c * uvw[..., 1] / uvw[..., 2]], axis=-1)


def collinearity(points, centre, angles, focal_mm, rotation=None, rotation_derivatives=None):
    """Photo coordinates and their exact partial derivatives.

    Returns ``xy (...,2)``, ``d_angles (...,2,3)`` (omega, phi, kappa, per radian),
    ``d_centre (...,2,3)`` (X0, Y0, Z0) and ``d_point (...,2,3)`` (= -d_centre),
    and ``w`` (..., ) the depth, negative for a point in front of the camera.
    ``rotation`` and ``rotation_derivatives`` may be passed precomputed (per photo,
    broadcast to the observations) to save work in the solvers.
    """
    m = rotation_matrix(angles) if rotation is None else rotation
    dm = rotation_matrix_derivatives(angles) if rotation_derivatives is None else rotation_derivatives
    d = np.asarray(points, float) - np.asarray(centre, float)
    uvw = np.einsum("...ij,...j->...i", m, d)
    c = np.asarray(focal_mm, float)
    u, v, w = uvw[..., 0], uvw[..., 1], uvw[..., 2]
    inv_w = 1.0 / w
    xy = np.stack([-u * inv_w, -v * inv_w], axis=-1) * c[..., None]
    # d(x, y)/d(u, v, w)
    duvw = np.zeros(uvw.shape[:-1] + (2, 3))
    duvw[..., 0, 0] = -inv_w
    duvw[..., 0, 2] = u * inv_w * inv_w
    duvw[..., 1, 1] = -inv_w
    duvw[..., 1, 2] = v * inv_w * inv_w
    duvw *= c[..., None, None]
    # d(u, v, w)/d(angle) = dM/dangle @ d  -> (..., 3 angles, 3 uvw)
    d_uvw_angles = np.einsum("...aij,...j->...ia", dm, d)
    d_angles = np.einsum("...ki,...ia->...ka", duvw, d_uvw_angles)
    d_point = np.einsum("...ki,...ij->...kj", duvw, m)
    return xy, d_angles, -d_point, d_point, w


# -- fused forms for the solvers ------------------------------------------------------
#
# Every element of M and of its three derivatives is a trilinear form in (1, cos, sin) of
# omega, phi and kappa (M = R3(kappa) R2(phi) R1(omega), each factor linear in its angle's
# cos and sin), so all four matrices of a photo are one product of the 27 monomials with a
# constant (27, 36) integer matrix, built once here from the factors' coefficient tensors.

def _rotation_basis() -> np.ndarray:
    """(27, 36): monomial (i, j, k) of (1, cos, sin) of (omega, phi, kappa) -> [M, dM/do, dM/dp, dM/dk]."""
    # coefficient tensors c[a, b, t]: R[a, b] = sum_t c[a, b, t] (1, cos, sin)[t]
    r1 = np.zeros((3, 3, 3))
    r1[0, 0, 0] = 1
    r1[1, 1, 1] = r1[2, 2, 1] = 1
    r1[1, 2, 2], r1[2, 1, 2] = 1, -1
    r2 = np.zeros((3, 3, 3))
    r2[1, 1, 0] = 1
    r2[0, 0, 1] = r2[2, 2, 1] = 1
    r2[0, 2, 2], r2[2, 0, 2] = -1, 1
    r3 = np.zeros((3, 3, 3))
    r3[2, 2, 0] = 1
    r3[0, 0, 1] = r3[1, 1, 1] = 1
    r3[0, 1, 2], r3[1, 0, 2] = 1, -1
    # d/dt of (1, cos, sin) . c = (0, -sin, cos) . c: the coefficients move c1 -> sin (negated), c2 -> cos
    deriv = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # new[t'] = sum_t c[t] deriv[t, t']
    d1, d2, d3 = r1 @ deriv, r2 @ deriv, r3 @ deriv
    out = np.empty((3, 3, 3, 4, 3, 3))  # (i, j, k, matrix, a, b)
    for m, (a1, a2, a3) in enumerate(((r1, r2, r3), (d1, r2, r3), (r1, d2, r3), (r1, r2, d3))):
        # M[a, b] = sum_{c, d} R3[a, c] R2[c, d] R1[d, b]
        out[:, :, :, m] = np.einsum("ack,cdj,dbi->ijkab", a3, a2, a1)
    return out.reshape(27, 36)


_ROTATION_BASIS = _rotation_basis()


def rotation_with_derivatives(angles: np.ndarray) -> np.ndarray:
    """[M, dM/domega, dM/dphi, dM/dkappa] for angles (m, 3) in radians: shape (m, 4, 3, 3), one matrix product.

    The same values as ``rotation_matrix`` and ``rotation_matrix_derivatives`` (to rounding).
    """
    a = np.asarray(angles, dtype=float).reshape(-1, 3)
    t = np.empty((len(a), 3, 3))  # (photo, angle, (1, cos, sin))
    t[:, :, 0] = 1.0
    np.cos(a, out=t[:, :, 1])
    np.sin(a, out=t[:, :, 2])
    mono = (t[:, 0, :, None, None] * t[:, 1, None, :, None] * t[:, 2, None, None, :]).reshape(len(a), 27)
    return (mono @ _ROTATION_BASIS).reshape(len(a), 4, 3, 3)


def collinearity_jacobian(eo: np.ndarray, points: np.ndarray, photo_index: np.ndarray, focal_mm: np.ndarray,
                          photo_only: bool = False):
    """Photo coordinates and the full row of partials of every observation, for the solvers.

    ``eo (m, 6)`` photos (X0, Y0, Z0, omega, phi, kappa radians); ``points (n, 3)`` the ground
    point of each observation; ``photo_index (n,)``; ``focal_mm (n,)``. Returns ``xy (n, 2)``
    mm, ``J (n, 2, 9)`` d(x, y) / d(X0, Y0, Z0, omega, phi, kappa, X, Y, Z) (``photo_only``: the first
    six, (n, 2, 6)) and the depth ``w (n,)`` (negative in front of the camera): the values of
    ``collinearity`` with the rotation and its derivatives computed once per photo.
    """
    xy, w, jacobian = collinearity_staged(eo, points, photo_index, focal_mm)
    return xy, jacobian(photo_only), w


def collinearity_staged(eo: np.ndarray, points: np.ndarray, photo_index: np.ndarray, focal_mm: np.ndarray):
    """``collinearity_jacobian`` in two stages: ``xy (n, 2)``, ``w (n,)`` now, and a function that
    returns ``J (n, 2, 9)`` from the same intermediate products when it is called.

    For the solvers' step control: a trial step needs only the residuals, and the partials of
    the last accepted point are needed only if another iteration follows.
    """
    n = len(photo_index)
    rot = rotation_with_derivatives(eo[:, 3:])  # (m, 4, 3, 3): M and dM/d(omega, phi, kappa)
    d = points - eo[photo_index, :3]
    q = (rot[photo_index].reshape(n, 12, 3) @ d[:, :, None]).reshape(n, 4, 3)  # (u, v, w), then dM_a d
    w = q[:, 0, 2]
    inv_w = 1.0 / w
    xn = q[:, 0, :2] * inv_w[:, None]  # (u/w, v/w)
    xy = xn * -focal_mm[:, None]

    def jacobian(photo_only: bool = False) -> np.ndarray:
        """J (n, 2, 9); ``photo_only``: the photo's six columns alone (n, 2, 6), for a resection."""
        # x = -c u / w: dx = -c/w (du - (u/w) dw), the same for y with v; rows of H are d(u, v, w)
        hc = np.zeros((len(eo), 3, 6 if photo_only else 9))
        np.negative(rot[:, 0], out=hc[:, :, 0:3])  # d(u, v, w)/d(X0, Y0, Z0) = -M
        if not photo_only:
            hc[:, :, 6:9] = rot[:, 0]  # d(u, v, w)/d(X, Y, Z) = M
        h = hc[photo_index]
        h[:, :, 3:6] = q[:, 1:, :].transpose(0, 2, 1)  # d(u, v, w)/d(omega, phi, kappa)
        J = h[:, :2, :] - xn[:, :, None] * h[:, 2:3, :]
        J *= (-focal_mm * inv_w)[:, None, None]
        return J

    return xy, w, jacobian


def collinearity_components(M, d, focal, cos_kappa, sin_kappa, observed, J_out, v_out) -> np.ndarray:
    """The collinearity equations and their partials element by element, for solvers that keep every
    quantity as its own array (one value per image, photo values broadcast against point values): no
    per-image matrices and no matrix products on them.

    ``M[r][c]`` the rotation's elements, ``d[j]`` the point minus the projection centre, ``focal``,
    ``cos_kappa``, ``sin_kappa``: arrays that broadcast to the images' shape; ``observed[a]`` the photo
    coordinates (a = 0 x, 1 y). Writes into ``J_out[a][o]`` the partials of x and y by the photo's
    (X0, Y0, Z0, omega, phi, kappa) -- the point's are minus the centre's -- and into ``v_out[a]`` the
    residuals observed - computed (mm); returns the depth ``w`` (negative in front of the camera). The
    values of ``collinearity_jacobian``, from the closed forms of the rotation's derivatives
    (M = R3(kappa) R2(phi) R1(omega)): d(M d)/d omega = M (0, dZ, -dY), d(M d)/d phi
    = (-cos kappa w, sin kappa w, cos kappa u - sin kappa v), d(M d)/d kappa = (v, -u, 0).

    Scaling ``focal`` and ``observed`` by the square root of the images' weights gives the weighted
    partials and residuals directly (both are linear in them)."""
    u = M[0][0] * d[0] + M[0][1] * d[1] + M[0][2] * d[2]
    v = M[1][0] * d[0] + M[1][1] * d[1] + M[1][2] * d[2]
    w = M[2][0] * d[0] + M[2][1] * d[1] + M[2][2] * d[2]
    xn, yn = u / w, v / w
    fw = focal / w
    cxn, cyn = focal * xn, focal * yn  # minus the computed photo coordinates
    np.add(observed[0], cxn, out=v_out[0])
    np.add(observed[1], cyn, out=v_out[1])
    Jx, Jy = J_out[0], J_out[1]
    for j in range(3):  # x = -c u / w: dx = -(c / w) (du - (u / w) dw); d(u, v, w)/d(X0, Y0, Z0) = -M
        np.multiply(fw, M[0][j] - xn * M[2][j], out=Jx[j])
        np.multiply(fw, M[1][j] - yn * M[2][j], out=Jy[j])
    h = [M[r][1] * d[2] - M[r][2] * d[1] for r in range(3)]  # omega
    np.multiply(fw, xn * h[2] - h[0], out=Jx[3])
    np.multiply(fw, yn * h[2] - h[1], out=Jy[3])
    hw = cos_kappa * cxn - sin_kappa * cyn  # phi: (c / w) dw
    np.add(focal * cos_kappa, xn * hw, out=Jx[4])
    np.subtract(yn * hw, focal * sin_kappa, out=Jy[4])
    np.negative(cyn, out=Jx[5])  # kappa
    np.copyto(Jy[5], cxn)
    return w
