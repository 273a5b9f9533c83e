"""Depth of the front bar's surface at each image crossing, from the depth and amplitude images.

front_depth: the bars' depth slope and which family lies in front; core_depth: the depth from a small
disc of pixels on the crossing; with an amplitude image unmixed_depth, which removes from each pixel's
phasor the light the measured lens (cellctl.perception.lens) brought there from the background and
the stray-light halo; local_background: the background seen through the mesh's holes (a backdrop
too dim for a depth still lends its light, its phase from a plane through the holes that show one);
on_background: crossings that do not stand in front of that background (dropped). Phases use the
mixing wavelength (mixing_range_m: c / 2 modulation_hz; the unambiguous range CameraModel.range_m
without one); the folding checks use the unambiguous range.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from cellctl.formats import CameraModel
from cellctl.perception.common import MIN_GAP_M, nanmedian_rows, pixels_to_rays
from cellctl.perception.lens import HaloImage, Lens, edge_angles, stripe_coverage

AMPLITUDE_SHARE = 0.9  # core pixels darker than this share of the front bar's brightest are mixed
# depth of a crossing from the disc's pixels: the mean of a few of them, (bar px - 1)^2 many (at least
# LOWEST_K): the median ones where bars are MEDIAN_FROM_BAR_PX wide or more (their core holds unmixed
# pixels, and an extreme value of n noisy ones reads one noise sigma off), the front-most ones on
# thinner bars, where mixing pushes every pixel back by more than the noise (with the lens core's
# 0.5 px blur and a wall 2 m behind, bars up to 2.5 px wide: at 1 m, 4 mm bars read 1.4 mm sigma
# front-most vs 2.2 mm median, 10 frames averaged; bench.accuracy_extract)
LOWEST_PER_PX2 = 1.0
MEDIAN_FROM_BAR_PX = 2.5
# on bars STRIP_FROM_BAR_PX wide or more only the disc's pixels within STRIP_ACROSS bar widths of the
# front bar's centre line: seen steeply the back bar, which faces the camera, fills much of the disc
STRIP_ACROSS = 0.3
STRIP_FROM_BAR_PX = 3.0
LOWEST_K = 1
SPEED_OF_LIGHT_M_S = 299_792_458.0
AMPLITUDE_FLOOR = 0.6  # the AMPLITUDE_SHARE reference is at least this share of the disc's brightest
# unmixed_depth: of the disc's pixels those whose background share lies within BETA_SLACK of the
# least (the pixels next to the crossing's centre, where the share is small and a 0.1 px error of
# the fitted bar lines changes it least); WIDTH_PASSES passes of the bar width from the unmixed depth
# (the raw depth reads 2-3 % far through a soft lens, and a bar too narrow overstates the share)
BETA_SLACK = 0.03
WIDTH_PASSES = 3
FRONT_SHARE = 0.6  # unmixed pixels whose bar light is at least this share the front bar's
# the mixing removed is known to this share (the lens measured to ~5 % in blur, ~15 % in stray share)
MIXING_UNCERTAINTY = 0.1


def front_depth(
    depth_m: NDArray[np.float32],
    centres: NDArray[np.float64],
    directions: NDArray[np.float64],
    pitch_px: NDArray[np.float64],
    bar_px: NDArray[np.float64],
    amplitude: NDArray[Any] | None = None,
    focal_px: float = 570.0,
    background: Surroundings | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """z of the front bar's surface at each crossing, which family is in front, and z's standard
    uncertainty (NaN where core_depth gives none).

    Depth is read at the pixels nearest each bar's centre line, +-0.35 pitch either side. Its slope
    along each bar (median of the slopes between samples symmetric about the crossing: robust to
    mixed pixels and dropouts) gives the mesh's depth gradient in the image, which core_depth needs.
    The front family is the one whose bars lie nearer at most crossings (a welded mesh has one front
    layer), so one noisy crossing cannot flip it. With an amplitude image and surroundings the bars'
    own depth (bar_line_depth) decides, on at most LINE_CROSSINGS crossings evenly spread in index
    order (spread over the image as far as the crossings come in grid order).
    """
    height, width = depth_m.shape
    n = len(centres)
    if n == 0:
        return np.zeros(0), np.zeros(0, np.int64), np.zeros(0)
    steps = np.arange(-1.0, 1.0001, 0.1)  # times 0.35 pitch (finer steps: the same slopes, 5 % slower)
    t = steps[None, :] * (0.35 * pitch_px)[:, None]  # (N, T)
    depths, slopes = [], []
    half = len(steps) // 2
    for family in range(2):
        xy = centres[:, None, :] + t[:, :, None] * directions[:, None, family, :]
        cols = np.clip(np.round(xy[..., 0]).astype(int), 0, width - 1)
        rows = np.clip(np.round(xy[..., 1]).astype(int), 0, height - 1)
        inside = (xy[..., 0] > -0.5) & (xy[..., 0] < width - 0.5) & (xy[..., 1] > -0.5)
        inside &= xy[..., 1] < height - 0.5
        z = np.where(inside, depth_m[rows, cols], np.nan)
        depths.append(z)
        pair_slopes = (z[:, -1:half:-1] - z[:, :half]) / (t[:, -1:half:-1] - t[:, :half])
        enough = np.isfinite(pair_slopes).sum(axis=1) >= 4
        slopes.append(np.where(enough, nanmedian_rows(pair_slopes), 0.0))
    clear = np.abs(t) > (0.5 * bar_px + 1.5)[:, None]
    brightness: list[NDArray[np.float64]] = []
    raw_depths = depths
    if amplitude is not None and background is not None:
        # the vote on the bars' own depth, the lens's mixing undone: seen steeply the front bars (along
        # the view) are darker than the back ones and mix more, which can outweigh their 2 r lead
        # (on LINE_CROSSINGS of the crossings at most, evenly spread: both the vote and the layers are
        # medians over the frame)
        some = np.unique(np.linspace(0, n - 1, min(n, LINE_CROSSINGS)).round().astype(np.int64))
        around = dataclasses.replace(
            background,
            ray_m=background.ray_m[some],
            phasor=None if background.phasor is None else background.phasor[some],
        )
        lines = [
            bar_line_depth(depth_m, amplitude, centres[some], directions[some, family], t[some], bar_px[some], around)
            for family in range(2)
        ]
        depths = [z for z, _ in lines]
        clear = clear[some]
        brightness = [nanmedian_rows(np.where(clear, a, np.nan)) for _, a in lines]
    median_a = nanmedian_rows(np.where(clear, depths[0], np.nan))
    median_b = nanmedian_rows(np.where(clear, depths[1], np.nan))
    comparable = np.isfinite(median_a) & np.isfinite(median_b)
    votes_b = int(np.sum(median_b[comparable] < median_a[comparable]))
    front_family = 1 if votes_b > comparable.sum() - votes_b else 0
    layers = None
    if brightness and background is not None:
        medians = (median_a, median_b)
        layers = bar_layers(
            medians[1 - front_family] - medians[front_family],
            brightness[1 - front_family] / brightness[front_family],
            background.bar_m,
        )
    front = np.full(n, front_family, np.int64)
    # gradient g with g . a = slope_a and g . b = slope_b (a, b: the two bar directions, unit)
    a_dir, b_dir = directions[:, 0], directions[:, 1]
    s_a, s_b = np.nan_to_num(slopes[0]), np.nan_to_num(slopes[1])
    determinant = a_dir[:, 0] * b_dir[:, 1] - a_dir[:, 1] * b_dir[:, 0]
    safe = np.where(np.abs(determinant) > 0.2, determinant, np.inf)
    gradient = np.column_stack(
        [(s_a * b_dir[:, 1] - s_b * a_dir[:, 1]) / safe, (a_dir[:, 0] * s_b - b_dir[:, 0] * s_a) / safe]
    )
    # no surface seen by the camera is steeper than 60 deg: z tan(60 deg) / f per pixel
    steepest = np.nan_to_num(nanmedian_rows(np.concatenate(raw_depths, axis=1)), nan=1.0) * 1.8 / focal_px
    scale = np.minimum(1.0, steepest / np.maximum(np.linalg.norm(gradient, axis=1), 1e-12))
    gradient = gradient * scale[:, None]
    front_dirs, back_dirs = directions[np.arange(n), front], directions[np.arange(n), 1 - front]
    z_m, sigma_m = core_depth(depth_m, centres, bar_px, gradient, amplitude, front_dirs, background, back_dirs, layers)
    if background is not None:
        z_m = np.where(on_background(z_m, centres, background.camera, background.ray_m), np.nan, z_m)
    return z_m, front, sigma_m


GAP_LIMITS = (0.5, 4.0)  # bar_layers: the back bar's lag, in bar diameters, is held within these


@dataclass(frozen=True)
class Layers:
    """How the back bars' light differs from the front bars' near a crossing, one figure per frame:
    gap_m, how much farther (z) the back bar's surface is seen than the front bar's (one bar diameter
    head-on, nearly two at 50 deg), and brightness, the back bar's over the front bar's (the front
    bars, seen steeply along their length, are the darker)."""

    gap_m: float
    brightness: float


def bar_layers(gaps_m: NDArray[np.float64], ratios: NDArray[np.float64], bar_m: float) -> Layers:
    """Layers from the crossings' back-minus-front depths and brightness ratios along the bars' lines
    (medians over the frame; one bar diameter and equal brightness where too few crossings say)."""
    gaps, ratios = gaps_m[np.isfinite(gaps_m)], ratios[np.isfinite(ratios) & (ratios > 0)]
    gap = float(np.median(gaps)) if len(gaps) >= 4 else bar_m
    ratio = float(np.median(ratios)) if len(ratios) >= 4 else 1.0
    return Layers(float(np.clip(gap, GAP_LIMITS[0] * bar_m, GAP_LIMITS[1] * bar_m)), float(np.clip(ratio, 0.2, 5.0)))


LINE_CROSSINGS = 64  # front_depth: the bars' own depth (vote, layers) on at most this many crossings
LINE_COVERAGE = 0.5  # bar_line_depth: samples the bar covers less than this share of are left out


def bar_line_depth(
    depth_m: NDArray[np.float32],
    amplitude: NDArray[Any],
    centres: NDArray[np.float64],
    direction: NDArray[np.float64],
    t: NDArray[np.float64],
    bar_px: NDArray[np.float64],
    around: Surroundings,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """z of one bar's own surface at samples t (N, T) px along its centre line through each crossing
    (direction (N, 2)), the lens's mixing undone as in unmixed_depth but for one bar alone: the halo
    removed, then the background's share (1 - c) of the core-blurred pixel (c: the bar's coverage,
    stripe_coverage of the pixel's offset from the line) subtracted; and the bar's brightness there
    (the unmixed phasor's magnitude). NaN where c < LINE_COVERAGE or nothing is measured. around's (N,)
    arrays are the crossings' centres'."""
    camera, lens = around.camera, around.lens
    height, width = depth_m.shape
    xy = centres[:, None, :] + t[:, :, None] * direction[:, None, :]
    cols = np.clip(np.round(xy[..., 0]).astype(int), 0, width - 1)
    rows = np.clip(np.round(xy[..., 1]).astype(int), 0, height - 1)
    inside = (xy[..., 0] > -0.5) & (xy[..., 0] < width - 0.5) & (xy[..., 1] > -0.5) & (xy[..., 1] < height - 0.5)
    at = rows * width + cols  # flat indices: np.take is several times quicker than 2-d fancy indexing
    z = np.take(depth_m, at).astype(np.float64)
    measured = inside & np.isfinite(z)
    z = np.where(measured, z, 0.0)
    inv_cos = inverse_cosine_image(camera).take(at)
    phasor = without_halo(
        _phasors(z, np.asarray(np.take(amplitude, at), np.float64), inv_cos, mixing_range_m(camera)), cols, rows, around
    )
    background = around.phasor if around.phasor is not None else np.zeros(len(centres), np.complex128)
    base = np.round(centres).astype(int)
    background = without_halo(
        background[:, None], base[:, 0:1].clip(0, width - 1), base[:, 1:2].clip(0, height - 1), around
    )
    nx, ny = -direction[:, 1, None], direction[:, 0, None]
    across = (cols - xy[..., 0]) * nx + (rows - xy[..., 1]) * ny
    nx_b, ny_b = np.broadcast_to(nx, across.shape), np.broadcast_to(ny, across.shape)
    width_px = bar_px[:, None]  # (N, 1): broadcast against the samples by stripe_coverage
    coverage = stripe_coverage(across, nx_b, ny_b, width_px, lens.psf_sigma_px, edge_angles(nx, ny))
    bar = (phasor - (1.0 - coverage) * background) / np.maximum(coverage, 1e-3)
    wavenumber = 2.0 * np.pi / mixing_range_m(camera)
    turn = np.angle(bar * np.conj(phasor))
    z_bar = z + turn / wavenumber / inv_cos
    usable = measured & (coverage >= LINE_COVERAGE)
    return np.where(usable, z_bar, np.nan), np.where(usable, np.abs(bar), np.nan)


def mixing_range_m(camera: CameraModel) -> float:
    """The wavelength (in ray length) at which light mixes in a pixel: c / 2f of camera.json's
    modulation_hz, the mode's highest frequency, whose phase the reported depth carries (a
    multi-frequency mode's coarser ones only pick the wrap, so its unambiguous range is no mixing
    wavelength: 1.25 m at 120 MHz vs 5 m, where a wall 2.2 m behind a bar pulls its mixed pixels
    nearer, not farther); the unambiguous range without one."""
    if camera.modulation_hz is None or not camera.modulation_hz > 0:
        return camera.range_m
    return min(camera.range_m, SPEED_OF_LIGHT_M_S / (2.0 * camera.modulation_hz))


def corrected_depth(depth_m: NDArray[np.float32], camera: CameraModel) -> NDArray[np.float32]:
    """The depth image less the camera's measured distance error (camera.json "distance_error", as
    cellctl optics measures it; the image unchanged without one): each pixel's ray length r less the
    error at r, linear between the table's rows; none beyond them (a ToF camera's error is periodic in
    distance: its end rows' values carried further are no estimate, and put +1.4 mm on the demo's 0.4 m
    views from a table measured at 0.86-1.26 m)."""
    if camera.distance_error is None:
        return depth_m
    table = np.asarray(camera.distance_error, np.float64)
    inv_cos = inverse_cosine_image(camera)
    ray_m = np.multiply(depth_m, inv_cos, dtype=np.float64)
    # NaN (no measurement) stays NaN through the interpolation and the arithmetic: no mask needed
    ray_m -= np.interp(ray_m, table[:, 0], table[:, 1], left=0.0, right=0.0)
    ray_m /= inv_cos
    return ray_m.astype(np.float32)


def on_background(
    z_m: NDArray[np.float64], centres: NDArray[np.float64], camera: CameraModel, background_m: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Crossings that do not stand in front of the background seen through their holes (ray length
    background_m, NaN where none): noise on a dim background can look like a grid of bars, but a mesh
    stands at least MIN_GAP_M in front of what is behind it (modulo the unambiguous range)."""
    behind_m = behind_background_m(z_m, centres, camera, background_m)
    return np.isfinite(behind_m) & ((behind_m < MIN_GAP_M) | (behind_m > camera.range_m - MIN_GAP_M))


def behind_background_m(
    z_m: NDArray[np.float64], centres: NDArray[np.float64], camera: CameraModel, background_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """How far the background seen through each crossing's holes (ray length background_m) lies behind
    depth z_m along the crossing's ray, modulo the unambiguous range (NaN where there is no background)."""
    cols = np.clip(np.round(centres[:, 0]).astype(int), 0, camera.width - 1)
    rows = np.clip(np.round(centres[:, 1]).astype(int), 0, camera.height - 1)
    return (background_m - z_m * _inverse_cosines(cols, rows, camera)) % camera.range_m


def _phasors(
    z_m: NDArray[Any], amplitude: NDArray[Any], inv_cos: NDArray[Any], range_m: float
) -> NDArray[np.complex128]:
    """Correlation phasors a exp(i 2 pi d / R) of pixels with depth z along the axis (d = z / cos, the
    ray's length; R the unambiguous range)."""
    return cast(NDArray[np.complex128], amplitude * np.exp(1j * (2.0 * np.pi / range_m) * (z_m * inv_cos)))


@lru_cache(maxsize=8)
def inverse_cosine_image(camera: CameraModel) -> NDArray[np.float64]:
    """1 / cos(angle to the optical axis) of every pixel's ray, (H, W): a ray's length per unit z. Cached."""
    cols, rows = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    image = _inverse_cosines(cols, rows, camera)
    image.setflags(write=False)
    return image


def frame_phasors(depth_m: NDArray[Any], amplitude: NDArray[Any], camera: CameraModel) -> NDArray[np.complex64]:
    """The complex image a exp(i 2 pi d / R) of a whole frame (0 where there is no measurement), in
    single precision (cv2.polarToCart: a fifth of numpy's time; the halo it feeds is smooth), C-contiguous."""
    import cv2

    # (real, imag) pairs of float32 are a complex64 image: cv2.merge interleaves them at once
    return cv2.merge(list(frame_phasor_parts(depth_m, amplitude, camera))).view(np.complex64)[..., 0]


def frame_phasor_parts(
    depth_m: NDArray[Any], amplitude: NDArray[Any], camera: CameraModel
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """frame_phasors' real and imaginary parts, two float32 planes (what lens.halo_reduced reduces)."""
    import cv2

    depth = cv2.patchNaNs(np.array(depth_m, np.float32, copy=True), 0.0)
    phase = cv2.multiply(depth, _phase_per_depth(camera))
    magnitude = np.asarray(amplitude, np.float32) * (depth > 0)  # no light where no measurement
    real, imag = cv2.polarToCart(magnitude, cv2.max(phase, 0.0))
    return cast("NDArray[np.float32]", real), cast("NDArray[np.float32]", imag)


@lru_cache(maxsize=8)
def _phase_per_depth(camera: CameraModel) -> NDArray[np.float32]:
    """(H, W) float32: a pixel's phase per metre of depth (2 pi / R times its inverse cosine). Cached."""
    scale = inverse_cosine_image(camera).astype(np.float32) * np.float32(2.0 * np.pi / mixing_range_m(camera))
    scale.setflags(write=False)
    return scale


def _inverse_cosines(cols: NDArray[Any], rows: NDArray[Any], camera: CameraModel) -> NDArray[np.float64]:
    """1 / cos(angle to the optical axis) of the rays of integer pixels: a ray's length per unit z."""
    rays = pixels_to_rays(np.column_stack([cols.ravel(), rows.ravel()]).astype(np.float64), camera)
    return cast(NDArray[np.float64], np.linalg.norm(rays, axis=1).reshape(cols.shape))


def local_background(
    depth_m: NDArray[np.float32],
    amplitude: NDArray[np.float32] | None,
    evidence: NDArray[np.float32],
    centres: NDArray[np.float64],
    directions: NDArray[np.float64],
    pitch_px: NDArray[np.float64],
    camera: CameraModel,
) -> tuple[NDArray[np.float64], NDArray[np.complex128] | None]:
    """What lies behind the mesh around each crossing, seen at the four neighbouring holes' centres
    (half a pitch along both bars) where they show background (no bar evidence): its ray length
    (median, m; NaN where no hole shows any: nothing in range behind the mesh) and, with an amplitude
    image, its mean phasor (0 where none: no light to mix in). Where no hole shows any at half a
    pitch, nearer ones are tried (HOLE_FALLBACKS of the pitch): seen steeply one family's spacing is
    foreshortened to a fraction of the pitch, and half a pitch lands on the next bar. Where none
    shows depth but the holes show light (a backdrop below the confidence threshold), the phasor
    is _dim_background's (the ray length stays NaN: no measured background)."""
    height, width = depth_m.shape
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], float)
    ray_m = np.full(len(centres), np.nan)
    phasor = None if amplitude is None else np.zeros(len(centres), np.complex128)
    missing = np.arange(len(centres))
    seen: tuple[NDArray[Any], NDArray[Any], NDArray[np.float64]] = (np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    for share in (0.5, *HOLE_FALLBACKS):
        if len(missing) == 0:
            break
        a, b = directions[missing, 0], directions[missing, 1]
        reach_px = share * pitch_px[missing]
        offsets = reach_px[:, None, None] * (signs[None, :, :1] * a[:, None] + signs[None, :, 1:] * b[:, None])
        xy = centres[missing, None, :] + offsets  # (N, 4, 2)
        cols, rows = np.round(xy[..., 0]).astype(int), np.round(xy[..., 1]).astype(int)
        inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
        cols, rows = cols.clip(0, width - 1), rows.clip(0, height - 1)
        at = rows * width + cols  # flat indices: np.take is several times quicker than 2-d fancy indexing
        z = np.take(depth_m, at)
        hole = inside & np.isfinite(z) & (np.take(evidence, at) <= 0.0)
        inv_cos = inverse_cosine_image(camera).take(at)  # the cached rays' (the same values)
        found = nanmedian_rows(np.where(hole, z * inv_cos, np.nan))
        ray_m[missing] = found
        if share == 0.5:  # the holes' centres: the backdrop's points for _dim_background
            seen = (cols[hole], rows[hole], np.asarray(z[hole], np.float64))
        if phasor is not None and amplitude is not None:
            light = _phasors(np.where(hole, z, 0.0), np.take(amplitude, at), inv_cos, mixing_range_m(camera))
            phasor[missing] = np.where(hole, light, 0).sum(axis=1) / np.maximum(hole.sum(axis=1), 1)
        missing = missing[~np.isfinite(found)]
    if phasor is not None and amplitude is not None and len(missing):
        phasor[missing] = _dim_background(
            depth_m, amplitude, evidence, centres, directions, pitch_px, camera, seen, missing
        )
    return ray_m, phasor


HOLE_FALLBACKS = (0.3, 0.2)
# _dim_background: the backdrop plane is fitted to at least BACKDROP_LEAST hole pixels and used only where
# it fits them within BACKDROP_FIT of their depth (RMS)
BACKDROP_LEAST = 12
BACKDROP_FIT = 0.02


def _dim_background(
    depth_m: NDArray[np.float32],
    amplitude: NDArray[np.float32],
    evidence: NDArray[np.float32],
    centres: NDArray[np.float64],
    directions: NDArray[np.float64],
    pitch_px: NDArray[np.float64],
    camera: CameraModel,
    seen: tuple[NDArray[Any], NDArray[Any], NDArray[np.float64]],
    missing: NDArray[np.int64],
) -> NDArray[np.complex128]:
    """The background phasor of crossings (missing) whose holes show no valid depth: a backdrop too
    dim for the camera's confidence threshold (the far side of a steep view) still mixes its light
    into the bars, and its amplitude is in the image. Its ray length there comes from a plane fitted
    to the hole pixels that do show it (seen: their columns, rows and depth z; least squares,
    n . p = 1), when there are at least BACKDROP_LEAST and it fits them to BACKDROP_FIT of their depth
    (RMS); each hole pixel without bar evidence and with light gives amplitude exp(i 2 pi r / R),
    averaged as in local_background (0 where none: no light to mix in, as before)."""
    out = np.zeros(len(missing), np.complex128)
    cols_s, rows_s, z_s = seen
    if len(z_s) < BACKDROP_LEAST:
        return out
    rays_s = pixels_to_rays(np.column_stack([cols_s, rows_s]).astype(np.float64), camera)
    normal = np.linalg.lstsq(rays_s * z_s[:, None], np.ones(len(z_s)), rcond=None)[0]  # n . p = 1
    along = rays_s @ normal
    fitted = np.where(along > 0, 1.0 / np.where(along > 0, along, 1.0), np.inf)  # z on the plane
    if not np.sqrt(np.mean(((fitted - z_s) / z_s) ** 2)) <= BACKDROP_FIT:
        return out
    height, width = depth_m.shape
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], float)
    a, b = directions[missing, 0], directions[missing, 1]
    reach = 0.5 * pitch_px[missing]
    xy = centres[missing, None, :] + reach[:, None, None] * (
        signs[None, :, :1] * a[:, None] + signs[None, :, 1:] * b[:, None]
    )
    inside = (xy[..., 0] > -0.5) & (xy[..., 0] < width - 0.5) & (xy[..., 1] > -0.5) & (xy[..., 1] < height - 0.5)
    cols = np.clip(np.round(xy[..., 0]).astype(int), 0, width - 1)
    rows = np.clip(np.round(xy[..., 1]).astype(int), 0, height - 1)
    at = rows * width + cols
    light = np.asarray(np.take(amplitude, at), np.float64)
    hole = inside & ~np.isfinite(np.take(depth_m, at)) & (np.take(evidence, at) <= 0.0) & (light > 0)
    hole_rays = pixels_to_rays(np.column_stack([cols.ravel(), rows.ravel()]).astype(np.float64), camera)
    facing = hole_rays @ normal
    length = np.where(facing > 0, np.linalg.norm(hole_rays, axis=1) / np.where(facing > 0, facing, 1.0), np.nan)
    length = length.reshape(cols.shape)
    hole &= np.isfinite(length)
    phasor = np.where(hole, light * np.exp(1j * (2.0 * np.pi / mixing_range_m(camera)) * np.nan_to_num(length)), 0)
    return cast(NDArray[np.complex128], phasor.sum(axis=1) / np.maximum(hole.sum(axis=1), 1))


@dataclass
class Surroundings:
    """What the depth estimate needs besides a crossing's own pixels: the camera, the background
    around each crossing (local_background: ray length (N,), NaN where none, and its mean phasor (N,)
    with an amplitude image), the lens, the frame's halo H * P (None without stray light) and the
    bar diameter (m; bar_known: given, not the apparent width, an upper bound that unmixed_depth's
    coverages cannot use)."""

    camera: CameraModel
    ray_m: NDArray[np.float64]
    phasor: NDArray[np.complex128] | None
    lens: Lens
    halo_image: NDArray[np.complexfloating[Any, Any]] | HaloImage | None
    bar_m: float
    bar_known: bool = True


def without_halo(
    phasor: NDArray[np.complex128], cols: NDArray[Any], rows: NDArray[Any], around: Surroundings
) -> NDArray[np.complex128]:
    """Pixels' phasors at (cols, rows) with the lens's stray light removed: (P - s H * P) / (1 - s)."""
    share = around.lens.stray_share
    if share <= 0 or around.halo_image is None:
        return phasor
    halo_at = halo_values(around.halo_image, cols, rows)
    return cast(NDArray[np.complex128], (phasor - share * halo_at) / (1.0 - share))


def halo_values(
    image: NDArray[np.complexfloating[Any, Any]] | HaloImage, cols: NDArray[Any], rows: NDArray[Any]
) -> NDArray[np.complexfloating[Any, Any]]:
    """The halo image (full size, or a HaloImage: enlarged only here) at integer pixels (cols, rows)."""
    if isinstance(image, HaloImage):
        return image.at(cols, rows)
    return cast(NDArray[np.complexfloating[Any, Any]], np.take(image, rows * image.shape[1] + cols))  # flat: quicker


def unmixed_depth(
    depth_m: NDArray[np.float32],
    amplitude: NDArray[Any],
    centres: NDArray[np.float64],
    bar_px: NDArray[np.float64],
    gradient: NDArray[np.float64] | None,
    front_dirs: NDArray[np.float64],
    back_dirs: NDArray[np.float64],
    around: Surroundings,
    layers: Layers | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Depth of the front bar's surface at each crossing with the lens's mixing undone, and its
    standard uncertainty (_sigma).

    A pixel's phasor P holds its bars' light, the background's that the lens core K brought in and
    the halo's: P = (1 - s) (c B + beta G) + s H * S (cellctl.perception.lens). So first the halo is
    removed, P' = (P - s H * P) / (1 - s); then, from the fitted crossing (centre, both bars'
    directions) and the bar width w = bar diameter x f / z, each pixel's coverage by the front bar
    c_f and back bar c_b through the core (stripe_coverage), its background share
    beta = (1 - c_f)(1 - c_b), and the bars' own phasor (P' - beta G') / (1 - beta), G' the halo-free
    background phasor of the neighbouring holes. Its depth, less the mesh's depth slope and less the
    back bar's share of the bar light times one bar diameter (the back bar's front lies that much
    behind), is each pixel's estimate; the pixels whose beta is within BETA_SLACK of the disc's least
    (next to the centre, where beta is small and insensitive to the fitted lines' errors) are
    averaged, weighted by the inverse of their phase variance (|bar phasor|^2 / |P|).
    """
    camera, lens = around.camera, around.lens
    height, width = depth_m.shape
    wavenumber = 2.0 * np.pi / mixing_range_m(camera)
    focal_px = 0.5 * (camera.fx + camera.fy)
    reach = int(np.ceil(max(2.0, 0.5 * float(bar_px.max()) + 1.0)))
    offsets = np.arange(-reach, reach + 1)
    du, dv = np.meshgrid(offsets, offsets)
    base = np.round(centres).astype(int)
    cols, rows = base[:, 0, None] + du.ravel()[None], base[:, 1, None] + dv.ravel()[None]
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    cols, rows = cols.clip(0, width - 1), rows.clip(0, height - 1)
    at = rows * width + cols  # flat indices: np.take is several times quicker than 2-d fancy indexing
    inv_cos = inverse_cosine_image(camera).take(at)
    z = np.take(depth_m, at).astype(np.float64)
    measured = inside & np.isfinite(z)
    z = np.where(measured, z, 0.0)
    background = around.phasor if around.phasor is not None else np.zeros(len(centres), np.complex128)
    # the holes' background without its halo (the halo is smooth: as at the crossing)
    background = without_halo(
        background[:, None], base[:, 0:1].clip(0, width - 1), base[:, 1:2].clip(0, height - 1), around
    )[:, 0]
    du_c, dv_c = cols - centres[:, 0, None], rows - centres[:, 1, None]
    normals = [np.stack([-d[:, 1], d[:, 0]], axis=1) for d in (front_dirs, back_dirs)]
    across = [du_c * n[:, 0, None] + dv_c * n[:, 1, None] for n in normals]
    nx = [np.broadcast_to(n[:, 0, None], du_c.shape) for n in normals]
    ny = [np.broadcast_to(n[:, 1, None], du_c.shape) for n in normals]
    angles = [edge_angles(n[:, 0, None], n[:, 1, None]) for n in normals]  # one per crossing and bar, (N, 1)
    # phases relative to the disc's median ray length: differences stay far below half the range
    reference = nanmedian_rows(np.where(measured, z * inv_cos, np.nan))
    reference = np.where(np.isfinite(reference), reference, 0.0)
    width_px = bar_px[:, None]  # (N, 1): broadcast against the disc by the lens functions
    layers = layers if layers is not None else Layers(around.bar_m, 1.0)
    gap_m, ratio = layers.gap_m, layers.brightness
    # a ray meets the front bar's round surface r / sin(ray, bar) deep (the profile's depth, z)
    profile_m = (0.5 * around.bar_m * front_profile_scale(centres, front_dirs, gradient, reference, camera))[:, None]
    estimate = np.full(len(centres), np.nan)
    # the first pass's coverages on the whole disc; everything after them, in this pass and the later
    # ones, only on the pixels they leave eligible (_eligible: they hold every pixel a pass chooses, and
    # its least background share; their order kept)
    front = stripe_coverage(across[0], nx[0], ny[0], width_px, lens.psf_sigma_px, angles[0])
    back = stripe_coverage(across[1], nx[1], ny[1], width_px, lens.psf_sigma_px, angles[1])
    beta = (1.0 - front) * (1.0 - back)
    behind = back * (1.0 - front)  # the back bar's light where the front bar does not cover it
    front_share = front / np.maximum(front + ratio * behind, 1e-9)
    valid = measured & (front_share >= FRONT_SHARE)
    pick = _eligible(measured, front_share, beta, np.where(valid, beta, np.inf).min(axis=1, keepdims=True))
    if pick is not None:
        cols, rows, at, inv_cos, z, du_c, dv_c = (_take_rows(a, pick) for a in (cols, rows, at, inv_cos, z, du_c, dv_c))
        across = [_take_rows(a, pick) for a in across]
        front, back, beta, behind, front_share = (_take_rows(a, pick) for a in (front, back, beta, behind, front_share))
        measured = _take_rows(measured, pick)
        nx = [np.broadcast_to(n, pick.shape) for n in (nx[0][:, :1], nx[1][:, :1])]
        ny = [np.broadcast_to(n, pick.shape) for n in (ny[0][:, :1], ny[1][:, :1])]
    brightness = np.asarray(np.take(amplitude, at), np.float64)
    phasor = _phasors(z, brightness, inv_cos, mixing_range_m(camera))
    phasor = without_halo(phasor, cols, rows, around)
    slope = 0.0 if gradient is None else gradient[:, 0, None] * du_c + gradient[:, 1, None] * dv_c
    # the passes' constant phasors: the back bar's lag and the disc's reference phase
    back_lag = np.exp(1j * wavenumber * gap_m * inv_cos)
    unturn = np.exp(-1j * wavenumber * reference)[:, None]
    columns = profile_offsets(across[0])  # the front bar's profile: its table columns
    for width_pass in range(WIDTH_PASSES):
        if width_pass > 0:
            front = stripe_coverage(across[0], nx[0], ny[0], width_px, lens.psf_sigma_px, angles[0])
            back = stripe_coverage(across[1], nx[1], ny[1], width_px, lens.psf_sigma_px, angles[1])
            beta = (1.0 - front) * (1.0 - back)
            behind = back * (1.0 - front)
            front_share = front / np.maximum(front + ratio * behind, 1e-9)
        bars = (phasor - beta * background[:, None]) / np.maximum(1.0 - beta, 1e-3)
        # the bars' light: the front bar's (its surface's profile seen through the pixel: profile
        # below the centre line's depth) and the back bar's, layers.brightness as bright and
        # layers.gap_m farther: arg(bars) = phase of the front centre line + arg(front + ratio behind
        # e^{ik gap}) + k profile
        lag = np.angle(front + ratio * behind * back_lag)
        turn = np.angle(bars * unturn) - lag
        z_pixel = (reference[:, None] + turn / wavenumber) / inv_cos - slope
        z_pixel = z_pixel - profile_m * bar_profile(across[0], width_px, lens.psf_sigma_px, columns)
        valid = measured & (front_share >= FRONT_SHARE)
        least = np.where(valid, beta, np.inf).min(axis=1, keepdims=True)
        chosen = valid & (beta <= least + BETA_SLACK)
        weight = np.where(chosen, np.abs(bars) ** 2 / np.maximum(brightness, 1e-9), 0.0)
        total = weight.sum(axis=1)
        mean = (weight * np.where(chosen, z_pixel, 0.0)).sum(axis=1) / np.maximum(total, 1e-300)
        estimate = np.where(total > 0, mean, np.nan)
        known = np.isfinite(estimate) & (estimate > 0)
        width = np.where(known, around.bar_m * focal_px / np.where(known, estimate, 1.0), bar_px)
        width_px = width[:, None]
    return estimate, _sigma(z_pixel, weight, estimate, z - slope, chosen)


# unmixed_depth's width passes run on the disc pixels the first one's coverages leave eligible: measured,
# with a front share at least FRONT_SHARE - PRUNE_SHARE and a background share within BETA_SLACK + PRUNE_BETA
# of the least (a pass's width moves by a few per cent, a pixel's shares by under 0.05: the same pixels are
# chosen, so the same figures up to rounding). That exactness is measured, not proven: a pixel whose shares
# moved by more than the margins over the passes would be chosen differently (test_perception_exact_helpers
# compares with the whole disc; a padded row also carries non-eligible pixels, which the passes judge as before)
PRUNE_BETA = 0.15
PRUNE_SHARE = 0.1


def _eligible(
    measured: NDArray[np.bool_], front_share: NDArray[np.float64], beta: NDArray[np.float64], least: NDArray[np.float64]
) -> NDArray[np.intp] | None:
    """(N, K) flat indices into (N, P) disc arrays: each row's eligible pixels first (disc order),
    padded with its others up to the most eligible of any row; None where that is the whole disc."""
    keep = measured & (front_share >= FRONT_SHARE - PRUNE_SHARE) & (beta <= least + BETA_SLACK + PRUNE_BETA)
    count = int(keep.sum(axis=1).max()) if len(keep) else 0
    if count >= keep.shape[1]:
        return None
    order = np.argsort(~keep, axis=1, kind="stable")[:, : max(count, 1)]
    return cast(NDArray[np.intp], order + keep.shape[1] * np.arange(len(keep))[:, None])


def _take_rows(values: NDArray[Any], pick: NDArray[np.intp]) -> NDArray[Any]:
    """values (N, P) at _eligible's flat indices pick (N, K)."""
    return np.ascontiguousarray(values).ravel().take(pick)


PROFILE_HALF_WIDTHS_PX = np.arange(0.25, 10.0001, 0.05)  # bar_profile's table: half widths ...
PROFILE_STEP_PX = 1.0 / 32.0  # ... and offsets from the centre line, 0 to PROFILE_REACH_PX
PROFILE_REACH_PX = 12.0
PROFILE_SAMPLES = 48  # quadrature points across the bar


PROFILE_OFFSETS_PX = np.arange(0.0, PROFILE_REACH_PX + 1e-9, PROFILE_STEP_PX)


def _profile_rows(sigma_px: float, index: NDArray[np.int64]) -> NDArray[np.float64]:
    """Rows index (half widths PROFILE_HALF_WIDTHS_PX[index]) of profile_table: each row depends on its
    own half width only, so rows built apart are the same to the bit as rows built together."""
    from cellctl.perception.lens import edge_spread_fast

    h = PROFILE_HALF_WIDTHS_PX[index][:, None, None]
    a = PROFILE_OFFSETS_PX[None, :, None]
    u = ((np.arange(PROFILE_SAMPLES) + 0.5) / PROFILE_SAMPLES * 2.0 - 1.0)[None, None, :]
    x, dx = u * h, 2.0 * h / PROFILE_SAMPLES
    ones, zeros = np.ones(np.broadcast_shapes(a.shape, x.shape, h.shape)), 0.0
    d = a - x
    spread = edge_spread_fast(d + 0.5 * dx, ones, zeros * ones, sigma_px) - edge_spread_fast(
        d - 0.5 * dx, ones, zeros * ones, sigma_px
    )
    lit = spread * np.sqrt(1.0 - u * u)  # a round bar's diffuse brightness across it: cos(incidence)
    depth = 1.0 - np.sqrt(1.0 - u * u)  # and its surface's depth below the centre line, in radii
    return cast(NDArray[np.float64], (lit * depth).sum(axis=2) / np.maximum(lit.sum(axis=2), 1e-12))


class _ProfileTable:
    """profile_table of one lens, its rows built at their first use: a frame's bars need a few dozen of
    the 196 half widths (the whole table took 0.4-0.8 s CPU, most of it the first touch of its
    temporaries, in every process that extracted with a bar diameter)."""

    def __init__(self, sigma_px: float) -> None:
        self.sigma_px = sigma_px
        self.values = np.zeros((len(PROFILE_HALF_WIDTHS_PX), len(PROFILE_OFFSETS_PX)))
        self.built = np.zeros(len(PROFILE_HALF_WIDTHS_PX), np.bool_)
        self.lock = threading.Lock()

    def with_rows(self, index: NDArray[np.int64]) -> NDArray[np.float64]:
        """The table (read-only) with at least the rows index built."""
        if not self.built.take(index).all():
            with self.lock:  # a row's values are written before it is marked built
                wanted = np.unique(index)
                wanted = wanted[~self.built[wanted]]
                if len(wanted):
                    self.values[wanted] = _profile_rows(self.sigma_px, wanted)
                    self.built[wanted] = True
        view = self.values.view()
        view.setflags(write=False)
        return view


@lru_cache(maxsize=8)
def _profile_table_of(sigma_px: float) -> _ProfileTable:
    return _ProfileTable(sigma_px)


def profile_table(sigma_px: float) -> NDArray[np.float64]:
    """bar_profile tabulated for one lens, every row: (half widths, offsets). Cached."""
    return _profile_table_of(float(sigma_px)).with_rows(np.arange(len(PROFILE_HALF_WIDTHS_PX)))


def profile_offsets(across_px: NDArray[Any]) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """bar_profile's column below each offset across_px from the centre line and the shares (1 - f, f)
    of it and the next: they do not depend on the width, so a caller that tries several widths on the
    same pixels computes them once."""
    position = np.clip(np.abs(across_px), 0.0, PROFILE_REACH_PX) / PROFILE_STEP_PX
    j = np.minimum(position.astype(np.int64), len(PROFILE_OFFSETS_PX) - 2)
    f = position - j
    return j, 1.0 - f, f


def bar_profile(
    across_px: NDArray[Any],
    width_px: NDArray[Any],
    sigma_px: float,
    offsets: tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> NDArray[np.float64]:
    """How far below its centre line's depth, in (effective) radii, the light of a round bar width_px
    wide lies in pixels across_px from that line, seen through the lens core: the bar's surface
    1 - sqrt(1 - u^2) deep at u radii off the line, lit as cos(incidence) = sqrt(1 - u^2), weighted by
    the pixel's box and kernel (profile_table, nearest half width, linear in the offset). About 0.15
    radii where a pixel sees all of the bar: 0.3 mm on 4 mm bars. offsets: profile_offsets(across_px)
    when already known."""
    half = np.asarray(width_px, np.float64) * 0.5
    last = len(PROFILE_HALF_WIDTHS_PX) - 1
    i = np.clip(np.round((half - PROFILE_HALF_WIDTHS_PX[0]) / 0.05).astype(np.int64), 0, last)
    table = _profile_table_of(float(sigma_px)).with_rows(i)  # the rows these widths need
    j, rest, f = offsets if offsets is not None else profile_offsets(across_px)
    stride = table.shape[1]
    flat = table.ravel()
    at = i * stride + j
    return cast(NDArray[np.float64], flat.take(at) * rest + flat.take(at + 1) * f)


def front_profile_scale(
    centres: NDArray[np.float64],
    front_dirs: NDArray[np.float64],
    gradient: NDArray[np.float64] | None,
    ray_m: NDArray[np.float64],
    camera: CameraModel,
) -> NDArray[np.float64]:
    """z depth per radius of a front bar's profile: a ray meets a round bar at angle theta to its axis
    in an ellipse r / sin(theta) deep along the ray. The bar's axis from its image direction and the
    mesh's depth slope along it at the crossing's distance (ray_m along the ray)."""
    rays = pixels_to_rays(centres, camera)
    ahead = pixels_to_rays(centres + front_dirs, camera)
    inv_cos = np.linalg.norm(rays, axis=1)
    z = np.where(ray_m > 0, ray_m / inv_cos, 1.0)
    rise = np.zeros(len(centres)) if gradient is None else (gradient * front_dirs).sum(axis=1)
    axis = (z + rise)[:, None] * ahead - z[:, None] * rays
    sine = np.linalg.norm(np.cross(axis, rays), axis=1) / np.maximum(np.linalg.norm(axis, axis=1) * inv_cos, 1e-12)
    return cast(NDArray[np.float64], 1.0 / (np.clip(sine, 0.3, 1.0) * inv_cos))


def _sigma(
    z_pixel: NDArray[np.float64],
    weight: NDArray[np.float64],
    estimate: NDArray[np.float64],
    z_raw: NDArray[np.float64],
    chosen: NDArray[np.bool_],
) -> NDArray[np.float64]:
    """Standard uncertainty of each crossing's unmixed depth: the noise of a weighted mean, its scale
    pooled over the frame (the chosen pixels' scatter about their crossing's mean; each weight is an
    inverse phase variance up to that scale), and MIXING_UNCERTAINTY of the mixing removed."""
    count = chosen.sum(axis=1)
    total = weight.sum(axis=1)
    scatter = (weight * np.where(chosen, z_pixel - estimate[:, None], 0.0) ** 2).sum(axis=1)
    spread = count >= 2
    degrees = float((count[spread] - 1).sum())
    scale = float(scatter[spread].sum()) / degrees if degrees > 0 else np.nan
    noise = np.sqrt(scale / np.maximum(total, 1e-300))
    raw = (weight * np.where(chosen, z_raw, 0.0)).sum(axis=1) / np.maximum(total, 1e-300)
    return cast(NDArray[np.float64], np.hypot(noise, MIXING_UNCERTAINTY * np.abs(estimate - raw)))


def halo_shift_m(
    phasor: NDArray[np.complexfloating[Any, Any]],
    halo_phasor: NDArray[np.complexfloating[Any, Any]],
    share: float,
    range_m: float,
) -> NDArray[np.floating[Any]]:
    """The depth with the halo removed, as a change of ray length (m): pixels' phasors P, the halo
    image H * P at them and the stray share s give the phase turn arg((P - s H * P) / (1 - s) conj P)
    over k = 2 pi / R. One helper for extraction, the as-built cloud and the optics' distance error."""
    cleaned = (phasor - share * halo_phasor) / (1.0 - share)
    return cast(NDArray[np.floating[Any]], np.angle(cleaned * np.conj(phasor)) / (2.0 * np.pi / range_m))


def halo_free_depth(
    depth_m: NDArray[np.float32], amplitude: NDArray[np.float32], camera: CameraModel
) -> NDArray[np.float32]:
    """The depth image with the measured stray light (camera.json stray_share, halo_sigma_px)
    removed from every pixel's phasor (halo_shift_m); unchanged without a stray share."""
    from cellctl.perception.lens import DEFAULT_HALO_SIGMA_PX, halo

    share = float(camera.stray_share or 0.0)
    if share <= 0:
        return depth_m
    phasor = frame_phasors(depth_m, amplitude, camera)
    sigma = float(camera.halo_sigma_px or DEFAULT_HALO_SIGMA_PX)
    corrected = _shifted_by_halo(depth_m, phasor, halo(phasor, sigma), share, inverse_cosine_image(camera), camera)
    return np.where(np.isfinite(depth_m), corrected, np.nan).astype(np.float32)


def _shifted_by_halo(
    z_m: NDArray[Any],
    phasor: NDArray[np.complexfloating[Any, Any]],
    halo_at: NDArray[np.complexfloating[Any, Any]],
    share: float,
    inv_cos: NDArray[Any],
    camera: CameraModel,
) -> NDArray[Any]:
    """Depths z with the halo's shift (halo_shift_m at the mixing wavelength, along the ray) taken off:
    the one step halo_free_depth (the whole image) and _halo_free_depth (a crossing's pixels) share."""
    return cast(NDArray[Any], z_m + halo_shift_m(phasor, halo_at, share, mixing_range_m(camera)) / inv_cos)


def _halo_free_depth(
    z_m: NDArray[Any], amplitude: NDArray[Any], cols: NDArray[Any], rows: NDArray[Any], around: Surroundings
) -> NDArray[np.float64]:
    """Depth of pixels (N, K) at (cols, rows) with the lens's stray light removed (halo_shift_m)."""
    height, width = amplitude.shape[:2]
    rows_c, cols_c = rows.clip(0, height - 1), cols.clip(0, width - 1)
    inv_cos = inverse_cosine_image(around.camera)[rows_c, cols_c]
    phasor = _phasors(
        np.nan_to_num(z_m), np.asarray(amplitude[rows_c, cols_c], np.float64), inv_cos, mixing_range_m(around.camera)
    )
    share, image = around.lens.stray_share, around.halo_image
    if share <= 0 or image is None:
        return cast(NDArray[np.float64], np.asarray(z_m, np.float64))
    shifted = _shifted_by_halo(z_m, phasor, halo_values(image, cols_c, rows_c), share, inv_cos, around.camera)
    return cast(NDArray[np.float64], np.where(np.abs(phasor) > 0, shifted, z_m))


def core_depth(
    depth_m: NDArray[np.float32],
    centres: NDArray[np.float64],
    bar_px: NDArray[np.float64],
    gradient: NDArray[np.float64] | None = None,
    amplitude: NDArray[Any] | None = None,
    front_dirs: NDArray[np.float64] | None = None,
    background: Surroundings | None = None,
    back_dirs: NDArray[np.float64] | None = None,
    layers: Layers | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Depth of the front bar's surface at each crossing from a small disc of pixels there, and its
    standard uncertainty (from unmixed_depth; NaN otherwise).

    The disc (radius the larger of 1.5 px and 0.45 bar widths) sits on the crossing, the least mixed
    part of the mesh: there the front bar lies over the back one, so the lens blur mixes in bar light
    from four sides instead of background light from two. With an amplitude image, the surroundings
    (background) with a known bar diameter and both bars' directions the lens's mixing is undone
    (unmixed_depth). Otherwise, with an amplitude image, the stray light is removed from every pixel's
    phasor (_halo_free_depth); gradient (N, 2), m per pixel, is the mesh's depth slope
    in the image; removing it keeps an inclined mesh from biasing the estimate towards its near side.
    With an amplitude image (but no surroundings) only pixels at least AMPLITUDE_SHARE as bright as the front bar's
    brightest pixel on its centre line take part (mixed pixels are darker), and on wide bars only
    those near the front bar's centre line (STRIP_ACROSS). Of those, the mean of
    (bar px - 1)^2 of them (at least LOWEST_K): on bars MEDIAN_FROM_BAR_PX wide or more the median
    ones (the minimum of n noisy pixels reads about one sigma near: -2 to -8 mm on the dark far side
    of a 50 deg view), on thinner ones the front-most ones, since mixing with what is behind pushes
    every pixel back, more than noise spreads them. When the background lies more than half the
    unambiguous range behind the bar, mixing turns the phase the other way and mixed pixels read
    nearer, and where no background is in range its phase is unknown: then the median ones too.
    """
    height, width = depth_m.shape
    if len(centres) == 0:
        return np.zeros(0), np.zeros(0)
    known = background is not None and background.bar_known
    if known and amplitude is not None and front_dirs is not None and back_dirs is not None:
        assert background is not None
        return unmixed_depth(depth_m, amplitude, centres, bar_px, gradient, front_dirs, back_dirs, background, layers)
    radius = np.maximum(0.45 * bar_px, 1.5)
    reach = int(np.ceil(radius.max()))
    offsets = np.arange(-reach, reach + 1)
    du, dv = np.meshgrid(offsets, offsets)
    base = np.round(centres).astype(int)
    cols = base[:, 0, None] + du.ravel()[None]
    rows = base[:, 1, None] + dv.ravel()[None]
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    du_c, dv_c = cols - centres[:, 0, None], rows - centres[:, 1, None]
    near = np.hypot(du_c, dv_c) <= radius[:, None]
    z = np.where(inside & near, depth_m[rows.clip(0, height - 1), cols.clip(0, width - 1)], np.nan)
    flipped = np.zeros(len(centres), bool)
    if background is not None:
        camera, background_m = background.camera, background.ray_m
        if amplitude is not None and background.halo_image is not None:
            z = _halo_free_depth(z, amplitude, cols, rows, background)
        # mixing turns a phase towards the background's along the shorter way round: with the
        # background beyond half the unambiguous range behind, mixed pixels read nearer, not further
        behind_m = behind_background_m(nanmedian_rows(z), centres, camera, background_m)
        # no valid background: nothing in range (no mixing: all pixels agree) or a dim one beyond the
        # camera's range or threshold whose phase is unknown, so mixing may pull either way: the median
        flipped = ~np.isfinite(behind_m) | (behind_m % mixing_range_m(camera) > 0.5 * mixing_range_m(camera))
    if gradient is not None:
        z = z - (gradient[:, 0, None] * du_c + gradient[:, 1, None] * dv_c)
    if amplitude is not None:
        bright = np.where(inside & near, amplitude[rows.clip(0, height - 1), cols.clip(0, width - 1)], 0.0)
        reference = bright
        if front_dirs is not None:
            # the reference is the front bar's own brightest pixel: seen obliquely along its length it
            # is darker than the back bar, which faces the camera, and must not be gated out for that
            across = np.abs(du_c * -front_dirs[:, 1, None] + dv_c * front_dirs[:, 0, None])
            on_line = across <= np.maximum(0.5, 0.3 * bar_px)[:, None]
            reference = np.where(on_line, bright, 0.0)
        level = np.maximum(reference.max(axis=1, keepdims=True), AMPLITUDE_FLOOR * bright.max(axis=1, keepdims=True))
        z = np.where(bright >= AMPLITUDE_SHARE * level, z, np.nan)
    if front_dirs is not None and STRIP_ACROSS > 0:
        across = np.abs(du_c * -front_dirs[:, 1, None] + dv_c * front_dirs[:, 0, None])
        strip = across <= np.maximum(0.5, STRIP_ACROSS * bar_px)[:, None]
        z = np.where(strip | (bar_px < STRIP_FROM_BAR_PX)[:, None], z, np.nan)
    finite = np.isfinite(z)
    ordered = np.sort(np.where(finite, z, np.inf), axis=1)
    count = np.clip(np.round(LOWEST_PER_PX2 * (bar_px - 1.0) ** 2), LOWEST_K, ordered.shape[1]).astype(int)
    rank = np.arange(ordered.shape[1])[None]
    # flipped: mixed pixels read near, so the purest are not the front-most: the middle ones are
    median_rank = (finite.sum(axis=1, keepdims=True) - 1) // 2
    central = flipped | (bar_px >= MEDIAN_FROM_BAR_PX)
    start = np.where(central[:, None], np.maximum(median_rank - count[:, None] // 2, 0), 0)
    usable = np.isfinite(ordered) & (rank >= start) & (rank < start + count[:, None])
    lowest = np.where(usable, ordered, 0.0).sum(axis=1) / np.maximum(usable.sum(axis=1), 1)
    return np.where(finite.any(axis=1), lowest, np.nan), np.full(len(centres), np.nan)
