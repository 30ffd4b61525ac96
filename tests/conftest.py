"""Fixtures shared across test modules."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator

import pytest


@pytest.fixture
def send_ctrl_c() -> Iterator[Callable[[float], threading.Timer]]:
    """Returns ``start(delay_s)``: SIGINT to the main thread after ``delay_s``, as Ctrl-C would.

    Python's own SIGINT handler is installed for the test: a process started in the background by
    a non-interactive shell (as CI may start us) inherits SIGINT ignored, and then no
    KeyboardInterrupt would ever be raised.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timers: list[threading.Timer] = []

    def start(delay_s: float) -> threading.Timer:
        timer = threading.Timer(delay_s, signal.pthread_kill, (threading.main_thread().ident, signal.SIGINT))
        timer.start()
        timers.append(timer)
        return timer

    yield start
    for timer in timers:
        timer.cancel()
        timer.join()
    signal.signal(signal.SIGINT, previous)
