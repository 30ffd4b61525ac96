"""Unannounced pushes during a continuous run (``ibvc-3dof-push``, ``pbvc-3dof-push``; issue 13).

A :class:`Pusher` thread pushes the target at set times through the simulated rig's ``PUSH`` (the
emulator's true pose moves, its ``POS?`` does not: the controller does not know), and
:func:`recovery_times` reads from the run's tick records how long the loop took, after each push,
to see the part back within the stop tolerance: from the push to the exposure of the first frame
whose measured error is inside the tolerance again, after one that showed it outside.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..servo.continuous import MEASURED
from ..servo.log import History


class Pusher:
    """Pushes ``schedule`` = ((seconds after :meth:`start`, pose increment), ...) through ``push``
    from a thread; :attr:`times` are the monotonic times of the pushes made, :attr:`error` a push
    that failed (the later ones are then not made). :meth:`stop` pushes the total back, so that the
    rig is left as it was found.

    ``frame_period_s``: each push waits for the middle between two exposures of cameras that
    free-run on the grid ``k * frame_period_s`` of the monotonic clock (the simulated ones): they
    render a push inside an exposure as motion blur from up to 41 sub-frames per view, seconds of
    rendering that would stall the loop's frames; a real push is not timed."""

    def __init__(
        self,
        push: Callable[[Sequence[float]], Any],
        schedule: Sequence[tuple[float, Sequence[float]]],
        frame_period_s: float | None = None,
    ):
        self.push, self.schedule = push, [(float(t), [float(v) for v in d]) for t, d in schedule]
        self.frame_period_s = frame_period_s
        self.times: list[float] = []
        self.error: BaseException | None = None
        self._total = np.zeros(6)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="microvis-pusher", daemon=True)
        self.started = 0.0

    def start(self) -> Pusher:
        self.started = time.monotonic()
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            for at, delta in self.schedule:
                when = self.started + at
                if self.frame_period_s:
                    when = (math.ceil(when / self.frame_period_s - 0.5) + 0.5) * self.frame_period_s
                if self._stop.wait(max(0.0, when - time.monotonic())):
                    return
                self.times.append(time.monotonic())
                self.push(delta)
                self._total += delta
        except Exception as exc:  # reported by the experiment
            self.error = exc

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        if np.any(self._total):
            self.push((-self._total).tolist())
            self._total[:] = 0.0


def recovery_times(
    history: History,
    push_times: Sequence[float],
    tolerances: np.ndarray,
    schedule: Sequence[tuple[float, Any]],
) -> list[dict[str, Any]]:
    """Per push: its time after the start and increment, whether a frame showed the part outside
    the tolerance after it (``seen``), the largest measured error after it relative to the
    tolerance, and ``recovery_s`` (None when it never came back before the next push or the end;
    0 when it never left)."""
    ticks = [
        (float(r.extra["tick"]["exposure_s"]), float(np.max(np.abs(np.asarray(r.error, float)) / tolerances)))
        for r in history.records
        if r.extra.get("tick", {}).get("status") in MEASURED
    ]
    out = []
    for i, pushed in enumerate(push_times):
        end = push_times[i + 1] if i + 1 < len(push_times) else np.inf
        after = [(t, size) for t, size in ticks if pushed <= t < end]
        outside = next((k for k, (_, size) in enumerate(after) if size >= 1.0), None)
        back = None if outside is None else next((t for t, size in after[outside:] if size < 1.0), None)
        out.append(
            {
                "at_s": schedule[i][0],
                "delta": list(schedule[i][1]),
                "seen": outside is not None,
                "peak_error_tolerances": round(max((s for _, s in after), default=0.0), 3),
                "recovery_s": 0.0 if outside is None else None if back is None else round(back - pushed, 4),
            }
        )
    return out
