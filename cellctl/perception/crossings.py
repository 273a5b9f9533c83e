"""Sub-pixel crossings (step 4 of cellctl.perception.robust): the centre of bar evidence on short
profiles across each bar at several places along it, a line fitted through those centres per bar
(local direction, so perspective and curvature are followed), the two lines intersected
(refine_crossings); fits still moving get another pass (settle_crossings); failed ones are refitted
from where they went or with their fitted neighbour's directions, and kept only if self-consistent
(retry_crossings); a crossing whose one family holds under SAME_BAR_SHARE of the other's evidence is
none. fit_crossings runs the three passes on one Crossings table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, NamedTuple, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from cellctl.perception.common import nanmedian_rows

SETTLE_PASSES = 1  # passes after the first for crossings still moving (settle_crossings)
RETRY_RESIDUAL_PX = 0.5  # a refitted crossing's profile centres lie within this (rms) of the fitted bar lines
STABLE_PX = 0.5  # a refitted crossing (retry_crossings) must move less than this on a second pass
SAME_BAR_SHARE = 0.5  # the two bars of a crossing integrate to at least this share of each other's evidence
MAX_ACROSS_WIDTHS = 1.6  # profiles holding more evidence than this many bar widths (bar px + 1.5) hold no single bar
ACROSS_SAMPLES = 13  # samples on each profile across a bar
ACROSS_STEPS = np.linspace(-1.0, 1.0, ACROSS_SAMPLES)  # ... times the profile's half width
PROFILE_POSITIONS = np.linspace(-1.0, 1.0, 8)  # profiles along a bar, times their reach, both sides
TURNS_DEG = (-20.0, 0.0, 20.0)  # line filters turned this much from each family's direction (robust)


class Fit(NamedTuple):
    """One refine_crossings pass: centres (N, 2), bar directions (N, 2 families, 2), valid (N,), the
    bars' apparent widths (N, 2 families, px)."""

    centres: NDArray[np.float64]
    directions: NDArray[np.float64]
    valid: NDArray[np.bool_]
    widths_px: NDArray[np.float64]


@dataclass
class Crossings:
    """The crossings the fitting passes share, one row each. candidates (N, 2): where the line filters
    found them; centres (N, 2) and directions (N, 2 families, 2): the current fit (the candidate's
    where none holds); ok (N,): fitted; pitch_px, bar_px (N,): the local scale (retry_crossings gives a
    failed crossing its nearest fitted one's); first (a Fit): the first pass, from the candidates.
    settle_crossings and retry_crossings change centres, directions, ok, pitch_px and bar_px in place."""

    candidates: NDArray[np.float64]
    centres: NDArray[np.float64]
    directions: NDArray[np.float64]
    ok: NDArray[np.bool_]
    pitch_px: NDArray[np.float64]
    bar_px: NDArray[np.float64]
    first: Fit

    def fitted(self) -> Crossings:
        """The fitted rows only (copies)."""
        ok = self.ok
        f = self.first
        first = Fit(f.centres[ok], f.directions[ok], f.valid[ok], f.widths_px[ok])
        return replace(
            self,
            candidates=self.candidates[ok],
            centres=self.centres[ok],
            directions=self.directions[ok],
            ok=self.ok[ok],
            pitch_px=self.pitch_px[ok],
            bar_px=self.bar_px[ok],
            first=first,
        )


def fit_crossings(
    evidence: NDArray[np.float32],
    candidates: NDArray[np.float64],
    directions: NDArray[np.float64],
    pitch_px: NDArray[np.float64],
    bar_px: NDArray[np.float64],
) -> Crossings:
    """The first pass from the candidates (kept where valid, within 0.3 pitch of the candidate and in
    the image), then settle_crossings and retry_crossings; every candidate's row, ok where fitted."""
    first = refine_crossings(evidence, candidates, directions, pitch_px, bar_px)
    moved = np.linalg.norm(first.centres - candidates, axis=1)
    ok = first.valid & (moved < 0.3 * pitch_px) & in_image(first.centres, evidence.shape)
    crossings = Crossings(
        candidates,
        np.where(ok[:, None], first.centres, candidates),  # new arrays: the passes below write in place
        np.where(ok[:, None, None], first.directions, directions),
        ok,
        pitch_px,
        bar_px,
        first,
    )
    settle_crossings(evidence, crossings)
    retry_crossings(evidence, crossings)
    return crossings


def _sample(image: NDArray[np.float32], x: NDArray[Any], y: NDArray[Any]) -> NDArray[np.float32]:
    """Bilinear samples of image at float positions (x, y) (two arrays of one shape); outside = 0."""
    shape = x.shape
    count = x.size
    columns = max(1, min(4096, count))  # cv2.remap maps must stay below 32767 on each side; no padding for a few
    maps = np.zeros((2, -(-count // columns) * columns), np.float32)
    maps[0, :count], maps[1, :count] = x.ravel(), y.ravel()
    map_x, map_y = maps[0].reshape(-1, columns), maps[1].reshape(-1, columns)
    values = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return cast("NDArray[np.float32]", values.reshape(-1)[:count].reshape(shape))


def _perp(vectors: NDArray[Any]) -> NDArray[Any]:
    return np.stack([-vectors[..., 1], vectors[..., 0]], axis=-1)


def refine_crossings(
    evidence: NDArray[np.float32],
    centres: NDArray[np.float64],
    directions: NDArray[np.float64],
    pitch_px: NDArray[np.float64],
    bar_px: NDArray[np.float64],
    max_residual_px: NDArray[np.float64] | None = None,
    spacing_px: NDArray[np.float64] | None = None,
    min_bar_px: NDArray[np.float64] | None = None,
    whole_profiles: bool = False,
) -> Fit:
    """One pass of centre-line fitting (a Fit): new centres (N, 2), local directions (N, 2 families, 2), valid
    (N,), and the bars' apparent widths in pixels (N, 2 families; the evidence integrated across each bar).
    max_residual_px (N,): stricter, for doubtful crossings: also invalid where the profile centres scatter
    about either fitted line by more (rms) or where a bar is measured on one side of the crossing only.
    spacing_px (N, 2 families): the distance to the next crossing along each bar where known (inf where
    not): the profiles along a bar stop short of the next crossing's footprint. min_bar_px (N, 2 families):
    the least evidence integrated across a bar for a profile to count (default 0.35 bar px). whole_profiles:
    the profiles start where their ends, not only their centres, are clear of the other bar (retry_crossings:
    where the bars meet at 60 deg a profile next to a bar reaches it with one end, which fails its strict checks).

    For each family, profiles across the bar at positions t along it (clear of the other bar's core);
    the evidence-weighted centre of each profile is a point of the bar's centre line; a weighted line
    fit of centre offset against t gives the bar's line near the crossing.
    """
    n = len(centres)
    positions = PROFILE_POSITIONS
    # both families at once: axis 1 is the family
    along = directions  # (N, 2, 2)
    across = _perp(along)
    other = directions[:, ::-1]
    sine = np.abs(along[..., 0] * other[..., 1] - along[..., 1] * other[..., 0]).clip(0.3, 1.0)  # (N, 2)
    cosine = np.abs((along * other).sum(axis=2))  # (N, 2)
    half_width = np.minimum(bar_px + 2.5, 0.35 * pitch_px)
    # half the other bar's footprint along this bar (and the next crossing's, below): with whole_profiles for
    # a whole profile, whose end reaches the other bar half_width cos / sin sooner than its centre where the
    # bars meet at an angle other than 90 deg (first passes keep the centres' footprint: their fits stay as tuned)
    core = (0.5 * bar_px[:, None] + 1.5 + (half_width[:, None] * cosine if whole_profiles else 0.0)) / sine
    reach = np.repeat(0.4 * pitch_px[:, None], 2, axis=1)
    if spacing_px is not None:
        reach = np.minimum(reach, spacing_px - core - 1.5)
    reach = np.maximum(reach, core + 3.0)
    t = np.sign(positions) * (core[..., None] + np.abs(positions) * (reach - core)[..., None])  # (N, 2, T)
    s = ACROSS_STEPS[None, :] * half_width[:, None]  # (N, K)
    # the samples' x and y (N, 2, T, K) apart: numpy broadcasts slowly onto a last axis of 2
    x, y = (
        centres[:, None, None, None, i]
        + t[..., None] * along[:, :, None, None, i]
        + s[:, None, None, :] * across[:, :, None, None, i]
        for i in range(2)
    )
    profile = _sample(evidence, x, y)  # (N, 2, T, K)
    weight = profile.sum(axis=3)
    ds = (2.0 * half_width / (ACROSS_SAMPLES - 1))[:, None, None]
    offset = (profile * s[:, None, None, :]).sum(axis=3) / np.maximum(weight, 1e-6)
    low_end = np.maximum(profile[..., 0], profile[..., 1])
    high_end = np.maximum(profile[..., -2], profile[..., -1])
    # a bar crossing a profile integrates to about its width and the blur on both sides (bar px + 1.5,
    # 0.6-1.1 of it seen); a profile holding far more runs along a bar (a start between bars, turned
    # a whole step)
    integral = weight * ds
    enough = (integral > 0.35 * bar_px[:, None, None]) & (integral < MAX_ACROSS_WIDTHS * (bar_px[:, None, None] + 1.5))
    if min_bar_px is not None:
        enough &= integral >= min_bar_px[..., None]
    good = enough & (np.maximum(low_end, high_end) < 0.5)
    count = good.sum(axis=2)  # (N, 2)
    valid = (count >= 3).all(axis=1)
    widths = nanmedian_rows(np.where(good, integral, np.nan).reshape(2 * n, -1)).reshape(n, 2)
    # a mesh's two bars at a crossing are of one diameter (or near it): a family whose profiles hold less
    # than SAME_BAR_SHARE of the other's evidence holds no bar (a faint trace in a hole)
    valid &= ~(widths.min(axis=1) < SAME_BAR_SHARE * widths.max(axis=1))
    # too few clean profiles for a valid fit (the start was off across the bar, or turned, so the bar
    # touches one end of the profiles): the line through the profiles clear at one end at least still
    # leads towards the bar (those full at both run along another bar), so a failed crossing's result
    # is a better start for another pass (retry_crossings)
    one_sided = enough & (np.minimum(low_end, high_end) < 0.5)
    rough = (count < 3) & (one_sided.sum(axis=2) > count)
    w = np.where(rough[..., None], one_sided, good).astype(float)
    # weighted least squares offset = o + m t
    sw = np.maximum(w.sum(axis=2), 1e-9)
    mean_t = (w * t).sum(2) / sw
    mean_o = (w * offset).sum(2) / sw
    var_t = (w * (t - mean_t[..., None]) ** 2).sum(2)
    cov = (w * (t - mean_t[..., None]) * (offset - mean_o[..., None])).sum(2)
    slope = np.where(var_t > 1e-6, cov / np.maximum(var_t, 1e-6), 0.0)
    intercept = mean_o - slope * mean_t
    if max_residual_px is not None:
        residual = np.where(good, offset - intercept[..., None] - slope[..., None] * t, 0.0)
        rms = np.sqrt((residual**2).sum(2) / sw)
        # and the bar measured at two places at least on each side of the crossing, as far as that
        # side lies in the image (a crossing at the border shows its bars on one side only)
        mid = np.stack([x[..., ACROSS_SAMPLES // 2], y[..., ACROSS_SAMPLES // 2]], axis=-1)  # (N, 2, T, 2) centres
        in_view = in_image(mid.reshape(-1, 2), evidence.shape).reshape(mid.shape[:-1])
        for side in (positions < 0, positions > 0):
            wanted = np.minimum(2, in_view[..., side].sum(2))
            valid &= (good[..., side].sum(2) >= wanted).all(axis=1)
        valid &= (rms <= max_residual_px[:, None]).all(axis=1)
    lines_point = centres[:, None, :] + intercept[..., None] * across
    direction = along + slope[..., None] * across
    lines_dir = direction / np.linalg.norm(direction, axis=2, keepdims=True)
    # intersect p_a + x d_a = p_b + y d_b
    d_a, d_b = lines_dir[:, 0], lines_dir[:, 1]
    determinant = d_a[:, 0] * (-d_b[:, 1]) - d_a[:, 1] * (-d_b[:, 0])
    apart = np.abs(determinant) > 0.3
    valid &= apart
    rhs = lines_point[:, 1] - lines_point[:, 0]
    x = (rhs[:, 0] * (-d_b[:, 1]) - rhs[:, 1] * (-d_b[:, 0])) / np.where(apart, determinant, 1.0)
    new_centres = lines_point[:, 0] + x[:, None] * d_a
    return Fit(new_centres, lines_dir, valid, widths)


def in_image(points: NDArray[np.float64], shape: tuple[int, ...]) -> NDArray[np.bool_]:
    """Which points (N, 2) lie on the image's pixel centres' span: a crossing beyond the border, fitted
    from its bars' ends in the image, is not measured there."""
    return (points >= 0).all(axis=1) & (points[:, 0] <= shape[1] - 1) & (points[:, 1] <= shape[0] - 1)


def settle_crossings(evidence: NDArray[np.float32], crossings: Crossings) -> None:
    """Further passes, in place, for the fitted crossings whose first pass moved them by STABLE_PX or
    more (up to SETTLE_PASSES): a pass moves a crossing only part of the way where its start was a few
    pixels off, so that two candidates of one crossing would end up pixels apart; a pass that fails
    (or strays 0.3 pitch from the candidate) leaves the last valid fit."""
    c = crossings
    moved_px = np.linalg.norm(c.first.centres - c.candidates, axis=1)
    active = np.flatnonzero(c.ok & (moved_px >= STABLE_PX))
    for _ in range(SETTLE_PASSES):
        if len(active) == 0:
            return
        new_centres, new_dirs, valid, _ = refine_crossings(
            evidence, c.centres[active], c.directions[active], c.pitch_px[active], c.bar_px[active]
        )
        valid &= np.linalg.norm(new_centres - c.candidates[active], axis=1) < 0.3 * c.pitch_px[active]
        valid &= in_image(new_centres, evidence.shape)
        step = np.linalg.norm(new_centres - c.centres[active], axis=1)
        c.centres[active[valid]], c.directions[active[valid]] = new_centres[valid], new_dirs[valid]
        active = active[valid & (step >= STABLE_PX)]


def retry_crossings(evidence: NDArray[np.float32], crossings: Crossings) -> None:
    """Refit, in place, the crossings whose first fit failed (ok False), from two other starts, at the
    scale (pitch_px, bar_px: set in place) of their nearest fitted crossing:

    - with the bar directions of their nearest fitted neighbour: where a bar leaves the image or
      perspective turns it, the line filters' best turn can be off by a whole step (20 deg) and the
      profiles then miss the bar;
    - from where their failed fit went (the first pass's centres and directions): a candidate from the
      half-resolution filters can lie a few pixels off a bar's centre line, or its direction up to half
      a turn step off it, so that a wide bar touches the ends of the profiles across it: the fit moves
      towards the bar but too few of its profiles were clean to trust it; another pass from there sees
      them clean.
    A refit is accepted only if it is self-consistent (refine_crossings' strict form: profile centres on
    the fitted lines, each bar measured on both sides; its profiles wholly clear of the other bar), stays
    put when refitted once more (a fit between crossings or across the wrong bar does not), lies within
    0.3 pitch of the candidate and shows bars at least half as strong (evidence integrated across them,
    the first pass's widths) as its nearest fitted crossing does (else, relative to bar_px, as the
    fitted ones do): faint evidence in a hole (noise, a mixed-pixel trace) is no bar. The two refits run
    side by side (_refit: one refine_crossings call per pass for both; a crossing the first accepts keeps
    that fit)."""
    c = crossings
    widths_px = c.first.widths_px
    failed, fitted = np.flatnonzero(~c.ok), np.flatnonzero(c.ok)
    if len(failed) == 0:
        return
    min_bar_px = 0.5 * c.bar_px[:, None] * np.ones(2)
    groups: list[Refit] = []
    if len(fitted):
        measured = nanmedian_rows((widths_px[fitted] / c.bar_px[fitted, None]).T)
        strength = np.where(np.isfinite(measured), measured, 1.0)
        distance = np.linalg.norm(c.candidates[failed, None] - c.centres[None, fitted], axis=2)
        neighbour = fitted[np.argmin(distance, axis=1)]
        # the scale of the nearest fitted crossing (in place): a candidate in a hole takes its own from
        # the background seen there, which shrinks its pitch and bar widths (and with them its profiles)
        c.pitch_px[failed], c.bar_px[failed] = c.pitch_px[neighbour], c.bar_px[neighbour]
        min_bar_px = 0.5 * strength[None, :] * c.bar_px[:, None]
        # as measured at the nearest fitted crossing where it was
        near_widths = widths_px[neighbour]
        min_bar_px[failed] = np.where(np.isfinite(near_widths), 0.5 * near_widths, min_bar_px[failed])
        # only where a family's direction is a turn step off its neighbour's
        agreement = np.abs((c.directions[failed] * c.directions[neighbour]).sum(axis=2)).min(axis=1)
        turned = agreement < math.cos(math.radians(0.5 * (TURNS_DEG[1] - TURNS_DEG[0])))
        index = failed[turned]
        groups.append(Refit(index, c.candidates[index], c.directions[neighbour[turned]], min_bar_px[index], 1))
    groups.append(Refit(failed, c.first.centres[failed], c.first.directions[failed], min_bar_px[failed], 3))
    _refit(evidence, c, groups)


class Refit(NamedTuple):
    """One of retry_crossings' refits: the crossings (rows of the Crossings table), their starts
    (centres (M, 2), directions (M, 2, 2)), the least evidence across each bar (M, 2; refine_crossings'
    min_bar_px) and the unchecked passes before the checks."""

    rows: NDArray[np.int64]
    centres: NDArray[np.float64]
    directions: NDArray[np.float64]
    min_bar_px: NDArray[np.float64]
    free_passes: int


def _refit(evidence: NDArray[np.float32], crossings: Crossings, refits: list[Refit]) -> None:
    """retry_crossings' refits, each after up to its free_passes unchecked passes (a fit far off converges
    over a few; a refit's stop once none of its crossings moves by STABLE_PX), then checked twice; the
    accepted ones in place, an earlier refit's first. The refits' passes run as one refine_crossings call
    each (its rows are computed apart: a crossing's fit does not depend on the others in the call; an
    unchecked pass is one with no residual bound and no least evidence); the spacing along the bars is
    the table's before any is accepted."""
    c = crossings
    live = [r for r in refits if len(r.rows)]
    starts = [(r.centres, r.directions) for r in live]
    spacing = [spacing_along(c.centres, r.centres, r.directions, 0.25 * c.pitch_px[r.rows]) for r in live]
    free = [r.free_passes for r in live]
    stage = ["free" if f > 0 else "check" for f in free]  # then "again", "done"
    checked: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]] = [
        (np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0, np.bool_)) for _ in live
    ]
    while any(st != "done" for st in stage):
        now = [k for k, st in enumerate(stage) if st != "done"]
        index = np.concatenate([live[k].rows for k in now])
        centres = np.concatenate([starts[k][0] if stage[k] != "again" else checked[k][0] for k in now])
        dirs = np.concatenate([starts[k][1] if stage[k] != "again" else checked[k][1] for k in now])
        bound = {"free": np.inf, "check": RETRY_RESIDUAL_PX, "again": 99.0}
        residual = np.concatenate([np.full(len(live[k].rows), bound[stage[k]]) for k in now])
        least = np.concatenate([live[k].min_bar_px * (stage[k] != "free") for k in now])
        moved_to, new_dirs, valid, _ = refine_crossings(
            evidence,
            centres,
            dirs,
            c.pitch_px[index],
            c.bar_px[index],
            residual,
            np.concatenate([spacing[k] for k in now]),
            least,
            whole_profiles=True,
        )
        row = 0
        for k in now:
            rows = slice(row, row + len(live[k].rows))
            row = rows.stop
            if stage[k] == "free":
                settled = np.linalg.norm(moved_to[rows] - starts[k][0], axis=1).max() < STABLE_PX
                starts[k] = (moved_to[rows], new_dirs[rows])
                free[k] -= 1
                stage[k] = "check" if settled or free[k] == 0 else "free"
            elif stage[k] == "check":
                ok = valid[rows] & in_image(moved_to[rows], evidence.shape)
                ok &= (
                    np.linalg.norm(moved_to[rows] - c.candidates[live[k].rows], axis=1) < 0.3 * c.pitch_px[live[k].rows]
                )
                checked[k] = (moved_to[rows], new_dirs[rows], ok)
                stage[k] = "again"
            else:
                again_ok = valid[rows] & (np.linalg.norm(moved_to[rows] - checked[k][0], axis=1) < STABLE_PX)
                checked[k] = (checked[k][0], checked[k][1], checked[k][2] & again_ok)
                stage[k] = "done"
    for k, refit in enumerate(live):
        new_centres, new_dirs_k, accepted = checked[k]
        accepted = accepted & ~c.ok[refit.rows]  # an earlier refit's acceptance stands
        at = refit.rows[accepted]
        c.centres[at], c.directions[at], c.ok[at] = new_centres[accepted], new_dirs_k[accepted], True


def spacing_along(
    points: NDArray[np.float64], centres: NDArray[np.float64], directions: NDArray[np.float64], same_px: NDArray[Any]
) -> NDArray[np.float64]:
    """(M, 2 families): distance from each of centres (M, 2) to the nearest of points (N, 2) along each of
    its bar directions (M, 2, 2), i.e. the next crossing on that bar (inf where none); points nearer than
    same_px (M,) are the same crossing. Seen steeply, the crossings along the foreshortened bars lie far
    closer than the pitch at their distance (0.4 of it on the far side of a 50 deg view)."""
    offsets = points[None, :, :] - centres[:, None, :]  # (M, N, 2)
    spacing = np.full((len(centres), 2), np.inf)
    for family in range(2):
        d = directions[:, family]
        along = np.abs(offsets[..., 0] * d[:, None, 0] + offsets[..., 1] * d[:, None, 1])
        across = np.abs(offsets[..., 0] * d[:, None, 1] - offsets[..., 1] * d[:, None, 0])
        on_bar = (along > same_px[:, None]) & (across < 2.0 + 0.2 * along)
        spacing[:, family] = np.where(on_bar, along, np.inf).min(axis=1, initial=np.inf)
    return spacing
