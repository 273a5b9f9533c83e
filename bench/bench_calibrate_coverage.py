"""Hand-eye calibration under a real cell's errors: does the sigma cover the truth, how accurate is it?

Draws DRAWS calibrations at the corner level (simdata.calib_dataset.simulate_corner_views: 20 poses,
an IRB 4600 whose kinematic parameters are off by a sigma drawn per calibration between 0.1 and
0.4 mm / mrad (each robot another robot: about 0.25-2 mm absolute error; the robot model's prior
is the IRB 4600 spec's 0.3, not the simulator's value), camera.json's focal lengths 0.1-0.5 % off,
principal point ~1 px, k1/k2 residuals, 3 gross corner errors), calibrates each as `cellctl
calibrate` would (with and without the robot model), and prints per axis of camera_in_tcp /
camera_in_base how often the true error lies inside 1 and 3 sigma (the goal: 55-80 % and >= 99 %),
the median |error| / sigma and sigma itself, the accuracy against the physical mount and against
the mount the cell needs (the nominal-kinematics equivalent: the physical mount with the part of the
arm's error no hand-eye data separate from it, which the cell's nominal kinematics need there), the
gross corners caught and the good ones dropped, the arms' absolute error and the median solve time
(wall clock and this process's CPU time, which the other processes' load does not inflate) with
the load average. Then every draw over 1.0 mm or 1.0 mrad, split into its separable and
inseparable parts.

    python -m bench.bench_calibrate_coverage [DRAWS] [--seed FIRST] [--mount M ...] [--model irb4600|none ...]
                                             [--json OUT] [--distance-spread 0.25] [--robot-noise MM MRAD]

Draw k uses seed FIRST + k (default 3000); --json writes every draw's figures (for a second look
without re-running); --robot-noise draws each reported pose off by that per axis (poses that
disagree with their images, e.g. read while the robot moved; default the repeatability).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellctl import kinematics
from cellctl.calibration.handeye import CalibrationResult, ViewObservation, pnp, solve
from cellctl.geometry import invert_transform, make_transform, matrix_to_rotvec, rotvec_to_matrix

AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
BAR = (1.0, 1.0)  # issue 13 item 2: mm, mrad


def errors(estimate: NDArray[Any], truth: NDArray[Any]) -> NDArray[np.float64]:
    """Translation (m, in the frame the transform maps into) and rotation (rad, about its own axes)."""
    rotation = matrix_to_rotvec(truth[:3, :3].T @ estimate[:3, :3])
    return np.asarray(np.r_[estimate[:3, 3] - truth[:3, 3], rotation], float)


def arm_error_mm(views: list[Any], error: kinematics.KinematicError) -> float:
    """The drawn arm's mean absolute position error (mm) over a calibration's reported poses."""
    offsets = []
    for _, reported, _ in views:
        joints = kinematics.ik_nearest(reported, kinematics.READY_JOINTS_RAD)
        assert joints is not None  # the poses were generated reachable
        offsets.append(np.linalg.norm(error.true_flange(joints)[:3, 3] - reported[:3, 3]))
    return float(np.mean(offsets)) * 1e3


def inseparable(mount: str, error: kinematics.KinematicError) -> NDArray[np.float64]:
    """The part of the arm's error that acts exactly as a change of the mount: constant in the flange
    frame (flange length c4, joint-6 offset) for a flange camera, in the base frame (shoulder height
    c1, joint-1 offset) for a fixed one. No hand-eye data separate it; the estimate carries it."""
    if mount == "eye_in_hand":
        return make_transform(rotvec_to_matrix([0.0, 0.0, error.offsets_rad[5]]), [0.0, 0.0, error.lengths_m[5]])
    return make_transform(rotvec_to_matrix([0.0, 0.0, error.offsets_rad[0]]), [0.0, 0.0, error.lengths_m[2]])


def nominal_equivalent(mount: str, truth: NDArray[Any], error: kinematics.KinematicError) -> NDArray[np.float64]:
    """The mount the cell needs with the robot's nominal kinematics: the physical one with the
    inseparable part folded in (flange camera part @ X, fixed camera inv(part) @ Y)."""
    part = inseparable(mount, error)
    return np.asarray(part @ truth if mount == "eye_in_hand" else invert_transform(part) @ truth, float)


HELD_OUT = 50_000  # the held-out poses of draw k are those simulate_corner_views draws for seed k + this


def held_out_camera_errors(
    sim: Any, result: CalibrationResult, seed: int, distance_spread: float
) -> dict[str, list[float] | None]:
    """A flange camera's pose in the base frame over 20 held-out poses of the same region (another
    seed's), as the cell georeferences with it: mean position (mm) and rotation (mrad) error with the
    nominal kinematics (the controller's poses: what the cell uses now) and with the arm's errors the
    calibration estimated (robot model only). Truth: the drawn arm and mount, scoring only."""
    from simdata.calib_dataset import simulate_corner_views

    other = simulate_corner_views(seed + HELD_OUT, sim.mount, distance_spread=distance_spread)
    figures: dict[str, list[list[float]]] = {"nominal": [], "estimated": []}
    for _, reported, _ in other.views:
        joints = kinematics.ik_nearest(reported, kinematics.READY_JOINTS_RAD)
        assert joints is not None  # the poses were generated reachable
        truth = sim.robot_error.true_flange(joints) @ sim.camera_transform
        predicted = {"nominal": reported @ result.camera_transform}
        if result.kinematic_error is not None:
            predicted["estimated"] = result.kinematic_error.true_flange(joints) @ result.camera_transform
        for key, pose in predicted.items():
            e = errors(pose, truth)
            figures[key].append([float(np.linalg.norm(e[:3])) * 1e3, float(np.linalg.norm(e[3:])) * 1e3])
    return {k: (np.mean(v, axis=0).tolist() if v else None) for k, v in figures.items()}


def draw(
    seed: int,
    mount: str,
    robot_model: bool,
    distance_spread: float = 0.25,
    robot_noise: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """One simulated calibration: its figures against the truth (the truth only scores)."""
    from simdata.calib_dataset import ROBOT_SIGMA_M, ROBOT_SIGMA_RAD, simulate_corner_views

    robot_sigma = (ROBOT_SIGMA_M, ROBOT_SIGMA_RAD) if robot_noise is None else robot_noise
    sim = simulate_corner_views(seed, mount, distance_spread=distance_spread, robot_sigma=robot_sigma)
    observations = []
    for name, tcp, detection in sim.views:
        target_in_camera, rms = pnp(detection, sim.camera)
        observations.append(ViewObservation(name, tcp, detection, target_in_camera, rms))
    started, cpu_started = time.perf_counter(), time.process_time()
    result = solve(observations, sim.camera, mount, robot_model=robot_model)
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    err = errors(result.camera_transform, sim.camera_transform)
    nominal = nominal_equivalent(mount, sim.camera_transform, sim.robot_error)
    sigma = np.r_[result.sigma_translation_m, result.sigma_rotation_rad]
    lengths, offsets = np.abs(sim.robot_error.lengths_m), np.abs(sim.robot_error.offsets_rad)
    gross = {(sim.views[i][0], j) for i, j in sim.outlier_corners}
    dropped = {(image, j) for image, ids in result.corners_rejected_ids.items() for j in ids}
    used = {image for image in result.corners_rejected_ids}
    return {
        "seed": seed,
        "error": err.tolist(),
        "sigma": sigma.tolist(),
        "separable_error": errors(result.camera_transform, nominal).tolist(),
        "inseparable": errors(nominal, sim.camera_transform).tolist(),
        "arm_mm": arm_error_mm(sim.views, sim.robot_error),
        "arm_rms_length_mm": float(np.sqrt(np.mean(lengths**2)) * 1e3),
        "arm_rms_offset_mrad": float(np.sqrt(np.mean(offsets**2)) * 1e3),
        "gross_drawn": len([g for g in gross if g[0] in used]),
        "gross_caught": len(gross & dropped),
        "good_dropped": len(dropped - gross),
        "corners": sum(len(d.ids) for _, _, d in sim.views),
        "held_out": held_out_camera_errors(sim, result, seed, distance_spread) if mount == "eye_in_hand" else None,
        "variance_parts": {k: v.tolist() for k, v in result.variance_parts.items()},
        "variance_dof": {k: (v if np.isfinite(v) else None) for k, v in result.variance_dof.items()},
        "tail_factors": result.tail_factors.tolist(),
        "noise": result.noise,
        "views_used": result.views_used,
        "wall_s": wall,
        "cpu_s": cpu,
    }


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    err, sigma = np.array([r["error"] for r in rows]), np.array([r["sigma"] for r in rows])
    zs = np.abs(err / sigma)
    separable = np.array([r["separable_error"] for r in rows])
    return {
        "within_1": (zs < 1).mean(axis=0),
        "within_3": (zs < 3).mean(axis=0),
        "median_z": float(np.median(zs)),
        "sigma_t_mm": np.linalg.norm(sigma[:, :3], axis=1) * 1e3,
        "sigma_r_mrad": np.linalg.norm(sigma[:, 3:], axis=1) * 1e3,
        "t_mm": np.linalg.norm(err[:, :3], axis=1) * 1e3,
        "r_mrad": np.linalg.norm(err[:, 3:], axis=1) * 1e3,
        "separable_t_mm": np.linalg.norm(separable[:, :3], axis=1) * 1e3,
        "separable_r_mrad": np.linalg.norm(separable[:, 3:], axis=1) * 1e3,
        "arm_mm": np.array([r["arm_mm"] for r in rows]),
        "gross": (sum(r["gross_caught"] for r in rows), sum(r["gross_drawn"] for r in rows)),
        "good_dropped": (sum(r["good_dropped"] for r in rows), sum(r["corners"] for r in rows)),
        "held_out": {
            key: np.array([r["held_out"][key] for r in rows if r["held_out"] and r["held_out"][key]])
            for key in ("nominal", "estimated")
        },
        "solve_s": float(np.median([r["wall_s"] for r in rows])),
        "solve_cpu_s": float(np.median([r["cpu_s"] for r in rows])),
    }


def triple(values: NDArray[Any]) -> str:
    return f"{values.mean():.2f} / {np.percentile(values, 95):.2f} / {values.max():.2f}"


def over_bar(t_mm: NDArray[Any], r_mrad: NDArray[Any]) -> int:
    return int(np.sum((t_mm > BAR[0]) | (r_mrad > BAR[1])))


def norms(values: list[float]) -> str:
    v = np.asarray(values) * 1e3
    return f"{np.linalg.norm(v[:3]):.2f} / {np.linalg.norm(v[3:]):.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(prog="bench_calibrate_coverage")
    parser.add_argument("draws", nargs="?", type=int, default=100)
    parser.add_argument("--seed", type=int, default=3000, help="draw k uses seed SEED + k")
    parser.add_argument("--mount", nargs="+", default=["eye_in_hand", "eye_to_hand"])
    parser.add_argument("--model", nargs="+", default=["irb4600", "none"])
    parser.add_argument("--json", help="write every draw's figures here")
    parser.add_argument(
        "--distance-spread", type=float, default=0.25, help="the poses' distances within 1 m * (1 +- this)"
    )
    parser.add_argument(
        "--robot-noise", type=float, nargs=2, metavar=("MM", "MRAD"), help="each reported pose off by this per axis"
    )
    args = parser.parse_args()
    logging.disable(logging.WARNING)
    noise = None if args.robot_noise is None else (args.robot_noise[0] * 1e-3, args.robot_noise[1] * 1e-3)
    print(
        f"{args.draws} simulated calibrations per row (seeds {args.seed}-{args.seed + args.draws - 1}), 20 poses each, "
        f"distances 1 m +-{args.distance_spread:.0%}"
        + ("" if noise is None else f", reported poses off by {args.robot_noise[0]} mm / {args.robot_noise[1]} mrad")
    )
    header = " | ".join(f"{a} 1s / 3s" for a in AXES)
    print(
        f"| mount | robot model | {header} | median abs(e)/sigma | sigma mm / mrad (norm, median) | "
        "error mm mean / 95 % / max | error mrad mean / 95 % / max | over 1 mm or 1 mrad | "
        "against the nominal-kinematics mount mm / mrad, mean / 95 % / max | over 1 mm or 1 mrad | "
        "gross corners caught | good corners dropped | arm error mm min / mean / max | solve s wall / CPU (load) |"
    )
    print("|---|---|" + "---|" * len(AXES) + "---|" * 12)
    dump: dict[str, list[dict[str, Any]]] = {}
    held_out: list[str] = []
    for mount in args.mount:
        for model in args.model:
            rows = [
                draw(args.seed + k, mount, model == "irb4600", args.distance_spread, noise) for k in range(args.draws)
            ]
            dump[f"{mount}/{model}"] = rows
            r = summary(rows)
            cells = " | ".join(f"{a:.0%} / {b:.0%}" for a, b in zip(r["within_1"], r["within_3"], strict=True))
            a = r["arm_mm"]
            print(
                f"| {mount} | {'IRB 4600' if model == 'irb4600' else 'none'} | {cells} | {r['median_z']:.2f} | "
                f"{np.median(r['sigma_t_mm']):.2f} / {np.median(r['sigma_r_mrad']):.2f} | "
                f"{triple(r['t_mm'])} | {triple(r['r_mrad'])} | {over_bar(r['t_mm'], r['r_mrad'])} | "
                f"{triple(r['separable_t_mm'])} mm, {triple(r['separable_r_mrad'])} mrad | "
                f"{over_bar(r['separable_t_mm'], r['separable_r_mrad'])} | "
                f"{r['gross'][0]} / {r['gross'][1]} | {r['good_dropped'][0]} / {r['good_dropped'][1]} | "
                f"{a.min():.2f} / {a.mean():.2f} / {a.max():.2f} | "
                f"{r['solve_s']:.2f} / {r['solve_cpu_s']:.2f} ({os.getloadavg()[0]:.1f}) |",
                flush=True,
            )
            for key, label in (("nominal", "nominal"), ("estimated", "the calibration's estimate")):
                if len(values := r["held_out"][key]):
                    held_out.append(
                        f"| {mount} | {'IRB 4600' if model == 'irb4600' else 'none'} | {label} | "
                        f"{triple(values[:, 0])} | {triple(values[:, 1])} |"
                    )
            if args.json:
                with open(args.json + ".tmp", "w") as f:
                    json.dump(dump, f)
                os.replace(args.json + ".tmp", args.json)
    if held_out:
        print(
            "\nthe flange camera's pose in the base frame over 20 held-out poses per draw (another seed's, same "
            "region), mean error per draw, mean / 95 % / max over the draws:"
        )
        print("| mount | robot model | kinematics | mm | mrad |\n|---|---|---|---|---|")
        print("\n".join(held_out))
    print("\ndraws over 1.0 mm or 1.0 mrad against the physical mount, split (mm / mrad, norms):")
    print("| mount / model | seed | error | separable (against the nominal-kinematics mount) | inseparable part |")
    print("|---|---|---|---|---|")
    for key, rows in dump.items():
        for row in rows:
            e = np.asarray(row["error"]) * 1e3
            if np.linalg.norm(e[:3]) > BAR[0] or np.linalg.norm(e[3:]) > BAR[1]:
                print(
                    f"| {key} | {row['seed']} | {norms(row['error'])} | {norms(row['separable_error'])} | "
                    f"{norms(row['inseparable'])} |"
                )


if __name__ == "__main__":
    main()
