"""Where the platform really arrives: the move errors the controller cannot see (only vision does).

Per axis, after each move (all terms are assumptions, sized so that the paper's repeatability is
what a long, reversing move sees):

- **reversal** (hysteresis): ``+h`` after a move in the positive direction, ``-h`` after a negative
  one (``h = reversal_fraction * repeatability``); it changes only when the axis reverses;
- **scale**: ``s * position``, with ``s`` a fixed calibration error plus a random part drawn once
  per unit (seed), so a move of length ``L`` is off by ``s * L``;
- **random**: a normal error of sigma ``sqrt((r/2)^2 - h^2)``, truncated so that the total stays
  within the repeatability ``r``; a move of path length ``l`` renews a fraction
  ``w = min(1, l / error_correlation_mm)`` of it (``n' = (1 - w) n + w * fresh``): a long move
  arrives with a fresh draw, a short one keeps most of the error it had;
- the minimum increment (the target rounded to it) is the controller's, see :mod:`.controller`;
- optional slow **drift** (mm/s, deg/s, from start-up) and **vibration** (normal noise on the true
  pose while the platform rests), both off by default.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

from .config import HexapodConfig


class MoveErrors:
    """The arrival error of each move, seeded."""

    def __init__(self, config: HexapodConfig, seed: int) -> None:
        self.config = config
        self._rng = random.Random(seed)
        self._noise_rng = random.Random(f"{seed}/vibration")
        scale_rng = random.Random(f"{seed}/scale")
        self.scale = tuple(
            fixed + scale_rng.gauss(0.0, config.scale_error_sigma) for fixed in config.scale_error_fixed
        )
        self.reversal = tuple(config.reversal_fraction * r for r in config.repeatability)
        self._random_sigma = tuple(
            math.sqrt(max(0.0, (r / 2) ** 2 - h * h))
            for r, h in zip(config.repeatability, self.reversal, strict=True)
        )
        self._direction = [0.0] * 6
        self._random = [0.0] * 6

    def arrival(
        self, start: Sequence[float], end: Sequence[float], path_length_mm: float
    ) -> tuple[float, ...]:
        """The error (true - encoder pose) once a move from ``start`` to ``end`` has arrived."""
        renewed = min(1.0, path_length_mm / self.config.error_correlation_mm)
        out = []
        for axis in range(6):
            step = end[axis] - start[axis]
            if step:
                self._direction[axis] = math.copysign(1.0, step)
            bound = self.config.repeatability[axis] - self.reversal[axis]
            fresh = self._truncated(self._random_sigma[axis], bound)
            self._random[axis] = (1 - renewed) * self._random[axis] + renewed * fresh
            hysteresis = self.reversal[axis] * self._direction[axis]
            out.append(hysteresis + self.scale[axis] * end[axis] + self._random[axis])
        return tuple(out)

    def at_rest(self, since_start_s: float, resting: bool) -> list[float]:
        """Drift since start-up, plus vibration when ``resting``: added to the true pose per sample."""
        drift = [rate * since_start_s for rate in self.config.drift]
        if not resting:
            return drift
        return [
            d + (self._noise_rng.gauss(0.0, s) if s else 0.0)
            for d, s in zip(drift, self.config.vibration, strict=True)
        ]

    def _truncated(self, sigma: float, bound: float) -> float:
        if sigma <= 0 or bound <= 0:
            return 0.0
        while True:
            value = self._rng.gauss(0.0, sigma)
            if abs(value) <= bound:
                return value
