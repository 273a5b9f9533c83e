"""The daemon's state machine driven over Modbus by a PLC client, with small fake steps and robot.

The PLC link is the real Modbus server on loopback; the robot is a small in-test arm whose moves
take time and end early when stopped (raising, as the ABB client does when a move is stopped),
so Hold, Stop, Abort and the heartbeat can be exercised mid-move. The recipes' real steps are tested
in test_demo*.py against the twins.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from harness import wait_until
from modbus_wire import WAIT_S, replies, write_register

from cellctl.cell.daemon import Alarm, Daemon, Devices
from cellctl.cell.packml import Command, State
from cellctl.cell.plc_client import PlcClient
from cellctl.cell.recipe import parse_recipe
from cellctl.cell.session import SessionStore, read_session
from cellctl.cell.steps import spray
from cellctl.config import PROJECT_DIR, load_config
from cellctl.errors import CameraError, RobotError
from cellctl.planning.spray_files import PATH_COLUMNS
from drivers.plc import registers
from drivers.plc.server import ModbusPlcServer


class SlowArm:
    """A robot whose moves take move_s and stop (raising) when stop() is called from another thread."""

    def __init__(self, move_s: float = 0.4) -> None:
        self.move_s = move_s
        self.pose = np.eye(4)
        self.moving = False
        self.stops = 0
        self.completed: list[float] = []  # x of every target reached
        self._stop = threading.Event()
        self.fail_on_x: float | None = None

    def move_linear(self, tcp_in_base, speed_mm_s, zone="fine"):
        self._stop.clear()
        self.moving = True
        try:
            if self.fail_on_x is not None and abs(tcp_in_base[0, 3] - self.fail_on_x) < 1e-9:
                raise RobotError("robot: socket closed by the controller during a move")
            if self._stop.wait(self.move_s):
                raise RobotError("robot: move stopped")
            self.pose = np.array(tcp_in_base, float)
            self.completed.append(float(tcp_in_base[0, 3]))
        finally:
            self.moving = False

    def move_joint(self, joints_rad, speed_mm_s, zone="fine"):
        self._stop.wait(0.01)

    def tcp_pose(self):
        return self.pose.copy()

    def joints(self):
        return np.zeros(6)

    def set_tool(self, tool_in_flange):
        pass

    def stop(self):
        self.stops += 1
        self._stop.set()
        deadline = time.monotonic() + 1
        while self.moving and time.monotonic() < deadline:
            time.sleep(0.001)

    def close(self):
        pass


def target(x: float) -> np.ndarray:
    pose = np.eye(4)
    pose[0, 3] = x
    return pose


def move_steps(ctx, params):
    """Five moves, each a checkpoint; progress reported after each."""
    for i in range(5):
        ctx.move_linear(target(0.1 * (i + 1)))
        ctx.checkpoint((i + 1) / 5)


def compute_step(ctx, params):
    """A computation that cannot be interrupted for `seconds`, then writes a result file."""
    time.sleep(ctx.data.get("compute_s", 0.05))
    ctx.checkpoint()
    (ctx.session.folder / "result.json").write_text("{}")
    ctx.session.set_results(grid_points=123, area_m2=2.5)


def failing_capture(ctx, params):
    raise CameraError("camera cam0: no frame within 3 s (timeout)")


FAKES = {"coarse_scan": move_steps, "fusion": compute_step, "refined_scan": failing_capture}

RECIPE = {
    "number": 1,
    "name": "test-scan",
    "steps": [{"action": "coarse_scan", "weight": 5}, {"action": "fusion"}],
}
FAILING = {"number": 2, "name": "test-fail", "steps": [{"action": "coarse_scan"}, {"action": "refined_scan"}]}


class Cell:
    """A daemon serving on a free port, its main loop in a thread, and a PLC client."""

    def __init__(self, tmp_path, arm: SlowArm, heartbeat_timeout_s: float = 3.0, data=None, recipes=()) -> None:
        self.config = load_config(
            None, [f"sessions.dir={tmp_path / 'sessions'}", f"plc.heartbeat_timeout_s={heartbeat_timeout_s}"]
        )
        self.server = ModbusPlcServer("tcp", host="127.0.0.1", port=0)
        self.store = SessionStore(tmp_path / "sessions")
        recipes = {r["number"]: parse_recipe(r, "test") for r in (RECIPE, FAILING, *recipes)}
        self.arm = arm
        self.connects = 0

        def connect() -> Devices:
            self.connects += 1
            return Devices(arm, {})

        self.daemon = Daemon(
            self.config,
            self.server,
            connect,
            recipes,
            self.store,
            step_functions={**FAKES, "spray": spray},
            period_s=0.02,
            prepare_session=lambda session, devices: dict(data or {}),
        )
        self.daemon.start_up()
        self.thread = threading.Thread(target=self.daemon.serve, daemon=True)
        self.thread.start()
        self.plc = PlcClient(*self.server.address)
        self.plc.keep_heartbeat(0.1)

    def start(self, recipe: int = 1) -> None:
        self.plc.command(Command.RESET)
        self.plc.wait_state(State.IDLE, 5)
        self.plc.select_recipe(recipe)
        self.plc.command(Command.START)

    def session(self) -> dict:
        (folder,) = self.store.sessions()
        return read_session(folder)

    def close(self) -> None:
        self.plc.close()
        self.daemon.request_stop()
        self.thread.join(10)
        self.server.close()


@pytest.fixture
def cell(tmp_path):
    cells = []

    def make(**kwargs) -> Cell:
        cells.append(Cell(tmp_path, **kwargs))
        return cells[-1]

    yield make
    for c in cells:
        c.close()


def states_of(record: dict) -> list[str]:
    return [s["state"] for s in record["states"]]


def test_a_recipe_runs_to_complete_and_publishes_its_results(cell):
    c = cell(arm=SlowArm(0.02))
    c.start()
    c.plc.wait_state(State.COMPLETE, 10)
    regs = c.plc.inputs()
    assert regs[1] == 0  # step register: no recipe step runs once complete
    assert regs[2] == 100 and regs[3] == Alarm.NONE and regs[5] == Command.START
    assert regs[6] == 1 and regs[7] == 1  # session number, recipe number
    assert regs[8] == 123 and regs[9] == 2500  # grid points; area in 0.001 m²
    assert len(regs) == 18 and regs[17] == 0  # every published register read; no calibration result
    assert c.arm.completed == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5])
    record = c.session()
    assert record["status"] == "complete"
    assert states_of(record) == ["Starting", "Execute", "Completing", "Complete"]
    assert [s["status"] for s in record["steps"]] == ["done", "done"]
    assert record["results"]["grid_points"] == 123
    assert record["config"]["plc"]["heartbeat_timeout_s"] == 3.0
    # heartbeat register advances once a second
    beat = c.plc.inputs()[4]
    time.sleep(1.2)
    assert c.plc.inputs()[4] != beat


def test_hold_stops_the_robot_mid_move_and_unhold_resumes_where_it_held(cell):
    c = cell(arm=SlowArm(0.4))
    c.start()
    while len(c.arm.completed) < 2:
        time.sleep(0.01)
    time.sleep(0.1)  # mid-way through the third move
    c.plc.command(Command.HOLD)
    c.plc.wait_state(State.HELD, 5)
    assert not c.arm.moving and c.arm.stops >= 1
    held_at = list(c.arm.completed)
    time.sleep(0.6)  # longer than a move: nothing moves while held
    assert c.arm.completed == held_at and not c.arm.moving
    assert c.plc.inputs()[1] == 1  # still on step 1
    c.plc.command(Command.UNHOLD)
    c.plc.wait_state(State.COMPLETE, 10)
    # the interrupted third move was made again, none was skipped or repeated twice
    assert c.arm.completed == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5])
    assert states_of(c.session())[:7] == [
        "Starting",
        "Execute",
        "Holding",
        "Held",
        "Unholding",
        "Execute",
        "Completing",
    ]


def test_stop_during_a_computation_stops_at_once_and_discards_its_result(cell):
    c = cell(arm=SlowArm(0.01), data={"compute_s": 1.5})
    c.start()
    while c.plc.inputs()[1] != 2:  # the fusion step
        time.sleep(0.01)
    c.plc.command(Command.STOP)
    c.plc.wait_state(State.STOPPED, 1.0)  # does not wait for the computation to end
    record = c.session()
    assert record["status"] == "stopped"
    assert not c.arm.moving
    time.sleep(1.8)
    folder = c.store.sessions()[0]
    assert not (folder / "result.json").exists()  # cancelled at its next checkpoint
    assert record["steps"][0]["status"] == "done"
    assert read_session(folder)["steps"][1]["status"] == "cancelled"
    # a new cycle starts cleanly after the stopped one
    c.start()
    c.plc.wait_state(State.COMPLETE, 10)
    assert len(c.store.sessions()) == 2


def test_abort_mid_move_leaves_the_robot_stopped_and_clear_returns_to_stopped(cell):
    c = cell(arm=SlowArm(0.5))
    c.start()
    while not c.arm.moving:
        time.sleep(0.005)
    c.plc.command(Command.ABORT)
    c.plc.wait_state(State.ABORTED, 2)
    assert not c.arm.moving and c.arm.completed == []
    assert c.session()["status"] == "aborted"
    c.plc.command(Command.RESET)  # not valid in Aborted: ignored
    time.sleep(0.1)
    assert c.plc.state() == State.ABORTED
    c.plc.command(Command.CLEAR)
    c.plc.wait_state(State.STOPPED, 2)


def test_plc_heartbeat_loss_suspends_and_unsuspend_resumes(cell):
    c = cell(arm=SlowArm(0.3), heartbeat_timeout_s=0.5)
    c.start()
    c.plc.wait_state(State.EXECUTE, 5)
    c.plc.stop_heartbeat()
    c.plc.wait_state(State.SUSPENDED, 5)
    assert c.plc.inputs()[3] == Alarm.HEARTBEAT
    assert not c.arm.moving
    c.plc.keep_heartbeat(0.1)
    deadline = time.monotonic() + 3
    while c.plc.inputs()[3] != Alarm.NONE and time.monotonic() < deadline:
        time.sleep(0.02)
    assert c.plc.inputs()[3] == Alarm.NONE  # heartbeat back clears the alarm, the cell stays suspended
    assert c.plc.state() == State.SUSPENDED
    c.plc.command(Command.UNSUSPEND)
    c.plc.wait_state(State.COMPLETE, 10)
    assert c.arm.completed == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5])
    assert "Suspended" in states_of(c.session())


def test_robot_socket_drop_mid_move_aborts_with_the_robot_alarm(cell):
    arm = SlowArm(0.02)
    arm.fail_on_x = 0.3
    c = cell(arm=arm)
    c.start()
    c.plc.wait_state(State.ABORTED, 5)
    assert c.plc.inputs()[3] == Alarm.ROBOT
    record = c.session()
    assert record["status"] == "aborted" and "socket closed" in record["reason"]
    assert record["alarms"][0]["code"] == Alarm.ROBOT
    assert arm.completed == pytest.approx([0.1, 0.2])  # what was done before the fault is recorded


def test_camera_timeout_aborts_with_the_camera_alarm(cell):
    c = cell(arm=SlowArm(0.01))
    c.start(recipe=2)
    c.plc.wait_state(State.ABORTED, 5)
    assert c.plc.inputs()[3] == Alarm.CAMERA
    assert c.session()["steps"][1]["status"] == "failed"
    assert c.connects == 1
    c.plc.command(Command.CLEAR)  # after a device alarm, Clear drops the devices ...
    c.plc.wait_state(State.STOPPED, 5)
    c.plc.command(Command.RESET)  # ... and Reset connects them afresh
    c.plc.wait_state(State.IDLE, 5)
    assert c.connects == 2 and c.plc.inputs()[3] == Alarm.NONE


def test_an_unknown_recipe_number_raises_the_recipe_alarm_and_aborts(cell):
    c = cell(arm=SlowArm(0.01))
    c.start(recipe=42)
    c.plc.wait_state(State.ABORTED, 5)
    assert c.plc.inputs()[3] == Alarm.RECIPE
    assert c.store.sessions() == []


def test_a_session_left_running_is_marked_interrupted_at_start_up(tmp_path):
    store = SessionStore(tmp_path / "sessions")
    recipe = parse_recipe(RECIPE, "test")
    crashed = store.create(recipe, {"name": "x"})
    crashed.record_state("Execute", "SC")
    (crashed.folder / "captures").mkdir()
    (crashed.folder / "captures" / "keep.txt").write_text("raw data")
    arm = SlowArm(0.01)
    server = ModbusPlcServer("tcp", host="127.0.0.1", port=0)
    try:
        config = load_config(None, [f"sessions.dir={tmp_path / 'sessions'}"])
        daemon = Daemon(config, server, lambda: Devices(arm, {}), {1: recipe}, store, step_functions=FAKES)
        daemon.start_up()
        assert daemon.machine.state == State.STOPPED
        assert arm.stops == 1  # the robot is told to stand still
        assert server.input_registers()[3] == Alarm.INTERRUPTED
        record = read_session(crashed.folder)
        assert record["status"] == "interrupted" and states_of(record) == ["Execute"]
        assert (crashed.folder / "captures" / "keep.txt").read_text() == "raw data"
    finally:
        server.close()


def test_cellctl_run_takes_the_config_keys_tools_set():
    """DESIGN.md's `cellctl run --set` contract: these keys exist and are validated."""
    import subprocess
    import sys

    config = load_config(
        None,
        [
            "plc.transport=rtu",
            "plc.host=0.0.0.0",
            "plc.port=1502",
            "plc.serial_port=/dev/ttyS1",
            "plc.baudrate=38400",
            "sessions.dir=/tmp/x",
            "rerun.serve=true",
        ],
    )
    assert (config.plc.transport, config.plc.host, config.plc.port) == ("rtu", "0.0.0.0", 1502)
    assert (config.plc.serial_port, config.plc.baudrate) == ("/dev/ttyS1", 38400)
    assert config.sessions.dir == "/tmp/x" and config.rerun.serve is True
    result = subprocess.run(
        [sys.executable, "-m", "cellctl.cli", "run", "--set", "plc.transport=serial"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().endswith("plc.transport must be one of 'tcp', 'rtu', got 'serial'")


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("sessions.dir=/proc/cellctl/sessions", "sessions.dir: cannot create /proc/cellctl/sessions: No such file"),
        ("sim.scene=nosuch.yaml", "sim.scene: " + str(PROJECT_DIR / "config" / "nosuch.yaml") + ": no such scene file"),
    ],
)
def test_cellctl_run_refuses_a_sessions_folder_or_scene_it_cannot_use_before_starting(setting, message, tmp_path):
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-m", "cellctl.cli", "run", "--set", f"sessions.dir={tmp_path}", "--set", setting],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"cellctl run: {message}")  # no twin or PLC link started first


def test_reset_and_stop_in_one_segment_during_execute_are_both_answered_and_the_stop_is_taken(cell):
    c = cell(arm=SlowArm(0.5))
    c.start()
    wait_until(lambda: c.arm.moving, what="a move")
    with socket.create_connection(c.server.address, timeout=WAIT_S) as sock:
        sock.sendall(write_register(1, registers.COMMAND, Command.RESET) + write_register(2, registers.COMMAND, 3))
        assert replies(sock, 2) == [(1, b"\x06\x00\x00\x00\x01"), (2, b"\x06\x00\x00\x00\x03")]
    c.plc.wait_state(State.STOPPED, 5)
    assert not c.arm.moving and c.arm.stops >= 1 and len(c.arm.completed) < 5
    assert c.plc.inputs()[registers.LAST_COMMAND] == Command.STOP
    record = c.session()
    assert record["status"] == "stopped" and states_of(record)[-2:] == ["Stopping", "Stopped"]


def test_stop_then_reset_in_one_segment_stop_the_recipe_and_make_the_cell_ready(cell):
    c = cell(arm=SlowArm(0.5))
    c.start()
    wait_until(lambda: c.arm.moving, what="a move")
    with socket.create_connection(c.server.address, timeout=WAIT_S) as sock:
        sock.sendall(write_register(1, registers.COMMAND, Command.STOP) + write_register(2, registers.COMMAND, 1))
        assert [t for t, _ in replies(sock, 2)] == [1, 2]
    c.plc.wait_state(State.IDLE, 5)  # Stopping -> Stopped, then the Reset: Resetting -> Idle
    assert not c.arm.moving and c.session()["status"] == "stopped"


def test_a_finished_session_keeps_its_record_when_the_next_cycle_runs(cell):
    c = cell(arm=SlowArm(0.01))
    c.start()
    c.plc.wait_state(State.COMPLETE, 10)
    first = c.store.sessions()[0]
    frozen = (first / "session.json").read_bytes()
    c.start()  # Resetting, Idle, Starting, ... of the next session
    c.plc.wait_state(State.COMPLETE, 10)
    assert (first / "session.json").read_bytes() == frozen
    assert states_of(read_session(first)) == ["Starting", "Execute", "Completing", "Complete"]
    second = read_session(c.store.sessions()[1])
    assert states_of(second) == ["Starting", "Execute", "Completing", "Complete"] and second["number"] == 2


def test_a_full_disk_at_start_is_the_storage_alarm_and_leaves_no_session_folder(cell, monkeypatch):
    import errno

    import cellctl.cell.session as session_module

    c = cell(arm=SlowArm(0.01))
    write_json = session_module.write_json

    def full(path, payload):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(session_module, "write_json", full)
    c.start()
    c.plc.wait_state(State.ABORTED, 5)
    assert c.plc.inputs()[registers.ALARM] == Alarm.STORAGE
    assert list(c.store.root.iterdir()) == []
    monkeypatch.setattr(session_module, "write_json", write_json)  # space again
    c.plc.command(Command.CLEAR)
    c.plc.wait_state(State.STOPPED, 5)
    c.start()
    c.plc.wait_state(State.COMPLETE, 10)
    (folder,) = c.store.sessions()
    assert folder.name.startswith("0001-") and read_session(folder)["status"] == "complete"


def test_a_spray_path_without_poses_is_the_method_alarm(cell, tmp_path):
    empty = tmp_path / "spray_path.json"
    empty.write_text('{"poses": []}')
    table = empty.with_suffix(".csv")  # what the step reads: the header, no moves
    table.write_text(",".join(PATH_COLUMNS) + "\n")
    recipe = {"number": 3, "name": "test-spray", "steps": [{"action": "spray", "params": {"path": str(empty)}}]}
    c = cell(arm=SlowArm(0.01), recipes=(recipe,))
    c.start(3)
    c.plc.wait_state(State.ABORTED, 5)
    assert c.plc.inputs()[registers.ALARM] == Alarm.METHOD  # not 8, internal error
    record = c.session()
    assert record["status"] == "aborted" and f"{table}: no poses" in record["reason"]  # the file is named
    assert c.arm.completed == []
