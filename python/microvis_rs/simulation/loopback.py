"""A TCP server run by one background thread on ``selectors``: the lifecycle the GCS emulator and
the pose channel share (bind, a wake-up socket pair, start, stop, context manager). Subclasses
validate their own arguments in ``start`` and serve in ``_serve``."""

from __future__ import annotations

import socket
import threading
from typing import Any, Self


class LoopbackServer:
    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._listener: socket.socket | None = None
        self._wake_receive: socket.socket | None = None
        self._wake_send: socket.socket | None = None
        self._stopping = False
        self.address: tuple[str, int] | None = None

    def start(self, *args: Any, **kwargs: Any) -> tuple[str, int]:
        raise NotImplementedError

    def _serve(self) -> None:
        raise NotImplementedError

    def _listen(self, host: str, port: int, *, what: str, thread_name: str) -> tuple[str, int]:
        """Bind ``host:port`` (0 = a free port), listen and start ``_serve`` on its thread."""
        if self._thread is not None:
            raise RuntimeError(f"the {what} is already running")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        listener = socket.socket(family, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((host, port))
            listener.listen(8)
        except OSError:
            listener.close()
            raise
        listener.setblocking(False)
        self._listener = listener
        self._wake_receive, self._wake_send = socket.socketpair()
        self._wake_receive.setblocking(False)
        self._stopping = False
        self.address = listener.getsockname()[:2]
        self._thread = threading.Thread(target=self._serve, name=thread_name, daemon=True)
        self._thread.start()
        return self.address

    def stop(self) -> None:
        """Close every connection and the listener; idempotent."""
        thread = self._thread
        if thread is None:
            return
        self._stopping = True
        self._wake()
        thread.join()
        self._thread = None
        for sock in (self._listener, self._wake_receive, self._wake_send):
            if sock is not None:
                sock.close()
        self._listener = self._wake_receive = self._wake_send = None

    def __enter__(self) -> Self:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def _wake(self) -> None:
        """Interrupt the serving thread's select()."""
        if self._wake_send is not None:
            try:
                self._wake_send.send(b"!")
            except OSError:
                pass  # wake buffer full: the thread is being woken anyway

    def _drain_wake(self) -> None:
        assert self._wake_receive is not None
        try:
            while self._wake_receive.recv(4096):
                pass
        except BlockingIOError:
            pass
