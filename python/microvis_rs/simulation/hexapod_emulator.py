"""A PI C-887 hexapod controller emulated over TCP, speaking GCS 2.0 as ``pipython`` expects.

The controller model (:class:`HexapodController`) is independent of the network; the server
(:class:`HexapodEmulator`) runs it behind a TCP socket in one thread (``selectors``, no busy wait).

Behaviour, and the choices made where PI's documentation is not at hand:

- Axes ``X Y Z`` (mm) and ``U V W`` (deg, about the pivot ``R S T``, applied U then V then W).
  The six axes are one platform: ``SVO`` and ``FRF`` on any of them act on all six (the struts
  serve every axis); in one ``SVO`` the last pair wins. ``FRF`` switches the servo on and drives the
  platform to the zero pose in ``reference_time_s``; ``#7`` answers busy (0xB0) meanwhile.
- Moves (``MOV``, ``MVR`` relative to the last commanded target) need the platform referenced and
  its servo on (else error 5). The whole target pose is checked before anything moves: each axis
  against ``TMN?``/``TMX?`` and the rotations jointly (``(U/Umax)^2 + (V/Vmax)^2 + (W/Wmax)^2 <= 1``,
  a stand-in for the strut-length limits); any violation refuses the whole command (error 7).
- Motion is a straight line in pose space at ``VLS`` mm/s (rotations at ``VLS *
  rotation_deg_per_mm`` deg/s), all axes arriving together. The reached pose is the target rounded
  to the minimum increment (a smaller change does not move the axis at all). ``POS?`` reports this
  encoder pose; :meth:`HexapodEmulator.true_pose` adds the repeatability error, drawn per move
  from a normal law with sigma = repeatability/2 truncated at +/- repeatability, which the
  controller cannot see (as on the real rig, where only vision sees it).
- ``HLT``, ``STP`` and ``#24`` stop the platform where it is (the target becomes that pose), abort
  referencing and set error 10. A client that disconnects mid-move does not stop the move: the
  controller finishes it, like a real one that has already accepted the command.
- Errors go to one latched register shared by all connections: the first error sticks until
  ``ERR?`` reads and clears it. Unknown commands set error 2, malformed arguments error 1, an
  unknown axis 15, a line longer than ``max_line_length`` error 3. A query that fails sends no
  reply. ``SPI`` needs U = V = W = 0 (else error 9); ``VLS`` is refused while moving (error 53)
  or outside (0, ``max_velocity_mm_s``] (error 8).
- ``TRA? {axis direction}``: per requested axis, the farthest position reachable from the
  current position (``POS?``) along the direction vector (unlisted axes: component 0), within
  ``TMN?``/``TMX?`` and the coupled rotation limit; in request order. The values are rounded to
  the printed resolution, or truncated toward zero where rounding would leave the travel, so a
  ``MOV`` to them is always accepted. A zero direction vector is error 17.
- :meth:`HexapodEmulator.push` moves the target by hand (the paper's disturbance): the true pose
  changes, ``POS?`` does not. :meth:`HexapodEmulator.pose_sample` is what the simulated cameras
  render from, in this process or, through :mod:`.pose_channel`, in another one.
- Connections: up to ``max_clients`` at once (default 1); later ones wait in the listen backlog
  until a slot frees, so clients in sequence work.
"""

from __future__ import annotations

import dataclasses
import errno
import math
import random
import selectors
import signal
import socket
import sys
import threading
import time
import tomllib
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from .. import __version__
from ..clock import WALL_CLOCK, RigClock
from .gcs_protocol import (
    CODEPAGE,
    GcsCommandError,
    GcsErrorCode,
    RequestParser,
    format_number,
    format_reply,
    parse_bool,
    parse_names,
    parse_number,
    parse_pairs,
)
from .loopback import LoopbackServer
from .pose_channel import PoseSample, PoseServer
from .scene import parse_scene_table

AXES = ("X", "Y", "Z", "U", "V", "W")
PIVOT_COORDINATES = ("R", "S", "T")
LOG_LENGTH = 2000
_OUTGOING_LIMIT = 1 << 20  # bytes of unsent replies per connection
_ANGLE_TOLERANCE_DEG = 1e-9

_HELP = (
    ("#5", "Request Motion Status"),
    ("#7", "Request Controller Ready Status"),
    ("#24", "Stop All Axes"),
    ("*IDN?", "Get Device Identification"),
    ("CSV?", "Get Current Syntax Version"),
    ("ERR?", "Get Error Number"),
    ("FRF", "[{<AxisID>}] Fast Reference Move To Reference Switch"),
    ("FRF?", "[{<AxisID>}] Get Referencing Result"),
    ("HLP?", "Get List Of Available Commands"),
    ("HLT", "[{<AxisID>}] Halt Motion Smoothly"),
    ("MOV", "{<AxisID> <Position>} Set Target Position"),
    ("MOV?", "[{<AxisID>}] Get Target Position"),
    ("MVR", "{<AxisID> <Distance>} Set Target Relative To Current Target"),
    ("ONT?", "[{<AxisID>}] Get On Target State"),
    ("POS?", "[{<AxisID>}] Get Real Position"),
    ("SAI?", "[ALL] Get List Of Current Axis Identifiers"),
    ("SPI", "{<PivotCoordinate> <Position>} Set Pivot Point"),
    ("SPI?", "[{<PivotCoordinate>}] Get Pivot Point"),
    ("STP", "Stop All Axes"),
    ("SVO", "{<AxisID> <ServoState>} Set Servo Mode"),
    ("SVO?", "[{<AxisID>}] Get Servo Mode"),
    ("TMN?", "[{<AxisID>}] Get Minimum Commandable Position"),
    ("TMX?", "[{<AxisID>}] Get Maximum Commandable Position"),
    ("TRA?", "{<AxisID> <Component>} Get Maximum Travel In Direction"),
    ("VER?", "Get Versions Of Firmware And Drivers"),
    ("VLS", "<SystemVelocity> Set System Velocity"),
    ("VLS?", "Get System Velocity"),
    ("VMO?", "{<AxisID> <Position>} Virtual Move (Check Reachability)"),
)


def _rotation_repeatability_deg(microradians: Sequence[float]) -> tuple[float, ...]:
    return tuple(math.degrees(value * 1e-6) for value in microradians)


@dataclass(frozen=True)
class FaultSettings:
    """Communication faults at start-up; change them at run time through ``emulator.faults``."""

    reply_delay_ms: float = 0.0
    drop_probability: float = 0.0
    drop_next: int = 0
    disconnect_after_commands: int = 0  # 0 = never

    def __post_init__(self) -> None:
        _check_real("faults.reply_delay_ms", self.reply_delay_ms, minimum=0.0)
        _check_real("faults.drop_probability", self.drop_probability, minimum=0.0, maximum=1.0)
        _check_count("faults.drop_next", self.drop_next)
        _check_count("faults.disconnect_after_commands", self.disconnect_after_commands)


@dataclass(frozen=True)
class HexapodConfig:
    """Everything that makes one emulated rig. Units: mm, deg, s. Defaults: the paper's M-810
    (repeatability from paper.toml; travel and velocity are placeholders, see TMN?/TMX?).

    The TOML layout (every key optional)::

        seed = 0
        [controller]
        model = "C-887.52"        # the second field of *IDN?
        max_clients = 1           # simultaneous TCP connections; later ones wait
        reference_time_s = 1.0    # duration of FRF
        [travel]
        min = [-20, -20, -6.5, -10, -10, -30]   # TMN? for X Y Z (mm) U V W (deg)
        max = [20, 20, 6.5, 10, 10, 30]         # TMX?
        coupled_rotation = true   # also limit (U/Umax)^2 + (V/Vmax)^2 + (W/Wmax)^2 <= 1
        [motion]
        velocity_mm_s = 1.0       # VLS at power-up
        max_velocity_mm_s = 2.5
        rotation_deg_per_mm = 1.0 # rotation speed = VLS * this
        repeatability_mm = [0.002, 0.002, 0.0005]
        repeatability_deg = [0.000172, 0.000172, 0.000859]
        min_increment_mm = [0.0001, 0.0001, 0.0001]
        min_increment_deg = [0.0001, 0.0001, 0.0001]
        initial_pose = [0, 0, 0, 0, 0, 0]
        pivot = [0, 0, 0]         # SPI R S T at power-up, mm
        [faults]
        reply_delay_ms = 0
        drop_probability = 0.0
        drop_next = 0
        disconnect_after_commands = 0
        [scene]                   # what the simulated cameras render (see scene.SCENE_KEYS),
        width = 2448              # published on the pose channel for cameras in other processes
        lighting = ["front", "back", "front"]
        noise = true
    """

    travel_min: tuple[float, ...] = (-20.0, -20.0, -6.5, -10.0, -10.0, -30.0)
    travel_max: tuple[float, ...] = (20.0, 20.0, 6.5, 10.0, 10.0, 30.0)
    coupled_rotation_limit: bool = True
    velocity_mm_s: float = 1.0
    max_velocity_mm_s: float = 2.5
    rotation_deg_per_mm: float = 1.0
    # paper.toml [robot]: 2/2/0.5 um and 3/3/15 urad
    repeatability: tuple[float, ...] = (0.002, 0.002, 0.0005, *_rotation_repeatability_deg((3.0, 3.0, 15.0)))
    min_increment: tuple[float, ...] = (1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4)
    initial_pose: tuple[float, ...] = (0.0,) * 6
    pivot: tuple[float, ...] = (0.0, 0.0, 0.0)
    reference_time_s: float = 1.0
    seed: int = 0
    model: str = "C-887.52"
    serial_number: str = "0"
    firmware: str = "1.0.0.0"
    max_clients: int = 1
    max_line_length: int = 512
    faults: FaultSettings = field(default_factory=FaultSettings)
    scene: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("travel_min", "travel_max", "repeatability", "min_increment", "initial_pose"):
            object.__setattr__(self, name, _check_vector(name, getattr(self, name), 6))
        object.__setattr__(self, "pivot", _check_vector("pivot", self.pivot, 3))
        for axis, low, high in zip(AXES, self.travel_min, self.travel_max, strict=True):
            if not low <= 0.0 <= high or low == high:
                raise ValueError(
                    f"travel range of {axis} must contain 0 and be non-empty, got [{low}, {high}]"
                )
        if any(value < 0 for value in self.repeatability):
            raise ValueError(f"repeatability must be >= 0, got {self.repeatability}")
        if any(value <= 0 for value in self.min_increment):
            raise ValueError(f"min_increment must be > 0, got {self.min_increment}")
        if not _within_travel(self, self.initial_pose):
            raise ValueError(f"initial_pose {self.initial_pose} is outside the travel range")
        _check_real("max_velocity_mm_s", self.max_velocity_mm_s, minimum=0.0, open_minimum=True)
        _check_real(
            "velocity_mm_s",
            self.velocity_mm_s,
            minimum=0.0,
            maximum=self.max_velocity_mm_s,
            open_minimum=True,
        )
        _check_real("rotation_deg_per_mm", self.rotation_deg_per_mm, minimum=0.0, open_minimum=True)
        _check_real("reference_time_s", self.reference_time_s, minimum=0.0)
        for name in ("seed", "max_clients", "max_line_length"):
            _check_count(name, getattr(self, name))
        if self.max_clients < 1 or self.max_line_length < 1:
            raise ValueError("max_clients and max_line_length must be >= 1")
        for name in ("model", "serial_number", "firmware"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value or "," in value or not value.isprintable():
                raise ValueError(f"{name} must be a non-empty printable string without commas, got {value!r}")
        if not isinstance(self.faults, FaultSettings):
            raise TypeError(f"faults must be a FaultSettings, got {type(self.faults).__name__}")
        parse_scene_table(self.scene)  # validated here, so a bad [scene] stops the emulator at start-up
        object.__setattr__(self, "scene", dict(self.scene))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> HexapodConfig:
        """Build from the TOML layout (see :data:`CONFIG_KEYS`); unknown keys are errors."""
        values: dict[str, Any] = {}
        faults: dict[str, Any] = {}
        for section, content in data.items():
            if section == "seed":  # the only top-level key
                values["seed"] = content
                continue
            if section == "scene":  # checked as a whole by parse_scene_table
                values["scene"] = content
                continue
            keys = CONFIG_KEYS.get(section)
            if keys is None and not isinstance(content, Mapping):
                raise ValueError(
                    f"unknown top-level config key {section!r}; only 'seed' and tables are allowed"
                )
            if keys is None:
                raise ValueError(
                    f"unknown config section [{section}]; expected one of {sorted([*CONFIG_KEYS, 'scene'])}"
                )
            if not isinstance(content, Mapping):
                raise TypeError(f"config section [{section}] must be a table")
            for key, value in content.items():
                if key not in keys:
                    raise ValueError(f"unknown key {key!r} in [{section}]; expected one of {sorted(keys)}")
                (faults if section == "faults" else values)[keys[key]] = value
        _merge_split_vector(values, "repeatability", "_rep_mm", "_rep_deg", cls.repeatability)
        _merge_split_vector(values, "min_increment", "_inc_mm", "_inc_deg", cls.min_increment)
        return cls(**values, faults=FaultSettings(**faults))

    @classmethod
    def from_toml(cls, path: str | Path) -> HexapodConfig:
        with open(path, "rb") as handle:
            return cls.from_mapping(tomllib.load(handle))


# TOML layout: section -> {key: field}. Split vectors are joined into 6-vectors.
CONFIG_KEYS: dict[str, dict[str, str]] = {
    "controller": {
        "model": "model",
        "serial_number": "serial_number",
        "firmware": "firmware",
        "max_clients": "max_clients",
        "max_line_length": "max_line_length",
        "reference_time_s": "reference_time_s",
    },
    "travel": {"min": "travel_min", "max": "travel_max", "coupled_rotation": "coupled_rotation_limit"},
    "motion": {
        "velocity_mm_s": "velocity_mm_s",
        "max_velocity_mm_s": "max_velocity_mm_s",
        "rotation_deg_per_mm": "rotation_deg_per_mm",
        "repeatability_mm": "_rep_mm",
        "repeatability_deg": "_rep_deg",
        "min_increment_mm": "_inc_mm",
        "min_increment_deg": "_inc_deg",
        "initial_pose": "initial_pose",
        "pivot": "pivot",
    },
    "faults": {name: name for name in (f.name for f in dataclasses.fields(FaultSettings))},
}


def _merge_split_vector(
    values: dict[str, Any], name: str, linear: str, angular: str, default: tuple[float, ...]
) -> None:
    """``repeatability_mm = [x, y, z]`` and ``repeatability_deg = [u, v, w]`` into one 6-vector."""
    first = values.pop(linear, default[:3])
    second = values.pop(angular, default[3:])
    values[name] = (*_check_vector(f"{name} (mm)", first, 3), *_check_vector(f"{name} (deg)", second, 3))


def _check_vector(name: str, value: Any, length: int) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise TypeError(f"{name} must be a sequence of {length} numbers, got {type(value).__name__}")
    if len(value) != length:
        raise ValueError(f"{name} must have {length} entries, got {len(value)}")
    out = []
    for item in value:
        if isinstance(item, bool) or not isinstance(item, int | float):
            raise TypeError(f"{name} entries must be numbers, got {item!r}")
        if not math.isfinite(item):
            raise ValueError(f"{name} entries must be finite, got {item!r}")
        out.append(float(item))
    return tuple(out)


def _check_real(
    name: str, value: Any, *, minimum: float, maximum: float = math.inf, open_minimum: bool = False
) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    low_ok = value > minimum if open_minimum else value >= minimum
    if not (math.isfinite(value) and low_ok and value <= maximum):
        bracket = "(" if open_minimum else "["
        raise ValueError(f"{name} must be in {bracket}{minimum}, {maximum}], got {value}")


def _check_count(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")


def _within_travel(config: HexapodConfig, pose: Sequence[float]) -> bool:
    if not all(
        low <= v <= high for v, low, high in zip(pose, config.travel_min, config.travel_max, strict=True)
    ):
        return False
    if not config.coupled_rotation_limit:
        return True
    load = 0.0
    for axis in range(3, 6):
        value = pose[axis]
        limit = config.travel_max[axis] if value >= 0 else -config.travel_min[axis]
        if value:
            load += (value / limit) ** 2
    return load <= 1.0 + 1e-12


def max_travel(config: HexapodConfig, start: Sequence[float], direction: Sequence[float]) -> list[float]:
    """The farthest pose ``start + t * direction`` (t >= 0) inside the travel (``TRA?``)."""
    reach = math.inf
    for value, step, low, high in zip(start, direction, config.travel_min, config.travel_max, strict=True):
        if step:
            reach = min(reach, max(0.0, ((high if step > 0 else low) - value) / step))

    def along(t: float) -> list[float]:
        return [value + t * step for value, step in zip(start, direction, strict=True)]

    if not _within_travel(config, along(reach)):
        # the coupled rotation load is convex along a line: bisect its boundary, keeping the inside end
        inside, outside = 0.0, reach
        for _ in range(80):
            middle = 0.5 * (inside + outside)
            inside, outside = (middle, outside) if _within_travel(config, along(middle)) else (inside, middle)
        reach = inside
    return along(reach)


def _toward_zero(value: float) -> float:
    """Truncate to the printed resolution (1e-6) toward zero: inside any range that contains 0."""
    return math.trunc(value * 1e6) / 1e6


class _Segment(NamedTuple):
    """A straight move from ``start`` to ``end`` (encoder poses) between ``t0`` and ``t1``; the
    repeatability error goes from ``error_start`` to ``error_end`` along the way."""

    t0: float
    t1: float
    start: tuple[float, ...]
    end: tuple[float, ...]
    error_start: tuple[float, ...]
    error_end: tuple[float, ...]

    @classmethod
    def at_rest(cls, pose: Sequence[float], error: Sequence[float], now: float) -> _Segment:
        return cls(now, now, tuple(pose), tuple(pose), tuple(error), tuple(error))

    def moving(self, now: float) -> bool:
        return now < self.t1

    def sample(self, now: float) -> tuple[list[float], list[float]]:
        if now >= self.t1:
            return list(self.end), list(self.error_end)
        s = max(0.0, (now - self.t0) / (self.t1 - self.t0))
        pose = [a + (b - a) * s for a, b in zip(self.start, self.end, strict=True)]
        error = [a + (b - a) * s for a, b in zip(self.error_start, self.error_end, strict=True)]
        return pose, error


Handler = Callable[[list[str], float], list[str] | None]


class HexapodController:
    """The C-887 state machine: one call of :meth:`execute` per received command. Thread-safe."""

    def __init__(self, config: HexapodConfig, seed: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self._clock = clock
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        now = clock()
        zero = (0.0,) * 6
        self._segment = _Segment.at_rest(config.initial_pose, zero, now)
        self._target = list(config.initial_pose)
        self._velocity = config.velocity_mm_s
        self._pivot = list(config.pivot)
        self._push = [0.0] * 6
        self._servo = False
        self._referenced = False
        self._referencing = False
        self._error = GcsErrorCode.NO_ERROR
        self._idn = f"microvis_rs C-887 emulator, {config.model}, {config.serial_number}, {config.firmware}"
        self._handlers: dict[str, Handler] = {
            "#5": self._q_moving,
            "#7": self._q_ready,
            "#24": self._stop,
            "*IDN?": lambda args, now: self._no_args(args, [self._idn]),
            "CSV?": lambda args, now: self._no_args(args, ["2.0"]),
            "ERR?": self._q_error,
            "FRF": self._reference,
            "FRF?": lambda args, now: self._per_axis(args, lambda _i: "1" if self._referenced else "0"),
            "HLP?": lambda args, now: self._no_args(args, self._help_lines()),
            "HLT": self._halt,
            "MOV": lambda args, now: self._move(args, now, relative=False),
            "MOV?": lambda args, now: self._per_axis(args, lambda i: format_number(self._target[i])),
            "MVR": lambda args, now: self._move(args, now, relative=True),
            "ONT?": self._q_on_target,
            "POS?": self._q_position,
            "SAI?": self._q_axes,
            "SPI": self._set_pivot,
            "SPI?": self._q_pivot,
            "STP": self._stop,
            "SVO": self._set_servo,
            "SVO?": lambda args, now: self._per_axis(args, lambda _i: "1" if self._servo else "0"),
            "TMN?": lambda args, now: self._per_axis(args, lambda i: format_number(config.travel_min[i])),
            "TMX?": lambda args, now: self._per_axis(args, lambda i: format_number(config.travel_max[i])),
            "TRA?": self._q_travel,
            "VER?": lambda args, now: self._no_args(args, self._version_lines()),
            "VLS": self._set_velocity,
            "VLS?": lambda args, now: self._no_args(args, [format_number(self._velocity)]),
            "VMO?": self._q_virtual_move,
        }

    # --- public views (the simulated cameras call true_pose() from other threads) ---

    def execute(self, command: str | None) -> list[str] | None:
        """Run one command (``None`` = an overlong line); return its reply lines, or None."""
        with self._lock:
            now = self._clock()
            self._settle(now)
            try:
                if command is None:
                    raise GcsCommandError(GcsErrorCode.COMMAND_TOO_LONG)
                words = command.split()
                if not words:
                    return None  # an empty line is ignored
                handler = self._handlers.get(words[0].upper())
                if handler is None:
                    raise GcsCommandError(GcsErrorCode.UNKNOWN_COMMAND, words[0])
                return handler(words[1:], now)
            except GcsCommandError as exc:
                if self._error == GcsErrorCode.NO_ERROR:
                    self._error = exc.code
                return None

    def true_pose(self) -> list[float]:
        return list(self.pose_sample().pose)

    def pose_sample(self) -> PoseSample:
        """The true pose (encoder pose + repeatability error + push) and the pivot, at one instant."""
        with self._lock:
            now = self._clock()
            pose, error = self._segment.sample(now)
            true = tuple(p + e + d for p, e, d in zip(pose, error, self._push, strict=True))
            return PoseSample(now, true, (self._pivot[0], self._pivot[1], self._pivot[2]))

    def push(self, delta: Sequence[float]) -> list[float]:
        """Move the target by ``delta`` (a pose increment) behind the controller's back; returns the
        total push. It stays until pushed back: the controller's own positions never include it."""
        step = _check_vector("delta", delta, 6)
        with self._lock:
            self._push = [total + d for total, d in zip(self._push, step, strict=True)]
            return list(self._push)

    def encoder_pose(self) -> list[float]:
        with self._lock:
            return self._segment.sample(self._clock())[0]

    def commanded_pose(self) -> list[float]:
        with self._lock:
            return list(self._target)

    def pivot(self) -> list[float]:
        with self._lock:
            return list(self._pivot)

    # --- state helpers ---

    def _settle(self, now: float) -> None:
        if self._referencing and not self._segment.moving(now):
            self._referencing = False
            self._referenced = True

    def _draw_error(self) -> tuple[float, ...]:
        """Repeatability error of one arrival: normal, sigma = r/2, truncated at +/- r."""
        out = []
        for bound in self.config.repeatability:
            value = 0.0
            if bound > 0:
                value = self._rng.gauss(0.0, bound / 2)
                while abs(value) > bound:
                    value = self._rng.gauss(0.0, bound / 2)
            out.append(value)
        return tuple(out)

    def _travel_to(self, end: Sequence[float], duration: float, now: float) -> None:
        pose, error = self._segment.sample(now)
        self._segment = _Segment(
            now, now + duration, tuple(pose), tuple(end), tuple(error), self._draw_error()
        )

    def _freeze(self, now: float) -> None:
        pose, error = self._segment.sample(now)
        self._segment = _Segment.at_rest(pose, error, now)
        self._target = pose

    def _moving_axes(self, now: float) -> list[bool]:
        moving = self._segment.moving(now)
        return [moving and a != b for a, b in zip(self._segment.start, self._segment.end, strict=True)]

    # --- argument shapes ---

    @staticmethod
    def _no_args(args: list[str], reply: list[str]) -> list[str]:
        if args:
            raise GcsCommandError(GcsErrorCode.PARAM_NR, "this command takes no arguments")
        return reply

    @staticmethod
    def _per_axis(args: list[str], value: Callable[[int], str]) -> list[str]:
        return [f"{axis}={value(AXES.index(axis))}" for axis in parse_names(args, AXES)]

    def _help_lines(self) -> list[str]:
        return ["The following commands are valid:", *(f"{cmd} {text}" for cmd, text in _HELP), "end of help"]

    def _version_lines(self) -> list[str]:
        return [f"FW_ARM: V{self.config.firmware}", f"HW: {self.config.model}", f"microvis_rs: {__version__}"]

    # --- queries ---

    def _q_error(self, args: list[str], now: float) -> list[str]:
        self._no_args(args, [])
        code, self._error = self._error, GcsErrorCode.NO_ERROR
        return [str(int(code))]

    def _q_moving(self, args: list[str], now: float) -> list[str]:
        mask = sum(1 << i for i, moving in enumerate(self._moving_axes(now)) if moving)
        return [f"{mask:X}"]

    def _q_ready(self, args: list[str], now: float) -> list[str]:
        return [chr(0xB0 if self._referencing else 0xB1)]

    def _q_axes(self, args: list[str], now: float) -> list[str]:
        if args not in ([], ["ALL"]):
            raise GcsCommandError(GcsErrorCode.PARAM_SYNTAX, "SAI? takes nothing or ALL")
        return list(AXES)

    def _q_position(self, args: list[str], now: float) -> list[str]:
        pose = self._segment.sample(now)[0]
        return self._per_axis(args, lambda i: format_number(pose[i]))

    def _q_on_target(self, args: list[str], now: float) -> list[str]:
        moving = self._moving_axes(now)
        return self._per_axis(args, lambda i: "0" if self._referencing or moving[i] else "1")

    def _q_pivot(self, args: list[str], now: float) -> list[str]:
        names = parse_names(args, PIVOT_COORDINATES)
        return [f"{name}={format_number(self._pivot[PIVOT_COORDINATES.index(name)])}" for name in names]

    def _q_travel(self, args: list[str], now: float) -> list[str]:
        pairs = parse_pairs(args, AXES)
        direction = [0.0] * 6
        for axis, text in pairs:
            direction[AXES.index(axis)] = parse_number(text)
        if not any(direction):
            raise GcsCommandError(GcsErrorCode.PARAM_OUT_OF_RANGE, "the direction vector is zero")
        reach = max_travel(self.config, self._segment.sample(now)[0], direction)
        printed = [round(value, 6) for value in reach]
        if not _within_travel(self.config, printed):
            printed = [_toward_zero(value) for value in reach]
        return [f"{axis}={format_number(printed[AXES.index(axis)])}" for axis, _ in pairs]

    def _q_virtual_move(self, args: list[str], now: float) -> list[str]:
        target = self._target_pose(args, relative=False)
        return ["1" if _within_travel(self.config, target) else "0"]

    # --- commands ---

    def _target_pose(self, args: list[str], *, relative: bool) -> list[float]:
        target = list(self._target)
        for axis, text in parse_pairs(args, AXES):
            index = AXES.index(axis)
            value = parse_number(text)
            target[index] = target[index] + value if relative else value
        return target

    def _move(self, args: list[str], now: float, *, relative: bool) -> None:
        target = self._target_pose(args, relative=relative)
        if not (self._referenced and self._servo):
            raise GcsCommandError(GcsErrorCode.MOVE_WITHOUT_REF_OR_NO_SERVO)
        if not _within_travel(self.config, target):
            raise GcsCommandError(GcsErrorCode.POS_OUT_OF_LIMITS)
        pose = self._segment.sample(now)[0]
        # steps of the minimum increment from where the platform rests or is heading, so that
        # small moves accumulate in the target until they add up to one increment
        end = [
            base + round((t - base) / inc) * inc
            for base, t, inc in zip(self._segment.end, target, self.config.min_increment, strict=True)
        ]
        self._target = target
        rotation_speed = self._velocity * self.config.rotation_deg_per_mm
        duration = max(
            abs(b - a) / (self._velocity if i < 3 else rotation_speed)
            for i, (a, b) in enumerate(zip(pose, end, strict=True))
        )
        if duration > 0:
            self._travel_to(end, duration, now)
        elif self._segment.moving(now):
            self._freeze(now)
            self._target = target

    def _reference(self, args: list[str], now: float) -> None:
        parse_names(args, AXES)
        self._servo = True
        self._referenced = False
        self._referencing = True
        self._target = [0.0] * 6
        self._travel_to(self._target, self.config.reference_time_s, now)
        if self.config.reference_time_s == 0:
            self._settle(now)

    def _stop(self, args: list[str], now: float) -> None:
        self._no_args(args, [])
        self._halt([], now)

    def _halt(self, args: list[str], now: float) -> None:
        parse_names(args, AXES)
        self._freeze(now)
        self._referencing = False
        raise GcsCommandError(GcsErrorCode.STOP)

    def _set_servo(self, args: list[str], now: float) -> None:
        states = [parse_bool(text) for _axis, text in parse_pairs(args, AXES)]
        if not states[-1] and self._segment.moving(now):
            self._freeze(now)
            self._referencing = False
        self._servo = states[-1]

    def _set_velocity(self, args: list[str], now: float) -> None:
        if len(args) != 1:
            raise GcsCommandError(GcsErrorCode.PARAM_NR, "VLS takes one velocity")
        velocity = parse_number(args[0])
        if not 0 < velocity <= self.config.max_velocity_mm_s:
            raise GcsCommandError(GcsErrorCode.VEL_OUT_OF_LIMITS)
        if self._segment.moving(now):
            raise GcsCommandError(GcsErrorCode.AXIS_IN_MOTION)
        self._velocity = velocity

    def _set_pivot(self, args: list[str], now: float) -> None:
        values = [
            (PIVOT_COORDINATES.index(name), parse_number(text))
            for name, text in parse_pairs(args, PIVOT_COORDINATES)
        ]
        pose = self._segment.sample(now)[0]
        rotations = [*pose[3:], *self._target[3:]]
        if any(abs(value) > _ANGLE_TOLERANCE_DEG for value in rotations):
            raise GcsCommandError(GcsErrorCode.SET_PIVOT_NOT_POSSIBLE)
        for index, value in values:
            self._pivot[index] = value


class LogEntry(NamedTuple):
    """One received command: monotonic time, connection number, text (``'#5'`` for control
    bytes, ``None`` for an overlong line) and the reply text actually computed (or None)."""

    time: float
    client: int
    command: str | None
    reply: str | None


class FaultInjection:
    """Communication faults, seeded and changeable at run time from any thread."""

    def __init__(self, settings: FaultSettings, seed: int) -> None:
        self._lock = threading.Lock()
        self._rng = random.Random(f"{seed}/faults")
        self._delay_s = settings.reply_delay_ms / 1000
        self._drop_probability = settings.drop_probability
        self._drop_next = settings.drop_next
        self._disconnect_countdown = settings.disconnect_after_commands

    def set_reply_delay(self, milliseconds: float) -> None:
        """Delay every reply by this many ms (replies stay in order)."""
        _check_real("milliseconds", milliseconds, minimum=0.0)
        with self._lock:
            self._delay_s = milliseconds / 1000

    def set_drop_probability(self, probability: float) -> None:
        """Drop each reply with this probability (the command is still executed)."""
        _check_real("probability", probability, minimum=0.0, maximum=1.0)
        with self._lock:
            self._drop_probability = probability

    def drop_next(self, count: int) -> None:
        """Drop the next ``count`` replies."""
        _check_count("count", count)
        with self._lock:
            self._drop_next = count

    def disconnect_after(self, commands: int) -> None:
        """Close the connection right after executing the ``commands``-th next command, before
        its reply (0 cancels)."""
        _check_count("commands", commands)
        with self._lock:
            self._disconnect_countdown = commands

    def clear(self) -> None:
        """No delay, no drops, no pending disconnect."""
        with self._lock:
            self._delay_s = 0.0
            self._drop_probability = 0.0
            self._drop_next = 0
            self._disconnect_countdown = 0

    def decide(self, has_reply: bool) -> tuple[bool, float, bool]:
        """For one executed command: (drop the reply, delay in s, disconnect now)."""
        with self._lock:
            disconnect = False
            if self._disconnect_countdown:
                self._disconnect_countdown -= 1
                disconnect = self._disconnect_countdown == 0
            drop = False
            if has_reply:
                if self._drop_next:
                    self._drop_next -= 1
                    drop = True
                elif self._drop_probability and self._rng.random() < self._drop_probability:
                    drop = True
            return drop, self._delay_s, disconnect


@dataclass(eq=False)
class _Connection:
    sock: socket.socket
    number: int
    parser: RequestParser
    outgoing: bytearray = field(default_factory=bytearray)
    delayed: deque[tuple[float, bytes]] = field(default_factory=deque)
    events: int = selectors.EVENT_READ


class HexapodEmulator(LoopbackServer):
    """A C-887 behind a TCP socket, served by one background thread.

    ``config``: a :class:`HexapodConfig`, a mapping in the TOML layout, a path to a TOML file, or
    None for the defaults. ``seed`` overrides ``config.seed`` (repeatability noise, faults).
    ``clock``: the rig clock the controller's motion runs on.
    """

    def __init__(
        self,
        config: HexapodConfig | Mapping[str, Any] | str | Path | None = None,
        *,
        seed: int | None = None,
        clock: RigClock = WALL_CLOCK,
    ) -> None:
        super().__init__()
        self.config = _coerce_config(config)
        if seed is not None:
            _check_count("seed", seed)
        self.seed = self.config.seed if seed is None else seed
        self.clock = clock  # the controller's time (a VirtualClock only with an in-process client)
        self.controller = HexapodController(self.config, self.seed, clock=clock.now)
        self.faults = FaultInjection(self.config.faults, self.seed)
        self._log: deque[LogEntry] = deque(maxlen=LOG_LENGTH)
        self._log_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._disconnect_requested = False
        self._connections: list[_Connection] = []
        self._next_number = 1
        self._command_count = 0

    # --- lifecycle ---

    def start(self, host: str = "127.0.0.1", port: int = 0) -> tuple[str, int]:
        """Bind, listen and serve in a background thread; returns the bound (host, port)."""
        if not isinstance(host, str):
            raise TypeError(f"host must be a str, got {type(host).__name__}")
        _check_count("port", port)
        if port > 65535:
            raise ValueError(f"port must be in [0, 65535], got {port}")
        return self._listen(host, port, what="emulator", thread_name="hexapod-emulator")

    # --- views for tests and the simulated cameras ---

    def true_pose(self) -> list[float]:
        """The platform's true pose [tx, ty, tz, rx, ry, rz] (mm, deg) now, repeatability error,
        motion in progress and pushes included."""
        return self.controller.true_pose()

    def pose_sample(self) -> PoseSample:
        """Monotonic time, true pose and pivot sampled together: what the simulated cameras render."""
        return self.controller.pose_sample()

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
        accepting = False
        try:
            while not self._stopping:
                if accepting != (len(self._connections) < self.config.max_clients):
                    accepting = not accepting
                    if accepting:
                        selector.register(self._listener, selectors.EVENT_READ, None)
                    else:
                        selector.unregister(self._listener)
                for key, events in selector.select(self._next_timeout()):
                    if key.fileobj is self._wake_receive:
                        self._drain_wake()
                    elif key.fileobj is self._listener:
                        self._accept(selector)
                    else:
                        connection: _Connection = key.data
                        if events & selectors.EVENT_READ:
                            self._receive(selector, connection)
                        if events & selectors.EVENT_WRITE and connection in self._connections:
                            self._flush(selector, connection)
                self._release_due(selector)
                with self._state_lock:
                    disconnect, self._disconnect_requested = self._disconnect_requested, False
                if disconnect:
                    for connection in list(self._connections):
                        self._close(selector, connection)
        finally:
            for connection in list(self._connections):
                self._close(selector, connection)
            selector.close()

    def _next_timeout(self) -> float | None:
        due = [c.delayed[0][0] for c in self._connections if c.delayed]
        return max(0.0, min(due) - time.monotonic()) if due else None

    def _accept(self, selector: selectors.BaseSelector) -> None:
        assert self._listener is not None
        try:
            sock, _peer = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        connection = _Connection(sock, self._next_number, RequestParser(self.config.max_line_length))
        self._next_number += 1
        self._connections.append(connection)
        selector.register(sock, selectors.EVENT_READ, connection)

    def _close(self, selector: selectors.BaseSelector, connection: _Connection) -> None:
        if connection not in self._connections:
            return
        self._connections.remove(connection)
        selector.unregister(connection.sock)
        connection.sock.close()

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
        for command in connection.parser.feed(data):
            reply = self.controller.execute(command)
            self._command_count += 1
            reply_text = None if reply is None else format_reply(reply).decode(CODEPAGE)
            with self._log_lock:
                self._log.append(LogEntry(time.monotonic(), connection.number, command, reply_text))
            drop, delay, disconnect = self.faults.decide(reply is not None)
            if disconnect:
                self._close(selector, connection)
                return
            if reply_text is not None and not drop:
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
        events = selectors.EVENT_READ if len(connection.outgoing) < _OUTGOING_LIMIT else 0
        if connection.outgoing:
            events |= selectors.EVENT_WRITE
        if events != connection.events:
            connection.events = events
            selector.modify(connection.sock, events, connection)


def _coerce_config(config: HexapodConfig | Mapping[str, Any] | str | Path | None) -> HexapodConfig:
    if config is None:
        return HexapodConfig()
    if isinstance(config, HexapodConfig):
        return config
    if isinstance(config, Mapping):
        return HexapodConfig.from_mapping(config)
    if isinstance(config, str | Path):
        return HexapodConfig.from_toml(config)
    raise TypeError(
        f"config must be a HexapodConfig, a mapping, a TOML path or None, got {type(config).__name__}"
    )


def serve_forever(
    host: str = "127.0.0.1",
    port: int = 50000,
    config_path: str | None = None,
    pose_port: int | None = None,
) -> int:
    """The ``microvis hexapod-sim`` command: serve until SIGINT or SIGTERM; 0 on a clean stop.

    ``pose_port``: also serve the true-pose channel (:mod:`.pose_channel`) on ``127.0.0.1:pose_port``
    (0 = a free port) for simulated cameras in other processes."""
    try:
        emulator = HexapodEmulator(config_path)
    except (OSError, ValueError, TypeError) as exc:  # TOML syntax errors are ValueErrors
        print(f"microvis hexapod-sim: bad config {config_path}: {exc}", file=sys.stderr)
        return 2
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
