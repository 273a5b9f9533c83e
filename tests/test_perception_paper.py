"""The paper's method (Sect. 4) on its own Fig. 9/10 set-up in the simulator: 4 mm bars, 50 mm pitch,
13 x 12 crossings, a wall 2 m behind, 10 frames averaged, seeds as in bench.accuracy_extract.run().
Truth: every crossing of the simulated mesh (camera frame, front surface) and which are visible.
The paper reports every crossing found up to 1 m at 0-50 degrees; these views failed before the
line areas kept the other family's tilted edges out and the dilation followed the mesh's scale."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from bench.accuracy_extract import ANGLES_DEG, DISTANCES_M, PITCH_M, paper_scene, render_view
from cellctl.perception import extract_grid_points
from cellctl.perception.paper import grid_rotation_deg, line_areas, mesh_binary, normalise, plausible_on_grid
from cellctl.perception.scoring import score
from drivers.sim.optics import helios_camera_model

CAMERA = helios_camera_model()


def fig9_view(distance_m: float, angle_deg: float):
    """One view of the accuracy benchmark, with its seed (100 i + j, as run() gives it)."""
    seed = 100 * DISTANCES_M.index(distance_m) + ANGLES_DEG.index(angle_deg)
    return render_view(paper_scene(), CAMERA, distance_m, angle_deg, seed)


def paper_score(view):
    grid = extract_grid_points(view.depth_m, CAMERA, PITCH_M, "paper")
    return grid, score(grid.points_m, view.crossings_m, view.visible)


@pytest.mark.slow
@pytest.mark.parametrize(
    "distance_m, angle_deg, share",
    [(0.4, 40, 0.9), (0.6, 50, 0.75), (0.8, 40, 0.9), (1.0, 30, 0.9), (1.0, 50, 0.9), (1.2, 0, 0.9)],
)
def test_paper_method_finds_nearly_every_crossing_of_steep_and_far_views(distance_m, angle_deg, share):
    view = fig9_view(distance_m, angle_deg)
    grid, result = paper_score(view)
    # before: 14/74, 28/126, 74/152, 113/156, 42/156, 103/156 (now 72, 102, 147, 145, 150, 149); the
    # paper: all up to 1 m. At 0.6 m, 50 degrees the mesh spans 0.4-0.9 m and one dilation kernel
    # cannot suit both sides; and on the far side x errors of 5 mm leave one neighbour within 3 mm
    assert result.found >= share * result.visible, f"{result.found} of {result.visible}"
    # the paper's Fig. 10: about 5 mm per axis up to 1 m (our 10 frames: less noise at the bars)
    assert np.all(result.sigma_mm < 5.0), result.sigma_mm
    assert grid.method == "paper" and grid.pixels.shape == (len(grid), 2)


def test_line_areas_leave_out_the_other_familys_tilted_bars():
    """A horizontal bar tilted by 20 degrees (as the rows of a mesh at 50 degrees are near the image's
    top) is a horizontal line area and not a vertical one; an upright bar the other way round."""
    image = np.zeros((200, 200), np.uint8)
    cv2.line(image, (20, 120), (180, 120 - int(160 * math.tan(math.radians(20)))), 255, 6)
    cv2.line(image, (100, 10), (100, 60), 255, 6)
    horizontal, vertical = line_areas(image, 0, 9), line_areas(image, 1, 9)
    on_tilted = (slice(80, 110), slice(60, 140))  # the tilted bar's middle, away from its ends
    on_upright = (slice(25, 45), slice(90, 111))
    assert horizontal[on_tilted].any() and not vertical[on_tilted].any()
    assert vertical[on_upright].any() and not horizontal[on_upright].any()


@pytest.mark.parametrize("roll_deg", [-7.0, 6.0])
def test_rotation_within_ten_degrees_is_estimated_and_undone(roll_deg):
    """The text's +-10 degrees: the skeleton and Hough lines give the grid's rotation in the image."""
    view = fig9_view(0.8, 0)
    rotation = cv2.getRotationMatrix2D((CAMERA.cx, CAMERA.cy), roll_deg, 1.0)
    depth = cv2.warpAffine(np.nan_to_num(view.depth_m, nan=0.0), rotation, (CAMERA.width, CAMERA.height), flags=0)
    depth[depth == 0] = np.nan
    estimated = grid_rotation_deg(mesh_binary(normalise(depth)))
    # the rotation that aligns the grid again is minus the roll, to the Hough step of 0.5 degrees
    assert estimated == pytest.approx(-roll_deg, abs=0.75)
    a = math.radians(-roll_deg)  # image rotation by +roll (counter-clockwise on screen) = points by -roll
    turn = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    crossings = view.crossings_m @ turn.T
    uv = crossings[:, :2] / crossings[:, 2:] * CAMERA.fx + [CAMERA.cx, CAMERA.cy]
    inside = np.all((uv >= 10) & (uv <= [CAMERA.width - 11, CAMERA.height - 11]), axis=1)
    grid = extract_grid_points(depth, CAMERA, PITCH_M, "paper")
    result = score(grid.points_m, crossings, inside)
    assert result.found >= 0.95 * inside.sum(), f"{result.found} of {inside.sum()}"


@pytest.mark.slow
@pytest.mark.parametrize("distance_m, angle_deg", [(0.6, 0), (0.8, 10), (0.8, 50)])
def test_bar_end_blobs_and_split_crossings_do_not_pass_the_pitch_check(distance_m, angle_deg):
    """The bars overhang the outermost crossings by 20 mm; their ends make blobs 0.4 pitch past the
    border crossings, each at the pitch from the next along the border (before: 20, 12 and 21 false)."""
    view = fig9_view(distance_m, angle_deg)
    _, result = paper_score(view)
    assert result.false <= 0.02 * result.extracted, f"{result.false} of {result.extracted}"
    assert result.found >= 0.9 * result.visible, f"{result.found} of {result.visible}"  # 156, 156, 139


def test_plausibility_drops_the_worse_of_two_points_too_near_to_both_be_crossings():
    """A 6 x 5 grid at 50 mm with a bar-end point 20 mm past every border crossing of one side, a
    crossing found twice 4 mm apart and a stray point: exactly the grid (one of the pair) survives."""
    pitch, tolerance = 0.05, 0.003
    i, j = np.meshgrid(np.arange(6), np.arange(5), indexing="ij")
    grid = np.column_stack([pitch * i.ravel(), pitch * j.ravel(), np.full(i.size, 1.0)])
    bar_ends = grid[grid[:, 0] == 0] - [0.02, 0, 0]
    twin = grid[14] + [0.004, 0.0, 0.0]
    stray = np.array([[0.11, 0.31, 1.0]])
    points = np.vstack([grid, bar_ends, twin, stray])
    keep = plausible_on_grid(points, pitch, tolerance)
    assert keep[: len(grid)].sum() + keep[len(grid) + len(bar_ends)] == len(grid)
    assert keep[: len(grid)][np.arange(len(grid)) != 14].all(), "every other crossing stays"
    assert not keep[len(grid) : len(grid) + len(bar_ends)].any(), "bar ends go"
    assert not keep[-1], "the stray point has no neighbour at the pitch"


@pytest.mark.slow
def test_without_the_design_pitch_it_is_estimated_and_scales_the_kernels():
    """No --pitch: the fixed kernels find enough crossings for the pitch (the median neighbour
    distance), then the kernels it scales find nearly all (one fixed-kernel pass: 103 of 156 here)."""
    view = fig9_view(1.2, 0)
    grid = extract_grid_points(view.depth_m, CAMERA, None, "paper")
    assert grid.pitch_estimated and grid.pitch_m == pytest.approx(PITCH_M, abs=0.001)
    result = score(grid.points_m, view.crossings_m, view.visible)
    assert result.found >= 0.9 * result.visible, f"{result.found} of {result.visible}"
