"""PIPython gateways that fix its known pitfalls (see shared notes, "GCS and cameras", 1.6).

PIPython's own ``PISocket`` polls a non-blocking socket without sleeping (a waiting read burns a
core and holds the GIL), closes its socket twice when used as documented, and keeps the
connection-status callbacks in a class attribute, so every device ever created is notified when any
gateway connects. These gateways implement PIPython's ``PIGateway`` interface with:

* ``read()`` that blocks in ``select()`` for at most ``poll_s`` (GIL released) and returns what
  arrived, so ``GCSMessages._read`` keeps its own timeout logic but no longer spins;
* a lost peer reported at once as :class:`ConnectionLostError` instead of a 7 s GCS timeout;
* an idempotent ``close()`` and per-instance callbacks;
* a bounded log of what was written (``sent``), so tests can prove a refused command never reached
  the wire.
"""

from __future__ import annotations

import collections
import select
import socket
import time
from collections.abc import Callable
from typing import Any

from pipython.pidevice.interfaces.pigateway import PIGateway

from ..errors import ConnectionLostError

CODEPAGE = "cp1252"  # PI controllers' code page, both directions


class _GatewayBase(PIGateway):
    """Shared state: timeout in ms (PIPython's unit), callbacks per instance, sent log."""

    def __init__(self, timeout_ms: int = 7000, poll_s: float = 0.05) -> None:
        self._timeout_ms = int(timeout_ms)
        self._poll_s = poll_s
        self._connected = False
        self._callbacks: list[Callable[[Any], None]] = []
        self.sent: collections.deque[str] = collections.deque(maxlen=1000)

    # PIPython registers GCSDevice callbacks through the instance: keep them per instance.
    def register_connection_status_changed_callback(self, callback: Callable[[Any], None]) -> None:
        if callback is not None and callback not in self._callbacks:
            self._callbacks.append(callback)

    def unregister_connection_status_changed_callback(self, callback: Callable[[Any], None]) -> None:
        if callback in self._callbacks:
            self._callbacks.remove(callback)

    def call_connection_status_changed_callback(self, gateway: Any = None) -> None:
        for callback in list(self._callbacks):
            callback(self)

    @property
    def timeout(self) -> int:
        return self._timeout_ms

    def settimeout(self, value: int) -> None:
        self._timeout_ms = int(value)

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def connectionid(self) -> int:
        return 0

    def unload(self) -> None:
        self.close()

    def __enter__(self) -> _GatewayBase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        raise NotImplementedError


class SocketGateway(_GatewayBase):
    """TCP/IP link to a GCS controller (C-887: port 50000)."""

    def __init__(self, host: str, port: int, *, timeout_ms: int = 7000, connect_timeout_s: float = 5.0):
        super().__init__(timeout_ms)
        self.host, self.port = host, port
        try:
            self._sock: socket.socket | None = socket.create_connection((host, port), connect_timeout_s)
        except OSError as exc:
            raise ConnectionLostError(
                f"cannot connect to the GCS controller at {host}:{port}: {exc}"
            ) from exc
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.setblocking(False)
        self._connected = True

    def __str__(self) -> str:
        return f"SocketGateway({self.host}:{self.port})"

    def probe(self) -> None:
        """Ask ``#7`` (controller ready, no side effect) and wait ``timeout_ms`` for its answer line:
        a peer that accepts but never answers (a frozen controller) fails here in one timeout, not in
        every query of pipython's connect handshake."""
        self.send("\x07")
        deadline = time.monotonic() + self._timeout_ms / 1000
        answer = ""
        while not answer.endswith("\n"):
            if time.monotonic() > deadline:
                raise self._lost(f"no answer to #7 within {self._timeout_ms} ms")
            answer += self.read()

    def _lost(self, why: str) -> ConnectionLostError:
        self.close()
        return ConnectionLostError(f"link to {self.host}:{self.port} lost: {why}")

    def send(self, msg: str) -> None:
        if self._sock is None:
            raise ConnectionLostError(f"link to {self.host}:{self.port} is closed")
        view = memoryview(msg.encode(CODEPAGE))
        deadline = time.monotonic() + self._timeout_ms / 1000
        # The socket is non-blocking: wait until writable so a full send buffer does not truncate.
        while view:
            if time.monotonic() > deadline:
                raise self._lost("send timed out")
            try:
                select.select([], [self._sock], [], self._poll_s)
                view = view[self._sock.send(view) :]
            except BlockingIOError:
                continue
            except OSError as exc:
                raise self._lost(str(exc)) from exc
        self.sent.append(msg)

    def read(self) -> str:
        if self._sock is None:
            raise ConnectionLostError(f"link to {self.host}:{self.port} is closed")
        try:
            ready, _, _ = select.select([self._sock], [], [], self._poll_s)
            if not ready:
                return ""
            received = self._sock.recv(4096)
        except BlockingIOError:
            return ""
        except OSError as exc:
            raise self._lost(str(exc)) from exc
        if not received:  # orderly shutdown by the peer
            raise self._lost("the controller closed the connection")
        return received.decode(CODEPAGE, errors="ignore")

    def flush(self) -> None:
        while self._sock is not None:
            try:
                if not self._sock.recv(4096):
                    return
            except OSError:
                return

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is None:
            return
        self._connected = False
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass  # already reset by the peer
        sock.close()
        self.call_connection_status_changed_callback()


class SerialGateway(_GatewayBase):
    """RS-232 link through pyserial, with blocking reads bounded by ``poll_s`` (no spinning)."""

    def __init__(self, device: str, baudrate: int, *, timeout_ms: int = 7000):
        super().__init__(timeout_ms)
        import serial  # pyserial, a dependency of pipython

        self.device = device
        try:
            self._port: Any = serial.Serial(device, baudrate, timeout=self._poll_s, write_timeout=2.0)
        except (OSError, serial.SerialException) as exc:
            raise ConnectionLostError(f"cannot open serial port {device!r}: {exc}") from exc
        self._connected = True

    def __str__(self) -> str:
        return f"SerialGateway({self.device})"

    def send(self, msg: str) -> None:
        if self._port is None:
            raise ConnectionLostError(f"serial port {self.device!r} is closed")
        try:
            self._port.write(msg.encode(CODEPAGE))
        except OSError as exc:
            self.close()
            raise ConnectionLostError(f"serial port {self.device!r}: {exc}") from exc
        self.sent.append(msg)

    def read(self) -> str:
        if self._port is None:
            raise ConnectionLostError(f"serial port {self.device!r} is closed")
        try:
            data = self._port.read(max(1, self._port.in_waiting))
        except OSError as exc:
            self.close()
            raise ConnectionLostError(f"serial port {self.device!r}: {exc}") from exc
        return bytes(data).decode(CODEPAGE, errors="ignore")

    def flush(self) -> None:
        if self._port is not None:
            self._port.reset_input_buffer()

    def close(self) -> None:
        port, self._port = self._port, None
        if port is None:
            return
        self._connected = False
        port.close()
        self.call_connection_status_changed_callback()
