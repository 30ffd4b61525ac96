"""How the platform moves: jerk-limited profiles in pose space and the servo's underdamped response.

The law itself is the Rust core's (``microvis_rs._native.MotionModel``, ``microvis-core``'s
``motion`` module): the one implementation that this emulator and the continuous servo's latency
compensation both evaluate. It is an exact function of time (no integration step, so any clock
works, virtual ones included):

- **The reference** ``r(t)``: each move is a straight line in pose space, planned along a path
  parameter ``s`` with a jerk-limited (S-curve) profile, so the six axes start and arrive together.
  Path units are mm; a rotation axis counts ``1 / rotation_deg_per_mm`` deg as one mm, so one set of
  velocity, acceleration and jerk limits serves both kinds of axis, the axis with the longest path
  being the one at its limits. ``r`` is continuous up to its acceleration.
- **The encoder pose** ``y(t)``: ``r`` through the position servo, a second-order system with the
  step response's overshoot and 2 % settling time of the config (``y'' = wn^2 (r - y) - 2 zeta wn
  y'``). This is what ``POS?`` reads: it lags the reference while moving and rings into the target
  after the profile ends. Its derivatives are bounded by the reference's times ``(1 + os) / (1 -
  os)``: the reference is planned at the limits divided by that gain, which keeps the encoder,
  overshoot included, within the velocity, acceleration and jerk limits.

A new move while moving (assumption: PI's documentation of this is not at hand) re-plans from the
reference's current position, velocity and acceleration, without stopping when it can: the new
straight line to the target starts from the current position with the current velocity's and
acceleration's parts along it (their projections in path units) as its initial speed and
acceleration. It may do so when the parts across the new line, which the re-plan drops, are no more
than the limits change in one servo cycle of the controller (``SERVO_CYCLE_S`` in the law, 1 ms,
an assumption from the C-887's 1 ms wave-table points): velocity by ``acceleration * 1 ms``,
acceleration by ``jerk * 1 ms``, per axis. A target further along the same line or just off it
(the continuous servo's new target every frame) is thus approached in one profile. For a sharper
turn the platform first slows down along its line to the corner speed at which that part is half
the one-cycle change, then goes on. Otherwise (a target behind, or one too close to stop at) it
brakes to rest along its current line within the limits and then moves straight to the new
target. The encoder pose stays
continuous in position, velocity and acceleration either way (the reference's velocity steps by at
most that one-cycle change). A stop (``HLT``, ``STP``, ``#24``) is the same braking without a new
move.

This module adds what is the controller's, not the law's: ``ONT?`` (the on-target window and its
dwell) and the repeatability error blended in along each move.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ... import _native
from .config import HexapodConfig


def motion_law(config: HexapodConfig) -> _native.MotionModel:
    """The motion law of the hexapod ``config`` describes (what the continuous servo's latency
    compensation takes as ``ContinuousSettings.motion``)."""
    return _native.MotionModel(
        acceleration_mm_s2=config.acceleration_mm_s2,
        jerk_mm_s3=config.jerk_mm_s3,
        servo_overshoot=config.servo_overshoot,
        servo_settling_time_s=config.servo_settling_time_s,
        rotation_deg_per_mm=config.rotation_deg_per_mm,
    )


@dataclass(frozen=True)
class Trajectory:
    """The platform's motion from ``profile.start`` on: the law's plan, the on-target times and the
    repeatability error (which the controller cannot see) blended in along the move."""

    profile: _native.MotionProfile
    end: tuple[float, ...]  # where the reference comes to rest
    moving_axes: tuple[bool, ...]
    on_target_at: tuple[float, ...]  # per axis: ONT? is true from then on
    error_start: tuple[float, ...]
    error_end: tuple[float, ...]

    @property
    def start(self) -> float:
        return self.profile.start

    @property
    def profile_end(self) -> float:
        return self.profile.profile_end

    def moving(self, now: float) -> bool:
        return self.profile.moving(now)

    def encoder(self, now: float, model: MotionModel) -> list[float]:
        return model.law.encoder(self.profile, now)

    def error(self, now: float) -> list[float]:
        span = self.profile_end - self.start
        x = 1.0 if span <= 0 else min(1.0, max(0.0, (now - self.start) / span))
        blend = x * x * (3 - 2 * x)  # smooth, so the true pose has no velocity step either
        return [a + (b - a) * blend for a, b in zip(self.error_start, self.error_end, strict=True)]


class MotionModel:
    """The platform's dynamics for one config: plans trajectories through the law and adds the
    controller's on-target times."""

    def __init__(self, config: HexapodConfig) -> None:
        self.config = config
        self.law = motion_law(config)

    @property
    def servo_gain(self) -> float:
        """``integral |h| dt``: the most the servo amplifies a velocity, acceleration or jerk."""
        return self.law.servo_gain

    # --- analytic figures for planners and benchmarks ---

    def path_length(self, start: Sequence[float], end: Sequence[float]) -> float:
        """The move's length along its path (mm; rotations count per ``rotation_deg_per_mm``)."""
        return self.law.path_length(start, end)

    def move_duration(
        self, start: Sequence[float], end: Sequence[float], velocity: float | None = None
    ) -> float:
        """Seconds of profile (``#5`` true) for a move from rest at ``start`` to ``end``."""
        return self.law.move_duration(start, end, velocity or self.config.velocity_mm_s)

    def settle_duration(
        self, start: Sequence[float], end: Sequence[float], velocity: float | None = None
    ) -> float:
        """Seconds from the end of the profile until ``ONT?`` turns true on every axis (settling into
        the on-target tolerance, then the dwell), for a move from rest at ``start`` to ``end``."""
        rest = self.at_rest(start, (0.0,) * 6, 0.0)
        trajectory = self.retarget(rest, 0.0, end, velocity or self.config.velocity_mm_s, (0.0,) * 6)
        return max(trajectory.on_target_at) - trajectory.profile_end

    # --- planning ---

    def at_rest(self, pose: Sequence[float], error: Sequence[float], now: float) -> Trajectory:
        profile = self.law.at_rest(pose, now)
        return Trajectory(profile, tuple(profile.end), (False,) * 6, (now,) * 6, tuple(error), tuple(error))

    def retarget(
        self,
        current: Trajectory,
        now: float,
        end: Sequence[float],
        velocity: float,
        error_end: Sequence[float],
    ) -> Trajectory:
        """Go to ``end`` from the state of ``current`` at ``now`` (see the module docstring)."""
        return self._with_targets(
            self.law.retarget(current.profile, now, end, velocity), now, current, error_end
        )

    def brake(self, current: Trajectory, now: float, velocity: float) -> Trajectory:
        """Stop as soon as the limits allow, along the current line; the error stays as it is."""
        profile = self.law.brake(current.profile, now, velocity)
        return self._with_targets(profile, now, current, current.error(now))

    def freeze(self, current: Trajectory, now: float) -> Trajectory:
        """Servo off: the platform stays where the encoder is."""
        return self.at_rest(current.encoder(now, self), current.error(now), now)

    def _with_targets(
        self,
        profile: _native.MotionProfile,
        now: float,
        previous: Trajectory,
        error_end: Sequence[float],
    ) -> Trajectory:
        """``profile`` with ``ONT?``'s times: an axis turns on target once the encoder has settled
        into the window for the dwell; one the plan does not move, already on target, stays so."""
        settled = self.law.settled_after(profile, self.config.on_target_tolerance)
        moving = tuple(profile.moving_axes)
        end_of_profile = profile.profile_end
        dwell = self.config.on_target_dwell_s
        on_target = tuple(
            previous.on_target_at[i]
            if not moving[i] and previous.on_target_at[i] <= now and settled[i] == end_of_profile
            else settled[i] + dwell
            for i in range(6)
        )
        return Trajectory(
            profile, tuple(profile.end), moving, on_target, tuple(previous.error(now)), tuple(error_end)
        )
