"""The cell cycle: whole-method compute for the 2.5 m² demo mesh, daemon memory, Hold/Stop reaction.

1. `cellctl demo` once (twins, daemon, PLC client): its session, compute_s and cycle_s (the camera
   twin renders on the same cores while the daemon computes, so its compute_s is pessimistic).
2. The whole method re-timed offline on that session, in one process, without robot motion:
   extraction of every capture, coarse reconstruction, refined view planning, refined fusion and
   surface, spray path (budget: <= 10 s).
3. `cellctl run` on the simulated cell: resident memory idle, during a cycle and after it (budgets
   400 MB idle, 2 GB in a cycle).
4. Hold and Stop while the robot twin moves in real time: from the PLC's write of the command to the
   state register showing Held / Stopped with the robot standing (budget: <= 0.5 s).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from bench.processes import free_port, proc_status

if TYPE_CHECKING:
    from cellctl.formats import Capture, Surface
    from cellctl.perception.common import GridPoints
    from cellctl.reconstruction import ReconstructionResult
    from cellctl.reconstruction.session import Extractor


def _rss_mb(pid: int) -> float:
    return proc_status(pid, "VmRSS") / 1024


def _surface(result: ReconstructionResult) -> Surface:
    """The surface a step's reconstruction wrote."""
    from cellctl.formats import read_surface

    if result.surface is None:
        raise RuntimeError(f"the {result.step} reconstruction wrote no surface")
    return read_surface(result.surface)


def method_offline(session: Path) -> dict[str, float]:
    """Each method stage on the session's captures, timed (no robot, no camera)."""
    from cellctl.cell.replay import session_config
    from cellctl.formats import read_camera_in_tcp, read_capture
    from cellctl.perception import extract_grid_points
    from cellctl.planning.collision import CollisionModel
    from cellctl.planning.spray_path import plan_spray_path
    from cellctl.planning.views import plan_refined_views
    from cellctl.reconstruction import reconstruct_session
    from cellctl.reconstruction.session import capture_grid

    config = session_config(session)
    mesh = config.mesh
    captures = {step: sorted((session / "captures" / step).iterdir()) for step in ("coarse", "refined")}
    loaded = {step: [read_capture(p) for p in paths] for step, paths in captures.items()}
    cache: dict[tuple[str, str], NDArray[np.float64]] = {}
    timings: dict[str, float] = {}
    started = time.perf_counter()
    for step, items in loaded.items():
        for capture in items:
            grid = extract_grid_points(
                capture.depth_m, capture.camera, mesh.pitch_m, "robust", mesh.bar_diameter_m, capture.intensity
            )  # as the daemon does: with the intensity image, so the capture's stray light share applies
            cache[(step, capture.name)] = np.asarray(grid.points_m).reshape(-1, 3)
    timings["extract"] = time.perf_counter() - started
    fallback = partial(capture_grid, bar_diameter_m=mesh.bar_diameter_m)

    def extractor(step: str) -> Extractor:
        def extract(capture: Capture, pitch: float | None) -> NDArray[np.float64] | GridPoints:
            key = (step, capture.name)  # the cached points; extracted again only when not cached
            return cache[key] if key in cache else fallback(capture, pitch)

        return extract

    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch)
        os.symlink(session / "calibration", work / "calibration")
        os.symlink(session / "captures", work / "captures")
        started = time.perf_counter()
        coarse = reconstruct_session(
            work, mesh.pitch_m, "coarse", extractor("coarse"), bar_diameter_m=mesh.bar_diameter_m
        )
        timings["coarse_surface"] = time.perf_counter() - started
        model = CollisionModel.from_config(config)
        camera_in_tcp = read_camera_in_tcp(session / "calibration" / "cam0.json")
        started = time.perf_counter()
        plan = plan_refined_views(_surface(coarse), camera_in_tcp, model=model)
        timings["refined_views"] = time.perf_counter() - started
        started = time.perf_counter()
        fused = reconstruct_session(
            work, mesh.pitch_m, "refined", extractor("refined"), bar_diameter_m=mesh.bar_diameter_m
        )
        timings["fusion_surface_area"] = time.perf_counter() - started
        started = time.perf_counter()
        path = plan_spray_path(_surface(fused), config.spray, model)
        timings["spray_path"] = time.perf_counter() - started
    timings["total"] = sum(timings.values())
    timings["_captures"] = sum(len(v) for v in loaded.values())
    timings["_views_planned"] = len(plan.views)
    timings["_spray_poses"] = len(path.poses)
    return timings


def daemon_memory_mb() -> dict[str, float]:
    """`cellctl run` on the simulated cell (default config): resident memory idle after start-up, at
    most during a scan-and-plan cycle of the default mesh, and idle again after it."""
    from cellctl.cell.packml import Command, State
    from cellctl.cell.plc_client import PlcClient
    from cellctl.errors import PlcError

    port = free_port()
    from bench import SIM_CALIBRATION
    from cellctl.cell.demo import install_calibration

    with tempfile.TemporaryDirectory() as sessions:
        install_calibration(SIM_CALIBRATION, Path(sessions) / "calibration")
        args = [
            sys.executable,
            "-m",
            "cellctl.cli",
            "run",
            "--set",
            f"plc.port={port}",
            "--set",
            f"sessions.dir={sessions}",
        ]
        process = subprocess.Popen(args, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 600
            while True:
                try:
                    client = PlcClient("127.0.0.1", port)
                    break
                except PlcError:
                    if time.monotonic() > deadline or process.poll() is not None:
                        raise
                    time.sleep(0.5)
            time.sleep(2.0)
            figures = {"idle": _rss_mb(process.pid)}
            client.keep_heartbeat(0.3)
            client.command(Command.RESET)
            client.wait_state(State.IDLE, 60)
            client.select_recipe(1)
            client.command(Command.START)
            peak = 0.0
            while client.state() not in (State.COMPLETE, State.ABORTED):
                peak = max(peak, _rss_mb(process.pid))
                time.sleep(0.2)
            figures["cycle_peak"] = peak
            time.sleep(2.0)
            figures["idle_after_cycle"] = _rss_mb(process.pid)
            client.close()
            return figures
        finally:
            process.send_signal(signal.SIGTERM)
            process.wait(30)


def reaction_times(out: Path, repeats: int = 5) -> dict[str, list[float]]:
    from bench import SIM_CALIBRATION
    from cellctl.cell.demo import running_cell
    from cellctl.cell.packml import Command, State

    hold, stop = [], []
    with running_cell(out, overrides=("sim.time_scale=1.0",), calibration=SIM_CALIBRATION) as running:
        controller, client = running.cell.robot_twin.controller, running.client
        running.start_recipe(1)

        def react(command: Command, state: State) -> float:
            deadline = time.monotonic() + 120
            while not controller.moving and time.monotonic() < deadline:
                time.sleep(0.002)
            time.sleep(0.05)  # well into the move
            sent = time.perf_counter()
            client.command(command)
            while client.state() != state or controller.moving:
                time.sleep(0.002)
            return time.perf_counter() - sent

        for _ in range(repeats):
            hold.append(react(Command.HOLD, State.HELD))
            client.command(Command.UNHOLD)
            client.wait_state(State.EXECUTE, 5)
        stop.append(react(Command.STOP, State.STOPPED))
    return {"hold_s": hold, "stop_s": stop}


def main() -> None:
    from cellctl.cell.demo import print_summary, run_demo

    with tempfile.TemporaryDirectory() as folder:
        scratch = Path(folder)
        started = time.perf_counter()
        summary = run_demo(scratch / "demo")
        print(f"demo cycle: wall {time.perf_counter() - started:.0f} s")
        print_summary(summary)
        offline = method_offline(Path(summary["session"]))
        stages = ", ".join(f"{k} {v:.2f} s" for k, v in offline.items() if not k.startswith("_") and k != "total")
        print(
            f"whole method, 2.5 m² mesh, {offline['_captures']} captures, offline in one process: "
            f"{offline['total']:.2f} s (budget 10 s): {stages}"
        )
        memory = daemon_memory_mb()
        print(
            f"`cellctl run` (simulated cell) resident memory: idle {memory['idle']:.0f} MB, "
            f"during a cycle at most {memory['cycle_peak']:.0f} MB, idle after it {memory['idle_after_cycle']:.0f} MB "
            "(budgets 400 MB idle, 2 GB in a cycle)"
        )
        times = reaction_times(scratch / "react")
        print(
            f"Hold reaction (PLC write -> Held, robot standing): median {1000 * np.median(times['hold_s']):.0f} ms, "
            f"max {1000 * max(times['hold_s']):.0f} ms over {len(times['hold_s'])}; "
            f"Stop: {1000 * times['stop_s'][0]:.0f} ms (budget 500 ms)"
        )


if __name__ == "__main__":
    main()
