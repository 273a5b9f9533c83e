"""`cellctl run` on the simulated cell stops when its whole process group is signalled.

systemd's default KillMode (control-group) sends SIGTERM to every process of the service, and Ctrl-C
sends SIGINT to the terminal's process group: the daemon and its camera twin child both get it. The
daemon must still end its loop, stop the robot, close the devices and the twins, and exit 0.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.processes import free_port
from cellctl.cell.packml import State
from cellctl.config import PROJECT_DIR

EXIT_WAIT_S = 60.0  # a bound on the wait (a hang fails the test), not a figure


def children(pid: int) -> set[int]:
    found = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.add(int(entry))
    return found


def running(pid: int) -> bool:
    """The process exists and is not a zombie (an ended child its new parent has not reaped yet)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_the_process_group_ends_the_daemon_and_its_twins(tmp_path, signum):
    from cellctl.cell.plc_client import PlcClient

    port = free_port()
    args = [sys.executable, "-m", "cellctl.cli", "run", "--set", f"sessions.dir={tmp_path / 'sessions'}"]
    args += ["--set", f"plc.port={port}"]
    env = {**os.environ, "PYTHONPATH": str(PROJECT_DIR)}
    process = subprocess.Popen(args, env=env, start_new_session=True, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180  # the camera twin may queue for another test's address
        while True:
            try:
                client = PlcClient("127.0.0.1", port, timeout_s=1.0)
                state = client.state()
                client.close()
                if state == State.STOPPED:  # start-up done: the signal handlers are in place
                    break
            except Exception:
                if process.poll() is not None:
                    pytest.fail(f"cellctl run ended while starting: {process.communicate()[1][-2000:]}")
            assert time.monotonic() < deadline, "cellctl run did not start"
            time.sleep(0.3)
        twins = children(process.pid)
        assert twins, "the simulated cell runs its camera twin in a child process"  # and a resource tracker
        os.killpg(process.pid, signum)
        try:
            code = process.wait(EXIT_WAIT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"cellctl run did not end within {EXIT_WAIT_S:g} s of {signal.Signals(signum).name}")
        stderr = process.stderr.read() if process.stderr else ""
        assert code == 0, stderr[-2000:]
        assert "Traceback" not in stderr
        deadline = time.monotonic() + 10  # the twin and multiprocessing's resource tracker end with it
        while [pid for pid in twins if running(pid)]:
            assert time.monotonic() < deadline, "a child of the daemon outlived it"
            time.sleep(0.1)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(10)
