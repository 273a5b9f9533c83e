"""Queued, blended moves over the wire (PROTOCOL.md version 2) against the robot twin: MQ answered when
queued, NOZ switching the nozzle where a move starts, QS, the motion log (LOGI / LOG), STOP dropping
the queue. Motion figures are read from the controller's own log in robot time, never by wall clock."""

from __future__ import annotations

import socket

import numpy as np
import pytest
from harness import wait_until

from cellctl.geometry import make_transform, rotvec_to_matrix
from drivers.robot import path_motion, protocol
from drivers.robot.client import AbbRobot, MotionStopped
from drivers.robot.motion_log import LOG_PERIOD_S
from drivers.robot.twin import QUEUE_SLOTS, RobotTwin

WORK_JOINTS = np.radians([0.0, 10.0, 10.0, 0.0, 60.0, 0.0])


@pytest.fixture
def twin_and_robot():
    with RobotTwin(joints_rad=WORK_JOINTS, time_scale=0.0, seed=3) as twin, AbbRobot(*twin.address) as robot:
        yield twin, robot


def shifted(pose: np.ndarray, dy_m: float = 0.0, dz_m: float = 0.0) -> np.ndarray:
    moved = pose.copy()
    moved[1, 3] += dy_m
    moved[2, 3] += dz_m
    return moved


def run_line(robot: AbbRobot, moves: int, step_m: float, speed_mm_s: float, zone: str, nozzle_on: range | None = None):
    """Queue a straight line along y; returns (start pose, log samples of the run)."""
    start = robot.tcp_pose()
    first = robot.log_next()
    stops = robot.stops
    for i in range(1, moves + 1):
        if nozzle_on is not None and i == nozzle_on.start:
            robot.queue_nozzle(True, stops)
        if nozzle_on is not None and i == nozzle_on.stop:
            robot.queue_nozzle(False, stops)
        robot.queue_linear(shifted(start, step_m * i), speed_mm_s, zone, stops)
    robot.wait_in_position()
    return start, robot.motion_log(first)


def test_queued_requests_on_the_wire(twin_and_robot):
    twin, robot = twin_and_robot
    robot.close()
    with socket.create_connection(twin.address, timeout=2) as raw:
        stream = raw.makefile("rb")
        raw.sendall(b"1 PING\n")
        assert stream.readline() == b"1 OK 2 IRB4600-twin\n"
        raw.sendall(b"2 POSE\n")
        pose = protocol.parse_pose(stream.readline().decode().split()[2:])
        target = shifted(pose, 0.1)
        fields = " ".join(protocol.pose_fields(target, 5))
        raw.sendall(b"3 NOZ 1\n")
        assert stream.readline() == f"3 OK {QUEUE_SLOTS}\n".encode()
        raw.sendall(f"4 MQ {fields} 41.7 z10\n".encode())
        assert stream.readline() == f"4 OK 1 {QUEUE_SLOTS - 1}\n".encode()  # answered when queued
        raw.sendall(b"5 NOZ 2\n")
        assert stream.readline().startswith(b"5 ERR PARSE")
        raw.sendall(f"6 MQ {fields} 41.7 z7\n".encode())
        assert stream.readline().startswith(b"6 ERR ZONE")
        raw.sendall(b"7 WAIT\n")
        assert stream.readline() == b"7 OK\n"  # the path ends at its last move, in position
        raw.sendall(b"8 QS\n")
        assert stream.readline() == f"8 OK 1 0 {QUEUE_SLOTS} 1\n".encode()  # on move 1, nozzle still on
        raw.sendall(b"9 LOGI\n")
        seq, word, count, period = stream.readline().decode().split()
        assert (word, int(period)) == ("OK", 20) and int(count) >= 0.1 / 0.0417 / LOG_PERIOD_S
        raw.sendall(f"10 LOG {int(count) - 1}\n".encode())
        seq, word, index, *values = stream.readline().decode().split()
        assert (word, int(index), values[-1]) == ("OK", int(count) - 1, "1")
        # the last sample: at most one period before the stop (0.5 a t^2 = 0.6 mm at 3 m/s^2)
        np.testing.assert_allclose(protocol.parse_pose(values[:7])[:3, 3], target[:3, 3], atol=0.7e-3)
        raw.sendall(f"11 LOG {int(count)}\n".encode())
        assert stream.readline().startswith(b"11 ERR EMPTY")
        raw.sendall(b"12 STOP\n")
        assert stream.readline() == b"12 OK\n"
        raw.sendall(b"13 QS\n")
        assert stream.readline() == f"13 OK 1 0 {QUEUE_SLOTS} 0\n".encode()  # STOP switched the nozzle off


def test_longest_queued_lines_fit_rapids_80_characters():
    far = make_transform(rotvec_to_matrix([2.0, -1.0, 0.5]), [-9.99999, -9.99999, -9.99999])
    mq = protocol.encode(999, "MQ", *protocol.pose_fields(far, 5), protocol.queued_speed_field(7000), "z200")
    log = protocol.encode(999, "OK", "999999", *protocol.pose_fields(far, 5), "1")
    slow = protocol.encode(999, "MQ", *protocol.pose_fields(far, 5), protocol.queued_speed_field(999.9), "z200")
    assert max(len(mq), len(log), len(slow)) <= protocol.MAX_LINE_BYTES
    assert protocol.queued_speed_field(41.66) == "41.7" and protocol.queued_speed_field(2500.4) == "2500"


def test_a_straight_queued_path_keeps_its_speed_between_its_ends(twin_and_robot):
    _, robot = twin_and_robot
    start, samples = run_line(robot, 10, 0.05, 100.0, "z10")
    y = np.array([s.tcp_in_base[1, 3] for s in samples]) - start[1, 3]
    speed = np.diff(y) / LOG_PERIOD_S
    cruise = speed[(y[1:] > 0.05) & (y[1:] < 0.45)]  # away from the ramps at both ends
    assert cruise == pytest.approx(0.1, rel=1e-3)  # no stop at the 9 points in between
    # from rest to 100 mm/s at 3 m/s^2 and back: 2 x v / a / 2 longer than at constant speed
    duration = len(samples) * LOG_PERIOD_S
    assert duration == pytest.approx(0.5 / 0.1 + 0.1 / path_motion.ACCEL_M_S2, abs=2 * LOG_PERIOD_S)


def test_fine_points_stop_the_robot_and_zones_do_not(twin_and_robot):
    _, robot = twin_and_robot
    start, blended = run_line(robot, 4, 0.1, 200.0, "z10")
    _, stopped = run_line(robot, 4, 0.1, 200.0, "fine")
    slowest = [
        np.min(np.linalg.norm(np.diff([s.tcp_in_base[:3, 3] for s in run], axis=0), axis=1)[5:-5])
        for run in (blended, stopped)
    ]
    assert slowest[0] / LOG_PERIOD_S > 0.19  # blended: never below 95 % of the speed between the ends
    assert slowest[1] / LOG_PERIOD_S < 0.1  # fine: it stops at every point (a 20 ms step around a stop: ~a t^2)
    assert len(stopped) > len(blended)


def test_a_corner_is_cut_within_its_zone(twin_and_robot):
    _, robot = twin_and_robot
    start = robot.tcp_pose()
    corner = shifted(start, 0.2)
    first, stops = robot.log_next(), robot.stops
    robot.queue_linear(corner, 200.0, "z50", stops)
    robot.queue_linear(shifted(corner, 0.0, 0.2), 200.0, "fine", stops)
    robot.wait_in_position()
    points = np.array([s.tcp_in_base[:3, 3] for s in robot.motion_log(first)])
    distance = np.linalg.norm(points - corner[:3, 3], axis=1).min()
    # the parabola's middle is r / 4 * (1 + cos 90 deg)... for a right angle: |A + B - 2Q| / 4 = r sqrt(2) / 4
    assert distance == pytest.approx(0.05 * np.sqrt(2) / 4, abs=1.5e-3)
    assert np.abs(points[:, 0] - corner[0, 3]).max() < 1e-4  # the corner stays in the plane of the moves


def test_nozzle_switches_where_its_move_starts(twin_and_robot):
    _, robot = twin_and_robot
    start, samples = run_line(robot, 10, 0.05, 100.0, "z10", nozzle_on=range(3, 9))
    y = np.array([s.tcp_in_base[1, 3] for s in samples]) - start[1, 3]
    on = np.array([s.nozzle for s in samples]) == 1
    # on from the start of move 3 (y = 0.10 m) to the start of move 9 (y = 0.40 m), one sample's travel
    assert y[on].min() == pytest.approx(0.10, abs=0.1 * LOG_PERIOD_S + 1e-4)
    assert y[on].max() == pytest.approx(0.40, abs=0.1 * LOG_PERIOD_S + 1e-4)
    assert robot.queue_status().nozzle == 0


def test_stop_drops_the_queue_switches_the_nozzle_off_and_refuses_older_requests():
    with RobotTwin(joints_rad=WORK_JOINTS, time_scale=1.0, seed=3) as twin, AbbRobot(*twin.address) as robot:
        start = robot.tcp_pose()
        stops = robot.stops
        robot.queue_nozzle(True, stops)
        for i in range(1, 9):
            robot.queue_linear(shifted(start, 0.01 * i), 5.0, "z1", stops)  # 16 s of motion
        wait_until(lambda: robot.queue_status().started >= 1, what="the first queued move started")
        assert robot.queue_status().nozzle == 1 and twin.controller.moving
        robot.stop()
        status = robot.queue_status()
        assert (status.queued, status.nozzle) == (0, 0) and not twin.controller.moving
        with pytest.raises(MotionStopped):
            robot.queue_linear(shifted(start, 0.1), 5.0, "z1", stops)  # made before the stop: never sent
        assert robot.queue_status().queued == 0


def test_a_full_queue_waits_for_room_and_takes_every_move():
    with RobotTwin(joints_rad=WORK_JOINTS, time_scale=0.02, seed=3) as twin, AbbRobot(*twin.address) as robot:
        start = robot.tcp_pose()
        stops = robot.stops
        numbers = [robot.queue_linear(shifted(start, 0.005 * i), 100.0, "z1", stops) for i in range(1, 41)]
        robot.wait_in_position()
        assert numbers == list(range(1, 41))
        np.testing.assert_allclose(robot.tcp_pose()[:3, 3], shifted(start, 0.2)[:3, 3], atol=2e-5)
        assert twin.controller.motion_time_s > 0.2 / 0.1


def test_an_interval_from_rest_to_a_stop_takes_the_rest_to_rest_time():
    """A tiny piece from rest to a stop (a resume where the robot stood almost at its move's end): both
    ends at 0 m/s. 2 ds / (v0 + v1) made it take 2e5 s for 0.1 mm (a twin at time scale 0.01 hung on it)."""
    from drivers.robot.path_motion import ACCEL_M_S2, interval_times

    ds = np.array([1e-4, 0.01, 0.01])
    v0, v1 = np.array([0.0, 0.0, 0.2]), np.array([0.0, 0.2, 0.2])
    times = interval_times(ds, v0, v1)
    assert times[0] == pytest.approx(2 * np.sqrt(1e-4 / ACCEL_M_S2))  # 11.5 ms: accelerate half, brake half
    assert times[1:] == pytest.approx([0.1, 0.05])  # moving: constant acceleration between the end speeds
