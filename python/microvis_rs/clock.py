"""The rig clock: every time in a log or a result is seconds on the clock of the rig that made it.

A real rig, and the simulated rig as separate processes, run on :class:`WallClock`. The in-process
simulated rig may run on a :class:`VirtualClock`: waiting (for motion, settling, the next frame)
advances simulated time at once instead of sleeping, while the time spent computing still passes as
measured, so a result on the virtual clock means what it would mean on the wall clock, only sooner.
A VirtualClock with ``measured_compute=False`` lets only the waits pass: computing takes no rig
time, so a run's results depend on its seed alone, not on the machine's speed or load (the sweep's).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class RigClock(Protocol):
    """What the rig's devices and the servo read time from (seconds, monotonic)."""

    virtual: bool

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass on this clock (negative or zero: return at once)."""
        ...

    def sleep_until(self, deadline: float) -> None:
        """Let time pass until ``now() >= deadline``."""
        ...


def _check_duration(seconds: float) -> float:
    seconds = float(seconds)
    if math.isnan(seconds):
        raise ValueError("clock: a sleep of NaN seconds")
    return seconds


class WallClock:
    """``time.monotonic()``; sleeping sleeps."""

    virtual = False

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        seconds = _check_duration(seconds)
        if seconds > 0:
            time.sleep(seconds)

    def sleep_until(self, deadline: float) -> None:
        self.sleep(float(deadline) - self.now())


class VirtualClock:
    """Simulated time: real elapsed time (compute, I/O) plus every sleep, skipped instead of slept.

    ``now() = start + (perf_counter() - origin) + skipped``. A sleep adds to ``skipped`` and returns
    at once; it is thread-safe, and a thread that sleeps while another computes advances the shared
    clock for both, which is right for the simulated rig, where one servo thread drives everything.
    With ``measured_compute=False``, ``now() = start + skipped``: a deterministic clock on which only
    waiting takes time.
    """

    virtual = True

    def __init__(self, start: float = 0.0, measured_compute: bool = True) -> None:
        if not math.isfinite(start):
            raise ValueError(f"VirtualClock: start must be finite, got {start!r}")
        self._origin = time.perf_counter()
        self._start = float(start)
        self._skipped = 0.0
        self._lock = threading.Lock()
        self.measured_compute = measured_compute

    def _elapsed(self) -> float:
        return time.perf_counter() - self._origin if self.measured_compute else 0.0

    def now(self) -> float:
        with self._lock:
            return self._start + self._elapsed() + self._skipped

    @property
    def skipped_s(self) -> float:
        """Seconds of waiting that were simulated rather than slept."""
        return self._skipped

    def sleep(self, seconds: float) -> None:
        seconds = _check_duration(seconds)
        if seconds > 0:
            if math.isinf(seconds):
                raise ValueError("VirtualClock: an infinite sleep would never return")
            with self._lock:
                self._skipped += seconds

    def sleep_until(self, deadline: float) -> None:
        # One step under the lock: threads waiting for the same instant (the three cameras of a
        # frame) advance the clock to it once, not once each.
        deadline = _check_duration(deadline)
        if math.isinf(deadline) and deadline > 0:
            raise ValueError("VirtualClock: an infinite sleep would never return")
        with self._lock:
            now = self._start + self._elapsed() + self._skipped
            if deadline > now:
                self._skipped += deadline - now


WALL_CLOCK = WallClock()
