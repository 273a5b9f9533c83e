"""The lens model the optics measurement and the depth estimate share.

A ToF pixel's correlation phasor is P = (1 - s) K * S + s H * S: S the scene integrated over each
pixel (a unit box), K the lens core, H its stray-light halo, s the stray share (camera.json
psf_sigma_px, halo_sigma_px, stray_share). The core is a sampled Gaussian on the pixel grid: weights
exp(-k^2 / 2 sigma^2) at integer offsets k, normalised (what a renderer's GaussianBlur applies; for
sigma >= 0.8 px it equals the continuous Gaussian, below it is narrower: a continuous fit of a 0.5 px
sampled kernel reads 0.38 px). The halo is a wide Gaussian, no light from beyond the field of view.

edge_spread: the share of a pixel's light that comes from beyond a straight edge; stripe_coverage:
from inside a straight stripe (a bar); halo: H * image for a complex image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from cellctl.formats import CameraModel

TAPS = np.arange(-3, 4)  # kernel offsets: +-3 px holds all but 1e-3 of a 0.9 px kernel
DEFAULT_PSF_SIGMA_PX = 0.5  # a lens not yet measured: the simulated Helios's core
DEFAULT_HALO_SIGMA_PX = 40.0


def kernel_weights(sigma_px: float) -> NDArray[np.float64]:
    """The sampled Gaussian's weights at TAPS (sum 1)."""
    weights = np.exp(-0.5 * (TAPS / max(float(sigma_px), 1e-3)) ** 2)
    return cast(NDArray[np.float64], weights / weights.sum())


def box_beyond(distance_px: NDArray[Any], normal_x: NDArray[Any], normal_y: NDArray[Any]) -> NDArray[np.float64]:
    """Share of a unit pixel square (centre at signed distance d from a line with unit normal (nx, ny))
    on the line's positive side: the pixel projected on the normal is the sum of two uniform widths
    |nx| and |ny|, whose CDF is a trapezoid's."""
    wide = np.maximum(np.abs(normal_x), np.abs(normal_y))
    narrow = np.maximum(np.minimum(np.abs(normal_x), np.abs(normal_y)), 1e-6)
    s = np.clip(distance_px + 0.5 * (wide + narrow), 0.0, wide + narrow)
    ramp = np.where(s <= narrow, s * s / (2 * wide * narrow), (s - 0.5 * narrow) / wide)
    ramp = np.where(s > wide, 1.0 - (wide + narrow - s) ** 2 / (2 * wide * narrow), ramp)
    return cast(NDArray[np.float64], np.clip(ramp, 0.0, 1.0))


def edge_spread(
    distance_px: NDArray[Any], normal_x: NDArray[Any], normal_y: NDArray[Any], sigma_px: float
) -> NDArray[np.float64]:
    """Share of a pixel's light from the positive side of a straight edge, its centre at signed
    distance d: the box (box_beyond) of every pixel the kernel reaches, weighted by the kernel."""
    weights = kernel_weights(sigma_px)
    d = np.asarray(distance_px, np.float64)[..., None]
    nx, ny = np.asarray(normal_x, np.float64)[..., None], np.asarray(normal_y, np.float64)[..., None]
    out = np.zeros(np.shape(distance_px))
    for j, wy in zip(TAPS, weights, strict=True):
        shifts = TAPS[None, :] * nx + j * ny  # (..., taps): the kernel's pixels of row j
        out += wy * (box_beyond(d + shifts, nx, ny) * weights).sum(axis=-1)
    return out


TABLE_STEP_PX = 1.0 / 64.0  # edge_table's spacing in distance
TABLE_REACH_PX = 6.0  # ... and extent (beyond it a pixel is wholly on one side)
TABLE_ANGLES = 25  # ... and its normal directions, 0 to 45 deg off the pixel grid


@lru_cache(maxsize=8)
def edge_table(sigma_px: float) -> NDArray[np.float64]:
    """edge_spread tabulated, (TABLE_ANGLES, distances): rows are normals 0 to 45 deg off the pixel
    grid (every other direction is one of these by symmetry), columns distances -TABLE_REACH_PX to
    +TABLE_REACH_PX in TABLE_STEP_PX. Cached: a camera's lens is tabulated once."""
    angles = np.linspace(0.0, 0.25 * math.pi, TABLE_ANGLES)[:, None]
    distances = np.arange(-TABLE_REACH_PX, TABLE_REACH_PX + 1e-9, TABLE_STEP_PX)[None, :]
    shape = (TABLE_ANGLES, distances.shape[1])
    table = edge_spread(
        np.broadcast_to(distances, shape),
        np.broadcast_to(np.cos(angles), shape),
        np.broadcast_to(np.sin(angles), shape),
        sigma_px,
    )
    table.setflags(write=False)
    return table


def edge_angles(normal_x: NDArray[Any], normal_y: NDArray[Any]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """edge_table's row below each normal direction and the share of the way to the next row (what
    edge_spread_fast interpolates in angle): computed once for normals shared by several distances."""
    ax, ay = np.abs(normal_x), np.abs(normal_y)
    angle = np.arctan2(np.minimum(ax, ay), np.maximum(ax, ay)) * ((TABLE_ANGLES - 1) / (0.25 * math.pi))
    i0 = np.minimum(angle.astype(np.int64), TABLE_ANGLES - 2)
    return i0, angle - i0


@lru_cache(maxsize=8)
def _corner_tables(sigma_px: float) -> tuple[tuple[NDArray[np.float64], ...], int]:
    """edge_table flattened four times, shifted by 0, 1, a row and a row + 1: the four corners of a
    bilinear cell are then read at one flat index. Cached, with the row length."""
    table = edge_table(sigma_px)
    stride = table.shape[1]
    padded = np.concatenate([table.ravel(), np.zeros(stride + 1)])
    corners = tuple(np.ascontiguousarray(padded[shift : shift + table.size]) for shift in (0, 1, stride, stride + 1))
    for corner in corners:
        corner.setflags(write=False)
    return corners, stride


def edge_spread_fast(
    distance_px: NDArray[Any],
    normal_x: NDArray[Any],
    normal_y: NDArray[Any],
    sigma_px: float,
    angles: tuple[NDArray[np.int64], NDArray[np.float64]] | None = None,
) -> NDArray[np.float64]:
    """edge_spread from edge_table (bilinear in angle and distance; within 6e-4 of it). angles:
    edge_angles(normal_x, normal_y) when already known (they may be of a shape that broadcasts
    against distance_px, e.g. one normal per row)."""
    (low_left, low_right, high_left, high_right), stride = _corner_tables(float(sigma_px))
    i0, fi = angles if angles is not None else edge_angles(normal_x, normal_y)
    # (clip(d) + reach) / step, in place (the step is a power of two: dividing is multiplying exactly)
    position = np.maximum(distance_px, -TABLE_REACH_PX)
    np.minimum(position, TABLE_REACH_PX, out=position)
    position += TABLE_REACH_PX
    position *= 1.0 / TABLE_STEP_PX
    at = position.astype(np.int64)
    np.minimum(at, stride - 2, out=at)
    fj = position - at
    at += i0 * stride  # table[i0, j0] as a flat index (np.take: a fraction of 2-d fancy indexing's time)
    rest = 1 - fj
    low = low_left.take(at) * rest + low_right.take(at) * fj
    high = high_left.take(at) * rest + high_right.take(at) * fj
    return cast("NDArray[np.float64]", low * (1 - fi) + high * fi)


def stripe_coverage(
    distance_px: NDArray[Any],
    normal_x: NDArray[Any],
    normal_y: NDArray[Any],
    width_px: NDArray[Any],
    sigma_px: float,
    angles: tuple[NDArray[np.int64], NDArray[np.float64]] | None = None,
) -> NDArray[np.float64]:
    """Share of a pixel's light from a straight stripe width_px wide whose centre line lies at signed
    distance d from the pixel's centre (a bar seen through the lens core); from edge_table (angles:
    as edge_spread_fast's)."""
    half = 0.5 * np.asarray(width_px, np.float64)
    angles = angles if angles is not None else edge_angles(normal_x, normal_y)
    return edge_spread_fast(distance_px + half, normal_x, normal_y, sigma_px, angles) - edge_spread_fast(
        distance_px - half, normal_x, normal_y, sigma_px, angles
    )


def halo(image: NDArray[np.complexfloating[Any, Any]], sigma_px: float) -> NDArray[np.complex64]:
    """H * image for a complex image: a Gaussian of sigma_px, no light from beyond the image's edges.

    Computed on an image reduced by an integer factor f ~ sigma / 4 (block means over the image
    padded with zeros to a multiple of f, a Gaussian whose variance less the blocks' f^2 / 12 is
    sigma^2, enlarged back with pixel centres aligned): within 0.5 % of the full-resolution blur and
    a fraction of its cost. (halo_reduced: the same before the enlargement.)"""
    height, width = image.shape
    if image.dtype == np.complex64 and image.flags.c_contiguous:  # interleaved pairs: split at once
        real, imag = cast("list[NDArray[np.float32]]", cv2.split(image.view(np.float32).reshape(height, width, 2)))
    else:
        real, imag = np.ascontiguousarray(image.real, np.float32), np.ascontiguousarray(image.imag, np.float32)
    small, factor = _blurred_means((real, imag), sigma_px)
    rows, cols = small[0].shape[0] * factor, small[0].shape[1] * factor
    parts = [cv2.resize(part, (cols, rows), interpolation=cv2.INTER_LINEAR)[:height, :width] for part in small]
    # (real, imag) pairs of float32 are a complex64 image: cv2.merge interleaves them at once
    return cv2.merge(parts).view(np.complex64)[..., 0]


def _reduction(height: int, width: int, sigma_px: float) -> tuple[int, int, int, float]:
    """halo()'s reduction of an image (height, width): the factor f, the padded size (rows, cols) and
    the reduced Gaussian's sigma."""
    factor = max(1, int(sigma_px // 4))
    rows, cols = -(-height // factor) * factor, -(-width // factor) * factor
    return factor, rows, cols, math.sqrt(max(sigma_px**2 - (factor**2 - 1) / 12.0, 0.25)) / factor


@dataclass(frozen=True)
class HaloImage:
    """halo()'s H * image before its enlargement to full size: the blurred block means (planes: real and
    imaginary, float32, factor times smaller than the padded image) and the full image's shape. at()
    gives the full image's values at some pixels, enlarged as cv2.INTER_LINEAR enlarges (pixel centres
    aligned, edges clamped; along the columns in double precision, so within float32 rounding of
    halo()'s): a frame's depth estimate reads a few thousand of its 300 000 pixels. (wide: the planes
    enlarged along the rows only, complex, (reduced rows, padded width); rows: each full row's source
    row and share of the next, as _linear_source gives them.)"""

    planes: tuple[NDArray[np.float32], NDArray[np.float32]]
    factor: int
    shape: tuple[int, int]
    wide: NDArray[np.complex128]
    rows: tuple[NDArray[np.int64], NDArray[np.float64]]

    @classmethod
    def of(
        cls, planes: tuple[NDArray[np.float32], NDArray[np.float32]], factor: int, shape: tuple[int, int]
    ) -> HaloImage:
        """The reduced planes with their enlargement along the rows done (a few per cent of the whole)."""
        small_rows, small_cols = planes[0].shape
        # along the rows cv2.INTER_LINEAR itself (an unchanged height: its rows as they are), in float32
        real, imag = (
            cv2.resize(part, (small_cols * factor, small_rows), interpolation=cv2.INTER_LINEAR) for part in planes
        )
        wide = np.empty(real.shape, np.complex128)
        wide.real, wide.imag = real, imag
        return cls(planes, factor, shape, wide, _linear_source(np.arange(shape[0]), factor, small_rows))

    def at(self, cols: NDArray[Any], rows: NDArray[Any]) -> NDArray[np.complex128]:
        """The halo at integer pixels (cols, rows) of the full image (any shape, inside the image)."""
        y0, fy = self.rows[0].take(rows), self.rows[1].take(rows)
        width = self.wide.shape[1]
        top = y0 * width + cols
        low = np.minimum(y0 + 1, self.wide.shape[0] - 1) * width + cols
        return cast(NDArray[np.complex128], self.wide.take(top) * (1.0 - fy) + self.wide.take(low) * fy)


def _linear_source(index: NDArray[Any], factor: int, size: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """cv2.INTER_LINEAR's source pixel and share of the next for full-size pixels index of an image
    enlarged factor times from size pixels: (i + 0.5) / factor - 0.5, clamped to the source's edges."""
    source = (index + 0.5) * (1.0 / factor) - 0.5
    low = np.floor(source)
    share = np.where((low < 0) | (low >= size - 1), 0.0, source - low)
    return np.clip(low, 0, size - 1).astype(np.int64), share


def halo_reduced(planes: tuple[NDArray[np.float32], NDArray[np.float32]], sigma_px: float) -> HaloImage:
    """halo()'s H * image at its reduced resolution (HaloImage), to the bit, of a complex image given
    as its real and imaginary parts, two float32 planes (depth.frame_phasor_parts: no interleaved
    complex image to make and split again)."""
    height, width = planes[0].shape
    small, factor = _blurred_means(planes, sigma_px)
    return HaloImage.of(small, factor, (height, width))


def _blurred_means(
    planes: tuple[NDArray[np.float32], NDArray[np.float32]], sigma_px: float
) -> tuple[tuple[NDArray[np.float32], NDArray[np.float32]], int]:
    """halo()'s reduction of two float32 planes (height, width): each padded with zeros to a multiple of
    the factor f (_reduction), its f x f block means (cv2.INTER_AREA) blurred by the reduced Gaussian
    (no light from beyond the edges); with f. The one place halo and halo_reduced do it: they agree to the bit."""
    height, width = planes[0].shape
    factor, rows, cols, sigma_small = _reduction(height, width, sigma_px)
    parts = []
    for part in planes:
        if (rows, cols) != (height, width):
            padded = np.zeros((rows, cols), np.float32)
            padded[:height, :width] = part
            part = padded
        small = cv2.resize(part, (cols // factor, rows // factor), interpolation=cv2.INTER_AREA)  # block means
        parts.append(
            cast("NDArray[np.float32]", cv2.GaussianBlur(small, (0, 0), sigma_small, borderType=cv2.BORDER_CONSTANT))
        )
    return (parts[0], parts[1]), factor


@dataclass(frozen=True)
class Lens:
    """The optics an extraction uses: camera.json's measured keys, else DEFAULT_* (a lens not
    measured: the simulated Helios's core, no stray light removed)."""

    psf_sigma_px: float = DEFAULT_PSF_SIGMA_PX
    stray_share: float = 0.0
    halo_sigma_px: float = DEFAULT_HALO_SIGMA_PX

    @classmethod
    def of_camera(cls, camera: CameraModel, stray_share: float | None = None) -> Lens:
        """The camera's measured optics (stray_share: an override, e.g. cellctl extract --stray-share)."""
        share = stray_share if stray_share is not None else camera.stray_share
        return cls(
            DEFAULT_PSF_SIGMA_PX if camera.psf_sigma_px is None else float(camera.psf_sigma_px),
            0.0 if share is None else float(share),
            DEFAULT_HALO_SIGMA_PX if camera.halo_sigma_px is None else float(camera.halo_sigma_px),
        )
