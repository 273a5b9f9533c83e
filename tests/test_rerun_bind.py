"""Rerun's listeners bind rerun.bind (no 0.0.0.0 behind the config's back); the recording names the build."""

from __future__ import annotations

import socket
import urllib.request

import pytest

from bench.processes import free_port
from cellctl.cell import rerun_log
from cellctl.cell.rerun_log import Recorder
from cellctl.version import build_info


def accepts(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=2):
            return True
    except OSError:
        return False


def test_web_viewer_and_grpc_server_listen_only_on_the_configured_address(tmp_path):
    # Linux routes all of 127/8 to loopback: a listener on 0.0.0.0 answers 127.0.0.2, one on 127.0.0.1 not.
    if not accepts_anywhere_probe():
        pytest.skip("this machine's loopback does not answer 127.0.0.2")
    grpc_port, web_port = free_port(), free_port()
    recorder = Recorder(
        tmp_path, "0001-bind", ["cam0"], serve=True, bind="127.0.0.1", grpc_port=grpc_port, web_port=web_port
    )
    try:
        assert recorder.uri is not None
        assert accepts("127.0.0.1", grpc_port) and not accepts("127.0.0.2", grpc_port)
        assert accepts("127.0.0.1", web_port) and not accepts("127.0.0.2", web_port)
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10) as page:
            assert b"<html" in page.read(4096).lower()  # it is the web viewer
        recorder.log_state("Idle")
    finally:
        recorder.close()
        rerun_log.stop_web_viewers()
    assert not accepts("127.0.0.1", web_port)  # ended with the process's viewers


def accepts_anywhere_probe() -> bool:
    """A listener on 0.0.0.0 is reachable at 127.0.0.2 here (what the test above tells apart)."""
    with socket.socket() as server:
        server.bind(("0.0.0.0", 0))
        server.listen()
        return accepts("127.0.0.2", server.getsockname()[1])


def test_recording_carries_version_and_commit(tmp_path):
    from rerun.chunk import RrdReader

    recorder = Recorder(tmp_path, "0002-build", ["cam0"])
    recorder.log_state("Idle")
    recorder.close()
    values: dict[str, object] = {}
    for chunk in RrdReader(tmp_path / "recording.rrd").stream().to_chunks():
        if chunk.entity_path == "/__properties/cellctl":
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                key = name.split(":")[-1]
                if key in ("version", "commit"):
                    values[key] = batch.column(name).to_pylist()[0][0]
    assert values == build_info()
