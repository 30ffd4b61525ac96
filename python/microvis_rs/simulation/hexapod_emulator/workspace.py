"""The platform's workspace: the travel ranges, the coupled rotation limit and ``TRA?``'s reach."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .config import HexapodConfig


def within_travel(config: HexapodConfig, pose: Sequence[float]) -> bool:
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

    if not within_travel(config, along(reach)):
        # the coupled rotation load is convex along a line: bisect its boundary, keeping the inside end
        inside, outside = 0.0, reach
        for _ in range(80):
            middle = 0.5 * (inside + outside)
            inside, outside = (middle, outside) if within_travel(config, along(middle)) else (inside, middle)
        reach = inside
    return along(reach)


def toward_zero(value: float) -> float:
    """Truncate to the printed resolution (1e-6) toward zero: inside any range that contains 0."""
    return math.trunc(value * 1e6) / 1e6
