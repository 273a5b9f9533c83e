"""Grid point extraction: CPU time per 640x480 frame on one core (both methods; time.process_time,
which counts every thread's time, with OpenCV on one thread), the robust method's time per stage,
then the accuracy study of bench/accuracy_extract.py (the paper's Fig. 9/10 experiment in the
simulator).

    .venv/bin/python -m bench extract          # all of it
    .venv/bin/python -m bench.bench_extract --speed [--rounds N]   # the timings only
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

REPEATS = 15
VIEWS = ((0.7, 0.0), (1.0, 25.0), (0.5, 45.0), (1.4, 10.0))  # distance m, angle deg


# the robust method's stages (module, function, depth of nesting) as extract_robust calls them
STAGES = (
    ("robust", "mesh_in_view", 0),
    ("robust", "bar_evidence", 1),
    ("robust", "bar_directions", 1),
    ("robust", "crossing_candidates_in", 0),
    ("robust", "directional_responses", 1),
    ("robust", "perspective_ratio", 0),
    ("robust", "fit_crossings", 0),
    ("crossings", "refine_crossings", 1),
    ("robust", "seen_crossings", 0),
    ("robust", "local_background", 1),
    ("robust", "frame_phasor_parts", 1),
    ("robust", "halo_reduced", 1),
    ("robust", "front_depth", 1),
    ("depth", "bar_line_depth", 2),
    ("depth", "unmixed_depth", 2),
    ("robust", "grid_in_space", 0),
)


def bench_views() -> tuple[Any, list[Any]]:
    """The camera model and the simulated views timed (VIEWS, one noise seed each)."""
    from bench.accuracy_extract import paper_scene, render_view
    from drivers.sim.optics import helios_camera_model

    camera = helios_camera_model()
    scene = paper_scene()
    return camera, [render_view(scene, camera, d, a, seed=7 + i) for i, (d, a) in enumerate(VIEWS)]


@contextmanager
def stage_clock() -> Iterator[dict[str, float]]:
    """While open, CPU seconds spent in each of STAGES accumulate in the dict it yields (the functions
    are wrapped where extract_robust and its helpers look them up, and restored on exit)."""
    from cellctl.perception import crossings, depth, robust

    modules = {"robust": robust, "crossings": crossings, "depth": depth}
    spent: dict[str, float] = defaultdict(float)
    restore = []
    for module_name, name, _ in STAGES:
        module = modules[module_name]
        original = getattr(module, name, None)
        if original is None:  # a stage this version does not have
            continue

        def clocked(*args: Any, _f: Callable[..., Any] = original, _n: str = name, **kwargs: Any) -> Any:
            started = time.process_time()
            try:
                return _f(*args, **kwargs)
            finally:
                spent[_n] += time.process_time() - started

        for holder in modules.values():
            if getattr(holder, name, None) is original:
                restore.append((holder, name, original))
                setattr(holder, name, clocked)
    try:
        yield spent
    finally:
        for holder, name, original in reversed(restore):
            setattr(holder, name, original)


def time_stages(rounds: int = 10, log: Callable[[str], None] = print) -> dict[str, float]:
    """The robust method's CPU milliseconds per frame and stage: the least over rounds (each round
    extracts every view once) of the mean over the views, and the median."""
    import cv2

    from bench.accuracy_extract import simulated_stray_share
    from cellctl.perception import extract_grid_points

    cv2.setNumThreads(1)
    camera, views = bench_views()
    stray = simulated_stray_share()

    def one_round() -> None:
        for view in views:
            extract_grid_points(view.depth_m, camera, 0.05, "robust", 0.004, view.intensity, stray_share=stray)

    one_round()  # caches (ray grids, lens tables) filled
    per_round: dict[str, list[float]] = defaultdict(list)
    for _ in range(rounds):
        with stage_clock() as spent:
            started = time.process_time()
            one_round()
            per_round["total"].append((time.process_time() - started) / len(views))
        for _, name, _ in STAGES:
            if name in spent:
                per_round[name].append(spent[name] / len(views))
    best = {name: 1000 * min(values) for name, values in per_round.items()}
    log(f"   robust per stage, CPU ms per frame (least of {rounds} rounds over {len(views)} views / median):")
    log(f"     {'whole extraction':28s} {best['total']:6.2f} / {1000 * np.median(per_round['total']):6.2f}")
    for _, name, depth in STAGES:
        if name in per_round:
            label = "  " * depth + name
            log(f"     {label:28s} {best[name]:6.2f} / {1000 * np.median(per_round[name]):6.2f}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    log(f"   (the stages' clocks add about 1 us per call; load average {load:.1f} on {os.cpu_count()} cores)")
    return best


def time_methods(log: Callable[[str], None] = print) -> dict[str, float]:
    """Median milliseconds per frame per method over a few simulated views, one thread."""
    import cv2

    from bench.accuracy_extract import simulated_stray_share
    from cellctl.perception import extract_grid_points

    cv2.setNumThreads(1)
    camera, views = bench_views()
    medians = {}
    for method in ("robust", "paper"):
        cpu, wall, best = [], [], []
        stray = simulated_stray_share() if method == "robust" else 0.0
        for view in views:
            extract_grid_points(view.depth_m, camera, 0.05, method, 0.004, view.intensity, stray_share=stray)
            view_cpu = []
            for _ in range(REPEATS if method == "robust" else 3):
                started, started_cpu = time.perf_counter(), time.process_time()
                extract_grid_points(view.depth_m, camera, 0.05, method, 0.004, view.intensity, stray_share=stray)
                view_cpu.append(time.process_time() - started_cpu)
                wall.append(time.perf_counter() - started)
            cpu += view_cpu
            best.append(min(view_cpu))
        medians[method] = 1000 * float(np.median(cpu))
        # on a shared machine the least CPU time of each view's runs is the steadiest figure
        log(
            f"   {method:6s}: median {medians[method]:6.1f} ms CPU per 640x480 frame, one thread, "
            f"best {1000 * np.mean(best):.1f} (mean over the views of each one's least; wall median "
            f"{1000 * np.median(wall):.1f} ms; {len(cpu)} runs over {len(views)} views)"
        )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    log(
        f"   budget (DESIGN.md): robust <= 20 ms per frame (issue 17: 10 ms); "
        f"load average {load:.1f} on {os.cpu_count()} cores"
    )
    return medians


def time_distance_error(log: Callable[[str], None] = print) -> float:
    """CPU milliseconds per frame (least over the views' runs, mean over the views) that the camera's
    measured distance error adds: a calibrated cell's captures carry camera.json "distance_error"
    (cellctl optics, the calibrate step), which extract_grid_points takes off every pixel
    (depth.corrected_depth) before either method runs; the views above are timed without one. The
    table: 0.05 m rows over 0.4-1.6 m, as the calibrate step measures them."""
    import dataclasses

    import cv2

    from cellctl.perception.depth import corrected_depth

    cv2.setNumThreads(1)
    camera, views = bench_views()
    rows = np.arange(0.4, 1.6001, 0.05)
    table = tuple((float(r), 0.001 * math.sin(7.0 * r), 0.0002) for r in rows)
    measured = dataclasses.replace(camera, distance_error=table)
    best = []
    for view in views:
        depth = np.asarray(view.depth_m, np.float32)
        corrected_depth(depth, measured)
        runs = []
        for _ in range(REPEATS):
            started = time.process_time()
            corrected_depth(depth, measured)
            runs.append(time.process_time() - started)
        best.append(min(runs))
    added = 1000 * float(np.mean(best))
    log(
        f"   measured distance error (camera.json distance_error, {len(rows)} rows): corrected_depth adds "
        f"{added:.1f} ms CPU per frame (best) to either method"
    )
    return added


def main(argv: list[str] | None = None) -> None:
    from bench import accuracy_extract

    parser = argparse.ArgumentParser(prog="python -m bench.bench_extract", description=__doc__.split("\n\n")[0])
    parser.add_argument("--speed", action="store_true", help="the timings only, not the accuracy study")
    parser.add_argument("--rounds", type=int, default=10, help="rounds of the per-stage timing (default 10)")
    args = parser.parse_args([] if argv is None else argv)
    time_methods()
    time_distance_error()
    time_stages(max(1, args.rounds))
    if args.speed:
        return
    started = time.perf_counter()
    rows = accuracy_extract.run(log=lambda line: None)  # the full 6 x 6 grid of distances and angles
    print(accuracy_extract.summary(rows))
    print(accuracy_extract.verdict(rows))
    views = len({(row["distance_m"], row["angle_deg"]) for row in rows})
    print(
        f"   accuracy study: {views} simulated views in {time.perf_counter() - started:.0f} s; "
        "table and plot: python -m bench.accuracy_extract --out docs"
    )


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
