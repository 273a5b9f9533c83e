"""The PLC link against real Modbus clients: pymodbus's client and mbpoll, over TCP and serial RTU.

Every check reads registers back through a client on the wire (loopback TCP, or a socat
pseudo-terminal pair for RTU), never the server's memory alone.
"""

from __future__ import annotations

import re
import shutil
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import pytest
from harness import wait_until
from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ModbusException, ModbusIOException

from cellctl.cell.devices import plc_server_from_config
from cellctl.config import PlcConfig
from cellctl.errors import PlcError
from drivers.plc import registers
from drivers.plc.server import ModbusPlcServer
from drivers.protocols import PlcLink


@pytest.fixture
def server():
    with ModbusPlcServer("tcp", host="127.0.0.1", port=0) as plc:
        yield plc


@pytest.fixture
def client(server):
    c = ModbusTcpClient("127.0.0.1", port=server.address[1], timeout=2)
    assert c.connect()
    yield c
    c.close()


def mbpoll(*args: str, timeout_s: float = 10.0) -> subprocess.CompletedProcess:
    return subprocess.run(["mbpoll", *args], capture_output=True, text=True, timeout=timeout_s)


def mbpoll_values(output: str) -> dict[int, int]:
    """mbpoll prints one '[addr]: value' line per register."""
    return {int(a): int(v) for a, v in re.findall(r"^\[(\d+)\]:\s+(-?\d+)", output, re.M)}


def test_server_is_a_plc_link(server):
    assert isinstance(server, PlcLink)


def test_command_written_by_the_plc_is_taken_once_and_cleared(server, client):
    assert not client.write_register(registers.COMMAND, 2, device_id=1).isError()
    assert client.read_holding_registers(registers.COMMAND, count=1, device_id=1).registers == [2]
    assert server.take_command() == 2
    # The daemon cleared it: the PLC reads 0 back, and the taken command appears as last_command.
    assert client.read_holding_registers(registers.COMMAND, count=1, device_id=1).registers == [0]
    assert client.read_input_registers(registers.LAST_COMMAND, count=1, device_id=1).registers == [2]
    assert server.take_command() == 0


def test_recipe_and_heartbeat_written_together_reach_the_daemon(server, client):
    assert server.plc_heartbeat_age_s() >= 0
    client.write_registers(registers.RECIPE, [7, 4242], device_id=1)
    assert server.recipe() == 7
    assert server.plc_heartbeat() == 4242
    assert server.plc_heartbeat_age_s() < 5.0  # just changed (generous: the test may be descheduled)
    assert client.read_holding_registers(0, count=registers.HOLDING_COUNT, device_id=1).registers == [0, 7, 4242, 0]


def test_published_state_is_read_back_as_input_registers(server, client):
    server.publish({registers.STATE: 6, registers.STEP: 3, registers.PROGRESS: 45, registers.HEARTBEAT: 65535})
    server.publish({registers.RESULTS: 1234, registers.RESULTS + 1: -2})  # negatives as two's complement
    values = client.read_input_registers(0, count=8, device_id=1).registers
    assert values == [6, 3, 45, 0, 65535, 0, 1234, 65534]
    # Holding and input registers are separate tables: input 0 is the state, holding 0 the command.
    assert client.read_holding_registers(0, count=1, device_id=1).registers == [0]


def test_publish_refuses_what_the_map_cannot_hold(server):
    with pytest.raises(PlcError, match="input register 64 does not exist"):
        server.publish({registers.INPUT_COUNT: 1})
    with pytest.raises(PlcError, match="does not fit 16 bits"):
        server.publish({registers.RESULTS: 70000})


def test_illegal_addresses_functions_and_values_get_exceptions_and_the_server_stays_up(server, client):
    beyond = client.read_holding_registers(0, count=registers.HOLDING_COUNT + 1, device_id=1)
    assert beyond.isError() and beyond.exception_code == 2  # illegal data address
    assert client.read_input_registers(registers.INPUT_COUNT, count=1, device_id=1).exception_code == 2
    assert client.read_coils(0, count=1, device_id=1).exception_code == 1  # illegal function
    assert client.write_coil(0, True, device_id=1).exception_code == 1
    assert client.read_discrete_inputs(0, count=1, device_id=1).exception_code == 1
    refused = client.write_register(registers.COMMAND, 42, device_id=1)  # not a PackML command
    assert refused.exception_code == 3  # illegal data value
    assert server.take_command() == 0
    # Still serving: a normal request works after all of that.
    assert client.write_register(registers.COMMAND, 3, device_id=1).registers == [3]
    assert server.take_command() == 3


def test_unknown_function_code_gets_an_illegal_function_reply_on_the_wire(server):
    with socket.create_connection(server.address, timeout=2) as raw:
        # MBAP header (transaction 0x1234, protocol 0, length 2, unit 1) + function code 0x41.
        raw.sendall(struct.pack(">HHHBB", 0x1234, 0, 2, 1, 0x41))
        reply = raw.recv(64)
    transaction, protocol_id, length, unit, function, code = struct.unpack(">HHHBBB", reply[:9])
    assert (transaction, protocol_id, unit) == (0x1234, 0, 1)
    assert function == 0x41 | 0x80 and code == 1 and length == 3


def test_other_unit_ids_are_not_this_device(server, client):
    reply = client.read_input_registers(0, count=1, device_id=7)
    assert reply.isError() and reply.exception_code == 0x0B  # gateway target failed to respond
    # Modbus TCP's "this device" ids 0 and 255 are answered like unit 1.
    server.publish({registers.STATE: 11})
    assert client.read_input_registers(0, count=1, device_id=255).registers == [11]


def test_allow_list_refuses_other_client_addresses():
    with ModbusPlcServer("tcp", host="127.0.0.1", port=0, allowed_clients=("192.0.2.10",)) as plc:
        c = ModbusTcpClient("127.0.0.1", port=plc.address[1], timeout=0.5, retries=0)
        c.connect()
        with pytest.raises((ModbusException, ConnectionError)):  # the server closes the connection
            c.read_input_registers(0, count=1, device_id=1)
        c.close()
    with ModbusPlcServer("tcp", host="127.0.0.1", port=0, allowed_clients=("127.0.0.1",)) as plc:
        plc.publish({registers.STATE: 2})
        c = ModbusTcpClient("127.0.0.1", port=plc.address[1], timeout=2)
        c.connect()
        assert c.read_input_registers(0, count=1, device_id=1).registers == [2]
        c.close()


def test_config_builds_the_server_and_a_busy_port_is_a_clear_error(server):
    config = PlcConfig(transport="tcp", host="127.0.0.1", port=server.address[1])
    with pytest.raises(PlcError, match=rf"cannot serve Modbus TCP 127.0.0.1:{server.address[1]}"):
        plc_server_from_config(config)


@pytest.mark.skipif(shutil.which("mbpoll") is None, reason="mbpoll is not installed")
def test_mbpoll_writes_the_command_register_and_reads_the_state(server):
    port = str(server.address[1])
    server.publish({registers.STATE: 4, registers.ALARM: 0, registers.HEARTBEAT: 17})
    wrote = mbpoll("-m", "tcp", "-p", port, "-a", "1", "-0", "-r", "0", "-t", "4", "-1", "127.0.0.1", "2")
    assert wrote.returncode == 0, wrote.stderr
    assert server.take_command() == 2
    read = mbpoll("-m", "tcp", "-p", port, "-a", "1", "-0", "-r", "0", "-c", "6", "-t", "3", "-1", "127.0.0.1")
    assert read.returncode == 0, read.stderr
    assert mbpoll_values(read.stdout) == {0: 4, 1: 0, 2: 0, 3: 0, 4: 17, 5: 2}
    held = mbpoll("-m", "tcp", "-p", port, "-0", "-r", "0", "-c", "3", "-t", "4", "-1", "127.0.0.1")
    assert mbpoll_values(held.stdout) == {0: 0, 1: 0, 2: 0}  # command cleared once taken


@pytest.fixture
def pty_pair(tmp_path: Path):
    """Two linked pseudo-terminals from socat: the server opens one end, the client the other."""
    if shutil.which("socat") is None:
        pytest.skip("socat is not installed")
    server_end, client_end = tmp_path / "plc", tmp_path / "master"
    process = subprocess.Popen(
        ["socat", f"pty,raw,echo=0,link={server_end}", f"pty,raw,echo=0,link={client_end}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 5
    while not (server_end.exists() and client_end.exists()):
        assert time.monotonic() < deadline, "socat did not create the pty pair"
        time.sleep(0.02)
    yield str(server_end), str(client_end)
    process.terminate()
    process.wait(timeout=5)


def test_rtu_over_a_serial_line_with_pymodbus_and_mbpoll(pty_pair):
    server_end, client_end = pty_pair
    # Parity none: Linux pseudo-terminals refuse parity settings (EINVAL); a real RS-485 port takes E.
    with ModbusPlcServer("rtu", serial_port=server_end, baudrate=19200, parity="N") as plc:
        plc.publish({registers.STATE: 6, registers.PROGRESS: 80})
        c = ModbusSerialClient(client_end, baudrate=19200, parity="N", timeout=1, retries=0)
        assert c.connect()
        assert c.read_input_registers(0, count=3, device_id=1).registers == [6, 0, 80]
        assert not c.write_register(registers.COMMAND, 4, device_id=1).isError()
        assert plc.take_command() == 4
        assert c.read_holding_registers(registers.COMMAND, count=1, device_id=1).registers == [0]
        # A frame for another slave on the line gets no answer at all (it is not ours to answer).
        with pytest.raises(ModbusIOException, match="No response"):
            c.read_input_registers(0, count=1, device_id=9)
        c.close()
        if shutil.which("mbpoll") is not None:
            wrote = mbpoll("-m", "rtu", "-b", "19200", "-P", "none", "-a", "1", "-0", "-r", "0", "-t", "4", "-1",
                           client_end, "5")  # fmt: skip
            assert wrote.returncode == 0, wrote.stdout + wrote.stderr
            assert plc.take_command() == 5
            read = mbpoll("-m", "rtu", "-b", "19200", "-P", "none", "-a", "1", "-0", "-r", "0", "-c", "6", "-t", "3",
                          "-1", client_end)  # fmt: skip
            assert mbpoll_values(read.stdout) == {0: 6, 1: 0, 2: 80, 3: 0, 4: 0, 5: 5}


# ------------------------------------------------------------ the PLC twin (a Modbus client playing the PLC)


def test_plc_twin_drives_the_server_like_a_plc(server):
    from drivers.plc.twin import PlcTwin

    with PlcTwin("127.0.0.1", server.address[1], heartbeat_period_s=0.05) as plc:
        first = server.plc_heartbeat()
        wait_until(lambda: server.plc_heartbeat() != first, what="a heartbeat")  # it beats
        assert plc.command("start", recipe=3) == 2
        assert server.recipe() == 3  # the recipe is in place before the command
        assert plc.pending_command() == 2
        taker = threading.Timer(0.1, server.take_command)
        taker.start()
        plc.wait_taken(timeout_s=5)
        taker.join()
        server.publish({registers.STATE: 6, registers.PROGRESS: 12, registers.RESULTS: 441})
        state = plc.read_state()
        assert (state.state_name, state.progress, state.last_command, state.results[0]) == ("Execute", 12, 2, 441)
        assert plc.wait_state("Execute", timeout_s=1).state == 6
        with pytest.raises(ValueError, match="unknown PackML command 'Launch'"):
            plc.command("Launch")
        plc.stop_heartbeat()
        beat = server.plc_heartbeat()
        time.sleep(0.2)
        assert server.plc_heartbeat() == beat  # silent PLC: the daemon's heartbeat timeout will see it


def test_cellctl_sim_plc_sends_a_command_and_prints_the_state(server, capsys):
    from cellctl.cli import main

    server.publish({registers.STATE: 4})
    taker = threading.Thread(target=lambda: server.wait_command(10.0) and server.take_command())  # once written
    taker.start()
    assert main(["sim", "plc", "--port", str(server.address[1]), "--command", "Reset", "--recipe", "2"]) == 0
    taker.join()
    assert server.recipe() == 2
    out = capsys.readouterr()
    assert "command Reset taken" in out.err
    assert "state Idle step 0 progress 0% alarm 0 heartbeat 0 last_command 1" in out.out
    assert main(["sim", "plc", "--port", str(server.address[1]), "--command", "Fly"]) == 2  # one clear line


def test_cellctl_sim_plc_waits_for_a_daemon_that_is_not_serving_yet(capsys):
    from cellctl.cli import main

    holder = socket.socket()  # bound, not listening: a connection is refused, as before `cellctl run` serves
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    done = threading.Event()

    def serve_late() -> None:
        time.sleep(1.0)
        holder.close()
        with ModbusPlcServer("tcp", host="127.0.0.1", port=port) as late:
            late.publish({registers.STATE: registers.State.IDLE})
            if late.wait_command(20.0):
                late.take_command()
            done.wait(30.0)

    serving = threading.Thread(target=serve_late)
    serving.start()
    try:
        assert main(["sim", "plc", "--port", str(port), "--command", "Reset", "--wait", "20"]) == 0
    finally:
        done.set()
        serving.join()
    assert "command Reset taken" in capsys.readouterr().err
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))  # nothing will serve here
    with holder:
        assert main(["sim", "plc", "--port", str(holder.getsockname()[1]), "--wait", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot connect" in err[0] and "within 0 s (is `cellctl run` serving there?)" in err[0]


def test_cellctl_sim_plc_watch_ends_once_the_recipe_comes_to_rest(server, capsys):
    from cellctl.cli import main

    server.publish({registers.STATE: registers.State.IDLE})

    def run_recipe() -> None:
        if server.wait_command(10.0):
            server.take_command()
            server.publish({registers.STATE: registers.State.EXECUTE})
            time.sleep(0.5)
            server.publish({registers.STATE: registers.State.COMPLETE})

    daemon = threading.Thread(target=run_recipe)
    daemon.start()
    codes: list[int] = []
    argv = ["sim", "plc", "--port", str(server.address[1]), "--recipe", "1", "--command", "Start", "--watch", "600"]
    watching = threading.Thread(target=lambda: codes.append(main(argv)))
    watching.start()
    watching.join(60.0)  # a bound on the wait (the watch asked 600 s), not a figure
    daemon.join()
    assert not watching.is_alive() and codes == [0]
    states = [line.split()[1] for line in capsys.readouterr().out.splitlines()]
    assert states[-1] == "Complete" and "Execute" in states


def test_wait_command_wakes_when_the_plc_writes_and_times_out_otherwise(server, client):
    assert server.wait_command(0.05) is False
    writer = threading.Timer(0.1, lambda: client.write_register(registers.COMMAND, 4, device_id=1))
    writer.start()
    assert server.wait_command(5.0) is True  # woken by the write, well before 5 s
    writer.join()
    assert server.take_command() == 4
    assert server.wait_command(0.01) is False  # taken: nothing pending any more
