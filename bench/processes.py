"""Helpers the benchmarks that start servers and processes share: a free TCP port, /proc status."""

from __future__ import annotations

import socket
from pathlib import Path


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on at host just now (the OS's pick for a bind to port 0)."""
    with socket.socket() as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


def proc_status(pid: int, key: str) -> float:
    """A numeric field of /proc/PID/status (VmRSS in kB, Threads, ...); NaN when it is not there."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return float(line.split()[1])
    return float("nan")
