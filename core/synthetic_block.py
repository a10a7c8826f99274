"""Synthetic blocks (k strips x n photos) and long strips with block-style control, known truth.

The photos, points and images are those of :func:`core.synthetic.make_strip` (60 % forward
overlap, the paper's 9-point layout -- a column of three points at every photo's nadir --,
optional extra ties between the columns, optional alternating flight directions, side overlap
as given; with 30 % side overlap the upper points of a strip are the lower points of the next,
so neighbouring strips share a row of points). Only the roles of the points differ, laid out as
for a block adjustment by independent models:

* full control (X, Y, Z; sigma 0.05, 0.05, 0.1 m) on the perimeter of the block: on the outer
  rows (the upper points of the first strip and the lower points of the last) every
  ``perimeter_every`` photos, and on the first and last column of every strip;
* height control (Z only, sigma 0.1 m, role "vertical") inside the block, on the centre points
  of every strip every ``height_every`` photos;
* check points (the true coordinates given, role "check") on about half of the other points, the
  rest ties.

For a single strip the perimeter is its two edges: full control every ``perimeter_every`` photos
along the strip ("control every ~10 photos"), heights in between on the centre line.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import Camera, GroundPoint
from .synthetic import CONTROL_SIGMA_M, SyntheticError, SyntheticStrip, make_strip

HEIGHT_SIGMA_M = 0.1


@dataclass
class BlockLayout:
    """How the control of a synthetic block was laid out (for the benchmark's printout)."""

    n_strips: int
    n_photos: int
    full_control: int
    height_control: int
    check: int
    ties: int

    def line(self) -> str:
        return (f"{self.n_strips} x {self.n_photos} photos: {self.full_control} full control, "
                f"{self.height_control} height control, {self.check} check, {self.ties} tie points")


def make_block(n_strips: int = 4, n_photos: int = 25, seed: int = 0, sidelap: float = 0.3,
               alternate_directions: bool = True, extra_ties: bool = True, perimeter_every: int = 4,
               height_every: int = 4, image_sigma_um: float = 5.0, check_fraction: float = 0.5,
               control_noise: bool = False, **strip_options) -> tuple[SyntheticStrip, BlockLayout]:
    """A block of ``n_strips`` x ``n_photos`` (a long strip when ``n_strips`` = 1) and its truth.

    Returns the :class:`core.synthetic.SyntheticStrip` (``project``, ``truth_eo``,
    ``truth_points``) with the roles above, and the :class:`BlockLayout` counts.
    ``strip_options`` go to :func:`core.synthetic.make_strip` (flying height, focal length, ...).
    """
    if perimeter_every < 1 or height_every < 1:
        raise SyntheticError(f"make_block: perimeter_every and height_every must be >= 1 "
                             f"(got {perimeter_every}, {height_every})")
    if not 0.0 <= check_fraction <= 1.0:
        raise SyntheticError(f"make_block: check_fraction must be in [0, 1] (got {check_fraction})")
    s = make_strip(n_photos, seed=seed, n_strips=n_strips, sidelap=sidelap, alternate_directions=alternate_directions,
                   extra_points=extra_ties, control="none", image_sigma_um=image_sigma_um, **strip_options)
    proj = s.project
    # grid position of every point: along (in bases) and across (in strip spacings) the block axis
    h = np.radians(s.heading_deg)
    e_along = np.array([np.cos(h), np.sin(h)])
    e_across = np.array([-np.sin(h), np.cos(h)])
    ids = list(s.truth_points)
    xyz = np.array([s.truth_points[q] for q in ids])
    first = s.truth_eo[proj.photos[0].id]  # the first photo of strip 0 lies at along = 0, across = 0 (+- noise)
    origin = np.array([first.X0, first.Y0])
    d = xyz[:, :2] - origin
    along = d @ e_along / s.base_m
    across = d @ e_across
    col = np.rint(along).astype(int)
    on_column = np.abs(along - col) < 0.25  # the nadir columns (the extra ties lie half-way)
    a_min, a_max = across.min(), across.max()
    tol = 0.1 * s.strip_spacing_m if n_strips > 1 else 0.1 * (a_max - a_min)
    outer_row = (across < a_min + tol) | (across > a_max - tol)
    last = n_photos - 1
    perimeter_station = on_column & ((col % perimeter_every == 0) | (col == last))
    full = (outer_row & perimeter_station) | (on_column & ((col == 0) | (col == last)))
    # height control inside: the centre point of every strip (across = s * spacing), every height_every photos
    spacing = s.strip_spacing_m if n_strips > 1 else 1.0
    centre_line = np.abs(across / spacing - np.rint(across / spacing)) < 0.05 if n_strips > 1 else \
        np.abs(across - 0.5 * (a_min + a_max)) < tol
    offset = height_every // 2  # between the perimeter stations
    height = on_column & centre_line & ~full & ((col - offset) % height_every == 0) & (col > 0) & (col < last)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 14]))
    rest = np.flatnonzero(~full & ~height)
    check = np.zeros(len(ids), bool)
    check[rng.permutation(rest)[: int(round(check_fraction * len(rest)))]] = True
    for i, q in enumerate(ids):
        X, Y, Z = (float(v) for v in xyz[i])
        if full[i]:
            if control_noise:
                X, Y, Z = xyz[i] + rng.normal(0.0, 1.0, 3) * np.asarray(CONTROL_SIGMA_M)
            proj.points[q] = GroundPoint(id=q, X=float(X), Y=float(Y), Z=float(Z), sigma_m=CONTROL_SIGMA_M,
                                         role="control")
        elif height[i]:
            if control_noise:
                Z = float(xyz[i, 2] + rng.normal(0.0, HEIGHT_SIGMA_M))
            proj.points[q] = GroundPoint(id=q, Z=float(Z), sigma_m=(None, None, HEIGHT_SIGMA_M), role="vertical")
        elif check[i]:
            proj.points[q] = GroundPoint(id=q, X=X, Y=Y, Z=Z, role="check")
        else:
            proj.points[q] = GroundPoint(id=q, role="tie")
    kinds = {q: ("control" if full[i] or height[i] else "check" if check[i] else "tie") for i, q in enumerate(ids)}
    for ph in proj.photos:
        for m in ph.points():
            m.kind = kinds.get(m.point_id, m.kind)
    proj.name = f"synthetic block {n_strips} x {n_photos} (seed {seed})"
    layout = BlockLayout(n_strips, n_photos, int(full.sum()), int(height.sum()), int(check.sum()),
                         int(len(ids) - full.sum() - height.sum() - check.sum()))
    return s, layout


def with_camera_error(strip: SyntheticStrip, dc_mm: float = 0.020, principal_point_mm=(0.010, -0.015),
                      k1: float = 0.0, p=(0.0, 0.0)) -> Camera:
    """Re-image ``strip`` (measurements in fiducial-frame mm) with a camera that differs from the project's:
    camera constant ``c + dc_mm``, principal point ``principal_point_mm``, radial ``k1`` and decentering ``p``
    (the project's convention, distorted minus ideal). The project keeps its nominal camera and the
    measurements keep their noise, so a self-calibrating bundle should recover the true camera, which is
    returned (``truth_image`` is updated to the true camera's noise-free images).
    """
    from dataclasses import replace

    from .camera_model import Brown, parameters_from_camera

    nominal = strip.camera
    if any(m.unit != "mm" for ph in strip.project.photos for m in ph.points()):
        raise SyntheticError("with_camera_error: the measurements must be fiducial-frame mm (no pixel_size_mm)")
    true = replace(nominal, focal_mm=nominal.focal_mm + dc_mm,
                   principal_point_mm=(nominal.principal_point_mm[0] + principal_point_mm[0],
                                       nominal.principal_point_mm[1] + principal_point_mm[1]),
                   distortion=replace(nominal.distortion, k1=nominal.distortion.k1 + k1,
                                      p1=nominal.distortion.p1 + p[0], p2=nominal.distortion.p2 + p[1]))
    model = Brown()
    theta_nominal, _ = parameters_from_camera(model, nominal)
    theta_true, _ = parameters_from_camera(model, true)
    for ph in strip.project.photos:
        ms = ph.points()
        if not ms:
            continue
        truth = np.array([strip.truth_image[(ph.id, m.point_id)] for m in ms])
        noise = np.array([[m.x, m.y] for m in ms]) - truth
        ideal = model.ideal(truth, theta_nominal)[0] * (true.focal_mm / nominal.focal_mm)  # the same rays
        new_truth = model.observed(ideal, theta_true)[0]
        for m, t, e in zip(ms, new_truth, noise):
            m.x, m.y = float(t[0] + e[0]), float(t[1] + e[1])
            strip.truth_image[(ph.id, m.point_id)] = t
    return true
