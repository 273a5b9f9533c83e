"""Robot and PLC driver figures on loopback: request round trips, move overhead, stop reaction.

`.venv/bin/python -m bench drivers`. The robot figures are the client + twin over TCP (the IRC5's
own RAPID latency, a few ms per request, comes on top); the PLC figures are pymodbus's client against
our Modbus server, over TCP and over a socat pseudo-terminal pair at 19200 baud (RTU).
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cellctl.errors import RobotError

if TYPE_CHECKING:
    from pymodbus.client import ModbusSerialClient, ModbusTcpClient


def _percentiles(samples_s: list[float]) -> str:
    ms = np.array(samples_s) * 1000.0
    return f"median {np.median(ms):.3f} ms, p95 {np.percentile(ms, 95):.3f} ms, max {ms.max():.3f} ms (n={len(ms)})"


def bench_robot() -> None:
    from drivers.robot.client import AbbRobot
    from drivers.robot.twin import RobotTwin

    joints = np.radians([0.0, 10.0, 10.0, 0.0, 60.0, 0.0])
    with RobotTwin(joints_rad=joints, time_scale=0.0) as twin, AbbRobot(*twin.address) as robot:
        for _ in range(50):
            robot.ping()
        pings = [robot.ping() for _ in range(1000)]
        print(f"robot PING round trip:        {_percentiles(pings)}")
        poses = []
        for _ in range(500):
            start = time.perf_counter()
            robot.tcp_pose()
            poses.append(time.perf_counter() - start)
        print(f"robot POSE round trip:        {_percentiles(poses)}")
        home = robot.tcp_pose()
        moves = []
        rng = np.random.default_rng(0)
        for _ in range(200):
            target = home.copy()
            target[:3, 3] += rng.uniform(-0.1, 0.1, 3)
            start = time.perf_counter()
            robot.move_linear(target, 1000)
            moves.append(time.perf_counter() - start)
        print(f"robot ML (instant twin) trip: {_percentiles(moves)}  (includes the twin's path planning)")

    # Stop reaction at real robot time: from stop() to the twin standing still and the move raising.
    with RobotTwin(joints_rad=joints, time_scale=1.0) as twin, AbbRobot(*twin.address) as robot:
        reactions = []
        for i in range(10):
            target = robot.tcp_pose()
            target[:3, 3] += [0.0, 0.3 if i % 2 == 0 else -0.3, 0.0]
            motion = robot.start_linear(target, 250)
            while not twin.controller.moving:
                time.sleep(0.001)
            time.sleep(0.05)
            start = time.perf_counter()
            robot.stop()
            with contextlib.suppress(RobotError):
                motion.wait()
            reactions.append(time.perf_counter() - start)
            assert not twin.controller.moving
        print(f"robot STOP to standing (twin): {_percentiles(reactions)}  (budget 500 ms incl. braking)")


def _timed_reads(client: ModbusTcpClient | ModbusSerialClient, n: int) -> list[float]:
    """Seconds each of n reads of the 16 input registers takes."""
    reads = []
    for _ in range(n):
        start = time.perf_counter()
        client.read_input_registers(0, count=16, device_id=1)
        reads.append(time.perf_counter() - start)
    return reads


def bench_plc() -> None:
    from pymodbus.client import ModbusSerialClient, ModbusTcpClient

    from drivers.plc.server import ModbusPlcServer

    with ModbusPlcServer("tcp", host="127.0.0.1", port=0) as plc:
        if plc.address is None:
            raise RuntimeError("the Modbus TCP server bound no address")
        client = ModbusTcpClient("127.0.0.1", port=plc.address[1])
        client.connect()  # type: ignore[no-untyped-call]  # unannotated in pymodbus 3.16
        print(f"Modbus TCP read 16 input regs: {_percentiles(_timed_reads(client, 500))}")
        takes = []
        for _ in range(200):
            start = time.perf_counter()
            client.write_register(0, 2, device_id=1)
            while plc.take_command() != 2:
                time.sleep(0.0001)
            takes.append(time.perf_counter() - start)
        print(f"Modbus TCP command write->taken: {_percentiles(takes)}")
        client.close()  # type: ignore[no-untyped-call]  # unannotated in pymodbus 3.16

    if shutil.which("socat") is None:
        print("Modbus RTU: socat missing, skipped")
        return
    with tempfile.TemporaryDirectory() as folder:
        a, b = Path(folder) / "a", Path(folder) / "b"
        socat = subprocess.Popen(
            ["socat", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            while not (a.exists() and b.exists()):
                time.sleep(0.01)
            with ModbusPlcServer("rtu", serial_port=str(a), baudrate=19200, parity="N") as _plc:
                serial = ModbusSerialClient(str(b), baudrate=19200, parity="N", timeout=1)
                serial.connect()
                reads = _timed_reads(serial, 50)
                serial.close()  # type: ignore[no-untyped-call]  # unannotated in pymodbus 3.16
            print(f"Modbus RTU 19200 read 16 regs: {_percentiles(reads)}  (pty: no baud-rate pacing)")
        finally:
            socat.terminate()
            socat.wait(timeout=5)


def main() -> None:
    bench_robot()
    bench_plc()
    print(f"threads alive after the benchmark: {threading.active_count()} (1 = nothing leaked)")


if __name__ == "__main__":
    main()
