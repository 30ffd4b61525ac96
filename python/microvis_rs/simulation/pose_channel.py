"""The emulator's true-pose channel: how simulated cameras in another process see the platform.

``microvis hexapod-sim --pose-port PORT`` serves, besides the GCS port (unchanged: pipython sees a
C-887 and nothing else), this small line protocol on ``127.0.0.1:PORT`` (loopback only: its
timestamps are only comparable on the same machine, and ``PUSH`` moves the target). A camera
address ``sim://N?pose=tcp://127.0.0.1:PORT`` renders microscope N from it, one ``POSE?`` per frame.

Requests are ASCII lines ending in LF (a CR before it is ignored); every request gets exactly one
reply line ending in LF:

- ``POSE?`` -> ``POSE t X Y Z U V W R S T``: ``t`` = the emulator's rig clock when sampled (on the
  wall clock ``time.monotonic()``, CLOCK_MONOTONIC, shared by the processes of one machine), the
  platform's *true* pose (mm, deg; move errors, motion in progress and pushes included, which
  ``POS?`` does not show) and the pivot ``R S T`` (mm, what ``SPI?`` reports). Numbers in Python's shortest
  round-trip form.
- ``POSE? t`` -> the same, sampled at the instant ``t`` of that clock (at most the emulator's
  pose history, 10 s, ago; a later ``t`` reads now, and the reply's ``t`` says which instant it
  is). A camera samples its exposure's instants so, however late its thread runs.
- ``SCENE?`` -> ``SCENE {json}``: the emulator's validated ``[scene]`` table (see
  :func:`~microvis_rs.simulation.scene.parse_scene_table`); cameras build their scene from it, so
  both processes render the same target, lighting, noise and seed from one config file.
- ``PUSH dX dY dZ dU dV dW`` -> ``PUSH X Y Z U V W``: push the target by this pose increment (the
  paper's disturbance by hand: the true pose moves, the controller's ``POS?`` does not); the reply
  is the total push so far. ``PUSH 0 0 0 0 0 0`` just reads it.
- anything else -> ``ERR message``; a line longer than 1024 bytes gets ``ERR`` and the connection
  is closed. A request that fails in any way (non-ASCII bytes, a push that would not stay finite,
  a fault of the server itself) gets ``ERR`` and the server keeps serving.
"""

from __future__ import annotations

import json
import math
import selectors
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol
from urllib.parse import urlsplit

from .gcs_protocol import parse_decimal
from .loopback import LoopbackServer

MAX_REQUEST = 1024
SEND_TIMEOUT_S = 1.0
PUSH_AXES = 6


class PoseSample(NamedTuple):
    """The platform's true pose at monotonic time ``time`` (s), with the pivot ``[R, S, T]`` (mm)."""

    time: float
    pose: tuple[float, ...]
    pivot: tuple[float, float, float]


class PoseChannelError(ConnectionError):
    """The pose channel failed: no server, no reply in time, a closed connection or a bad reply."""


class PoseServerUnreachable(PoseChannelError):
    """Nothing accepts connections at the pose channel's address."""


class Emulated(Protocol):
    """What the server needs from :class:`~microvis_rs.simulation.hexapod_emulator.HexapodEmulator`."""

    def pose_sample(self, at: float | None = None) -> PoseSample: ...
    def push(self, delta: Sequence[float]) -> list[float]: ...
    @property
    def scene_table(self) -> dict[str, Any]: ...


def format_float(value: float) -> str:
    return repr(float(value))


def parse_pose_address(address: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` -> (host, port); ValueError naming what is wrong."""
    if not isinstance(address, str):
        raise TypeError(f"pose address: expected a str, got {type(address).__name__}")
    parts = urlsplit(address)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "tcp" or not parts.hostname or port is None or port == 0 or parts.path or parts.query:
        raise ValueError(f"pose address {address!r}: expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:50001")
    return parts.hostname, port


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    incoming: bytearray = field(default_factory=bytearray)


class PoseServer(LoopbackServer):
    """Serves the pose channel of ``emulator`` from one background thread (``selectors``)."""

    def __init__(self, emulator: Emulated) -> None:
        super().__init__()
        self._emulator = emulator
        self._scene_line = "SCENE " + json.dumps(emulator.scene_table, separators=(",", ":"))

    def start(self, port: int = 0) -> tuple[str, int]:
        """Bind ``127.0.0.1:port`` (0 = a free port) and serve; returns the bound address."""
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port: expected an integer in [0, 65535], got {port!r}")
        return self._listen("127.0.0.1", port, what="pose channel", thread_name="pose-channel")

    def _serve(self) -> None:
        assert self._listener is not None and self._wake_receive is not None
        selector = selectors.DefaultSelector()
        selector.register(self._wake_receive, selectors.EVENT_READ, None)
        selector.register(self._listener, selectors.EVENT_READ, None)
        clients: list[_Client] = []
        try:
            while not self._stopping:
                for key, _events in selector.select():
                    if key.fileobj is self._listener:
                        try:
                            sock, _peer = self._listener.accept()
                        except BlockingIOError:
                            continue
                        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                        sock.settimeout(SEND_TIMEOUT_S)
                        client = _Client(sock)
                        clients.append(client)
                        selector.register(sock, selectors.EVENT_READ, client)
                    elif key.data is not None and not self._receive_safely(key.data):
                        selector.unregister(key.data.sock)
                        key.data.sock.close()
                        clients.remove(key.data)
        finally:
            for client in clients:
                client.sock.close()
            selector.close()

    def _receive_safely(self, client: _Client) -> bool:
        try:
            return self._receive(client)
        except Exception:  # a fault with one client must not end the server: drop that client
            return False

    def _receive(self, client: _Client) -> bool:
        """Answer the complete requests received; False when the connection should close."""
        try:
            data = client.sock.recv(4096)
        except OSError:
            return False
        if not data:
            return False
        client.incoming += data
        replies = []
        while (end := client.incoming.find(b"\n")) >= 0:
            line = client.incoming[:end].rstrip(b"\r").decode("ascii", errors="replace")
            del client.incoming[: end + 1]
            try:
                replies.append(self._answer(line))
            except Exception as exc:  # one request's fault costs that request only
                replies.append(f"ERR {type(exc).__name__}: {exc}")
        keep = len(client.incoming) <= MAX_REQUEST
        if not keep:
            replies.append(f"ERR request longer than {MAX_REQUEST} bytes")
        try:
            # replies are short and clients wait for each one; one that stops reading is dropped
            # after SEND_TIMEOUT_S rather than holding the thread
            text = "".join(reply + "\n" for reply in replies)
            client.sock.sendall(text.encode("ascii", errors="backslashreplace"))
        except OSError:
            return False
        return keep

    def _answer(self, line: str) -> str:
        words = line.split()
        if words[:1] == ["POSE?"]:
            if len(words) > 2:
                return f"ERR POSE?: expected no argument or one time t, got {len(words) - 1} words"
            at = None if len(words) == 1 else parse_decimal(words[1])
            if len(words) == 2 and at is None:
                return f"ERR POSE?: the time {words[1][:40]!r} is not a finite decimal number"
            try:
                sample = self._emulator.pose_sample(at)
            except ValueError as exc:
                return f"ERR POSE?: {exc}"
            return "POSE " + " ".join(map(format_float, (sample.time, *sample.pose, *sample.pivot)))
        if words == ["SCENE?"]:
            return self._scene_line
        if words[:1] == ["PUSH"]:
            expected = f"expected {PUSH_AXES} finite numbers dX dY dZ dU dV dW"
            if len(words) != PUSH_AXES + 1:
                return f"ERR PUSH: {expected}, got {len(words) - 1} words"
            delta = [parse_decimal(word) for word in words[1:]]
            for word, value in zip(words[1:], delta, strict=True):
                if value is None:
                    return f"ERR PUSH: {expected}; {word[:40]!r} is not a finite decimal number"
            try:
                total = self._emulator.push([v for v in delta if v is not None])
            except ValueError as exc:
                return f"ERR PUSH: {exc}"
            return "PUSH " + " ".join(map(format_float, total))
        return f"ERR unknown request {line[:40]!r}; expected POSE?, SCENE? or PUSH"


class PoseClient:
    """One connection to a pose channel (``tcp://HOST:PORT``); each request waits ``timeout_s``.

    Raises :class:`PoseServerUnreachable` when nothing listens at the address and
    :class:`PoseChannelError` on a timeout, a closed connection or a bad reply; after a failure the
    connection is closed (a late reply would put the stream out of step) and the client is unusable.
    """

    def __init__(self, address: str, timeout_s: float = 1.0) -> None:
        self.address = address
        host, port = parse_pose_address(address)
        if isinstance(timeout_s, bool) or not isinstance(timeout_s, int | float) or not timeout_s > 0:
            raise ValueError(f"timeout_s: expected a positive number of seconds, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self._lock = threading.Lock()
        self._buffer = bytearray()
        try:
            self._sock: socket.socket | None = socket.create_connection((host, port), timeout=self.timeout_s)
        except TimeoutError as exc:
            raise PoseServerUnreachable(f"no pose server answers at {address} (connect timed out)") from exc
        except OSError as exc:
            raise PoseServerUnreachable(
                f"no pose server at {address} ({exc.strerror or exc}); start the emulator with "
                f"`microvis hexapod-sim --pose-port {port}`"
            ) from exc
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def sample(self, at: float | None = None) -> PoseSample:
        """The true pose now, or at the instant ``at`` (``time.monotonic()`` s) of the recent
        past (one ``POSE?`` round trip)."""
        if at is None:
            request = "POSE?"
        elif isinstance(at, int | float) and not isinstance(at, bool) and math.isfinite(at):
            request = f"POSE? {format_float(at)}"
        else:
            raise ValueError(f"at: expected a finite time in seconds, got {at!r}")
        values = self._numbers(request, "POSE", 10)
        return PoseSample(values[0], tuple(values[1:7]), (values[7], values[8], values[9]))

    def scene_table(self) -> dict[str, Any]:
        """The emulator's ``[scene]`` table."""
        text = self._request("SCENE?", "SCENE")
        try:
            table = json.loads(text)
        except ValueError as exc:
            raise self._fail(f"bad SCENE reply {text[:60]!r}") from exc
        if not isinstance(table, dict):
            raise self._fail(f"bad SCENE reply {text[:60]!r}")
        return table

    def push(self, delta: Sequence[float]) -> list[float]:
        """Push the target by ``delta`` (X Y Z mm, U V W deg); returns the total push."""
        values = [float(v) for v in delta]
        if len(values) != PUSH_AXES or not all(math.isfinite(v) for v in values):
            raise ValueError(f"delta: expected {PUSH_AXES} finite numbers, got {delta!r}")
        return self._numbers("PUSH " + " ".join(map(format_float, values)), "PUSH", PUSH_AXES)

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None

    def __enter__(self) -> PoseClient:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _numbers(self, request: str, head: str, count: int) -> list[float]:
        text = self._request(request, head)
        try:
            values = [float(word) for word in text.split()]
        except ValueError:
            values = []
        if len(values) != count:
            raise self._fail(f"bad {head} reply {text[:80]!r}")
        return values

    def _fail(self, reason: str) -> PoseChannelError:
        self.close()
        return PoseChannelError(f"pose server {self.address}: {reason}")

    def _request(self, request: str, head: str) -> str:
        name = request.split()[0]
        with self._lock:
            line, reason = self._exchange(request, name)
        if reason:
            raise self._fail(reason)
        word, _, rest = line.partition(" ")
        if word != head:
            raise self._fail(f"{name} was answered {line[:80]!r}")
        return rest

    def _exchange(self, request: str, name: str) -> tuple[str, str]:
        """Send one request and read one reply line: (line, "") or ("", why it failed)."""
        if self._sock is None:
            return "", "the connection is closed"
        deadline = time.monotonic() + self.timeout_s
        try:
            self._sock.sendall(request.encode("ascii") + b"\n")
            while (end := self._buffer.find(b"\n")) < 0:
                self._sock.settimeout(max(deadline - time.monotonic(), 1e-3))
                chunk = self._sock.recv(4096)
                if not chunk:
                    return "", "connection lost (the server closed it; has the emulator stopped?)"
                self._buffer += chunk
        except TimeoutError:
            return "", f"no reply to {name} within {self.timeout_s} s"
        except OSError as exc:
            return "", f"connection lost ({exc.strerror or exc}; has the emulator stopped?)"
        line = self._buffer[:end].decode("ascii", errors="replace")
        del self._buffer[: end + 1]
        return line, ""
