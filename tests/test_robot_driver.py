"""The ABB driver against the robot twin over loopback TCP: the same bytes the IRC5 would see.

Motion figures are checked in the twin's robot time (``motion_time_s``), never by wall-clock
timing; faults (a dropped socket, a garbled or late reply, a refused move) must each give a clear
RobotError and leave the robot standing.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from harness import wait_until

from bench.processes import free_port
from cellctl import kinematics
from cellctl.errors import RobotError
from cellctl.geometry import invert_transform, make_transform, rotvec_to_matrix, transform_difference
from drivers.protocols import Robot
from drivers.robot import protocol
from drivers.robot.client import AbbRobot, MotionStopped
from drivers.robot.sim_controller import RAMP_S, ramp_warp
from drivers.robot.twin import RobotTwin

WORK_JOINTS = np.radians([0.0, 10.0, 10.0, 0.0, 60.0, 0.0])  # a comfortable pose in front of the robot
# Wire resolution: positions are sent with 0.01 mm, quaternions with 5 (requests) or 6 (replies)
# decimals, so a pose read back differs from its target by up to ~0.01 mm and ~2e-5 rad.
POS_TOL_M = 0.012e-3
ROT_TOL_RAD = 3e-5


@pytest.fixture
def make_twin():
    twins: list[RobotTwin] = []
    robots: list[AbbRobot] = []

    def make(time_scale: float = 0.0, noise_mm: float = 0.03, **client_kwargs) -> tuple[RobotTwin, AbbRobot]:
        twin = RobotTwin(joints_rad=WORK_JOINTS, time_scale=time_scale, noise_mm=noise_mm, seed=3)
        twins.append(twin)
        robot = AbbRobot(*twin.address, **client_kwargs)
        robots.append(robot)
        return twin, robot

    yield make
    for robot in robots:
        robot.close()
    for twin in twins:
        twin.close()


def offset(pose: np.ndarray, dx_m: float = 0.0, dy_m: float = 0.0, dz_m: float = 0.0) -> np.ndarray:
    moved = pose.copy()
    moved[:3, 3] += [dx_m, dy_m, dz_m]
    return moved


def progress_along(start: np.ndarray, target: np.ndarray, now: np.ndarray) -> float:
    """Fraction of the straight line start -> target travelled (positions)."""
    line = target[:3, 3] - start[:3, 3]
    return float(np.dot(now[:3, 3] - start[:3, 3], line) / np.dot(line, line))


# ------------------------------------------------------------ the wire


def test_driver_implements_the_robot_protocol(make_twin):
    _, robot = make_twin()
    assert isinstance(robot, Robot)


def test_requests_and_replies_on_the_wire(make_twin):
    twin, robot = make_twin()
    expected_tool0 = kinematics.fk(WORK_JOINTS)
    robot.close()  # the twin serves one client at a time, like the RAPID server
    wait_until(lambda: twin._session is None)
    with socket.create_connection(twin.address, timeout=2) as raw:
        stream = raw.makefile("rb")
        raw.sendall(b"7 PING\n")
        assert stream.readline() == b"7 OK 2 IRB4600-twin\n"
        raw.sendall(b"8 POSE\n")
        seq, word, *fields = stream.readline().decode().split()
        assert (seq, word, len(fields)) == ("8", "OK", 7)
        pose = protocol.parse_pose(fields)
        distance_m, angle_rad = transform_difference(pose, expected_tool0)
        assert distance_m < 0.009e-3 and angle_rad < 3e-6  # 0.01 mm per axis and 6-decimal quaternions
        raw.sendall(b"9 FLY 1 2\n")
        assert stream.readline() == b"9 ERR UNKNOWN FLY\n"
        raw.sendall(b"10 JNTS extra\n")
        assert stream.readline().startswith(b"10 ERR PARSE")
        raw.sendall(b"hello\n")
        assert stream.readline().startswith(b"0 ERR PARSE")
        raw.sendall(b"11 JNTS\n")
        seq, word, *degrees = stream.readline().decode().split()
        assert [float(d) for d in degrees] == pytest.approx(np.degrees(WORK_JOINTS).tolist(), abs=1e-4)


def test_every_message_fits_rapids_80_characters_at_its_extremes():
    far = make_transform(rotvec_to_matrix([2.0, -1.0, 0.5]), [-9.99999, -9.99999, -9.99999])
    lines = [
        protocol.encode(999, "ML", *protocol.pose_fields(far, 5), "7000", "z200"),
        protocol.encode(999, "MJ", *protocol.joint_fields(np.radians([-400.0] * 6)), "7000", "z200"),
        protocol.encode(999, "TOOL", *protocol.pose_fields(far, 6)),
        protocol.encode(999, "OK", *protocol.pose_fields(far, 6)),
        protocol.encode(999, "OK", *protocol.joint_fields(np.radians([-400.0] * 6))),
    ]
    assert max(len(line) for line in lines) <= protocol.MAX_LINE_BYTES
    with pytest.raises(protocol.ProtocolError, match="outside the protocol"):
        protocol.pose_fields(make_transform(translation=[12.0, 0, 0]), 5)


def test_sequence_numbers_wrap_after_999_and_still_match(make_twin):
    _, robot = make_twin()
    for _ in range(1005):
        robot.ping()
    assert robot.joints() == pytest.approx(WORK_JOINTS, abs=2e-6)


def test_bad_arguments_are_refused_before_sending(make_twin):
    _, robot = make_twin()
    with pytest.raises(RobotError, match="zone 'z7' is not one of"):
        robot.move_linear(robot.tcp_pose(), 100, zone="z7")
    with pytest.raises(RobotError, match="speed 0 mm/s is outside"):
        robot.move_joint(WORK_JOINTS, 0)


# ------------------------------------------------------------ motion


def test_linear_move_ends_on_the_target_to_the_wire_resolution(make_twin):
    twin, robot = make_twin()
    start = robot.tcp_pose()
    target = make_transform(start[:3, :3] @ rotvec_to_matrix([0.0, 0.2, 0.1]), start[:3, 3] + [0.05, 0.2, -0.3])
    robot.move_linear(target, 500)
    distance_m, angle_rad = transform_difference(robot.tcp_pose(), target)
    assert distance_m < POS_TOL_M and angle_rad < ROT_TOL_RAD
    # The reported joints put tool0 where the reported pose says (CRobT and CJointT agree).
    distance_m, angle_rad = transform_difference(kinematics.fk(robot.joints()), robot.tcp_pose())
    assert distance_m < 0.01e-3 and angle_rad < 1e-5
    assert not twin.controller.moving


def test_tool_moves_the_reported_tcp_and_linear_moves_follow_it(make_twin):
    _, robot = make_twin()
    nozzle_in_flange = make_transform(rotvec_to_matrix([0.0, 0.3, 0.0]), [0.0, 0.05, 0.35])
    flange = robot.tcp_pose()
    robot.set_tool(nozzle_in_flange)
    distance_m, angle_rad = transform_difference(robot.tcp_pose(), flange @ nozzle_in_flange)
    assert distance_m < POS_TOL_M and angle_rad < ROT_TOL_RAD
    target = offset(robot.tcp_pose(), dz_m=-0.2)
    robot.move_linear(target, 300)
    distance_m, angle_rad = transform_difference(robot.tcp_pose(), target)
    assert distance_m < POS_TOL_M and angle_rad < ROT_TOL_RAD
    # tool0 ended where the nozzle target implies.
    distance_m, _ = transform_difference(kinematics.fk(robot.joints()), target @ invert_transform(nozzle_in_flange))
    assert distance_m < 0.02e-3


def test_linear_move_takes_its_length_over_the_speed(make_twin):
    twin, robot = make_twin()
    robot.move_linear(offset(robot.tcp_pose(), dy_m=0.3), 100)  # 300 mm at 100 mm/s, joints far below their speeds
    # From rest to a fine point: half a ramp lost at each end.
    assert twin.controller.motion_time_s == pytest.approx(3.0 + RAMP_S, rel=0.01)


def test_a_wrist_rotation_is_limited_by_joint_6s_rated_speed(make_twin):
    twin, robot = make_twin()
    start = robot.tcp_pose()
    # 90 degrees about the flange's own axis: only joint 6 turns, at 360 deg/s (orientation speed 500 deg/s).
    target = make_transform(start[:3, :3] @ rotvec_to_matrix([0.0, 0.0, math.pi / 2]), start[:3, 3])
    robot.move_linear(target, 1000)
    assert twin.controller.motion_time_s == pytest.approx(90.0 / 360.0 + RAMP_S, rel=0.01)
    assert np.degrees(robot.joints()[5]) == pytest.approx(90.0, abs=0.01)


def test_joint_move_time_is_that_of_the_slowest_joint_or_of_the_tcp_speed(make_twin):
    twin, robot = make_twin()
    target = WORK_JOINTS + np.radians([90.0, 0.0, 0.0, 0.0, 0.0, 90.0])
    robot.move_joint(target, 7000)
    assert twin.controller.motion_time_s == pytest.approx(90.0 / 175.0 + RAMP_S, rel=1e-3)  # joint 1 at 175 deg/s
    assert robot.joints() == pytest.approx(target, abs=2e-6)
    # Slowly back: now the TCP speed (100 mm/s) along its arc about axis 1 sets the time.
    radius_m = float(np.linalg.norm(kinematics.fk(target)[:2, 3]))
    before = twin.controller.motion_time_s
    robot.move_joint(WORK_JOINTS, 100)
    assert twin.controller.motion_time_s - before == pytest.approx(radius_m * math.pi / 2 / 0.1 + RAMP_S, rel=0.02)


def test_unreachable_target_is_refused_and_the_robot_does_not_move(make_twin):
    twin, robot = make_twin()
    before = robot.joints()
    with pytest.raises(RobotError, match=r"refused ML to \[3000.0, .*REACH .*outside reach"):
        robot.move_linear(make_transform(translation=[3.0, 0.0, 1.0]), 500)
    assert robot.joints() == pytest.approx(before, abs=1e-9)
    assert twin.controller.motion_time_s == 0.0


def test_joint_target_outside_the_limits_is_refused(make_twin):
    _, robot = make_twin()
    with pytest.raises(RobotError, match=r"LIMIT joint 5 at 130.0 deg outside -125..120"):
        robot.move_joint(np.radians([0.0, 0.0, 0.0, 0.0, 130.0, 0.0]), 500)
    assert robot.joints() == pytest.approx(WORK_JOINTS, abs=2e-6)


def test_reported_pose_differs_from_the_physical_flange_by_the_configured_noise(make_twin):
    twin, robot = make_twin(noise_mm=0.05)
    rng = np.random.default_rng(0)
    home = robot.tcp_pose()
    errors_mm = []
    for _ in range(40):
        robot.move_linear(offset(home, *rng.uniform(-0.2, 0.2, 3)), 1000)
        # the noise on top of the arm's fixed kinematic error (sim_controller's Geometry)
        arm = twin.controller.kinematic_error.true_flange(twin.controller.joints())
        errors_mm.append((twin.true_flange_in_base()[:3, 3] - arm[:3, 3]) * 1000.0)
    errors_mm = np.array(errors_mm)
    # 120 draws: the sample sigma is within 30 % of 0.05 mm (about 4.6 of its standard errors); the
    # 0.01 mm wire resolution adds at most 0.003 mm.
    assert np.std(errors_mm) == pytest.approx(0.05, rel=0.3)
    assert abs(float(np.mean(errors_mm))) < 0.02


def test_zone_moves_queue_and_wait_returns_in_position(make_twin):
    twin, robot = make_twin(time_scale=0.3)
    start = robot.tcp_pose()
    first, second = offset(start, dy_m=0.2), offset(start, dy_m=0.2, dz_m=-0.2)
    robot.move_linear(first, 500, zone="z10")  # returns when the controller has taken the move
    assert twin.controller.moving
    robot.move_linear(second, 500, zone="z10")  # taken once the first is done
    robot.wait_in_position()
    assert not twin.controller.moving
    distance_m, _ = transform_difference(robot.tcp_pose(), second)
    assert distance_m < POS_TOL_M
    # 2 x 200 mm at 500 mm/s, blended: one ramp up from rest, no stop between, no ramp down at a zone.
    assert twin.controller.motion_time_s == pytest.approx(0.8 + RAMP_S / 2, rel=0.01)


@pytest.mark.parametrize(
    ("cruise_s", "up_s", "down_s", "duration_s"),
    [
        (3.0, 0.15, 0.15, 3.15),  # reaches cruise: half a ramp lost at each end
        (1.0, 0.15, 0.0, 1.075),  # starts from rest, blends into the next move
        (0.1, 0.15, 0.15, 2 * math.sqrt(0.1 * 0.15)),  # too short for cruise: a triangle peaking below it
        (1.0, 0.0, 0.0, 1.0),
    ],
)
def test_speed_ramps_keep_the_path_and_stretch_only_its_timing(cruise_s, up_s, down_s, duration_s):
    times = np.linspace(0.0, duration_s, 4001)
    s = np.array([ramp_warp(t, cruise_s, up_s, down_s)[0] for t in times])
    assert ramp_warp(0.0, cruise_s, up_s, down_s)[1] == pytest.approx(duration_s, rel=1e-12)
    assert s[0] == 0.0 and s[-1] == pytest.approx(cruise_s, rel=1e-12)  # the whole path, once
    speed = np.diff(s) / np.diff(times)
    assert speed.min() >= -1e-9 and speed.max() <= 1.0 + 1e-9  # forward, never above cruise speed
    acceleration = np.diff(speed) / np.diff(times)[1:]
    limit = 1.0 / min(r for r in (up_s, down_s, np.inf) if r > 0)  # cruise speed per ramp time
    assert np.abs(acceleration).max() <= limit * 1.01 + 1e-6  # constant acceleration within each ramp


# ------------------------------------------------------------ faults


def test_stop_from_another_thread_ends_a_blocking_move_and_the_robot_stands(make_twin):
    twin, robot = make_twin(time_scale=0.5)
    start = robot.tcp_pose()
    target = offset(start, dy_m=0.4)  # 4 s at 100 mm/s: 2 s on the wall clock
    failure: list[BaseException] = []

    def move() -> None:
        try:
            robot.move_linear(target, 100)
        except RobotError as error:
            failure.append(error)

    mover = threading.Thread(target=move)
    mover.start()
    wait_until(lambda: twin.controller.moving)
    time.sleep(0.2)
    robot.stop()
    mover.join(timeout=5)
    assert failure and "stopped before it finished" in str(failure[0])
    assert isinstance(failure[0], MotionStopped)  # a Hold, not a fault: the daemon can tell them apart
    assert not twin.controller.moving
    stopped = robot.tcp_pose()
    assert 0.0 < progress_along(start, target, stopped) < 1.0
    time.sleep(0.05)
    assert robot.joints() == pytest.approx(twin.joints(), abs=2e-6)  # standing: nothing changes
    robot.move_linear(start, 1000)  # and it takes new moves
    assert transform_difference(robot.tcp_pose(), start)[0] < POS_TOL_M


def test_socket_drop_mid_move_is_a_clear_error_and_the_robot_stops(make_twin):
    twin, robot = make_twin(time_scale=0.3)
    start = robot.tcp_pose()
    target = offset(start, dz_m=-0.3)  # 3 s at 100 mm/s
    twin.faults.drop_during_move = True
    with pytest.raises(RobotError, match=r"ML to \[.*connection to robot controller .* closed by the controller"):
        robot.move_linear(target, 100)
    assert not twin.controller.moving
    reached = progress_along(start, target, kinematics.fk(twin.joints()))
    assert 0.2 < reached < 0.8  # dropped half-way and stopped there
    # The next request reconnects; the robot is where it stopped.
    assert robot.joints() == pytest.approx(twin.joints(), abs=2e-6)
    assert twin.connections == 2


def test_malformed_reply_is_a_clear_error_and_the_robot_stops(make_twin):
    twin, robot = make_twin(time_scale=0.5)
    start = robot.tcp_pose()
    target = offset(start, dy_m=-0.4)
    motion = robot.start_linear(target, 100)
    wait_until(lambda: twin.controller.moving)
    twin.faults.garble_reply_to = "POSE"
    with pytest.raises(RobotError, match="malformed reply from robot controller"):
        robot.tcp_pose()
    with pytest.raises(RobotError, match="ML to .*"):
        motion.wait()
    wait_until(lambda: not twin.controller.moving, 2.0)
    assert 0.0 < progress_along(start, target, kinematics.fk(twin.joints())) < 1.0


def test_late_reply_is_a_clear_error_and_the_robot_stops(make_twin):
    twin, robot = make_twin(time_scale=0.5)
    start = robot.tcp_pose()
    target = offset(start, dx_m=-0.3)
    motion = robot.start_linear(target, 100)
    wait_until(lambda: twin.controller.moving)
    robot.reply_timeout_s = 0.3  # short only for the request that is held back (a loaded machine is slow)
    twin.faults.delay_reply_to, twin.faults.delay_s = "POSE", 1.0
    with pytest.raises(RobotError, match=r"no reply to POSE from robot controller .* within 0.3 s; sent STOP"):
        robot.tcp_pose()
    with pytest.raises(RobotError):
        motion.wait()
    assert not twin.controller.moving
    stopped = twin.joints()
    assert 0.0 < progress_along(start, target, kinematics.fk(stopped)) < 1.0
    robot.reply_timeout_s = 2.0
    time.sleep(1.0)  # the late reply went to a closed connection; the new one answers its own requests
    assert robot.joints() == pytest.approx(stopped, abs=2e-6)


def test_motion_requests_while_a_fine_move_executes_are_busy(make_twin):
    twin, robot = make_twin(time_scale=0.5)
    robot.close()
    wait_until(lambda: twin._session is None)
    target = offset(kinematics.fk(WORK_JOINTS), dy_m=0.3)
    with socket.create_connection(twin.address, timeout=3) as raw:
        stream = raw.makefile("rb")
        raw.sendall(protocol.encode(1, "ML", *protocol.pose_fields(target, 5), "100", "fine"))
        wait_until(lambda: twin.controller.moving)
        raw.sendall(protocol.encode(2, "TOOL", *protocol.pose_fields(np.eye(4), 6)))
        assert stream.readline().startswith(b"2 ERR BUSY")
        raw.sendall(b"3 JNTS\n")
        assert stream.readline().startswith(b"3 OK ")
        raw.sendall(b"4 STOP\n")
        assert {stream.readline(), stream.readline()} == {b"1 ERR STOPPED motion stopped\n", b"4 OK\n"}


def test_no_controller_is_a_clear_error():
    port = free_port()
    with pytest.raises(RobotError, match=rf"cannot connect to robot controller 127.0.0.1:{port} within 0.3 s"):
        AbbRobot("127.0.0.1", port, connect_timeout_s=0.3)


def test_reconnects_after_the_controller_drops_an_idle_connection_and_restores_the_tool(make_twin):
    twin, robot = make_twin()
    tool = make_transform(translation=[0.0, 0.0, 0.2])
    robot.set_tool(tool)
    twin.drop_client()
    wait_until(lambda: not robot.connected)
    pose = robot.tcp_pose()
    assert twin.connections == 2
    assert transform_difference(pose, kinematics.fk(WORK_JOINTS) @ tool)[0] < POS_TOL_M


def test_cellctl_sim_robot_serves_the_protocol_until_terminated():
    import re
    import subprocess
    import sys

    from cellctl.cell.devices import robot_from_config
    from cellctl.config import RobotConfig

    process = subprocess.Popen(
        [sys.executable, "-m", "cellctl.cli", "sim", "robot", "--port", "0", "--time-scale", "0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        port = None
        for line in process.stderr:
            match = re.search(rf"robot twin \(IRB 4600, protocol {protocol.VERSION}\) on 127\.0\.0\.1:(\d+)", line)
            if match:
                port = int(match.group(1))
                break
        assert port is not None, "the twin did not announce its port"
        with robot_from_config(RobotConfig(driver="abb", port=port)) as robot:
            assert robot.controller_name == "IRB4600-twin"
            assert np.degrees(robot.joints()) == pytest.approx([0, -30, 30, 0, 60, 0], abs=1e-4)  # the home pose
    finally:
        process.terminate()
        assert process.wait(timeout=10) == 0


class ScriptedController:
    """A bare TCP server that answers the client's requests with scripted bytes (for wire-level faults)."""

    def __init__(self, script) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.address = self.listener.getsockname()[:2]
        self.script = script
        self.received: list[bytes] = []
        self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def serve(self) -> None:
        conn, _ = self.listener.accept()
        with conn:
            stream = conn.makefile("rb")
            for line in stream:
                self.received.append(line)
                seq, word = line.decode().split()[:2]
                for chunk in self.script(seq, word):
                    conn.sendall(chunk)
                    time.sleep(0.02)  # separate TCP segments

    def close(self) -> None:
        self.listener.close()


def test_split_replies_are_reassembled_and_stale_replies_ignored():
    joints_text = b"1.0000 2.0000 3.0000 4.0000 5.0000 6.0000"

    def script(seq: str, word: str):
        if word == "PING":
            return [f"{seq} OK 1 scr".encode(), b"ipted\n"]  # one reply in two segments
        if word == "JNTS":
            stale = (int(seq) + 500) % 1000
            return [f"{stale} OK 9 9 9 9 9 9\n{seq} OK ".encode(), joints_text + b"\n"]  # a late one first
        return [f"{seq} ERR UNKNOWN {word}\n".encode()]

    controller = ScriptedController(script)
    try:
        with AbbRobot(*controller.address, reply_timeout_s=2.0) as robot:
            assert robot.controller_name == "scripted"
            assert np.degrees(robot.joints()) == pytest.approx([1, 2, 3, 4, 5, 6], abs=1e-9)
        assert [line.split()[1] for line in controller.received] == [b"PING", b"JNTS"]
    finally:
        controller.close()


def test_a_reply_that_is_not_ok_or_err_is_malformed():
    def script(seq: str, word: str):
        if word == "PING":
            return [f"{seq} OK 1 scripted\n".encode()]
        return [f"{seq} MAYBE 1 2 3\n".encode()]

    controller = ScriptedController(script)
    try:
        with AbbRobot(*controller.address, reply_timeout_s=1.0) as robot:
            with pytest.raises(RobotError, match="malformed reply .* reply word 'MAYBE' is neither OK nor ERR"):
                robot.tcp_pose()
            assert not robot.connected
        controller.thread.join(timeout=5)  # it ends with the connection
        assert controller.received[-1].split()[1] == b"STOP"  # it tried to stop the robot before dropping
    finally:
        controller.close()


def test_a_linear_path_that_spins_the_wrist_near_its_singularity_is_refused(make_twin):
    twin, robot = make_twin()
    start = np.radians([0.0, 10.0, 10.0, 0.0, 1.0, 0.0])
    robot.move_joint(start, 1000)
    before = twin.controller.motion_time_s
    # 1 degree off the wrist singularity (q5 = 0), a 1.4 degree turn of the tool that swings the tilt
    # axis by 90 degrees: joints 4 and 6 would have to turn 90 degrees at once (the IRC5 stops with
    # 50026, close to singularity).
    with pytest.raises(RobotError, match="MOTION linear path flips the wrist"):
        robot.move_linear(kinematics.fk(np.radians([0.0, 10.0, 10.0, 90.0, 1.0, -90.0])), 100)
    assert robot.joints() == pytest.approx(start, abs=2e-6)
    assert twin.controller.motion_time_s == before


def test_a_linear_path_straight_through_the_wrist_singularity_moves(make_twin):
    twin, robot = make_twin()
    robot.move_joint(np.radians([0.0, 10.0, 10.0, 30.0, 10.0, 0.0]), 1000)
    # Joint 5 from +10 to -10 degrees through q5 = 0 (tool0 also moving, as its offset from the wrist
    # centre needs): joints 4 and 6 stay put, no spurious flip from the solver's split at q5 = 0.
    target = np.radians([0.0, 10.0, 10.0, 30.0, -10.0, 0.0])
    robot.move_linear(kinematics.fk(target), 100)
    assert robot.joints() == pytest.approx(target, abs=1e-3)


def test_a_second_client_is_told_the_controller_is_busy_with_another(make_twin):
    twin, first = make_twin()
    with pytest.raises(RobotError, match="did not answer PING within 0.3 s .*another client connected"):
        AbbRobot(*twin.address, reply_timeout_s=0.3)
    assert first.joints() == pytest.approx(WORK_JOINTS, abs=2e-6)  # the first client is still served
