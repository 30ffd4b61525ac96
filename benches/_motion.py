"""Image motion of a servo run for the tracking benches, so that a tracker's prediction (its last
fit) is never exact: the frames are rendered once, outside the timing, at positions 0.5-3 px apart,
and played forth and back (every step between two calls, the turn-arounds included, is one of
those). microvis_rs and the OpenCV baseline see the same frames in the same order.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
import pytest

MIN_STEP_PX, MAX_STEP_PX = 0.5, 3.0
FRAMES_TIMED = 16  # with --benchmark-enable
FRAMES_SMOKE = 2  # the default run (--benchmark-disable: each bench body runs once)


def benchmarks_enabled(config: pytest.Config) -> bool:
    """pytest-benchmark's own rule, for fixtures that render before the benchmark fixture exists."""
    return bool(config.getoption("benchmark_enable") or not config.getoption("benchmark_disable"))


def frame_count(config: pytest.Config) -> int:
    return FRAMES_TIMED if benchmarks_enabled(config) else FRAMES_SMOKE


def servo_path(n: int, seed: int = 0) -> np.ndarray:
    """``n`` image offsets (px, from 0): steps of 0.5-3 px, heading turning smoothly as a servo's does."""
    rng = np.random.default_rng(seed)
    lengths = rng.uniform(MIN_STEP_PX, MAX_STEP_PX, n - 1)
    heading = np.cumsum(rng.normal(0.0, 0.6, n - 1)) + rng.uniform(0.0, 2 * np.pi)
    steps = lengths[:, None] * np.c_[np.cos(heading), np.sin(heading)]
    return np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])


def forth_and_back(n: int) -> Iterator[int]:
    """Frame indices 0, 1, ..., n-1, n-2, ..., 1, 0, 1, ... forever."""
    return itertools.cycle([*range(n), *range(n - 2, 0, -1)])
