"""Automatic tie points: SIFT on a reduced level, RANSAC, LSM at full resolution, chained, thinned.

For the photos of each strip in flight order (``find_tie_points``):

1. *Features*: SIFT (OpenCV, ``opencv-python-headless``) on a reduced level of every photo
   (the finest level whose longer side is at most ``detect_max_px``), inside the film
   format (the fiducial marks and the margin are left out through the photo's interior
   orientation when it has one). OpenCV's precise upscale of the first octave: the default
   one puts every keypoint +0.25 detection-level px off in x and y.
2. *Matching* of every photo with its next and next-but-one neighbour (the windows of
   the strip): nearest neighbours with Lowe's ratio test, then RANSAC on the fundamental
   matrix (the relative orientation without the camera) keeps the consistent matches.
   A pair with too few consistent matches is reported by name (photos out of order, no
   overlap, no texture).
3. *Chaining*: matches sharing a keypoint are joined (union-find) into points; a point
   with two keypoints on one photo is dropped.
4. *Distribution*: on every photo a grid of von Gruber areas (default 3 x 3) takes up to
   ``per_area`` points each, three-ray points first, then the strongest; no photo gets
   more than ``max_per_photo``.
5. *Refinement*: each ray is matched to the point's reference ray (on its middle photo)
   at full resolution by the project's NCC + least-squares matching
   (``core.matching.transfer_point``); rays below ``min_correlation`` are dropped, points
   left with fewer than two rays too. Points whose rays LSM brought within ``merge_px`` of
   each other on a photo (features of other scales or pixels at one place) are merged into
   one; points within ``existing_px`` of a measurement already in the project (a hand
   target, an earlier run) are dropped: a hand measurement wins, and no place counts twice.

``TieRun`` explains itself; ``tie_commands`` adds the points as ordinary tie points whose
measurements are ``source="automatic"`` with their correlation and LSM sigma.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional

import numpy as np

from ..commands import AddMeasurement, Command, Macro
from ..interior import RefinementError, interior_orientation
from ..matching import MatchConfig, transfer_point
from ..model import Measurement, Photo, Project
from .fiducials import AutoError, ProgressCallback
from .images import ImageSource, level_grey, window

log = logging.getLogger(__name__)


@dataclass
class TieConfig:
    """Options of the automatic tie points. Sizes in px of the full-resolution photo unless named."""

    areas: tuple[int, int] = (3, 3)  # von Gruber areas across x (columns), y (rows) of every photo
    per_area: int = 5  # points kept in each area
    max_per_photo: int = 60  # points on any one photo at most
    detect_max_px: int = 2600  # SIFT runs on the finest level whose longer side is at most this
    features_per_photo: int = 6000  # SIFT keypoints kept per photo (strongest)
    ratio: float = 0.8  # Lowe's ratio test
    ransac_threshold_px: float = 1.5  # epipolar distance (px of the detection level)
    parallax_fraction: float = 0.05  # relief parallax allowed about a plane homography (fraction of the photo)
    min_pair_matches: int = 12  # fewer consistent matches: the pair is reported
    neighbours: int = 2  # each photo is matched with this many following photos of its strip
    oversample: int = 3  # candidates refined by LSM per point kept (rejected rays leave the areas filled)
    between_strips: bool = True  # also match every photo with the photos of the next strip (a block)
    cross_strip_partners: int = 3  # ... with this many of them: those a quick match finds overlapping most
    quick_features: int = 800  # strongest features of the quick match
    half_size_px: int = 20  # least-squares matching template (2 h + 1)^2 (synthetic strip: h 12 -> 0.14 px rms, 20 -> 0.10)
    search_detection_px: float = 2.0  # NCC searches this many detection-level px (+ 2 px) around the feature
    min_correlation: float = 0.8  # LSM correlation a ray must reach
    convergence_px: float = 0.01  # LSM stops when the shift update is below this
    lsm_iterations: int = 100  # LSM iterations at most (noisy scans converge slowly, linearly)
    border_mm: float = 3.0  # keep this far inside the film format (with an IO)
    merge_px: float = 0.5  # two automatic points with rays this close on one photo are one point
    existing_px: float = 1.0  # an automatic point with a ray this close to a measurement in the project is dropped


@dataclass
class PairMatches:
    """The consistent matches of two photos at the detection level."""

    photo_a: str
    photo_b: str
    candidates: int  # after the ratio test
    inliers: int  # consistent with the fundamental matrix
    message: str = ""


@dataclass
class TiePoint:
    """One automatic point: its rays (photo id -> x, y px at full resolution) and their matching figures."""

    point_id: str
    reference: str  # photo of the reference ray
    rays: dict[str, tuple[float, float]] = field(default_factory=dict)
    correlation: dict[str, float] = field(default_factory=dict)  # per ray; the reference gets its weakest partner's
    sigma_px: dict[str, float] = field(default_factory=dict)  # per matched ray (the larger of LSM's x, y)

    @property
    def n_rays(self) -> int:
        return len(self.rays)

    @property
    def min_correlation(self) -> float:
        return min(self.correlation.values()) if self.correlation else math.nan


@dataclass
class TieRun:
    """The automatic tie points of one run, with what went wrong where."""

    points: list[TiePoint] = field(default_factory=list)
    pairs: list[PairMatches] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # sentences naming the photo or pair
    features: dict[str, int] = field(default_factory=dict)  # photo -> keypoints detected
    detection_level: dict[str, int] = field(default_factory=dict)
    rejected_rays: int = 0  # rays LSM did not confirm
    candidates: int = 0  # points confirmed by LSM before the final thinning to the density asked
    rejected_why: dict[str, int] = field(default_factory=dict)  # core.matching status -> rays
    merged: int = 0  # points found twice (by other features of one place, other scales) merged into one
    already_measured: int = 0  # points dropped because the project measures a point there already
    cancelled: bool = False
    seconds: dict[str, float] = field(default_factory=dict)  # stage -> wall time

    def per_photo(self) -> dict[str, int]:
        out: dict[str, int] = {p: 0 for p in self.features}
        for t in self.points:
            for pid in t.rays:
                out[pid] = out.get(pid, 0) + 1
        return out

    def three_ray_points(self) -> int:
        return sum(1 for t in self.points if t.n_rays >= 3)

    def brief(self) -> str:
        per = self.per_photo()
        lo = min(per.values()) if per else 0
        hi = max(per.values()) if per else 0
        text = (f"automatic tie points: {len(self.points)} points ({self.three_ray_points()} on three or more "
                f"photos), {lo}-{hi} per photo; of {self.candidates} candidates confirmed by LSM "
                f"({self.rejected_rays} rays rejected)")
        if self.merged or self.already_measured:
            text += (f"; {self.merged} found twice and merged, {self.already_measured} dropped where the project "
                     "measures a point already")
        if self.problems:
            text += "; PROBLEMS: " + "; ".join(self.problems)
        return text + (" -- CANCELLED" if self.cancelled else "")


# -- features ---------------------------------------------------------------------------
def _detection_level(source: ImageSource, cfg: TieConfig) -> int:
    k = 0
    while max(source.level_size(k)) > cfg.detect_max_px and min(source.level_size(k + 1)) >= 64:
        k += 1
    return k


def _film_mask(project: Project, photo: Photo, shape: tuple[int, int], level: int, cfg: TieConfig) -> np.ndarray:
    """Where features may be taken on the level-``level`` image: inside the format, off the marks."""
    h, w = shape
    mask = np.zeros((h, w), np.uint8)
    cam = project.cameras.get(photo.camera_id)
    io = None
    if cam is not None and cam.fiducials_mm and len(photo.fiducials()) >= 3:
        try:
            io = interior_orientation(cam, photo, project.settings.io_model)
        except RefinementError:
            io = None
    if io is not None and cam.format_mm:
        s = 2 ** level
        half = np.array(cam.format_mm, float) / 2 - cfg.border_mm
        pp = np.array(cam.principal_point_mm, float)
        corners = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]]) * half + pp
        px = io.inverse(corners) / s - 0.5  # level pixel indices (OpenCV: integer = centre)
        import cv2

        cv2.fillConvexPoly(mask, np.round(px).astype(np.int32), 255)
    else:
        b = max(2, int(0.02 * min(h, w)))
        mask[b:h - b, b:w - b] = 255
    return mask


def _detect(image: np.ndarray, mask: np.ndarray, cfg: TieConfig):
    import cv2

    img8 = np.clip(image, 0, 255).astype(np.uint8)
    # the precise upscale: SIFT's first octave doubles the image, and OpenCV's default doubling (bilinear, not
    # centred) puts every keypoint +0.25 px off in x and y -- a bias all rays of a point share
    sift = cv2.SIFT_create(nfeatures=cfg.features_per_photo, enable_precise_upscale=True)
    kps, desc = sift.detectAndCompute(img8, mask)
    if desc is None or len(kps) == 0:
        return np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0)
    xy = np.array([k.pt for k in kps], dtype=np.float64)
    resp = np.array([k.response for k in kps], dtype=np.float64)
    return xy, desc, resp


def detection_to_full(xy: np.ndarray, level: int) -> np.ndarray:
    """OpenCV keypoint positions on level ``level`` (pixel centre at integers) as level-0 image coordinates
    of ``core.model`` (pixel centre at half-integers; a level-k pixel covers 2^k level-0 pixels)."""
    return (np.asarray(xy, dtype=np.float64) + 0.5) * 2 ** level


def _match_pair(da, db, xa, xb, cfg: TieConfig) -> tuple[np.ndarray, int, Optional[np.ndarray]]:
    """Index pairs (n, 2) of matches consistent with the fundamental matrix, the candidates' count, and the
    plane homography a -> b (detection-level coordinates) or None."""
    import cv2

    if len(da) < 8 or len(db) < 8:
        return np.zeros((0, 2), int), 0, None
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    knn = matcher.knnMatch(da, db, k=2)
    cand = [(m.queryIdx, m.trainIdx) for pair in knn if len(pair) == 2
            for m, n in [pair] if m.distance < cfg.ratio * n.distance]
    # one keypoint of b for one of a (keep the first, the list is in a's order)
    seen: set[int] = set()
    uniq = []
    for i, j in cand:
        if j not in seen:
            seen.add(j)
            uniq.append((i, j))
    if len(uniq) < 8:
        return np.zeros((0, 2), int), len(uniq), None
    idx = np.array(uniq)
    F, inl = cv2.findFundamentalMat(xa[idx[:, 0]], xb[idx[:, 1]], cv2.FM_RANSAC, cfg.ransac_threshold_px, 0.999,
                                    5000)
    if F is None or inl is None:
        return np.zeros((0, 2), int), len(uniq), None
    idx = idx[inl.ravel().astype(bool)]
    H = None
    if len(idx) >= 8:
        # the epipolar line does not bound the parallax: a repeated texture (crop rows along the base)
        # matches anywhere along it. Near-vertical photos of terrain are a plane homography up to the relief
        # parallax, so matches farther than parallax_fraction of the photo from a robust homography go.
        span = float(max(np.ptp(xa, axis=0).max(), np.ptp(xb, axis=0).max()))
        H, hin = cv2.findHomography(xa[idx[:, 0]], xb[idx[:, 1]], cv2.RANSAC, cfg.parallax_fraction * span)
        if H is not None and hin is not None:
            idx = idx[hin.ravel().astype(bool)]
    return idx, len(uniq), H


def _local_affine(H: Optional[np.ndarray], xy: np.ndarray) -> np.ndarray:
    """The 2 x 2 Jacobian of the homography ``H`` at ``xy`` (identity without one)."""
    if H is None:
        return np.eye(2)
    p = np.array([xy[0], xy[1], 1.0])
    w = H[2] @ p
    u = H[:2] @ p
    return (H[:2, :2] * w - np.outer(u, H[2, :2])) / (w * w)


_QUARTER = np.array([[0.0, 1.0], [-1.0, 0.0]])  # linear part of np.rot90 on (x, y-down) coordinates


def _turn(xy: tuple[float, float], width: int) -> tuple[float, float]:
    """A point of an array ``width`` wide, after np.rot90 (one quarter turn counter-clockwise)."""
    return xy[1], width - xy[0]


def _unturn(xy: tuple[float, float], width: int) -> tuple[float, float]:
    """The inverse of ``_turn`` (``width``: the array's width before the turn)."""
    return width - xy[1], xy[0]


def _transfer_turned(win_ref, xy_ref, off_ref, win, xy_start, off, A: np.ndarray, cfg: MatchConfig):
    """NCC + LSM of a ray whose photo may be turned against the reference (photos of a neighbouring
    strip flown the other way): the window is turned by the quarter turns that bring the pair's local
    affine ``A`` nearest the identity, matched there, and the result turned back."""
    k = min(range(4), key=lambda q: float(np.abs(np.linalg.matrix_power(_QUARTER, q) @ A - np.eye(2)).sum()))
    if k == 0:
        return transfer_point(win_ref, xy_ref, win, xy_start, cfg, offset_from=off_ref, offset_to=off)
    local = (xy_start[0] - off[0], xy_start[1] - off[1])
    arr = win
    widths = []
    for _ in range(k):
        widths.append(arr.shape[1])
        local = _turn(local, arr.shape[1])
        arr = np.rot90(arr)
    res = transfer_point(win_ref, xy_ref, np.ascontiguousarray(arr), local, cfg, offset_from=off_ref)
    if math.isfinite(res.x):
        back = (res.x, res.y)
        for w in reversed(widths):
            back = _unturn(back, w)
        res.x, res.y = back[0] + off[0], back[1] + off[1]
        if k % 2:
            res.sigma_x_px, res.sigma_y_px = res.sigma_y_px, res.sigma_x_px
    return res


def rotation_features(source: ImageSource, max_px: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """SIFT features (level-0 positions, descriptors) of a reduced level whose longer side is at most
    ``max_px``: enough to tell how two overlapping scans are turned (``relative_quarter_turns``)."""
    k = 0
    while max(source.level_size(k)) > max_px and min(source.level_size(k + 1)) >= 64:
        k += 1
    img = level_grey(source, k)
    xy, desc, _ = _detect(img, np.full(img.shape, 255, np.uint8), TieConfig(features_per_photo=2000))
    return detection_to_full(xy, k), desc


def relative_quarter_turns(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray],
                           min_inliers: int = 15, tolerance_deg: float = 20.0) -> Optional[int]:
    """The quarter turns (counter-clockwise, as ``np.rot90``) between the scans of two overlapping photos,
    from their ``rotation_features`` (a similarity by RANSAC); None when the matches do not tell (too few,
    or a rotation more than ``tolerance_deg`` from a quarter turn)."""
    import cv2

    (xa, da), (xb, db) = a, b
    if len(da) < min_inliers or len(db) < min_inliers:
        return None
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    ratio = TieConfig.ratio
    pairs = [(m.queryIdx, m.trainIdx) for mn in knn if len(mn) == 2 for m, n in [mn] if m.distance < ratio * n.distance]
    if len(pairs) < min_inliers:
        return None
    idx = np.array(pairs)
    span = float(max(np.ptp(xa, axis=0).max(), np.ptp(xb, axis=0).max()))
    M, inl = cv2.estimateAffinePartial2D(xa[idx[:, 0]], xb[idx[:, 1]], method=cv2.RANSAC,
                                         ransacReprojThreshold=0.01 * span)
    if M is None or inl is None or int(inl.sum()) < min_inliers:
        return None
    # np.rot90 maps (x, y-down) to (y, W - x): linear part [[0, 1], [-1, 0]], an angle of -90 deg here
    angle = -math.degrees(math.atan2(M[1, 0], M[0, 0]))
    q = int(round(angle / 90.0))
    if abs(angle - 90.0 * q) > tolerance_deg:
        return None
    return q % 4


class _UnionFind:
    def __init__(self) -> None:
        self.parent: dict = {}

    def find(self, a):
        p = self.parent.setdefault(a, a)
        while p != self.parent[p]:
            self.parent[p] = self.parent[self.parent[p]]
            p = self.parent[p]
        self.parent[a] = p
        return p

    def union(self, a, b):
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[rb] = ra


def _select(rays: list[dict[str, tuple[float, float]]], priority: list[float], sizes: dict[str, tuple[int, int]],
            areas: tuple[int, int], per_area: int, max_per_photo: int) -> list[int]:
    """Points kept by von Gruber areas: on every photo and area up to ``per_area``, no photo above
    ``max_per_photo``; more rays first, then higher ``priority``. ``rays``: per point, photo -> (x, y) px
    at full resolution. Returns the indices kept, in the order of preference."""
    order = sorted(range(len(rays)), key=lambda t: (-len(rays[t]), -priority[t]))
    nx, ny = areas
    count_area: dict[tuple[str, int, int], int] = {}
    count_photo: dict[str, int] = {}
    chosen = []
    for t in order:
        tr = rays[t]
        if any(count_photo.get(p, 0) >= max_per_photo for p in tr):
            continue
        cells = []
        for p, (x, y) in tr.items():
            w, h = sizes[p]
            cells.append((p, min(nx - 1, max(0, int(x / w * nx))), min(ny - 1, max(0, int(y / h * ny)))))
        if all(count_area.get(c, 0) >= per_area for c in cells):
            continue
        chosen.append(t)
        for c in cells:
            count_area[c] = count_area.get(c, 0) + 1
        for p in tr:
            count_photo[p] = count_photo.get(p, 0) + 1
    return chosen


def _near_pairs(rays: list[tuple[str, float, float]], tol_px: float):
    """Index pairs (i, j) of ``rays`` (photo, x, y) on one photo within ``tol_px`` of each other."""
    grid: dict[tuple[str, int, int], list[int]] = {}
    for i, (p, x, y) in enumerate(rays):
        grid.setdefault((p, int(math.floor(x / tol_px)), int(math.floor(y / tol_px))), []).append(i)
    for i, (p, x, y) in enumerate(rays):
        cx, cy = int(math.floor(x / tol_px)), int(math.floor(y / tol_px))
        for gx in (cx - 1, cx, cx + 1):
            for gy in (cy - 1, cy, cy + 1):
                for j in grid.get((p, gx, gy), ()):
                    if j > i and math.hypot(rays[j][1] - x, rays[j][2] - y) <= tol_px:
                        yield i, j


def merge_duplicate_points(points: list[TiePoint], tol_px: float) -> list[TiePoint]:
    """Points with rays within ``tol_px`` of each other on a photo joined into one (the first's id and
    reference); where several give a ray on one photo, the best-correlated ray is kept."""
    rays = [(p, x, y) for t in points for p, (x, y) in t.rays.items()]
    owner = [k for k, t in enumerate(points) for _ in t.rays]
    uf = _UnionFind()
    for k in range(len(points)):
        uf.find(k)
    for i, j in _near_pairs(rays, tol_px):
        uf.union(owner[i], owner[j])
    groups: dict[int, list[int]] = {}
    for k in range(len(points)):
        groups.setdefault(uf.find(k), []).append(k)
    out = []
    for members in sorted(groups.values(), key=min):
        members.sort()
        first = points[members[0]]
        if len(members) == 1:
            out.append(first)
            continue
        merged = TiePoint(first.point_id, first.reference)
        for k in members:
            t = points[k]
            for p, xy in t.rays.items():
                c = t.correlation.get(p, math.nan)
                if p not in merged.rays or c > merged.correlation.get(p, -math.inf):
                    merged.rays[p] = xy
                    merged.correlation[p] = c
                    if p in t.sigma_px:
                        merged.sigma_px[p] = t.sigma_px[p]
                    else:
                        merged.sigma_px.pop(p, None)
        out.append(merged)
    return out


def _drop_measured(project: Project, points: list[TiePoint], tol_px: float) -> list[TiePoint]:
    """The points none of whose rays lies within ``tol_px`` of a measurement (px) already in the project."""
    old = [(ph.id, m.x, m.y) for ph in project.photos for m in ph.measurements
           if m.unit == "px" and m.kind != "fiducial"]
    if not old:
        return points
    rays = old + [(p, x, y) for t in points for p, (x, y) in t.rays.items()]
    owner = [None] * len(old) + [k for k, t in enumerate(points) for _ in t.rays]
    taken = {owner[j] if owner[j] is not None else owner[i] for i, j in _near_pairs(rays, tol_px)
             if (owner[i] is None) != (owner[j] is None)}
    return [t for k, t in enumerate(points) if k not in taken]


def _new_ids(project: Project, n: int, prefix: str = "A") -> list[str]:
    used = set(project.points) | {m.point_id for _, m in project.iter_measurements()}
    out, k = [], 1
    while len(out) < n:
        pid = f"{prefix}{k:05d}"
        if pid not in used:
            out.append(pid)
        k += 1
    return out


def find_tie_points(project: Project, images: Callable[[Photo], ImageSource], config: TieConfig | None = None,
                    photo_ids: Optional[Iterable[str]] = None, progress: Optional[ProgressCallback] = None,
                    cancelled: Optional[Callable[[], bool]] = None) -> TieRun:
    """Automatic tie points along every strip (see the module docstring); nothing is changed in ``project``."""
    cfg = config or TieConfig()
    run = TieRun()
    wanted = set(photo_ids) if photo_ids is not None else None
    strips = [[p for p in s if wanted is None or p.id in wanted] for s in project.strips()]
    strips = [s for s in strips if s]
    if sum(len(s) for s in strips) < 2:
        raise AutoError("automatic tie points need at least two photos")
    photos = [p for s in strips for p in s]
    steps = len(photos) * 2
    done = 0

    def tick(what):
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, steps, what)
        return cancelled is not None and cancelled()

    t0 = time.perf_counter()
    feats, sizes, levels, sources = {}, {}, {}, {}
    for p in photos:
        if tick(f"features of {p.id}"):
            run.cancelled = True
            return run
        if not p.image:
            run.problems.append(f"photo {p.id}: no image file")
            continue
        try:
            src = images(p)
        except (OSError, ValueError) as exc:
            run.problems.append(f"photo {p.id}: {exc}")
            continue
        k = _detection_level(src, cfg)
        img = level_grey(src, k)
        xy, desc, resp = _detect(img, _film_mask(project, p, img.shape, k, cfg), cfg)
        if len(xy) < cfg.min_pair_matches:
            run.problems.append(f"photo {p.id}: only {len(xy)} features (a photo without texture?)")
        # SIFT gives a keypoint with two dominant orientations twice, at the same place: one feature for the
        # chaining (else one point becomes two, with the same rays and twice the weight)
        _, first, same = np.unique(xy, axis=0, return_index=True, return_inverse=True)
        feats[p.id] = (detection_to_full(xy, 0), desc, resp, first[same.ravel()])  # level-k coordinates
        sizes[p.id] = src.level_size(0)
        levels[p.id] = k
        sources[p.id] = src
        run.features[p.id] = len(xy)
        run.detection_level[p.id] = k
    run.seconds["features"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    uf = _UnionFind()
    homographies: dict[tuple[str, str], np.ndarray] = {}

    def link(a: str, b: str, required: bool) -> None:
        """Match photos a and b; join their consistent matches. ``required``: a missing overlap is a problem."""
        fa, fb = feats[a], feats[b]
        idx, n_cand, H = _match_pair(fa[1], fb[1], fa[0], fb[0], cfg)
        pm = PairMatches(a, b, n_cand, len(idx))
        if len(idx) < cfg.min_pair_matches:
            pm.message = (f"photos {a} and {b}: only {len(idx)} matches consistent with a relative "
                          "orientation" + (" (photos out of order, no overlap, or no texture?)" if required else ""))
            if required:
                run.problems.append(pm.message)
        else:
            for ia, ib in idx:
                uf.union((a, int(fa[3][ia])), (b, int(fb[3][ib])))
            if H is not None and levels[a] == levels[b]:
                homographies[(a, b)] = H
                homographies[(b, a)] = np.linalg.inv(H)
        run.pairs.append(pm)

    for strip in strips:
        ids = [p.id for p in strip if p.id in feats]
        for i, a in enumerate(ids):
            for b in ids[i + 1:i + 1 + cfg.neighbours]:
                link(a, b, required=b == ids[i + 1])
    if cfg.between_strips:
        for s0, s1 in zip(strips, strips[1:]):
            for pa in s0:
                others = [pb.id for pb in s1 if pb.id in feats]
                if pa.id not in feats or not others:
                    continue
                if len(others) > cfg.cross_strip_partners:
                    # which photos of the next strip overlap this one: a quick match of the strongest features
                    def quick(b, a=pa.id):
                        fa, fb = feats[a], feats[b]
                        ia = np.argsort(-fa[2])[:cfg.quick_features]
                        ib = np.argsort(-fb[2])[:cfg.quick_features]
                        return len(_match_pair(fa[1][ia], fb[1][ib], fa[0][ia], fb[0][ib], cfg)[0])

                    others = sorted(others, key=quick, reverse=True)[:cfg.cross_strip_partners]
                for b in others:
                    link(pa.id, b, required=False)
    groups: dict = {}
    for node in list(uf.parent):
        groups.setdefault(uf.find(node), []).append(node)
    tracks, strength = [], []
    for nodes in groups.values():
        tr: dict[str, int] = {}
        ok = True
        for pid, k in nodes:
            if pid in tr:
                ok = False
                break
            tr[pid] = k
        if ok and len(tr) >= 2:
            tracks.append(tr)
            strength.append(float(np.mean([feats[p][2][k] for p, k in tr.items()])))
    # candidates: ``oversample`` times the density asked, so that the areas stay filled after LSM rejects rays
    coarse_rays = [{p: tuple(feats[p][0][k] * 2 ** levels[p]) for p, k in tr.items()} for tr in tracks]
    chosen = _select(coarse_rays, strength, sizes, cfg.areas, cfg.per_area * cfg.oversample,
                     cfg.max_per_photo * cfg.oversample)
    run.seconds["matching"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    order = {p.id: i for i, p in enumerate(photos)}
    ids = _new_ids(project, len(chosen))
    mcfg = MatchConfig(half_size_px=cfg.half_size_px, min_correlation=cfg.min_correlation,
                       convergence_px=cfg.convergence_px, max_iterations=cfg.lsm_iterations)
    for n, t in enumerate(chosen):
        if n % 50 == 0 and progress is not None:
            progress(len(photos) + int(len(photos) * n / max(1, len(chosen))), steps, "least-squares matching")
        if cancelled is not None and cancelled():
            run.cancelled = True
            break
        tr = tracks[t]
        pids = sorted(tr, key=order.get)
        ref = pids[len(pids) // 2]
        full = {p: feats[p][0][k] * 2 ** levels[p] for p, k in tr.items()}
        rx, ry = full[ref]
        # the template covers the feature's neighbourhood: at least 3 detection-level pixels each side
        h = mcfg.half_size_px = max(cfg.half_size_px, 3 * 2 ** levels[ref])
        reach = h + 2 ** levels[ref] + 8
        win_ref, off_ref = window(sources[ref], rx - reach, ry - reach, rx + reach + 1, ry + reach + 1)
        pt = TiePoint(ids[n], ref, {ref: (float(rx), float(ry))})
        for p in pids:
            if p == ref:
                continue
            sx, sy = full[p]
            # the feature's position is known to a detection-level pixel or two
            mcfg.search_radius_px = int(math.ceil(cfg.search_detection_px * 2 ** levels[p])) + 2
            r2 = h + mcfg.search_radius_px + 8
            win, off = window(sources[p], sx - r2, sy - r2, sx + r2 + 1, sy + r2 + 1)
            A = _local_affine(homographies.get((ref, p)), feats[ref][0][tr[ref]])
            res = _transfer_turned(win_ref, (rx, ry), off_ref, win, (sx, sy), off, A, mcfg)
            if res.ok and math.isfinite(res.x):
                pt.rays[p] = (float(res.x), float(res.y))
                pt.correlation[p] = float(res.correlation)
                pt.sigma_px[p] = float(max(res.sigma_x_px, res.sigma_y_px))
            else:
                run.rejected_rays += 1
                run.rejected_why[res.status] = run.rejected_why.get(res.status, 0) + 1
                log.debug("ray %s -> %s at (%.1f, %.1f): %s (%s)", ref, p, sx, sy, res.status, res.message)
        if pt.n_rays >= 2:
            pt.correlation[ref] = min(pt.correlation.values())
            run.points.append(pt)
    # one place is one point: features of other scales or of a neighbouring pixel that LSM brought onto
    # one place, and places the project measures already (a hand target, an earlier automatic run)
    n_before = len(run.points)
    run.points = merge_duplicate_points(run.points, cfg.merge_px)
    run.merged = n_before - len(run.points)
    n_before = len(run.points)
    run.points = _drop_measured(project, run.points, cfg.existing_px)
    run.already_measured = n_before - len(run.points)
    # the density asked, now with the refined rays: more rays first, then the weakest ray's correlation
    keep = _select([t.rays for t in run.points], [t.min_correlation for t in run.points], sizes, cfg.areas,
                   cfg.per_area, cfg.max_per_photo)
    run.candidates = len(run.points)
    run.points = [run.points[i] for i in sorted(keep)]
    # renumber the kept points without gaps
    for pt, pid in zip(run.points, _new_ids(project, len(run.points))):
        pt.point_id = pid
    run.seconds["lsm"] = time.perf_counter() - t0
    if progress is not None:
        progress(steps, steps, "tie points done")
    log.info("%s", run.brief())
    return run


def tie_commands(project: Project, run: TieRun) -> Optional[Command]:
    """One undoable step adding the automatic points (kind "tie", source "automatic")."""
    cmds: list[Command] = []
    for pt in run.points:
        for pid, (x, y) in pt.rays.items():
            sig = pt.sigma_px.get(pid)
            cmds.append(AddMeasurement(pid, Measurement(
                pt.point_id, x, y, "px", kind="tie", source="automatic",
                correlation=float(np.clip(pt.correlation[pid], -1, 1)),
                match_sigma_px=sig if sig is not None and math.isfinite(sig) and sig > 0 else None)))
    if not cmds:
        return None
    return Macro(cmds, f"{len(run.points)} automatic tie points")
