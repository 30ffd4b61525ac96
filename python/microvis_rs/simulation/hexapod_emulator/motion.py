"""How the platform moves: jerk-limited profiles in pose space and the servo's underdamped response.

Two layers, both exact functions of time (no integration step, so any clock works, virtual ones
included):

- **The reference** ``r(t)``: each move is a straight line in pose space, planned along a path
  parameter ``s`` with a jerk-limited (S-curve) profile, so the six axes start and arrive together.
  Path units are mm; a rotation axis counts ``1 / rotation_deg_per_mm`` deg as one mm, so one set of
  velocity, acceleration and jerk limits serves both kinds of axis, the axis with the longest path
  being the one at its limits. ``r`` is continuous up to its acceleration.
- **The encoder pose** ``y(t)``: ``r`` through the position servo, a second-order system with the
  step response's overshoot and 2 % settling time of the config (``y'' = wn^2 (r - y) - 2 zeta wn
  y'``). This is what ``POS?`` reads: it lags the reference while moving and rings into the target
  after the profile ends. Its derivatives are those of ``r`` convolved with the impulse response
  ``h``, so they are bounded by the reference's times ``integral |h| = (1 + os) / (1 - os)``: the
  reference is planned at the limits divided by that gain, which keeps the encoder, overshoot
  included, within the velocity, acceleration and jerk limits.

A new move while moving (assumption: PI's documentation of this is not at hand) re-plans from the
reference's current position, velocity and acceleration. Toward a target further along the same
line it keeps going (one profile from the current state); otherwise the platform brakes to rest
along its current line within the limits and then moves straight to the new target. Either way
the position, velocity and acceleration stay continuous. A stop (``HLT``, ``STP``, ``#24``) is the
same braking without a new move.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import HexapodConfig

_BISECTIONS = 80
_GRID_PER_HALF_PERIOD = 32
_REST_MM = 1e-12
Segments = list[tuple[float, float]]  # (duration s, jerk in path units / s^3)


@dataclass(frozen=True)
class PathLimits:
    """Velocity, acceleration and jerk along the path (mm/s, mm/s^2, mm/s^3)."""

    velocity: float
    acceleration: float
    jerk: float


def _advance(s: float, v: float, a: float, jerk: float, t: float) -> tuple[float, float, float]:
    return s + v * t + a * t * t / 2 + jerk * t**3 / 6, v + a * t + jerk * t * t / 2, a + jerk * t


def _run(segments: Segments, v0: float, a0: float) -> tuple[float, float, float]:
    """Path length, velocity and acceleration at the end of ``segments`` from (0, v0, a0)."""
    s, v, a = 0.0, v0, a0
    for duration, jerk in segments:
        s, v, a = _advance(s, v, a, jerk, duration)
    return s, v, a


def velocity_change(v0: float, a0: float, v1: float, limits: PathLimits) -> Segments:
    """The shortest jerk-limited change from velocity ``v0`` and acceleration ``a0`` to ``v1`` at zero
    acceleration: jerk toward a peak acceleration (at most the limit), hold it, jerk back to zero."""
    jerk_limit, accel_limit = limits.jerk, limits.acceleration
    a0 = max(-accel_limit, min(accel_limit, a0))
    coasting = v0 + a0 * abs(a0) / (2 * jerk_limit)  # where bringing a0 straight to zero ends
    if abs(v1 - coasting) <= 1e-15 * max(1.0, abs(v1)):
        return [(abs(a0) / jerk_limit, -math.copysign(jerk_limit, a0))] if a0 else []
    sign = 1.0 if v1 > coasting else -1.0
    a_start, gain = a0 * sign, (v1 - v0) * sign
    peak = math.sqrt(max(0.0, (2 * jerk_limit * gain + a_start * a_start) / 2))
    hold = 0.0
    if peak > accel_limit:
        peak = accel_limit
        hold = (gain - (2 * peak * peak - a_start * a_start) / (2 * jerk_limit)) / peak
    return [
        (max(0.0, peak - a_start) / jerk_limit, sign * jerk_limit),
        (max(0.0, hold), 0.0),
        (peak / jerk_limit, -sign * jerk_limit),
    ]


def plan_to_rest(v0: float, a0: float, distance: float, limits: PathLimits) -> Segments | None:
    """Segments from path velocity ``v0 >= 0`` and acceleration ``a0`` that end at rest exactly
    ``distance`` further on; None when braking at once already goes further."""
    if _run(velocity_change(v0, a0, 0.0, limits), v0, a0)[0] > distance * (1 + 1e-12) + 1e-15:
        return None

    def there_and_stop(peak: float) -> tuple[Segments, float]:
        up = velocity_change(v0, a0, peak, limits)
        down = velocity_change(peak, 0.0, 0.0, limits)
        return up + down, _run(up, v0, a0)[0] + _run(down, peak, 0.0)[0]

    _, length = there_and_stop(limits.velocity)
    if length <= distance:
        up = velocity_change(v0, a0, limits.velocity, limits)
        cruise = (distance - length) / limits.velocity
        return [*up, (cruise, 0.0), *velocity_change(limits.velocity, 0.0, 0.0, limits)]
    low, high = 0.0, limits.velocity
    for _ in range(_BISECTIONS):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if there_and_stop(middle)[1] <= distance else (low, middle)
    return there_and_stop(low)[0]


@dataclass(frozen=True)
class ServoResponse:
    """The position servo as a second-order system, from its step response's overshoot (a fraction)
    and 2 % settling time (``4 / (zeta wn)``)."""

    overshoot: float
    settling_time_s: float

    @property
    def zeta(self) -> float:
        log = math.log(self.overshoot)
        return -log / math.sqrt(math.pi**2 + log * log)

    @property
    def natural_frequency(self) -> float:
        return 4.0 / (self.zeta * self.settling_time_s)

    @property
    def gain(self) -> float:
        """``integral |h| dt``: the most the servo amplifies a velocity, acceleration or jerk."""
        return (1 + self.overshoot) / (1 - self.overshoot)


@dataclass(frozen=True)
class _Piece:
    """One stretch of constant path jerk: ``r = origin + direction * s`` from time ``t0``."""

    t0: float
    origin: np.ndarray
    direction: np.ndarray  # pose change per path mm (the longest axis has 1 in path units)
    s: float
    v: float
    a: float
    jerk: float
    y: np.ndarray  # encoder pose and velocity at t0
    y_dot: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """The platform's motion from ``start`` on: the reference, the encoder, the on-target times and
    the repeatability error (which the controller cannot see) blended in along the move."""

    pieces: tuple[_Piece, ...]
    start: float
    profile_end: float
    end: tuple[float, ...]  # where the reference comes to rest
    moving_axes: tuple[bool, ...]
    on_target_at: tuple[float, ...]  # per axis: ONT? is true from then on
    error_start: tuple[float, ...]
    error_end: tuple[float, ...]
    rest_at: float  # from then on the encoder is at ``end`` (the ringing below _REST_MM)

    def moving(self, now: float) -> bool:
        return now < self.profile_end

    def _piece(self, now: float) -> _Piece:
        index = bisect.bisect_right([p.t0 for p in self.pieces], now) - 1
        return self.pieces[max(0, index)]

    def encoder(self, now: float, model: MotionModel) -> list[float]:
        if now >= self.rest_at:
            return list(self.end)
        return [float(v) for v in model.evaluate(self._piece(now), max(0.0, now - self._piece(now).t0))[3]]

    def error(self, now: float) -> list[float]:
        span = self.profile_end - self.start
        x = 1.0 if span <= 0 else min(1.0, max(0.0, (now - self.start) / span))
        blend = x * x * (3 - 2 * x)  # smooth, so the true pose has no velocity step either
        return [a + (b - a) * blend for a, b in zip(self.error_start, self.error_end, strict=True)]


class MotionModel:
    """The platform's dynamics for one config: plans trajectories and evaluates them."""

    def __init__(self, config: HexapodConfig) -> None:
        self.config = config
        self.servo = ServoResponse(config.servo_overshoot, config.servo_settling_time_s)
        rotation = config.rotation_deg_per_mm
        self._path_scale = np.array([1.0, 1.0, 1.0, 1 / rotation, 1 / rotation, 1 / rotation])
        self._tolerance = np.array(config.on_target_tolerance)
        wn, zeta = self.servo.natural_frequency, self.servo.zeta
        self._sigma, self._wd, self._wn2 = zeta * wn, wn * math.sqrt(1 - zeta * zeta), wn * wn
        # particular solution of the servo for a cubic reference: y_p = r - c1 r' + c2 r'' - c3 r'''
        lag, inertia = 2 * zeta / wn, 1 / (wn * wn)
        self._c1, self._c2, self._c3 = lag, lag * lag - inertia, lag**3 - 2 * lag * inertia

    def limits(self, velocity: float) -> PathLimits:
        """The reference's path limits at system velocity ``velocity`` (mm/s), servo gain removed."""
        gain = self.servo.gain
        return PathLimits(
            velocity / gain, self.config.acceleration_mm_s2 / gain, self.config.jerk_mm_s3 / gain
        )

    # --- analytic figures for planners and benchmarks ---

    def path_length(self, start: Sequence[float], end: Sequence[float]) -> float:
        """The move's length along its path (mm; rotations count per ``rotation_deg_per_mm``)."""
        return float(np.max(np.abs((np.asarray(end, float) - np.asarray(start, float)) * self._path_scale)))

    def move_duration(
        self, start: Sequence[float], end: Sequence[float], velocity: float | None = None
    ) -> float:
        """Seconds of profile (``#5`` true) for a move from rest at ``start`` to ``end``."""
        distance = float(
            np.max(np.abs((np.asarray(end, float) - np.asarray(start, float)) * self._path_scale))
        )
        if distance == 0:
            return 0.0
        segments = plan_to_rest(0.0, 0.0, distance, self.limits(velocity or self.config.velocity_mm_s))
        assert segments is not None
        return sum(duration for duration, _ in segments)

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
        here = np.asarray(pose, float)
        piece = _Piece(now, here, np.zeros(6), 0.0, 0.0, 0.0, 0.0, here, np.zeros(6))
        return Trajectory(
            (piece,),
            now,
            now,
            tuple(float(v) for v in here),
            (False,) * 6,
            (now,) * 6,
            tuple(error),
            tuple(error),
            now,
        )

    def retarget(
        self,
        current: Trajectory,
        now: float,
        end: Sequence[float],
        velocity: float,
        error_end: Sequence[float],
    ) -> Trajectory:
        """Go to ``end`` from the state of ``current`` at ``now`` (see the module docstring)."""
        limits = self.limits(velocity)
        piece = current._piece(now)
        s, v, a, y, y_dot = self.evaluate(piece, now - piece.t0)
        here = piece.origin + piece.direction * s
        offset = (np.asarray(end, float) - here) * self._path_scale
        distance = float(np.max(np.abs(offset)))
        legs: list[tuple[np.ndarray, np.ndarray, float, float, Segments]] = []
        if v > 0 or a != 0:
            ahead = None
            if distance > 0 and np.max(np.abs(offset / distance - piece.direction * self._path_scale)) < 1e-9:
                ahead = plan_to_rest(v, a, distance, limits)
            if ahead is not None:
                legs.append((here, piece.direction, v, a, ahead))
                distance = 0.0
            else:
                brake = velocity_change(v, a, 0.0, limits)
                legs.append((here, piece.direction, v, a, brake))
                here = here + piece.direction * _run(brake, v, a)[0]
                offset = (np.asarray(end, float) - here) * self._path_scale
                distance = float(np.max(np.abs(offset)))
        if distance > 0:
            segments = plan_to_rest(0.0, 0.0, distance, limits)
            assert segments is not None
            legs.append((here, offset / distance / self._path_scale, 0.0, 0.0, segments))
        return self._build(legs, now, y, y_dot, current, end if legs else tuple(here), error_end)

    def brake(self, current: Trajectory, now: float, velocity: float) -> Trajectory:
        """Stop as soon as the limits allow, along the current line; the error stays as it is."""
        piece = current._piece(now)
        s, v, a, y, y_dot = self.evaluate(piece, now - piece.t0)
        here = piece.origin + piece.direction * s
        legs = []
        if v > 0 or a != 0:
            brake = velocity_change(v, a, 0.0, self.limits(velocity))
            legs.append((here, piece.direction, v, a, brake))
            here = here + piece.direction * _run(brake, v, a)[0]
        return self._build(legs, now, y, y_dot, current, tuple(here), current.error(now))

    def freeze(self, current: Trajectory, now: float) -> Trajectory:
        """Servo off: the platform stays where the encoder is."""
        return self.at_rest(current.encoder(now, self), current.error(now), now)

    def _build(
        self,
        legs: list[tuple[np.ndarray, np.ndarray, float, float, Segments]],
        now: float,
        y: np.ndarray,
        y_dot: np.ndarray,
        previous: Trajectory,
        end: Sequence[float],
        error_end: Sequence[float],
    ) -> Trajectory:
        pieces: list[_Piece] = []
        t = now
        for origin, direction, v0, a0, segments in legs:
            s, v, a = 0.0, v0, a0
            for duration, jerk in segments:
                if duration <= 0:
                    continue
                piece = _Piece(t, origin, direction, s, v, a, jerk, y, y_dot)
                pieces.append(piece)
                s, v, a, y, y_dot = self.evaluate(piece, duration)
                t += duration
        end_pose = np.asarray(end, float)
        final = _Piece(t, end_pose, np.zeros(6), 0.0, 0.0, 0.0, 0.0, y, y_dot)
        pieces.append(final)
        moving = tuple(bool(any(leg[1][i] != 0 for leg in legs)) for i in range(6))
        settled = self._settled_after(final, end_pose)
        dwell = self.config.on_target_dwell_s
        on_target = tuple(
            previous.on_target_at[i]
            if not moving[i] and previous.on_target_at[i] <= now and settled[i] == t
            else settled[i] + dwell
            for i in range(6)
        )
        return Trajectory(
            tuple(pieces),
            now,
            t,
            tuple(float(v) for v in end_pose),
            moving,
            on_target,
            tuple(previous.error(now)),
            tuple(error_end),
            t + self._ringing_time(final, end_pose),
        )

    def _ringing_time(self, final: _Piece, end: np.ndarray) -> float:
        """How long after the profile the encoder's ringing stays above _REST_MM (an upper bound)."""
        e0, e0_dot = final.y - end, final.y_dot
        amplitude = float(np.max(np.sqrt(e0**2 + ((e0_dot + self._sigma * e0) / self._wd) ** 2)))
        scale = max(1.0, self._wn2**0.5)  # the rate decays alike, scaled by at most wn
        return max(0.0, math.log(amplitude * scale / _REST_MM) / self._sigma) if amplitude > 0 else 0.0

    def _settled_after(self, final: _Piece, end: np.ndarray) -> list[float]:
        """Per axis, the time after which the encoder stays within the on-target tolerance (the last
        exit from it, found on a fine grid of the decaying oscillation, refined by bisection)."""
        e0, e0_dot = final.y - end, final.y_dot
        amplitude = np.sqrt(e0**2 + ((e0_dot + self._sigma * e0) / self._wd) ** 2)
        out = []
        for axis in range(6):
            tolerance = self._tolerance[axis]
            if amplitude[axis] <= tolerance:
                out.append(final.t0)
                continue
            horizon = math.log(amplitude[axis] / tolerance) / self._sigma
            step = math.pi / self._wd / _GRID_PER_HALF_PERIOD
            grid = np.arange(0.0, horizon + step, step)
            error = np.abs(self._homogeneous(e0[axis], e0_dot[axis], grid)[0])
            outside = np.nonzero(error > tolerance)[0]
            if outside.size == 0:
                out.append(final.t0)
                continue
            low = float(grid[outside[-1]])
            high = low + step
            for _ in range(40):
                middle = 0.5 * (low + high)
                inside = (
                    abs(float(self._homogeneous(e0[axis], e0_dot[axis], np.array(middle))[0])) <= tolerance
                )
                low, high = (low, middle) if inside else (middle, high)
            out.append(final.t0 + high)
        return out

    # --- evaluation ---

    def _homogeneous(self, e0: Any, e0_dot: Any, tau: Any) -> tuple[Any, Any]:
        """The servo's free response: error and its rate ``tau`` after (e0, e0_dot)."""
        sigma, wd = self._sigma, self._wd
        decay, cos, sin = np.exp(-sigma * tau), np.cos(wd * tau), np.sin(wd * tau)
        error = decay * ((cos + sigma / wd * sin) * e0 + sin / wd * e0_dot)
        rate = decay * (-self._wn2 / wd * sin * e0 + (cos - sigma / wd * sin) * e0_dot)
        return error, rate

    def evaluate(self, piece: _Piece, tau: float) -> tuple[float, float, float, np.ndarray, np.ndarray]:
        """Path state (s, v, a) and encoder pose and velocity ``tau`` seconds into ``piece``."""
        s, v, a = _advance(piece.s, piece.v, piece.a, piece.jerk, tau)
        d = piece.direction
        c1, c2, c3 = self._c1, self._c2, self._c3
        particular_0 = piece.origin + d * (piece.s - c1 * piece.v + c2 * piece.a - c3 * piece.jerk)
        particular_0_dot = d * (piece.v - c1 * piece.a + c2 * piece.jerk)
        error, rate = self._homogeneous(piece.y - particular_0, piece.y_dot - particular_0_dot, tau)
        if np.max(np.abs(error)) < _REST_MM and np.max(np.abs(rate)) < _REST_MM:
            error, rate = np.zeros(6), np.zeros(6)  # the tail of the ringing, far below any resolution
        particular = piece.origin + d * (s - c1 * v + c2 * a - c3 * piece.jerk)
        particular_dot = d * (v - c1 * a + c2 * piece.jerk)
        return s, v, a, particular + error, particular_dot + rate
