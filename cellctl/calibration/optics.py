"""The camera's lens measured from captures of the flat calibration checkerboard (`cellctl optics`).

The lens model is cellctl.perception.lens's: P = (1 - s) K * S + s H * S. Two measurements:

1. psf_sigma_px, the core K, from the amplitude image's edge spread across the board's inner edges.
   On a flat board black and white squares share one phase, so the amplitude there is the blurred
   reflectance. Each edge between two adjacent inner corners (cv2.findChessboardCornersSBWithMeta;
   with CALIB_CB_LARGER a near view showing part of the board will do): its central 60 %, pixels
   within EDGE_REACH_PX, fitted by lo + (hi - lo) edge_spread(d - offset, sigma) + slope x along.
   A capture's value is the median over its edges; the estimate the median over captures.
2. stray_share s and halo_sigma_px, the halo H, from the depth on the board. On the board
   the true phasor has the board plane's phase phi, so Im(P e^{-i phi}) = s Im(Q e^{-i phi}) with
   Q = H * P (the measured complex image's halo). Black squares, a seventh as bright as white ones,
   are pulled eight times further toward what lies behind the board: this separates s from the
   plane. For each halo width of HALO_GRID_PX: a weighted plane fit of the stray-corrected depth
   (1/z linear in the normalised image coordinates) alternated with a weighted linear solve of s and
   an affine plane update; the squares' edges (STRAY_EDGE_CLEAR_PX) are left out: there the core's
   model error fits as a narrow halo with a large share (with them in, the residual favoured the
   narrowest widths, 2 % read for 0.8 %). The board is fitted up to its outline (board_region; the
   corners' hull alone holds the inner squares, 1-2 squares from the light behind the board, which
   a 10 px halo hardly reaches: its share read 40 % strong, its width 8 px), and each pixel's own
   light is left out of its halo image (self_weight: its noise would correlate with the residual's
   and read as a share, the more the narrower the halo). With a distance error measured, the fits
   run again on the depth less it where the mixing wavelength is short (REFIT_RANGE_M: a wiggle of
   0.31 m period at 120 MHz is no plane: it read as stray light). stray_by_profile: the widths
   weighted by the residual's profile likelihood (each capture's residual in units of its own best
   fit's variance, summed; a flat prior over the grid, about even in log width), the share at a
   width the captures' inverse-variance mean, the share and log width marginalised over the widths;
   the share's sd the weighted within-width sd (widened by sqrt(Q / dof) where the captures disagree beyond their
   errors, and by the share's change across half a grid step) plus the widths' shares' spread.

Uncertainties: psf from the spread between captures over sqrt(captures), at least the fits' own
standard errors. measure_optics(captures, target) -> OpticsEstimate.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.stats import t as student_t

from cellctl.errors import CalibrationError
from cellctl.formats import CAMERA_PHYSICS, DISTANCE_ERROR_KEYS, CameraModel, Capture, TargetSpec
from cellctl.perception.common import pixels_to_rays
from cellctl.perception.depth import corrected_depth, halo_shift_m, inverse_cosine_image, mixing_range_m
from cellctl.perception.lens import edge_spread, halo

log = logging.getLogger(__name__)

EDGE_REACH_PX = 4.0  # pixels this close to an edge (across it) take part in its fit
EDGE_CENTRAL = (0.2, 0.8)  # the part of an edge between its corners that is fitted (clear of the corners)
MAX_EDGES = 32  # edges fitted per capture (evenly chosen): more change the median by < 0.002 px
MAX_EDGE_PIXELS = 160  # pixels of one edge fitted (evenly chosen)
MIN_EDGE_CONTRAST = 0.3  # an edge whose two sides differ by less than this share of the brighter is none
# 8-55 px, 12 % apart: a narrow halo's share changes by ~30 % per 20 % of width (at 8, 11, 14 ...
# the nearest width's share was the error: 4.5 % read at 8 px for 3 % at 10)
HALO_GRID_PX = tuple(round(8.0 * 1.12**k, 1) for k in range(18))
PLANE_ITERATIONS = 4
STRAY_EDGE_CLEAR_PX = 3  # stray_fits leaves board pixels this close to a square's edge out
EDGE_GRADIENT_SHARE = 0.2  # ... an edge: amplitude gradient above this share of the board's 99th percentile
HULL_MARGIN_PX = 3  # board pixels this far inside the corners' hull (clear of the board's outline)
# stray_fits' board pixels beyond the corners' hull: within this of the board's plane (the board stands
# further than this before what lies behind it), connected to the hull
OUTLINE_BAND_M = 0.03
# measure_optics fits the stray share again on the depth less its distance error below this mixing
# wavelength (c / 2f; a camera's wiggle repeats a few times per wavelength)
REFIT_RANGE_M = 2.5
PARTIAL_PATTERNS = ((7, 5), (6, 4), (5, 4), (4, 3))  # sub-grids tried when the whole board is not in view
MIN_VALID_SHARE = 0.5  # a capture with valid depth on less of the board (inside the corners' hull) is left out
MAX_SPACING_RATIO = 1.4  # ... kept where neighbouring spacings differ by less (evenly_spaced)
# a board whose depth and corners' plane disagree by more than this (a partial grid found with skipped
# squares: the plane from it is tilted) gives no distance error: a camera's is a few mm
MAX_PLANE_DISAGREEMENT_M = 0.01
CORNER_WINDOW_PX = (5, 5)  # board_plane's corner refinement: half window
ERROR_BIN_M = 0.025  # distance_error_table's bins of measured ray length
ERROR_MIN_PIXELS = 1000  # ... a capture's bin with fewer board pixels is left out, and its first and last
# bins (the board's corners, partly filled, next to its outline), and a bin with fewer than ERROR_MIN_SHARE
# of the capture's fullest bin's pixels (a corner's sliver)
ERROR_MIN_SHARE = 0.1
PLANE_BAND_M = 0.01  # ... board pixels beyond the corners' hull: within this of the corners' plane
PLANE_EDGE_PX = 6  # ... and at least this far inside the region that is (clear of the board's outline)
SCATTER_WINDOW_M = 0.1  # distance_error_table's sd: the between-capture scatter pooled this far either side
SCATTER_MIN = 6  # ... over at least this many captures' deviations
STANDARD_COVERAGE = 0.8413  # one standard deviation either side of a normal's mean: 68.27 %
# the board's distance (median depth at its corners) the method holds for: a capture outside is left out
# (at 3 m its 32 px squares' stray fit read shares of 1.8-19; the fixture's 2.2 m captures measure right)
BOARD_DISTANCE_M = (0.3, 2.5)
MAX_STRAY_SHARE = 0.5  # a share camera.json's reader takes is below this (formats.valid_stray_share)


@dataclass
class CaptureOptics:
    """One capture's figures (for the progress report)."""

    name: str
    distance_m: float
    edges: int
    psf_sigma_px: float
    stray_share: float


@dataclass
class OpticsEstimate:
    """The lens as measured, each figure with its standard uncertainty."""

    psf_sigma_px: float
    psf_sigma_sd_px: float
    stray_share: float
    stray_share_sd: float
    halo_sigma_px: float
    captures: list[CaptureOptics]
    # (measured ray length m, error m, its sd m) rows: the camera's distance error against the board's
    # plane from its corners (distance_error_table); None where fewer than two distances were covered
    distance_error: tuple[tuple[float, float, float], ...] | None = None

    def camera_keys(self) -> dict[str, Any]:
        """The figures as camera.json keys (cellctl.formats.CameraModel reads them)."""
        keys: dict[str, Any] = {
            "psf_sigma_px": round(self.psf_sigma_px, 4),
            "psf_sigma_sd_px": round(self.psf_sigma_sd_px, 4),
            "stray_share": round(max(self.stray_share, 0.0), 5),
            "stray_share_sd": round(self.stray_share_sd, 5),
            "halo_sigma_px": round(self.halo_sigma_px, 1),
        }
        if self.distance_error is not None:
            columns = zip(*self.distance_error, strict=True)
            keys["distance_error"] = {
                key: [round(value, 6) for value in column]
                for key, column in zip(DISTANCE_ERROR_KEYS, columns, strict=True)
            }
        return keys


def corner_grid(intensity: NDArray[Any], target: TargetSpec) -> NDArray[np.float64]:
    """(rows, cols, 2) inner corners of the board, or of the largest part of it found; raises
    CalibrationError when none is. The whole board: cv2.findChessboardCornersSBWithMeta (LARGER,
    EXHAUSTIVE). A part of it (a near view the board overflows): PARTIAL_PATTERNS, largest first, each
    by that detector with LARGER, with LARGER and EXHAUSTIVE, then by cv2.findChessboardCorners (the
    SB detector often skips squares on a board filling the view, the classic one does not); the
    first grid whose corners are evenly spaced."""
    from cellctl.calibration.targets import to_gray8

    if target.kind != "checkerboard" or target.inner_corners is None:
        raise CalibrationError(f"optics needs a checkerboard target, got {target.kind!r}")
    if min(target.inner_corners) < 3:
        raise CalibrationError(
            f"target.json: inner_corners must be at least 3 a side for optics, got {target.inner_corners}"
        )
    gray = to_gray8(intensity)
    larger, exhaustive = cv2.CALIB_CB_LARGER, cv2.CALIB_CB_LARGER | cv2.CALIB_CB_EXHAUSTIVE
    whole: tuple[int, int] = (target.inner_corners[0], target.inner_corners[1])
    tries: list[tuple[tuple[int, int], int | None]] = [(whole, exhaustive)]
    for pattern in PARTIAL_PATTERNS:
        tries += [(pattern, larger), (pattern, exhaustive), (pattern, None)]
    for pattern, flags in tries:
        grid = _detect(gray, pattern, flags)
        part = None if grid is None else even_part(grid, gray.shape)
        if part is not None:
            return part
    raise CalibrationError("no checkerboard corners found in the amplitude image")


def even_part(
    grid: NDArray[np.float64], shape: tuple[int, ...] | None = None, least: int = 3
) -> NDArray[np.float64] | None:
    """The grid, or its largest block of at least least x least corners, whose corners are evenly
    spaced (evenly_spaced) and, with the image's shape, a corner refinement window inside the image (a
    grid found with CALIB_CB_LARGER on a board that overflows the view reaches past it); None where
    there is none. A detector that joined two rows across a square or misplaced one corner leaves the
    rest of its grid right."""

    def usable(block: NDArray[np.float64]) -> bool:
        if shape is not None:
            reach = max(CORNER_WINDOW_PX) + 1
            xy = block.reshape(-1, 2)
            if xy.min() < reach or xy[:, 0].max() > shape[1] - 1 - reach or xy[:, 1].max() > shape[0] - 1 - reach:
                return False
        return evenly_spaced(block)

    if usable(grid):
        return grid
    rows, cols, _ = grid.shape
    blocks = [
        (r0, r1, c0, c1)
        for r0 in range(rows)
        for r1 in range(r0 + least, rows + 1)
        for c0 in range(cols)
        for c1 in range(c0 + least, cols + 1)
        if (r1 - r0, c1 - c0) != (rows, cols)
    ]
    for r0, r1, c0, c1 in sorted(blocks, key=lambda b: -(b[1] - b[0]) * (b[3] - b[2])):
        if usable(grid[r0:r1, c0:c1]):
            return grid[r0:r1, c0:c1]
    return None


def _detect(gray: NDArray[Any], pattern: tuple[int, int], flags: int | None) -> NDArray[np.float64] | None:
    """(rows, cols, 2) corners by the SB detector with flags, or by the classic one (flags None)."""
    if flags is None:
        found, corners = cv2.findChessboardCorners(
            gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not found or corners is None or len(corners) != pattern[0] * pattern[1]:
            return None
        return cast(NDArray[np.float64], corners.reshape(pattern[1], pattern[0], 2).astype(np.float64))
    found, corners, meta = cv2.findChessboardCornersSBWithMeta(gray, pattern, flags=flags)
    if not found or meta is None or meta.size != len(corners):
        return None
    return cast(NDArray[np.float64], corners.reshape(*meta.shape, 2).astype(np.float64))


def evenly_spaced(grid: NDArray[np.float64]) -> bool:
    """Whether neighbouring corners' spacings along each row and column change by less than
    MAX_SPACING_RATIO (perspective changes them smoothly): a partial grid found across skipped
    squares (twice the spacing; seen on a board tilted 15 deg at 0.4 m) has the wrong corners' spacing,
    which puts its plane centimetres off; so has one whose rows are twice as far apart as its columns."""
    medians = []
    for along in (1, 0):
        spacing = np.linalg.norm(np.diff(grid, axis=along), axis=2)
        if spacing.size:
            medians.append(float(np.median(spacing)))
        if spacing.shape[along] < 2:
            continue
        ratio = np.diff(np.log(np.maximum(spacing, 1e-9)), axis=along)
        if np.abs(ratio).max() > math.log(MAX_SPACING_RATIO):
            return False
    # square squares: rows as far apart as columns (a tilted board shortens one by cos(tilt) at most)
    return len(medians) < 2 or max(medians) <= MAX_SPACING_RATIO * max(min(medians), 1e-9)


def edge_sigma(amplitude: NDArray[Any], start: NDArray[Any], end: NDArray[Any]) -> float | None:
    """The lens core's sigma (px) from the edge between two adjacent inner corners (None: no edge)."""
    tangent = end - start
    length = float(np.linalg.norm(tangent))
    if length < 6.0:
        return None
    tangent = tangent / length
    normal = np.array([-tangent[1], tangent[0]])
    low = np.floor(np.minimum(start, end) - EDGE_REACH_PX - 1).astype(int)
    high = np.ceil(np.maximum(start, end) + EDGE_REACH_PX + 1).astype(int)
    xs, ys = np.meshgrid(np.arange(low[0], high[0] + 1), np.arange(low[1], high[1] + 1))
    xy = np.column_stack([xs.ravel(), ys.ravel()])
    relative = xy - start
    along, across = relative @ tangent, relative @ normal
    height, width = amplitude.shape
    keep = (along > EDGE_CENTRAL[0] * length) & (along < EDGE_CENTRAL[1] * length) & (np.abs(across) < EDGE_REACH_PX)
    keep &= (xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)
    if keep.sum() < 20:
        return None
    values = amplitude[xy[keep, 1], xy[keep, 0]].astype(np.float64)
    along, across = along[keep] - 0.5 * length, across[keep]
    dark, bright = values[across < -1.5].mean(), values[across > 1.5].mean()
    if abs(bright - dark) < MIN_EDGE_CONTRAST * max(abs(bright), abs(dark), 1e-9):
        return None
    if len(values) > MAX_EDGE_PIXELS:  # evenly thinned: the fit's cost grows with the pixels
        keep_every = np.linspace(0, len(values) - 1, MAX_EDGE_PIXELS).round().astype(int)
        values, along, across = values[keep_every], along[keep_every], across[keep_every]
    nx, ny = np.full(len(across), normal[0]), np.full(len(across), normal[1])

    def residual(q: NDArray[np.float64]) -> NDArray[np.float64]:
        # lo, hi and the slope enter linearly: solved for each (offset, sigma) (variable projection)
        spread = edge_spread(across - q[0], nx, ny, q[1])
        design = np.column_stack([np.ones_like(spread), spread, along])
        coefficients = np.linalg.lstsq(design, values, rcond=None)[0]
        return cast(NDArray[np.float64], design @ coefficients - values)

    fit = least_squares(residual, [0.0, 0.6], bounds=([-1.5, 0.05], [1.5, 3.0]), x_scale=[0.3, 0.1])
    sigma = float(fit.x[1])
    return sigma if fit.success and 0.05 < sigma < 3.0 else None


def capture_edges(grid: NDArray[np.float64]) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """The inner edges (pairs of adjacent corners), at most MAX_EDGES of them evenly chosen."""
    rows, cols, _ = grid.shape
    pairs = [(grid[j, i], grid[j, i + 1]) for j in range(rows) for i in range(cols - 1)]
    pairs += [(grid[j, i], grid[j + 1, i]) for j in range(rows - 1) for i in range(cols)]
    if len(pairs) > MAX_EDGES:
        pairs = [pairs[k] for k in np.linspace(0, len(pairs) - 1, MAX_EDGES).round().astype(int)]
    return pairs


def board_mask(grid: NDArray[np.float64], shape: tuple[int, int]) -> NDArray[np.bool_]:
    """Pixels inside the corners' hull, HULL_MARGIN_PX clear of it."""
    hull = cv2.convexHull(grid.reshape(-1, 2).astype(np.float32)).reshape(-1, 2)
    mask = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32), 1)
    size = 2 * HULL_MARGIN_PX + 1
    return cv2.erode(mask, np.ones((size, size), np.uint8)) > 0


def normal_solve(normal: NDArray[np.float64], right: NDArray[np.float64]) -> NDArray[np.float64]:
    """The solution of normal equations N x = b, scaled to a unit diagonal first (least squares on
    the few columns: singular ones give the minimum-norm solution)."""
    scale = np.sqrt(np.maximum(np.diag(normal), 1e-300))
    solution = np.linalg.lstsq(normal / np.outer(scale, scale), right / scale, rcond=None)[0]
    return cast(NDArray[np.float64], solution / scale)


def least_squares_solve(design: NDArray[np.float64], target: NDArray[np.float64]) -> NDArray[np.float64]:
    """The least-squares solution of a design of a few columns and tens of thousands of rows by its
    normal equations (an SVD of the whole design took most of stray_fits' time)."""
    return normal_solve(design.T @ design, design.T @ target)


def outer_grid(grid: NDArray[np.float64]) -> NDArray[np.float64]:
    """The grid one square further out each way (its rows and columns extended linearly): the outer
    squares' corners, on the board whatever part of it the grid is."""
    rows = np.concatenate([2 * grid[:1] - grid[1:2], grid, 2 * grid[-1:] - grid[-2:-1]], axis=0)
    return np.concatenate([2 * rows[:, :1] - rows[:, 1:2], rows, 2 * rows[:, -1:] - rows[:, -2:-1]], axis=1)


def board_region(
    grid: NDArray[np.float64], depth_m: NDArray[np.float64], amplitude: NDArray[np.float64], camera: CameraModel
) -> NDArray[np.bool_]:
    """The board's pixels up to its outline, for the stray fit: the corners' hull one square further
    out (outer_grid) and the pixels within OUTLINE_BAND_M of the board's plane (1/z linear in the
    image coordinates, fitted to the hull's depth) connected to the hull; HULL_MARGIN_PX clear of
    where they stop (not of the image's border). Near the outline the light behind the board mixes
    in over the halo's width: what tells the share and the width apart."""
    outer = board_mask(outer_grid(grid), depth_m.shape) & (depth_m > 0)
    inner = board_mask(grid, depth_m.shape) & (depth_m > 0)
    if not inner.any():
        return outer
    rows, cols = np.nonzero(inner)
    terms = np.column_stack([(cols - camera.cx) / camera.fx, (rows - camera.cy) / camera.fy, np.ones(len(rows))])
    strength = amplitude[rows, cols]
    coefficients = least_squares_solve(terms * strength[:, None], strength / depth_m[rows, cols])
    height, width = depth_m.shape
    v, u = np.mgrid[0:height, 0:width]
    inverse = ((u - camera.cx) / camera.fx) * coefficients[0] + ((v - camera.cy) / camera.fy) * coefficients[1]
    plane = 1.0 / np.maximum(inverse + coefficients[2], 1e-6)
    band = (depth_m > 0) & (np.abs(depth_m - plane) * inverse_cosine_image(camera) < OUTLINE_BAND_M)
    _, labels = cv2.connectedComponents(band.astype(np.uint8))
    touching = np.unique(labels[inner & band])
    region = np.isin(labels, touching[touching > 0]).astype(np.uint8)
    size = 2 * HULL_MARGIN_PX + 1
    return outer | (cv2.erode(region, np.ones((size, size), np.uint8), borderValue=1) > 0)


@lru_cache(maxsize=64)
def self_weight(shape: tuple[int, int], sigma_px: float) -> NDArray[np.float64]:
    """The weight of each pixel's own value in lens.halo(image, sigma_px) at it (~1 / 2 pi sigma^2).
    That operator is separable, the same along both axes and, away from the image's border, periodic
    in its reduction's block of f pixels: c(d) from delta images at the f offsets d in a block gives
    h(dy, dx) = c(dy) c(dx) / c(0). Cached, read-only."""
    factor = max(1, int(sigma_px // 4))
    height, width = shape
    y0, x0 = (height // 2) // factor * factor, (width // 2) // factor * factor
    column = np.zeros(factor)
    delta = np.zeros(shape, np.complex64)
    for d in range(factor):
        delta[y0 + d, x0] = 1.0
        column[d] = float(halo(delta, sigma_px)[y0 + d, x0].real)
        delta[y0 + d, x0] = 0.0
    one = column / math.sqrt(column[0])
    weights = np.outer(one[np.arange(height) % factor], one[np.arange(width) % factor])
    weights.setflags(write=False)
    return weights


@dataclass
class StrayFit:
    """One capture at one halo width: the share, its standard error and the weighted residual."""

    share: float
    share_se: float
    chi2: float
    residuals: int  # the fit's degrees of freedom (board pixels less the design's columns)


def stray_fits(capture: Capture, grid: NDArray[np.float64]) -> list[StrayFit]:
    """The stray share of one capture for every width of HALO_GRID_PX (see the module docstring)."""
    camera = capture.camera
    wavenumber = 2.0 * math.pi / mixing_range_m(camera)
    inv_cos = inverse_cosine_image(camera)
    depth = np.nan_to_num(np.asarray(capture.depth_m, np.float64))
    assert capture.intensity is not None
    amplitude = np.asarray(capture.intensity, np.float64)
    if amplitude.ndim == 3:
        amplitude = amplitude.mean(axis=2)
    phasor = amplitude * np.exp(1j * wavenumber * depth * inv_cos)
    mask = board_region(grid, depth, amplitude, camera)
    # the squares' edges left out: there the core's model error (a few tenths of a px of blur) fits as
    # a narrow halo with a large share, which made the residual favour the narrowest widths
    gy, gx = np.gradient(cv2.GaussianBlur(amplitude, (0, 0), 1.0))
    gradient = np.hypot(gx, gy)
    if mask.any():
        edges = gradient > EDGE_GRADIENT_SHARE * np.percentile(gradient[mask], 99)
        size = 2 * STRAY_EDGE_CLEAR_PX + 1
        mask &= cv2.dilate(edges.astype(np.uint8), np.ones((size, size), np.uint8)) == 0
    mask[1::2, :] = False  # every second pixel each way: the same fit, four times quicker
    mask[:, 1::2] = False
    rows, cols = np.nonzero(mask)
    x = (cols - camera.cx) / camera.fx
    y = (rows - camera.cy) / camera.fy
    measured = phasor[rows, cols]
    a = np.abs(measured)
    root = np.sqrt(1.0 / (a + 0.05 * np.median(a)))  # weights: shot noise's variance grows with the light
    plane_terms = np.column_stack([x, y, np.ones_like(x)])
    depth_at, inv_cos_at = depth[rows, cols], inv_cos[rows, cols]
    unturn = np.exp(-1j * wavenumber * depth_at * inv_cos_at)
    # the plane's amplitude-weighted terms (its phase error) do not change with the width: their part
    # of the normal equations is formed once
    fixed = np.column_stack([a * x, a * y, a, a * x * x, a * x * y, a * y * y]) * root[:, None]
    fixed_normal = fixed.T @ fixed
    fits = []
    for width_px in HALO_GRID_PX:
        # the pixel's own light (and noise) left out of its halo image
        own = self_weight((depth.shape[0], depth.shape[1]), width_px)[rows, cols]
        q = (halo(phasor, width_px)[rows, cols] - own * measured) / (1.0 - own)
        share = 0.0
        for _ in range(PLANE_ITERATIONS):
            core = (measured - share * q) / (1.0 - share)
            z = depth_at + np.angle(core * unturn) / (wavenumber * inv_cos_at)
            strength = np.abs(core)
            coefficients = least_squares_solve(plane_terms * strength[:, None], strength / z)
            turned = np.exp(-1j * wavenumber * inv_cos_at / (plane_terms @ coefficients))
            im_p, im_q = (measured * turned).imag * root, (q * turned).imag * root  # weighted
            normal = np.empty((7, 7))
            normal[0, 0], normal[0, 1:] = im_q @ im_q, im_q @ fixed
            normal[1:, 0], normal[1:, 1:] = normal[0, 1:], fixed_normal
            solution = normal_solve(normal, np.concatenate([[im_q @ im_p], im_p @ fixed]))
            share = float(np.clip(solution[0], -0.2, 0.4))
        # the share the loop used (clipped), and its residual: an unclipped least-squares share (a board
        # at 3 m read 19.3) is no share
        chi2 = float(np.sum((im_p - im_q * share - fixed @ solution[1:]) ** 2))
        freedom = len(im_p) - len(solution)
        variance = np.linalg.pinv(normal)[0, 0] * chi2 / max(freedom, 1)
        fits.append(StrayFit(share, math.sqrt(max(variance, 0.0)), chi2, freedom))
    return fits


@dataclass
class StrayEstimate:
    """The stray share and halo width from all captures' fits (stray_by_profile)."""

    share: float
    share_sd: float
    halo_sigma_px: float
    mode: int  # the index in HALO_GRID_PX of the most likely width


def stray_by_profile(tables: list[list[StrayFit]]) -> StrayEstimate:
    """The share and halo width from each capture's stray_fits (see the module docstring): the widths
    weighted by their profile likelihood exp(-chi2 / 2), each capture's residual in units of its own
    best width's residual variance, summed over the captures (a flat prior over the grid, about
    even in log width); the share at a width the captures' inverse-variance mean; the share and
    log width marginalised over the widths."""
    shares = np.array([[fit.share for fit in fits] for fits in tables])
    errors = np.maximum(np.array([[fit.share_se for fit in fits] for fits in tables]), 1e-6)
    chi2 = np.array([[fit.chi2 for fit in fits] for fits in tables])
    freedom = np.array([[max(fit.residuals, 1) for fit in fits] for fits in tables])
    widths = np.log(np.array(HALO_GRID_PX))
    n = len(tables)
    best = chi2.min(axis=1, keepdims=True)
    profile = ((chi2 - best) / (np.maximum(best, 1e-300) / freedom)).sum(axis=0)
    likelihood = np.exp(-0.5 * (profile - profile.min()))
    p = likelihood / likelihood.sum()
    weight = 1.0 / errors**2
    mean = (weight * shares).sum(axis=0) / weight.sum(axis=0)
    # within a width: the mean's error, widened by sqrt(Q / dof) where the captures disagree beyond
    # their errors (Cochran's Q), and the share's change across half a grid step either side (the
    # width lies between grid points)
    q = (weight * (shares - mean) ** 2).sum(axis=0)
    widen = np.maximum(1.0, q / (n - 1)) if n > 1 else np.ones_like(q)
    within = widen / weight.sum(axis=0) + (np.gradient(mean, widths) * np.gradient(widths) / 2.0) ** 2 / 3.0
    share = float(p @ mean)
    share_sd = math.sqrt(float(p @ (within + (mean - share) ** 2)))
    return StrayEstimate(share, share_sd, math.exp(float(p @ widths)), int(np.argmax(p)))


def board_plane(grid: NDArray[np.float64], target: TargetSpec, capture: Capture) -> tuple[NDArray[Any], float]:
    """The board's plane in the camera frame from its inner corners (cv2.solvePnP with the camera's
    intrinsics): unit normal n and offset n . p of its points. A part of the board will do: its
    corners' spacing fixes the plane, wherever on the board they are."""
    rows, cols, _ = grid.shape
    assert capture.intensity is not None
    amplitude = np.asarray(capture.intensity, np.float32)
    amplitude = amplitude.mean(axis=2) if amplitude.ndim == 3 else amplitude
    # a grid found with CALIB_CB_LARGER on a board that overflows the view reaches past the image:
    # only corners a refinement window inside it are used
    height, width = amplitude.shape
    reach = max(CORNER_WINDOW_PX) + 1
    xy = grid.reshape(-1, 2)
    inside = (xy[:, 0] >= reach) & (xy[:, 0] <= width - 1 - reach) & (xy[:, 1] >= reach)
    inside &= xy[:, 1] <= height - 1 - reach
    if inside.sum() < 6:
        raise CalibrationError(f"{capture.name}: fewer than 6 corners inside the image for the board's plane")
    # the detector's corners sit ~0.1 px toward the board's centre (its distance from them reads
    # 0.3-1.4 mm far at 0.5-1.5 m); refined on the saddle (cornerSubPix) within 0.4 mm
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    refined = cv2.cornerSubPix(
        amplitude / max(float(amplitude.max()), 1e-9),
        xy[inside].reshape(-1, 1, 2).astype(np.float32),
        CORNER_WINDOW_PX,
        (-1, -1),
        criteria,
    )
    j, i = np.mgrid[0:rows, 0:cols]
    objects = (np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * target.square_m)[inside]
    camera = capture.camera
    ok, rvec, tvec = cv2.solvePnP(
        objects,
        refined.reshape(-1, 2).astype(np.float64),
        camera.matrix,
        camera.distortion_array,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise CalibrationError(f"{capture.name}: the board's pose could not be solved from its corners")
    normal = cv2.Rodrigues(rvec)[0][:, 2]
    return normal, float(normal @ tvec.ravel())


def capture_distance_errors(
    capture: Capture, grid: NDArray[np.float64], target: TargetSpec, share: float, halo_px: float
) -> dict[int, tuple[float, float, int]]:
    """One capture's distance error per ERROR_BIN_M bin of measured ray length: the board pixels'
    ray length (the lens's halo removed from their phasors, as extraction does) less the ray length
    to the board's plane from its corners, brightness-weighted mean per bin: {bin: (error m, its
    standard error m, pixels)}. The board's pixels: inside the corners' hull and, beyond it, those
    within PLANE_BAND_M of the plane (twice the halo's width, at least PLANE_EDGE_PX, inside where
    they stop)."""
    camera = capture.camera
    wavenumber = 2.0 * math.pi / mixing_range_m(camera)
    inv_cos = inverse_cosine_image(camera)
    depth = np.nan_to_num(np.asarray(capture.depth_m, np.float64))
    assert capture.intensity is not None
    amplitude = np.asarray(capture.intensity, np.float64)
    if amplitude.ndim == 3:
        amplitude = amplitude.mean(axis=2)
    try:
        normal, offset = board_plane(grid, target, capture)
    except CalibrationError as problem:
        log.warning("%s: left out of the distance error", problem)
        return {}
    height, width = depth.shape
    v, u = np.mgrid[0:height, 0:width]
    rays = pixels_to_rays(np.column_stack([u.ravel(), v.ravel()]).astype(np.float64), camera)
    plane_all = (offset / (rays @ normal) * np.linalg.norm(rays, axis=1)).reshape(height, width)
    hull = board_mask(grid, depth.shape) & (depth > 0)
    if abs(float(np.median((depth * inv_cos - plane_all)[hull]))) > MAX_PLANE_DISAGREEMENT_M:
        log.warning(  # the corners' grid is not the board's
            "%s: the board's plane from its corners is %.0f mm off its depth: left out of the distance error",
            capture.name,
            1000 * float(np.median((depth * inv_cos - plane_all)[hull])),
        )
        return {}
    # beyond the corners' hull, the board's pixels on its plane (a near view's partial grid covers a
    # small part of a board that fills the view), clear of where they stop (its outline) by twice the
    # halo's width: there the light behind the board mixes in, whose removal rests on the stray share
    on_plane = (depth > 0) & (np.abs(depth * inv_cos - plane_all) < PLANE_BAND_M)
    size = 2 * max(PLANE_EDGE_PX, round(2 * halo_px)) + 1
    on_plane = cv2.erode(on_plane.astype(np.uint8), np.ones((size, size), np.uint8), borderValue=1) > 0
    rows, cols = np.nonzero(hull | on_plane)
    ray_m = depth[rows, cols] * inv_cos[rows, cols]
    if share > 0:
        phasor = amplitude * np.exp(1j * wavenumber * depth * inv_cos)
        measured = phasor[rows, cols]
        ray_m = ray_m + halo_shift_m(measured, halo(phasor, halo_px)[rows, cols], share, mixing_range_m(camera))
    error = ray_m - plane_all[rows, cols]
    weight = amplitude[rows, cols]
    bins = np.floor(ray_m / ERROR_BIN_M).astype(int)
    out = {}
    values, counts = np.unique(bins, return_counts=True)
    if not len(values):
        return {}
    least = max(ERROR_MIN_PIXELS, int(ERROR_MIN_SHARE * counts.max()))
    for value, count in zip(values[1:-1], counts[1:-1], strict=True):
        inside = bins == value
        if count < least:
            continue
        w, e = weight[inside], error[inside]
        mean = float(np.sum(w * e) / np.sum(w))
        scatter = float(np.sqrt(np.sum(w * (e - mean) ** 2) / np.sum(w)))
        out[int(value)] = (mean, scatter / math.sqrt(inside.sum()), int(inside.sum()))
    return out


def distance_error_table(
    per_capture: list[dict[int, tuple[float, float, int]]],
) -> tuple[tuple[float, float, float], ...] | None:
    """The captures' bins combined: per bin the mean over the captures that cover it, at the bins'
    centres; None where fewer than two bins are covered. Its sd is the scatter between captures (each
    capture's plane from its corners is off by its own few tenths of a mm: the pixels' formal error,
    hundredths, is no measure of that) over sqrt(captures): the scatter pooled over the bins within
    SCATTER_WINDOW_M that two or more captures cover (at least SCATTER_MIN of them, else the nearest
    SCATTER_MIN), widened by Student's t for the captures it came from (68 % within 1 sd however few),
    at least the bin's largest formal error. Where no bin is covered twice there is no
    scatter to pool and the sd is the formal error (logged)."""
    values = sorted({key for bins in per_capture for key in bins})
    entries = {value: [(k, *bins[value]) for k, bins in enumerate(per_capture) if value in bins] for value in values}
    # each capture's deviation from its bin's mean, scaled to the scatter of one capture (n / (n - 1)),
    # with the capture it came from
    where, squares, owners = [], [], []
    for value, rows in entries.items():
        if len(rows) > 1:
            errors = np.array([e for _, e, _, _ in rows])
            scale = len(errors) / (len(errors) - 1)
            where += [(value + 0.5) * ERROR_BIN_M] * len(rows)
            squares += list(scale * (errors - errors.mean()) ** 2)
            owners += [k for k, _, _, _ in rows]
    if values and not where:
        log.warning("distance error: no distance is covered by two captures: its sd is the fit's formal error only")
    offsets_all, squares_all, owners_all = np.array(where), np.array(squares), np.array(owners)
    table = []
    for value in values:
        distance = (value + 0.5) * ERROR_BIN_M
        errors = np.array([e for _, e, _, _ in entries[value]])
        sd = max(se for _, _, se, _ in entries[value])
        if len(offsets_all):
            offsets = np.abs(offsets_all - distance)
            near = offsets <= SCATTER_WINDOW_M
            if near.sum() < SCATTER_MIN:
                near = offsets <= np.sort(offsets)[min(SCATTER_MIN, len(offsets)) - 1]
            # a scatter from a few captures is itself uncertain (a capture's deviations in neighbouring
            # bins are one deviation): Student's t for their degrees of freedom keeps 68 % within 1 sd
            freedom = max(len(set(owners_all[near].tolist())) - 1, 1)
            scatter = math.sqrt(float(squares_all[near].mean()) / len(errors))
            sd = max(sd, float(student_t.ppf(STANDARD_COVERAGE, freedom)) * scatter)
        table.append((distance, float(errors.mean()), sd))
    return tuple(table) if len(table) >= 2 else None


def board_distance(capture: Capture, grid: NDArray[np.float64]) -> float:
    """The board's distance (m): the median valid depth at its inner corners inside the image (nan: none)."""
    corners = np.round(grid.reshape(-1, 2)).astype(int)
    depth = np.asarray(capture.depth_m, np.float64)
    height, width = depth.shape  # a grid found with CALIB_CB_LARGER may reach past the image
    corners = corners[(corners[:, 0] >= 0) & (corners[:, 0] < width) & (corners[:, 1] >= 0)]
    corners = corners[corners[:, 1] < height]
    on_board = depth[corners[:, 1], corners[:, 0]]
    valid = on_board[np.isfinite(on_board) & (on_board > 0)]
    return float(np.median(valid)) if len(valid) else float("nan")


def check_estimate(estimate: OpticsEstimate, camera: CameraModel) -> None:
    """Raises CalibrationError (one line) where a figure lies outside what camera.json's reader takes
    (formats.CAMERA_PHYSICS, a stray share in [0, MAX_STRAY_SHARE)): the optics never write what
    extraction refuses."""
    low, high, unit = CAMERA_PHYSICS["psf_sigma_px"]
    checks = [
        ("psf_sigma_px", estimate.psf_sigma_px, low, high, unit),
        ("halo_sigma_px", estimate.halo_sigma_px, 2.0, math.hypot(camera.width, camera.height), "px"),
    ]
    for key, value, low, high, unit in checks:
        if not (math.isfinite(value) and low <= value <= high):
            raise CalibrationError(
                f"the measured {key} {value:g} lies outside {low:g}-{high:g} {unit.split(' ')[0]}: "
                "not a lens (check the captures: the board, its distance, the camera.json they carry)"
            )
    share, share_sd = estimate.stray_share, estimate.stray_share_sd
    if not (math.isfinite(share) and share < MAX_STRAY_SHARE and math.isfinite(share_sd)):
        raise CalibrationError(
            f"the measured stray_share {share:g} (sd {share_sd:g}) is not a share in [0, {MAX_STRAY_SHARE:g}): "
            "check the captures (the board, its distance, the camera.json they carry)"
        )


def measure_optics(captures: list[Capture], target: TargetSpec) -> OpticsEstimate:
    """The lens's core blur, stray share and halo width from checkerboard captures (one or more;
    several distances make the halo width better determined). A capture whose board gives no grid of
    corners or too few edges is left out (logged) while another one measures."""
    if not captures:
        raise CalibrationError("optics needs at least one checkerboard capture")
    per_capture, sigmas, tables, grids, used, problems = [], [], [], [], [], []
    for capture in captures:
        if capture.intensity is None:
            raise CalibrationError(f"{capture.name}: no intensity.png (the amplitude image is needed)")
        try:
            grid = corner_grid(capture.intensity, target)
        except CalibrationError as error:
            problems.append(f"{capture.name}: {error}")
            continue
        amplitude = np.asarray(capture.intensity, np.float64)
        if amplitude.ndim == 3:
            amplitude = amplitude.mean(axis=2)
        edge_values = [s for s in (edge_sigma(amplitude, a, b) for a, b in capture_edges(grid)) if s is not None]
        if len(edge_values) < 5:
            problems.append(f"{capture.name}: fewer than 5 checkerboard edges could be fitted")
            continue
        hull = board_mask(grid, amplitude.shape)
        valid = hull & np.isfinite(capture.depth_m) & (np.nan_to_num(capture.depth_m) > 0)
        if valid.sum() < MIN_VALID_SHARE * max(int(hull.sum()), 1):  # a saturated or empty depth image
            problems.append(
                f"{capture.name}/depth.png: valid depth on {100 * valid.sum() / max(int(hull.sum()), 1):.0f} % "
                f"of the board (at least {100 * MIN_VALID_SHARE:.0f} % needed)"
            )
            continue
        distance = board_distance(capture, grid)
        if not BOARD_DISTANCE_M[0] <= distance <= BOARD_DISTANCE_M[1]:
            problems.append(
                f"{capture.name}: the board is {distance:.2f} m away, outside the {BOARD_DISTANCE_M[0]:g}-"
                f"{BOARD_DISTANCE_M[1]:g} m the optics measurement holds for"
            )
            continue
        used.append(capture)
        sigma = float(np.median(edge_values))
        sigmas.append((sigma, 1.25 * float(np.std(edge_values)) / math.sqrt(len(edge_values))))
        fits = stray_fits(capture, grid)
        tables.append(fits)
        grids.append(grid)
        per_capture.append(CaptureOptics(capture.name, distance, len(edge_values), sigma, float("nan")))
    if not used:  # one capture's problem is the command's (several: the first of them)
        raise CalibrationError(problems[0])
    for problem in problems:  # a near view whose part of the board gave no grid: the others measure
        log.warning("%s: left out of the optics", problem)
    captures = used
    stray = stray_by_profile(tables)

    def distance_errors(estimate: StrayEstimate) -> list[dict[int, tuple[float, float, int]]]:
        return [
            capture_distance_errors(capture, grid, target, estimate.share, estimate.halo_sigma_px)
            for capture, grid in zip(captures, grids, strict=True)
        ]

    errors_per_capture = distance_errors(stray)
    table = distance_error_table(errors_per_capture)
    if table is not None and mixing_range_m(captures[0].camera) < REFIT_RANGE_M:
        # the stray fit again on the depth less the distance error just measured: a wiggle whose period
        # is short against the board's depth span (0.31 m at 120 MHz) is no plane and read as stray
        # light (the demo twin's 3 % in 40 px: 3.82 +- 0.23 % in 35 px, now 2.97 +- 0.13 in 39). Only
        # there: at longer wavelengths the plane's terms follow the wiggle, and a table's rows next to
        # the board's outline, a few mm off, subtracted everywhere cost more (bench.accuracy_optics
        # draw 17-4, 3.05 % in 10 px: 3.13 +- 0.11 in 10 without the second pass, 3.90 +- 0.31 in 8 with)
        tables = [
            stray_fits(
                dataclasses.replace(
                    capture,
                    depth_m=corrected_depth(
                        np.asarray(capture.depth_m, np.float32),
                        dataclasses.replace(capture.camera, distance_error=table),
                    ),
                ),
                grid,
            )
            for capture, grid in zip(captures, grids, strict=True)
        ]
        stray = stray_by_profile(tables)
        errors_per_capture = distance_errors(stray)
        table = distance_error_table(errors_per_capture)
    share, share_sd, halo_px = stray.share, stray.share_sd, stray.halo_sigma_px
    shares = np.array([fits[stray.mode].share for fits in tables])
    n = len(captures)
    psf_values = np.array([s for s, _ in sigmas])
    psf_sd = max(float(np.std(psf_values)) / math.sqrt(n), float(np.sqrt(np.mean([e**2 for _, e in sigmas]) / n)))
    for record, value in zip(per_capture, shares, strict=True):
        record.stray_share = float(value)
    estimate = OpticsEstimate(
        float(np.median(psf_values)),
        psf_sd,
        share,
        share_sd,
        halo_px,
        per_capture,
        table,
    )
    check_estimate(estimate, captures[0].camera)
    return estimate
