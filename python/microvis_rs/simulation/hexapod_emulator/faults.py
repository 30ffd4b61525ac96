"""Communication faults of the emulated controller: delayed, dropped replies and disconnects."""

from __future__ import annotations

import random
import threading
from dataclasses import dataclass

from .checks import check_count, check_real


@dataclass(frozen=True)
class FaultSettings:
    """Communication faults at start-up; change them at run time through ``emulator.faults``."""

    reply_delay_ms: float = 0.0
    drop_probability: float = 0.0
    drop_next: int = 0
    disconnect_after_commands: int = 0  # 0 = never

    def __post_init__(self) -> None:
        check_real("faults.reply_delay_ms", self.reply_delay_ms, minimum=0.0)
        check_real("faults.drop_probability", self.drop_probability, minimum=0.0, maximum=1.0)
        check_count("faults.drop_next", self.drop_next)
        check_count("faults.disconnect_after_commands", self.disconnect_after_commands)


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
        check_real("milliseconds", milliseconds, minimum=0.0)
        with self._lock:
            self._delay_s = milliseconds / 1000

    def set_drop_probability(self, probability: float) -> None:
        """Drop each reply with this probability (the command is still executed)."""
        check_real("probability", probability, minimum=0.0, maximum=1.0)
        with self._lock:
            self._drop_probability = probability

    def drop_next(self, count: int) -> None:
        """Drop the next ``count`` replies."""
        check_count("count", count)
        with self._lock:
            self._drop_next = count

    def disconnect_after(self, commands: int) -> None:
        """Close the connection right after executing the ``commands``-th next command, before
        its reply (0 cancels)."""
        check_count("commands", commands)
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
