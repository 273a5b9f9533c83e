"""The extractor's quicker helpers give what the library functions they stand in for give, to the bit:
percentile (np.percentile), nearest (a full sort of the distances), _enlarge (cv2.INTER_NEAREST),
edge_spread_fast (bilinear interpolation of edge_table read directly), bar_profile's table built row by row
(the whole at once), corrected_depth (its masked formula), the 2 x 2 pools (the blocks' extremes),
nanmedian_rows (np.nanmedian), cross_rows (np.cross), halo (as committed) and halo_reduced's planes (what halo
enlarges); and to rounding: the halo read from its reduced image
(the enlarged one), unmixed_depth's later passes on the eligible pixels (on the whole disc)."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from cellctl.perception.common import nearest, percentile
from cellctl.perception.lens import (
    TABLE_REACH_PX,
    TABLE_STEP_PX,
    edge_angles,
    edge_spread_fast,
    edge_table,
    halo,
    halo_reduced,
)
from cellctl.perception.robust import _enlarge


def test_percentile_is_numpys_for_float32() -> None:
    rng = np.random.default_rng(3)
    for trial in range(300):
        n = int(rng.integers(1, 2000))
        values = (rng.random(n) * 3).astype(np.float32)
        if trial % 3 == 0:  # many equal values, as depth images of a flat wall have
            values = (rng.integers(0, 4, n) * 0.25 + 0.5).astype(np.float32)
        for q in (0.0, 5.0, 30.0, 50.0, 99.9, 100.0):
            assert percentile(values, q) == float(np.percentile(values, q)), (n, q)
    doubles = rng.random(500)
    assert percentile(doubles, 30.0) == float(np.percentile(doubles, 30.0))


def test_nearest_matches_a_full_sort() -> None:
    rng = np.random.default_rng(4)
    for n in (2, 9, 40, 157):
        points = rng.random((n, 3))
        for k in (1, 4, 9):
            distances, indices = nearest(points, k)
            squared = ((points[:, None] - points[None]) ** 2).sum(axis=2)
            expected = np.argsort(squared, axis=1, kind="stable")[:, : min(k, n)]
            assert np.array_equal(indices, expected)
            assert np.allclose(distances, np.sqrt(np.take_along_axis(squared, expected, axis=1)), atol=1e-12)
    # a tie at the k-th distance (a square's corners): still k neighbours, the point itself first
    square = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    distances, indices = nearest(square, 2)
    assert indices.shape == (4, 2) and np.array_equal(indices[:, 0], np.arange(4))
    assert np.allclose(distances[:, 1], 1.0)


def test_enlarge_is_nearest_neighbour() -> None:
    rng = np.random.default_rng(5)
    for shape, size in (((240, 320), (640, 480)), ((7, 5), (10, 14)), ((7, 5), (11, 15))):
        image = rng.random(shape).astype(np.float32)
        assert np.array_equal(_enlarge(image, size), cv2.resize(image, size, interpolation=cv2.INTER_NEAREST))


def test_edge_spread_fast_interpolates_the_table() -> None:
    rng = np.random.default_rng(6)
    table = edge_table(0.5)
    distance = rng.uniform(-8.0, 8.0, 2000)
    angle = rng.uniform(0.0, 2.0 * np.pi, 2000)
    nx, ny = np.cos(angle), np.sin(angle)
    i0, fi = edge_angles(nx, ny)
    position = (np.clip(distance, -TABLE_REACH_PX, TABLE_REACH_PX) + TABLE_REACH_PX) / TABLE_STEP_PX
    j0 = np.minimum(position.astype(np.int64), table.shape[1] - 2)
    fj = position - j0
    low = table[i0, j0] * (1 - fj) + table[i0, j0 + 1] * fj
    high = table[i0 + 1, j0] * (1 - fj) + table[i0 + 1, j0 + 1] * fj
    assert np.array_equal(edge_spread_fast(distance, nx, ny, 0.5), low * (1 - fi) + high * fi)


def test_profile_rows_built_apart_are_the_whole_tables() -> None:
    from cellctl.perception.depth import (
        PROFILE_HALF_WIDTHS_PX,
        _profile_rows,
        _ProfileTable,
        bar_profile,
        profile_offsets,
    )

    sigma = 0.61
    whole = _profile_rows(sigma, np.arange(len(PROFILE_HALF_WIDTHS_PX)))  # every row in one pass
    lazy = _ProfileTable(sigma)
    rng = np.random.default_rng(7)
    for index in (np.array([[40], [3], [40]]), rng.integers(0, len(PROFILE_HALF_WIDTHS_PX), (30, 1)), np.array([195])):
        table = lazy.with_rows(index)
        assert lazy.built[index].all() and not table.flags.writeable
        assert np.array_equal(table[index.ravel()], whole[index.ravel()])
    assert 0 < lazy.built.sum() < len(PROFILE_HALF_WIDTHS_PX)  # only those asked for
    assert np.array_equal(lazy.with_rows(np.arange(len(PROFILE_HALF_WIDTHS_PX))), whole)
    # bar_profile reads its table's rows as built on demand: nearest half width, linear in the offset
    across = rng.uniform(-6.0, 6.0, (50, 20))
    width = rng.uniform(1.0, 8.0, (50, 1))
    i = np.clip(np.round((0.5 * width - PROFILE_HALF_WIDTHS_PX[0]) / 0.05).astype(np.int64), 0, len(whole) - 1)
    j, rest, f = profile_offsets(across)
    assert np.array_equal(bar_profile(across, width, sigma), whole[i, j] * rest + whole[i, j + 1] * f)


def test_corrected_depth_is_the_masked_formula() -> None:
    import dataclasses

    from cellctl.formats import CameraModel
    from cellctl.perception.depth import corrected_depth, inverse_cosine_image

    camera = CameraModel(fx=560.0, fy=565.0, cx=33.0, cy=21.0, width=64, height=48)
    rows = np.arange(0.4, 1.6001, 0.05)
    camera = dataclasses.replace(camera, distance_error=tuple((float(r), 0.002 * np.sin(7 * r), 1e-4) for r in rows))
    rng = np.random.default_rng(8)
    depth = rng.uniform(0.2, 2.0, (48, 64)).astype(np.float32)  # within, below and beyond the table's rows
    depth[rng.random((48, 64)) < 0.2] = np.nan
    inv_cos = inverse_cosine_image(camera)
    ray = np.asarray(depth, np.float64) * inv_cos
    error = np.interp(np.nan_to_num(ray), rows, [0.002 * np.sin(7 * r) for r in rows], left=0.0, right=0.0)
    expected = np.where(np.isfinite(ray), (ray - error) / inv_cos, np.nan).astype(np.float32)
    assert np.array_equal(corrected_depth(depth, camera), expected, equal_nan=True)


def test_pools_are_the_blocks_extremes() -> None:
    from cellctl.perception.robust import _max_pool, _min_pool

    rng = np.random.default_rng(9)
    for shape in ((480, 640), (7, 5), (2, 2)):
        image = rng.random(shape).astype(np.float32)
        blocks = image[: shape[0] // 2 * 2, : shape[1] // 2 * 2].reshape(shape[0] // 2, 2, shape[1] // 2, 2)
        assert np.array_equal(_max_pool(image), blocks.max(axis=(1, 3)))
        assert np.array_equal(_min_pool(image), blocks.min(axis=(1, 3)))
        padded = np.zeros((shape[0] + 2, shape[1] + 4), np.float32)
        padded[1:-1, 2:-2] = image
        assert np.array_equal(_max_pool(padded[1:-1, 2:-2]), blocks.max(axis=(1, 3)))  # a view, as bar_directions'


def test_nanmedian_rows_is_numpys() -> None:
    from cellctl.perception.common import nanmedian_rows

    rng = np.random.default_rng(10)
    for shape in ((1, 1), (40, 8), (150, 81), (3, 4)):
        values = rng.random(shape)
        values[rng.random(shape) < 0.3] = np.nan
        values[0] = np.nan  # a row with none
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the all-NaN row's
            expected = np.nanmedian(values, axis=1)
        assert np.array_equal(nanmedian_rows(values), expected, equal_nan=True)


def test_cross_rows_is_numpys_cross() -> None:
    from cellctl.perception.common import cross_rows

    rng = np.random.default_rng(11)
    for scale in (1e-6, 1.0, 1e4):
        a, b = rng.normal(size=(300, 3)) * scale, rng.normal(size=(300, 3))
        assert np.array_equal(cross_rows(a, b), np.cross(a, b))


def test_the_reduced_halo_read_at_pixels_is_the_enlarged_one() -> None:
    # HaloImage.at enlarges as cv2.INTER_LINEAR does (in double precision: float32 rounding apart),
    # padded images (sizes not a multiple of the factor) and factor 1 included
    rng = np.random.default_rng(8)
    for shape, sigma in (((480, 640), 40.0), ((97, 131), 25.0), ((40, 50), 5.0)):
        image = (rng.random(shape) * np.exp(2j * np.pi * rng.random(shape))).astype(np.complex64)
        full = halo(image, sigma)
        rows, cols = np.divmod(np.arange(image.size), shape[1])
        planes = (np.ascontiguousarray(image.real), np.ascontiguousarray(image.imag))
        read = halo_reduced(planes, sigma).at(cols, rows).reshape(shape)
        assert np.abs(read - full).max() <= 2e-6 * np.abs(full).max(), (shape, sigma)


def _halo_as_committed(image: np.ndarray, sigma: float) -> np.ndarray:
    """lens.halo as session 6 committed it (before its reduction became one helper with halo_reduced):
    zero padding to a multiple of the factor, block means, the reduced Gaussian, enlarged linearly."""
    height, width = image.shape
    factor = max(1, int(sigma // 4))
    rows, cols = -(-height // factor) * factor, -(-width // factor) * factor
    sigma_small = np.sqrt(max(sigma**2 - (factor**2 - 1) / 12.0, 0.25)) / factor
    parts = []
    for part in (np.ascontiguousarray(image.real, np.float32), np.ascontiguousarray(image.imag, np.float32)):
        padded = np.zeros((rows, cols), np.float32)
        padded[:height, :width] = part
        small = cv2.resize(padded, (cols // factor, rows // factor), interpolation=cv2.INTER_AREA)
        small = cv2.GaussianBlur(small, (0, 0), sigma_small, borderType=cv2.BORDER_CONSTANT)
        parts.append(cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)[:height, :width])
    return parts[0] + 1j * parts[1]


def test_halo_is_the_committed_one_and_halo_reduced_its_reduction() -> None:
    # the optics measurement's halo() to the bit (interleaved complex64, strided views, complex128,
    # padded sizes, factor 1, a point source), and halo_reduced's planes are what halo() enlarges
    rng = np.random.default_rng(12)
    for shape, sigma in (((480, 640), 40.0), ((97, 131), 25.0), ((40, 50), 9.0), ((33, 7), 3.0)):
        base = rng.random(shape) * np.exp(2j * np.pi * rng.random(shape))
        strided = np.pad(base.astype(np.complex64), 1)[1:-1, 1:-1]
        for image in (base.astype(np.complex64), base, strided):
            full = halo(image, sigma)
            assert full.dtype == np.complex64 and np.array_equal(full, _halo_as_committed(image, sigma)), shape
        planes = (np.ascontiguousarray(base.real, np.float32), np.ascontiguousarray(base.imag, np.float32))
        reduced = halo_reduced(planes, sigma)
        size = (reduced.planes[0].shape[1] * reduced.factor, reduced.planes[0].shape[0] * reduced.factor)
        enlarged = [cv2.resize(p, size, interpolation=cv2.INTER_LINEAR)[: shape[0], : shape[1]] for p in reduced.planes]
        assert np.array_equal(enlarged[0] + 1j * enlarged[1], halo(base.astype(np.complex64), sigma))
    point = np.zeros((60, 80), np.complex64)
    point[30, 40] = 1.0
    spread = halo(point, 12.0)
    assert np.array_equal(spread, _halo_as_committed(point, 12.0))
    assert abs(float(spread.real.sum()) - 1.0) < 0.02 and float(np.abs(spread.imag).max()) == 0.0


def test_unmixed_depth_on_the_eligible_pixels_is_the_whole_discs(monkeypatch: pytest.MonkeyPatch) -> None:
    # the width passes after the first on the pixels it left eligible (depth._eligible) give the
    # figures of the passes over the whole disc, up to rounding (the same pixels are chosen); the
    # reference is the whole disc itself (_eligible's None), so a prune that drops a pixel a later
    # pass would choose (PRUNE_SHARE = -0.05: 0.4 mm) fails here
    from cellctl.formats import read_capture
    from cellctl.perception import depth, extract_grid_points

    capture = read_capture(Path(__file__).parent / "data" / "capture_planar")
    camera = dataclasses.replace(capture.camera, psf_sigma_px=0.6, stray_share=0.02, halo_sigma_px=30.0)
    pruned = extract_grid_points(capture.depth_m, camera, 0.05, "robust", 0.004, capture.intensity)
    with monkeypatch.context() as patch:
        patch.setattr(depth, "_eligible", lambda *args: None)  # every pixel of the disc: no pruning
        whole = extract_grid_points(capture.depth_m, camera, 0.05, "robust", 0.004, capture.intensity)
    assert len(whole.points_m) >= 100 and whole.sigma_m is not None and pruned.sigma_m is not None
    assert whole.points_m.shape == pruned.points_m.shape
    assert np.abs(pruned.points_m - whole.points_m).max() < 1e-12
    assert np.abs(pruned.sigma_m - whole.sigma_m).max() < 1e-12


def test_refine_crossings_rows_are_fitted_apart() -> None:
    # retry_crossings runs its two refits as one refine_crossings call per pass (crossings._refit): a
    # row's fit must not depend on the other rows of the call, nor an unchecked pass on the bounds
    # it leaves out (no residual bound = an infinite one, no least evidence = none)
    from cellctl.formats import read_capture
    from cellctl.perception.crossings import refine_crossings
    from cellctl.perception.robust import Scale, bar_evidence, crossing_candidates_in

    capture = read_capture(Path(__file__).parent / "data" / "capture_planar")
    focal = 0.5 * (capture.camera.fx + capture.camera.fy)
    z_m = float(np.nanmedian(capture.depth_m))
    scale = Scale(z_m, focal * 0.05 / z_m, focal * 0.004 / z_m)
    evidence, _ = bar_evidence(capture.depth_m, max(3, int(0.4 * scale.pitch_px) | 1))
    candidates, directions = crossing_candidates_in(evidence, (0.0, 0.5 * np.pi), scale)
    n = len(candidates)
    assert n >= 50
    pitch, bar = np.full(n, scale.pitch_px), np.full(n, scale.bar_px)
    spacing = np.full((n, 2), np.inf)
    residual, least = np.full(n, 0.5), np.full((n, 2), 0.3 * scale.bar_px)
    whole = refine_crossings(evidence, candidates, directions, pitch, bar, residual, spacing, least, True)
    for i in (0, n // 2, n - 1):
        alone = refine_crossings(
            evidence,
            candidates[i : i + 1],
            directions[i : i + 1],
            pitch[i : i + 1],
            bar[i : i + 1],
            residual[i : i + 1],
            spacing[i : i + 1],
            least[i : i + 1],
            True,
        )
        for got, expected in zip(alone, whole, strict=True):
            assert np.array_equal(got[0], expected[i], equal_nan=True)
    unchecked = refine_crossings(evidence, candidates, directions, pitch, bar, None, spacing, whole_profiles=True)
    bounded = refine_crossings(
        evidence, candidates, directions, pitch, bar, np.full(n, np.inf), spacing, np.zeros((n, 2)), True
    )
    assert np.array_equal(unchecked.centres, bounded.centres) and np.array_equal(
        unchecked.directions, bounded.directions
    )
    assert np.array_equal(unchecked.widths_px, bounded.widths_px, equal_nan=True)


def test_bar_line_depth_of_some_crossings_is_theirs_of_all() -> None:
    # front_depth reads the bars' own depth on LINE_CROSSINGS of the crossings, handing bar_line_depth
    # their rows of the surroundings: each crossing's figures are those of the call on all of them
    from cellctl.formats import read_capture
    from cellctl.perception.depth import Surroundings, bar_line_depth, frame_phasor_parts
    from cellctl.perception.lens import Lens

    capture = read_capture(Path(__file__).parent / "data" / "capture_planar")
    camera, depth_m = capture.camera, capture.depth_m
    amplitude = np.asarray(capture.intensity, np.float32)
    amplitude = amplitude.mean(axis=2, dtype=np.float32) if amplitude.ndim == 3 else amplitude
    rng = np.random.default_rng(13)
    n = 90
    centres = np.column_stack([rng.uniform(20, camera.width - 20, n), rng.uniform(20, camera.height - 20, n)])
    angle = rng.uniform(0, np.pi, n)
    direction = np.column_stack([np.cos(angle), np.sin(angle)])
    t = np.linspace(-12.0, 12.0, 21)[None, :] * rng.uniform(0.8, 1.2, (n, 1))
    bar_px = rng.uniform(2.0, 4.0, n)
    phasor = 0.3 * np.exp(2j * np.pi * rng.random(n))
    lens = Lens(0.6, 0.02, 30.0)
    halo_image = halo_reduced(frame_phasor_parts(depth_m, amplitude, camera), lens.halo_sigma_px)
    ray_m = rng.uniform(1.0, 2.0, n)
    around = Surroundings(camera, ray_m, phasor, lens, halo_image, 0.004)
    z_all, a_all = bar_line_depth(depth_m, amplitude, centres, direction, t, bar_px, around)
    assert np.isfinite(z_all).sum() > 100  # the crossings land on the mesh's bars often enough
    some = np.array([0, 7, 8, 41, 89])
    subset = dataclasses.replace(around, ray_m=ray_m[some], phasor=phasor[some])
    z_some, a_some = bar_line_depth(depth_m, amplitude, centres[some], direction[some], t[some], bar_px[some], subset)
    assert np.array_equal(z_some, z_all[some], equal_nan=True) and np.array_equal(a_some, a_all[some], equal_nan=True)
