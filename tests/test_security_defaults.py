"""The real-cell example and the RAPID server take a hostile network: every listener bound to one address,
allow-lists for the PLC link and the robot server, no live Rerun server open to everyone."""

from __future__ import annotations

import ipaddress
import re

import pytest

from cellctl.config import DEFAULT_CONFIG, PROJECT_DIR, load_config

EXAMPLE = DEFAULT_CONFIG.parent / "example-real-cell.yaml"
RAPID = PROJECT_DIR / "drivers" / "robot" / "rapid" / "CellctlServer.mod"
ANY = {"0.0.0.0", "::", ""}


def rapid_routine(text: str, name: str) -> str:
    match = re.search(rf"^\s*PROC {name}\(\)\n(.*?)^\s*ENDPROC", text, re.M | re.S)
    assert match, f"{RAPID.name}: no PROC {name}"
    return match.group(1)


def test_real_cell_example_binds_one_address_and_names_its_plc_clients():
    config = load_config(EXAMPLE)
    assert config.plc.transport == "tcp" and config.plc.host not in ANY
    ipaddress.ip_address(config.plc.host)
    assert config.plc.allowed_clients, "a real cell's Modbus server must name its clients"
    for client in config.plc.allowed_clients:
        network = ipaddress.ip_network(client, strict=False)
        assert not network.is_unspecified and network.num_addresses <= 256, client
    # Rerun: the file always; a live server only when asked, and then on the configured address
    assert not config.rerun.serve or config.rerun.bind not in ANY
    assert config.rerun.connect is None


def test_rapid_server_serves_only_the_cell_pc():
    text = RAPID.read_text()
    declared = re.search(r'^\s*CONST string CLIENT_IP := "([^"]+)";', text, re.M)
    assert declared, "CellctlServer.mod declares no CLIENT_IP"
    client_ip = ipaddress.ip_address(declared.group(1))
    assert str(client_ip) == load_config(EXAMPLE).plc.host  # the cell PC of the example network
    accept = rapid_routine(text, "AcceptClient")
    lines = [line.split("!")[0].strip() for line in accept.splitlines()]
    code = [line for line in lines if line]
    at = next(i for i, line in enumerate(code) if line.startswith("SocketAccept"))
    assert "\\ClientAddress:=sClientIp" in code[at]
    check = next(i for i, line in enumerate(code) if "CLIENT_IP" in line)
    assert check > at and "sClientIp" in code[check]
    # a refused client is closed and accepting goes on, before anything of the connection is used
    refused = code[check:]
    assert any(line.startswith("SocketClose sClient") for line in refused[: refused.index("ENDIF")])
    assert code[at - 1].startswith("WHILE NOT") and "ENDWHILE" in refused
    assert all("ClearRawBytes" not in line and "ReadLine" not in line for line in code[: code.index("ENDWHILE")])


def test_safety_section_says_what_cellctl_is_not_and_cites_the_live_numbers():
    from cellctl.cell.daemon import Alarm
    from drivers.plc import registers

    text = (PROJECT_DIR / "docs" / "safety.md").read_text()
    assert "**cellctl is no safety function.**" in text
    for duty in ("Emergency stop", "door interlocks", "SafeMove", "safety PLC", "enabling device"):
        assert duty in text, duty
    # the numbers it cites are the code's
    cited = {int(n): what for n, what in re.findall(r"alarm (\d) \((\w+)\)", text)}
    assert cited == {2: "robot"}
    assert f"alarm {Alarm.HEARTBEAT})" in text and f"alarm {Alarm.METHOD} " in text
    assert f"alarm {Alarm.INTERRUPTED})" in text
    assert f"Input register {registers.HEARTBEAT} (cellctl's heartbeat)" in text
    assert f"holding register {registers.PLC_HEARTBEAT})" in text
    assert f"holding register {registers.COMMAND} = {int(registers.Command.START)}" in text
    for setting in ("plc.allowed_clients", "plc.host", "rerun.bind", "plc.heartbeat_timeout_s", "spray.clearance_m"):
        section, field = setting.split(".")
        assert f"`{setting}`" in text and hasattr(getattr(load_config(EXAMPLE), section), field), setting


def test_the_examples_allow_list_holds_on_the_wire():
    """The example's plc.allowed_clients, served on loopback: a client from elsewhere is refused; the
    same list with a network (CIDR) that holds the client lets it in."""
    from dataclasses import replace

    from pymodbus.client import ModbusTcpClient
    from pymodbus.exceptions import ModbusException

    from cellctl.cell.devices import plc_server_from_config
    from drivers.plc import registers

    example = load_config(EXAMPLE).plc
    for clients, admitted in ((example.allowed_clients, False), ((*example.allowed_clients, "127.0.0.0/8"), True)):
        config = replace(example, host="127.0.0.1", port=0, allowed_clients=clients)  # the server picks a port
        with plc_server_from_config(config) as plc:
            plc.publish({registers.STATE: 4})
            client = ModbusTcpClient("127.0.0.1", port=plc.address[1], timeout=1, retries=0)
            client.connect()
            try:
                if admitted:
                    assert client.read_input_registers(registers.STATE, count=1, device_id=1).registers == [4]
                else:
                    with pytest.raises((ModbusException, ConnectionError)):
                        client.read_input_registers(registers.STATE, count=1, device_id=1)
            finally:
                client.close()
