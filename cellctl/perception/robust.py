"""Robust grid point extraction: scale from pitch, bar diameter and distance; any rotation; sub-pixel.

extract_robust runs the stages mesh_in_view (1-2), crossing_candidates_in (3), perspective_ratio and
fit_crossings (4), bar_size_m and seen_crossings (5), grid_in_space (6). Steps (each a small function):
1. bar evidence (bar_evidence): the local background is a grey closing of the depth image with a
   kernel wider than a bar and narrower than a mesh hole (first from the mesh's near distance,
   near_distance: a wall folded past the unambiguous range in front of the mesh is left out); a
   pixel's contrast is how far it lies in front of it, counted only above MIN_GAP_M and five sigmas
   of the local depth noise (contrast_floor); the evidence S in [0, 1] is that contrast over the
   local mesh-to-background gap, so mixed pixels at the bar edges count partly and symmetrically on
   both sides of a bar;
2. the two bar directions from a histogram of edge orientations (bar_directions; any in-plane
   rotation) and, without a design pitch, the bars' spacing in pixels (projected_period_px);
3. line filters along each family at half resolution, turned +-20 deg as well (crossing_candidates;
   thin bars' 2 x 2 straddle loss undone, of equally strong turns the least turned); crossings are
   local maxima of the smaller of the two responses;
4. sub-pixel crossing (cellctl.perception.crossings: fit_crossings passes one Crossings table through
   refine_crossings, settle_crossings and retry_crossings): the centre of bar evidence on short
   profiles across each bar at several places along it, a line fitted through those centres per bar
   (local direction, so perspective and curvature are followed), the two lines intersected; fits
   still moving get another pass; failed ones are refitted from where they went or with their fitted
   neighbour's directions, and kept only if self-consistent; a crossing whose one family holds under
   SAME_BAR_SHARE of the other's evidence is none;
5. depth (cellctl.perception.depth: front_depth, core_depth): on a small disc of pixels on the
   crossing, with an intensity image, the light the lens (the camera's measured optics,
   cellctl.perception.lens) brought in from the background and its halo removed from the phasors
   (local_background, unmixed_depth) and the mean of the least mixed pixels; without one, the
   mean of the front-most few pixels on bars under 2.5 px, of the median few on wider bars or where
   the background is out of range; the mesh's depth slope removed either way; a crossing not in
   front of its background is dropped; the front family by a vote over all crossings;
6. the front surface of the mesh from the seen point, the local normal and the bar radius
   (front_surface), duplicate merge (in the image, then within 0.4 pitch in space) and the
   four-nearest-neighbour pitch check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from cellctl.formats import CameraModel
from cellctl.perception.common import (
    MIN_GAP_M,
    GridPoints,
    back_project,
    estimate_pitch,
    nanmedian_rows,
    percentile,
    pitch_plausible,
)
from cellctl.perception.crossings import TURNS_DEG, Crossings, fit_crossings
from cellctl.perception.depth import Surroundings, frame_phasor_parts, front_depth, local_background
from cellctl.perception.lens import HaloImage, Lens, halo_reduced

FAR_M = 100.0  # depth given to pixels without a measurement: nothing is behind them
NOISE_SIGMAS = 5.0  # a bar stands MIN_GAP_M and this many sigmas of the local depth noise in front of its background
NOISE_BLOCK_PX = 16  # the noise is estimated in blocks of this many half-resolution pixels
NOISE_QUANTILE = 30.0  # ... from this percentile of |z - its 3 x 3 median|, which for Gaussian noise
RESIDUAL_QUANTILE_TO_SIGMA = 0.268  # ... is this many sigmas (measured on simulated white noise)
STRADDLE_PX = 4.0  # bars narrower than this lose evidence in 2 x 2 block means when they straddle two blocks
# a crossing's image position is known to this (px): the X / Y RMS of bench.accuracy_optics at 0.6-1 m
CENTRE_SIGMA_PX = 0.2
ASSUMED_BAR_TO_PITCH = 0.1  # bar diameter / pitch when the diameter is not given (4 mm / 50 mm ~ 0.08)


@dataclass
class Scale:
    """Image-space scale of the mesh at its typical distance."""

    z_m: float
    pitch_px: float
    bar_px: float


def _odd(value: float) -> int:
    return max(3, int(round(value)) | 1)


def fill_missing(depth_m: NDArray[np.float32]) -> NDArray[np.float32]:
    """Depth with every pixel filled: wide gaps (nothing in range behind the mesh) become far away;
    thin gaps one or two pixels wide (dropped mixed pixels at bar edges) take their farthest valid
    neighbour, so they neither look like bars nor like far-away holes. (OpenCV calls throughout:
    several times faster than numpy's masked assignments on a whole frame.)"""
    filled = cv2.patchNaNs(np.array(depth_m, np.float32, copy=True), 0.0)
    missing = cv2.compare(filled, 0.0, cv2.CMP_LE)  # type: ignore[call-overload]  # 255 where no measurement (NaN is now 0)
    if not cv2.countNonZero(missing):
        return cast("NDArray[np.float32]", filled)
    wide = cv2.morphologyEx(missing, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    thin = cv2.subtract(missing, wide)
    cv2.copyTo(cv2.dilate(filled, np.ones((3, 3), np.uint8)), thin, filled)
    far = cv2.bitwise_or(wide, cv2.compare(filled, 0.0, cv2.CMP_LE))  # type: ignore[call-overload]
    # those pixels are 0: now FAR_M (np.copyto: a sixth of a masked cv2.add's time)
    np.copyto(filled, np.float32(FAR_M), where=far.astype(np.bool_))
    return cast("NDArray[np.float32]", filled)


def bar_evidence(depth_m: NDArray[np.float32], kernel_px: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(S, contrast): evidence in [0, 1] that a pixel shows a bar, and its depth in front of the local
    background (0 where less than MIN_GAP_M).

    The background (a grey closing) and the local gap (a grey dilation of the contrast) are smooth,
    so they are computed at half resolution on 2 x 2 maxima (a bar two pixels wide survives one
    such pooling as a line one pixel wide, which the closing then removes) and enlarged back. Both
    are constant on each 2 x 2 block, so the largest contrast of a block is its background minus
    its nearest pixel: the gap needs the blocks' minima only, and the full image sees just the
    final division (done as a product with the gap's reciprocal, which is infinite where nothing
    lies behind: a pixel in front of nothing in range is wholly bar, mixing with no light leaves
    its depth alone).
    """
    filled = fill_missing(depth_m)
    height, width = filled.shape
    half_kernel = max(3, (kernel_px // 2) | 1)
    element = cv2.getStructuringElement(cv2.MORPH_RECT, (half_kernel, half_kernel))
    background = cv2.morphologyEx(_max_pool(filled), cv2.MORPH_CLOSE, element)  # half resolution
    behind = cv2.threshold(background, 0.5 * FAR_M, 1.0, cv2.THRESH_BINARY_INV)[1]  # 1 where something is
    gap = cv2.dilate(cv2.multiply(cv2.subtract(background, _min_pool(filled)), behind), element)
    floor = contrast_floor(filled)  # half resolution, like the background
    inverse_gap = cv2.divide(1.0, cv2.max(gap, floor))
    np.copyto(inverse_gap, np.float32(1e6), where=behind == 0)
    size = (width, height)
    contrast = cv2.subtract(_enlarge(background, size), filled)
    floor_full = _enlarge(floor, size)
    contrast = cv2.multiply(contrast, cv2.compare(contrast, floor_full, cv2.CMP_GE), scale=1.0 / 255, dtype=cv2.CV_32F)
    evidence = cv2.multiply(contrast, _enlarge(inverse_gap, size))
    return cast("NDArray[np.float32]", cv2.threshold(evidence, 1.0, 1.0, cv2.THRESH_TRUNC)[1]), cast(
        "NDArray[np.float32]", contrast
    )


def contrast_floor(filled: NDArray[np.float32]) -> NDArray[np.float32]:
    """The least depth contrast that counts as a bar, per pixel at half resolution: MIN_GAP_M, or
    NOISE_SIGMAS times the local depth noise where that is more (a single frame of a dim wall 3 m away
    scatters by ~2 cm, and its near outliers would otherwise look like bars). The noise: residuals to
    a 3 x 3 median, and in blocks of NOISE_BLOCK_PX a low quantile of their size, which the bars' edges
    (a minority of any block's pixels) do not reach."""
    half = np.ascontiguousarray(filled[0::2, 0::2])
    residual = cv2.absdiff(half, cv2.medianBlur(half, 3))
    rows, cols = residual.shape[0] // NOISE_BLOCK_PX, residual.shape[1] // NOISE_BLOCK_PX
    size = (filled.shape[1] // 2, filled.shape[0] // 2)
    if rows == 0 or cols == 0:
        return np.full((size[1], size[0]), MIN_GAP_M, np.float32)
    blocks = residual[: rows * NOISE_BLOCK_PX, : cols * NOISE_BLOCK_PX].reshape(rows, NOISE_BLOCK_PX, cols, -1)
    values = blocks.transpose(0, 2, 1, 3).reshape(rows, cols, -1)
    rank = int(NOISE_QUANTILE / 100.0 * (values.shape[2] - 1))
    low = np.partition(values, rank, axis=2)[..., rank]  # the quantile, without np.percentile's overhead
    sigma = low.astype(np.float32) * (1.0 / RESIDUAL_QUANTILE_TO_SIGMA)
    return cast(
        "NDArray[np.float32]",
        cv2.max(cv2.resize(sigma * NOISE_SIGMAS, size, interpolation=cv2.INTER_LINEAR), MIN_GAP_M),
    )


def _enlarge(image: NDArray[Any], size: tuple[int, int]) -> NDArray[np.float32]:
    """A half-resolution image at full size (width, height), each pixel repeated 2 x 2 (odd sizes:
    cv2's nearest neighbour). For exactly twice the size cv2.INTER_NEAREST_EXACT picks the same
    pixels as cv2.INTER_NEAREST in half its time."""
    exact = size == (2 * image.shape[1], 2 * image.shape[0])
    method = cv2.INTER_NEAREST_EXACT if exact else cv2.INTER_NEAREST
    return cast("NDArray[np.float32]", cv2.resize(image, size, interpolation=method))


def _max_pool(image: NDArray[np.float32]) -> NDArray[np.float32]:
    """2 x 2 maximum, half size (odd sizes lose their last row or column): the rows' pairs by cv2 (which
    takes every second row as it is), then the columns' (a fifth less time than a 2 x 2 dilation and its copy)."""
    height, width = image.shape[0] // 2 * 2, image.shape[1] // 2 * 2
    rows = cv2.max(image[0:height:2, :width], image[1:height:2, :width])
    return cast("NDArray[np.float32]", np.maximum(rows[:, 0::2], rows[:, 1::2]))


def _min_pool(image: NDArray[np.float32]) -> NDArray[np.float32]:
    """2 x 2 minimum, half size (as _max_pool)."""
    height, width = image.shape[0] // 2 * 2, image.shape[1] // 2 * 2
    rows = cv2.min(image[0:height:2, :width], image[1:height:2, :width])
    return cast("NDArray[np.float32]", np.minimum(rows[:, 0::2], rows[:, 1::2]))


def mesh_window(evidence_half: NDArray[np.float32], margin_px: int) -> tuple[slice, slice]:
    """(rows, cols) slices of the full image around its bar evidence (from every second pixel),
    margin_px wider on each side, starting and ending on even pixels: the whole-image filters need
    not run where there is no mesh (at 1.4 m the mesh of the benchmark fills a fifth of the image)."""
    height, width = 2 * evidence_half.shape[0], 2 * evidence_half.shape[1]
    rows = np.flatnonzero(np.any(evidence_half > 0.5, axis=1))
    cols = np.flatnonzero(np.any(evidence_half > 0.5, axis=0))
    if len(rows) == 0:
        return slice(0, height), slice(0, width)
    half_margin = margin_px // 2 + 1
    r0, r1 = max(0, rows[0] - half_margin), min(evidence_half.shape[0], rows[-1] + 1 + half_margin)
    c0, c1 = max(0, cols[0] - half_margin), min(evidence_half.shape[1], cols[-1] + 1 + half_margin)
    return slice(2 * r0, 2 * r1), slice(2 * c0, 2 * c1)


def bar_directions(evidence: NDArray[np.float32]) -> tuple[float, float]:
    """The two dominant bar directions (radians, image frame, mod pi) from edge orientations."""
    # on 2 x 2 maxima: half the size, but thin bars keep their full evidence (an average would halve it)
    blurred = cv2.GaussianBlur(_max_pool(evidence), (3, 3), 0.8)
    gx = cv2.Sobel(blurred, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(blurred, cv2.CV_32F, 0, 1, ksize=3)
    magnitude, angle_deg = cv2.cartToPolar(gx, gy, angleInDegrees=True)
    strong = magnitude > 0.1 * float(magnitude.max() + 1e-9)
    # edge normal angle + 90 deg = bar direction, mod 180
    # angles are >= 0: the whole degrees mod 180 are those of the float remainder, without its cost
    bins = (angle_deg[strong] + 90.0).astype(np.int64) % 180
    histogram = _circular_smooth(np.bincount(bins, weights=magnitude[strong], minlength=180), 3.0)
    first = int(np.argmax(histogram))
    distance = np.abs((np.arange(180) - first + 90) % 180 - 90)
    second_hist = np.where(distance > 40, histogram, 0.0)  # perspective up to 50 deg keeps families > 40 apart
    second = int(np.argmax(second_hist))
    return (first + 0.5) * np.pi / 180, (second + 0.5) * np.pi / 180


def _circular_smooth(values: NDArray[Any], sigma_bins: float) -> NDArray[Any]:
    offsets = np.arange(-int(3 * sigma_bins), int(3 * sigma_bins) + 1)
    weights = np.exp(-0.5 * (offsets / sigma_bins) ** 2)
    # row o holds values[(bins - o) % n] (np.roll(values, o)); summed over the rows in their order
    shifted = values[(np.arange(len(values))[None, :] - offsets[:, None]) % len(values)]
    return cast("NDArray[Any]", (weights[:, None] * shifted).sum(axis=0))


def directional_responses(
    image: NDArray[np.float32], direction_rad: float, length_px: int
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Means of image along lines of length_px through each pixel: in direction_rad, and at right
    angles to it (one rotation, a box filter along each axis, each rotated back)."""
    height, width = image.shape
    cosine, sine = abs(math.cos(direction_rad)), abs(math.sin(direction_rad))
    canvas = (int(math.ceil(width * cosine + height * sine)) + 2, int(math.ceil(width * sine + height * cosine)) + 2)
    centre = (width / 2.0, height / 2.0)
    rotation = cv2.getRotationMatrix2D(centre, math.degrees(direction_rad), 1.0)
    rotation[:, 2] += (canvas[0] / 2.0 - centre[0], canvas[1] / 2.0 - centre[1])
    rotated = cv2.warpAffine(image, rotation, canvas, flags=cv2.INTER_LINEAR)
    along = cv2.blur(rotated, (length_px, 1), borderType=cv2.BORDER_CONSTANT)
    across = cv2.blur(rotated, (1, length_px), borderType=cv2.BORDER_CONSTANT)
    back = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    return (
        cast("NDArray[np.float32]", cv2.warpAffine(along, rotation, (width, height), flags=back)),
        cast("NDArray[np.float32]", cv2.warpAffine(across, rotation, (width, height), flags=back)),
    )


def projected_period_px(evidence: NDArray[np.float32], direction_rad: float, low: float, high: float) -> float | None:
    """Spacing of the bars running in direction_rad: dominant period of the evidence projected across them."""
    height, width = evidence.shape
    ys, xs = np.nonzero(evidence > 0.5)
    if len(xs) < 50:
        return None
    normal = np.array([-math.sin(direction_rad), math.cos(direction_rad)])
    offsets = xs * normal[0] + ys * normal[1]
    offsets -= offsets.min()
    size = 1 << int(math.ceil(math.log2(offsets.max() + 2 * high + 1)))
    profile = np.bincount(offsets.astype(int), minlength=size)[:size].astype(float)
    # remove the mesh's outline (a wide hump) so that the bars' spacing, not the extent, stands out
    window = int(2 * high) | 1
    profile -= np.convolve(profile, np.ones(window) / window, mode="same")
    spectrum = np.abs(np.fft.rfft(profile))
    frequency = np.arange(len(spectrum)) / size
    band = np.nonzero((frequency > 1.0 / high) & (frequency < 1.0 / low))[0]
    if len(band) < 3:
        return None
    # narrow bars make a comb of harmonics as strong as the fundamental: take the lowest strong peak
    values = spectrum[band]
    strong = values >= 0.5 * values.max()
    peak = np.r_[False, (values[1:-1] >= values[:-2]) & (values[1:-1] >= values[2:]), False]
    first = np.nonzero(strong & peak)[0]
    index = band[first[0]] if len(first) else band[np.argmax(values)]
    return float(1.0 / frequency[index])


def crossing_candidates(
    evidence: NDArray[np.float32], directions: tuple[float, float], scale: Scale
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(u, v) where both bar families run through a pixel, and each family's local direction there.

    Line filters at half resolution. Each family's response is the best over filter directions
    turned by TURNS_DEG from the family's dominant one, so bars that perspective or curvature turn
    away from it are still followed; the best turn is the bar's local direction. Strongest first.
    """
    half = cast(
        "NDArray[np.float32]",
        cv2.resize(evidence, (evidence.shape[1] // 2, evidence.shape[0] // 2), interpolation=cv2.INTER_AREA),
    )
    # 2 x 2 block means lose a bar under STRADDLE_PX wide that straddles two blocks: it averages to w / 4
    # of a block in each (half its evidence at 2 px) against w / 2 centred, and its line response falls
    # below the threshold where a centred one passes (thin far bars, the short overhang at the mesh's
    # edge); undone by that gain (at most 2, clipped at full evidence)
    straddle_gain = min(2.0, max(1.0, STRADDLE_PX / max(scale.bar_px, 1e-6)))
    if straddle_gain > 1.0:
        half = cast(
            "NDArray[np.float32]",
            cv2.threshold(cv2.multiply(half, straddle_gain), 1.0, 1.0, cv2.THRESH_TRUNC)[1],
        )
    length = _odd(0.25 * scale.pitch_px)
    # one frame between the two families (they need not be at right angles under perspective)
    skew = (directions[1] - directions[0] - math.pi / 2 + math.pi / 2) % math.pi - math.pi / 2
    frame = directions[0] + skew / 2
    pairs = [directional_responses(half, frame + math.radians(d), length) for d in TURNS_DEG]
    family_angles = [frame, frame + math.pi / 2]
    best = [pairs[0][0].copy(), pairs[0][1].copy()]  # each family's best response over the turns
    for pair in pairs[1:]:
        for family in range(2):
            cv2.max(best[family], pair[family], dst=best[family])
    both = cv2.min(best[0], best[1])
    window = _odd(0.12 * scale.pitch_px)
    local_max = cv2.compare(both, cv2.dilate(both, np.ones((window, window), np.uint8)), cv2.CMP_GE)
    strong = cv2.compare(both, 0.45, cv2.CMP_GT)  # type: ignore[call-overload]
    found = cv2.findNonZero(cv2.bitwise_and(local_max, strong))  # (x, y) row by row, as np.nonzero
    peaks = np.zeros((0, 2), np.int64) if found is None else found.reshape(-1, 2).astype(np.int64)
    cols, rows = peaks[:, 0], peaks[:, 1]
    order = np.argsort(-both[rows, cols])
    rows, cols = rows[order], cols[order]
    local = np.zeros((len(rows), 2, 2))
    # of equally strong turns (responses saturate on bars wider than a turned filter's sway) the least turned
    tie_break = 1e-4 * np.abs(np.asarray(TURNS_DEG))[:, None] / max(abs(t) for t in TURNS_DEG)
    for family, direction in enumerate(family_angles):
        best_turn = np.argmax(np.array([pair[family][rows, cols] for pair in pairs]) - tie_break, axis=0)
        angle = direction + np.radians(np.asarray(TURNS_DEG))[best_turn]
        local[:, family] = np.column_stack([np.cos(angle), np.sin(angle)])
    return np.column_stack([2.0 * cols + 0.5, 2.0 * rows + 0.5]), local


def local_normals(points_m: NDArray[Any], radius_m: float) -> NDArray[np.float64]:
    """Unit normal of the mesh at each point (towards the camera) from a plane through its neighbours."""
    from cellctl.perception.common import nearest

    n = len(points_m)
    normals: NDArray[np.float64] = -points_m / np.maximum(np.linalg.norm(points_m, axis=1, keepdims=True), 1e-9)
    if n < 4:
        return normals
    k = min(9, n)
    distances, neighbours = nearest(points_m, k)
    if k < 4:
        return normals
    groups = points_m[neighbours]  # (N, k, 3)
    near = distances <= radius_m
    weights = near.astype(float)[..., None]
    count = weights.sum(1)
    mean = (groups * weights).sum(1) / np.maximum(count, 1)
    centred = (groups - mean[:, None]) * weights
    covariance = np.einsum("nki,nkj->nij", centred, centred)
    _, vectors = np.linalg.eigh(covariance)
    fitted = vectors[:, :, 0]
    planar = count[:, 0] >= 4
    fitted *= -np.sign((fitted * points_m).sum(1, keepdims=True) + 1e-12)
    normals[planar] = fitted[planar]
    # a point with too few neighbours for a plane (a corner of the mesh's visible part, at the image's
    # border) takes the normal of its nearest point that has one: the mesh turns slowly, and the view
    # ray (the default) is 50 deg off it at a steep view, which moves the front surface by ~9 mm
    alone = np.flatnonzero(~planar)
    if len(alone) and planar.any():
        fitted_index = np.flatnonzero(planar)
        gaps = np.linalg.norm(points_m[alone, None] - points_m[None, fitted_index], axis=2)
        normals[alone] = normals[fitted_index[np.argmin(gaps, axis=1)]]
    return normals


def front_surface(
    seen_m: NDArray[Any],
    pixels: NDArray[Any],
    front_dirs_px: NDArray[Any],
    camera: CameraModel,
    radius_m: float,
    pitch_m: float,
) -> NDArray[np.float64]:
    """The front surface of the mesh at each crossing, from the point the camera sees there.

    The image crossing is where the projections of the front bar's axis and the back bar's axis meet;
    the ray through it meets the front axis at P_A, and the depth there is the front bar's surface, a
    radius r / sin(ray, bar) before P_A. In the mesh frame (normal n towards the camera, front bar
    direction a, ray direction d) the front bar's axis is r above the mid-plane and the back bar's r
    below, so the crossing's front surface is T = P_A + r n - 2 r (d.a)/(d.n) a. Seen head-on (d = -n)
    T is the seen point; at 50 degrees with 4 mm bars the correction is about 6 mm along a.
    """
    if len(seen_m) == 0 or radius_m <= 0:
        return seen_m
    from cellctl.perception.common import cross_rows, pixels_to_rays

    normals = local_normals(seen_m, 1.6 * pitch_m)
    rays = pixels_to_rays(pixels, camera)
    ahead = pixels_to_rays(pixels + 3.0 * front_dirs_px, camera)
    view_plane = cross_rows(rays, ahead)
    along = cross_rows(view_plane, normals)
    along /= np.maximum(np.linalg.norm(along, axis=1, keepdims=True), 1e-12)
    d = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    sine = np.linalg.norm(cross_rows(d, along), axis=1).clip(0.3, 1.0)
    d_dot_n = (d * normals).sum(1)
    d_dot_a = (d * along).sum(1)
    oblique = np.where(d_dot_n < -0.3, d_dot_a / np.where(d_dot_n < -0.3, d_dot_n, -1.0), 0.0)
    axis_point = seen_m + (radius_m / sine)[:, None] * d
    front: NDArray[np.float64] = axis_point + radius_m * normals - (2.0 * radius_m * oblique)[:, None] * along
    return front


def point_sigma(seen_m: NDArray[np.float64], sigma_z: NDArray[np.float64], focal_px: float) -> NDArray[np.float64]:
    """(N, 3) standard uncertainty per camera axis of points seen at seen_m, from their depth's
    (sigma_z) and CENTRE_SIGMA_PX of their image position: X = u z / f, so
    sigma_X^2 = (X / z)^2 sigma_z^2 + (z / f)^2 sigma_u^2, and the same for Y."""
    z = np.maximum(seen_m[:, 2], 1e-9)
    lateral = (z / focal_px * CENTRE_SIGMA_PX) ** 2
    sigma_x = np.sqrt((seen_m[:, 0] / z * sigma_z) ** 2 + lateral)
    sigma_y = np.sqrt((seen_m[:, 1] / z * sigma_z) ** 2 + lateral)
    return np.column_stack([sigma_x, sigma_y, sigma_z])


def merge_duplicates(pixels: NDArray[Any], radius_px: NDArray[Any]) -> NDArray[np.bool_]:
    """Keep one of any group of crossings closer than radius_px (the first, i.e. the strongest).

    Two crossings are one if they lie within the smaller of their radii: under perspective a near
    crossing's radius can exceed the foreshortened spacing of the farther crossings beside it."""
    keep = np.ones(len(pixels), bool)
    if len(pixels) < 2:
        return keep
    norms = (pixels * pixels).sum(axis=1)
    squared = norms[:, None] + norms[None, :] - 2.0 * (pixels @ pixels.T)
    radius = np.minimum(radius_px[:, None], radius_px[None, :])
    first, second = np.nonzero(squared <= radius**2)  # row-major: by first
    later = second > first  # each pair once
    first, second = first[later], second[later]
    for i, j in zip(first, second, strict=True):
        if keep[i]:
            keep[j] = False
    return keep


def extract_robust(
    depth_m: NDArray[np.float32],
    camera: CameraModel,
    pitch_m: float | None,
    bar_diameter_m: float | None = None,
    intensity: NDArray[Any] | None = None,
    lens: Lens | None = None,
) -> GridPoints:
    """Grid points of one depth image (float32 metres, NaN = none) by the robust method.

    lens: the camera's optics (default Lens.of_camera(camera): camera.json's measured keys, else the
    defaults); with an intensity image its mixing is undone at each crossing (unmixed_depth).
    """
    lens = lens if lens is not None else Lens.of_camera(camera)
    focal = 0.5 * (camera.fx + camera.fy)
    estimated = pitch_m is None
    mesh = mesh_in_view(depth_m, focal, pitch_m, bar_diameter_m)
    if isinstance(mesh, str):
        return GridPoints.empty(mesh, "robust", pitch_m, estimated)
    evidence, directions, scale = mesh
    candidates, local_dirs = crossing_candidates_in(evidence, directions, scale)
    if len(candidates) == 0:
        return GridPoints.empty("no bar crossings found", "robust", pitch_m, estimated)
    ratio = perspective_ratio(depth_m, candidates, scale.z_m)
    all_crossings = fit_crossings(evidence, candidates, local_dirs, scale.pitch_px * ratio, scale.bar_px * ratio)
    crossings = all_crossings.fitted()
    local_z = scale.z_m / ratio[all_crossings.ok]
    bar_m = bar_size_m(crossings.first.widths_px, local_z, focal, bar_diameter_m, pitch_m, scale)
    apparent_m, widths = apparent_bar_m(crossings.first.widths_px, local_z, focal)
    seen = seen_crossings(
        depth_m, intensity, evidence, crossings, bar_m * focal / local_z, camera, lens, bar_m, bar_diameter_m
    )
    points = grid_in_space(*seen, camera, pitch_m, bar_m, focal)
    if isinstance(points, str):
        return GridPoints.empty(points, "robust", None, True)
    points_m, centres, sigma_m, pitch_m = points
    known = bool(len(sigma_m)) and bool(np.all(np.isfinite(sigma_m)))
    result = GridPoints(points_m, centres, pitch_m, estimated, None, "robust", sigma_m=sigma_m if known else None)
    result.diagnostics = {
        "directions_deg": [math.degrees(d) for d in directions],
        "pitch_px": scale.pitch_px,
        "z_mesh_m": scale.z_m,
        "candidates": len(candidates),
        "bar_m": bar_m,
        "bar_apparent_m": apparent_m,  # the fitted crossings' median width (NaN without one)
        "bar_widths": widths,  # how many widths that median is of
    }
    if len(points_m) == 0:
        result.reason = "no bar crossing passed the pitch check"
    return result


def mesh_in_view(
    depth_m: NDArray[np.float32], focal: float, pitch_m: float | None, bar_diameter_m: float | None
) -> tuple[NDArray[np.float32], tuple[float, float], Scale] | str:
    """Steps 1-2: the bar evidence, the two bar directions and the mesh's image scale at its typical
    distance (pitch from the design pitch, else from the bars' spacing), or why there is no mesh."""
    if np.count_nonzero(np.isfinite(depth_m)) < 100:
        return "depth image holds almost no measurements"
    z_near = near_distance(np.ascontiguousarray(depth_m[::4, ::4]))
    # first kernel: from the design pitch if known, else a hole of 25 mm at the near distance
    pitch_guess_px = focal * (pitch_m if pitch_m else 0.05) / z_near
    kernel = _odd(0.4 * pitch_guess_px) if pitch_m else _odd(focal * 0.025 / z_near)
    evidence, _ = bar_evidence(depth_m, kernel)
    if np.count_nonzero(evidence > 0.5) < 30:
        return "no mesh in front of the background"
    # every second pixel, copied: numpy's comparisons and masks run several times quicker on contiguous arrays
    depth_half, evidence_half = np.ascontiguousarray(depth_m[::2, ::2]), np.ascontiguousarray(evidence[::2, ::2])
    solid = (evidence_half > 0.9) & np.isfinite(depth_half)
    if np.count_nonzero(solid) <= 10:
        solid = (evidence_half > 0.5) & np.isfinite(depth_half)
    if not solid.any():  # the evidence lies on the odd rows or columns only: a wire one pixel thin
        return "no mesh in front of the background"
    # a low percentile: mixed pixels behind the bars must not pull the mesh's distance back
    z_mesh = percentile(depth_half[solid], 30)
    window = mesh_window(evidence_half, int(0.5 * pitch_guess_px) + 4)
    directions = bar_directions(evidence[window])
    if pitch_m:
        pitch_px = focal * pitch_m / z_mesh
    else:
        periods = [projected_period_px(evidence, d, 6.0, 0.2 * max(depth_m.shape)) for d in directions]
        found = [p for p in periods if p]
        if not found:
            return "no regular grid of bars found"
        # the shorter: perspective can smear one family's spacing, never shrink it below the other's
        pitch_px = float(min(found))
        kernel = _odd(0.4 * pitch_px)
        evidence, _ = bar_evidence(depth_m, kernel)
    bar_px_global = focal * bar_diameter_m / z_mesh if bar_diameter_m else ASSUMED_BAR_TO_PITCH * pitch_px
    return evidence, directions, Scale(z_mesh, pitch_px, bar_px_global)


def near_distance(sparse_m: NDArray[np.float32]) -> float:
    """The mesh's near distance (m) from every fourth pixel's depth: the 5th percentile of the depths,
    unless most pixels at or nearer than that lie on a smooth surface (smooth_surface; a mesh's bars
    never do) split from everything behind it by a depth gap (MIN_GAP_M, nothing between): a wall
    beyond the unambiguous range folds to a few centimetres, or an object stands in front of the
    mesh. Then the 5th percentile of what lies behind that gap. (A surface whose depths run on
    into the mesh's, with no gap, is not told apart.) Usually no pixel that near lies on a surface
    at all: on_surface on those pixels alone tells, the rest runs only when one does."""
    finite = sparse_m[np.isfinite(sparse_m)]
    if not len(finite):
        return 1.0
    z_near = percentile(finite, 5)
    with np.errstate(invalid="ignore"):
        near = sparse_m <= z_near
    if not on_surface(sparse_m, np.flatnonzero(near)).any():
        return z_near
    if 2 * np.count_nonzero(smooth_surface(sparse_m)[near]) <= np.count_nonzero(near):
        return z_near
    order = np.sort(finite)
    gaps = np.flatnonzero(np.diff(order) > MIN_GAP_M)
    behind = gaps[order[gaps] >= z_near]
    return percentile(order[behind[0] + 1 :], 5) if len(behind) else z_near


def on_surface(sparse_m: NDArray[np.float32], at: NDArray[np.intp]) -> NDArray[np.bool_]:
    """Whether each pixel (flat indices) of every fourth pixel's depth lies on a smooth surface: within
    MIN_GAP_M of the line through the pixels two steps (8 px) away on each side, in all four
    directions (a bar under 16 px wide has a hole on one of them); pixels two steps from the border: no."""
    height, width = sparse_m.shape
    row, col = np.divmod(at, width)
    inside = (row >= 2) & (row < height - 2) & (col >= 2) & (col < width - 2)
    at = at[inside]
    flat = sparse_m.ravel()
    steps = np.array([[2], [2 * width], [2 * width + 2], [2 * width - 2]])  # rows, columns, both diagonals
    centre = np.take(flat, at)
    with np.errstate(invalid="ignore"):  # NaN (no depth) compares False: not on a surface
        bend = np.take(flat, at + steps) + np.take(flat, at - steps) - 2 * centre
        on = np.all(np.abs(bend) < MIN_GAP_M, axis=0)
    result = np.zeros(len(inside), np.bool_)
    result[inside] = on
    return result


def smooth_surface(sparse_m: NDArray[np.float32]) -> NDArray[np.bool_]:
    """Pixels of every fourth pixel's depth on a smooth surface (on_surface) or continuing one: within
    MIN_GAP_M of the depths of such pixels up to two steps around (the surface's edges, noisy pixels)."""
    on = on_surface(sparse_m, np.arange(sparse_m.size)).reshape(sparse_m.shape)
    around = np.ones((5, 5), np.uint8)
    low = cv2.erode(np.where(on, sparse_m, np.float32(np.inf)).astype(np.float32), around)
    high = cv2.dilate(np.where(on, sparse_m, np.float32(-np.inf)).astype(np.float32), around)
    with np.errstate(invalid="ignore"):
        continuing: NDArray[np.bool_] = (sparse_m >= low - MIN_GAP_M) & (sparse_m <= high + MIN_GAP_M)
    return continuing


def crossing_candidates_in(
    evidence: NDArray[np.float32], directions: tuple[float, float], scale: Scale
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Step 3 on the part of the image around the mesh: crossing_candidates in full-image pixels."""
    window = mesh_window(np.ascontiguousarray(evidence[::2, ::2]), int(0.5 * scale.pitch_px) + 4)
    candidates, local_dirs = crossing_candidates(evidence[window], directions, scale)
    candidates += (window[1].start, window[0].start)
    return candidates, local_dirs


def perspective_ratio(
    depth_m: NDArray[np.float32], candidates: NDArray[np.float64], z_mesh: float
) -> NDArray[np.float64]:
    """Each candidate's image scale relative to the mesh's typical one (z_mesh / its local depth,
    within 0.5-2): perspective."""
    cols = np.clip(candidates[:, 0].astype(int), 0, depth_m.shape[1] - 1)
    rows = np.clip(candidates[:, 1].astype(int), 0, depth_m.shape[0] - 1)
    offsets = np.arange(-2, 3)
    window_rows = np.clip(rows[:, None, None] + offsets[None, :, None], 0, depth_m.shape[0] - 1)
    window_cols = np.clip(cols[:, None, None] + offsets[None, None, :], 0, depth_m.shape[1] - 1)
    # a low quantile of the window, not its minimum: a mixed pixel between a bar and a background beyond
    # the unambiguous range reads far nearer than the bar (its phase wraps) and would double the scale
    at = window_rows * depth_m.shape[1] + window_cols  # flat indices: np.take is quicker than [rows, cols]
    window_z = np.take(depth_m, at).reshape(len(rows), -1)
    lower_half = np.where(window_z <= nanmedian_rows(window_z)[:, None], window_z, np.nan)
    local_z = nanmedian_rows(lower_half)
    local_z = np.where(np.isfinite(local_z), local_z, z_mesh)
    return cast("NDArray[np.float64]", np.clip(z_mesh / local_z, 0.5, 2.0))


def bar_size_m(
    widths_px: NDArray[np.float64],
    local_z: NDArray[np.float64],
    focal: float,
    bar_diameter_m: float | None,
    pitch_m: float | None,
    scale: Scale,
) -> float:
    """The bars' diameter: the given one, else the fitted crossings' median apparent width (mixed
    pixels and blur widen it, so it is an upper bound), else ASSUMED_BAR_TO_PITCH of the pitch."""
    if bar_diameter_m:
        return bar_diameter_m
    apparent, _ = apparent_bar_m(widths_px, local_z, focal)
    fallback = ASSUMED_BAR_TO_PITCH * (pitch_m or scale.pitch_px * scale.z_m / focal)
    return apparent if np.isfinite(apparent) else fallback


def apparent_bar_m(widths_px: NDArray[np.float64], local_z: NDArray[np.float64], focal: float) -> tuple[float, int]:
    """The fitted crossings' median apparent bar width (m; NaN without one) and how many widths it is of."""
    widths_m = widths_px * local_z[:, None] / focal
    finite = widths_m[np.isfinite(widths_m)]
    return (float(np.median(finite)) if len(finite) else math.nan), len(finite)


def seen_crossings(
    depth_m: NDArray[np.float32],
    intensity: NDArray[Any] | None,
    evidence: NDArray[np.float32],
    crossings: Crossings,
    bar_px: NDArray[np.float64],
    camera: CameraModel,
    lens: Lens,
    bar_m: float,
    bar_diameter_m: float | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Step 5: the fitted crossings that stand in front of their background, one of any duplicates in
    the image (the strongest): their centres (px), the front bar's depth z (m) and direction (px), and
    z's standard uncertainty."""
    centres, local_dirs, pitch_px = crossings.centres, crossings.directions, crossings.pitch_px
    focal = 0.5 * (camera.fx + camera.fy)
    amplitude = None if intensity is None else np.asarray(intensity)  # only sampled: no conversion
    if amplitude is not None and amplitude.ndim == 3:
        amplitude = amplitude.mean(axis=2, dtype=np.float32)
    background_m, background = local_background(depth_m, amplitude, evidence, centres, local_dirs, pitch_px, camera)
    halo_image: HaloImage | None = None
    if amplitude is not None and lens.stray_share > 0:
        # kept reduced: the depth estimate reads it at a few thousand pixels (HaloImage.at)
        halo_image = halo_reduced(frame_phasor_parts(depth_m, amplitude, camera), lens.halo_sigma_px)
    around = Surroundings(camera, background_m, background, lens, halo_image, bar_m, bar_diameter_m is not None)
    z_m, front, sigma_z = front_depth(depth_m, centres, local_dirs, pitch_px, bar_px, amplitude, focal, around)
    measured = np.isfinite(z_m)
    centres, z_m, pitch_px, sigma_z = centres[measured], z_m[measured], pitch_px[measured], sigma_z[measured]
    front_dirs = local_dirs[measured, front[measured]]
    # candidates come strongest first: of duplicates the strongest is kept
    index = np.flatnonzero(merge_duplicates(centres, 0.25 * pitch_px))
    return centres[index], z_m[index], front_dirs[index], sigma_z[index]


def grid_in_space(
    centres: NDArray[np.float64],
    z_m: NDArray[np.float64],
    front_dirs: NDArray[np.float64],
    sigma_z: NDArray[np.float64],
    camera: CameraModel,
    pitch_m: float | None,
    bar_m: float,
    focal: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float | None] | str:
    """Step 6: the mesh's front surface at each crossing and its uncertainty, duplicates in space merged
    and the pitch check passed: (points (m), their pixels, sigmas (m), the pitch: given or estimated),
    or why there is no grid."""
    seen_m = back_project(centres, z_m, camera)
    sigma_m = point_sigma(seen_m, sigma_z, focal)
    if pitch_m is None:
        pitch_m = estimate_pitch(seen_m)
        if pitch_m is None:  # fewer than four crossings: no grid to check them against
            return "too few crossings to estimate the pitch"
    points_m = front_surface(seen_m, centres, front_dirs, camera, 0.5 * bar_m, pitch_m or 0.05)
    if pitch_m is not None and len(points_m):
        # two points nearer than 0.4 pitch in space are one crossing (the image merge above is scaled
        # for the foreshortened direction, so two fits of one crossing along the other bar can pass it):
        # the stronger stays
        keep = merge_duplicates(points_m, np.full(len(points_m), 0.4 * pitch_m))
        points_m, centres, sigma_m = points_m[keep], centres[keep], sigma_m[keep]
        # mesh tolerance: a tenth of the pitch (at least 3 mm, the paper's figure)
        tolerance_m = np.maximum(0.003, 0.1 * pitch_m)
        keep = pitch_plausible(points_m, pitch_m, tolerance_m, min_agreeing=1)
        points_m, centres, sigma_m = points_m[keep], centres[keep], sigma_m[keep]
    return points_m, centres, sigma_m, pitch_m
