"""The control task both schemes share: measure, estimate the pose error, PI step, clamp, move.

Sign convention: the controller's input ``e`` is the pose change still to make, goal minus current
(IBVC: ``e = L^+ (s* - s)``, since ``s(r + dr) ~ s(r) + L dr``; PBVC: the reconstructed goal pose
minus the reconstructed current pose). With positive gains the move ``du = PI(e)`` goes towards the
goal. Stop conditions are checked on ``e`` before each move (what a real rig can see); in
simulation the log also carries the true pose error.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .. import _native
from ..clock import WALL_CLOCK
from ..errors import SafetyError
from ..vocabulary import POSE_KEYS, Measurement, feature_difference, pose_vector, workspace_violation
from .focus import ViewDefocused
from .gains import Gains
from .log import History, StepRecord, time_to_position, timing_delta
from .model import GoalOutsideWorkspace, StopCondition
from .rig import ServoRig, measure_settled


class ErrorSource(Protocol):
    """What a scheme supplies to the loop."""

    dofs: tuple[str, ...]

    def error(self, measurement: Measurement) -> tuple[np.ndarray, dict[str, Any]]:
        """Goal minus current pose estimate (``dofs`` order) and extra log fields: ``feature_error``
        (list) and ``cond`` (float or None)."""
        ...

    def update(self, before: Measurement, after: Measurement, du: np.ndarray) -> str | None:
        """Learn from one move (e.g. Broyden); returns an event message to log, if any."""
        ...


class Scheme(ABC):
    """Base of the servo schemes (IBVC, PBVC): an :class:`ErrorSource` that runs itself through
    :func:`run_servo`, with its own fields at the head of the step log."""

    dofs: tuple[str, ...]

    @abstractmethod
    def error(self, measurement: Measurement) -> tuple[np.ndarray, dict[str, Any]]: ...

    @abstractmethod
    def update(self, before: Measurement, after: Measurement, du: np.ndarray) -> str | None: ...

    @abstractmethod
    def log_header(self) -> dict[str, Any]:
        """The scheme's fields for the step log's header (model, goal, calibration)."""

    def run(
        self,
        rig: ServoRig,
        gains: Gains,
        stop: StopCondition,
        *,
        settings: LoopSettings | None = None,
        **kwargs: Any,
    ) -> ServoResult:
        header = {**self.log_header(), **kwargs.pop("header", {})}
        return run_servo(rig, self, gains, stop, settings=settings, header=header, **kwargs)


@dataclass
class ServoResult:
    """``status``: ``"converged"``, ``"halted"`` (a bad situation; ``reason`` says which) or
    ``"max-steps"``. ``time_to_position_s`` (converged runs): rig-clock seconds from the first frame
    to the one that met the stop condition, ``time_breakdown`` where they went (see
    :func:`~.log.time_to_position`). ``steps``: relative moves made. ``iterations``: control
    iterations (measure, check the stop condition, compute) completed, the last one included:
    ``steps + 1`` on convergence. The paper's "steps" are these iterations (the points of its error
    plots, from the initial error to the first one inside the stop tolerance). Errors follow
    ``dofs``."""

    status: str
    reason: str
    steps: int
    dofs: tuple[str, ...]
    history: History
    final_error: np.ndarray | None = None
    final_truth_error: np.ndarray | None = None
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    iterations: int = 0
    time_to_position_s: float | None = None
    time_breakdown: dict[str, float] | None = None

    @property
    def converged(self) -> bool:
        return self.status == "converged"


@dataclass(frozen=True)
class LoopSettings:
    """``limit``: per-DOF clamp of each move (mm or deg; one value for translations and one for
    rotations); ``divergence_steps``: halt after this many consecutive steps of growing error;
    ``period_s``: the Ticker's pacing of the steps; ``samples_per_step``: measurements averaged at
    standstill before each step (noise on the estimated error falls as 1/sqrt(samples));
    ``dof_limits``: tighter clamps for single DOFs (pose keys -> mm or deg), e.g. a translation along
    a microscope's optical axis kept within its depth of field; ``approach``: a final approach
    (:class:`~.approach.FinalApproach`) run once ``stop`` holds, whose outcome ends the run."""

    max_steps: int = 30
    limit_mm: float = 1.0
    limit_deg: float = 1.0
    period_s: float = 0.001
    divergence_steps: int = 3
    samples_per_step: int = 1
    dof_limits: Mapping[str, float] = field(default_factory=dict)
    approach: Any = None

    def limits(self, dofs: Sequence[str]) -> np.ndarray:
        default = [self.limit_deg if d.startswith("r") else self.limit_mm for d in dofs]
        return np.array([min(v, self.dof_limits.get(d, v)) for d, v in zip(dofs, default, strict=True)])


def measure_mean(rig: ServoRig, samples: int = 1, settled: bool = False) -> Measurement:
    """The mean of ``samples`` measurements at standstill (angle features averaged as wrapped
    differences from the first); its stds are divided by sqrt(samples). ``settled``: each from a
    settled tracker (:func:`~.rig.measure_settled`)."""
    if samples < 1:
        raise ValueError(f"samples: expected >= 1, got {samples}")
    measure = (lambda: measure_settled(rig)) if settled else rig.measure
    first = measure()
    if samples == 1:
        return first
    return average_measurements([first, *(measure() for _ in range(samples - 1))])


def average_measurements(measurements: Sequence[Measurement]) -> Measurement:
    """The mean of measurements at standstill, as :func:`measure_mean` takes it."""
    first, samples = measurements[0], len(measurements)
    if samples == 1:
        return first
    bounds = [m.bias_bound for m in measurements if m.bias_bound is not None]
    return Measurement(
        s=first.s + np.mean([feature_difference(m.s, first.s) for m in measurements], axis=0),
        std=np.mean([m.std for m in measurements], axis=0) / np.sqrt(samples),
        ellipse_centres=np.mean([m.ellipse_centres for m in measurements], axis=0),
        edge_centres=np.mean([m.edge_centres for m in measurements], axis=0),
        truth=first.truth,
        timestamp=measurements[-1].timestamp,
        bias_bound=np.max(bounds, axis=0) if len(bounds) == samples else None,  # a bias does not average out
    )


def check_goal(
    goal: Sequence[float] | Mapping[str, float], workspace: Mapping[str, tuple[float, float]] | None
) -> None:
    problem = workspace_violation(workspace, pose_vector(goal, "goal"))
    if problem is not None:
        raise GoalOutsideWorkspace(f"goal pose refused before any move: {problem}")


def run_servo(
    rig: ServoRig,
    source: ErrorSource,
    gains: Gains,
    stop: StopCondition,
    *,
    settings: LoopSettings | None = None,
    goal_pose: Sequence[float] | None = None,
    workspace: Mapping[str, tuple[float, float]] | None = None,
    log_path: str | Path | None = None,
    header: Mapping[str, Any] | None = None,
    history: History | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
) -> ServoResult:
    """Drive ``rig`` until ``stop`` holds on the estimated error, a bad situation halts it, or
    ``settings.max_steps`` moves were made. The hexapod is halted on every exit but convergence;
    the log is complete in every case (also when an exception propagates). ``on_step`` gets each
    step's record once it is logged (a new history only)."""
    settings = settings or LoopSettings()
    dofs = source.dofs
    if tuple(gains.dofs) != tuple(dofs):
        raise ValueError(f"gains: expected gains for {dofs}, got them for {gains.dofs}")
    index = [POSE_KEYS.index(d) for d in dofs]
    goal = None if goal_pose is None else pose_vector(goal_pose, "goal_pose")
    if history is None:
        history = History(
            log_path,
            {
                "dofs": list(dofs),
                "kp": list(gains.kp),
                "ki": list(gains.ki),
                "gains": gains.source,
                "stop": vars(stop),
                **(header or {}),
            },
            on_step=on_step,
        )
    limits = settings.limits(dofs)
    if rig.max_step:  # the rig's own per-move safety limit
        limits = np.minimum(limits, [rig.max_step[d] for d in dofs])
    pi = _native.IncrementalPI(list(gains.kp), list(gains.ki), limits.tolist())
    tolerances = stop.tolerances(dofs)
    growing, previous_size = 0, np.inf
    samples = settings.samples_per_step
    previous: Measurement | None = None
    last_du = np.zeros(len(dofs))
    clock = getattr(rig, "clock", WALL_CLOCK)  # every time below is on the rig's clock
    started = clock.now()
    first_frame: float | None = None
    moves = iterations = 0

    def spent() -> dict[str, float]:
        return dict(getattr(rig, "timing", {}))

    def finish(
        status: str, reason: str, message: str, e: np.ndarray | None, truth: np.ndarray | None
    ) -> ServoResult:
        seconds, breakdown = time_to_position(history.records) if status == "converged" else (None, None)
        try:
            if status != "converged":
                rig.halt()
        finally:  # the log ends even when the halt fails (link gone)
            history.finish(
                status,
                reason,
                message=message,
                steps=moves,
                iterations=iterations,
                time_to_position_s=seconds,
                time_breakdown=breakdown,
                clock="virtual" if clock.virtual else "wall",
            )
        return ServoResult(
            status,
            reason,
            moves,
            dofs,
            history,
            e,
            truth,
            message,
            iterations=iterations,
            time_to_position_s=seconds,
            time_breakdown=breakdown,
        )

    truth_error: np.ndarray | None = None
    e: np.ndarray | None = None
    try:
        # Own step counter: with overrun="skip" the Ticker's grid index jumps over missed deadlines.
        for k, _tick in enumerate(_native.Ticker(settings.period_s)):
            t0, before = clock.now(), spent()
            try:
                measurement = measure_mean(rig, samples)
            except _native.FeatureNotFound as exc:
                return finish("halted", "feature-lost", f"step {k}: {exc}", e, truth_error)
            except ViewDefocused as exc:
                return finish("halted", exc.reason, f"step {k}: {exc}", e, truth_error)
            t1, measured = clock.now(), spent()
            # the frame time (rigs without frame timestamps, e.g. the synthetic plants, give 0)
            frame_time = measurement.timestamp or t1
            if first_frame is None:
                first_frame = frame_time
            if previous is not None:
                event = source.update(previous, measurement, last_du)
                if event:
                    history.event("model", step=k, message=event)
            e, info = source.error(measurement)
            position = pose_vector(rig.position(), "rig position")
            truth = measurement.truth
            truth_error = None if truth is None or goal is None else (truth - goal)[index]
            converged = stop.met(e, dofs)
            du = np.zeros(len(dofs)) if converged or k == settings.max_steps else pi.step(e)
            t2, computed = clock.now(), spent()
            record = StepRecord.from_measurement(
                k,
                t0 - started,
                measurement.s,
                e,
                du,
                position,
                info=info,
                truth=truth,
                truth_error=truth_error,
                measure_s=t1 - t0,
                compute_s=t2 - t1,
                rig_time_s=frame_time - first_frame,
                frame_wait_s=timing_delta(measured, before, "frames_s"),
                communication_s=timing_delta(computed, measured, "communication_s"),
            )
            iterations += 1
            if converged and settings.approach is not None:  # it logs this record with its first move
                out = settings.approach.run(
                    rig,
                    source,
                    history,
                    record,
                    e,
                    limits=limits,
                    workspace=workspace,
                    goal=goal,
                    started=started,
                    first_frame=first_frame,
                )
                moves, iterations = moves + out.moves, iterations + out.iterations
                return finish(out.status, out.reason, out.message, out.error, out.truth_error)
            if converged:
                history.append(record)
                return finish("converged", "stop-condition", f"converged after {moves} moves", e, truth_error)
            if k == settings.max_steps:
                history.append(record)
                return finish("max-steps", "max-steps", f"not converged after {moves} moves", e, truth_error)
            size = float(np.max(np.abs(e) / tolerances))
            growing = growing + 1 if size > previous_size else 0
            previous_size = size
            if growing >= settings.divergence_steps:
                history.append(record)
                return finish(
                    "halted", "diverging", f"error grew for {growing} consecutive steps", e, truth_error
                )
            target = position.copy()
            target[index] += du
            problem = workspace_violation(workspace, target)
            if problem is not None:
                history.append(record)
                return finish(
                    "halted", "outside-workspace", f"step {k}: move refused, {problem}", e, truth_error
                )
            try:
                rig.move_relative({d: float(v) for d, v in zip(dofs, du, strict=True)})
            except SafetyError as exc:
                history.append(record)
                return finish("halted", "safety", f"step {k}: {exc}", e, truth_error)
            moves += 1
            moved = spent()
            record.charge_move(clock.now() - t2, moved, computed)
            history.append(record)
            previous, last_du = measurement, du
    except BaseException as exc:
        # The original exception propagates; a failing halt or log end is attached to it as a note.
        try:
            rig.halt()
        except Exception as halt_failure:
            exc.add_note(f"halting the rig failed too: {type(halt_failure).__name__}: {halt_failure}")
        finally:
            if history.end is None:
                try:
                    history.finish("aborted", type(exc).__name__, message=str(exc), steps=moves)
                except OSError as log_failure:
                    history.close()
                    exc.add_note(f"ending the log failed too: {log_failure}")
        raise
    raise AssertionError("unreachable: the loop returns at max_steps")  # pragma: no cover
