"""Safety rules applied to every hexapod command before anything is sent, and the frame watchdog.

* Soft workspace limits: per GCS axis ``(min, max)`` inside the controller's own ``TMN?``/``TMX?``
  range; a rig asking for more than the controller allows is refused when the hexapod is opened.
* Per-step limit (the paper's "limiting values" of the PI output): a relative move with any component
  larger than ``max_step_mm`` (X, Y, Z) or ``max_step_deg`` (U, V, W) is **refused** with
  :class:`SafetyError` naming the axis; it is never silently clipped, since a clipped step would make
  the servo loop believe it moved where it did not.
* Non-finite, non-numeric or unknown-axis commands raise ``ValueError``/``TypeError``.
"""

from __future__ import annotations

import contextlib
import functools
import math
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..errors import SafetyError
from ..vocabulary import GCS_AXES, POSE_KEYS

TRANSLATIONS = frozenset("XYZ")
_KEY_TO_AXIS = {**{a: a for a in GCS_AXES}, **dict(zip(POSE_KEYS, GCS_AXES, strict=True))}


def unit_of(axis: str) -> str:
    return "mm" if axis in TRANSLATIONS else "deg"


def normalize_command(command: Mapping[str, Any], what: str) -> dict[str, float]:
    """Map ``{"X"|"tx": value, ...}`` to ``{"X": float, ...}`` in GCS order, validating every entry."""
    if not isinstance(command, Mapping):
        raise TypeError(f"{what}: expected a dict of axis -> value, got {type(command).__name__}")
    out: dict[str, float] = {}
    for key, value in command.items():
        axis = _KEY_TO_AXIS.get(key) if isinstance(key, str) else None
        if axis is None:
            raise ValueError(f"{what}: unknown axis {key!r}; expected one of {GCS_AXES} or {POSE_KEYS}")
        if axis in out:
            raise ValueError(f"{what}: axis {axis} given twice (as {key!r} and its other name)")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"{what}[{key!r}]: expected a real number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{what}[{key!r}]: expected a finite number, got {value}")
        out[axis] = value
    if not out:
        raise ValueError(f"{what}: no axis given")
    return {a: out[a] for a in GCS_AXES if a in out}


@dataclass(frozen=True)
class SafetyLimits:
    """Limits checked before every command (mm for X Y Z, degrees for U V W).

    ``workspace`` maps GCS axes to soft ``(min, max)``; axes left out get the controller's range when
    the hexapod is opened (:meth:`within`).
    """

    max_step_mm: float = 0.5
    max_step_deg: float = 0.5
    workspace: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    max_velocity: float | None = None
    move_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        for name in ("max_step_mm", "max_step_deg", "move_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"SafetyLimits.{name}: expected a positive number, got {value!r}")
        if self.max_velocity is not None and not (math.isfinite(self.max_velocity) and self.max_velocity > 0):
            raise ValueError(
                f"SafetyLimits.max_velocity: expected a positive number, got {self.max_velocity}"
            )
        for key, (lo, hi) in self.workspace.items():
            if key not in GCS_AXES:
                raise ValueError(f"SafetyLimits.workspace: unknown axis {key!r}; expected one of {GCS_AXES}")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(
                    f"SafetyLimits.workspace[{key!r}]: expected finite min < max, got {(lo, hi)}"
                )

    def max_step(self, axis: str) -> float:
        return self.max_step_mm if axis in TRANSLATIONS else self.max_step_deg

    def within(
        self, controller_min: Mapping[str, float], controller_max: Mapping[str, float]
    ) -> SafetyLimits:
        """These limits with every controller axis filled in; refuse soft limits outside the controller's."""
        workspace: dict[str, tuple[float, float]] = {}
        for axis in GCS_AXES:
            if axis not in controller_min or axis not in controller_max:
                continue
            cmin, cmax = float(controller_min[axis]), float(controller_max[axis])
            lo, hi = self.workspace.get(axis, (cmin, cmax))
            if lo < cmin or hi > cmax:
                raise SafetyError(
                    f"soft limit of axis {axis} [{lo}, {hi}] {unit_of(axis)} exceeds the controller's "
                    f"TMN?/TMX? range [{cmin}, {cmax}]"
                )
            workspace[axis] = (lo, hi)
        return SafetyLimits(
            self.max_step_mm, self.max_step_deg, workspace, self.max_velocity, self.move_timeout_s
        )

    def check_step(self, delta: Mapping[str, float]) -> None:
        for axis, value in delta.items():
            if abs(value) > self.max_step(axis):
                raise SafetyError(
                    f"relative move of axis {axis} by {value:.9g} {unit_of(axis)} exceeds the per-step limit "
                    f"{self.max_step(axis)} {unit_of(axis)} (refused, not clipped)"
                )

    def check_target(self, target: Mapping[str, float]) -> None:
        for axis, value in target.items():
            if axis not in self.workspace:
                raise SafetyError(f"axis {axis} has no known workspace limits; refusing to move it")
            lo, hi = self.workspace[axis]
            if not lo <= value <= hi:
                raise SafetyError(
                    f"target of axis {axis} = {value:.9g} {unit_of(axis)} "
                    f"is outside the soft limits [{lo}, {hi}]"
                )

    def check_velocity(self, velocity: float) -> None:
        if isinstance(velocity, bool) or not isinstance(velocity, int | float) or not math.isfinite(velocity):
            raise ValueError(f"velocity: expected a finite number, got {velocity!r}")
        if velocity <= 0:
            raise ValueError(f"velocity: expected a positive number, got {velocity}")
        if self.max_velocity is not None and velocity > self.max_velocity:
            raise SafetyError(f"velocity {velocity} exceeds the safety limit {self.max_velocity}")


class Watchdog:
    """Calls ``on_expire()`` once (from its own thread) when :meth:`feed` is not called for ``timeout_s``.

    Feed it from the camera's frame callback (``camera.add_frame_listener(watchdog.feed)``) and pass
    the hexapod's ``fault`` as ``on_expire``: a stalled camera then halts and latches the hexapod.
    After firing it stays expired until :meth:`rearm`.
    """

    def __init__(self, timeout_s: float, on_expire: Callable[[], object], *, name: str = "watchdog") -> None:
        if not (isinstance(timeout_s, int | float) and math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s: expected a positive number, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self._on_expire = on_expire
        self._fed = threading.Event()
        self._stop = threading.Event()
        self._armed = threading.Event()
        self._armed.set()
        self.expired = False
        self.error: BaseException | None = None  # what on_expire raised, if anything
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> Watchdog:
        self._thread.start()
        return self

    def feed(self, *_frame: object) -> None:
        self._fed.set()

    def rearm(self) -> None:
        self.expired = False
        self._fed.set()
        self._armed.set()

    def stop(self) -> None:
        self._stop.set()
        self._fed.set()
        self._armed.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join()

    def __enter__(self) -> Watchdog:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._armed.wait()
            if self._fed.wait(self.timeout_s):
                self._fed.clear()
                continue
            if self._stop.is_set():
                return
            self.expired = True
            self._armed.clear()
            try:
                self._on_expire()
            except BaseException as exc:  # keep the thread alive and the failure visible
                self.error = exc


@contextlib.contextmanager
def frame_watchdogs(
    cameras: Sequence[Any], timeout_s: float, on_expire: Callable[[str], object]
) -> Iterator[list[Watchdog]]:
    """One :class:`Watchdog` per camera, fed by its frames: ``on_expire(address)`` when *any* camera
    delivers nothing for ``timeout_s`` (one watchdog fed by all three would miss a single stall).
    An on-demand camera also feeds it while no frame is asked for: only a request left unanswered
    for ``timeout_s`` is a stall."""
    watched: list[tuple[Any, Watchdog]] = []
    try:
        for camera in cameras:
            dog = Watchdog(
                timeout_s, functools.partial(on_expire, camera.address), name=f"watchdog {camera.address}"
            )
            camera.add_frame_listener(dog.feed)
            if hasattr(camera, "add_idle_listener"):
                camera.add_idle_listener(dog.feed)
            watched.append((camera, dog.start()))
        yield [dog for _, dog in watched]
    finally:
        for camera, dog in watched:
            camera.remove_frame_listener(dog.feed)
            if hasattr(camera, "remove_idle_listener"):
                camera.remove_idle_listener(dog.feed)
            dog.stop()
