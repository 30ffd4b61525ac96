"""Continuous visual servoing (``mode = "continuous"``): the hexapod keeps moving while the loop
watches, at the camera rate, instead of look-then-move.

The tick's hot work runs in Rust on its own thread (:class:`microvis_rs._native.ContinuousServo`):
newest frame triple, features in tracking mode, ``e = G (s* - s)``, the error referred to the
exposure time, PI step, per-tick clamp, new absolute target. Python only feeds frames (a producer
thread grabbing the three cameras) and sends each newest target as a ``MOV`` without waiting (a
retarget), so the decision's timing does not depend on the interpreter.

Per tick, Python also checks what only it can: the workspace before each ``MOV``, divergence, and
a frame watchdog of its own (no decision for ``watchdog_periods``: ``HLT``). ``HLT`` is sent on any
exit but convergence, on any exception and on Ctrl-C. Stop: ``in_tolerance_frames`` consecutive
frames within the stop tolerance, then the hexapod on target (``ONT?``) and the pose verified at
standstill, as in step mode; a failed verification resumes the loop.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import _native
from ..errors import SafetyError
from .gains import Gains
from .log import History, StepRecord
from .loop import ServoResult, measure_mean
from .model import GCS_AXES, POSE_KEYS, StopCondition, feature_difference, pose_vector
from .rig import HexapodRig, workspace_violation


@dataclass(frozen=True)
class ContinuousSettings:
    """``period_s``: the loop's period, the camera frame period or a multiple of it;
    ``velocity_mm_s`` / ``velocity_deg_s``: the per-tick motion bound (times the period; default
    the hexapod's ``VLS?`` and ``VLS * rotation_deg_per_mm``); ``latency_compensation``: refer the
    error to the exposure time through the commanded trajectory (the hexapod modelled as moving at
    those velocities, ``command_delay_s`` after each decision); ``in_tolerance_frames``: N of the
    stop rule; ``watchdog_periods``: k of the frame watchdog; ``divergence_ticks``: halt after this
    many consecutive ticks of growing error beyond ``divergence_factor`` times the initial one;
    ``max_time_s``: give up after this long; ``hold_s``: the stop rule counts only frames exposed
    at least this long after the start (a run that must go on, e.g. through set pushes);
    ``priority``: SCHED_FIFO priority of the loop thread
    (1-99, needs CAP_SYS_NICE; keeps other processes from delaying the tick on a busy machine);
    ``feature_options``: ``FeatureTracker`` keywords."""

    period_s: float = 1 / 15
    velocity_mm_s: float | None = None
    velocity_deg_s: float | None = None
    rotation_deg_per_mm: float = 1.0
    latency_compensation: bool = True
    command_delay_s: float = 0.0
    in_tolerance_frames: int = 3
    watchdog_periods: int = 3
    divergence_ticks: int = 10
    divergence_factor: float = 3.0
    max_time_s: float = 30.0
    hold_s: float = 0.0
    settle_timeout_s: float = 5.0
    verify_samples: int = 1
    priority: int | None = None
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
    """A thread that grabs the three cameras together and pushes each triple to the engine, at
    most once per ``period_s`` (a free-running camera paces itself). A grab error stops the
    feeding (the engine's frame watchdog then halts the loop) and is kept in :attr:`error`."""

    def __init__(self, cameras: Sequence[Any], engine: Any, period_s: float, timeout_s: float) -> None:
        self.cameras, self.engine, self.period_s, self.timeout_s = list(cameras), engine, period_s, timeout_s
        self.error: BaseException | None = None
        self.grabs = 0
        self.first_delivery: float | None = None  # the first triple's timestamp (the rig clock)
        self._stop = threading.Event()
        self._pool = ThreadPoolExecutor(max_workers=3, thread_name_prefix="microvis-grab")
        self._thread = threading.Thread(target=self._run, name="microvis-feeder", daemon=True)

    def start(self) -> FrameFeeder:
        self._thread.start()
        return self

    def _run(self) -> None:
        next_slot = time.monotonic()
        try:
            while not self._stop.is_set():
                frames = list(self._pool.map(lambda c: c.grab(self.timeout_s), self.cameras))
                if self.first_delivery is None:
                    self.first_delivery = max(float(f.timestamp) for f in frames)
                exposure = float(np.mean([exposure_time(f) for f in frames]))
                self.engine.push(*(f.image for f in frames), exposure)
                self.grabs += 1
                next_slot = max(next_slot + self.period_s, time.monotonic())
                self._stop.wait(max(0.0, next_slot - time.monotonic()))
        except BaseException as exc:  # kept for the loop to report
            self.error = exc

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._pool.shutdown(wait=False, cancel_futures=True)


def _tick_timing(d: Mapping[str, Any]) -> dict[str, Any]:
    keys = (
        "index",
        "status",
        "lateness_s",
        "wake_lateness_s",
        "missed",
        "overrun",
        "frame_seq",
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
    worked = [t for t, _ in ticks if t["status"] in ("command", "acquired", "failed")]
    return {
        "ticks": len(ticks),
        "commands": sum(1 for t, _ in ticks if t["status"] == "command"),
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
    """Drive ``rig`` continuously with an IBVC ``source`` (its ``model.control_matrix`` and
    ``goal``) until the stop rule holds and the pose is verified at standstill, a bad situation
    halts it, or ``settings.max_time_s`` passes. Every tick is logged (``extra["tick"]``: its
    timing); the end line carries the loop clock's and the decisions' statistics. ``on_step`` gets
    each tick's record once it is logged (e.g. the live view)."""
    settings = settings or ContinuousSettings()
    dofs = tuple(source.dofs)
    if tuple(gains.dofs) != dofs:
        raise ValueError(f"gains: expected gains for {dofs}, got them for {gains.dofs}")
    index = [POSE_KEYS.index(d) for d in dofs]
    goal = None if goal_pose is None else pose_vector(goal_pose, "goal_pose")
    workspace = workspace if workspace is not None else rig.workspace
    hexapod = rig.hexapod
    vls = float(hexapod.velocity)
    v_mm = settings.velocity_mm_s or vls
    v_deg = settings.velocity_deg_s or vls * settings.rotation_deg_per_mm
    velocity = np.array([v_deg if d.startswith("r") else v_mm for d in dofs])
    limit = velocity * settings.period_s
    if rig.max_step:
        limit = np.minimum(limit, [rig.max_step[d] for d in dofs])
    speeds = None
    if settings.latency_compensation:
        speeds = np.array([vls * settings.rotation_deg_per_mm if d.startswith("r") else vls for d in dofs])
    tolerances = stop.tolerances(dofs)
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

    def finish(
        status: str, reason: str, message: str, e: np.ndarray | None, verified_at: float | None = None
    ) -> ServoResult:
        if status != "converged":
            rig.halt()
        close_engine()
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

    e: np.ndarray | None = None
    try:
        while True:
            base = pose_vector(hexapod.target(), "hexapod target")
            engine = _native.ContinuousServo(
                source.model.control_matrix,
                source.goal.s,
                list(gains.kp),
                list(gains.ki),
                limit.tolist(),
                base[index].tolist(),
                period_s=settings.period_s,
                speeds=None if speeds is None else speeds.tolist(),
                command_delay_s=settings.command_delay_s,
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
                newest: dict[str, Any] | None = None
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
                    record = StepRecord(
                        step=ticks - 1,
                        time_s=d["decided_s"] - started,
                        features=d["features"],
                        feature_error=(
                            -feature_difference(source.goal.s, np.asarray(d["features"]))
                        ).tolist(),
                        error=d["error"],
                        command=d["du"],
                        position=[math.nan] * 6,
                        truth=None if truth is None else truth.tolist(),
                        truth_error=None if truth is None or goal is None else (truth - goal)[index].tolist(),
                        extra={
                            "tick": _tick_timing(d),
                            "target": d["target"],
                            "compensated": d["compensated"],
                        },
                    )
                    history.append(record)
                    if status != "command":
                        continue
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
                        return finish("halted", "diverging", f"error grew for {growing} consecutive ticks", e)
                if newest is None or newest_record is None:
                    continue
                target = base.copy()
                target[index] = newest["target"]
                problem = workspace_violation(workspace, target)
                if problem is not None:
                    return finish("halted", "outside-workspace", f"tick {newest['index']}: {problem}", e)
                t0 = time.monotonic()
                try:
                    hexapod.move_absolute({GCS_AXES[i]: float(target[i]) for i in index}, wait=False)
                except SafetyError as exc:
                    return finish("halted", "safety", f"tick {newest['index']}: {exc}", e)
                engine.sent(newest["index"], time.monotonic())
                commands += 1
                newest_record.move_s = time.monotonic() - t0
                reached = in_tolerance >= settings.in_tolerance_frames
            close_engine()
            hexapod.wait_on_target(timeout_s=settings.settle_timeout_s)
            t0 = time.monotonic()
            measurement = measure_mean(rig, settings.verify_samples)
            e, info = source.error(measurement)
            truth = measurement.truth
            history.append(
                StepRecord(
                    step=ticks,
                    time_s=t0 - started,
                    features=measurement.s.tolist(),
                    feature_error=list(info.get("feature_error", [])),
                    error=e.tolist(),
                    command=[0.0] * len(dofs),
                    position=pose_vector(rig.position(), "rig position").tolist(),
                    cond=info.get("cond"),
                    truth=None if truth is None else truth.tolist(),
                    truth_error=None if truth is None or goal is None else (truth - goal)[index].tolist(),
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
        history.finish("aborted", type(exc).__name__, message=str(exc), steps=commands, **stats)
        raise
