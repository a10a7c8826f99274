"""Synthetic strips and blocks with known truth: the test data of every solver.

``make_strip`` lays out the paper's strip (Mikhail 1961, Fig. 3-4): 60 % forward
overlap, at the nadir of every photo a *column* of three points across the strip
(upper, centre, lower at about +-0.35 format x scale), so every photo sees its own
column and its two neighbours' (9 images, the end photos 6) and every column is seen
on three consecutive photos -- a triplet 1-2-3 has 6 + 9 + 6 = 21 images, the paper's
count table. Blocks repeat the strip side by side with sidelap; with the default 30 %
sidelap the upper points of a strip are the lower points of the next one.

Conventions are those of ``core.model`` and ``core.geometry``: ground metres, angles
in degrees, ``M = R3(kappa) R2(phi) R1(omega)``, ``x = -c u / w``. Kappa is the
direction of the photo x axis, counter-clockwise from ground +X. All randomness comes
from ``numpy.random.default_rng`` streams derived from ``seed`` (one stream per
aspect, so adding blunders does not change the noise, etc.).
"""
from __future__ import annotations

import logging
import math
from pathlib import Path
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .errors import TripletError
from .geometry import project as project_points
from .model import (Camera, ExteriorOrientation, GroundPoint, Measurement, Photo, Project, Settings)

log = logging.getLogger(__name__)

CONTROL_CHOICES = ("ends", "all", "none")
CONTROL_SIGMA_M = (0.05, 0.05, 0.1)  # full control: sigma X, Y, Z
SLOTS = (("U", 1.0), ("C", 0.0), ("L", -1.0))  # the column's points, across offset in units of `column_halfwidth`
COLUMN_HALFWIDTH = 0.35  # across offset of the upper/lower points, in format x scale
EDGE_MARGIN_MM = 5.0  # images closer than this to the format edge are not measured
SCAN_MARGIN_MM = 6.0  # the scanned film extends this far beyond the format on each side
FIDUCIAL_OFFSET_MM = 3.0  # fiducial marks lie this far outside the format edge (in the margin)


class SyntheticError(TripletError, ValueError):
    """Parameters that cannot make a strip (named in the message)."""


@dataclass
class Terrain:
    """A smooth deterministic terrain: mean height plus three plane waves (m).

    Heights stay within ``mean_m +- relief_m / 2``.
    """

    mean_m: float
    relief_m: float
    wave_numbers: np.ndarray  # (3, 2) rad/m
    phases: np.ndarray  # (3,) rad
    amplitudes: np.ndarray  # (3,) m

    @classmethod
    def random(cls, rng: np.random.Generator, mean_m: float, relief_m: float) -> "Terrain":
        wavelengths = np.array([4000.0, 1800.0, 700.0])
        directions = rng.uniform(0, np.pi, 3)
        k = (2 * np.pi / wavelengths)[:, None] * np.column_stack([np.cos(directions), np.sin(directions)])
        return cls(mean_m, relief_m, k, rng.uniform(0, 2 * np.pi, 3), 0.5 * relief_m * np.array([0.5, 0.3, 0.2]))

    def height(self, X, Y) -> np.ndarray:
        """Terrain height Z (m) at ground X, Y (arrays broadcast)."""
        X = np.asarray(X, float)
        Y = np.asarray(Y, float)
        z = np.full(np.broadcast(X, Y).shape, self.mean_m)
        for (kx, ky), ph, a in zip(self.wave_numbers, self.phases, self.amplitudes):
            z = z + a * np.sin(kx * X + ky * Y + ph)
        return z


@dataclass
class SyntheticStrip:
    """A synthetic project and the truth it was made from.

    ``truth_image`` holds the noise-free image coordinates, in the unit of the stored
    measurements (mm of the fiducial frame, or px), keyed by (photo id, point id) --
    fiducials included under their fiducial names. ``scan_affine`` maps pixels to the
    fiducial frame per photo: ``xy_mm = A[:, :2] @ (col, row) + A[:, 2]`` (only for
    measurements in px). ``blunders`` lists ``(photo, point, axis, size_um)``; the axis
    is that of the fiducial frame and the size is signed, on the film.
    """

    project: Project
    truth_eo: dict[str, ExteriorOrientation]
    truth_points: dict[str, np.ndarray]
    blunders: list[tuple[str, str, str, float]]
    truth_image: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    scan_affine: dict[str, np.ndarray] = field(default_factory=dict)
    terrain: Optional[Terrain] = None
    seed: int = 0
    scale: float = 0.0  # photo scale number (flying height / focal length)
    base_m: float = 0.0  # air base
    strip_spacing_m: float = 0.0  # distance between strip axes
    heading_deg: float = 0.0  # flight direction of strip 0, counter-clockwise from +X

    columns: dict[str, list[str]] = field(default_factory=dict)  # photo id -> its nadir column (U, C, L)

    @property
    def camera(self) -> Camera:
        return next(iter(self.project.cameras.values()))

    def image_to_fiducial_mm(self, photo_id: str, xy) -> np.ndarray:
        """Stored measurement coordinates (px or mm) -> fiducial-frame mm."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        a = self.scan_affine.get(photo_id)
        if a is None:
            return xy
        return xy @ a[:, :2].T + a[:, 2]

    def fiducial_mm_to_image(self, photo_id: str, xy_mm) -> np.ndarray:
        """Fiducial-frame mm -> stored measurement coordinates (px or mm)."""
        xy_mm = np.asarray(xy_mm, float).reshape(-1, 2)
        a = self.scan_affine.get(photo_id)
        if a is None:
            return xy_mm
        return np.linalg.solve(a[:, :2], (xy_mm - a[:, 2]).T).T


def calibrated_fiducials(format_mm: float) -> dict[str, tuple[float, float]]:
    """Eight fiducials in the margin: 1-4 at the corners, 5-8 at the side midpoints (mm).

    Small fixed offsets (a few um) make them look like a calibration certificate.
    """
    d = format_mm / 2 + FIDUCIAL_OFFSET_MM
    c = d - 1.0
    nominal = {"F1": (-c, c), "F2": (c, c), "F3": (c, -c), "F4": (-c, -c),
               "F5": (0.0, d), "F6": (d, 0.0), "F7": (0.0, -d), "F8": (-d, 0.0)}
    wiggle_um = [(3, -2), (-1, 4), (2, 1), (-4, -3), (1, -1), (-2, 2), (3, 3), (-1, -2)]
    return {k: (round(x + w[0] * 1e-3, 4), round(y + w[1] * 1e-3, 4))
            for (k, (x, y)), w in zip(nominal.items(), wiggle_um)}


def make_strip(n_photos: int = 10, seed: int = 0, n_strips: int = 1, flying_height_m: float = 1500.0,
               focal_mm: float = 152.0, format_mm: float = 230.0, overlap: float = 0.6, sidelap: float = 0.3,
               kappa_deg: float = 0.0, alternate_directions: bool = True, image_sigma_um: float = 5.0,
               terrain_relief_m: float = 50.0, omega_phi_sigma_deg: float = 1.0, control: str = "ends",
               n_blunders: int = 0, blunder_um: float = 50.0, with_fiducials: bool = True,
               pixel_size_mm: Optional[float] = None, *, heading_deg: float = 0.0,
               kappa_sigma_deg: float = 1.0, position_sigma_m: float = 5.0, extra_points: bool = False,
               origin_m: tuple[float, float] = (10000.0, 20000.0), terrain_mean_m: float = 200.0,
               control_noise: bool = False, with_approximations: bool = False,
               scan_distortion: bool = True) -> SyntheticStrip:
    """A synthetic strip (or block of ``n_strips``) ready to solve, with its truth.

    ``flying_height_m`` is above the mean terrain (``terrain_mean_m``); ``kappa_deg``
    turns the photo axes relative to the flight direction, ``heading_deg`` is the
    flight direction of strip 0 (counter-clockwise from +X; -90 flies towards -Y).
    Alternate strips fly the opposite way when ``alternate_directions``. Angles get
    N(0, omega_phi_sigma_deg) / N(0, kappa_sigma_deg) and the projection centres
    N(0, position_sigma_m) about the plan.
    Images are measured inside the format square turned to the flight direction (the
    physical format for kappa_deg a multiple of 90 deg), 5 mm from its edge.
    ``control``: "ends" -- full control (sigma 0.05, 0.05, 0.1 m) on the columns of the
    first two and last two photos of every strip, check points on about half of the
    others, the rest ties; "all" -- every point control; "none" -- no control, check
    points as for "ends". Control coordinates are the truth unless ``control_noise``.
    Measurements are fiducial-frame mm, or px with a random scan affine per photo when
    ``pixel_size_mm`` is given; N(0, image_sigma_um) noise on every coordinate (the
    fiducials too); ``n_blunders`` gross errors of +-``blunder_um`` on random
    coordinates. ``extra_points`` adds two points between every two columns.
    """
    _check_parameters(n_photos, n_strips, flying_height_m, focal_mm, format_mm, overlap, sidelap, control,
                      n_blunders, image_sigma_um, pixel_size_mm)
    seq = np.random.SeedSequence(seed)
    rng_terrain, rng_eo, rng_noise, rng_roles, rng_blunders, rng_scan, rng_control = (
        np.random.default_rng(s) for s in seq.spawn(7))

    scale = flying_height_m / (focal_mm * 1e-3)
    footprint = format_mm * 1e-3 * scale
    base = (1.0 - overlap) * footprint
    spacing = (1.0 - sidelap) * footprint
    halfwidth = COLUMN_HALFWIDTH * footprint
    h = math.radians(heading_deg)
    e_along = np.array([math.cos(h), math.sin(h)])
    e_across = np.array([-math.sin(h), math.cos(h)])
    origin = np.asarray(origin_m, float)
    terrain = Terrain.random(rng_terrain, terrain_mean_m, terrain_relief_m)
    width = len(str(n_photos))

    # -- photos: grid (strip s, column k along the block axis); flight order may be reversed
    s_idx, k_idx = np.meshgrid(np.arange(n_strips), np.arange(n_photos), indexing="ij")
    s_idx, k_idx = s_idx.ravel(), k_idx.ravel()
    reversed_strip = (s_idx % 2 == 1) & alternate_directions
    position = np.where(reversed_strip, n_photos - 1 - k_idx, k_idx)
    n_ph = len(s_idx)
    plan_xy = origin + np.outer(k_idx * base, e_along) + np.outer(s_idx * spacing, e_across)
    centres = np.column_stack([plan_xy, np.full(n_ph, terrain_mean_m + flying_height_m)])
    centres = centres + rng_eo.normal(0.0, position_sigma_m, (n_ph, 3)) if position_sigma_m > 0 else centres
    kappa_plan = heading_deg + kappa_deg + np.where(reversed_strip, 180.0, 0.0)
    angles_deg = np.column_stack([
        rng_eo.normal(0.0, omega_phi_sigma_deg, n_ph) if omega_phi_sigma_deg > 0 else np.zeros(n_ph),
        rng_eo.normal(0.0, omega_phi_sigma_deg, n_ph) if omega_phi_sigma_deg > 0 else np.zeros(n_ph),
        kappa_plan + (rng_eo.normal(0.0, kappa_sigma_deg, n_ph) if kappa_sigma_deg > 0 else 0.0),
    ])
    angles_deg[:, 2] = _wrap_deg(angles_deg[:, 2])
    photo_ids = [f"{s + 1}-{p + 1:0{width}d}" for s, p in zip(s_idx, position)]
    grid_photo = {(int(s), int(k)): pid for s, k, pid in zip(s_idx, k_idx, photo_ids)}

    # -- points: a column at every photo's planned nadir (+ optional extras between columns)
    names: list[str] = []
    along: list[float] = []
    across: list[float] = []
    columns: dict[str, list[str]] = {}
    merge = n_strips > 1 and abs(spacing - 2 * halfwidth) < 0.05 * footprint
    for s in range(n_strips):
        for k in range(n_photos):
            col = grid_photo[(s, k)]
            columns[col] = []
            for slot, off in SLOTS:
                if merge and s > 0 and slot == "L":
                    columns[col].append(grid_photo[(s - 1, k)] + "U")  # the upper point of the strip before
                    continue
                columns[col].append(col + slot)
                names.append(col + slot)
                along.append(k * base)
                across.append(s * spacing + off * halfwidth)
            if extra_points and k < n_photos - 1:
                for tag, off in (("a", 0.2), ("b", -0.2)):
                    names.append(col + tag)
                    along.append((k + 0.5) * base)
                    across.append(s * spacing + off * footprint)
    along_a = np.asarray(along)
    across_a = np.asarray(across)
    pts_xy = origin + np.outer(along_a, e_along) + np.outer(across_a, e_across)
    pts = np.column_stack([pts_xy, terrain.height(pts_xy[:, 0], pts_xy[:, 1])])
    n_pt = len(names)

    # -- which photo sees which point: candidates near in the grid, then the format test
    reach = 0.75 * footprint * 1.5
    m_al = int(math.ceil(reach / base)) + 1
    m_ac = int(math.ceil(reach / spacing)) + 1 if n_strips > 1 else 0
    k0 = np.rint(along_a / base).astype(int)
    s0 = np.rint(across_a / spacing).astype(int) if n_strips > 1 else np.zeros(n_pt, int)
    dk, ds = np.meshgrid(np.arange(-m_al, m_al + 1), np.arange(-m_ac, m_ac + 1), indexing="ij")
    cand_k = (k0[:, None] + dk.ravel()[None, :]).ravel()
    cand_s = (s0[:, None] + ds.ravel()[None, :]).ravel()
    cand_p = np.repeat(np.arange(n_pt), dk.size)
    ok = (cand_k >= 0) & (cand_k < n_photos) & (cand_s >= 0) & (cand_s < n_strips)
    cand_k, cand_s, cand_p = cand_k[ok], cand_s[ok], cand_p[ok]
    cand_ph = cand_s * n_photos + cand_k  # photo index (grid order)
    xy = project_points(pts[cand_p], centres[cand_ph], np.radians(angles_deg[cand_ph]), focal_mm)
    # the measured area: the format square turned to the flight direction (the real format
    # when kappa_deg is a multiple of 90 deg; otherwise the layout and counts stay those of
    # the paper and some images fall beyond the physical format's edges)
    lim = format_mm / 2 - EDGE_MARGIN_MM
    ck, sk = math.cos(math.radians(kappa_deg)), math.sin(math.radians(kappa_deg))
    fx = xy[:, 0] * ck - xy[:, 1] * sk
    fy = xy[:, 0] * sk + xy[:, 1] * ck
    seen = (np.abs(fx) <= lim) & (np.abs(fy) <= lim) & (pts[cand_p, 2] < centres[cand_ph, 2])
    cand_ph, cand_p, xy = cand_ph[seen], cand_p[seen], xy[seen]
    # flight order within the project: photos sorted by (strip, position)
    photo_order = np.lexsort((position, s_idx))
    rank = np.empty(n_ph, int)
    rank[photo_order] = np.arange(n_ph)
    order = np.lexsort((cand_p, rank[cand_ph]))
    cand_ph, cand_p, xy = cand_ph[order], cand_p[order], xy[order]
    n_obs = len(cand_p)

    # -- roles
    roles = np.full(n_pt, "tie", dtype=object)
    if control == "all":
        roles[:] = "control"
    else:
        if control == "ends":
            name_to_index = {n: i for i, n in enumerate(names)}
            for j in range(n_ph):
                if min(position[j], n_photos - 1 - position[j]) < 2:  # first two and last two of a strip
                    for n in columns[photo_ids[j]]:
                        roles[name_to_index[n]] = "control"
        others = np.flatnonzero(roles == "tie")
        chosen = rng_roles.permutation(others)[: len(others) // 2]
        roles[chosen] = "check"

    # -- image coordinates: truth (fiducial frame), noise, blunders
    camera_fids = calibrated_fiducials(format_mm) if with_fiducials else {}
    cam = Camera(id="synthetic", name=f"synthetic metric camera c={focal_mm:g} mm, {format_mm:g} mm format",
                 focal_mm=focal_mm, principal_point_mm=(0.0, 0.0), format_mm=(format_mm, format_mm),
                 fiducials_mm=camera_fids)
    pp = np.asarray(cam.principal_point_mm)
    fid_true = xy + pp
    noise = rng_noise.normal(0.0, image_sigma_um * 1e-3, (n_obs, 2)) if image_sigma_um > 0 else np.zeros((n_obs, 2))
    fid_meas = fid_true + noise
    blunders: list[tuple[str, str, str, float]] = []
    if n_blunders > 2 * n_obs:
        raise SyntheticError(f"make_strip: n_blunders = {n_blunders} but there are only {2 * n_obs} image coordinates")
    if n_blunders:
        picks = rng_blunders.choice(2 * n_obs, size=n_blunders, replace=False)
        signs = rng_blunders.choice([-1.0, 1.0], size=n_blunders)
        for pick, sign in zip(picks, signs):
            i, axis = divmod(int(pick), 2)
            fid_meas[i, axis] += sign * blunder_um * 1e-3
            blunders.append((photo_ids[cand_ph[i]], names[cand_p[i]], "xy"[axis], float(sign * blunder_um)))
    fid_names = list(camera_fids)
    fid_xy = np.array([camera_fids[f] for f in fid_names]).reshape(-1, 2)
    fid_noise = (rng_noise.normal(0.0, image_sigma_um * 1e-3, (n_ph, len(fid_names), 2)) if image_sigma_um > 0
                 else np.zeros((n_ph, len(fid_names), 2)))

    unit = "px" if pixel_size_mm else "mm"
    affines: dict[str, np.ndarray] = {}
    if pixel_size_mm:
        size = int(math.ceil((format_mm + 2 * SCAN_MARGIN_MM) / pixel_size_mm))
        cam.pixel_size_mm = pixel_size_mm
        cam.image_size_px = (size, size)
        if not with_fiducials:
            # no fiducials: the fiducial frame is the pixel grid (origin top-left, y up)
            cam.principal_point_mm = (size * pixel_size_mm / 2, -size * pixel_size_mm / 2)
            pp = np.asarray(cam.principal_point_mm)
            fid_true = xy + pp
            fid_meas = fid_meas + pp
        for i, pid in enumerate(photo_ids):
            affines[pid] = _scan_affine(rng_scan if (with_fiducials and scan_distortion) else None,
                                        pixel_size_mm, size, centred=with_fiducials)

    # -- the document
    proj = Project(name=f"synthetic {'block' if n_strips > 1 else 'strip'} (seed {seed})")
    proj.cameras[cam.id] = cam
    proj.settings = Settings(image_sigma_um=image_sigma_um if image_sigma_um > 0 else 1.0, method="triplets")
    truth_points = {n: pts[i].copy() for i, n in enumerate(names)}
    for i, n in enumerate(names):
        role = str(roles[i])
        if role == "control":
            X, Y, Z = pts[i]
            if control_noise:
                X, Y, Z = pts[i] + rng_control.normal(0.0, 1.0, 3) * np.asarray(CONTROL_SIGMA_M)
            proj.points[n] = GroundPoint(id=n, X=float(X), Y=float(Y), Z=float(Z), sigma_m=CONTROL_SIGMA_M,
                                         role="control")
        elif role == "check":
            proj.points[n] = GroundPoint(id=n, X=float(pts[i, 0]), Y=float(pts[i, 1]), Z=float(pts[i, 2]),
                                         role="check")
        else:
            proj.points[n] = GroundPoint(id=n, role="tie")
    truth_eo = {}
    photos_by_index: dict[int, Photo] = {}
    for j in photo_order:
        pid = photo_ids[j]
        eo = ExteriorOrientation(*(float(v) for v in centres[j]), *(float(v) for v in angles_deg[j]))
        truth_eo[pid] = eo
        ph = Photo(id=pid, camera_id=cam.id, strip=int(s_idx[j]), position=int(position[j]))
        if with_approximations:
            ph.approx_eo = ExteriorOrientation(float(plan_xy[j, 0]), float(plan_xy[j, 1]),
                                               terrain_mean_m + flying_height_m, 0.0, 0.0,
                                               float(_wrap_deg(kappa_plan[j])))
        photos_by_index[j] = ph
        proj.photos.append(ph)
    truth_image: dict[tuple[str, str], np.ndarray] = {}
    strip = SyntheticStrip(project=proj, truth_eo=truth_eo, truth_points=truth_points, blunders=blunders,
                           truth_image=truth_image, scan_affine=affines, terrain=terrain, seed=seed, scale=scale,
                           base_m=base, strip_spacing_m=spacing, heading_deg=heading_deg, columns=columns)
    # fiducials first, then points (in point order)
    if with_fiducials:
        for j in photo_order:
            pid = photo_ids[j]
            ph = photos_by_index[j]
            true = strip.fiducial_mm_to_image(pid, fid_xy)
            meas = strip.fiducial_mm_to_image(pid, fid_xy + fid_noise[j])
            for f, t, m in zip(fid_names, true, meas):
                ph.measurements.append(Measurement(f, float(m[0]), float(m[1]), unit=unit, kind="fiducial"))
                truth_image[(pid, f)] = t
    true_img = np.empty_like(fid_true)
    meas_img = np.empty_like(fid_meas)
    if affines:
        for j in range(n_ph):
            sel = cand_ph == j
            if sel.any():
                true_img[sel] = strip.fiducial_mm_to_image(photo_ids[j], fid_true[sel])
                meas_img[sel] = strip.fiducial_mm_to_image(photo_ids[j], fid_meas[sel])
    else:
        true_img[:], meas_img[:] = fid_true, fid_meas
    for i in range(n_obs):
        j, p = int(cand_ph[i]), int(cand_p[i])
        pid, name = photo_ids[j], names[p]
        role = str(roles[p])
        kind = "control" if role == "control" else ("check" if role == "check" else "tie")
        photos_by_index[j].measurements.append(
            Measurement(name, float(meas_img[i, 0]), float(meas_img[i, 1]), unit=unit, kind=kind))
        truth_image[(pid, name)] = true_img[i]
    log.debug("synthetic: %d photos, %d points, %d images, %d blunders", n_ph, n_pt, n_obs, len(blunders))
    return strip


def _wrap_deg(a):
    """Angles to (-180, 180] degrees."""
    a = np.asarray(a, float)
    w = np.mod(a + 180.0, 360.0) - 180.0
    return np.where(w == -180.0, 180.0, w)


def _scan_affine(rng: Optional[np.random.Generator], pixel_mm: float, size: int, centred: bool) -> np.ndarray:
    """Pixel (col, row) -> fiducial-frame mm, a 2x3 matrix.

    Nominal: the image centre at the frame origin (``centred``) or the top-left corner
    at the origin, x right, y up. ``rng`` adds a scanner's small affine distortion:
    rotation ~0.1 deg, scale and shear ~1e-4, shift ~2 px.
    """
    a = np.array([[pixel_mm, 0.0], [0.0, -pixel_mm]])
    t = np.array([-size * pixel_mm / 2, size * pixel_mm / 2]) if centred else np.zeros(2)
    if rng is not None:
        th = math.radians(float(np.clip(rng.normal(0.0, 0.1), -0.25, 0.25)))
        e1, e2, g = np.clip(rng.normal(0.0, 1e-4, 3), -3e-4, 3e-4)
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        a = rot @ np.array([[1 + e1, g], [0.0, 1 + e2]]) @ a
        t = t + np.clip(rng.normal(0.0, 2 * pixel_mm, 2), -5 * pixel_mm, 5 * pixel_mm)
    return np.column_stack([a, t])


def _check_parameters(n_photos, n_strips, flying_height_m, focal_mm, format_mm, overlap, sidelap, control,
                      n_blunders, image_sigma_um, pixel_size_mm) -> None:
    problems = []
    if int(n_photos) != n_photos or n_photos < 2:
        problems.append(f"n_photos must be an integer >= 2 (got {n_photos!r})")
    if int(n_strips) != n_strips or n_strips < 1:
        problems.append(f"n_strips must be an integer >= 1 (got {n_strips!r})")
    for name, v in (("flying_height_m", flying_height_m), ("focal_mm", focal_mm), ("format_mm", format_mm)):
        if not v > 0:
            problems.append(f"{name} must be positive (got {v!r})")
    if not 0.0 < overlap < 1.0:
        problems.append(f"overlap must be between 0 and 1 (got {overlap!r})")
    if not 0.0 <= sidelap < 1.0:
        problems.append(f"sidelap must be in [0, 1) (got {sidelap!r})")
    if control not in CONTROL_CHOICES:
        problems.append(f"control must be one of {', '.join(CONTROL_CHOICES)} (got {control!r})")
    if n_blunders < 0:
        problems.append(f"n_blunders must be >= 0 (got {n_blunders!r})")
    if image_sigma_um < 0:
        problems.append(f"image_sigma_um must be >= 0 (got {image_sigma_um!r})")
    if pixel_size_mm is not None and not pixel_size_mm > 0:
        problems.append(f"pixel_size_mm must be positive or None (got {pixel_size_mm!r})")
    if problems:
        raise SyntheticError("make_strip: " + "; ".join(problems))


# =========================================================================== rendering
TARGET_DIAMETER_M = 5.0  # white disc of a signalised target on the ground
TARGET_RING_M = 10.0  # outer diameter of its black ring
GRAY_WHITE, GRAY_BLACK, GRAY_MARGIN = 245.0, 15.0, 12.0  # grey levels of targets and the film margin
FIDUCIAL_DOT_MM = 0.25  # radius of a fiducial's central dot
FIDUCIAL_ARM_MM = (1.5, 0.06)  # half-length, half-width of its cross arms


def render_photo(strip: SyntheticStrip, photo_id: str, pixel_size_mm: Optional[float] = None, color: bool = False,
                 region: Optional[tuple[int, int, int, int]] = None, target_diameter_m: float = TARGET_DIAMETER_M,
                 target_ring_m: float = TARGET_RING_M, chunk_rows: int = 256) -> np.ndarray:
    """A synthetic aerial photo of ``photo_id``: uint8 (H, W), or (H, W, 3) if ``color``.

    Every pixel centre (col + 0.5, row + 0.5 in ``core.model``'s pixel convention) is
    mapped to the fiducial frame (the strip's scan affine when its measurements are in
    px, else a centred grid of ``pixel_size_mm``, default 0.1), its ray is intersected
    with the terrain (fixed-point iteration on the height) and the procedural ground
    texture is sampled there. Every ground point carries a signalised target (white disc
    with a black ring, antialiased), the 8 fiducial marks are drawn in the black margin.
    ``region = (col0, row0, col1, row1)`` renders only that window (for tests).
    """
    cam = strip.camera
    affine = strip.scan_affine.get(photo_id)
    if affine is not None:
        if pixel_size_mm is not None and abs(pixel_size_mm - cam.pixel_size_mm) > 1e-12:
            raise SyntheticError(f"render_photo: photo {photo_id} is measured in {cam.pixel_size_mm} mm pixels, "
                                 f"not {pixel_size_mm}")
        pixel_size_mm = cam.pixel_size_mm
        width, height = cam.image_size_px
    else:
        pixel_size_mm = pixel_size_mm or 0.1
        width = height = int(math.ceil((cam.format_mm[0] + 2 * SCAN_MARGIN_MM) / pixel_size_mm))
        affine = _scan_affine(None, pixel_size_mm, width, centred=True)
    eo = strip.truth_eo[photo_id]
    centre = np.array(eo.as_tuple()[:3])
    m = _rotation(eo)
    c0, r0, c1, r1 = region if region is not None else (0, 0, width, height)
    c0, r0, c1, r1 = max(0, c0), max(0, r0), min(width, c1), min(height, r1)
    if c1 <= c0 or r1 <= r0:
        raise SyntheticError(f"render_photo: empty region {region} of a {width} x {height} image")
    out = np.empty((r1 - r0, c1 - c0, 3) if color else (r1 - r0, c1 - c0), dtype=np.uint8)
    pp = np.asarray(cam.principal_point_mm, float)
    half = cam.format_mm[0] / 2
    gsd = pixel_size_mm * 1e-3 * strip.scale  # ground size of a pixel at the mean terrain
    targets = _target_windows(strip, photo_id, affine, pixel_size_mm, target_ring_m)
    fids = np.array(list(cam.fiducials_mm.values())).reshape(-1, 2)
    cols = np.arange(c0, c1) + 0.5
    for ra in range(r0, r1, chunk_rows):
        rb = min(r1, ra + chunk_rows)
        cc, rr = np.meshgrid(cols, np.arange(ra, rb) + 0.5)
        fx = affine[0, 0] * cc + affine[0, 1] * rr + affine[0, 2]
        fy = affine[1, 0] * cc + affine[1, 1] * rr + affine[1, 2]
        x, y = fx - pp[0], fy - pp[1]
        film = (np.abs(x) <= half) & (np.abs(y) <= half)
        X, Y = _ray_to_terrain(strip.terrain, centre, m, x, y, cam.focal_mm)
        img = ground_texture(X, Y, strip.seed, color=color)
        for (tc0, tr0, tc1, tr1), xyz in targets:
            a0, a1 = max(tc0, c0) - c0, min(tc1, c1) - c0
            b0, b1 = max(tr0, ra) - ra, min(tr1, rb) - ra
            if a0 >= a1 or b0 >= b1:
                continue
            dist = np.hypot(X[b0:b1, a0:a1] - xyz[0], Y[b0:b1, a0:a1] - xyz[1])
            white = np.clip((target_diameter_m / 2 - dist) / gsd + 0.5, 0.0, 1.0)
            ring = np.clip((target_ring_m / 2 - dist) / gsd + 0.5, 0.0, 1.0)
            win = img[b0:b1, a0:a1]
            if color:
                white, ring = white[..., None], ring[..., None]
            img[b0:b1, a0:a1] = win * (1 - ring) + GRAY_BLACK * (ring - white) + GRAY_WHITE * white
        # the film margin and the fiducial marks
        marks = _fiducial_coverage(fx, fy, fids, pixel_size_mm) if len(fids) else 0.0
        margin = GRAY_MARGIN + (GRAY_WHITE - GRAY_MARGIN) * marks
        if color:
            img = np.where(film[..., None], img, margin[..., None] if np.ndim(margin) else margin)
        else:
            img = np.where(film, img, margin)
        out[ra - r0:rb - r0] = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return out


def _rotation(eo: ExteriorOrientation) -> np.ndarray:
    from .geometry import rotation_matrix

    return rotation_matrix(np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg]))


def _ray_to_terrain(terrain: Terrain, centre: np.ndarray, m: np.ndarray, x, y, focal_mm: float,
                    iterations: int = 12, tolerance_m: float = 1e-4):
    """Ground X, Y where the rays of photo coordinates (x, y) mm meet the terrain.

    The ray is ``C + lam * M^T (x, y, -c)``; the height is iterated Z <- terrain(X, Y)
    from the mean (converges while the terrain slope times the ray's tangent < 1).
    """
    gx = m[0, 0] * x + m[1, 0] * y - m[2, 0] * focal_mm
    gy = m[0, 1] * x + m[1, 1] * y - m[2, 1] * focal_mm
    gz = m[0, 2] * x + m[1, 2] * y - m[2, 2] * focal_mm
    z = np.full(np.shape(x), terrain.mean_m)
    for _ in range(iterations):
        lam = (z - centre[2]) / gz
        X = centre[0] + lam * gx
        Y = centre[1] + lam * gy
        z_new = terrain.height(X, Y)
        done = np.max(np.abs(z_new - z)) < tolerance_m
        z = z_new
        if done:
            break
    lam = (z - centre[2]) / gz
    return centre[0] + lam * gx, centre[1] + lam * gy


def _target_windows(strip: SyntheticStrip, photo_id: str, affine: np.ndarray, pixel_size_mm: float, ring_m: float):
    """Pixel windows (col0, row0, col1, row1) around every ground point's target on a photo."""
    eo = strip.truth_eo[photo_id]
    ids = list(strip.truth_points)
    xyz = np.array([strip.truth_points[i] for i in ids]).reshape(-1, 3)
    cam = strip.camera
    ang = np.radians(eo.as_tuple()[3:])
    xy = project_points(xyz, np.array(eo.as_tuple()[:3]), ang, cam.focal_mm) + np.asarray(cam.principal_point_mm)
    px = np.linalg.solve(affine[:, :2], (xy - affine[:, 2]).T).T
    reach = ring_m / 2 / (strip.scale * 1e-3) / pixel_size_mm * 2.0 + 3  # px, generous for tilt and relief
    below = xyz[:, 2] < eo.Z0
    out = []
    for p, ok, g in zip(px, below, xyz):
        if ok:
            out.append(((int(p[0] - reach), int(p[1] - reach), int(p[0] + reach) + 1, int(p[1] + reach) + 1), g))
    return out


def _fiducial_coverage(fx, fy, fids: np.ndarray, pixel_mm: float) -> np.ndarray:
    """Antialiased coverage (0..1) of the fiducial marks (dot and cross) at film points fx, fy (mm)."""
    cov = np.zeros(np.shape(fx))
    arm, hw = FIDUCIAL_ARM_MM
    reach = arm + 2 * pixel_mm
    for f in fids:
        dx, dy = fx - f[0], fy - f[1]
        near = (np.abs(dx) < reach) & (np.abs(dy) < reach)
        if not near.any():
            continue
        dx, dy = dx[near], dy[near]
        dot = np.clip((FIDUCIAL_DOT_MM - np.hypot(dx, dy)) / pixel_mm + 0.5, 0, 1)
        horiz = np.clip((hw - np.abs(dy)) / pixel_mm + 0.5, 0, 1) * np.clip((arm - np.abs(dx)) / pixel_mm + 0.5, 0, 1)
        vert = np.clip((hw - np.abs(dx)) / pixel_mm + 0.5, 0, 1) * np.clip((arm - np.abs(dy)) / pixel_mm + 0.5, 0, 1)
        cov[near] = np.maximum(cov[near], np.maximum(dot, np.maximum(horiz, vert)))
    return cov


# --------------------------------------------------------------------------- ground texture
def _hash01(ix, iy, salt: int) -> np.ndarray:
    """A deterministic pseudo-random number in [0, 1) for integer lattice cells."""
    h = (np.asarray(ix, np.int64).astype(np.uint64) * np.uint64(0x9E3779B185EBCA87)
         ^ np.asarray(iy, np.int64).astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
         ^ np.uint64((salt * 0x165667B19E3779F9) & 0xFFFFFFFFFFFFFFFF))
    h ^= h >> np.uint64(29)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(32)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def _value_noise(X, Y, cell_m: float, salt: int) -> np.ndarray:
    """Smooth value noise in [0, 1) with lattice spacing ``cell_m``."""
    u, v = X / cell_m, Y / cell_m
    iu, iv = np.floor(u), np.floor(v)
    fu, fv = u - iu, v - iv
    fu, fv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    iu, iv = iu.astype(np.int64), iv.astype(np.int64)
    a, b = _hash01(iu, iv, salt), _hash01(iu + 1, iv, salt)
    c, d = _hash01(iu, iv + 1, salt), _hash01(iu + 1, iv + 1, salt)
    return (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + d * fu) * fv


def ground_texture(X, Y, seed: int = 0, color: bool = False) -> np.ndarray:
    """Grey level (0..255) -- or RGB (..., 3) -- of the procedural landscape at ground X, Y (m).

    Fields (a rotated grid of plots ~150 x 100 m with their own brightness and crop rows),
    hedges along the plot borders, three families of straight roads, woods and multi-scale noise: a
    deterministic function of the ground position (and ``seed``), the same on every photo,
    with texture at every scale for image correlation.
    """
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    rng = np.random.default_rng([seed, 1961])
    th = rng.uniform(0, np.pi / 2)
    ct, st = math.cos(th), math.sin(th)
    u = ct * X + st * Y
    v = -st * X + ct * Y
    fu, fv = u / 150.0, v / 100.0
    iu, iv = np.floor(fu).astype(np.int64), np.floor(fv).astype(np.int64)
    plot = _hash01(iu, iv, seed * 7 + 1)
    crop = _hash01(iu, iv, seed * 7 + 2)
    base = 70.0 + 120.0 * plot
    period = 3.0 + 4.0 * crop
    rows = np.where(crop < 0.5, np.sin(2 * np.pi * u / period), np.sin(2 * np.pi * v / period))
    base = base + np.where(crop > 0.2, 14.0, 0.0) * rows
    edge = np.minimum(np.minimum(fu - iu, 1 - (fu - iu)) * 150.0, np.minimum(fv - iv, 1 - (fv - iv)) * 100.0)
    hedge = np.clip(2.5 - edge, 0, 1) * (_value_noise(X, Y, 6.0, seed * 7 + 3) > 0.35)
    base = base * (1 - 0.6 * hedge)
    noise = (_value_noise(X, Y, 40.0, seed * 7 + 4) - 0.5) * 30 + (_value_noise(X, Y, 9.0, seed * 7 + 5) - 0.5) * 22 \
        + (_value_noise(X, Y, 2.2, seed * 7 + 6) - 0.5) * 16
    wood = np.clip((_value_noise(X, Y, 120.0, seed * 7 + 7) - 0.72) * 12, 0, 1)
    tree = _value_noise(X, Y, 4.0, seed * 7 + 8)
    gray = base * (1 - wood) + wood * (35 + 45 * tree) + noise
    # roads: three families of parallel straight roads (spacing 1.7-3.1 km), 7 m wide
    road = np.zeros_like(gray)
    for spacing_m in (1700.0, 2300.0, 3100.0):
        ang = rng.uniform(0, np.pi)
        off = rng.uniform(0, spacing_m)
        d = np.mod(-math.sin(ang) * X + math.cos(ang) * Y - off, spacing_m)
        dist = np.minimum(d, spacing_m - d)
        road = np.maximum(road, np.clip(3.5 - dist + 0.5, 0, 1))
    gray = gray * (1 - road) + 175.0 * road
    gray = np.clip(gray, 25.0, 235.0)
    if not color:
        return gray
    g = gray / 255.0
    tint_field = np.stack([0.85 + 0.25 * plot, 1.0 + 0.05 * crop, 0.7 + 0.0 * plot], axis=-1)
    tint = tint_field * (1 - wood[..., None]) + np.array([0.7, 1.0, 0.65]) * wood[..., None]
    tint = tint * (1 - road[..., None]) + np.array([1.0, 1.0, 1.0]) * road[..., None]
    return np.clip(g[..., None] * tint * 255.0, 0, 255)


# =========================================================================== the bundled sample
# blunders of 150 um: about twice the minimal detectable blunder of the paper's 9-point layout
# (redundancy 4 a triplet, r ~ 0.07-0.4, MDB ~ 4.1 * 5 um / sqrt(r) ~ 35-80 um), so a triplet finds them
SAMPLE_PARAMETERS = dict(n_photos=10, seed=1961, pixel_size_mm=0.1, n_blunders=2, blunder_um=150.0)
SAMPLE_JPEG_QUALITY = 85


def sample_strip() -> SyntheticStrip:
    """The strip of ``resources/synthetic`` (rebuilt from its fixed parameters)."""
    return make_strip(**SAMPLE_PARAMETERS)


def truth_document(strip: SyntheticStrip) -> dict:
    """The truth of a strip as JSON-ready data: EO, ground points, noise-free images, blunders."""
    return {
        "about": "truth of a triplet-at synthetic strip (core.synthetic); ground metres, angles degrees, "
                 "M = R3(kappa) R2(phi) R1(omega); image coordinates in the unit of the measurements, no noise",
        "photos": {pid: dict(zip(("X0", "Y0", "Z0", "omega_deg", "phi_deg", "kappa_deg"), eo.as_tuple()))
                   for pid, eo in strip.truth_eo.items()},
        "points": {pid: [float(v) for v in xyz] for pid, xyz in strip.truth_points.items()},
        "images": {f"{ph}/{pt}": [float(v) for v in xy] for (ph, pt), xy in strip.truth_image.items()},
        "blunders": [{"photo": ph, "point": pt, "axis": ax, "size_um": size} for ph, pt, ax, size in strip.blunders],
        "scan_affine_px_to_mm": {pid: a.tolist() for pid, a in strip.scan_affine.items()},
    }


def write_sample(path, jpeg_quality: int = SAMPLE_JPEG_QUALITY) -> "Path":
    """Write the synthetic sample: project file at ``path``, images/, truth.json, README.md.

    The 10 photos are rendered with :func:`render_photo` at 0.1 mm pixels (2420 px
    square, greyscale JPEG); the measurements stored in the project are the rendered
    truth plus 5 um noise and two blunders of SAMPLE_PARAMETERS["blunder_um"] (listed in truth.json).
    """
    import json
    import time

    from PIL import Image

    from .project_file import save_project

    path = Path(path)
    folder = path.parent
    (folder / "images").mkdir(parents=True, exist_ok=True)
    strip = sample_strip()
    t0 = time.perf_counter()
    for ph in strip.project.photos:
        img = render_photo(strip, ph.id)
        rel = f"images/{ph.id}.jpg"
        Image.fromarray(img).save(folder / rel, quality=jpeg_quality, optimize=True)
        ph.image = rel
    seconds = time.perf_counter() - t0
    strip.project.name = "Synthetic strip (10 photos, known truth)"
    save_project(strip.project, path, keep_backup=False)
    (folder / "truth.json").write_text(json.dumps(truth_document(strip), indent=1) + "\n", encoding="utf-8")
    cam = strip.camera
    counts = strip.project.counts()
    size_mb = sum(f.stat().st_size for f in (folder / "images").glob("*.jpg")) / 1e6
    blunders = "\n".join(f"  - photo {ph}, point {pt}, {ax}: {size:+.0f} um" for ph, pt, ax, size in strip.blunders)
    (folder / "README.md").write_text(f"""# Synthetic strip with known truth

Made by `core.synthetic.write_sample` (run `python -m core.samples`), from
`make_strip(**SAMPLE_PARAMETERS)` = `make_strip({", ".join(f"{k}={v!r}" for k, v in SAMPLE_PARAMETERS.items())})`:
deterministic, so `core.synthetic.sample_strip()` rebuilds exactly this truth.

* Camera: c = {cam.focal_mm:g} mm, {cam.format_mm[0]:g} mm format, 8 calibrated fiducials in the margin
  (1-4 corners, 5-8 side midpoints), principal point (0, 0) in the fiducial frame, no distortion.
* Flight: {counts['photos']} photos, flying height 1500 m above a mean terrain of 200 m (relief 50 m,
  smooth), scale 1:{strip.scale:.0f}, 60 % forward overlap (base {strip.base_m:.1f} m), heading +X,
  omega, phi, kappa ~ N(0, 1 deg).
* Points: the paper's layout -- at the nadir of every photo a column of three signalised points
  (U, C, L), so photos see 6/9/.../9/6 points and every column is on three photos (a triplet has
  6 + 9 + 6 = 21 images). Control (sigma 0.05, 0.05, 0.1 m) on the columns of the first two and last
  two photos, {counts['check']} check points (true coordinates), the rest ties.
* Images: `images/*.jpg`, {cam.image_size_px[0]} x {cam.image_size_px[1]} px of {cam.pixel_size_mm} mm,
  greyscale JPEG quality {jpeg_quality} ({_size_text(size_mb)}); every pixel's ray is traced to the terrain
  and a procedural ground texture is sampled (fields with crop rows, hedges, roads, woods, noise).
  Targets: white disc {TARGET_DIAMETER_M:g} m with a black ring to {TARGET_RING_M:g} m. Each scan has its own small
  affine distortion (rotation ~0.1 deg, scale/shear ~1e-4, shift ~2 px), so the interior orientation
  from the fiducials is needed. Rendering took {seconds:.0f} s.
* Measurements (`synthetic-strip.tat`, in px, fiducials too): the rendered truth plus N(0, 5 um)
  noise, and {len(strip.blunders)} gross errors:
{blunders}
* `truth.json`: every photo's exterior orientation, every point's X, Y, Z, the noise-free image
  coordinates (px, "photo/point"), the blunders and each scan's px -> mm affine.

Conventions: those of `core.model` (pixel origin at the image's top-left corner, column right, row
down; fiducial frame x right, y up) and `core.geometry` (M = R3(kappa) R2(phi) R1(omega), x = -c u/w).
""", encoding="utf-8")
    log.info("wrote the synthetic sample to %s (%.1f MB of images, %.0f s)", folder, size_mb, seconds)
    return path


def _size_text(size_mb: float) -> str:
    return f"{size_mb:.1f} MB in all"
