"""The PLC twin's concrete pump (holding register 3, pump ready) and `cellctl sim plc`'s pump options,
against the daemon's Modbus server over loopback."""

from __future__ import annotations

import pytest
from harness import wait_until

from drivers.plc import registers
from drivers.plc.server import ModbusPlcServer


@pytest.fixture
def server():
    with ModbusPlcServer("tcp", host="127.0.0.1", port=0) as plc:
        yield plc


def test_the_plc_twins_pump_reports_ready_once_primed_and_can_stop(server):
    from drivers.plc.twin import PlcTwin

    with PlcTwin("127.0.0.1", server.address[1], heartbeat_period_s=0.05, pump_prime_s=1.0) as plc:
        assert server.holding_registers()[registers.PUMP_READY] == 0  # priming
        wait_until(lambda: server.holding_registers()[registers.PUMP_READY] == 1)
        assert plc.pump_ready
        plc.set_pump_ready(False)  # the pump stops: written at once, and kept so by the heartbeat
        assert server.holding_registers()[registers.PUMP_READY] == 0
        beat = server.plc_heartbeat()
        wait_until(lambda: server.plc_heartbeat() != beat)
        assert server.holding_registers()[registers.PUMP_READY] == 0
    with pytest.raises(ValueError, match="pump_prime_s must be a finite number of seconds >= 0, got -1"):
        PlcTwin("127.0.0.1", server.address[1], pump_prime_s=-1)


def test_cellctl_sim_plc_has_a_ready_pump_unless_told_otherwise(server, capsys):
    from cellctl.cli import main

    port = str(server.address[1])
    assert main(["sim", "plc", "--port", port, "--no-pump"]) == 0
    assert server.holding_registers()[registers.PUMP_READY] == 0
    assert "pump not ready" in capsys.readouterr().out
    assert main(["sim", "plc", "--port", port]) == 0  # the default: ready at once
    assert server.holding_registers()[registers.PUMP_READY] == 1
    assert "pump ready" in capsys.readouterr().out
    assert main(["sim", "plc", "--port", port, "--pump-prime-s", "inf"]) == 2
    assert "--pump-prime-s must be a finite number of seconds >= 0, got inf" in capsys.readouterr().err
