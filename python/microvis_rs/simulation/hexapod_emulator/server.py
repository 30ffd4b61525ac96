"""The emulated controller behind a TCP socket: :class:`HexapodEmulator`, served by one background
thread on ``selectors`` (no busy wait), and ``microvis hexapod-sim`` (:func:`serve_forever`).

- Up to ``max_clients`` connections are served at once (default 2, so an emergency ``HLT`` gets
  through while the servo is connected); a further one is refused as a C-887 refuses one TCP client
  too many: it executes nothing, only ``CSV?`` and ``*IDN?`` are answered and ``ERR?`` says 1090
  (too many connections), so PIPython raises that error at its first command. A client silent for
  ``idle_timeout_s`` is disconnected, which frees its slot.
- Commands run one at a time in arrival order, each ``command_latency_s`` after the controller is
  free (its effect and its reply both wait). On a virtual clock the latency advances the clock
  (``clock.sleep``) instead. Connection timeouts always run on the wall clock.
- A client that disconnects mid-move does not stop the move: the controller finishes it, like a
  real one that has already accepted the command. Errors go to one latched register shared by all
  connections.
- A fault while serving one connection closes that connection only; the server keeps serving.
"""

from __future__ import annotations

import errno
import selectors
import signal
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from ...clock import WALL_CLOCK, RigClock
from ..gcs_protocol import CODEPAGE, GcsErrorCode, RequestParser, format_reply
from ..loopback import LoopbackServer
from ..pose_channel import PoseSample, PoseServer
from .checks import check_count
from .config import HexapodConfig, coerce_config, config_toml
from .controller import HexapodController
from .faults import FaultInjection

LOG_LENGTH = 2000
OUTGOING_LIMIT = 1 << 20  # bytes of unsent replies per connection


class LogEntry(NamedTuple):
    """One received command: monotonic time, connection number, text (``'#5'`` for control
    bytes, ``None`` for an overlong line) and the reply text actually computed (or None)."""

    time: float
    client: int
    command: str | None
    reply: str | None


@dataclass(eq=False)
class _Connection:
    sock: socket.socket
    number: int
    parser: RequestParser
    outgoing: bytearray = field(default_factory=bytearray)
    delayed: deque[tuple[float, bytes]] = field(default_factory=deque)
    events: int = selectors.EVENT_READ
    last_heard: float = field(default_factory=time.monotonic)
    refused: bool = False  # one client too many (see _refuse)


class HexapodEmulator(LoopbackServer):
    """A C-887 behind a TCP socket, served by one background thread.

    ``config``: a :class:`HexapodConfig`, a mapping in the TOML layout, a path to a TOML file, or
    None for the defaults. ``seed`` overrides ``config.seed`` (repeatability noise, faults).
    ``clock``: the controller's time (see :mod:`microvis_rs.clock`).
    """

    def __init__(
        self,
        config: HexapodConfig | Mapping[str, Any] | str | Path | None = None,
        *,
        seed: int | None = None,
        clock: RigClock = WALL_CLOCK,
    ) -> None:
        super().__init__()
        self.config = coerce_config(config)
        if seed is not None:
            check_count("seed", seed)
        if not isinstance(clock, RigClock):
            raise TypeError(f"clock must be a RigClock, got {type(clock).__name__}")
        self.seed = self.config.seed if seed is None else seed
        self.clock = clock
        self.controller = HexapodController(self.config, self.seed, clock)
        self.faults = FaultInjection(self.config.faults, self.seed)
        self._log: deque[LogEntry] = deque(maxlen=LOG_LENGTH)
        self._log_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._disconnect_requested = False
        self._connections: list[_Connection] = []
        self._next_number = 1
        self._command_count = 0
        self._pending: deque[tuple[float, _Connection, str | None]] = deque()  # wall-clock due time

    # --- lifecycle ---

    def start(self, host: str = "127.0.0.1", port: int = 0) -> tuple[str, int]:
        """Bind, listen and serve in a background thread; returns the bound (host, port)."""
        if not isinstance(host, str):
            raise TypeError(f"host must be a str, got {type(host).__name__}")
        check_count("port", port)
        if port > 65535:
            raise ValueError(f"port must be in [0, 65535], got {port}")
        return self._listen(host, port, what="emulator", thread_name="hexapod-emulator")

    # --- views for tests and the simulated cameras ---

    def true_pose(self, at: float | None = None) -> list[float]:
        """The platform's true pose [tx, ty, tz, rx, ry, rz] (mm, deg) now or at the recent rig-clock
        time ``at``, repeatability error, motion in progress and pushes included."""
        return self.controller.true_pose(at)

    def pose_sample(self, at: float | None = None) -> PoseSample:
        """Monotonic time, true pose and pivot sampled together (now or at ``at``): what the
        simulated cameras render."""
        return self.controller.pose_sample(at)

    @property
    def motion_law(self) -> Any:
        """The motion law (``microvis_rs.MotionModel``) the platform moves by: what a continuous
        servo's latency compensation plans the commanded motion with."""
        return self.controller.motion.law

    def push(self, delta: Sequence[float]) -> list[float]:
        """Push the target by ``delta`` = [dX, dY, dZ] mm + [dU, dV, dW] deg (the paper's disturbance
        by hand): the true pose and every camera see it, ``POS?`` does not. Returns the total push."""
        return self.controller.push(delta)

    @property
    def scene_table(self) -> dict[str, Any]:
        """The config's validated ``[scene]`` table (published on the pose channel)."""
        return dict(self.config.scene)

    def commanded_pose(self) -> list[float]:
        """The last commanded target (what ``MOV?`` reports)."""
        return self.controller.commanded_pose()

    def pivot(self) -> list[float]:
        """The pivot point [R, S, T] in mm (what ``SPI?`` reports), fixed to the platform: it
        moves with the platform's translations and the rotations U, V, W turn about it."""
        return self.controller.pivot()

    @property
    def log(self) -> list[LogEntry]:
        """The last received commands (at most ``LOG_LENGTH``), oldest first."""
        with self._log_lock:
            return list(self._log)

    @property
    def client_count(self) -> int:
        """Connections being served now."""
        return len(self._connections)

    @property
    def command_count(self) -> int:
        """Commands received since start-up (the log keeps only the last ``LOG_LENGTH``)."""
        return self._command_count

    def inject_disconnect(self) -> None:
        """Drop every client connection now (the controller state is kept)."""
        with self._state_lock:
            self._disconnect_requested = True
        self._wake()

    # --- server thread ---

    def _serve(self) -> None:
        assert self._listener is not None and self._wake_receive is not None
        selector = selectors.DefaultSelector()
        selector.register(self._wake_receive, selectors.EVENT_READ, None)
        selector.register(self._listener, selectors.EVENT_READ, None)
        try:
            while not self._stopping:
                for key, events in selector.select(self._next_timeout()):
                    if key.fileobj is self._wake_receive:
                        self._drain_wake()
                    elif key.fileobj is self._listener:
                        self._accept(selector)
                    else:
                        self._service(selector, key.data, events)
                self._run_due(selector)
                self._release_due(selector)
                self._drop_idle(selector)
                with self._state_lock:
                    disconnect, self._disconnect_requested = self._disconnect_requested, False
                if disconnect:
                    for connection in list(self._connections):
                        self._close(selector, connection)
        finally:
            for connection in list(self._connections):
                self._close(selector, connection)
            selector.close()

    def _service(self, selector: selectors.BaseSelector, connection: _Connection, events: int) -> None:
        try:
            if events & selectors.EVENT_READ:
                self._receive(selector, connection)
            if events & selectors.EVENT_WRITE and connection in self._connections:
                self._flush(selector, connection)
        except Exception:  # one connection's fault must not end the server
            self._close(selector, connection)

    def _next_timeout(self) -> float | None:
        now = time.monotonic()
        due = [c.delayed[0][0] for c in self._connections if c.delayed]
        due += [c.last_heard + self.config.idle_timeout_s for c in self._connections]
        if self._pending:
            due.append(self._pending[0][0])
        return max(0.0, min(due) - now) if due else None

    def _accept(self, selector: selectors.BaseSelector) -> None:
        assert self._listener is not None
        try:
            sock, _peer = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        connection = _Connection(sock, self._next_number, RequestParser(self.config.max_line_length))
        connection.refused = sum(not c.refused for c in self._connections) >= self.config.max_clients
        self._next_number += 1
        self._connections.append(connection)
        selector.register(sock, selectors.EVENT_READ, connection)

    def _close(self, selector: selectors.BaseSelector, connection: _Connection) -> None:
        if connection not in self._connections:
            return
        self._connections.remove(connection)
        selector.unregister(connection.sock)
        connection.sock.close()

    def _drop_idle(self, selector: selectors.BaseSelector) -> None:
        deadline = time.monotonic() - self.config.idle_timeout_s
        for connection in list(self._connections):
            if connection.last_heard < deadline:
                self._close(selector, connection)

    def _receive(self, selector: selectors.BaseSelector, connection: _Connection) -> None:
        try:
            data = connection.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._close(selector, connection)  # the client left; motion in progress carries on
            return
        connection.last_heard = time.monotonic()
        latency = self.config.command_latency_s
        for command in connection.parser.feed(data):
            if connection.refused:
                self._refuse(selector, connection, command)
            elif self.clock.virtual or latency == 0:
                self.clock.sleep(latency)
                self._execute(selector, connection, command)
            else:
                free = self._pending[-1][0] if self._pending else time.monotonic()
                self._pending.append((max(free, time.monotonic()) + latency, connection, command))
            if connection not in self._connections:
                return

    def _refuse(self, selector: selectors.BaseSelector, connection: _Connection, command: str | None) -> None:
        """One client too many: only the identification is answered (so that PIPython's connect and
        first ``qIDN()`` return at once) and ``ERR?`` says 1090; nothing is executed."""
        word = "" if command is None else command.strip().upper()
        if word in ("CSV?", "*IDN?"):
            reply = self.controller.execute(word)
            assert reply is not None
            self._send(selector, connection, format_reply(reply), 0.0)
        elif word == "ERR?":
            self._send(selector, connection, f"{int(GcsErrorCode.TOO_MANY_CONNECTIONS)}\n".encode(), 0.0)

    def _run_due(self, selector: selectors.BaseSelector) -> None:
        while self._pending and self._pending[0][0] <= time.monotonic():
            _due, connection, command = self._pending.popleft()
            self._execute(selector, connection, command)

    def _execute(
        self, selector: selectors.BaseSelector, connection: _Connection, command: str | None
    ) -> None:
        """Run one command (a closed connection's too: the controller has received it) and answer."""
        reply = self.controller.execute(command)
        self._command_count += 1
        reply_text = None if reply is None else format_reply(reply).decode(CODEPAGE)
        with self._log_lock:
            self._log.append(LogEntry(self.clock.now(), connection.number, command, reply_text))
        drop, delay, disconnect = self.faults.decide(reply is not None)
        if connection not in self._connections:
            return
        if disconnect:
            self._close(selector, connection)
        elif reply_text is not None and not drop:
            self._send(selector, connection, reply_text.encode(CODEPAGE), delay)

    def _send(
        self, selector: selectors.BaseSelector, connection: _Connection, data: bytes, delay: float
    ) -> None:
        if delay > 0 or connection.delayed:
            due = time.monotonic() + delay
            if connection.delayed:
                due = max(due, connection.delayed[-1][0])  # replies never overtake each other
            connection.delayed.append((due, data))
            return
        connection.outgoing += data
        self._flush(selector, connection)

    def _release_due(self, selector: selectors.BaseSelector) -> None:
        now = time.monotonic()
        for connection in list(self._connections):
            released = False
            while connection.delayed and connection.delayed[0][0] <= now:
                connection.outgoing += connection.delayed.popleft()[1]
                released = True
            if released:
                self._flush(selector, connection)

    def _flush(self, selector: selectors.BaseSelector, connection: _Connection) -> None:
        try:
            sent = connection.sock.send(connection.outgoing)
        except BlockingIOError:
            sent = 0
        except OSError:
            self._close(selector, connection)
            return
        del connection.outgoing[:sent]
        # a client that does not read its replies is not read either, as a controller whose
        # output buffer is full stops taking commands
        events = selectors.EVENT_READ if len(connection.outgoing) < OUTGOING_LIMIT else 0
        if connection.outgoing:
            events |= selectors.EVENT_WRITE
        if events != connection.events:
            connection.events = events
            selector.modify(connection.sock, events, connection)


def serve_forever(
    host: str = "127.0.0.1",
    port: int = 50000,
    config_path: str | None = None,
    pose_port: int | None = None,
    print_config: bool = False,
) -> int:
    """The ``microvis hexapod-sim`` command: serve until SIGINT or SIGTERM; 0 on a clean stop.

    ``pose_port``: also serve the true-pose channel (:mod:`.pose_channel`) on ``127.0.0.1:pose_port``
    (0 = a free port) for simulated cameras in other processes. ``print_config``: print the config
    (the defaults, or ``config_path`` read) as a commented TOML file instead of serving."""
    try:
        config = coerce_config(config_path)
    except (OSError, ValueError, TypeError) as exc:  # TOML syntax errors are ValueErrors
        print(f"microvis hexapod-sim: bad config {config_path}: {exc}", file=sys.stderr)
        return 2
    if print_config:
        print(config_toml(config), end="")
        return 0
    emulator = HexapodEmulator(config)
    pose_server = PoseServer(emulator)
    try:
        bound_host, bound_port = emulator.start(host, port)
        pose_address = None if pose_port is None else pose_server.start(pose_port)
    except ValueError as exc:
        emulator.stop()
        print(f"microvis hexapod-sim: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        failed = f"{port} on {host}" if emulator.address is None else f"{pose_port} on 127.0.0.1"
        emulator.stop()
        reason = (
            "is already in use"
            if exc.errno == errno.EADDRINUSE
            else f"cannot be bound: {exc.strerror or exc}"
        )
        print(f"microvis hexapod-sim: port {failed} {reason}", file=sys.stderr)
        return 1
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(
            f"hexapod emulator ({emulator.config.model}, GCS 2.0) listening on {bound_host}:{bound_port}",
            flush=True,
        )
        if pose_address is not None:
            print(f"true-pose channel listening on {pose_address[0]}:{pose_address[1]}", flush=True)
        while not stop.wait(1.0):
            pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        pose_server.stop()
        emulator.stop()
    return 0
