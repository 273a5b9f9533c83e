"""A surface finer than the planner's 10 mm resolution is merged on reading (hostile6 F0: a 2e6-triangle
surface took 22.7 GB in `cellctl plan spray`); one still too large for a cell is refused, one line, exit 2."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.cli import main
from cellctl.formats import MAX_SURFACE_TRIANGLES, SURFACE_MERGE_ABOVE, Surface, read_surface, write_surface


def grid(n: int, side_m: float) -> Surface:
    """An n x n vertex sheet side_m square, gently curved (x = 1.48 + 0.02 sin(3y) cos(2z))."""
    y, z = np.meshgrid(np.linspace(-side_m / 2, side_m / 2, n), 1.2 + np.linspace(-side_m / 2, side_m / 2, n))
    x = 1.48 + 0.02 * np.sin(3 * y) * np.cos(2 * z)
    index = np.arange(n * n).reshape(n, n)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])
    return Surface(np.stack([x.ravel(), y.ravel(), z.ravel()], 1), triangles)


def test_a_fine_surface_is_merged_to_the_planners_resolution_on_its_sheet(tmp_path):
    fine = grid(240, 0.6)  # 2.5 mm apart: 114242 triangles
    assert len(fine.triangles) > SURFACE_MERGE_ABOVE
    surface = read_surface(write_surface(tmp_path / "fine.ply", fine))
    # 0.6 m at 10 mm: ~61 x 61 vertices, ~7200 triangles
    assert 6000 < len(surface.triangles) < 8000
    assert surface.area_m2 == pytest.approx(fine.area_m2, rel=0.04)
    # every merged vertex stays on the sheet (the cluster's mean: within a 10 mm voxel's sagitta)
    y, z = surface.vertices[:, 1], surface.vertices[:, 2]
    off = surface.vertices[:, 0] - (1.48 + 0.02 * np.sin(3 * y) * np.cos(2 * z))
    assert np.abs(off).max() < 2e-4
    assert np.ptp(surface.vertices, axis=0) == pytest.approx(np.ptp(fine.vertices, axis=0), abs=0.011)


def test_a_coarse_surface_is_read_as_it_is(tmp_path):
    coarse = grid(60, 0.6)
    surface = read_surface(write_surface(tmp_path / "coarse.ply", coarse))
    np.testing.assert_array_equal(surface.triangles, coarse.triangles)
    np.testing.assert_allclose(surface.vertices, coarse.vertices, atol=1e-12)


def test_a_surface_too_large_for_a_cell_even_merged_is_refused(capsys, tmp_path):
    huge = grid(330, 3.4)  # 10.5 mm apart over 11.6 m^2: merging keeps it above the limit
    path = write_surface(tmp_path / "huge.ply", huge)
    assert main(["plan", "spray", "--surface", str(path)]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith(f"cellctl plan: {path}: {len(huge.triangles)} triangles, still ")
    assert line.endswith(
        f"with vertices merged 10 mm apart: more than a cell's surface (at most {MAX_SURFACE_TRIANGLES})"
    )
