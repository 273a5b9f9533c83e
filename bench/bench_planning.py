"""Planning time for a 2.5 m^2 mesh (budget: views + spray path <= 2 s), and the path's figures.

Sheets of 2.0 x 1.25 m (the paper's 2.5 m^2 sample), planar and double-curved, 1.45 m in front of the
robot in the default cell (collision model with the cell's boxes, the nozzle and the camera). Times
are the median of three warm runs on one process (wall, and the process's CPU time, which the machine's
load moves less); the first (cold) run's time includes imports.
"""

from __future__ import annotations

import functools
import statistics
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np

T = TypeVar("T")
CPU_S: dict[str, float] = {}  # the process's CPU seconds of the last _time call per label (load-light)


def _time(function: Callable[[], T], repeats: int = 3, label: str = "") -> tuple[float, T]:
    """(median wall s over repeats runs, the last run's result); the median CPU s goes to CPU_S[label]."""
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    times, cpu = [], []
    for _ in range(repeats):
        started, started_cpu = time.perf_counter(), time.process_time()
        result = function()
        times.append(time.perf_counter() - started)
        cpu.append(time.process_time() - started_cpu)
    CPU_S[label] = statistics.median(cpu)
    return statistics.median(times), result


def main() -> None:
    from cellctl import kinematics
    from cellctl.config import load_config
    from cellctl.planning.collision import CollisionModel
    from cellctl.planning.coverage import path_geometry, spray_coverage
    from cellctl.planning.spray_path import plan_spray_path
    from cellctl.planning.surfaces import sheet_surface
    from cellctl.planning.views import plan_refined_views

    started = time.perf_counter()
    config = load_config()
    model = CollisionModel.from_config(config)
    camera_in_tcp = config.cameras[0].nominal_camera_in_tcp.matrix
    cold_surface = sheet_surface((2.0, 1.25), centre_m=(1.45, 0.0, 1.1))
    plan_refined_views(cold_surface, camera_in_tcp, model=model)
    plan_spray_path(cold_surface, config.spray, model)
    print(f"   cold start (imports, first views + spray path): {time.perf_counter() - started:.2f} s")

    for name, curvature in (("planar", (0.0, 0.0)), ("double-curved k=(0.5, 0.3) 1/m", (0.5, 0.3))):
        surface = sheet_surface((2.0, 1.25), centre_m=(1.45, 0.0, 1.1), curvature_1_m=curvature)
        views_s, plan = _time(functools.partial(plan_refined_views, surface, camera_in_tcp, model=model), label="views")
        spray_s, path = _time(functools.partial(plan_spray_path, surface, config.spray, model), label="spray")
        coverage_s, coverage = _time(
            functools.partial(spray_coverage, surface, path, config.spray), repeats=1, label="coverage"
        )
        geometry = path_geometry(surface, path)
        checked = model.with_surface(surface)
        joints = np.array([p.joints for p in path.poses])
        motion = checked.check_path(joints).min()
        total = views_s + spray_s
        print(f"   {name}, {surface.area_m2:.2f} m^2:")
        print(
            f"     views {views_s:.2f} s + spray path {spray_s:.2f} s = {total:.2f} s "
            f"(budget 2 s: {'ok' if total <= 2.0 else 'OVER'}); coverage model {coverage_s:.2f} s"
        )
        print(
            f"     CPU (this process): views {CPU_S['views']:.2f} s + spray path {CPU_S['spray']:.2f} s, "
            f"coverage model {CPU_S['coverage']:.2f} s"
        )
        print(
            f"     {len(plan.views)} views ({plan.grid[0]} x {plan.grid[1]}), {len(plan.rejected)} rejected, "
            f"scan {plan.scan_time_s:.0f} s at {0.5:.0%} joint speed"
        )
        print(
            f"     {len(path.poses)} poses, {path.n_passes} passes {path.pass_spacing_m * 1000:.0f} mm apart, "
            f"spraying {path.spray_length_m:.1f} m in {path.duration_s / 60:.1f} min, "
            f"{len(path.unsprayable)} parts left out"
        )
        print(
            f"     covered {coverage.covered_fraction * 100:.2f} % within +-20 %, CV {coverage.cv * 100:.2f} %, "
            f"standoff error <= {geometry['standoff_error_max_m'] * 1000:.2f} mm, "
            f"normal angle <= {geometry['normal_angle_max_deg']:.2f} deg, "
            f"clearance >= {path.min_clearance_m * 1000:.0f} mm (motions {motion * 1000:.0f} mm)"
        )
        wrist = np.degrees(np.abs(joints[:, 4])).min()
        print(f"     joint 5 stays {wrist:.0f} deg or more from the wrist singularity")
    rng = np.random.default_rng(0)
    low, high = kinematics.JOINT_LIMITS_RAD[:, 0], kinematics.JOINT_LIMITS_RAD[:, 1]
    poses = kinematics.fk(rng.uniform(low, high, (10000, 6)))
    ik_s, _ = _time(lambda: kinematics.ik_batch(poses), label="ik")
    clearance_s, _ = _time(lambda: model.clearance_batch(rng.uniform(low, high, (2000, 6))), label="clearance")
    print(
        f"   IK: 10000 poses x 8 branches in {ik_s * 1000:.0f} ms ({ik_s / 10000 * 1e6:.1f} us a pose; "
        f"CPU {CPU_S['ik'] * 1000:.0f} ms)"
    )
    print(
        f"   clearance: 2000 configurations in {clearance_s * 1000:.0f} ms ({clearance_s / 2000 * 1e6:.0f} us each; "
        f"CPU {CPU_S['clearance'] * 1000:.0f} ms)"
    )


if __name__ == "__main__":
    main()
