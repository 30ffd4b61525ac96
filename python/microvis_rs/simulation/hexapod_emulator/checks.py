"""Argument checks shared by the emulator's config and its run-time fault controls."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any


def check_vector(name: str, value: Any, length: int) -> tuple[float, ...]:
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


def check_real(
    name: str, value: Any, *, minimum: float, maximum: float = math.inf, open_minimum: bool = False
) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    low_ok = value > minimum if open_minimum else value >= minimum
    if not (math.isfinite(value) and low_ok and value <= maximum):
        bracket = "(" if open_minimum else "["
        raise ValueError(f"{name} must be in {bracket}{minimum}, {maximum}], got {value}")


def check_count(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")
