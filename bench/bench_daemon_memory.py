"""Daemon memory over Start/Stop cycles: `cellctl run` on the simulated cell, driven by a PLC client.

Each cycle: Reset, Start recipe 1 (scan-and-plan), 1 s of Execute (coarse view planning, the first
captures and their recording), Stop. Prints resident memory and thread count after cycles, and the
growth per cycle over the cycles after the first few (the first ones fill caches: imports, Open3D, the
camera driver's buffers). Budget: 400 MB resident (README); growth per cycle ~0.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.processes import free_port, proc_status

CYCLES = 30
WARM_UP = 5  # growth is measured from this cycle on
EXECUTE_S = 1.0


def cycles(count: int = CYCLES, execute_s: float = EXECUTE_S) -> list[tuple[float, int]]:
    """(resident MB, threads) after each Start/Stop cycle of a fresh `cellctl run`."""
    from cellctl.cell.packml import Command, State
    from cellctl.cell.plc_client import PlcClient

    port = free_port()
    from bench import SIM_CALIBRATION
    from cellctl.cell.demo import install_calibration

    with tempfile.TemporaryDirectory() as scratch:
        install_calibration(SIM_CALIBRATION, Path(scratch) / "sessions" / "calibration")  # scans need one
        args = [sys.executable, "-m", "cellctl.cli", "run", "--set", f"sessions.dir={scratch}/sessions"]
        args += ["--set", f"plc.port={port}", "--set", "plc.heartbeat_timeout_s=30"]
        project = Path(__file__).resolve().parents[1]
        process = subprocess.Popen(
            args, cwd=project, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        try:
            deadline = time.monotonic() + 180
            while True:
                try:
                    client = PlcClient("127.0.0.1", port)
                    if client.state() == State.STOPPED:
                        break
                    client.close()
                except Exception:  # not serving yet
                    if time.monotonic() > deadline or process.poll() is not None:
                        raise
                time.sleep(0.5)
            client.keep_heartbeat(0.2)
            client.select_recipe(1)
            figures = []
            for _ in range(count):
                client.command(Command.RESET)
                client.wait_state(State.IDLE, 60)
                client.command(Command.START)
                client.wait_state(State.EXECUTE, 60)
                time.sleep(execute_s)
                client.command(Command.STOP)
                client.wait_state(State.STOPPED, 60)
                time.sleep(0.5)  # the session's recording closes once its worker is gone
                figures.append((proc_status(process.pid, "VmRSS") / 1024, int(proc_status(process.pid, "Threads"))))
            client.close()
            return figures
        finally:
            os.killpg(process.pid, signal.SIGTERM)
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait(10)


def main() -> None:
    figures = cycles()
    shown = [0, WARM_UP - 1, *range(9, len(figures), 10)]
    for index in sorted(set(shown) | {len(figures) - 1}):
        rss, threads = figures[index]
        print(f"after cycle {index + 1:3d}: {rss:6.1f} MB resident, {threads} threads")
    first, last = figures[WARM_UP - 1], figures[-1]
    per_cycle = (last[0] - first[0]) / (len(figures) - WARM_UP)
    print(
        f"Start/Stop cycles {WARM_UP}..{len(figures)}: {per_cycle:+.2f} MB and "
        f"{(last[1] - first[1]) / (len(figures) - WARM_UP):+.2f} threads per cycle (budget: 400 MB resident)"
    )
