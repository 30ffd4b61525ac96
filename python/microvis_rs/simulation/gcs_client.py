"""Connecting PI's ``pipython`` to a GCS controller (real or emulated) without PI's DLL."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from pipython import GCSDevice
from pipython.pidevice.interfaces.pisocket import PISocket


class ReclosablePISocket(PISocket):
    """``PISocket`` whose ``close()`` may run twice: ``GCSDevice`` closes its gateway in
    ``__exit__`` and again in ``__del__``, and a second ``PISocket.close()`` raises EBADF
    (PIPython issue #8, still in 2.11)."""

    def close(self) -> None:
        if self.connected:
            try:
                super().close()
            except OSError:
                self._socket.close()  # shutdown fails once the peer dropped the link: still free the fd


@contextmanager
def connect(host: str, port: int, *, timeout_ms: int = 7000) -> Iterator[Any]:
    """A ``GCSDevice`` on ``host:port`` over TCP, closed on exit (one context manager)."""
    with GCSDevice(gateway=ReclosablePISocket(host, port)) as device:
        device.timeout = timeout_ms
        yield device
