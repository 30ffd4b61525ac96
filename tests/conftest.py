"""Fixtures shared across test modules."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterator

import pytest
from hypothesis import settings

# CI replays the same examples on every run, so a failure there always reproduces; local runs keep
# exploring new ones.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev")
settings.load_profile("ci" if os.environ.get("CI") else "dev")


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
