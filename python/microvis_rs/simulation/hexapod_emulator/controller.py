"""The C-887 controller model: servo and referencing state, targets, the error register, and the
platform's motion (:mod:`.motion`) with the repeatability error the controller cannot see.

Time comes only from the injected :class:`~microvis_rs.clock.RigClock`: every state is a function
of ``clock.now()``, so the model runs the same on the wall clock and on a virtual one. Commands
arrive through :meth:`HexapodController.execute` (the GCS command table is :mod:`.commands`).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Sequence
from typing import TypeVar

from ...clock import WALL_CLOCK, RigClock
from ..gcs_protocol import GcsCommandError, GcsErrorCode
from ..pose_channel import PoseSample
from .checks import check_vector
from .commands import run_command
from .config import HexapodConfig
from .errors import MoveErrors
from .motion import MotionModel, Trajectory
from .workspace import within_travel

_ANGLE_TOLERANCE_DEG = 1e-9
#: How far back :meth:`HexapodController.pose_sample` can look (s): the trajectories and pushes
#: of the last ten seconds, far longer than any exposure, readout and render of a camera frame.
POSE_HISTORY_S = 10.0
_T = TypeVar("_T")


class HexapodController:
    """The C-887 state machine: one call of :meth:`execute` per received command. Thread-safe."""

    def __init__(self, config: HexapodConfig, seed: int, clock: RigClock = WALL_CLOCK) -> None:
        self.config: HexapodConfig = config
        self.clock = clock
        self.motion = MotionModel(config)
        self.errors = MoveErrors(config, seed)
        self._lock = threading.Lock()
        self._started = clock.now()
        at_rest = self.motion.at_rest(config.initial_pose, (0.0,) * 6, self._started)
        # (since, trajectory) and (since, total push), oldest first: the true pose at a past
        # instant; the newest entries are the present ones
        self._trajectories: deque[tuple[float, Trajectory]] = deque([(-math.inf, at_rest)])
        self._pushes: deque[tuple[float, tuple[float, ...]]] = deque([(-math.inf, (0.0,) * 6)])
        self.target: list[float] = list(config.initial_pose)
        self.velocity: float = config.velocity_mm_s
        self.pivot_point: list[float] = list(config.pivot)
        self.servo: bool = False
        self.referenced: bool = False
        self._referenced_at: float | None = None  # while referencing: when it completes
        self.error = GcsErrorCode.NO_ERROR

    # --- the command entry point ---

    def execute(self, command: str | None) -> list[str] | None:
        """Run one command (``None`` = an overlong line); return its reply lines, or None. A command
        that fails, even through a fault of the emulator itself, sets the error register (555 for
        an internal fault) and gets no reply, as a failed GCS query does."""
        with self._lock:
            now = self.clock.now()
            self._update(now)
            try:
                return run_command(self, command, now)
            except GcsCommandError as exc:
                self.latch(exc.code)
            except Exception:  # a bug must cost one command, never the server
                self.latch(GcsErrorCode.UNKNOWN_CONTROLLER_ERROR)
            return None

    def latch(self, code: GcsErrorCode) -> None:
        """The first error sticks until ``ERR?`` reads and clears it."""
        if self.error == GcsErrorCode.NO_ERROR:
            self.error = code

    # --- views (the simulated cameras call them from other threads) ---

    def true_pose(self, at: float | None = None) -> list[float]:
        return list(self.pose_sample(at).pose)

    @property
    def trajectory(self) -> Trajectory:
        return self._trajectories[-1][1]

    @trajectory.setter
    def trajectory(self, trajectory: Trajectory) -> None:
        """Every re-plan starts at ``clock.now()`` (the command's time): kept with it for
        :meth:`pose_sample` at past instants."""
        _keep(self._trajectories, self.clock.now(), trajectory)

    def pose_sample(self, at: float | None = None) -> PoseSample:
        """The true pose (encoder pose + repeatability error + push) and the pivot, at one instant:
        now, or the rig-clock time ``at`` (at most :data:`POSE_HISTORY_S` ago; later than now reads
        now). A simulated camera samples its exposure's instants so, however late its thread runs."""
        with self._lock:
            now = self.clock.now()
            when = now if at is None else min(float(at), now)
            if not when >= now - POSE_HISTORY_S:
                raise ValueError(
                    f"at: expected a time at most {POSE_HISTORY_S} s ago, got {at!r} (now {now})"
                )
            trajectory = _in_effect(self._trajectories, when)
            push = _in_effect(self._pushes, when)
            pose = trajectory.encoder(when, self.motion)
            error = trajectory.error(when)
            slow = self.errors.at_rest(when - self._started, resting=not trajectory.moving(when))
            true = tuple(p + e + d + w for p, e, d, w in zip(pose, error, push, slow, strict=True))
            return PoseSample(when, true, (self.pivot_point[0], self.pivot_point[1], self.pivot_point[2]))

    def push(self, delta: Sequence[float]) -> list[float]:
        """Move the target by ``delta`` (a pose increment) behind the controller's back; returns the
        total push. It stays until pushed back: the controller's own positions never include it."""
        step = check_vector("delta", delta, 6)
        with self._lock:
            total = tuple(value + d for value, d in zip(self._pushes[-1][1], step, strict=True))
            if not all(math.isfinite(value) for value in total):
                raise ValueError(f"the total push {list(total)} would not be finite; refused")
            _keep(self._pushes, self.clock.now(), total)
            return list(total)

    def encoder_pose(self, now: float | None = None) -> list[float]:
        with self._lock:
            return self.trajectory.encoder(self.clock.now() if now is None else now, self.motion)

    def commanded_pose(self) -> list[float]:
        with self._lock:
            return list(self.target)

    def pivot(self) -> list[float]:
        with self._lock:
            return list(self.pivot_point)

    # --- state changes (called by the command table, under the lock) ---

    @property
    def referencing(self) -> bool:
        return self._referenced_at is not None

    def _update(self, now: float) -> None:
        if self._referenced_at is not None and now >= self._referenced_at:
            self._referenced_at = None
            self.referenced = True

    def moving_axes(self, now: float) -> list[bool]:
        moving = self.trajectory.moving(now)
        return [moving and axis for axis in self.trajectory.moving_axes]

    def on_target(self, now: float) -> list[bool]:
        return [not self.referencing and now >= t for t in self.trajectory.on_target_at]

    def _arrival_error(self, end: Sequence[float]) -> tuple[float, ...]:
        start = self.trajectory.end
        return self.errors.arrival(start, end, self.motion.path_length(start, end))

    def move(self, target: list[float], now: float) -> None:
        """Go to ``target`` (checked by the caller), re-planning from the present motion."""
        if not (self.referenced and self.servo):
            raise GcsCommandError(GcsErrorCode.MOVE_WITHOUT_REF_OR_NO_SERVO)
        if not within_travel(self.config, target):
            raise GcsCommandError(GcsErrorCode.POS_OUT_OF_LIMITS)
        # steps of the minimum increment from where the platform rests or is heading, so that
        # small moves accumulate in the target until they add up to one increment
        end = [
            base + round((t - base) / inc) * inc
            for base, t, inc in zip(self.trajectory.end, target, self.config.min_increment, strict=True)
        ]
        self.target = target
        if end != list(self.trajectory.end) or self.trajectory.moving(now):
            self.trajectory = self.motion.retarget(
                self.trajectory, now, end, self.velocity, self._arrival_error(end)
            )

    def reference(self, now: float) -> None:
        """``FRF``: servo on, drive to the zero pose; referenced once there and on target, and not
        before ``reference_time_s``."""
        self.servo = True
        self.referenced = False
        self.target = [0.0] * 6
        self.trajectory = self.motion.retarget(
            self.trajectory, now, self.target, self.velocity, self._arrival_error(self.target)
        )
        self._referenced_at = max(now + self.config.reference_time_s, *self.trajectory.on_target_at)
        self._update(now)

    def halt(self, now: float) -> None:
        """``HLT``, ``STP``, ``#24``: brake to rest within the limits; the target becomes that pose."""
        self.trajectory = self.motion.brake(self.trajectory, now, self.velocity)
        self.target = list(self.trajectory.end)
        self._referenced_at = None
        raise GcsCommandError(GcsErrorCode.STOP)

    def set_servo(self, on: bool, now: float) -> None:
        if not on and self.trajectory.moving(now):
            self.trajectory = self.motion.freeze(self.trajectory, now)
            self.target = list(self.trajectory.end)
            self._referenced_at = None
        self.servo = on

    def set_velocity(self, velocity: float, now: float) -> None:
        if not 0 < velocity <= self.config.max_velocity_mm_s:
            raise GcsCommandError(GcsErrorCode.VEL_OUT_OF_LIMITS)
        if self.trajectory.moving(now):
            raise GcsCommandError(GcsErrorCode.AXIS_IN_MOTION)
        self.velocity = velocity

    def set_pivot(self, values: list[tuple[int, float]], now: float) -> None:
        rotations = [*self.trajectory.end[3:], *self.target[3:]]  # where it rests or is heading
        if any(abs(value) > _ANGLE_TOLERANCE_DEG for value in rotations):
            raise GcsCommandError(GcsErrorCode.SET_PIVOT_NOT_POSSIBLE)
        for index, value in values:
            self.pivot_point[index] = value


def _keep(history: deque[tuple[float, _T]], since: float, value: _T) -> None:
    """Append ``(since, value)`` and forget what went out of effect before :data:`POSE_HISTORY_S`."""
    history.append((since, value))
    while len(history) > 1 and history[1][0] <= since - POSE_HISTORY_S:
        history.popleft()


def _in_effect(history: deque[tuple[float, _T]], when: float) -> _T:
    """The value of ``history`` in effect at ``when`` (the last one set at or before it)."""
    for since, value in reversed(history):
        if since <= when:
            return value
    return history[0][1]
