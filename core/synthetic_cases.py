"""Test cases built on ``core.synthetic``: the situations of real jobs, with known truth.

``dense_strip``: a strip with many automatic tie points (a digital strip, ~300 points a photo);
``control_blunder``: one control coordinate off by a given amount;
``broken_strip``: a strip whose photos ``i-1, i, i+1`` share no point (a triplet loses its triple
overlap, as after a strong tilt), by removing the images that make the triple overlap.
All start from ``make_strip`` and change the document only through its public types.
"""
from __future__ import annotations

import numpy as np

from .geometry import project as project_points
from .model import GroundPoint, Measurement
from .synthetic import SyntheticStrip, make_strip


def add_tie_points(strip: SyntheticStrip, per_photo: int = 300, seed: int = 0, noise_um: float = 2.0,
                   margin_mm: float = 8.0) -> int:
    """Add about ``per_photo`` random tie points a photo (N(0, noise_um) image noise), on the terrain,
    seen by every photo whose format holds them. Returns the number of points added."""
    rng = np.random.default_rng(seed)
    proj = strip.project
    cam = strip.camera
    focal = cam.focal_mm
    half = cam.format_mm[0] / 2 - margin_mm
    photos = proj.photos
    C = np.array([[strip.truth_eo[p.id].X0, strip.truth_eo[p.id].Y0, strip.truth_eo[p.id].Z0] for p in photos])
    A = np.radians([[strip.truth_eo[p.id].omega_deg, strip.truth_eo[p.id].phi_deg, strip.truth_eo[p.id].kappa_deg]
                    for p in photos])
    footprint = 2 * half * 1e-3 * strip.scale
    # points uniformly over the union of the footprints: per photo, around its nadir
    n_total = int(per_photo * len(photos) * 0.4)  # a point is seen on ~2.5 photos at 60 % overlap
    nadir = C[np.random.default_rng(seed + 1).integers(0, len(photos), n_total), :2]
    XY = nadir + rng.uniform(-0.5, 0.5, (n_total, 2)) * footprint
    Z = strip.terrain.height(XY[:, 0], XY[:, 1])
    pts = np.column_stack([XY, Z])
    added = 0
    fid_pp = np.asarray(cam.principal_point_mm)
    for j, ph in enumerate(photos):
        xy = project_points(pts, np.broadcast_to(C[j], pts.shape), np.broadcast_to(A[j], pts.shape), focal)
        seen = (np.abs(xy[:, 0]) <= half) & (np.abs(xy[:, 1]) <= half)
        noisy = xy[seen] + rng.normal(0.0, noise_um * 1e-3, (int(seen.sum()), 2))
        for i, m in zip(np.flatnonzero(seen), noisy):
            meas = strip.fiducial_mm_to_image(ph.id, (m + fid_pp)[None])[0]
            ph.measurements.append(Measurement(f"t{i:05d}", float(meas[0]), float(meas[1]),
                                               unit="px" if ph.id in strip.scan_affine else "mm", kind="tie"))
    for i in range(n_total):
        q = f"t{i:05d}"
        proj.points[q] = GroundPoint(id=q, role="tie")
        strip.truth_points[q] = pts[i].copy()
        added += 1
    # points seen on fewer than two photos are no tie points: drop them
    seen_count: dict[str, int] = {}
    for ph in photos:
        for m in ph.measurements:
            seen_count[m.point_id] = seen_count.get(m.point_id, 0) + 1
    for ph in photos:
        ph.measurements = [m for m in ph.measurements if seen_count.get(m.point_id, 0) >= 2 or m.kind == "fiducial"]
    for q in [q for q in list(proj.points) if q.startswith("t") and seen_count.get(q, 0) < 2]:
        del proj.points[q]
        strip.truth_points.pop(q, None)
        added -= 1
    return added


def dense_strip(n_photos: int = 10, per_photo: int = 300, noise_um: float = 2.0, seed: int = 31) -> SyntheticStrip:
    """A strip with the paper's columns plus about ``per_photo`` automatic tie points a photo, all
    measured with N(0, noise_um) noise (fiducial-frame mm)."""
    s = make_strip(n_photos, seed=seed, image_sigma_um=noise_um)
    add_tie_points(s, per_photo=per_photo, seed=seed, noise_um=noise_um)
    return s


def set_image_sigma(strip: SyntheticStrip, sigma_um: float, control_factor: float | None = None) -> None:
    """The a-priori image sigma of the project (every measurement takes the project's); with
    ``control_factor`` the control sigmas are multiplied by it too (all a-priori sigmas scaled)."""
    strip.project.settings.image_sigma_um = sigma_um
    for ph in strip.project.photos:
        for m in ph.measurements:
            m.sigma_um = None
    if control_factor is not None:
        for g in strip.project.points.values():
            if g.role in ("control", "horizontal", "vertical") and g.sigma_m is not None:
                g.sigma_m = tuple(None if s is None else s * control_factor for s in g.sigma_m)


def control_blunder(n_photos: int = 10, seed: int = 22, axis: str = "Z", size_m: float = 1000.0,
                    which: int = 0) -> tuple[SyntheticStrip, str]:
    """A strip (control at both ends) whose ``which``-th control point has ``size_m`` added to one
    coordinate (``axis`` X, Y or Z). Returns the strip and the id of the point."""
    s = make_strip(n_photos, seed=seed)
    ctrl = sorted(q for q, g in s.project.points.items() if g.role == "control")
    q = ctrl[which]
    g = s.project.points[q]
    setattr(g, axis, getattr(g, axis) + size_m)
    return s, q


def broken_strip(n_photos: int = 10, seed: int = 25, at: int = 4, per_photo: int = 40) -> tuple[SyntheticStrip, list[str]]:
    """A strip (columns plus ~``per_photo`` ties a photo, control at both ends) whose photos ``at-1, at,
    at+1`` (flight order) share no point: the images of the points seen on all three are removed from
    the middle photo (as if it were tilted away from them). Returns the strip and the three photo ids."""
    s = dense_strip(n_photos, per_photo=per_photo, noise_um=5.0, seed=seed)
    photos = sorted(s.project.photos, key=lambda p: (p.strip, p.position))
    a, b, c = photos[at - 1], photos[at], photos[at + 1]
    on = [{m.point_id for m in p.measurements if m.kind != "fiducial"} for p in (a, b, c)]
    triple = on[0] & on[1] & on[2]
    b.measurements = [m for m in b.measurements if m.point_id not in triple]
    return s, [a.id, b.id, c.id]
