"""The ABB robot driver: a client of the RAPID socket server (rapid/CellctlServer.mod, PROTOCOL.md).

Implements ``drivers.protocols.Robot``. One TCP connection; a reader thread matches replies to
requests by sequence number, so a caller can wait on a move while another thread asks for the pose
or stops the robot. A move returns when the robot is in position (zone ``fine``), or when the
controller has taken it into its path (any other zone); ``start_linear`` / ``start_joint`` return a
``Motion`` to wait on instead.

Faults, and what the client does: no connection -> RobotError after ``connect_timeout_s``; the
connection drops -> RobotError naming the request (the controller stops the robot when its client
goes); no reply in time or a malformed reply -> the client sends STOP, drops the connection (the
controller stops on that too) and raises RobotError; a refused request -> RobotError with the
controller's code and reason (the robot did not move). The next request reconnects.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cellctl.errors import RobotError
from drivers.protocols import LogSample, QueuedRobot, QueueStatus
from drivers.robot import protocol
from drivers.robot.protocol import Message, ProtocolError

log = logging.getLogger(__name__)

_STOP_REPLY_S = 1.0
_RETRY_S = 0.2
_QUEUE_POLL_S = 0.02  # while the controller's move queue is full
_LOG_IN_FLIGHT = 64  # LOG requests sent before their replies


class MotionStopped(RobotError):
    """A move ended early because of a STOP (ours, e.g. for a PackML Hold, or another client's): not a fault."""


class QueueFull(RobotError):
    """The controller's move queue has no free slot (ERR FULL): nothing was queued; try again later."""


def _linear_fields(
    tcp_in_base: ArrayLike, speed: Callable[[float], str], speed_mm_s: float, zone: str, what: str
) -> tuple[list[str], str]:
    """A linear move's fields (pose, speed by `speed`, zone) and its target as "[x, y, z] mm"; bad
    values are RobotError "what: ..."."""
    try:
        fields = [*protocol.pose_fields(tcp_in_base, 5), speed(speed_mm_s), protocol.zone_field(zone)]
    except (ProtocolError, ValueError) as error:
        raise RobotError(f"{what}: {error}") from None
    x, y, z = (float(v) for v in fields[:3])
    return fields, f"[{x:.1f}, {y:.1f}, {z:.1f}] mm"


class Motion:
    """A move sent to the controller; ``wait`` returns once it is in position (or queued, for a zone)."""

    def __init__(self, robot: AbbRobot, future: Future[Message], description: str, timeout_s: float) -> None:
        self._robot = robot
        self._future = future
        self.description = description
        self._timeout_s = timeout_s

    def done(self) -> bool:
        return self._future.done()

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until the controller answers; RobotError if it refused, stopped or lost the move."""
        self._robot._result(self._future, self.description, self._timeout_s if timeout_s is None else timeout_s)


class AbbRobot:
    """``Robot`` over the cellctl line protocol to an IRC5 (or the twin)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 1025,
        *,
        connect_timeout_s: float = 5.0,
        reply_timeout_s: float = 2.0,
        move_timeout_s: float = 120.0,
        connect: bool = True,
    ) -> None:
        self.host = host
        self.port = port
        self.connect_timeout_s = connect_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.move_timeout_s = move_timeout_s
        self.controller_name = ""
        self._sock: socket.socket | None = None
        self._reader: threading.Thread | None = None
        self._lock = threading.RLock()  # connection state and the pending table
        self._send_lock = threading.Lock()
        self._pending: dict[int, tuple[str, Future[Message]]] = {}
        self._next_seq = 1
        self._tool: NDArray[Any] | None = None
        self._motion: Future[Message] | None = None  # the move whose reply is outstanding (the controller is busy)
        self._closed = False
        self.version = ""  # the controller's protocol version (PING)
        self.stops = 0  # stop() calls so far: queued requests made for an earlier count are refused
        self._queue_lock = threading.Lock()  # a queued request and a stop never cross
        if connect:
            self.connect()

    @property
    def connected(self) -> bool:
        return self._sock is not None

    @property
    def where(self) -> str:
        return f"robot controller {self.host}:{self.port}"

    # ------------------------------------------------------------ connection

    def connect(self) -> None:
        """Connect (retrying until connect_timeout_s), check the protocol version, restore the tool."""
        with self._lock:
            if self._sock is not None:
                return
            self._closed = False
            deadline = time.monotonic() + self.connect_timeout_s
            while True:
                remaining = deadline - time.monotonic()
                try:
                    sock = socket.create_connection((self.host, self.port), timeout=max(remaining, 0.05))
                    break
                except OSError as error:
                    if time.monotonic() + _RETRY_S >= deadline:
                        reason = error.strerror or str(error)
                        raise RobotError(
                            f"cannot connect to {self.where} within {self.connect_timeout_s:g} s: {reason} "
                            "(is the CellctlServer RAPID module running?)"
                        ) from None
                    time.sleep(_RETRY_S)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(None)
            self._sock = sock
            self._reader = threading.Thread(target=self._read, args=(sock,), name="robot-reader", daemon=True)
            self._reader.start()
        try:
            fields = self._call("PING", [], self.reply_timeout_s, fault_stop=False)  # nothing of ours moves yet
        except RobotError:
            raise RobotError(
                f"{self.where} accepted the connection but did not answer PING within {self.reply_timeout_s:g} s "
                "(is another client connected? the controller serves one at a time)"
            ) from None
        if not fields or fields[0] not in protocol.VERSIONS:
            self._disconnect()
            raise RobotError(
                f"{self.where} speaks protocol {fields[:1]}, expected version {' or '.join(protocol.VERSIONS)}"
            )
        self.version = fields[0]
        self.controller_name = " ".join(fields[1:])
        if self._tool is not None:
            self._call("TOOL", protocol.pose_fields(self._tool, 6), self.reply_timeout_s)
        log.info("connected to %s (%s)", self.where, self.controller_name or "?")

    def close(self) -> None:
        self._closed = True
        self._disconnect()

    def __enter__(self) -> AbbRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _disconnect(self, why: str = "connection closed by the client") -> None:
        with self._lock:
            sock, self._sock = self._sock, None
            pending, self._pending = self._pending, {}
            self._motion = None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                sock.close()
        for word, future in pending.values():
            if not future.done():
                future.set_exception(RobotError(f"{why} ({word} had no reply)"))

    # ------------------------------------------------------------ Robot protocol

    def move_linear(self, tcp_in_base: NDArray[Any], speed_mm_s: float, zone: str = "fine") -> None:
        self.start_linear(tcp_in_base, speed_mm_s, zone).wait()

    def move_joint(self, joints_rad: NDArray[Any], speed_mm_s: float, zone: str = "fine") -> None:
        self.start_joint(joints_rad, speed_mm_s, zone).wait()

    def start_linear(self, tcp_in_base: ArrayLike, speed_mm_s: float, zone: str = "fine") -> Motion:
        """Send a linear move of the active TCP and return at once; ``Motion.wait`` blocks until done."""
        fields, where = _linear_fields(tcp_in_base, protocol.speed_field, speed_mm_s, zone, "move_linear")
        return self._start_motion("ML", fields, f"ML to {where}")

    def start_joint(self, joints_rad: ArrayLike, speed_mm_s: float, zone: str = "fine") -> Motion:
        try:
            fields = [*protocol.joint_fields(joints_rad), protocol.speed_field(speed_mm_s), protocol.zone_field(zone)]
        except (ProtocolError, ValueError) as error:
            raise RobotError(f"move_joint: {error}") from None
        degrees = ", ".join(f"{float(v):.1f}" for v in fields[:6])
        return self._start_motion("MJ", fields, f"MJ to [{degrees}] deg")

    def wait_in_position(self) -> None:
        """Block until every queued move is done and the robot stands (WaitRob \\InPos)."""
        self._result(self._submit("WAIT", [], motion=True), "WAIT", self.move_timeout_s)

    def tcp_pose(self) -> NDArray[Any]:
        fields = self._call("POSE", [], self.reply_timeout_s)
        return self._parsed(protocol.parse_pose, fields, "POSE")

    def joints(self) -> NDArray[Any]:
        fields = self._call("JNTS", [], self.reply_timeout_s)
        return self._parsed(protocol.parse_joints, fields, "JNTS")

    def set_tool(self, tool_in_flange: NDArray[Any]) -> None:
        tool = np.asarray(tool_in_flange, float)
        try:
            fields = protocol.pose_fields(tool, 6)
        except (ProtocolError, ValueError) as error:
            raise RobotError(f"set_tool: {error}") from None
        self._call("TOOL", fields, self.reply_timeout_s)
        self._tool = tool.copy()

    def stop(self) -> None:
        """Stop at once; a pending move's wait raises RobotError 'stopped'. Works while a move executes.

        Queued moves are dropped and the nozzle goes off; a queued request made for an earlier ``stops``
        count is refused from now on (MotionStopped), so a step cannot queue behind a Hold's STOP."""
        with self._queue_lock:
            self.stops += 1
        if self._sock is None:
            return  # no connection: the controller already stopped when its client dropped
        try:
            self._call("STOP", [], self.reply_timeout_s, fault_stop=False)
        except RobotError:
            # The stop itself failed: dropping the connection makes the controller stop the robot.
            self._disconnect("connection dropped after a failed STOP")
            raise

    # ------------------------------------------------------------ version 2: queued moves and the log

    def queue_linear(self, tcp_in_base: ArrayLike, speed_mm_s: float, zone: str, stops_seen: int) -> int:
        """Queue a blended MoveL (MQ); returns its number once queued. Waits (polling) while the
        controller's queue is full. stops_seen: ``stops`` when the caller began; MotionStopped if a stop came since."""
        fields, where = _linear_fields(tcp_in_base, protocol.queued_speed_field, speed_mm_s, zone, "queue_linear")
        reply = self._queued("MQ", fields, f"MQ to {where}", stops_seen)
        return self._parsed_int(reply, 0, "MQ")

    def queue_nozzle(self, on: bool, stops_seen: int) -> None:
        """Queue a nozzle switch (NOZ): the output takes the value where the next queued move starts."""
        self._queued("NOZ", ["1" if on else "0"], f"NOZ {int(on)}", stops_seen)

    def queue_status(self) -> QueueStatus:
        """QS: which queued move the robot is on, how many wait, the nozzle output."""
        fields = self._call("QS", [], self.reply_timeout_s)
        values = [self._parsed_int(fields, k, "QS") for k in range(4)]
        return QueueStatus(*values)

    def log_info(self) -> tuple[int, float]:
        """LOGI: the index the controller's motion log gives its next sample, and its sampling period (s of
        motion; the controller's, e.g. the IRC5 timer's)."""
        fields = self._call("LOGI", [], self.reply_timeout_s)
        next_index, period_ms = self._parsed_int(fields, 0, "LOGI"), self._parsed_int(fields, 1, "LOGI")
        if period_ms <= 0:
            self._fault(f"malformed LOGI reply from {self.where}: sampling period {period_ms} ms", True)
        return next_index, period_ms / 1000.0

    def log_next(self) -> int:
        """The index the controller's motion log gives its next sample (LOGI)."""
        return self.log_info()[0]

    def motion_log(self, start: int, stop: int | None = None) -> list[LogSample]:
        """Samples start .. stop-1 of the motion log (stop: the next one now); LOG requests pipelined."""
        stop = self.log_next() if stop is None else stop
        samples: list[LogSample] = []
        for first in range(start, stop, _LOG_IN_FLIGHT):
            indices = range(first, min(first + _LOG_IN_FLIGHT, stop))
            futures = [self._submit("LOG", [str(i % protocol.LOG_INDEX_MODULO)]) for i in indices]
            for index, future in zip(indices, futures, strict=True):
                fields = self._result(future, f"LOG {index}", self.reply_timeout_s)
                pose = self._parsed(protocol.parse_pose, fields[1:8], "LOG")
                samples.append(LogSample(index, pose, self._parsed_int(fields, 8, "LOG")))
        return samples

    def set_load(self, mass_kg: float, cog_in_flange_m: ArrayLike) -> None:
        """The active tool's load (LOAD): mass and centre of gravity in tool0."""
        try:
            cog = [protocol.format_mm(1000.0 * float(v)) for v in np.asarray(cog_in_flange_m, float).reshape(3)]
        except (ProtocolError, ValueError) as error:
            raise RobotError(f"set_load: {error}") from None
        if not mass_kg > 0:
            raise RobotError(f"set_load: mass {mass_kg} kg, expected > 0")
        self._call("LOAD", [f"{mass_kg:.2f}", *cog], self.reply_timeout_s)

    def load_module(self, file_name: str) -> None:
        """LOADMOD: the controller loads the RAPID module file from its disk (HOME:), after its syntax check;
        RobotError with the controller's line (``ERR SYNTAX file:line what`` from the twin) if it refuses it."""
        if not protocol.MODULE_FILE.match(file_name):
            raise RobotError(f"load_module: {file_name!r} is not a module file name (NAME.mod, no folders)")
        self._call("LOADMOD", [file_name], self.move_timeout_s)

    def run_routine(self, routine: str, timeout_s: float | None = None) -> None:
        """RUN: a loaded routine as one motion request; returns when it has returned (its last move done).
        MotionStopped if a STOP ended it."""
        if not protocol.ROUTINE_NAME.match(routine):
            raise RobotError(f"run_routine: {routine!r} is not a RAPID routine name")
        future = self._submit("RUN", [routine], motion=True)
        self._result(future, f"RUN {routine}", self.move_timeout_s if timeout_s is None else timeout_s)

    def _queued(self, word: str, fields: list[str], description: str, stops_seen: int) -> tuple[str, ...]:
        """A queue request; waits for a free slot; never sent after a stop the caller has not seen."""
        while True:
            with self._queue_lock:
                if self.stops != stops_seen:
                    raise MotionStopped(f"{description}: not queued, the robot was stopped (STOP) since")
                future = self._submit(word, fields)
            try:
                return self._result(future, description, self.reply_timeout_s)
            except QueueFull:
                time.sleep(_QUEUE_POLL_S)

    def _parsed_int(self, fields: tuple[str, ...], index: int, word: str) -> int:
        try:
            return int(fields[index])
        except (ValueError, IndexError):
            self._fault(f"malformed {word} reply from {self.where}: {' '.join(fields)[:40]!r}", True)
            raise  # unreachable: _fault raises

    def ping(self) -> float:
        """Round-trip time of one request (seconds)."""
        start = time.perf_counter()
        self._call("PING", [], self.reply_timeout_s)
        return time.perf_counter() - start

    # ------------------------------------------------------------ requests

    def _start_motion(self, word: str, fields: list[str], description: str) -> Motion:
        with self._lock:
            if self._motion is not None and not self._motion.done():
                raise RobotError(f"{description}: the previous move has not finished (wait for it or stop)")
        future = self._submit(word, fields, motion=True)
        return Motion(self, future, description, self.move_timeout_s)

    def _call(self, word: str, fields: list[str], timeout_s: float, fault_stop: bool = True) -> tuple[str, ...]:
        return self._result(self._submit(word, fields), word, timeout_s, fault_stop)

    def _submit(self, word: str, fields: list[str], motion: bool = False) -> Future[Message]:
        if self._closed:
            raise RobotError(f"{self.where}: the driver is closed")
        if self._sock is None:
            self.connect()
        future: Future[Message] = Future()
        with self._lock:
            sock = self._sock
            if sock is None:
                raise RobotError(f"{self.where}: not connected")
            seq = self._next_seq
            while seq in self._pending:
                seq = (seq + 1) % protocol.SEQ_MODULO
            self._next_seq = (seq + 1) % protocol.SEQ_MODULO
            line = protocol.encode(seq, word, *fields)
            self._pending[seq] = (word, future)
            if motion:
                self._motion = future
        try:
            with self._send_lock:
                sock.sendall(line)
        except OSError as error:
            self._disconnect(f"connection to {self.where} lost while sending {word}: {error.strerror or error}")
        return future

    def _result(
        self, future: Future[Message], description: str, timeout_s: float, fault_stop: bool = True
    ) -> tuple[str, ...]:
        try:
            message: Message = future.result(timeout=timeout_s)
        except FutureTimeout:
            self._fault(f"no reply to {description} from {self.where} within {timeout_s:g} s", fault_stop)
        except RobotError as error:
            raise RobotError(f"{description}: {error}") from None
        if message.word == "OK":
            return message.fields
        code = message.fields[0] if message.fields else "?"
        text = " ".join(message.fields[1:])
        if code == "FULL":
            raise QueueFull(f"{self.where}: {description} not queued: the move queue is full")
        if code == "STOPPED":
            raise MotionStopped(f"{description} was stopped before it finished (STOP); the robot stands where it is")
        raise RobotError(f"{self.where} refused {description}: {code} {text}".rstrip())

    def _fault(self, why: str, send_stop: bool) -> None:
        """A protocol fault: stop the robot as far as we can, drop the link, raise RobotError."""
        log.error("%s; stopping the robot and dropping the connection", why)
        if send_stop:
            with contextlib.suppress(RobotError):
                self._call("STOP", [], _STOP_REPLY_S, fault_stop=False)
        self._disconnect(why)
        raise RobotError(f"{why}; sent STOP and dropped the connection (the controller stops without its client)")

    def _parsed(
        self, parse: Callable[[tuple[str, ...]], NDArray[Any]], fields: tuple[str, ...], word: str
    ) -> NDArray[Any]:
        try:
            return parse(fields)
        except ProtocolError as error:
            self._fault(f"malformed {word} reply from {self.where}: {error}", True)
            raise  # unreachable: _fault raises

    def _read(self, sock: socket.socket) -> None:
        """The reader thread: split lines, hand each reply to the request with its sequence number."""
        buffer = b""
        why = f"connection to {self.where} lost"
        try:
            while True:
                try:
                    chunk = sock.recv(1024)
                except OSError as error:
                    why = f"connection to {self.where} lost: {error.strerror or error}"
                    break
                if not chunk:
                    why = f"connection to {self.where} closed by the controller"
                    break
                buffer += chunk
                if b"\n" not in buffer and len(buffer) > protocol.MAX_LINE_BYTES:
                    why = f"malformed reply from {self.where}: {buffer[:40]!r}... has no end of line"
                    self._send_stop_quietly(sock)
                    break
                while b"\n" in buffer:
                    line, buffer = buffer.split(b"\n", 1)
                    try:
                        message = protocol.decode(line)
                        if message.word not in ("OK", "ERR"):
                            raise ProtocolError(f"reply word {message.word!r} is neither OK nor ERR")
                    except ProtocolError as error:
                        why = f"malformed reply from {self.where}: {error}"
                        self._send_stop_quietly(sock)
                        return
                    with self._lock:
                        entry = self._pending.pop(message.seq, None)
                        if entry is not None and self._motion is entry[1]:
                            self._motion = None
                    if entry is None:
                        log.warning("%s: ignored a late or unexpected reply %r", self.where, line[:60])
                        continue
                    entry[1].set_result(message)
        finally:
            if self._sock is sock:
                log.warning("%s", why)
                self._disconnect(why)

    def _send_stop_quietly(self, sock: socket.socket) -> None:
        with contextlib.suppress(OSError), self._send_lock:
            sock.sendall(protocol.encode(0, "STOP"))


if TYPE_CHECKING:  # mypy checks the driver against the protocol the cell uses
    _robot: type[QueuedRobot] = AbbRobot
