"""Continuous visual servoing (``mode = "continuous"``): the hexapod keeps moving while the loop
watches, at the camera rate, instead of look-then-move.

The tick's hot work runs in Rust on its own thread (:class:`microvis_rs._native.ContinuousServo`):
newest frame triple, features in tracking mode, ``e = G (s* - s)``, the error referred to the
exposure time, PI step, per-tick clamp, new absolute target. Python only feeds frames (a producer
thread grabbing the three cameras) and sends each newest target as a ``MOV`` without waiting (a
retarget), so the decision's timing does not depend on the interpreter.

The error: IBVC's ``G`` is its control matrix, refreshed after each accepted Broyden update (from
consecutive decisions' feature changes and the motion law's poses at their exposures, gated like
step mode's). PBVC's error is the pose reconstructed from the calibrated planes; the tick keeps
``e = G (s* - s)`` and Python refreshes ``G`` after every decision with
:meth:`~.pbvc.PBVC.control_matrix_at`, the reconstruction linearised at the newest features (its
Jacobian plus a secant term that makes ``G (s* - s)`` the PBVC error exactly there). Why not the
reconstruction in the tick: it is Python (calibration planes, weighted closest points) and would
need a second, Rust implementation; linearised, the tick stays allocation-free and GIL-free, the
error is zero exactly at the goal, first-order exact near the newest features, and a refresh a
decision late costs only a second-order error. The stop is verified at standstill with the full
reconstruction either way.

Per tick, Python also checks what only it can: the workspace before each ``MOV``, divergence, and
a frame watchdog of its own (no decision for ``watchdog_periods``: ``HLT``). ``HLT`` is sent on any
exit but convergence, on any exception and on Ctrl-C. Stop: ``in_tolerance_frames`` consecutive
frames within the stop tolerance, then the hexapod on target (``ONT?``) and the pose verified at
standstill, as in step mode; a failed verification resumes the loop.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import _native
from ..errors import SafetyError
from ..vocabulary import (
    GCS_AXES,
    POSE_KEYS,
    Measurement,
    feature_difference,
    pose_vector,
    workspace_violation,
)
from .gains import Gains
from .log import History, StepRecord
from .loop import ServoResult, average_measurements, measure_mean
from .model import StopCondition
from .pbvc import PBVC
from .rig import HexapodRig, grab_triple


@dataclass(frozen=True)
class ContinuousSettings:
    """``period_s``: the loop's period, the camera frame period or a multiple of it;
    ``velocity_mm_s`` / ``velocity_deg_s``: the per-tick motion bound (times the period; default
    the hexapod's ``VLS?`` and ``VLS * rotation_deg_per_mm``); ``latency_compensation``: refer the
    error to the exposure time through the commanded motion, planned by ``motion`` (a
    :class:`microvis_rs.MotionModel`, the hexapod's motion law; default the rig file's
    ``[hexapod.motion]``, else the in-process emulator's) at ``VLS``, each command taking effect
    ``command_delay_s`` after it left (default the rig file's, else the emulator's command
    latency, else 0); ``adaptive_gain``: ``(gain_at_zero,
    gain_at_infinity, slope_at_zero)`` of ViSP's ``vpAdaptiveGain`` law of the error's infinity
    norm (mm, deg), multiplying the PI step (None: constant gains); ``hold_band``: a tick whose
    error (referred to the exposure) is within this fraction of the stop tolerances on every DOF
    holds the target instead of stepping (status ``"hold"``, no command; None: every tick steps):
    near the goal, a nearly deadbeat PI would pass each frame's noise into the target, and every
    retarget is a move and its settling (the continuous runs ended by chattering around the goal,
    and the verification at standstill then failed); ``broyden_min_motion``: IBVC
    with ``broyden_alpha`` updates its Jacobian once the motion since the last update reaches this
    many stop tolerances on some DOF; ``in_tolerance_frames``: N of the stop rule (1: the pose is
    then verified at standstill anyway, and each further frame costs a frame period, 0.067 s on
    the simulated rig: 0.07-0.2 s off every run of 16 against 2, none failing its verification);
    ``watchdog_periods``: k of the frame watchdog; ``divergence_ticks``: halt after this many
    consecutive ticks of growing error beyond ``divergence_factor`` times the initial one;
    ``max_time_s``: give up after this long; ``hold_s``: the stop rule counts only frames exposed
    at least this long after the start (a run that must go on, e.g. through set pushes);
    ``priority``: SCHED_FIFO priority of the loop thread
    (1-99, needs CAP_SYS_NICE; keeps other processes from delaying the tick on a busy machine);
    ``switch_interval_s``: the interpreter's thread switch interval while the loop runs (restored
    after; None: left as it is). The tick is Rust, but each command's round trips are Python and
    wait for the interpreter: at its default 5 ms a busy Python thread (the frame feeder, a camera
    callback, an in-process emulator) delays each (a command's calls took 32 ms median on the
    emulated rig, 22 ms at 0.5 ms);
    ``feature_options``: ``FeatureTracker`` keywords.

    Tuned for time to position on the realistic emulated rig (ibvc-3dof, 1.3 mm start error, 1 mm/s
    VLS; BENCHMARKS.md): the gains to pass are ``tune_gains``' (the incremental PI placed for the
    sampling period, nearly deadbeat: ``ki`` ~ 1 per tick), the clamp at the hexapod's own velocity
    and no adaptive gain. The clamp scales the whole step (its direction kept, so the targets stay
    on the error's line and the hexapod's re-plans do not slow for corners) and spans the periods
    since the last command (at most two: a tick without a new frame does not slow the target below
    the velocity bound); the first triple's full-frame acquisition is acted on. Far from the goal
    the clamp, not the gain, sets the pace (the target leads the platform by about one period's
    travel), so a gain that is lower there only slows the run
    (3.5-4.2 s to the tolerance against 3.0-3.5 s); a clamp at twice VLS gains nothing (the
    profile is already at its cruise velocity); near the goal the full gain is what ends the run."""

    period_s: float = 1 / 15
    velocity_mm_s: float | None = None
    velocity_deg_s: float | None = None
    latency_compensation: bool = True
    motion: _native.MotionModel | None = None
    command_delay_s: float | None = None
    adaptive_gain: tuple[float, float, float] | None = None
    hold_band: float | None = 0.5
    broyden_min_motion: float = 10.0
    in_tolerance_frames: int = 1
    watchdog_periods: int = 3
    divergence_ticks: int = 10
    divergence_factor: float = 3.0
    max_time_s: float = 30.0
    hold_s: float = 0.0
    settle_timeout_s: float = 5.0
    verify_samples: int = 1
    priority: int | None = None
    switch_interval_s: float | None = 0.0005
    feature_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period_s: expected a positive period, got {self.period_s!r}")
        if not (np.isfinite(self.hold_s) and 0 <= self.hold_s < self.max_time_s):
            raise ValueError(f"hold_s: expected seconds in [0, max_time_s), got {self.hold_s!r}")
        for name in ("in_tolerance_frames", "watchdog_periods", "divergence_ticks", "verify_samples"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        if self.motion is not None and not isinstance(self.motion, _native.MotionModel):
            raise TypeError(f"motion: expected a microvis_rs.MotionModel, got {type(self.motion).__name__}")
        if self.command_delay_s is not None and not (0 <= self.command_delay_s < 1):
            raise ValueError(f"command_delay_s: expected seconds in [0, 1), got {self.command_delay_s!r}")
        if self.adaptive_gain is not None and len(self.adaptive_gain) != 3:
            raise ValueError(
                "adaptive_gain: expected (gain_at_zero, gain_at_infinity, slope_at_zero), "
                f"got {self.adaptive_gain!r}"
            )
        if self.switch_interval_s is not None and not (0 < self.switch_interval_s <= 0.1):
            raise ValueError(
                f"switch_interval_s: expected seconds in (0, 0.1] or None, got {self.switch_interval_s!r}"
            )
        if self.hold_band is not None and not (np.isfinite(self.hold_band) and 0 <= self.hold_band < 1):
            raise ValueError(
                f"hold_band: expected a fraction of the stop tolerances in [0, 1) or None, "
                f"got {self.hold_band!r}"
            )
        if not (np.isfinite(self.broyden_min_motion) and self.broyden_min_motion > 0):
            raise ValueError(f"broyden_min_motion: expected a number > 0, got {self.broyden_min_motion!r}")


@contextmanager
def _switch_interval(seconds: float | None) -> Iterator[None]:
    """``sys.setswitchinterval(seconds)`` for the block (None: unchanged), restored after."""
    previous = sys.getswitchinterval()
    if seconds is not None:
        sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)


def _motion_law(rig: HexapodRig, settings: ContinuousSettings) -> tuple[Any, float]:
    """The hexapod's motion law and command delay: the settings', else the rig file's
    (``[hexapod.motion]``, on ``hexapod.motion_law``), else the in-process emulator's (None when none
    is known)."""
    if settings.motion is not None:
        return settings.motion, float(settings.command_delay_s or 0.0)
    from_rig = getattr(rig.hexapod, "motion_law", None)
    if from_rig is not None:
        law, delay = from_rig
        return law, float(delay if settings.command_delay_s is None else settings.command_delay_s)
    emulator = getattr(rig.hexapod, "emulator", None)
    law = getattr(emulator, "motion_law", None)
    delay = settings.command_delay_s
    if delay is None:
        delay = emulator.config.command_latency_s if emulator is not None else 0.0
    return law, float(delay)


class _ControlMatrix:
    """The ``G`` of ``e = G (s* - s)`` and ``s*`` for a scheme, refreshed from the decisions: IBVC's
    control matrix after accepted Broyden updates, PBVC's linearised reconstruction after every
    decision. :meth:`refresh` returns a new ``G`` or None."""

    def __init__(self, source: Any, tolerances: np.ndarray, min_motion: float) -> None:
        self.source, self.tolerances, self.min_motion = source, tolerances, min_motion
        self.pbvc = isinstance(source, PBVC)
        self.broyden = not self.pbvc and getattr(source, "broyden_alpha", None) is not None
        self.goal = np.asarray(source.goal_features if self.pbvc else source.goal.s, float)
        self.updates = self.rollbacks = 0
        self._before: Mapping[str, Any] | None = None

    def initial(self) -> np.ndarray:
        """``G`` for a new engine (whose poses start afresh: no Broyden pair across engines)."""
        self._before = None
        if self.pbvc:  # at the goal the secant term vanishes: the reconstruction's Jacobian there
            return self.source.control_matrix_at(self.goal, self.source.goal_edge_centres)
        return np.asarray(self.source.model.control_matrix, float)

    def refresh(self, d: Mapping[str, Any], history: History) -> np.ndarray | None:
        """After the newest command ``d`` of a batch."""
        if self.pbvc:
            return self.source.control_matrix_at(np.asarray(d["features"]), np.asarray(d["edges"]))
        if not self.broyden or d["status"] != "command":
            return None
        if self._before is None:
            self._before = d
            return None
        dr = np.asarray(d["exposure_pose"]) - np.asarray(self._before["exposure_pose"])
        if not np.max(np.abs(dr) / self.tolerances) >= self.min_motion:
            return None
        ds = feature_difference(np.asarray(d["features"]), np.asarray(self._before["features"]))
        self._before = d
        refused = self.source.broyden_update(ds, dr)
        if refused is not None:
            self.rollbacks += 1
            history.event("model", step=d["index"], message=refused)
            return None
        self.updates += 1
        return np.asarray(self.source.model.control_matrix, float)


def exposure_start(frame: Any) -> float:
    """When a frame's exposure began: ``meta["exposure_start"]`` where the camera gives it, else
    :func:`exposure_time`."""
    meta = getattr(frame, "meta", {}) or {}
    return float(meta["exposure_start"]) if "exposure_start" in meta else exposure_time(frame)


def exposure_time(frame: Any) -> float:
    """When a frame was exposed (``time.monotonic()`` s): the middle of ``meta["exposure_start"]``
    and ``meta["exposure_end"]`` where the camera gives them, else the time its pose was sampled
    (``meta["pose_time"]``), else its arrival time less its render time, else its arrival time."""
    meta = getattr(frame, "meta", {}) or {}
    if "exposure_start" in meta and "exposure_end" in meta:
        return 0.5 * (float(meta["exposure_start"]) + float(meta["exposure_end"]))
    if "pose_time" in meta:
        return float(meta["pose_time"])
    return float(frame.timestamp) - float(meta.get("render_s", 0.0))


class FrameFeeder:
    """A thread that grabs the three cameras together (:func:`~.rig.grab_triple`) and pushes each
    triple to the engine, in order, asking for a triple at most once per ``period_s`` (a
    free-running camera paces itself).
    Up to ``grabs_in_flight`` triples are asked for at once (the cameras' least
    ``grabs_in_flight``, default 1): a simulated camera exposes only the frames asked for, so the
    next one is asked for while the last one is still read out, or it would deliver every other
    frame of its rate. A grab error stops the feeding (the engine's frame watchdog then halts the
    loop) and is kept in :attr:`error`."""

    def __init__(self, cameras: Sequence[Any], engine: Any, period_s: float, timeout_s: float) -> None:
        self.cameras, self.engine, self.period_s, self.timeout_s = list(cameras), engine, period_s, timeout_s
        self.in_flight = max(1, min(int(getattr(c, "grabs_in_flight", 1)) for c in self.cameras))
        self.error: BaseException | None = None
        self.grabs = 0
        self.first_delivery: float | None = None  # the first triple's timestamp (the rig clock)
        self._delivered: deque[list[Any]] = deque(maxlen=4)  # the newest triples, for triple_after
        self._arrived = threading.Condition()
        self._stop = threading.Event()
        self._pool = ThreadPoolExecutor(max_workers=self.in_flight, thread_name_prefix="microvis-grab")
        self._thread = threading.Thread(target=self._run, name="microvis-feeder", daemon=True)

    def start(self) -> FrameFeeder:
        self._thread.start()
        return self

    def _run(self) -> None:
        asked: deque[Future[list[Any]]] = deque()
        next_ask = time.monotonic()
        try:
            while not self._stop.is_set():
                while len(asked) < self.in_flight:
                    if self._stop.wait(max(0.0, next_ask - time.monotonic())):
                        return
                    asked.append(self._pool.submit(grab_triple, self.cameras, self.timeout_s))
                    next_ask = max(next_ask + self.period_s, time.monotonic())
                frames = list(asked.popleft().result())
                if self.first_delivery is None:
                    self.first_delivery = max(float(f.timestamp) for f in frames)
                exposure = float(np.mean([exposure_time(f) for f in frames]))
                self.engine.push(*(f.image for f in frames), exposure)
                self.grabs += 1
                with self._arrived:
                    self._delivered.append(frames)
                    self._arrived.notify_all()
        except BaseException as exc:  # kept for the loop to report
            self.error = exc
            with self._arrived:
                self._arrived.notify_all()

    def triple_after(self, t: float, timeout_s: float) -> list[Any]:
        """The first triple fed whose three exposures started at or after ``t`` (the rig clock):
        the pose at standstill from the running stream, without stopping it and grabbing anew
        (which cost the in-flight grabs and a wait for the next exposure: 2.6 frame periods from
        the stop rule to the verified pose, against ~1.5 on the stream)."""
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while True:
                for frames in self._delivered:
                    if min(exposure_start(f) for f in frames) >= t:
                        return frames
                if self.error is not None:
                    raise self.error
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._thread.is_alive():
                    raise TimeoutError(f"no frame triple exposed after {t:.3f} within {timeout_s} s")
                self._arrived.wait(remaining)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._pool.shutdown(wait=False, cancel_futures=True)


#: The statuses of the ticks that measured the features (the engine's "command" and "hold").
MEASURED = ("command", "hold")


def verify_at_standstill(
    rig: HexapodRig, feeder: FrameFeeder | None, on_target: float, settings: ContinuousSettings
) -> Measurement:
    """The mean of ``settings.verify_samples`` measurements of triples exposed after
    ``on_target``, taken from the feeder's stream; grabbed anew where the stream has none in time
    or its features fail (the rig then grabs again as it does in step mode)."""
    if feeder is not None:
        try:
            measured, after = [], on_target
            for _ in range(settings.verify_samples):
                frames = feeder.triple_after(after, settings.watchdog_periods * settings.period_s)
                measured.append(rig.measure_frames(frames))
                after = max(exposure_start(f) for f in frames) + 1e-9
            return average_measurements(measured)
        except (TimeoutError, _native.FeatureNotFound):
            pass
    return measure_mean(rig, settings.verify_samples)


def _tick_timing(d: Mapping[str, Any]) -> dict[str, Any]:
    keys = (
        "index",
        "status",
        "lateness_s",
        "wake_lateness_s",
        "missed",
        "overrun",
        "frame_seq",
        "acquired",
        "exposure_s",
        "frame_wait_s",
        "features_s",
        "control_s",
        "skipped_frames",
        "late_frames",
    )
    return {k: d[k] for k in keys}


def _percentiles_ms(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None}
    p50, p99 = np.percentile(values, [50, 99])
    return {
        "p50_ms": round(p50 * 1e3, 3),
        "p99_ms": round(p99 * 1e3, 3),
        "max_ms": round(max(values) * 1e3, 3),
    }


def loop_timing(histories: Sequence[History]) -> dict[str, Any]:
    """The loop-timing figures of continuous runs (one history per run, e.g. per segment): ticks,
    overruns and missed deadlines, the wake-up lateness past each deadline and the decision's
    lateness (p50 / p99 / max), the stage times (frame wait, features, control, and the command
    for the ticks that sent one), frames skipped or late, decisions dropped, and each run's own
    Ticker statistics."""
    ticks = [(r.extra["tick"], r.move_s) for h in histories for r in h.records if "tick" in r.extra]
    ends = [h.end or {} for h in histories]
    worked = [t for t, _ in ticks if t["status"] in (*MEASURED, "failed") and not t["acquired"]]
    return {
        "ticks": len(ticks),
        "commands": sum(1 for t, _ in ticks if t["status"] == "command"),
        "holds": sum(1 for t, _ in ticks if t["status"] == "hold"),
        "no_frame_ticks": sum(1 for t, _ in ticks if t["status"] == "no-frame"),
        "overruns": sum(1 for t, _ in ticks if t["overrun"]),
        "missed": sum(int(t["missed"]) for t, _ in ticks),
        "wake_lateness": _percentiles_ms([t["wake_lateness_s"] for t, _ in ticks]),
        "decision_lateness": _percentiles_ms([t["lateness_s"] for t in worked]),
        "stages": {
            "frame_wait": _percentiles_ms([t["frame_wait_s"] for t in worked]),
            "features": _percentiles_ms([t["features_s"] for t in worked]),
            "control": _percentiles_ms([t["control_s"] for t in worked]),
            "command": _percentiles_ms([m for t, m in ticks if t["status"] == "command" and m is not None]),
        },
        "skipped_frames": sum(int(e.get("skipped", 0)) for e in ends),
        "late_frames": sum(  # counted by each engine from its start
            max((int(r.extra["tick"]["late_frames"]) for r in h.records if "tick" in r.extra), default=0)
            for h in histories
        ),
        "dropped": sum(int(e.get("dropped", 0)) for e in ends),
        "ticker": [e.get("tick_stats") for e in ends],
    }


def run_continuous(
    rig: HexapodRig,
    source: Any,
    gains: Gains,
    stop: StopCondition,
    *,
    settings: ContinuousSettings | None = None,
    goal_pose: Sequence[float] | None = None,
    workspace: Mapping[str, tuple[float, float]] | None = None,
    log_path: str | Path | None = None,
    header: Mapping[str, Any] | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
) -> ServoResult:
    """Drive ``rig`` continuously with an IBVC or PBVC ``source`` until the stop rule holds and the
    pose is verified at standstill, a bad situation halts it, or ``settings.max_time_s`` passes.
    Every tick is logged (``extra["tick"]``: its timing); the end line carries the loop clock's and
    the decisions' statistics. ``on_step`` gets each tick's record once it is logged (e.g. the live
    view)."""
    settings = settings or ContinuousSettings()
    dofs = tuple(source.dofs)
    if tuple(gains.dofs) != dofs:
        raise ValueError(f"gains: expected gains for {dofs}, got them for {gains.dofs}")
    index = [POSE_KEYS.index(d) for d in dofs]
    goal = None if goal_pose is None else pose_vector(goal_pose, "goal_pose")
    workspace = workspace if workspace is not None else rig.workspace
    hexapod = rig.hexapod
    law, delay = _motion_law(rig, settings)
    if settings.latency_compensation and law is None:
        raise ValueError(
            "ContinuousSettings.motion: the latency compensation needs the hexapod's motion law "
            "(a microvis_rs.MotionModel, or the rig file's [hexapod.motion]); only the in-process "
            "emulator's is known without it"
        )
    tolerances = stop.tolerances(dofs)
    control = _ControlMatrix(source, tolerances, settings.broyden_min_motion)
    if control.broyden and not settings.latency_compensation:
        raise ValueError(
            "Broyden in continuous mode needs the latency compensation (the pose at each exposure)"
        )
    vls = float(hexapod.velocity)
    v_mm = settings.velocity_mm_s or vls
    if settings.velocity_deg_s is None and law is None and any(d.startswith("r") for d in dofs):
        raise ValueError("velocity_deg_s: needed for rotations when no motion law gives rotation_deg_per_mm")
    v_deg = settings.velocity_deg_s or vls * (law.rotation_deg_per_mm if law is not None else 1.0)
    velocity = np.array([v_deg if d.startswith("r") else v_mm for d in dofs])
    limit = velocity * settings.period_s
    if rig.max_step:
        limit = np.minimum(limit, [rig.max_step[d] for d in dofs])
    compensation: dict[str, Any] = {}
    if settings.latency_compensation:
        compensation = {"motion": law, "axes": index, "velocity_mm_s": vls, "command_delay_s": delay}
    history = History(
        log_path,
        {
            "mode": "continuous",
            "dofs": list(dofs),
            "kp": list(gains.kp),
            "ki": list(gains.ki),
            "gains": gains.source,
            "stop": vars(stop),
            "period_s": settings.period_s,
            "velocity_bound": velocity.tolist(),
            "latency_compensation": settings.latency_compensation,
            "command_delay_s": delay,
            "adaptive_gain": None if settings.adaptive_gain is None else list(settings.adaptive_gain),
            "broyden": control.broyden,
            **(header or {}),
        },
        on_step=on_step,
    )
    started = time.monotonic()
    ticks = commands = 0
    engine: Any = None
    feeder: FrameFeeder | None = None
    stats: dict[str, Any] = {}
    first_delivery: float | None = None
    # A batch's records are written once its command is sent, so the command's carries its move_s.
    unwritten: list[StepRecord] = []

    def write_records() -> None:
        for r in unwritten:
            history.append(r)
        unwritten.clear()

    def close_engine() -> None:
        nonlocal engine, feeder, first_delivery
        if feeder is not None:
            feeder.stop()
            first_delivery = feeder.first_delivery if first_delivery is None else first_delivery
            feeder = None
        if engine is not None:
            engine.stop()
            stats.update(tick_stats=engine.tick_stats, decision_stats=engine.decision_stats)
            stats.update(dropped=engine.dropped, pushed=engine.pushed, skipped=engine.skipped)
            engine = None
        if control.broyden:
            stats.update(broyden_updates=control.updates, broyden_rollbacks=control.rollbacks)

    def finish(
        status: str, reason: str, message: str, e: np.ndarray | None, verified_at: float | None = None
    ) -> ServoResult:
        if status != "converged":
            rig.halt()
        close_engine()
        write_records()
        truth = None if rig.truth is None or goal is None else (pose_vector(rig.truth()) - goal)[index]
        # As in step mode: from the first frame triple to the one that verified the pose at standstill.
        seconds = None if verified_at is None or first_delivery is None else verified_at - first_delivery
        history.finish(
            status,
            reason,
            message=message,
            steps=commands,
            iterations=ticks,
            time_to_position_s=seconds,
            clock="wall",
            **stats,
        )
        return ServoResult(
            status,
            reason,
            commands,
            dofs,
            history,
            e,
            truth,
            message,
            extra=dict(stats),
            iterations=ticks,
            time_to_position_s=seconds,
        )

    def refresh_control(measured: Mapping[str, Any]) -> None:
        """G from the newest features, for the next tick (after the command: it does not wait)."""
        refreshed = control.refresh(measured, history)
        if refreshed is not None:
            engine.set_control(refreshed)

    e: np.ndarray | None = None
    with _switch_interval(settings.switch_interval_s):
        try:
            while True:
                base = pose_vector(hexapod.target(), "hexapod target")
                engine = _native.ContinuousServo(
                    control.initial(),
                    control.goal,
                    list(gains.kp),
                    list(gains.ki),
                    limit.tolist(),
                    base[index].tolist(),
                    period_s=settings.period_s,
                    **compensation,
                    adaptive_gain=settings.adaptive_gain,
                    hold_band=None
                    if settings.hold_band is None
                    else (settings.hold_band * tolerances).tolist(),
                    watchdog_periods=settings.watchdog_periods,
                    priority=settings.priority,
                    **settings.feature_options,
                )
                feeder = FrameFeeder(rig.cameras, engine, settings.period_s, rig.frame_timeout_s).start()
                in_tolerance = growing = 0
                first_size: float | None = None
                previous_size = np.inf
                reached = False
                while not reached:
                    if time.monotonic() - started > settings.max_time_s:
                        return finish("max-time", "max-time", f"not converged in {settings.max_time_s} s", e)
                    decisions = engine.recv(timeout_s=settings.watchdog_periods * settings.period_s + 0.5)
                    if not decisions:
                        return finish("halted", "watchdog", "no decision from the loop in time", e)
                    newest: dict[str, Any] | None = None  # the batch's newest command
                    newest_record: StepRecord | None = None
                    for d in decisions:
                        ticks += 1
                        status = d["status"]
                        if status in ("watchdog", "failed"):
                            cause = f"; camera: {feeder.error}" if feeder.error else ""
                            reason = "watchdog" if status == "watchdog" else "feature-lost"
                            return finish("halted", reason, f"{engine.failure}{cause}", e)
                        # Same shapes as step mode's records (NaN where a tick computed nothing); the
                        # position is not queried per tick (the loop sends, it does not poll), and the
                        # truth is the simulator's when the decision was handled, for the logs only.
                        truth = None if rig.truth is None else pose_vector(rig.truth(), "truth")
                        record = StepRecord.from_measurement(
                            ticks - 1,
                            d["decided_s"] - started,
                            d["features"],
                            d["error"],
                            d["du"],
                            None,
                            info={
                                "feature_error": -feature_difference(control.goal, np.asarray(d["features"]))
                            },
                            truth=truth,
                            truth_error=None if truth is None or goal is None else (truth - goal)[index],
                            extra={
                                "tick": _tick_timing(d),
                                "target": d["target"],
                                "compensated": d["compensated"],
                                "exposure_pose": d["exposure_pose"],
                                "gain": d["gain"],
                            },
                        )
                        unwritten.append(record)
                        if status not in MEASURED:
                            continue
                        if status == "command":
                            newest, newest_record = d, record
                        e = np.asarray(d["error"])
                        size = float(np.max(np.abs(e) / tolerances))
                        first_size = size if first_size is None else first_size
                        held = d["exposure_s"] < started + settings.hold_s
                        in_tolerance = in_tolerance + 1 if size < 1.0 and not held else 0
                        far = size > settings.divergence_factor * first_size
                        growing = growing + 1 if size > previous_size and far else 0
                        previous_size = size
                        if growing >= settings.divergence_ticks:
                            return finish(
                                "halted", "diverging", f"error grew for {growing} consecutive ticks", e
                            )
                    if newest is not None and newest_record is not None:
                        target = base.copy()
                        target[index] = newest["target"]
                        problem = workspace_violation(workspace, target)
                        if problem is not None:
                            return finish(
                                "halted", "outside-workspace", f"tick {newest['index']}: {problem}", e
                            )
                        t0 = time.monotonic()
                        try:
                            # all six axes (the others at the loop's base): no MOV? round trip for them
                            hexapod.move_absolute(
                                dict(zip(GCS_AXES, map(float, target), strict=True)), wait=False
                            )
                        except SafetyError as exc:
                            return finish("halted", "safety", f"tick {newest['index']}: {exc}", e)
                        engine.sent(newest["index"], time.monotonic())
                        commands += 1
                        newest_record.move_s = time.monotonic() - t0
                    write_records()
                    if newest is not None:
                        refresh_control(newest)
                    reached = in_tolerance >= settings.in_tolerance_frames
                hexapod.wait_on_target(timeout_s=settings.settle_timeout_s)
                t0 = time.monotonic()
                measurement = verify_at_standstill(rig, feeder, rig.clock.now(), settings)
                close_engine()
                e, info = source.error(measurement)
                # the ticks' feature error (PBVC's own error info has none): one shape for every record
                info = {**info, "feature_error": -feature_difference(control.goal, measurement.s)}
                truth = measurement.truth
                history.append(
                    StepRecord.from_measurement(
                        ticks,
                        t0 - started,
                        measurement.s,
                        e,
                        np.zeros(len(dofs)),
                        pose_vector(rig.position(), "rig position"),
                        info=info,
                        truth=truth,
                        truth_error=None if truth is None or goal is None else (truth - goal)[index],
                        measure_s=time.monotonic() - t0,
                        extra={"verify": True, "met": stop.met(e, dofs)},
                    )
                )
                if stop.met(e, dofs):
                    message = f"converged after {commands} commands"
                    return finish("converged", "stop-condition", message, e, measurement.timestamp)
        except BaseException as exc:
            rig.halt()
            close_engine()
            write_records()
            history.finish("aborted", type(exc).__name__, message=str(exc), steps=commands, **stats)
            raise
