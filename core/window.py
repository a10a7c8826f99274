"""Relative orientation of k consecutive photos at once: pairs (k = 2), Mikhail's
triplets (k = 3) and the quadruplets he proposes (k = 4), one engine, batched
over every window of a strip.

Datum (the paper's, generalised): the reference photo ``f`` (the first of a pair,
the middle of a triplet, the second of a quadruplet) is fixed:
``omega = phi = kappa = Y0 = Z0 = 0`` and ``X0 = f``; the other base photo (the
second of a pair, the first of a triplet or quadruplet) has ``X0`` fixed (1 for a
pair, 0 otherwise); every other photo has all six elements free. Unknowns:
5 + 6 (k - 2) -- 5 for a pair, 11 for a triplet, 17 for a quadruplet. The base
is thereby one model unit and the model axes are those of the reference photo.

Photo axes need not be along the flight: each window's image coordinates are
first turned in their plane by a multiple of 90 deg so that the flight runs
within 45 deg of +x (the direction is found from the image motion of the common
points), which keeps the X0 = 1 datum well-posed for kappa anywhere in 360 deg;
the turn is undone in the results (for photos flown along +x nothing changes).

The solution is rigorous least squares over all collinearity equations of the
window (``core.geometry``), the model coordinates of the points eliminated from
the normal equations (the reduced system is the 11 x 11 of the paper for a
triplet), Gauss-Newton iterations to convergence; initial model coordinates come
from the paper's intersection formula (x-parallax in the X-Z plane). The start:
every (k-1)-th window of a strip from level flight (equal heights, kappa from the
image motion); the windows between, once their two neighbours have converged,
from those neighbours' solutions (they hold all of its photos; joined by their
common photo and points): their first step is then ~2e-4 instead of ~0.1, and
they converge in two iterations instead of three or four. Every window gets
sigma0, residuals, redundancy numbers, standardised residuals and iterative data
snooping.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .errors import TripletError
from .batched import SUBSET_SHARE, cholesky3_components, concatenated_ranges, inverse_3x3_symmetric, skew
from .geometry import angles_from_matrix, collinearity_components, collinearity_jacobian, rotation_matrix
from .observations import ImageObservations
from .reliability import (INSEPARABLE_RHO, R_UNCHECKED, above_upper_bound, critical_value, global_test,
                          minimal_detectable_blunder, robust_sigma0, round_test, standardised_residuals, t_critical_value,
                          tau_critical_value)

log = logging.getLogger(__name__)

WINDOW_NAMES = {2: "pair", 3: "triplet", 4: "quadruplet"}


def window_label(photo_ids) -> str:
    """A window's photos in messages and reports: '1-01, 1-02, 1-03' (ids hold hyphens, so no hyphen join)."""
    return ", ".join(str(i) for i in photo_ids)
PARAMETER_NAMES = ("X0", "Y0", "Z0", "omega", "phi", "kappa")


def reference_photo(k: int) -> int:
    """Slot of the fixed photo: the first of a pair, otherwise the second."""
    return 0 if k == 2 else 1


def datum_mask(k: int) -> np.ndarray:
    """(k, 6) True where an element is fixed by the datum (X0 Y0 Z0 omega phi kappa)."""
    f = reference_photo(k)
    fixed = np.zeros((k, 6), bool)
    fixed[f, :] = True
    other = 1 if f == 0 else 0
    fixed[other, 0] = True
    return fixed


@dataclass
class WindowConfig:
    """How windows are oriented. Defaults follow the paper and the project settings."""

    k: int = 3  # photos per window
    max_iterations: int = 30  # Gauss-Newton steps of a window, the one that confirms its convergence included
    tolerance: float = 1e-10  # converged when the largest correction (model units / rad) < 1000 x this
    snooping: bool = True  # Baarda data snooping, iterative
    alpha: float = 0.001  # significance level of data snooping
    min_points_per_photo: int = 4  # below this a photo cannot be oriented in its window
    min_points_after_rejection: int = 5  # data snooping never leaves a photo of a window with fewer points
    max_snooping_rounds: int = 30  # rounds of data snooping (each re-solves only the windows it changed)
    test: str = "w"  # "w": Baarda's w-test (a-priori sigma); "tau": Pope's tau-test (each window's sigma0);
    #                  "auto": every round, in every window, tau (with the windows' robust sigma0) while its v'Pv
    #                  and the others' are above the upper bounds of their global tests, else w (window_tests)
    global_alpha: float = 0.05  # significance level of the windows' global tests ("auto")
    max_rejected_fraction: float = 0.05  # data snooping removes at most this share of the image points
    model_covariances: bool = False  # also every model's covariance in its inner datum (the model adjustment's
    #                                  weights: core.window.inner_datum_covariances), from the final solution


@dataclass
class WindowBatch:
    """All windows of one strip, flattened for vectorised work (internal)."""

    k: int
    photos: np.ndarray  # (W, k) photo indices (into obs.photo_ids)
    obs_index: np.ndarray  # (n,) index into the ImageObservations
    win: np.ndarray  # (n,) window of each observation
    slot: np.ndarray  # (n,) slot (0..k-1) of the photo in its window
    pt: np.ndarray  # (n,) point-in-window index (0..P-1), points sorted by window
    pt_window: np.ndarray  # (P,) window of each point-in-window
    pt_global: np.ndarray  # (P,) index into obs.point_ids
    xy: np.ndarray  # (n, 2) photo coordinates rotated so that the flight runs along +x (mm)
    sigma: np.ndarray  # (n,) mm
    focal: np.ndarray  # (n,) mm
    theta: np.ndarray  # (W,) the in-plane rotation applied to the image coordinates (rad)
    psi: np.ndarray  # (W,) the flight direction left in the turned axes (|psi| <= 45 deg), for the start
    use: np.ndarray  # (n,) bool: taking part (active and not rejected)


@dataclass
class WindowSolution:
    """The relative orientation of one window, in its model system (base = 1)."""

    index: int
    photo_ids: list[str]
    kind: str  # "pair" | "triplet" | "quadruplet"
    converged: bool
    iterations: int
    sigma0: float
    redundancy: int
    eo: np.ndarray  # (k, 6) X0 Y0 Z0 (model units) omega phi kappa (rad), true photo axes
    point_ids: list[str]
    points: np.ndarray  # (P, 3) model coordinates
    point_rays: np.ndarray  # (P,) number of photos of the window seeing the point
    counts: list[dict]  # the paper's count table: per photo unknowns, images, equations
    message: str = ""
    rejected: list[tuple[str, str, str, float]] = field(default_factory=list)  # photo, point, axis, w
    model_turn_deg: float = 0.0  # model axes = the reference photo's axes turned by this about z (k x 90 deg)

    @property
    def ok(self) -> bool:
        return self.converged and np.isfinite(self.sigma0)

    def count_table(self) -> str:
        """The paper's table (photo, unknowns, images, observation equations) for the actual data."""
        lines = [f"{'Photo':<12s}{'Unknowns':>9s}{'Images':>8s}{'Equations':>11s}"]
        for c in self.counts:
            lines.append(f"{c['photo']:<12s}{c['unknowns']:>9d}{c['images']:>8d}{c['equations']:>11d}")
        tu = sum(c["unknowns"] for c in self.counts)
        ti = sum(c["images"] for c in self.counts)
        lines.append(f"{'Total':<12s}{tu:>9d}{ti:>8d}{2 * ti:>11d}")
        lines.append(f"model points {len(self.point_ids)} (3 unknowns each, eliminated), redundancy {self.redundancy}")
        return "\n".join(lines)


@dataclass
class WindowArrays:
    """Every window's solution as arrays, for the stages that join the windows (``WindowRun.windows`` holds the
    same values window by window): photos and points as indices of the observations' ``photo_ids`` and
    ``point_ids`` (the names: ``photo_ids[i]``)."""

    photo_ids: list[str]  # the observations' (ImageObservations.photo_ids)
    point_ids: list[str]  # the observations' (sorted: ``collect``)
    photos: np.ndarray  # (W, k) photo indices of every window
    eo: np.ndarray  # (W, k, 6) as WindowSolution.eo
    point_start: np.ndarray  # (W + 1,) window w's model points are rows point_start[w]:point_start[w + 1]
    point_index: np.ndarray  # (Pt,) point index of every window's model point, by window (WindowSolution.point_ids)
    points: np.ndarray  # (Pt, 3) their model coordinates (WindowSolution.points)
    point_rays: np.ndarray  # (Pt,) (WindowSolution.point_rays)

    def rows(self, windows: np.ndarray) -> np.ndarray:
        """The model-point rows of ``windows`` (indices, in that order)."""
        windows = np.asarray(windows)
        return concatenated_ranges(self.point_start[windows], np.diff(self.point_start)[windows])[0]


@dataclass
class WindowRun:
    """The outcome of orienting all windows of one strip."""

    k: int
    windows: list[WindowSolution]
    # per observation of the batch (aligned with batch.obs_index):
    obs_index: np.ndarray
    win: np.ndarray
    v_mm: np.ndarray  # (n, 2) residuals (observed - computed), in the true photo axes
    r: np.ndarray  # (n, 2) redundancy numbers
    w: np.ndarray  # (n, 2) standardised residuals
    mdb_mm: np.ndarray  # (n, 2)
    rejected: np.ndarray  # (n,) bool: rejected by data snooping in this window
    rejected_axis: np.ndarray  # (n,) 0 = x, 1 = y (photo axes) of a rejected observation
    inactive: np.ndarray  # (n,) bool: switched off by the operator
    seconds: float
    r_flight: np.ndarray = None  # (n, 2) redundancy numbers along / across the flight (x-parallax, y-parallax)
    suspects: list = field(default_factory=list)  # (photo, point, |w|) above the critical value but kept
    not_located: list = field(default_factory=list)  # errors detected whose image cannot be told (dicts: window,
    #                                                  point, axis, images, w, rho, action "removed" or "kept")
    held: np.ndarray = None  # (n,) bool: a control/check point's images out of the window where their error was
    #                          found but not located (kept in the other windows)
    found: np.ndarray = None  # (n,) bool: the row of the window in which a rejected observation was found
    snooping_notes: list = field(default_factory=list)  # caps reached: what was left untested (for warnings)
    iteration_notes: list = field(default_factory=list)  # windows accepted at the iteration cap, with the last change
    critical_values: np.ndarray = None  # (W,) the critical value of the test in every window
    tau_windows: np.ndarray = None  # (W,) bool: the window's last test was a tau-test (else Baarda's w)
    tau_windows_before: np.ndarray = None  # (W,) bool: the same before snooping
    robust_sigma0: float = float("nan")  # of the final windows' w (windows_robust_sigma0): the scale of their tau
    vpv_before: tuple = (0.0, 0)  # (v'Pv, redundancy) of all windows before snooping (windows_vpv after it)
    removed_by_test: dict = field(default_factory=dict)  # "w" / "tau" -> image points removed by that test
    model_covariances: np.ndarray = None  # (W, Pm + k, 3, 3) with config.model_covariances: every window's model
    #                                       points (in WindowSolution.points order, padded), then its centres
    arrays: Optional[WindowArrays] = None  # the windows' solutions as arrays


class WindowError(TripletError):
    """A window that cannot be oriented; ``photos`` are the photos to look at."""

    def __init__(self, message, photos=None):
        self.photos = list(photos or [])
        super().__init__(message)


# ----------------------------------------------------------------------------- windows
def strip_windows(photo_indices: list[int], k: int) -> list[list[int]]:
    """Consecutive windows overlapping by k - 1 photos: 1-2-3, 2-3-4, ..."""
    n = len(photo_indices)
    if n < k:
        return []
    return [photo_indices[i:i + k] for i in range(n - k + 1)]


def build_batch(obs: ImageObservations, windows: list[list[int]], k: int) -> WindowBatch:
    """Select each window's observations (points seen on >= 2 of its photos), vectorised."""
    W = len(windows)
    photos = np.asarray(windows, dtype=np.intp).reshape(W, k)
    n_photos = len(obs.photo_ids)
    # expand observations to (observation, window) pairs: an observation of photo p belongs to
    # every window containing p
    flat = photos.ravel()
    by_photo = np.argsort(flat, kind="stable")  # window * k + slot of every photo's windows, by photo
    counts = np.bincount(flat, minlength=n_photos)
    o_counts = counts[obs.photo_index]
    o_idx = np.repeat(np.arange(obs.n), o_counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    # position of each expanded row within its photo's window list
    within = np.arange(len(o_idx)) - np.repeat(np.cumsum(o_counts) - o_counts, o_counts)
    win, slot = np.divmod(by_photo[starts[obs.photo_index[o_idx]] + within], k)
    # by window, point, slot (one image of a point per photo)
    key = win.astype(np.int64) * len(obs.point_ids) + obs.point_index[o_idx]
    order = np.argsort(key * k + slot)
    o_idx, win, slot, key = o_idx[order], win[order], slot[order], key[order]
    first = np.ones(len(key), bool)  # the first row of every (window, point)
    first[1:] = key[1:] != key[:-1]
    group = np.cumsum(first) - 1
    # points with >= 2 usable rays in the window; their inactive images are kept (reported, not used)
    keep = (np.bincount(group, weights=obs.active[o_idx], minlength=int(first.sum())) >= 2)[group]
    o_idx, win, slot, key, first = o_idx[keep], win[keep], slot[keep], key[keep], first[keep]
    pt = np.cumsum(first) - 1
    upts = key[first]
    pt_window = (upts // len(obs.point_ids)).astype(np.intp)
    pt_global = (upts % len(obs.point_ids)).astype(np.intp)
    xy = obs.xy_mm[o_idx]
    direction = flight_rotation(photos, xy, win, slot, pt, k)
    theta = np.round(direction / (np.pi / 2)) * (np.pi / 2)
    psi = np.angle(np.exp(1j * (direction - theta)))
    c, s = np.cos(theta[win]), np.sin(theta[win])
    xy_rot = np.column_stack([c * xy[:, 0] + s * xy[:, 1], -s * xy[:, 0] + c * xy[:, 1]])
    return WindowBatch(k=k, photos=photos, obs_index=o_idx, win=win, slot=slot, pt=pt, pt_window=pt_window,
                       pt_global=pt_global, xy=xy_rot, sigma=obs.sigma_mm[o_idx],
                       focal=obs.focal_mm[obs.photo_index[o_idx]], theta=theta, psi=psi,
                       use=obs.active[o_idx].copy())


def flight_rotation(photos, xy, win, slot, pt, k) -> np.ndarray:
    """Per window, the flight direction in the reference photo's axes (rad).

    Image points move against the flight: the flight direction is minus the mean
    displacement of common points from the reference photo to the next one.
    """
    W = photos.shape[0]
    f = reference_photo(k)
    on_f = slot == f
    on_n = slot == f + 1
    xf = np.full((pt.max() + 1 if len(pt) else 0, 2), np.nan)
    xn = xf.copy()
    xf[pt[on_f]] = xy[on_f]
    xn[pt[on_n]] = xy[on_n]
    d = xn - xf
    ok = np.isfinite(d).all(axis=1)
    pw = np.zeros(len(xf), np.intp)
    pw[pt] = win
    sx = np.bincount(pw[ok], weights=d[ok, 0], minlength=W)
    sy = np.bincount(pw[ok], weights=d[ok, 1], minlength=W)
    # the caller snaps it to a quarter turn: the model axes stay the reference photo's axes
    # (relabelled), as the C&GS convention has them, and the base keeps >= cos 45 deg along x
    return np.arctan2(-sy, -sx)


# ----------------------------------------------------------------------------- solve
def orient_windows(obs: ImageObservations, windows: list[list[int]], config: WindowConfig,
                   keep_points: np.ndarray | None = None) -> WindowRun:
    """Relative orientation of every window (all of the same size k), with statistics.

    ``keep_points`` (one bool per ``obs.point_ids``): the points that data snooping never removes whole
    (control and check: the datum and the test). An error that is detected but cannot be located on one
    image (see :func:`ray_correlations`) removes a tie point's images in that window; on such a point the
    images stay and the point is reported (``WindowRun.not_located``)."""
    t0 = time.perf_counter()
    k = config.k
    if not windows:
        raise WindowError(f"no {WINDOW_NAMES.get(k, f'{k}-photo window')} can be formed: fewer than {k} photos")
    _check_input(obs)
    batch = build_batch(obs, windows, k)
    _check_windows(obs, batch, config)
    rejected = np.zeros(len(batch.win), bool)
    rejected_axis = np.zeros(len(batch.win), np.int8)  # in the turned (flight) axes
    rejected_w = np.zeros(len(batch.win))
    found = np.zeros(len(batch.win), bool)  # the row (window) in which a rejected observation was found
    n_rounds = config.max_snooping_rounds if config.snooping else 0
    if config.test not in ("w", "tau", "auto"):
        raise WindowError(f"unknown snooping test {config.test!r} (w, tau or auto)")
    n_points = int(obs.active.sum())
    cap = max(1, int(config.max_rejected_fraction * n_points))
    n_removed = 0
    removed_by_test = {"w": 0, "tau": 0}
    tau_before = None
    notes: list[str] = []
    batch.use = obs.active[batch.obs_index]
    state = _solve_grouped(batch, config)
    vpv0, red0 = _window_vpv(state["sigma0"], state["redundancy"])
    vpv_before = (float(vpv0.sum()), int(red0.sum()))
    hit_windows = None
    suspects: dict[int, float] = {}  # row -> |w| of rejections refused (they would weaken a photo too much)
    held = np.zeros(len(batch.win), bool)  # a control/check point's images in a window where its error was
    #                                        detected but not located: out of that window only, kept elsewhere
    not_located: list[dict] = []
    keep_point = (np.zeros(len(obs.point_ids), bool) if keep_points is None else np.asarray(keep_points, bool))
    by_obs_rows = np.argsort(batch.obs_index, kind="stable")  # the batch rows of every observation
    by_obs_start = np.searchsorted(batch.obs_index[by_obs_rows], np.arange(obs.n + 1))
    win_starts = np.searchsorted(batch.win, np.arange(len(batch.photos)))  # rows are sorted by window
    row_index = np.arange(len(batch.win))
    for round_ in range(n_rounds + 1):
        if hit_windows is not None:  # re-solve only the windows that lost an observation, from their solution
            batch.use = obs.active[batch.obs_index] & ~rejected & ~held
            sub, rows, pts_sel = _sub_batch(batch, hit_windows)
            sub_state = _solve_grouped(sub, config, {"eo": state["eo"][hit_windows], "points": state["points"][pts_sel]})
            _merge_state(state, sub_state, hit_windows, rows, pts_sel)
        if round_ == n_rounds and not config.snooping:
            break
        # data snooping: in every window the worst |w| above the critical value is rejected, then re-solve
        aw = np.where(batch.use[:, None] & (state["r"] > R_UNCHECKED), np.abs(state["w"]), 0.0)
        aw = np.maximum(aw[:, 0], aw[:, 1])
        if suspects:
            aw[list(suspects)] = 0.0  # kept on purpose: let the next worst of its window be tested
        # test every observation where it is best checked: in the windows where its point has the most
        # rays (with two rays both residuals are equal and the photo at fault cannot be told)
        rays = np.bincount(batch.pt[batch.use], minlength=len(batch.pt_window))[batch.pt]
        most = np.zeros(obs.n, np.int64)
        np.maximum.at(most, batch.obs_index, np.where(batch.use, rays, 0))
        aw = np.where(rays == most[batch.obs_index], aw, 0.0)
        tau_win, scale, crit_win = window_tests(config, state)
        if tau_before is None:
            tau_before = tau_win
        if tau_win.any():  # tau: the residual standardised with an estimated sigma0 (window_tests)
            s0 = scale[batch.win]
            with np.errstate(all="ignore"):
                aw = np.where(tau_win[batch.win], np.where(np.isfinite(s0) & (s0 > 0), aw / s0, 0.0), aw)
        best = np.maximum.reduceat(aw, win_starts)  # every window's worst: the last row of its largest |w|
        worst = np.maximum.reduceat(np.where(aw == best[batch.win], row_index, -1), win_starts)
        cand = worst[(best > crit_win) & (worst >= 0)]
        if len(cand) == 0:
            break
        if round_ == n_rounds or n_removed + len(cand) > cap:
            at_rounds = round_ == n_rounds
            left = len(cand) if at_rounds else n_removed + len(cand) - cap
            why = (f"{n_rounds} rounds" if at_rounds else
                   f"{cap} removals ({config.max_rejected_fraction:.0%} of the {n_points} image points)")
            notes.append(f"data snooping stopped at its cap of {why} after {n_removed + (0 if at_rounds else max(cap - n_removed, 0))} "
                         f"removal(s); {left} more observation(s) still exceed the critical value: check the "
                         "measurements or the a-priori image sigma")
            cand = np.zeros(0, int) if at_rounds else cand[np.argsort(-aw[cand])][:max(cap - n_removed, 0)]
            if len(cand) == 0:
                break
        # an error detected but not located -- the candidate's w-test correlated +-1 with another image's of
        # the same point, as the x-parallax of a three-ray point in a triplet (one condition): the images of a
        # tie point in that window go together; those of a control or check point stay, reported
        axis_c = np.argmax(np.where(state["r"][cand] > R_UNCHECKED, np.abs(np.nan_to_num(state["w"][cand])), -1.0),
                           axis=1)
        grid, rho = ray_correlations(batch, state, cand, axis_c)
        r_other = state["r"][np.maximum(grid, 0), axis_c[:, None]]
        tied = ((np.abs(np.nan_to_num(rho)) >= INSEPARABLE_RHO) & (grid >= 0) & (grid != cand[:, None])
                & (r_other > R_UNCHECKED))
        located = ~tied.any(axis=1)
        group = {int(c): (grid[i][grid[i] >= 0] if not located[i] else np.array([c])) for i, c in enumerate(cand)}
        axis_of = dict(zip(cand.tolist(), axis_c.tolist()))
        rho_of = {int(c): float(np.abs(rho[i][tied[i]]).min()) for i, c in enumerate(cand) if not located[i]}
        kept = ~located & keep_point[batch.pt_global[batch.pt[cand]]]
        n_img = np.bincount(batch.win * k + batch.slot, weights=batch.use, minlength=len(batch.photos) * k)
        for c in cand[kept]:
            own = group[int(c)]
            if ((n_img[batch.win[own] * k + batch.slot[own]] - 1 >= config.min_points_after_rejection).all()
                    and state["redundancy"][batch.win[c]] - (2 * len(own) - 3) >= 1):
                held[own] = True
                not_located.append(_not_located_entry(obs, batch, state, own, axis_of[int(c)], rho_of[int(c)], "kept"))
            else:
                suspects[int(c)] = float(aw[c])
        held_windows = batch.win[cand[kept & held[cand]]]
        cand = cand[~kept]
        if len(cand) == 0:
            hit_windows = np.unique(held_windows)
            continue
        # the largest |w| first, and one rejection per round in any group of windows that share the
        # observation: a blunder seen in several overlapping windows must not take its neighbours with it
        chosen = cand[np.argsort(-aw[cand])]
        # an observation found wrong in one window is wrong in every window that holds it -- unless
        # that would leave a photo of some window with too few points to be oriented: then it stays,
        # reported as suspect (the operator decides); n_img: the images of every photo of every window, as
        # counted above for the held ones (nothing was removed since)
        keep = np.zeros(len(chosen), bool)
        touched = np.zeros(len(batch.photos), bool)
        bad_obs = np.zeros(obs.n, bool)
        obs_axis = np.zeros(obs.n, np.int8)
        obs_w = np.zeros(obs.n)
        for i, c in enumerate(chosen):  # greedy, the largest |w| first (a few candidates a round)
            own = group[int(c)]  # the images to remove in this window: c, or all of its point's
            o = np.unique(batch.obs_index[own])
            rows = np.concatenate([by_obs_rows[by_obs_start[j]:by_obs_start[j + 1]] for j in o])
            rows = rows[batch.use[rows]]
            if touched[batch.win[rows]].any() or touched[batch.win[c]]:
                continue  # its windows change this round: test it again after the re-solve
            bins, n_bin = np.unique(batch.win[rows] * k + batch.slot[rows], return_counts=True)
            # the redundancy a window loses: 2 an image if the point keeps >= 2 rays there, else 2 rays - 3
            # (the point goes)
            pts_hit, m = np.unique(batch.pt[rows], return_counts=True)
            left = rays[pts_hit] - m
            loss = np.bincount(batch.pt_window[pts_hit], weights=np.where(left >= 2, 2 * m, 2 * rays[pts_hit] - 3),
                               minlength=len(batch.photos))
            wins_hit = np.unique(batch.win[rows])
            if ((n_img[bins] - n_bin >= config.min_points_after_rejection).all()
                    and (state["redundancy"][wins_hit] - loss[wins_hit] >= 1).all()):
                n_img[bins] -= n_bin
                keep[i] = True
                touched[wins_hit] = True
                bad_obs[o] = True
                a = axis_of[int(c)]
                obs_axis[batch.obs_index[own]] = a
                obs_w[batch.obs_index[own]] = np.abs(np.nan_to_num(state["w"][own, a]))
                found[own] = True
                n_removed += len(o)
                removed_by_test["tau" if tau_win[batch.win[c]] else "w"] += len(o)
                if len(own) > 1:
                    not_located.append(_not_located_entry(obs, batch, state, own, a, rho_of[int(c)], "removed"))
            else:
                suspects[int(c)] = float(aw[c])
        if not keep.any():
            if len(held_windows):
                hit_windows = np.unique(held_windows)
                continue
            break
        hit = np.flatnonzero(bad_obs[batch.obs_index] & ~rejected)
        rejected_axis[hit] = obs_axis[batch.obs_index[hit]]  # every window's row of it: the finding window's axis
        rejected_w[hit] = obs_w[batch.obs_index[hit]]
        rejected[hit] = True
        hit_windows = np.unique(np.r_[batch.win[hit], held_windows])
    run = _finish(obs, batch, config, state, rejected, time.perf_counter() - t0, rejected_axis, rejected_w, found)
    run.snooping_notes = notes
    run.not_located = not_located
    run.held = held
    run.tau_windows, _, run.critical_values = window_tests(config, state)
    run.robust_sigma0 = windows_robust_sigma0(state)
    run.tau_windows_before = run.tau_windows if tau_before is None else tau_before
    run.removed_by_test = {t: n for t, n in removed_by_test.items() if n}
    run.vpv_before = vpv_before
    run.suspects = [(obs.photo_ids[obs.photo_index[batch.obs_index[i]]], obs.point_ids[batch.pt_global[batch.pt[i]]],
                     w_) for i, w_ in sorted(suspects.items())]
    return run


def ray_correlations(batch: WindowBatch, state: dict, rows: np.ndarray, axis: np.ndarray):
    """For every row in ``rows`` tested on its (turned) ``axis`` (0 along the flight, 1 across): the rows of
    the same point in the same window, one per slot (``(C, k)``, -1 where the point has no image there), and
    the correlation of their w-tests on that axis with the row's own (``(C, k)``, nan where none).

    From the cofactors of the residuals, Q_vv = Q_ll - A Q_xx A^T, with the window's orientation block and
    the point's: between two images i != j of one point Q_vv,ij = -J_i Q_xx J_j^T. A correlation of +-1 means
    that a blunder on i and a blunder on j give the same statistics: the error is detected, but which image
    holds it cannot be told (Baarda's separability) -- the x-parallax of a three-ray point in a triplet is one
    condition. Only the candidates' points are computed (a few rows a round)."""
    k, W = batch.k, len(batch.photos)
    C = len(rows)
    grid = np.full((C, k), -1)
    rho = np.full((C, k), np.nan)
    if C == 0:
        return grid, rho
    p = batch.pt[rows]
    starts = np.searchsorted(batch.pt, p)  # the rows of a point are contiguous (sorted by window, point, slot)
    n = np.searchsorted(batch.pt, p, side="right") - starts
    member, owner = concatenated_ranges(starts, n)
    ok = state["use"][member]
    owner, member = owner[ok], member[ok]
    slot = batch.slot[member]
    grid[owner, slot] = member
    _, J, _ = collinearity_jacobian(state["eo"].reshape(W * k, 6), state["points"][batch.pt[member]],
                                    batch.win[member] * k + slot, batch.focal[member])
    free_slot, free_element = np.divmod(np.flatnonzero(~datum_mask(k).ravel()), 6)
    F = len(free_slot)
    A = np.zeros((C, k, F + 3))  # the tested axis' row of partials of every image: its photo's free elements, the point's
    Jt = J[np.arange(len(member)), axis[owner]]  # (m, 9)
    A[owner, slot, :F] = np.where(slot[:, None] == free_slot, Jt[:, free_element], 0.0)
    A[owner, slot, F:] = Jt[:, 6:]
    # the cofactors of the window's free unknowns and the point: Qf, Qf X, N_pp^-1 + X^T Qf X (X = -N_op N_pp^-1)
    Qf = state["Qf"][batch.win[rows]]
    X = state["X"][p]
    QX = Qf @ X
    Q = np.zeros((C, F + 3, F + 3))
    Q[:, :F, :F] = Qf
    Q[:, :F, F:] = QX
    Q[:, F:, :F] = np.transpose(QX, (0, 2, 1))
    Q[:, F:, F:] = state["Qp"][p] + np.transpose(X, (0, 2, 1)) @ QX
    sigma2 = np.zeros((C, k))
    sigma2[owner, slot] = batch.sigma[member] ** 2
    Qvv = -(A @ Q @ np.transpose(A, (0, 2, 1)))
    idx = np.arange(k)
    Qvv[:, idx, idx] += sigma2
    d = np.diagonal(Qvv, axis1=1, axis2=2)
    own = batch.slot[rows]
    with np.errstate(all="ignore"):
        rho = Qvv[np.arange(C), own] / np.sqrt(d * d[np.arange(C), own][:, None])
    rho[grid < 0] = np.nan
    return grid, rho


def _not_located_entry(obs, batch, state, rows, axis, rho, action) -> dict:
    """An error detected on a point but not located on one of its images ``rows`` (one window), for the report."""
    wi = int(batch.win[rows[0]])
    quarter = int(round(np.degrees(batch.theta[wi]) / 90.0)) % 2  # a quarter turn swaps x and y
    return {"window": wi, "photos": [obs.photo_ids[p] for p in batch.photos[wi]],
            "point": obs.point_ids[batch.pt_global[batch.pt[rows[0]]]], "axis": "xy"[axis ^ quarter],
            "images": [obs.photo_ids[obs.photo_index[batch.obs_index[r]]] for r in rows],
            "w": [float(abs(state["w"][r, axis])) for r in rows], "rho": rho, "action": action}


def window_tests(config: WindowConfig, state: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per window its snooping test: (tau (W,) bool, the sigma0 that standardises a tau-test (W,), the
    critical value (W,)). Baarda's w against the normal quantile; under "tau" Pope's tau, w over the window's
    own sigma0, against ``tau_critical_value`` of its redundancy.

    Under "auto" the bundle's rule (``core.reliability.above_upper_bound``) window by window: a tau-test where
    the window's v'Pv is above the upper bound of its own global test -- and the other windows' together are
    too. One window above its bound with the others accepting the a-priori sigma has a gross error, not a
    wrong sigma: its w-test with that sigma locates it. The tau-test there standardises with the windows'
    robust sigma0 (``robust_sigma0`` of every window's w; Student's t of their redundancy): Pope's, with the
    window's own sigma0, inflated by the error and from a redundancy of a few (4 in the synthetic sample's
    triplets), cannot locate it -- its critical value is then close to sqrt(redundancy), the largest tau
    there can be -- and where the errors touch half of the windows (two in the sample's eight), so is the
    other windows' sigma0."""
    red = np.asarray(state["redundancy"], float)
    s0 = np.asarray(state["sigma0"], float)
    crit = np.full(len(red), critical_value(config.alpha))
    if config.test == "tau":
        return np.ones(len(red), bool), s0, np.atleast_1d(tau_critical_value(config.alpha, red))
    if config.test != "auto":
        return np.zeros(len(red), bool), s0, crit
    vpv, red_ok = _window_vpv(s0, red)
    rest_red = red_ok.sum() - red_ok
    with np.errstate(all="ignore"):
        rest_s0 = np.sqrt((vpv.sum() - vpv) / rest_red)
    tau = (above_upper_bound(s0, red, config.global_alpha)
           & above_upper_bound(rest_s0, rest_red, config.global_alpha))
    scale = np.full(len(red), windows_robust_sigma0(state) if tau.any() else np.nan)
    crit[tau] = t_critical_value(config.alpha, red_ok.sum())
    return tau, scale, crit


def windows_robust_sigma0(state: dict) -> float:
    """sigma0 from the median |w| of the windows' checked image coordinates (``robust_sigma0``): a few
    gross errors do not move it, a wrong a-priori image sigma does."""
    checked = state["use"][:, None] & (state["r"] > R_UNCHECKED) & np.isfinite(state["w"])
    return robust_sigma0(state["w"][checked])


def windows_global_test(run: WindowRun, alpha: float = 0.05, sigma_image_um: float | None = None,
                        before: bool = False):
    """The global test of all windows together (``before``: before snooping): their v'Pv and redundancies
    summed (each window's v'Pv is chi-square with its redundancy, the expectations add; the bounds treat
    the sum as one chi-square, approximate where windows share images). None without redundancy."""
    vpv, red = run.vpv_before if before else windows_vpv(run)
    return global_test(float(np.sqrt(vpv / red)) if red > 0 else float("nan"), red, alpha, sigma_image_um)


def windows_vpv(run: WindowRun) -> tuple[float, int]:
    """(v'Pv, redundancy) summed over the windows (``_window_vpv``)."""
    vpv, red = _window_vpv([w.sigma0 for w in run.windows], [w.redundancy for w in run.windows])
    return float(vpv.sum()), int(red.sum())


def _window_vpv(sigma0, redundancy) -> tuple[np.ndarray, np.ndarray]:
    """Every window's (v'Pv, redundancy), (W,) each: both 0 without redundancy or sigma0 (a failed window)."""
    s0, red = np.asarray(sigma0, float), np.asarray(redundancy, float)
    ok = (red > 0) & np.isfinite(s0)
    return np.where(ok, np.where(ok, s0, 0.0) ** 2 * red, 0.0), np.where(ok, red, 0.0)


def stage_test(requested: str, run: WindowRun, alpha: float = 0.05) -> str:
    """The test ("w" or "tau") of a stage after the windows (the fit to control, the model adjustment):
    the requested one, or under "auto" ``round_test`` of the windows' global test, which judges the
    a-priori image sigma (the model adjustment's own sigma0 is no chi-square statistic: overlapping
    models share images)."""
    return round_test(windows_global_test(run, alpha)) if requested == "auto" else requested


_PER_WINDOW = ("eo", "sigma0", "redundancy", "converged", "cond", "bad_depth", "diverged", "last_step", "Qf")
_PER_OBSERVATION = ("v", "r", "q", "w", "use")
_PER_POINT = ("points", "Qp", "X")


def _sub_batch(batch: WindowBatch, windows: np.ndarray):
    """The part of a batch that belongs to ``windows`` (sorted), with its rows and points."""
    remap = np.full(len(batch.photos), -1)
    remap[windows] = np.arange(len(windows))
    rows = np.flatnonzero(remap[batch.win] >= 0)
    pts_sel = np.flatnonzero(remap[batch.pt_window] >= 0)
    pt_remap = np.full(len(batch.pt_window), -1)
    pt_remap[pts_sel] = np.arange(len(pts_sel))
    sub = WindowBatch(k=batch.k, photos=batch.photos[windows], obs_index=batch.obs_index[rows],
                      win=remap[batch.win[rows]], slot=batch.slot[rows], pt=pt_remap[batch.pt[rows]],
                      pt_window=remap[batch.pt_window[pts_sel]], pt_global=batch.pt_global[pts_sel],
                      xy=batch.xy[rows], sigma=batch.sigma[rows], focal=batch.focal[rows], theta=batch.theta[windows],
                      psi=batch.psi[windows], use=batch.use[rows])
    return sub, rows, pts_sel


def _merge_state(state: dict, sub: dict, windows, rows, pts_sel) -> None:
    for key in _PER_WINDOW:
        state[key][windows] = sub[key]
    for key in _PER_OBSERVATION:
        state[key][rows] = sub[key]
    for key in _PER_POINT:
        state[key][pts_sel] = sub[key]
    state["iterations"] = max(state["iterations"], sub["iterations"])


def _check_input(obs: ImageObservations) -> None:
    """Bad numbers are named here, not found later as a 'divergence'."""
    problems = []
    bad = obs.active & ~np.isfinite(obs.xy_mm).all(axis=1)
    bad |= obs.active & ~(np.isfinite(obs.sigma_mm) & (obs.sigma_mm > 0))
    for i in np.flatnonzero(bad)[:5]:
        ph, pt = obs.key(i)
        problems.append(f"photo {ph}, point {pt}: coordinates {obs.xy_mm[i].tolist()} / sigma {obs.sigma_mm[i]} "
                        "are not finite numbers")
    badf = ~(np.isfinite(obs.focal_mm) & (obs.focal_mm > 0))
    for i in np.flatnonzero(badf)[:5]:
        problems.append(f"photo {obs.photo_ids[i]}: camera constant {obs.focal_mm[i]} is not a positive number")
    key = obs.photo_index.astype(np.int64) * max(len(obs.point_ids), 1) + obs.point_index
    uk, cnt = np.unique(key, return_counts=True)
    for kk in uk[cnt > 1][:5]:
        problems.append(f"photo {obs.photo_ids[kk // len(obs.point_ids)]}: point "
                        f"{obs.point_ids[kk % len(obs.point_ids)]} is measured more than once")
    if problems:
        photos = sorted({p.split(",")[0].split(":")[0].replace("photo ", "") for p in problems})
        raise WindowError("bad input: " + "; ".join(problems), photos)


def _check_windows(obs, batch, config):
    k, W = batch.k, len(batch.photos)
    used = batch.use
    n_img = np.bincount((batch.win * k + batch.slot)[used], minlength=W * k).reshape(W, k)
    low = np.argwhere(n_img < config.min_points_per_photo)
    if len(low):
        msgs = []
        photos = []
        for w, s in low[:10]:
            pid = obs.photo_ids[batch.photos[w, s]]
            ids = [obs.photo_ids[i] for i in batch.photos[w]]
            photos.append(pid)
            msgs.append(f"photo {pid} has {n_img[w, s]} point(s) common with the other photos of "
                        f"{WINDOW_NAMES.get(k, 'window')} {window_label(ids)} (at least {config.min_points_per_photo} needed)")
        raise WindowError("too few points: " + "; ".join(msgs), photos)
    # the redundancy of every window: 2 per image minus the orientation unknowns and 3 per model point
    rays = np.bincount(batch.pt[used], minlength=len(batch.pt_window))
    n_pts = np.bincount(batch.pt_window, weights=(rays >= 2).astype(float), minlength=W)
    n_img = np.bincount(batch.win[used], minlength=W)
    red = 2 * n_img - (5 + 6 * (k - 2)) - 3 * n_pts
    if (red < 1).any():
        msgs, photos = [], []
        for w in np.flatnonzero(red < 1)[:5]:
            ids = [obs.photo_ids[p] for p in batch.photos[w]]
            photos += ids
            msgs.append(f"{WINDOW_NAMES.get(k, 'window')} {window_label(ids)} has {int(n_pts[w])} common point(s), "
                        f"redundancy {int(red[w])} (at least 1 needed to check anything)")
        raise WindowError("too few points: " + "; ".join(msgs), list(dict.fromkeys(photos)))


class _Cells:
    """A batch's images laid out for the normal equations: one cell per (slot, window, point of the
    window), every quantity an array (k, W, Pm) (Pm the most points of a window), so that the sums over a
    photo's images and over a point's rays are sums along an axis and the products run element by element
    (the slot first: a photo's values are contiguous (W, Pm) blocks).
    A cell without an image (a point not seen on that photo, a window with fewer points) has weight 0 and
    looks along its camera's axis, so that it stays finite and adds exact zeros."""

    def __init__(self, batch: WindowBatch, wgt: np.ndarray):
        k, W, P = batch.k, len(batch.photos), len(batch.pt_window)
        starts = np.searchsorted(batch.pt_window, np.arange(W + 1))  # points are sorted by window
        self.first_point = starts[:-1]  # (W,) every window's first point (each has some)
        self.point_window = batch.pt_window
        Pm = max(int(np.diff(starts).max(initial=0)), 1)
        local = np.arange(P) - starts[batch.pt_window]
        self.shape = (k, W, Pm)
        self.point = batch.pt_window * Pm + local  # (P,) into the padded points (W * Pm)
        self.cell = (batch.slot * W + batch.win) * Pm + local[batch.pt]  # (n,) into the cells (k * W * Pm)
        missing = np.ones(W * k * Pm, bool)
        missing[self.cell] = False
        self.missing = missing.reshape(self.shape)
        sw = np.zeros(W * k * Pm)
        sw[self.cell] = np.sqrt(wgt)
        self.sw = sw.reshape(self.shape)  # the square roots of the weights
        xy = np.zeros((2, W * k * Pm))
        xy[:, self.cell] = batch.xy.T
        self.xy = xy.reshape((2,) + self.shape)
        focal = np.zeros((k, W))
        focal[batch.slot, batch.win] = batch.focal
        self.focal = focal[..., None]
        self.wxy, self.wfocal = self.xy * self.sw, self.focal * self.sw  # give the weighted partials directly
        self.free = np.flatnonzero(~datum_mask(k).ravel())  # the window's unknowns among its 6k elements
        self.free_slot, self.free_element = np.divmod(self.free, 6)

    def rows(self, a: np.ndarray) -> np.ndarray:
        """A cell quantity (..., k, W, Pm) back at the batch's rows: (n, ...)."""
        return np.moveaxis(a.reshape(a.shape[:-3] + (-1,))[..., self.cell], -1, 0)

    def points(self, a: np.ndarray) -> np.ndarray:
        """A point quantity (..., W, Pm) back at the batch's points: (P, ...)."""
        return np.moveaxis(a.reshape(a.shape[:-2] + (-1,))[..., self.point], -1, 0)


def _normals(cells: _Cells, eo: np.ndarray, pts: np.ndarray, final: bool = False) -> dict:
    """Linearise at (eo (W, k, 6), pts (P, 3)) and form every window's reduced normal equations in its
    free unknowns (the datum's elements left out: the 11 x 11 of the paper for a triplet):
    N_red = N_oo - sum_p N_op N_pp^-1 N_po, the model points eliminated.

    Per image the weighted partials by its photo's elements J_o (2 x 6) and by its point's, -J_c (J_c the
    first three columns of J_o), so that every product the normals need is one of the image's
    L = [J_o | v]^T J_c (7 x 3) or of its angle-angle products: N_pp = sum of the point's L_cc,
    N_op = -L (one image of a point per photo), and the point's elimination sum_p L_s N_pp^-1 L_t^T is one
    matrix product per window. ``final``: also the unweighted partials and residuals (the statistics)."""
    k, W, Pm = cells.shape
    F = len(cells.free)
    pp = np.zeros((3, W * Pm))
    pp[:, cells.point] = pts.T
    pp = pp.reshape(3, 1, W, Pm)
    eo_s = eo.transpose(1, 0, 2)  # (k, W, 6): by slot, as the cells
    rot = rotation_matrix(eo_s[..., 3:])[..., None]  # (k, W, 3, 3, 1): broadcast over the points
    M = [[rot[:, :, r, c] for c in range(3)] for r in range(3)]
    d = [pp[j] - eo_s[:, :, j, None] for j in range(3)]
    for j in range(3):  # cells without an image: the point one unit along the camera axis, (u, v, w) = (0, 0, -1)
        np.copyto(d[j], -M[2][j], where=cells.missing)
    kappa = eo_s[..., 5, None]
    J = np.empty((2, 6) + cells.shape)
    v = np.empty((2,) + cells.shape)
    out = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        if final:
            out["depth"] = collinearity_components(M, d, cells.focal, np.cos(kappa), np.sin(kappa), cells.xy, J, v)
            out["J"], out["v"] = J.copy(), v.copy()
            J *= cells.sw
            v *= cells.sw
        else:
            out["depth"] = collinearity_components(M, d, cells.wfocal, np.cos(kappa), np.sin(kappa), cells.wxy, J, v)
    # per image, each its own array (k, W, Pm): L (7, 3) = [J_o | v]^T J_c and the angle products A (9):
    # angle-angle (33 34 35 44 45 55) and angle-residual (3v 4v 5v)
    L = np.empty((7, 3) + cells.shape)
    rows = [J[:, o] for o in range(6)] + [v]
    tmp = np.empty(cells.shape)
    for o in range(7):
        for j in range(3):
            if o < 3 and j < o:
                L[o, j] = L[j, o]
            else:
                np.multiply(rows[o][0], J[0, j], out=L[o, j])
                L[o, j] += np.multiply(rows[o][1], J[1, j], out=tmp)
    pairs = [(3, 3), (3, 4), (3, 5), (4, 4), (4, 5), (5, 5), (3, 6), (4, 6), (5, 6)]
    A = np.empty((len(pairs),) + cells.shape)
    for i, (a, b) in enumerate(pairs):
        np.multiply(rows[a][0], rows[b][0], out=A[i])
        A[i] += np.multiply(rows[a][1], rows[b][1], out=tmp)
    # the photos' own blocks and right-hand sides, summed over their images (a short axis: as a product)
    ones = np.ones(Pm)
    Ls = (L.reshape(-1, Pm) @ ones).reshape(7, 3, k, W)
    As = (A.reshape(-1, Pm) @ ones).reshape(len(pairs), k, W)
    del A, rows, J, v  # (fewer and smaller temporaries: first touches of memory are slow)
    Nd = np.empty((6, 7, k, W))  # (element, element or residual)
    Nd[:, :3] = Ls[:6]
    Nd[:3, 3:6] = np.swapaxes(Ls[3:6], 0, 1)
    Nd[:3, 6] = Ls[6]
    for i, (a, b) in enumerate(pairs):
        Nd[a, b] = As[i]
        if b < 6:
            Nd[b, a] = As[i]
    # the points' blocks: N_pp and minus their right-hand sides, summed over their rays: (7, 3, W, Pm)
    Lp = np.empty((7, 3, W, Pm))  # (rows 3-5, the angles', are not needed)
    for o in (0, 1, 2, 6):
        np.add(L[o, :, 0], L[o, :, 1], out=Lp[o])
        for s_ in range(2, k):
            Lp[o] += L[o, :, s_]
    # the elimination sum_p N_op N_pp^-1 [N_po | -b_p] = G G^T with G = [L_o | -b_p] R^-1, N_pp = R^T R (Cholesky
    # per point), G laid out by window (F + 1, 3 Pm) for one product per window; R^-1 applied row by row
    R = cholesky3_components(Lp[0, 0], Lp[0, 1], Lp[0, 2], Lp[1, 1], Lp[1, 2], Lp[2, 2])
    r01, r02, r12, i00, i11, i22 = R
    fs, fe = cells.free_slot, cells.free_element
    a = np.empty((F + 1, 3, W, Pm))  # every free unknown's L_o, then -b_p: all rows at once (few large operations)
    a[:F] = L[fe, :, fs]
    a[F] = Lp[6]
    Gt = np.empty((3, F + 1, W, Pm))
    g0, g1, g2 = Gt  # g R = a
    tmp = np.empty((F + 1, W, Pm))
    np.multiply(a[:, 0], i00, out=g0)
    np.subtract(a[:, 1], np.multiply(g0, r01, out=tmp), out=g1)
    g1 *= i11
    np.subtract(a[:, 2], np.multiply(g0, r02, out=tmp), out=g2)
    g2 -= np.multiply(g1, r12, out=tmp)
    g2 *= i22
    G = np.ascontiguousarray(Gt.transpose(2, 1, 0, 3))  # (W, F + 1, 3, Pm): by window for its products
    del a, Gt, tmp
    Gw = G.reshape(W, F + 1, 3 * Pm)
    red = Gw[:, :F] @ np.swapaxes(Gw, 1, 2)  # (W, F, F + 1)
    diag = np.zeros((W, F, F))
    ia, ib = np.nonzero(fs[:, None] == fs[None, :])  # the pairs of unknowns of one photo
    diag[:, ia, ib] = Nd[fe[ia], fe[ib], fs[ia]].T
    out.update(N=diag - red[:, :, :F], rhs=Nd[fe, 6, fs].T - red[:, :, F], G=G, R=R)
    if final:  # for the statistics: N_pp^-1 = U U^T (U = R^-1) and X = L_o N_pp^-1 = G R^-T = -N_op N_pp^-1
        u01, u12 = -r01 * i00 * i11, -r12 * i11 * i22
        u02 = -(r02 * i00 + r12 * u01) * i22
        q01, q02, q12 = u01 * i11 + u02 * u12, u02 * i22, u12 * i22
        Qp = np.stack([i00 * i00 + u01 * u01 + u02 * u02, q01, q02, q01, i11 * i11 + u12 * u12, q12,
                       q02, q12, i22 * i22]).reshape(3, 3, W, Pm)
        X = np.empty((F, 3, W, Pm))  # x R^T = g, row by row
        for i in range(F):
            g0, g1, g2 = G[:, i, 0], G[:, i, 1], G[:, i, 2]
            np.multiply(g2, i22, out=X[i, 2])
            np.subtract(g1, r12 * X[i, 2], out=X[i, 1])
            X[i, 1] *= i11
            np.subtract(g0, r01 * X[i, 1] + r02 * X[i, 2], out=X[i, 0])
            X[i, 0] *= i00
        out["Qp"], out["X"] = Qp, X
    return out


COVARIANCE_CHUNK = 256  # windows at a time in the model covariances


def _point_step(ne: dict, d_free: np.ndarray) -> np.ndarray:
    """The points' corrections (3, W, Pm) from the orientation's (W, F): N_pp^-1 (b_p - N_po d)
    = R^-1 (G_o^T d - G_b^T) with ``_normals``' G = [L_o | -b_p] R^-1 (G_o its orientation rows, G_b the last)."""
    G = ne["G"]
    W, F1, _, Pm = G.shape
    r01, r02, r12, i00, i11, i22 = ne["R"]
    y = (d_free[:, None, :] @ G[:, :F1 - 1].reshape(W, F1 - 1, 3 * Pm)).reshape(W, 3, Pm) - G[:, -1]  # R^-T t
    x2 = y[:, 2] * i22
    x1 = (y[:, 1] - r12 * x2) * i11
    x0 = (y[:, 0] - r01 * x1 - r02 * x2) * i00
    return np.stack([x0, x1, x2])


MAX_PADDING = 1.5  # the cells of one solve (windows x their most points) at most this many times their points


def _solve_grouped(batch: WindowBatch, config: WindowConfig, start=None, max_padding: float = MAX_PADDING) -> dict:
    """``_solve`` on groups of windows with similar numbers of points, where one batch would pad its cells
    (every window to the most points of any) by more than ``max_padding``: the windows are independent, so
    the state is the same; the memory and the work stay those of the points."""
    W = len(batch.photos)
    counts = np.bincount(batch.pt_window, minlength=W)
    if counts.max(initial=0) * W <= max_padding * counts.sum():
        return _solve(batch, config, start)
    order = np.argsort(counts, kind="stable")
    cuts = [0]
    for i in range(1, W):  # a new group where a window has max_padding times the points of the group's first
        if counts[order[i]] > max_padding * max(counts[order[cuts[-1]]], 1):
            cuts.append(i)
    state = None
    for a, b in zip(cuts, cuts[1:] + [W]):
        group = np.sort(order[a:b])
        sub, rows, pts_sel = _sub_batch(batch, group)
        part = _solve(sub, config, None if start is None else {"eo": start["eo"][group], "points": start["points"][pts_sel]})
        if state is None:
            sizes = {**dict.fromkeys(_PER_WINDOW, W), **dict.fromkeys(_PER_OBSERVATION, len(batch.win)),
                     **dict.fromkeys(_PER_POINT, len(batch.pt_window))}
            state = {key: np.zeros((n,) + part[key].shape[1:], part[key].dtype) for key, n in sizes.items()}
            state["iterations"] = 0
        _merge_state(state, part, group, rows, pts_sel)
    return state


def _solve(batch: WindowBatch, config: WindowConfig, start=None) -> dict:
    k = batch.k
    W = len(batch.photos)
    P = len(batch.pt_window)
    K6 = 6 * k
    fixed = np.broadcast_to(datum_mask(k).ravel(), (W, K6))
    # a point left with one usable ray (after rejections) cannot be intersected: drop it from the window
    rays = np.bincount(batch.pt[batch.use], minlength=P)
    use = batch.use & (rays[batch.pt] >= 2)
    wgt = np.where(use, 1.0 / batch.sigma ** 2, 0.0)
    F = int((~datum_mask(k)).sum())
    converged = np.zeros(W, bool)
    last_step = np.zeros(W)  # the largest correction of each window's last iteration (model units / rad)
    tol = _step_tolerance(config)
    iterations = 0
    n = len(batch.win)
    q, v, depth = np.empty((n, 2, 2)), np.empty((n, 2)), np.empty(n)
    vv, cond, finite, Qf = np.empty(W), np.empty(W), np.empty(W, bool), np.empty((W, F, F))
    Qp, X = np.empty((P, 3, 3)), np.empty((P, F, 3))
    pending = np.arange(W)  # the windows whose solution their statistics' linearisation has not confirmed yet
    if start is not None:
        eo, pts = start["eo"].copy(), start["points"].copy()
        every = _chunks(batch, pending, wgt)
    else:
        # the windows in two waves: every (k-1)-th window of a run of overlapping windows from the level-flight
        # start, then the windows between, each from its two neighbours' solutions (``_start_from_neighbours``)
        eo = _initial_eo(batch)
        pts = np.zeros((P, 3))
        first, second, left, right = _waves(batch)
        every = []
        for wave in (first, second):
            if not len(wave):
                continue
            if wave is second:
                _start_from_neighbours(batch, second, left, right, eo, pts, converged)
            sub, _, pts_sel = _sub_batch(batch, wave)
            pts[pts_sel] = _initial_points(sub, eo[wave])
            chunks = _chunks(batch, wave, wgt)
            every += chunks
            iterations = max(iterations, _passes(batch, wave, chunks, eo, pts, converged, last_step, config, wgt))
    while True:
        # the pending windows iterated (all at first; once most have converged, only the others), in chunks,
        # until each has converged or is expected to have (``_iterate``)
        chunks = pending_chunks = every if len(pending) == W else _chunks(batch, pending, wgt)
        iterations = _passes(batch, pending, chunks, eo, pts, converged, last_step, config, wgt, iterations)
        # residuals and statistics at the solution, chunk by chunk; the step of the same normal equations
        # confirms that a window has converged, else it is taken and the window iterated on
        redo, stepped = [], False
        capped = iterations >= config.max_iterations
        for chunk in pending_chunks:
            wins, rows, pts_sel, cells = chunk
            ne = _normals(cells, eo[wins], pts[pts_sel], final=True)
            N = ne["N"]
            fin = np.isfinite(N).all(axis=(1, 2))
            N[~fin] = np.eye(F)
            with np.errstate(all="ignore"):
                Qf[wins] = Qf_c = np.linalg.inv(N)
            cond[wins], finite[wins] = np.where(fin, degenerate_condition(N, Qf_c), np.inf), fin
            q[rows] = _image_cofactors(cells, ne, Qf_c)
            Qp[pts_sel] = cells.points(ne["Qp"])
            X[pts_sel] = cells.points(ne["X"])  # -N_op N_pp^-1 of the points, at the batch's points: (P, F, 3)
            # the step of these normal equations, taken: a converged window's is below the tolerance (its
            # residuals those after it, v - J d, to the step's square; its cofactors those of the step's start,
            # within the tolerance of the solution, as an adjustment's last normal matrix); a window expected to
            # have converged whose step is not is iterated on
            with np.errstate(all="ignore"):
                d_free = (Qf_c @ ne["rhs"][..., None])[..., 0]
                d_cells = _point_step(ne, d_free)
            d_pt = cells.points(d_cells)
            step = _largest_step(cells, d_free, d_pt)
            take = converged[wins] & fin & np.isfinite(step)  # (not the diverged, nor those at the cap)
            if capped:  # no step left: a window whose step is not below the tolerance has not converged
                late = take & ~(step < tol)
                converged[wins[late]] = False
                last_step[wins[late]] = step[late]
                take[:] = False
            blown = take & (step > 1e3)
            if blown.any():  # diverged after all: frozen and reported, as in ``_iterate``
                eo[wins[blown]] = np.nan
                take &= ~blown
            d_free[~take] = 0.0
            d_cells[:, ~take] = 0.0
            d_pt[~take[cells.point_window]] = 0.0
            d_eo = np.zeros((len(wins), k, 6))
            d_eo.reshape(len(wins), -1)[:, cells.free] = d_free
            eo[wins] += d_eo
            pts[pts_sel] += d_pt
            vl = _residuals_after(ne, cells, d_eo, d_cells)
            v[rows], depth[rows], vv[wins] = cells.rows(vl), cells.rows(ne["depth"]), ((vl * cells.sw) ** 2).sum(axis=(0, 1, 3))
            last_step[wins[take]] = step[take]
            stepped |= bool(take.any())
            again = take & ~(step < tol)
            if again.any():  # expected to have converged, but not so: on
                converged[wins[again]] = False
                redo.append(wins[again])
        iterations += stepped  # (the confirming step is a Gauss-Newton step of its own)
        if not redo or iterations >= config.max_iterations:
            break
        pending = np.concatenate(redo)
    win, pt = batch.win, batch.pt
    r = np.where(use[:, None], 1.0 - np.diagonal(q, axis1=1, axis2=2) * wgt[:, None], 0.0)
    r = np.clip(r, 0.0, 1.0)
    # per window sigma0 and redundancy
    n_eq = np.bincount(win, weights=2.0 * use, minlength=W)
    pts_used = np.bincount(pt, weights=use.astype(float), minlength=P) >= 2
    n_unk = (~fixed).sum(axis=1) + 3 * np.bincount(batch.pt_window, weights=pts_used.astype(float), minlength=W)
    redundancy = (n_eq - n_unk).astype(int)
    with np.errstate(all="ignore"):
        sigma0 = np.where(redundancy > 0, np.sqrt(vv / np.maximum(redundancy, 1)), np.nan)
    bad_depth = np.bincount(win, weights=(use & (depth >= 0)).astype(float), minlength=W) > 0
    w = standardised_residuals(v, np.broadcast_to(batch.sigma[:, None], r.shape), r)
    ok = np.isfinite(eo).all(axis=(1, 2)) & finite
    return dict(eo=eo, points=pts, v=v, r=r, q=q, w=w, use=use, sigma0=sigma0, redundancy=redundancy,
                converged=converged & ~bad_depth & ok, diverged=~ok,
                iterations=iterations, cond=cond, bad_depth=bad_depth, last_step=last_step,
                Qf=Qf, Qp=Qp, X=X)


def _passes(batch: WindowBatch, windows: np.ndarray, chunks: list, eo, pts, converged, last_step, config,
            wgt, iterations: int = 0) -> int:
    """Gauss-Newton passes over ``windows`` (in ``chunks``; once most have converged, only the others) until each
    has converged or is expected to have, or the iteration cap: the iterations counted up from ``iterations``."""
    todo = windows
    while iterations < config.max_iterations and not converged[windows].all():
        iterations += 1
        still = windows[~converged[windows]]
        if len(still) <= SUBSET_SHARE * len(todo):
            todo = still
            chunks = _chunks(batch, todo, wgt)
        for chunk in chunks:
            _iterate(chunk, eo, pts, converged, last_step, config)
    return iterations


def _waves(batch: WindowBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(first, second, left, right): the windows solved from the level-flight start (every (k-1)-th of a run
    of consecutive windows overlapping by k - 1 photos, and those after a run's last (k-1)-th), the others, and
    for each of those its neighbours in the first wave: the one before, whose last photo is the one after's
    first (together they hold all its photos)."""
    k, W = batch.k, len(batch.photos)
    if k < 3 or W < 3:
        return np.arange(W), np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0, np.intp)
    joined = np.r_[False, (batch.photos[1:, :-1] == batch.photos[:-1, 1:]).all(axis=1)]  # follows the one before
    run_start = np.maximum.accumulate(np.where(~joined, np.arange(W), 0))
    run_end = np.r_[np.flatnonzero(~joined)[1:], W][np.cumsum(~joined) - 1] - 1  # every window's run's last
    offset = (np.arange(W) - run_start) % (k - 1)
    left = np.arange(W) - offset
    right = left + (k - 1)
    between = (offset > 0) & (right <= run_end)
    second = np.flatnonzero(between)
    return np.flatnonzero(~between), second, left[second], right[second]


MIN_NEIGHBOUR_POINTS = 3  # a window starts from its neighbours when these share this many points (their scale)


def _start_from_neighbours(batch: WindowBatch, windows: np.ndarray, left: np.ndarray, right: np.ndarray,
                           eo: np.ndarray, pts: np.ndarray, converged: np.ndarray) -> None:
    """Start values of ``windows`` from the solutions of their neighbours ``left`` and ``right`` (``_waves``), in
    place of their level-flight start in ``eo``: the right one's model joined to the left one's by their common
    photo (its rotation and centre) and the ratio of their common points' distances from it (the median), then
    every photo of the window taken from the model that holds it, in the window's datum (its reference photo
    the identity at X = f, the first photo at X = 0) and turned axes. A window whose neighbours have not both
    converged, or share fewer than MIN_NEIGHBOUR_POINTS points, keeps its start."""
    k = batch.k
    f = reference_photo(k)
    ok = converged[left] & converged[right]
    # the common points of every pair of neighbours, by point: their distances from the common photo
    bounds = np.asarray(_bounds(batch.pt_window, len(batch.photos)))
    G = int(batch.pt_global.max(initial=0)) + 1
    pl, il = concatenated_ranges(bounds[left], bounds[left + 1] - bounds[left])  # the neighbours' points
    pr, ir = concatenated_ranges(bounds[right], bounds[right + 1] - bounds[right])
    _, a, b = np.intersect1d(il * G + batch.pt_global[pl], ir * G + batch.pt_global[pr], assume_unique=True,
                             return_indices=True)
    with np.errstate(all="ignore"):
        ratio = (np.linalg.norm(pts[pl[a]] - eo[left[il[a]], k - 1, :3], axis=1)
                 / np.linalg.norm(pts[pr[b]] - eo[right[il[a]], 0, :3], axis=1))
    finite = np.isfinite(ratio) & (ratio > 0)
    pair, ratio = il[a][finite], ratio[finite]
    cnt = np.bincount(pair, minlength=len(windows))
    order = np.lexsort((ratio, pair))
    mid = np.r_[0, np.cumsum(cnt)[:-1]] + (cnt - 1) // 2
    lam = np.where(cnt > 0, ratio[order][np.minimum(mid, max(len(order) - 1, 0))], np.nan) if len(order) else \
        np.full(len(windows), np.nan)
    ok &= (cnt >= MIN_NEIGHBOUR_POINTS) & np.isfinite(lam) & (lam > 0)
    if not ok.any():
        return
    windows, left, right, lam = windows[ok], left[ok], right[ok], lam[ok]
    theta = batch.theta

    def true_axes(w):  # (m, k, 3, 3) the photos' rotations in the true photo axes, (m, k, 3) the centres
        turn = rotation_matrix(np.column_stack([np.zeros(len(w)), np.zeros(len(w)), -theta[w]]))
        return turn[:, None] @ rotation_matrix(eo[w, :, 3:]), eo[w, :, :3]

    ML, CL = true_axes(left)
    MR, CR = true_axes(right)
    A = np.transpose(ML[:, k - 1], (0, 2, 1)) @ MR[:, 0]  # the right model's axes into the left's
    At = np.transpose(A, (0, 2, 1))
    MR = MR @ At[:, None]
    CR = lam[:, None, None] * ((CR - CR[:, :1]) @ At) + CL[:, k - 1:]  # lambda A (C - C_0) + the common centre
    # the window's photos: strip positions (window - left) + slot, from the left model up to its last photo
    pos = (windows - left)[:, None] + np.arange(k)[None, :]
    from_left = pos <= k - 1
    m = np.arange(len(windows))[:, None]
    M = np.where(from_left[..., None, None], ML[m, np.minimum(pos, k - 1)], MR[m, np.maximum(pos - (k - 1), 0)])
    C = np.where(from_left[..., None], CL[m, np.minimum(pos, k - 1)], CR[m, np.maximum(pos - (k - 1), 0)])
    # into the window's datum: X_j = mu B (X - C_f) + (f, 0, 0), B = R3(theta_j) M_f (the reference photo's axes)
    turn = rotation_matrix(np.column_stack([np.zeros(len(windows)), np.zeros(len(windows)), theta[windows]]))
    B = turn @ M[:, f]
    Bt = np.transpose(B, (0, 2, 1))
    d = (C - C[:, f:f + 1]) @ Bt  # (m, k, 3): B (C - C_f)
    with np.errstate(all="ignore"):
        mu = -f / d[:, 0, 0]
    good = np.isfinite(mu) & (mu > 0)
    Mw = turn[:, None] @ M @ Bt[:, None]
    start = np.concatenate([mu[:, None, None] * d + np.array([f, 0.0, 0.0]), angles_from_matrix(Mw)], axis=2)
    good &= np.isfinite(start).all(axis=(1, 2))
    eo[windows[good]] = start[good]


WINDOW_CHUNK_CELLS = 12_000  # cells (slots x windows x points) linearised at a time: small temporaries, reused memory


def _chunks(batch: WindowBatch, windows: np.ndarray, wgt: np.ndarray) -> list[tuple]:
    """The windows (sorted) in equal chunks of about WINDOW_CHUNK_CELLS cells (at most 1.5 x): (windows, their
    rows, their points, their cells), each chunk a sub-batch. The temporaries of a chunk's normal equations stay
    a few MB: the memory freed by one chunk serves the next (fresh pages cost as much as several passes over
    them)."""
    counts = np.bincount(batch.pt_window, minlength=len(batch.photos))[windows]
    per = max(1, WINDOW_CHUNK_CELLS // (batch.k * max(int(counts.max(initial=1)), 1)))
    per = max(1, -(-len(windows) // max(1, round(len(windows) / per))))  # equal chunks (not a small last one)
    out = []
    for a in range(0, len(windows), per):
        wins = windows[a:a + per]
        sub, rows, pts_sel = _sub_batch(batch, wins)
        out.append((wins, rows, pts_sel, _Cells(sub, wgt[rows])))
    return out


def _iterate(chunk: tuple, eo: np.ndarray, pts: np.ndarray, converged: np.ndarray, last_step: np.ndarray,
             config: WindowConfig) -> None:
    """One Gauss-Newton step of a chunk's windows (``_chunks``), in place: their orientations ``eo``, points
    ``pts``, and which have converged (the largest correction below the tolerance, or the next one expected
    below it from the last two, ``EXPECTED_MARGIN``: the statistics pass confirms it; a converged window stays)."""
    wins, _, pts_sel, cells = chunk
    k = eo.shape[1]
    Wc = len(wins)
    F = len(cells.free)
    ne = _normals(cells, eo[wins], pts[pts_sel])
    N, rhs = ne["N"], ne["rhs"]
    with np.errstate(all="ignore"):
        bad = ~np.isfinite(N).all(axis=(1, 2)) | ~np.isfinite(rhs).all(axis=1)
        N[bad] = np.eye(F)
        rhs[bad] = 0.0
        try:
            d_free = np.linalg.solve(N, rhs[..., None])[..., 0]
        except np.linalg.LinAlgError:  # a singular window: solve one by one, the singular ones give nan
            d_free = np.full_like(rhs, np.nan)
            for w_ in range(Wc):
                try:
                    d_free[w_] = np.linalg.solve(N[w_], rhs[w_])
                except np.linalg.LinAlgError:
                    pass
        d_free[bad] = np.nan
        d_pt_ = cells.points(_point_step(ne, d_free))
    d_eo = np.zeros((Wc, 6 * k))
    d_eo[:, cells.free] = d_free
    done = converged[wins]
    d_eo = np.where(done[:, None], 0.0, d_eo)
    d_pt_ = np.where(done[cells.point_window, None], 0.0, d_pt_)
    eo[wins] += d_eo.reshape(Wc, k, 6)
    pts[pts_sel] += d_pt_
    step = np.fmax(np.abs(d_eo).max(axis=1), _largest_step(cells, None, d_pt_))
    diverged = ~np.isfinite(step) | (step > 1e3)
    if diverged.any():  # freeze a diverged window (reported), keep the others going
        done |= diverged
        eo[wins[diverged]] = np.nan
    tol = _step_tolerance(config)
    previous = last_step[wins]
    with np.errstate(all="ignore"):  # the next step expected below the tolerance: s_k+1 ~ s_k^2 (s_k / s_k-1^2)
        expected = (previous > 0) & (step < 1e-2) & (step ** 3 < EXPECTED_MARGIN * tol * previous ** 2)
    last_step[wins] = np.where(done, last_step[wins], step)
    converged[wins] = done | (step < tol) | expected


EXPECTED_MARGIN = 0.1  # a window is expected to have converged when its next step is predicted below a tenth
#                        of the tolerance (the steps of a window fall quadratically, 1e-1, 1e-2, 1e-4, 1e-8 on
#                        the long strip); its statistics pass, at that solution, confirms it by its own step


def _residuals_after(ne: dict, cells: _Cells, d_eo: np.ndarray, d_cells: np.ndarray) -> np.ndarray:
    """The residuals (2, k, W, Pm) after a step (d_eo (W, k, 6), the points' d_cells (3, W, Pm)) from the
    linearisation ``ne`` (``_normals(final=True)``) it was taken from: v - J d, J d = sum_o J_o d_o - J_c d_p."""
    J = ne["J"]
    de = d_eo.transpose(2, 1, 0)[..., None]  # (6, k, W, 1)
    out = ne["v"].copy()
    for j in range(6):
        out -= J[:, j] * (de[j] - d_cells[j] if j < 3 else de[j])
    return out


def _step_tolerance(config: WindowConfig) -> float:
    """A window has converged when its largest correction (model units / rad) is below this: 1e-7."""
    return max(config.tolerance, 1e-12) * 1e3


def _largest_step(cells: _Cells, d_free: Optional[np.ndarray], d_pt: np.ndarray) -> np.ndarray:
    """Every window's largest correction (W,): of its free unknowns ``d_free`` (W, F) when given and of its
    points ``d_pt`` (P, 3), at the cells' points."""
    a = np.abs(d_pt)
    out = np.fmax.reduceat(np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2]), cells.first_point)
    return out if d_free is None else np.fmax(out, np.abs(d_free).max(axis=1))


def _image_cofactors(cells: _Cells, ne: dict, Qf: np.ndarray) -> np.ndarray:
    """The cofactors (n, 2, 2) of the adjusted image coordinates, J Q_xx J^T per image, at the batch's rows.

    With the points eliminated the correction of a point is d_p = d_p0 - (N_pp^-1 N_po) d_o, d_p0 (cofactor
    N_pp^-1) uncorrelated with the orientation's d_o (cofactor Qf): an image's estimate is Z d_o + J_p d_p0
    with Z = J_o E_s - J_c X^T (E_s its photo's elements among the window's free unknowns, X = -N_op N_pp^-1,
    J_p = -J_c), so q = Z Qf Z^T + J_c N_pp^-1 J_c^T."""
    k, W, Pm = cells.shape
    F = len(cells.free)
    J, X, Qp = ne["J"], ne["X"], ne["Qp"]
    Z = np.empty((F, 2, k, W, Pm))
    tmp = np.empty((k, W, Pm))
    for f, (s_, o) in enumerate(zip(cells.free_slot, cells.free_element)):
        Xf = X[f]  # (3, W, Pm)
        for a in range(2):
            z = Z[f, a]
            np.multiply(J[a, 0], Xf[0], out=z)
            z += np.multiply(J[a, 1], Xf[1], out=tmp)
            z += np.multiply(J[a, 2], Xf[2], out=tmp)
            z[s_] -= J[a, o, s_]
    np.negative(Z, out=Z)
    Zw = np.ascontiguousarray(Z.transpose(3, 0, 1, 2, 4))  # (W, F, 2, k, Pm): laid out by window for Qf
    del Z
    ZQ = (Qf @ Zw.reshape(W, F, -1)).reshape(Zw.shape)
    q = np.empty((3, k, W, Pm))
    for i, (a, b) in enumerate(((0, 0), (0, 1), (1, 1))):
        q[i] = np.einsum("wfsp,wfsp->swp", Zw[:, :, a], ZQ[:, :, b])
        for m in range(3):  # + J_c N_pp^-1 J_c^T
            q[i] += J[a, m] * (Qp[m, 0] * J[b, 0] + Qp[m, 1] * J[b, 1] + Qp[m, 2] * J[b, 2])
    qr = cells.rows(q)
    return np.stack([qr[:, 0], qr[:, 1], qr[:, 1], qr[:, 2]], axis=1).reshape(-1, 2, 2)


def inner_datum_covariances(Qp: np.ndarray, X: np.ndarray, Q: np.ndarray, xyz: np.ndarray,
                            valid: np.ndarray, free: np.ndarray) -> np.ndarray:
    """The 3 x 3 covariance blocks of every window's model points and projection centres, S-transformed to
    the model's inner datum (the 7 similarity directions removed: the minimum-trace solution over its points
    and centres), padded (W, Pm + k, 3, 3): points first, then the k centres.

    From the window's own least squares with the points eliminated: ``Qp`` (W, Pm, 3, 3) the points' own
    blocks N_pp^-1 (0 where padded), ``X`` (W, Pm, F, 3) = -N_op N_pp^-1 and ``Q`` (W, F, F) the inverse of
    the reduced orientation system, both in the window's free unknowns (``free``, their indices among its 6k
    elements); ``xyz`` (W, Pm + k, 3) the coordinates, ``valid`` (W, Pm + k) which are real. The coordinates' covariance is C = D + F Q F^T (D the points' own blocks,
    F their and the centres' couplings to the orientation); S C S^T = (S F) Q (S F)^T + S D S^T (S = I - H M^-1
    H^T, M = H^T H), and only its 3 x 3 diagonal blocks are formed, with one batched product per window for every
    sum over the nodes."""
    W, Pm = Qp.shape[:2]
    k = xyz.shape[1] - Pm
    Fn = len(free)
    Nn = Pm + k
    # F (W, 3 Nn, Fn): the points' couplings (A_p = Qp N_po), then minus the centres' own elements
    F = np.zeros((W, Nn, 3, Fn))
    F[:, :Pm] = -np.swapaxes(X, 2, 3)
    for i, u in enumerate(free):
        if u % 6 < 3:
            F[:, Pm + u // 6, u % 6, i] = -1.0
    F = F.reshape(W, 3 * Nn, Fn)
    cen = (xyz * valid[..., None]).sum(axis=1) / valid.sum(axis=1)[:, None]
    x = (xyz - cen[:, None, :]) * valid[..., None]
    H = np.zeros((W, Nn, 3, 7))
    H[..., 0] = x
    H[..., 1:4] = -skew(x)
    for a in range(3):
        H[..., a, 4 + a] = valid
    Hn = H  # (W, Nn, 3, 7): every node's rows
    H = H.reshape(W, 3 * Nn, 7)
    Ht = np.ascontiguousarray(np.swapaxes(H, 1, 2))
    # M = H^T H is block diagonal for centred coordinates (sum x = 0, x x x = 0): sum |x|^2, sum (|x|^2 I - x x^T)
    # and n I, inverted block by block
    sq = (x * x).sum(axis=(1, 2))
    Minv = np.zeros((W, 7, 7))
    Minv[:, 0, 0] = 1.0 / sq
    Minv[:, 1:4, 1:4] = inverse_3x3_symmetric(sq[:, None, None] * np.eye(3) - np.swapaxes(x, 1, 2) @ x)[0]
    Minv[:, 4:, 4:] = np.eye(3) / valid.sum(axis=1)[:, None, None]
    HM = H @ Minv  # S = I - HM H^T, the projection onto the inner datum
    HMn = HM.reshape(W, Nn, 3, 7)
    # S C S^T = (S F) Q (S F)^T + S D S^T, D block diagonal: only the 3 x 3 diagonal blocks
    SF = F - HM @ (Ht @ F)
    SFQ = (SF @ Q).reshape(W, Nn, 3, Fn)
    CS = SFQ @ np.swapaxes(SF.reshape(W, Nn, 3, Fn), 2, 3)
    # S D S^T's blocks: D_i - G_i Y_i - (G_i Y_i)^T + G_i T G_i^T (G = HM, Y_i = H_i^T D_i, T = H^T D H) = D_i + Z_i
    # + Z_i^T with Z_i = G_i (T G_i^T / 2 - Y_i); D is the points' blocks (0 at the centres)
    Y = np.zeros((W, Nn, 7, 3))
    Y[:, :Pm] = np.swapaxes(Hn[:, :Pm], 2, 3) @ Qp
    T = np.swapaxes(Y, 1, 2).reshape(W, 7, 3 * Nn) @ H
    V = 0.5 * np.swapaxes((T @ np.swapaxes(HM, 1, 2)).reshape(W, 7, Nn, 3), 1, 2) - Y
    Z = HMn @ V
    CS += Z + np.swapaxes(Z, 2, 3)
    CS[:, :Pm] += Qp
    return CS


def equilibrated_condition(N: np.ndarray) -> np.ndarray:
    """Condition number of the Jacobi-scaled normal matrices ``D N D``, ``D = diag(N)^-1/2`` (batched).

    Scale-free: multiplying every weight by a factor, or changing the unit of an unknown, leaves it
    unchanged, so it judges the geometry and not the a-priori sigma or the amount of data (the
    unscaled condition grows with 1/sigma^2 and with the number of points). A zero diagonal (an
    unknown no observation touches) gives infinity.
    """
    d = np.diagonal(N, axis1=-2, axis2=-1)
    with np.errstate(all="ignore"):
        scale = np.where(d > 0, 1.0 / np.sqrt(d), 0.0)
    Ns = N * scale[..., :, None] * scale[..., None, :]
    # N is symmetric: its singular values are the moduli of its eigenvalues
    ev = np.abs(np.linalg.eigvalsh(Ns))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = ev.max(axis=-1) / ev.min(axis=-1)
    return np.where((d > 0).all(axis=-1), np.where(np.isnan(out), np.inf, out), np.inf)


def degenerate_condition(N: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``equilibrated_condition`` of the normal matrices ``N`` (batched) where it can reach
    DEGENERATE_CONDITION, else an upper bound of it below that, from ``Q = N^-1``: for a positive definite
    D N D (unit diagonal, F x F) lambda_max <= its trace F and 1 / lambda_min <= trace((D N D)^-1)
    = sum_i Q_ii N_ii. The bound costs a few products; the eigenvalues are computed only where it is not
    below the threshold (or not finite, as for a singular N)."""
    dn = np.diagonal(N, axis1=-2, axis2=-1)
    with np.errstate(all="ignore"):
        bound = N.shape[-1] * (np.diagonal(Q, axis1=-2, axis2=-1) * dn).sum(axis=-1)
        out = np.where(np.isfinite(bound) & (bound >= 1.0) & (dn > 0).all(axis=-1), bound, np.inf)
    doubt = np.flatnonzero(~(out < DEGENERATE_CONDITION))
    if len(doubt):
        out[doubt] = equilibrated_condition(N[doubt])
    return out


ITERATION_CAP_ACCEPT = 1e-5  # at the iteration cap a window whose last change is below this (model units / rad) is kept
DEGENERATE_CONDITION = 1e12  # equilibrated condition above which a window's geometry counts as degenerate


def _initial_eo(batch: WindowBatch) -> np.ndarray:
    """Centres along the flight direction (photo s at X = s, Y = s tan psi), kappa from 2D
    similarities of the common points."""
    k, W = batch.k, len(batch.photos)
    f = reference_photo(k)
    eo = np.zeros((W, k, 6))
    eo[:, :, 0] = np.arange(k)
    eo[:, :, 1] = (np.arange(k)[None, :] - f) * np.tan(batch.psi)[:, None]
    P = len(batch.pt_window)
    # coordinates of each point on each slot (nan where not seen)
    grid = np.full((P, k, 2), np.nan)
    grid[batch.pt, batch.slot] = batch.xy
    pw = batch.pt_window
    kappa = np.zeros((W, k))
    for a, b in [(s - 1, s) for s in range(f + 1, k)] + [(s + 1, s) for s in range(f - 1, -1, -1)]:
        rel = _relative_kappa(grid[:, a], grid[:, b], pw, W)
        kappa[:, b] = kappa[:, a] + rel
    eo[:, :, 5] = kappa
    return eo


def _relative_kappa(xa, xb, pw, W) -> np.ndarray:
    """Per window, the rotation of a 2D similarity taking the points on photo a to photo b (rad)."""
    ok = np.isfinite(xa[:, 0]) & np.isfinite(xa[:, 1]) & np.isfinite(xb[:, 0]) & np.isfinite(xb[:, 1])
    n = np.bincount(pw[ok], minlength=W).astype(float)
    n_safe = np.maximum(n, 1)
    ma = np.stack([np.bincount(pw[ok], weights=xa[ok, i], minlength=W) for i in range(2)], 1) / n_safe[:, None]
    mb = np.stack([np.bincount(pw[ok], weights=xb[ok, i], minlength=W) for i in range(2)], 1) / n_safe[:, None]
    a = xa[ok] - ma[pw[ok]]
    b = xb[ok] - mb[pw[ok]]
    # x_b = R(kappa) x_a with R = [[c, s], [-s, c]]: s ~ sum(a_y b_x - a_x b_y), c ~ sum(a.b)
    c = np.bincount(pw[ok], weights=a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1], minlength=W)
    s = np.bincount(pw[ok], weights=a[:, 1] * b[:, 0] - a[:, 0] * b[:, 1], minlength=W)
    return np.where(n >= 2, np.arctan2(s, c), 0.0)


def _initial_points(batch: WindowBatch, eo: np.ndarray) -> np.ndarray:
    """Approximate model coordinates by the paper's intersection formula.

    For a stereogram (') and ('') with rectified image vectors (x*, y*, z*) = M^T (x, y, -c):
    Z = ((X0'' - X0') z*' z*'' + Z0' x*' z*'' - Z0'' x*'' z*') / (x*' z*'' - x*'' z*'),
    then X and Y from the first ray. The pair used is (reference photo, another) where possible.
    """
    k = batch.k
    f = reference_photo(k)
    P = len(batch.pt_window)
    R = rotation_matrix(eo[..., 3:]).reshape(-1, 3, 3)[batch.win * k + batch.slot]  # (n, 3, 3): M of every image
    rect = (np.column_stack([batch.xy, -batch.focal])[:, None, :] @ R)[:, 0]  # M^T (x, y, -c)
    rays = np.full((P, k, 3), np.nan)
    use = batch.use
    rays[batch.pt[use], batch.slot[use]] = rect[use]
    C = eo[batch.pt_window, :, :3]  # (P, k, 3)
    # choose the ray pair: first = reference photo when seen, else the lowest slot seen; second = the
    # seen slot farthest (in base) from the first
    seen = np.isfinite(rays[..., 0])
    first = np.zeros(P, np.intp)  # the lowest slot seen (slots are few: loops over them, not argmax)
    for s_ in range(k - 1, -1, -1):
        first[seen[:, s_]] = s_
    first[seen[:, f]] = f
    second, far = np.zeros(P, np.intp), np.full(P, -1)
    for s_ in range(k):
        dist = np.where(seen[:, s_], np.abs(s_ - first), -1)
        better = dist > far  # the first of the farthest
        second[better], far[better] = s_, dist[better]
    ar = np.arange(P)
    r1, r2 = rays[ar, first], rays[ar, second]
    c1, c2 = C[ar, first], C[ar, second]
    with np.errstate(all="ignore"):
        den = r1[:, 0] * r2[:, 2] - r2[:, 0] * r1[:, 2]
        Z = ((c2[:, 0] - c1[:, 0]) * r1[:, 2] * r2[:, 2] + c1[:, 2] * r1[:, 0] * r2[:, 2]
             - c2[:, 2] * r2[:, 0] * r1[:, 2]) / den
        lam = (Z - c1[:, 2]) / r1[:, 2]
    X = c1[:, 0] + lam * r1[:, 0]
    Y = c1[:, 1] + lam * r1[:, 1]
    pts = np.column_stack([X, Y, Z])
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():  # no x-parallax: put the point at a nominal depth under the first photo
        depth = 1.0 / max(np.tan(0.3), 1e-3)
        pts[bad] = c1[bad] + r1[bad] * (depth / np.maximum(np.abs(r1[bad, 2:3]), 1e-9))
        pts[~np.isfinite(pts)] = 0.0
    return pts


def _bounds(group: np.ndarray, n: int) -> list[int]:
    """Where the items of every group 0..n-1 start in ``group`` (sorted ascending), and the end: n + 1 values."""
    return np.searchsorted(group, np.arange(n + 1)).tolist()


def _finish(obs, batch, config, state, rejected, seconds, rejected_axis, rejected_w, found) -> WindowRun:
    k = batch.k
    W = len(batch.photos)
    eo_model = state["eo"]
    # undo the in-plane turn: M_true = R3(-theta) M'
    theta = batch.theta
    c, s = np.cos(theta), np.sin(theta)
    Rz_neg = rotation_matrix(np.column_stack([np.zeros(W), np.zeros(W), -theta]))
    M = rotation_matrix(eo_model[..., 3:])
    M_true = Rz_neg[:, None] @ M
    eo_true = eo_model.copy()
    eo_true[..., 3:] = angles_from_matrix(M_true)
    # residuals and reliability back into the true photo axes (the weights are isotropic, so the
    # rotation is exact); the flight-axis redundancy numbers (along = x-parallax) are kept too
    v, q = state["v"], state["q"]
    cw, sw = c[batch.win], s[batch.win]
    v_true = np.column_stack([cw * v[:, 0] - sw * v[:, 1], sw * v[:, 0] + cw * v[:, 1]])
    cc, ss, cs2 = cw * cw, sw * sw, cw * sw * (q[:, 0, 1] + q[:, 1, 0])  # the diagonal of R q R^T
    q_diag = np.column_stack([cc * q[:, 0, 0] - cs2 + ss * q[:, 1, 1], ss * q[:, 0, 0] + cs2 + cc * q[:, 1, 1]])
    wgt = 1.0 / batch.sigma ** 2
    use = state["use"]  # as solved: without rejected images and without points left with one ray
    r = np.where(use[:, None], np.clip(1.0 - q_diag * wgt[:, None], 0, 1), 0.0)
    r_flight = np.where(use[:, None], state["r"], 0.0)
    sigma = np.broadcast_to(batch.sigma[:, None], r.shape)
    w_true = standardised_residuals(v_true, sigma, r)
    mdb = minimal_detectable_blunder(sigma, r, config.alpha)
    rays_all = np.bincount(batch.pt[use], minlength=len(batch.pt_window))
    inactive = ~obs.active[batch.obs_index]
    windows = []
    notes: list[str] = []
    fixed = datum_mask(k)
    unknowns = (~fixed).sum(axis=1).tolist()
    # per window: its model points of the solution (>= 2 rays), images per slot, rejected rows
    model_pts = np.flatnonzero(rays_all >= 2)
    pts_of = _bounds(batch.pt_window[model_pts], W)
    images = np.bincount(batch.win[use] * k + batch.slot[use], minlength=W * k).reshape(W, k).tolist()
    rej_rows = np.flatnonzero(rejected)
    rej_of = _bounds(batch.win[rej_rows], W)
    ids_all = np.array(obs.photo_ids, dtype=object)[batch.photos].tolist()
    names_all = np.array(obs.point_ids, dtype=object)[batch.pt_global[model_pts]].tolist()
    rays_model, points_model = rays_all[model_pts], state["points"][model_pts]
    turn_deg = np.degrees(theta)
    quarters = (np.round(turn_deg / 90.0).astype(int) % 2).tolist()  # a quarter turn swaps x and y
    kind = WINDOW_NAMES.get(k, f"{k}-window")
    turn_list = turn_deg.tolist()
    flags = zip(state["converged"].tolist(), state["diverged"].tolist(), state["bad_depth"].tolist(),
                state["last_step"].tolist(), state["cond"].tolist(), state["sigma0"].tolist(),
                state["redundancy"].tolist())
    iterations = int(state["iterations"])
    for wi, (conv, diverged, bad_depth, last_step, cond, sigma0, redundancy) in enumerate(flags):
        seg = slice(pts_of[wi], pts_of[wi + 1])
        ids = ids_all[wi]
        counts = [{"photo": p_, "unknowns": u_, "images": m_, "equations": 2 * m_}
                  for p_, u_, m_ in zip(ids, unknowns, images[wi])]
        rej = [(obs.photo_ids[obs.photo_index[batch.obs_index[i]]], obs.point_ids[batch.pt_global[batch.pt[i]]],
                "xy"[rejected_axis[i] ^ quarters[wi]], float(rejected_w[i]))
               for i in rej_rows[rej_of[wi]:rej_of[wi + 1]]] if rej_of[wi] < rej_of[wi + 1] else []
        msg = ""
        if diverged:
            msg = f"{WINDOW_NAMES.get(k)} {window_label(ids)}: the solution diverged (check the measurements and the photo order)"
        elif bad_depth:
            msg = f"{WINDOW_NAMES.get(k)} {window_label(ids)}: points behind a camera (the solution diverged or the photos are not in order)"
        elif not conv and last_step < ITERATION_CAP_ACCEPT:
            conv = True  # the cap is reached, but the solution no longer moves: usable, with a warning
            notes.append(f"{WINDOW_NAMES.get(k)} {window_label(ids)}: iteration cap of {config.max_iterations} reached; "
                         f"the last change was {last_step:.1e} (model units / rad), accepted")
        elif not conv:
            msg = (f"{WINDOW_NAMES.get(k)} {window_label(ids)}: did not converge in {iterations} iterations "
                   f"(the last change was {last_step:.1e} model units / rad)")
        elif cond > DEGENERATE_CONDITION:
            msg = (f"{WINDOW_NAMES.get(k)} {window_label(ids)}: degenerate geometry (condition of the scaled normal "
                   f"equations {cond:.1e})")
            conv = False
        windows.append(WindowSolution(
            index=wi, photo_ids=ids, kind=kind, converged=conv, iterations=iterations, sigma0=sigma0,
            redundancy=redundancy, eo=eo_true[wi], point_ids=names_all[seg], points=points_model[seg],
            point_rays=rays_model[seg], counts=counts, message=msg, rejected=rej, model_turn_deg=turn_list[wi]))
    quarter_obs = (np.round(np.degrees(theta[batch.win]) / 90.0).astype(int) % 2).astype(np.int8)
    cov = _model_covariances(batch, state, model_pts, pts_of) if config.model_covariances else None
    arrays = WindowArrays(obs.photo_ids, obs.point_ids, batch.photos, eo_true, np.asarray(pts_of, np.intp),
                          batch.pt_global[model_pts], points_model, rays_model)
    return WindowRun(k=k, windows=windows, obs_index=batch.obs_index, win=batch.win, v_mm=v_true, r=r, w=w_true,
                     mdb_mm=mdb, rejected=rejected, rejected_axis=rejected_axis ^ quarter_obs, inactive=inactive,
                     seconds=seconds, r_flight=r_flight, found=found, iteration_notes=notes, model_covariances=cov,
                     arrays=arrays)


def _model_covariances(batch: WindowBatch, state: dict, model_pts: np.ndarray, bounds: list[int]) -> np.ndarray:
    """Every window's model covariance in its inner datum (:func:`inner_datum_covariances`) from the
    cofactors of its final solution: the model points (``model_pts``, by window, ``bounds``) then the centres."""
    k, W = batch.k, len(batch.photos)
    counts = np.diff(bounds)
    Pm = int(counts.max(initial=0))
    pw = batch.pt_window[model_pts]
    local = np.arange(len(model_pts)) - np.repeat(np.asarray(bounds[:-1]), counts)
    Qp = np.zeros((W, Pm, 3, 3))
    Qp[pw, local] = state["Qp"][model_pts]
    F = state["Qf"].shape[1]
    X = np.zeros((W, Pm, F, 3))
    X[pw, local] = state["X"][model_pts]
    xyz = np.zeros((W, Pm + k, 3))
    xyz[pw, local] = state["points"][model_pts]
    xyz[:, Pm:] = state["eo"][..., :3]
    valid = np.zeros((W, Pm + k), bool)
    valid[pw, local] = True
    valid[:, Pm:] = True
    free = np.flatnonzero(~datum_mask(k).ravel())
    out = np.empty((W, Pm + k, 3, 3))
    for w0 in range(0, W, COVARIANCE_CHUNK):  # independent windows: in chunks, for the temporaries' size
        w = slice(w0, w0 + COVARIANCE_CHUNK)
        out[w] = inner_datum_covariances(Qp[w], X[w], state["Qf"][w], xyz[w], valid[w], free)
    return out

