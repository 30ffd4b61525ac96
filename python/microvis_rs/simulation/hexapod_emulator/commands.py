"""The GCS command table: each command's arguments parsed and checked, its effect on the
:class:`~.controller.HexapodController`, and its reply lines (``HLP?`` lists them).

Unknown commands are error 2, malformed arguments error 1, an unknown axis 15, an overlong line 3;
a query that fails sends no reply. ``MVR`` is relative to the last commanded target. ``TRA?``
answers per requested axis the farthest position reachable from ``POS?`` along the direction,
rounded to the printed resolution or truncated toward zero where rounding would leave the travel,
so a ``MOV`` to it is always accepted.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from ..._native import __version__
from ...vocabulary import GCS_AXES
from ..gcs_protocol import (
    GcsCommandError,
    GcsErrorCode,
    format_number,
    parse_bool,
    parse_names,
    parse_number,
    parse_pairs,
)
from .config import PIVOT_COORDINATES
from .workspace import max_travel, toward_zero, within_travel

if TYPE_CHECKING:
    from .controller import HexapodController

Handler = Callable[["HexapodController", list[str], float], list[str] | None]

HELP = (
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


def run_command(controller: HexapodController, command: str | None, now: float) -> list[str] | None:
    """Parse and run one command on ``controller`` (locked by the caller)."""
    if command is None:
        raise GcsCommandError(GcsErrorCode.COMMAND_TOO_LONG)
    words = command.split()
    if not words:
        return None  # an empty line is ignored
    handler = COMMANDS.get(words[0].upper())
    if handler is None:
        raise GcsCommandError(GcsErrorCode.UNKNOWN_COMMAND, words[0])
    return handler(controller, words[1:], now)


# --- argument shapes ---


def no_args(args: list[str], reply: list[str]) -> list[str]:
    if args:
        raise GcsCommandError(GcsErrorCode.PARAM_NR, "this command takes no arguments")
    return reply


def per_axis(args: list[str], value: Callable[[int], str]) -> list[str]:
    return [f"{axis}={value(GCS_AXES.index(axis))}" for axis in parse_names(args, GCS_AXES)]


def target_pose(c: HexapodController, args: list[str], *, relative: bool) -> list[float]:
    target = list(c.target)
    for axis, text in parse_pairs(args, GCS_AXES):
        index = GCS_AXES.index(axis)
        value = parse_number(text)
        target[index] = target[index] + value if relative else value
    return target


# --- queries ---


def _q_error(c: HexapodController, args: list[str], now: float) -> list[str]:
    no_args(args, [])
    code, c.error = c.error, GcsErrorCode.NO_ERROR
    return [str(int(code))]


def _q_moving(c: HexapodController, args: list[str], now: float) -> list[str]:
    mask = sum(1 << i for i, moving in enumerate(c.moving_axes(now)) if moving)
    return [f"{mask:X}"]


def _q_axes(c: HexapodController, args: list[str], now: float) -> list[str]:
    if args not in ([], ["ALL"]):
        raise GcsCommandError(GcsErrorCode.PARAM_SYNTAX, "SAI? takes nothing or ALL")
    return list(GCS_AXES)


def _q_position(c: HexapodController, args: list[str], now: float) -> list[str]:
    pose = c.trajectory.encoder(now, c.motion)
    return per_axis(args, lambda i: format_number(pose[i]))


def _q_on_target(c: HexapodController, args: list[str], now: float) -> list[str]:
    on_target = c.on_target(now)
    return per_axis(args, lambda i: "1" if on_target[i] else "0")


def _q_pivot(c: HexapodController, args: list[str], now: float) -> list[str]:
    names = parse_names(args, PIVOT_COORDINATES)
    return [f"{name}={format_number(c.pivot_point[PIVOT_COORDINATES.index(name)])}" for name in names]


def _q_travel(c: HexapodController, args: list[str], now: float) -> list[str]:
    pairs = parse_pairs(args, GCS_AXES)
    direction = [0.0] * 6
    for axis, text in pairs:
        direction[GCS_AXES.index(axis)] = parse_number(text)
    if not any(direction):
        raise GcsCommandError(GcsErrorCode.PARAM_OUT_OF_RANGE, "the direction vector is zero")
    reach = max_travel(c.config, c.trajectory.encoder(now, c.motion), direction)
    printed = [round(value, 6) for value in reach]
    if not within_travel(c.config, printed):
        printed = [toward_zero(value) for value in reach]
    return [f"{axis}={format_number(printed[GCS_AXES.index(axis)])}" for axis, _ in pairs]


def _q_virtual_move(c: HexapodController, args: list[str], now: float) -> list[str]:
    return ["1" if within_travel(c.config, target_pose(c, args, relative=False)) else "0"]


def _idn(c: HexapodController) -> str:
    cfg = c.config
    return f"microvis_rs C-887 emulator, {cfg.model}, {cfg.serial_number}, {cfg.firmware}"


# --- commands ---


def _move(c: HexapodController, args: list[str], now: float, *, relative: bool) -> None:
    c.move(target_pose(c, args, relative=relative), now)


def _reference(c: HexapodController, args: list[str], now: float) -> None:
    parse_names(args, GCS_AXES)
    c.reference(now)


def _halt(c: HexapodController, args: list[str], now: float) -> None:
    parse_names(args, GCS_AXES)
    c.halt(now)


def _stop(c: HexapodController, args: list[str], now: float) -> None:
    no_args(args, [])
    c.halt(now)


def _set_servo(c: HexapodController, args: list[str], now: float) -> None:
    states = [parse_bool(text) for _axis, text in parse_pairs(args, GCS_AXES)]
    c.set_servo(states[-1], now)  # one platform: the last pair wins


def _set_velocity(c: HexapodController, args: list[str], now: float) -> None:
    if len(args) != 1:
        raise GcsCommandError(GcsErrorCode.PARAM_NR, "VLS takes one velocity")
    c.set_velocity(parse_number(args[0]), now)


def _set_pivot(c: HexapodController, args: list[str], now: float) -> None:
    values = [
        (PIVOT_COORDINATES.index(name), parse_number(text))
        for name, text in parse_pairs(args, PIVOT_COORDINATES)
    ]
    c.set_pivot(values, now)


COMMANDS: dict[str, Handler] = {
    "#5": _q_moving,
    "#7": lambda c, args, now: [chr(0xB0 if c.referencing else 0xB1)],
    "#24": _stop,
    "*IDN?": lambda c, args, now: no_args(args, [_idn(c)]),
    "CSV?": lambda c, args, now: no_args(args, ["2.0"]),
    "ERR?": _q_error,
    "FRF": _reference,
    "FRF?": lambda c, args, now: per_axis(args, lambda _i: "1" if c.referenced else "0"),
    "HLP?": lambda c, args, now: no_args(
        args, ["The following commands are valid:", *(f"{cmd} {text}" for cmd, text in HELP), "end of help"]
    ),
    "HLT": _halt,
    "MOV": lambda c, args, now: _move(c, args, now, relative=False),
    "MOV?": lambda c, args, now: per_axis(args, lambda i: format_number(c.target[i])),
    "MVR": lambda c, args, now: _move(c, args, now, relative=True),
    "ONT?": _q_on_target,
    "POS?": _q_position,
    "SAI?": _q_axes,
    "SPI": _set_pivot,
    "SPI?": _q_pivot,
    "STP": _stop,
    "SVO": _set_servo,
    "SVO?": lambda c, args, now: per_axis(args, lambda _i: "1" if c.servo else "0"),
    "TMN?": lambda c, args, now: per_axis(args, lambda i: format_number(c.config.travel_min[i])),
    "TMX?": lambda c, args, now: per_axis(args, lambda i: format_number(c.config.travel_max[i])),
    "TRA?": _q_travel,
    "VER?": lambda c, args, now: no_args(
        args, [f"FW_ARM: V{c.config.firmware}", f"HW: {c.config.model}", f"microvis_rs: {__version__}"]
    ),
    "VLS": _set_velocity,
    "VLS?": lambda c, args, now: no_args(args, [format_number(c.velocity)]),
    "VMO?": _q_virtual_move,
}
