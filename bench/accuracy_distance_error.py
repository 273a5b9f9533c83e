"""The camera's distance error as the calibrate step measures it, against the simulator's (issue 17).

Each draw: a lens from bench.accuracy_optics.draw_lenses (blur 0.3-0.9 px, stray 0-5 % in a 10-40 px
halo, 15-50 MHz: the wiggle's period is a quarter of that range) and a wiggle amplitude of
WIGGLE_M. The checkerboard (a wall BOARD_BACKDROP_M behind) is captured as the calibrate step
captures it: HANDEYE_VIEWS poses planned as the step plans its hand-eye poses (1 m +-25 %, within
35 deg of the board's normal, the whole board in view) and the step's optics poses
(CalibrateParams().optics_distances_m, generate_optics_poses: a central part of the board in view
at near distances); measure_optics (what `cellctl optics` runs) on all of them. Every row of the
measured table is scored against the simulator's wiggle at the row's distance (tof.wiggle_error_m;
the row is a bin's brightness-weighted mean, the wiggle moves by < 0.05 mm within it): its error
and its error over the stated sd (a true standard uncertainty has ~68 % of rows within 1 sd,
~95 % within 2). Then the Fig. 9/10 mesh at 0.4 m (NEAR_VIEWS, the refined scan's distance) with the
draw's lens, extracted with the measured optics with the table and without it (the table as the
demo's calibration had it, 0.86-1.26 m, takes nothing off there): mean and RMS Z against truth.

    .venv/bin/python -m bench.accuracy_distance_error [--draws N] [--seed S] [--handeye N]

Prints one line per draw and the pooled figures; nothing is tuned per draw, the draws and seeds are
printed.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.accuracy_extract import BAR_M, PITCH_M, paper_scene
from bench.accuracy_optics import Draw, draw_lenses, render_view

DRAWS = 8
HANDEYE_VIEWS = 8  # the step plans 20; fewer here keep the bench short (each bin then has fewer captures)
BOARD_BACKDROP_M = 1.0
FRAMES = 4  # the demo's frames per capture
WIGGLE_M = (0.0005, 0.002)
NEAR_VIEWS = ((0.4, 0.0), (0.4, 25.0), (0.4, 50.0))
SPAN_M = (0.4, 1.4)  # the distances the cell scans at: rows scored here


@dataclass(frozen=True)
class WiggleDraw(Draw):
    """A drawn lens and a drawn wiggle amplitude."""

    wiggle_m: float = 0.001

    def physics(self) -> dict[str, Any]:
        return {**super().physics(), "wiggle_m": self.wiggle_m}


def draws(count: int, seed: int) -> list[WiggleDraw]:
    """count lenses (bench.accuracy_optics' ranges) each with a wiggle amplitude drawn from WIGGLE_M."""
    rng = np.random.default_rng(seed + 1)
    return [
        WiggleDraw(**dataclasses.asdict(lens), wiggle_m=float(rng.uniform(*WIGGLE_M)))
        for lens in draw_lenses(count, seed)
    ]


def board_poses(draw: WiggleDraw, camera: Any, handeye: int) -> list[Any]:
    """camera_in_world poses of the board scene as the calibrate step plans them (its target frame:
    the board's centre, z into the board)."""
    from cellctl.calibration import generate_calibration_poses
    from cellctl.calibration.poses import board_outline, generate_optics_poses, optics_view_points
    from cellctl.cell.params import CalibrateParams
    from drivers.sim.scenes import CHECKERBOARD_A1

    board = np.diag([1.0, -1.0, -1.0, 1.0])  # the board scene's subject frame turned to the target's
    params = CalibrateParams()
    outline = board_outline(CHECKERBOARD_A1, params.placement_margin_m)
    handeye_set = generate_calibration_poses(
        board,
        handeye,
        radius_m=params.distance_m,
        seed=draw.seed,
        camera=camera,
        points_in_target=outline,
        distance_spread=params.distance_spread,
    )
    optics_set = generate_optics_poses(
        board,
        params.optics_distances_m,
        seed=draw.seed,
        camera=camera,
        visible_points=optics_view_points(CHECKERBOARD_A1, params.placement_margin_m, camera),
    )
    return [*handeye_set.tcp_in_base, *optics_set.tcp_in_base]


def measure(draw: WiggleDraw, camera: Any, handeye: int) -> Any:
    """The draw's optics as measure_optics gives them from the board captures."""
    from cellctl.calibration.optics import measure_optics
    from drivers.sim.render import render_capture
    from drivers.sim.scenes import CHECKERBOARD_A1, scene_by_name

    scene = scene_by_name("checkerboard", background_m=BOARD_BACKDROP_M)
    rng = np.random.default_rng(draw.seed)
    captures = [
        render_capture(scene, camera, pose, f"{k:02d}", frames=FRAMES, rng=rng, **draw.physics())[0]
        for k, pose in enumerate(board_poses(draw, camera, handeye))
    ]
    return measure_optics(captures, CHECKERBOARD_A1)


def near_views(draw: WiggleDraw, camera: Any, table: Any) -> list[dict[str, float]]:
    """The 0.4 m mesh views extracted with the measured optics, with the table and without."""
    from cellctl.perception import extract_grid_points
    from cellctl.perception.scoring import score

    scene = paper_scene(background_m=2.0)
    out = []
    for k, (distance, angle) in enumerate(NEAR_VIEWS):
        view = render_view(draw, scene, camera, distance, angle, draw.seed + 7 + k)
        row: dict[str, float] = {"distance_m": distance, "angle_deg": angle}
        for label, with_table in (("with", table), ("without", None)):
            model = dataclasses.replace(camera, distance_error=with_table)
            grid = extract_grid_points(view.depth_m, model, PITCH_M, "robust", BAR_M, view.intensity)
            result = score(grid.points_m, view.crossings_m, view.visible)
            row[f"{label}_bias_z_mm"] = float(result.bias_mm[2])
            row[f"{label}_rms_z_mm"] = float(result.rms_mm[2])
            row[f"{label}_found"] = result.found / max(result.visible, 1)
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    from drivers.sim.optics import helios_camera_model
    from drivers.sim.tof import wiggle_error_m

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--draws", type=int, default=DRAWS)
    parser.add_argument("--seed", type=int, default=17)
    parser.add_argument("--handeye", type=int, default=HANDEYE_VIEWS, help="hand-eye poses per draw")
    args = parser.parse_args(argv)
    errors, z_scores, sds, near = [], [], [], []
    print(
        "| draw | lens: blur px, stray %, halo px, MHz | wiggle mm | rows in 0.4-1.4 m | span m | "
        "RMS error mm | max mm | median sd mm | within 1 / 2 sd |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for draw in draws(args.draws, args.seed):
        started = time.perf_counter()
        camera = dataclasses.replace(helios_camera_model(), unambiguous_range_m=draw.range_m)
        estimate = measure(draw, camera, args.handeye)
        table = np.array(estimate.distance_error if estimate.distance_error is not None else np.zeros((0, 3)))
        inside = np.zeros(len(table), bool)
        if len(table):
            inside = (table[:, 0] >= SPAN_M[0] - 0.0125) & (table[:, 0] <= SPAN_M[1] + 0.0125)
        rows = table[inside]
        if not len(rows):
            print(f"| {draw.index} (seed {draw.seed}) | no distance error measured in {SPAN_M} m |", flush=True)
            continue
        truth = wiggle_error_m(rows[:, 0], draw.wiggle_m, draw.range_m).astype(float)
        error = rows[:, 1] - truth
        z = error / rows[:, 2]
        errors.append(error)
        z_scores.append(z)
        sds.append(rows[:, 2])
        optics = {
            "psf_sigma_px": estimate.psf_sigma_px,
            "stray_share": max(estimate.stray_share, 0.0),
            "halo_sigma_px": estimate.halo_sigma_px,
        }
        views = near_views(draw, dataclasses.replace(camera, **optics), estimate.distance_error)
        near.extend(views)
        print(
            f"| {draw.index} (seed {draw.seed}) | {draw.psf_sigma_px:.2f}, {100 * draw.stray_share:.1f}, "
            f"{draw.halo_sigma_px:.0f}, {draw.modulation_hz / 1e6:.0f} | {1000 * draw.wiggle_m:.2f} | {len(rows)} | "
            f"{rows[0, 0]:.2f}-{rows[-1, 0]:.2f} | {1000 * np.sqrt(np.mean(error**2)):.2f} | "
            f"{1000 * np.abs(error).max():.2f} | {1000 * np.median(rows[:, 2]):.2f} | "
            f"{100 * np.mean(np.abs(z) <= 1):.0f} / {100 * np.mean(np.abs(z) <= 2):.0f} % |"
            f" ({time.perf_counter() - started:.0f} s)",
            flush=True,
        )
        for view in views:
            print(
                f"    0.4 m {view['angle_deg']:.0f} deg: mean / RMS Z {view['with_bias_z_mm']:+.2f} / "
                f"{view['with_rms_z_mm']:.2f} mm with the table, {view['without_bias_z_mm']:+.2f} / "
                f"{view['without_rms_z_mm']:.2f} mm without (found {100 * view['with_found']:.1f} / "
                f"{100 * view['without_found']:.1f} %)",
                flush=True,
            )
    e, z, sd = np.concatenate(errors), np.concatenate(z_scores), np.concatenate(sds)
    print(
        f"\npooled: {len(e)} rows, RMS error {1000 * np.sqrt(np.mean(e**2)):.2f} mm, "
        f"95 % {1000 * np.quantile(np.abs(e), 0.95):.2f} mm, max {1000 * np.abs(e).max():.2f} mm; "
        f"stated sd median {1000 * np.median(sd):.2f} mm "
        f"({1000 * sd.min():.2f}-{1000 * sd.max():.2f}); within 1 sd {100 * np.mean(np.abs(z) <= 1):.0f} %, "
        f"2 sd {100 * np.mean(np.abs(z) <= 2):.0f} %, 3 sd {100 * np.mean(np.abs(z) <= 3):.0f} %"
    )
    for distance, angle in NEAR_VIEWS:
        mine = [v for v in near if v["angle_deg"] == angle and v["distance_m"] == distance]
        with_bias = [v["with_bias_z_mm"] for v in mine]
        without_bias = [v["without_bias_z_mm"] for v in mine]
        print(
            f"{distance} m {angle:.0f} deg over {len(mine)} draws: mean Z {np.mean(with_bias):+.2f} mm (|mean| max "
            f"{np.abs(with_bias).max():.2f}), RMS Z {np.mean([v['with_rms_z_mm'] for v in mine]):.2f} mm with the "
            f"table; {np.mean(without_bias):+.2f} (max {np.abs(without_bias).max():.2f}), "
            f"{np.mean([v['without_rms_z_mm'] for v in mine]):.2f} mm without"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
