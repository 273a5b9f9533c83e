"""Hand-eye calibration: accuracy of every closed form and of the refinement, and compute time.

Renders four simulated datasets (eye-in-hand / eye-to-hand x checkerboard / ChArUco, 20 poses,
robot repeatability noise) once into a cache folder, then calibrates each with every method, with
and without the refinement, against the truth. Compute time for 20 poses is split into detection
(corner finding in 20 images) and solving (closed form + refinement with gross-error checks).
"""

from __future__ import annotations

import functools
import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench.timing import best_of
from cellctl.calibration.closed_form import METHODS
from cellctl.calibration.handeye import CalibrationResult, ViewObservation, observe, solve
from cellctl.formats import CameraModel, read_calibration_dataset
from cellctl.geometry import transform_difference

CACHE = Path(tempfile.gettempdir()) / "cellctl-bench-calibrate-v1"
DATASETS = [
    ("eye_in_hand", "checkerboard", 101),
    ("eye_to_hand", "checkerboard", 102),
    ("eye_in_hand", "charuco", 103),
    ("eye_to_hand", "charuco", 104),
]


def _dataset(mount: str, kind: str, seed: int) -> tuple[Path, dict[str, Any]]:
    folder = CACHE / f"{mount}_{kind}_{seed}"
    truth_path = folder.with_name(folder.name + ".truth.json")
    if not truth_path.exists():
        from simdata.calib_dataset import simulate_calibration_dataset

        started = time.perf_counter()
        simulate_calibration_dataset(folder, mount, kind, n=20, seed=seed)
        print(f"   rendered {folder.name} in {time.perf_counter() - started:.1f} s", flush=True)
    return folder, json.loads(truth_path.read_text())


def _solver(
    observations: list[ViewObservation],
    camera: CameraModel,
    mount: str,
    method: str,
    rejected: list[dict[str, str]],
) -> Callable[[], CalibrationResult]:
    return lambda: solve(observations, camera, mount, method, refine=True, rejected=rejected)


def main() -> None:
    rows: list[tuple[str, str, str, float, float, float, float]] = []
    timings: list[tuple[str, str, float, float, CalibrationResult]] = []
    for mount, kind, seed in DATASETS:
        folder, truth = _dataset(mount, kind, seed)
        dataset = read_calibration_dataset(folder)
        key = "camera_in_tcp" if mount == "eye_in_hand" else "camera_in_base"
        true_x = np.array(truth[key])
        detect_s, (observations, rejected) = best_of(3, functools.partial(observe, dataset))
        for method in METHODS:
            closed = solve(observations, dataset.camera, mount, method, refine=False, rejected=rejected)
            solve_s, refined = best_of(3, _solver(observations, dataset.camera, mount, method, rejected))
            ct, cr = transform_difference(closed.camera_transform, true_x)
            rt, rr = transform_difference(refined.camera_transform, true_x)
            rows.append((mount, kind, method, ct * 1e3, cr * 1e3, rt * 1e3, rr * 1e3))
            if method == "tsai":
                timings.append((mount, kind, detect_s, solve_s, refined))
    print("| mount | target | method | closed form mm | closed form mrad | refined mm | refined mrad |")
    print("|---|---|---|---|---|---|---|")
    for mount, kind, method, ct, cr, rt, rr in rows:
        print(f"| {mount} | {kind} | {method} | {ct:.3f} | {cr:.3f} | {rt:.3f} | {rr:.3f} |")
    print()
    columns = ["mount", "target", "detection, 20 images, s", "closed form + refinement, s", "sigma t mm", "sigma r"]
    print("| " + " | ".join([*columns[:-1], "sigma r mrad", "RMS px"]) + " |")
    print("|---|---|---|---|---|---|---|")
    for mount, kind, detect_s, solve_s, result in timings:
        sigma_t = "/".join(f"{v * 1e3:.3f}" for v in result.sigma_translation_m)
        sigma_r = "/".join(f"{v * 1e3:.3f}" for v in result.sigma_rotation_rad)
        print(
            f"| {mount} | {kind} | {detect_s:.3f} | {solve_s:.3f} | {sigma_t} | {sigma_r} | "
            f"{result.reprojection_rms_px:.3f} |"
        )
    worst = max(s for *_, s, _ in timings)
    print(f"\nhand-eye compute for 20 poses (closed form + refinement): worst {worst:.3f} s (budget 1 s)")
    total = max(d + s for _, _, d, s, _ in timings)
    print(f"including corner detection in the 20 images: worst {total:.3f} s (the paper: about 30 s)")
    _repeatability_and_spheres(timings[0][4])


def _repeatability_and_spheres(first: CalibrationResult) -> None:
    """The paper's stability test (a second calibration with fresh noise, compared against 3 sigma)
    and its three-sphere validation with the first calibration."""
    from cellctl.calibration import compare_calibrations
    from cellctl.calibration.spheres import session_points, validate_spheres
    from cellctl.formats import read_capture

    folder, _ = _dataset("eye_in_hand", "checkerboard", 201)
    observations, camera = _observed(folder)
    second = solve(observations, camera, "eye_in_hand")
    report = compare_calibrations(first.to_json(), second.to_json())
    dt = ", ".join(f"{v * 1e3:+.3f}" for v in report["delta_translation_m"])
    bt = ", ".join(f"{v * 1e3:.3f}" for v in report["bound_translation_m"])
    dr = ", ".join(f"{v * 1e3:+.3f}" for v in report["delta_rotation_rad"])
    br = ", ".join(f"{v * 1e3:.3f}" for v in report["bound_rotation_rad"])
    verdict = "significant" if report["significant"] else "not significant"
    print(f"\nrepeatability: delta t [{dt}] mm (3 sigma [{bt}]), delta r [{dr}] mrad (3 sigma [{br}]): {verdict}")

    session = CACHE / "spheres_session"
    if not (session / "captures").is_dir():
        from simdata.calib_dataset import simulate_sphere_session

        simulate_sphere_session(session, first.to_json(), n=6, seed=5)
    captures = [read_capture(f) for f in sorted((session / "captures" / "spheres").iterdir())]
    points, _ = session_points(captures, {"cam0": first.camera_transform})
    spheres = validate_spheres(points, [0.075, 0.075, 0.06])
    print(
        f"three-sphere validation (6 poses, single frames, ~0.6 m): RMSE {spheres['rmse_mm']:.2f} mm over "
        f"{spheres['points']} points (the paper: 3.7 mm)"
    )


def _observed(folder: Path) -> tuple[list[ViewObservation], CameraModel]:
    dataset = read_calibration_dataset(folder)
    observations, rejected = observe(dataset)
    return observations, dataset.camera


if __name__ == "__main__":
    main()
