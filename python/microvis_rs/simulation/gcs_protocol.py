"""PI GCS 2.0 wire format as a C-887 speaks it: request framing, reply framing, error codes.

Host to controller: a byte below 0x20 other than LF is a complete single-character command (``#5``,
``#7``, ``#24``...) even when it shares a TCP segment with the next command; everything else is
split on LF. Controller to host: every reply ends with LF, and every line of a multi-line reply
except the last ends with a space before its LF (``"X=1 \\nY=2\\n"``). Text is cp1252 both ways.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from enum import IntEnum

CODEPAGE = "cp1252"
LINE_FEED = 0x0A
# LF ends a line; any other byte below 0x20 except CR is a single-character command on its own.
_SEPARATOR = re.compile(rb"[\x00-\x0c\x0e-\x1f]")


class GcsErrorCode(IntEnum):
    """Controller error codes (the numbers of PI's GCS error table) that the emulator raises."""

    NO_ERROR = 0
    PARAM_SYNTAX = 1
    UNKNOWN_COMMAND = 2
    COMMAND_TOO_LONG = 3
    MOVE_WITHOUT_REF_OR_NO_SERVO = 5
    POS_OUT_OF_LIMITS = 7
    VEL_OUT_OF_LIMITS = 8
    SET_PIVOT_NOT_POSSIBLE = 9
    STOP = 10
    INVALID_AXIS_IDENTIFIER = 15
    PARAM_OUT_OF_RANGE = 17
    AXIS_SPECIFIED_TWICE = 22
    PARAM_NR = 24
    MISSING_PARAM = 26
    AXIS_IN_MOTION = 53
    UNKNOWN_CONTROLLER_ERROR = 555
    TOO_MANY_CONNECTIONS = 1090


class GcsCommandError(Exception):
    """A command the controller refuses; ``code`` goes to the latched error register."""

    def __init__(self, code: GcsErrorCode, detail: str = "") -> None:
        super().__init__(f"GCS error {int(code)} ({code.name.lower()}){': ' + detail if detail else ''}")
        self.code = code


def single_char_name(byte: int) -> str:
    """The name GCS uses for a single-character command byte, e.g. 0x05 -> ``'#5'``."""
    return f"#{byte}"


class RequestParser:
    """Splits the byte stream from a host into commands, keeping partial lines between feeds.

    ``feed()`` returns the complete commands in arrival order: single-character commands as
    ``'#N'`` and lines as their text without the LF (a CR before the LF is dropped). A line longer
    than ``max_line`` bytes yields ``None`` once, in its place, and the rest of it up to the next LF
    is discarded: the controller reports a buffer overrun and resynchronises at the next LF.
    """

    def __init__(self, max_line: int = 512) -> None:
        if max_line < 1:
            raise ValueError(f"max_line must be >= 1, got {max_line}")
        self._max_line = max_line
        self._line = bytearray()
        self._overrun = False

    def feed(self, data: bytes) -> list[str | None]:
        commands: list[str | None] = []
        start = 0
        for match in _SEPARATOR.finditer(data):
            self._append(data[start : match.start()], commands)
            start = match.end()
            byte = data[match.start()]
            if byte == LINE_FEED:
                if self._overrun:
                    self._overrun = False
                else:
                    commands.append(self._line.rstrip(b"\r").decode(CODEPAGE, errors="ignore"))
                self._line.clear()
            else:
                commands.append(single_char_name(byte))
        self._append(data[start:], commands)
        return commands

    def _append(self, chunk: bytes, commands: list[str | None]) -> None:
        if self._overrun or not chunk:
            return
        self._line += chunk
        if len(self._line.rstrip(b"\r")) > self._max_line:
            self._overrun = True
            self._line.clear()
            commands.append(None)


def format_reply(lines: Sequence[str]) -> bytes:
    """Frame reply lines: space-LF after every line but the last, LF after the last."""
    if not lines:
        raise ValueError("a reply needs at least one line")
    return (" \n".join(lines) + "\n").encode(CODEPAGE)


def format_number(value: float) -> str:
    """A float as the controller prints it (fixed six decimals: 1 nm, 1 micro-degree)."""
    return f"{value:.6f}"


# A decimal number as a controller reads one: no underscores, no "inf" or "nan", no hex (Python's
# float() takes "0_5", "inf" and " 1 ", which a C-887 refuses with error 1).
DECIMAL = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


def parse_decimal(text: str) -> float | None:
    """``text`` as a finite decimal number, or None when it is not one (see :data:`DECIMAL`)."""
    if not DECIMAL.fullmatch(text):
        return None
    value = float(text)
    return value if math.isfinite(value) else None


def parse_number(text: str) -> float:
    """A finite decimal argument; anything else is a syntax error."""
    value = parse_decimal(text)
    if value is None:
        raise GcsCommandError(GcsErrorCode.PARAM_SYNTAX, f"not a finite decimal number: {text!r}")
    return value


def parse_bool(text: str) -> bool:
    if text not in ("0", "1"):
        raise GcsCommandError(GcsErrorCode.PARAM_SYNTAX, f"expected 0 or 1, got {text!r}")
    return text == "1"


def parse_pairs(args: Sequence[str], names: Iterable[str]) -> list[tuple[str, str]]:
    """``AXIS value AXIS value ...`` into pairs, each name checked against ``names``."""
    if not args:
        raise GcsCommandError(GcsErrorCode.MISSING_PARAM)
    if len(args) % 2:
        raise GcsCommandError(GcsErrorCode.PARAM_SYNTAX, "arguments must come in name/value pairs")
    allowed = set(names)
    pairs = list(zip(args[0::2], args[1::2], strict=True))
    seen: set[str] = set()
    for name, _ in pairs:
        if name not in allowed:
            raise GcsCommandError(GcsErrorCode.INVALID_AXIS_IDENTIFIER, name)
        if name in seen:
            raise GcsCommandError(GcsErrorCode.AXIS_SPECIFIED_TWICE, name)
        seen.add(name)
    return pairs


def parse_names(args: Sequence[str], names: Sequence[str]) -> list[str]:
    """An optional list of names (no arguments = all of them, in the controller's order)."""
    if not args:
        return list(names)
    for name in args:
        if name not in names:
            raise GcsCommandError(GcsErrorCode.INVALID_AXIS_IDENTIFIER, name)
    return list(args)
