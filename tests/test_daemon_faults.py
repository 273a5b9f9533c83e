"""Faults on the simulated cell, through the real drivers and twins: each leaves the cell safe
(the robot standing, a clear alarm) and loses no data (captures written so far read back whole).

The robot twin runs at a fifth of real time here, so that moves last long enough to be interrupted.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from harness import wait_until

from bench.processes import free_port
from cellctl.cell.daemon import Alarm
from cellctl.cell.demo import install_calibration, running_cell
from cellctl.cell.packml import Command, State
from cellctl.cell.session import read_session
from cellctl.config import PROJECT_DIR
from cellctl.formats import read_capture

pytestmark = pytest.mark.slow

SMALL_MESH = "mesh_curved"  # 1.2 x 0.8 m: fewer refined views than the demo's 2.5 m² mesh
SLOW_ROBOT = ("sim.time_scale=0.2", "cameras.0.timeout_s=1.0", "plc.heartbeat_timeout_s=1.0")


def captures_of(folder: Path) -> list[Path]:
    return sorted(p for p in (folder / "captures").glob("*/*") if p.is_dir() and not p.name.startswith("."))


def assert_captures_intact(folder: Path) -> int:
    captures = captures_of(folder)
    for capture in captures:
        assert read_capture(capture).pose is not None  # every capture whole, with its pose
    return len(captures)


def session_folder(running) -> Path:
    return running.daemon.store.sessions()[-1]


def captured(running) -> int:
    """Captures of the running session so far (0 before it exists)."""
    sessions = running.daemon.store.sessions()
    return len(captures_of(sessions[-1])) if sessions else 0


def test_camera_lost_mid_scan_aborts_with_the_camera_alarm_and_keeps_the_captures(tmp_path, sim_calibration):
    with running_cell(tmp_path, overrides=SLOW_ROBOT, scene=SMALL_MESH, calibration=sim_calibration) as running:
        running.start_recipe(1)
        wait_until(lambda: captured(running) >= 3, 30, what="three captures")
        running.cell.camera_twins["cam0"].kill()  # the cable is pulled
        running.client.wait_state(State.ABORTED, 60)
        assert running.client.inputs()[3] == Alarm.CAMERA
        assert not running.cell.robot_twin.controller.moving
        folder = session_folder(running)
        record = read_session(folder)
        assert record["status"] == "aborted" and "cam0" in record["reason"]
        assert assert_captures_intact(folder) >= 3


def test_robot_socket_drop_mid_move_aborts_with_the_robot_alarm(tmp_path, sim_calibration):
    with running_cell(tmp_path, overrides=SLOW_ROBOT, scene=SMALL_MESH, calibration=sim_calibration) as running:
        running.start_recipe(1)
        wait_until(lambda: captured(running) >= 2, 30, what="two captures")
        running.cell.robot_twin.faults.drop_during_move = True
        running.client.wait_state(State.ABORTED, 30)
        assert running.client.inputs()[3] == Alarm.ROBOT
        assert not running.cell.robot_twin.controller.moving  # the controller stops when its client goes
        record = read_session(session_folder(running))
        assert record["status"] == "aborted" and record["alarms"][0]["code"] == Alarm.ROBOT
        assert assert_captures_intact(session_folder(running)) >= 2


def test_hold_abort_and_heartbeat_loss_mid_move_leave_the_robot_standing(tmp_path, sim_calibration):
    with running_cell(tmp_path, overrides=SLOW_ROBOT, scene=SMALL_MESH, calibration=sim_calibration) as running:
        controller, client = running.cell.robot_twin.controller, running.client
        running.start_recipe(1)
        wait_until(lambda: captured(running) >= 1 and controller.moving, 30, what="a move")
        client.command(Command.HOLD)
        client.wait_state(State.HELD, 5)
        assert not controller.moving
        held = captured(running)
        time.sleep(1.0)
        assert captured(running) == held and not controller.moving
        client.command(Command.UNHOLD)
        wait_until(lambda: captured(running) > held, 30, what="the scan to go on")

        wait_until(lambda: controller.moving, 30, what="a move")
        client.stop_heartbeat()  # the PLC goes quiet
        client.wait_state(State.SUSPENDED, 10)
        assert client.inputs()[3] == Alarm.HEARTBEAT and not controller.moving
        client.keep_heartbeat(0.2)
        client.command(Command.UNSUSPEND)
        client.wait_state(State.EXECUTE, 5)

        wait_until(lambda: controller.moving, 30, what="a move")
        client.command(Command.ABORT)
        client.wait_state(State.ABORTED, 5)
        assert not controller.moving
        record = read_session(session_folder(running))
        assert record["status"] == "aborted"
        states = [s["state"] for s in record["states"]]
        for state in ("Held", "Unholding", "Suspended", "Unsuspending", "Aborting", "Aborted"):
            assert state in states
        assert assert_captures_intact(session_folder(running)) > held
        client.command(Command.CLEAR)
        client.wait_state(State.STOPPED, 5)


def test_stop_during_fusion_stops_the_cell_and_keeps_the_captures(tmp_path, monkeypatch, sim_calibration):
    import cellctl.reconstruction as reconstruction

    # Fusion takes tens of milliseconds now (the scan's points are reused): keep it computing until
    # Stop has been sent, so that the Stop lands inside it and not after it.
    real_reconstruct = reconstruction.reconstruct_session
    in_fusion, release = threading.Event(), threading.Event()

    def fusion_held_open(session_dir, *args, step=None, **kwargs):
        if step == "refined":
            in_fusion.set()
            release.wait(60)
        return real_reconstruct(session_dir, *args, step=step, **kwargs)

    monkeypatch.setattr(reconstruction, "reconstruct_session", fusion_held_open)
    with running_cell(tmp_path, scene=SMALL_MESH, calibration=sim_calibration) as running:
        try:
            running.start_recipe(1)
            fusion_step = 1 + [s.action for s in running.daemon.recipes[1].steps].index("fusion")
            wait_until(in_fusion.is_set, timeout_s=240, what="the fusion step")
            wait_until(lambda: running.client.inputs()[1] == fusion_step, timeout_s=5, what="the fusion step register")
            running.client.command(Command.STOP)
            running.client.wait_state(State.STOPPED, 5)  # while the fusion is still computing
            assert not running.cell.robot_twin.controller.moving
        finally:
            release.set()
        folder = session_folder(running)
        record = read_session(folder)
        assert record["status"] == "stopped"
        assert record["steps"][fusion_step - 1]["action"] == "fusion"
        assert assert_captures_intact(folder) >= 16 + record["results"]["refined_views"]
        time.sleep(0.5)  # the abandoned fusion finishes in the background and is thrown away
        assert not (folder / "spray_path.json").exists()  # nothing after the stop


def test_daemon_killed_mid_scan_restarts_stopped_with_the_robot_idle_and_the_session_interrupted(
    tmp_path, sim_calibration
):
    """`cellctl run` in a process of its own against the twins; SIGKILL mid-move; start it again."""
    from cellctl.cell.plc_client import PlcClient
    from cellctl.cell.simcell import SimulatedCell
    from cellctl.config import load_config
    from cellctl.formats import write_pose_set
    from cellctl.planning.views import make_coarse_pose_set

    poses = write_pose_set(
        tmp_path / "coarse.yaml", make_coarse_pose_set(load_config().cameras[0].nominal_camera_in_tcp.matrix)
    )
    cell = SimulatedCell(load_config(None, ["sim.time_scale=0.5"]))  # the camera renders its default view
    daemons: list[subprocess.Popen] = []  # every `cellctl run` started, killed in the end whatever failed
    try:
        overrides = cell.start()
        install_calibration(sim_calibration, tmp_path / "sessions" / "calibration")  # as recipe 3 left it
        port = free_port()
        args = [sys.executable, "-m", "cellctl.cli", "run", "--set", f"sessions.dir={tmp_path / 'sessions'}"]
        real = ["robot.driver=abb", "cameras.0.driver=aravis"]  # the real drivers, pointed at the twins
        for item in [*overrides, *real, f"plc.port={port}", f"scan.coarse_poses={poses}", "plc.heartbeat_timeout_s=30"]:
            args += ["--set", item]
        env = {**os.environ, "PYTHONPATH": str(PROJECT_DIR)}

        def start_daemon() -> tuple[subprocess.Popen, PlcClient]:
            process = subprocess.Popen(args, env=env, stderr=subprocess.DEVNULL, start_new_session=True)
            daemons.append(process)
            deadline = time.monotonic() + 60
            while True:
                try:
                    return process, PlcClient("127.0.0.1", port)
                except Exception:
                    if time.monotonic() > deadline or process.poll() is not None:
                        process.kill()
                        raise
                    time.sleep(0.2)

        process, client = start_daemon()
        client.keep_heartbeat(0.2)
        client.command(Command.RESET)
        client.wait_state(State.IDLE, 30)
        client.select_recipe(1)
        client.command(Command.START)
        sessions = tmp_path / "sessions"
        wait_until(lambda: len(list(sessions.glob("0001-*/captures/coarse/*"))) >= 2, 60, "two captures")
        wait_until(lambda: cell.robot_twin.controller.moving, 30, "a move")
        os.killpg(process.pid, signal.SIGKILL)  # no goodbye: no Stop, no session end
        process.wait(10)
        client.close()
        wait_until(lambda: not cell.robot_twin.controller.moving, 5, "the robot to stop when its client died")
        (folder,) = sessions.glob("0001-*")
        assert read_session(folder)["status"] == "running"  # as the dead daemon left it

        process, client = start_daemon()
        try:
            wait_until(lambda: client.inputs()[0] == State.STOPPED, 30, "the restarted daemon's state")
            assert client.inputs()[3] == Alarm.INTERRUPTED
            assert not cell.robot_twin.controller.moving
            record = read_session(folder)
            assert record["status"] == "interrupted"
            assert [s["state"] for s in record["states"]][-1] == "Execute"
            assert assert_captures_intact(folder) >= 2
        finally:
            client.close()
            process.send_signal(signal.SIGTERM)
            assert process.wait(30) == 0
    finally:
        for daemon in daemons:
            if daemon.poll() is None:
                os.killpg(daemon.pid, signal.SIGKILL)
                daemon.wait(10)
        cell.close()


def test_an_invalid_config_at_start_up_is_one_clear_line_and_nothing_starts(tmp_path):
    config = tmp_path / "cell.yaml"
    config.write_text((PROJECT_DIR / "config" / "cell.yaml").read_text().replace("port: 5020", "port: fifty"))
    result = subprocess.run(
        [sys.executable, "-m", "cellctl.cli", "run", "--config", str(config), "--set", f"sessions.dir={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(PROJECT_DIR)},
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert lines[0] == f"cellctl run: {config}: plc.port must be an integer, got 'fifty'"
    assert list(tmp_path.iterdir()) == [config]  # no session store, nothing served
