"""The final approach to the rig's physical limit (step mode), after the PI loop has brought the
error within a coarse hand-over tolerance.

Why: a hexapod places a short move in one direction far better than its repeatability (which is
dominated by reversal, i.e. hysteresis), and the features see a few nanometres. So, as metrology
does, every axis is approached from one side: each iteration averages ``samples`` frames at
standstill (chosen from the :class:`~.budget.PrecisionBudget`), stops when every estimated error is
within the budget's floor, else corrects the whole estimated error in one step (the tuned gain is
~1) with the last move on each axis in that axis's approach direction: an axis whose correction
goes the other way first overshoots by ``overshoot`` (its repeatability, more than the span of
its reversal error) and then returns; a longer overshoot would only renew more of the random
arrival error. The approach direction of an axis is that of the PI loop's last
move on it, so that the hand-over itself is not a reversal.

:func:`one_sided_moves` and :func:`approach_directions` are the building blocks for other modes
(e.g. a continuous loop's final approach).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..clock import WALL_CLOCK
from ..errors import SafetyError
from ..vocabulary import POSE_KEYS, pose_vector, workspace_violation
from .budget import PrecisionBudget
from .log import History, StepRecord, time_to_position, timing_delta
from .loop import ErrorSource, ServoResult, measure_mean
from .model import StopCondition
from .rig import ServoRig

# The goal for the final true error: 1 um, 0.002 deg.
PRECISION_GOAL = StopCondition(1.0, 0.002)
# The PI loop hands over here: one or two corrections from the goal.
HANDOVER_STOP = StopCondition(10.0, 0.01)
OVERSHOOT_REPEATABILITIES = 1.0
# The iteration budget (step mode): the approach stops measuring when the run reaches it.
MAX_ITERATIONS = 8


def approach_directions(commands: Sequence[Sequence[float]], n: int) -> np.ndarray:
    """+1 or -1 per DOF: the sign of the last non-zero move on it in ``commands`` (+1 if none)."""
    direction = np.ones(n)
    seen = np.zeros(n, bool)
    for command in reversed(commands):
        c = np.asarray(command, float)
        fresh = (c != 0) & ~seen
        direction[fresh] = np.sign(c[fresh])
        seen |= fresh
    return direction


def one_sided_moves(du: np.ndarray, direction: np.ndarray, overshoot: np.ndarray) -> list[np.ndarray]:
    """The relative moves that make ``du`` with the last move on every moved axis along
    ``direction``: an axis whose ``du`` is against it goes ``overshoot`` further, then comes back."""
    du = np.asarray(du, float)
    against = du * direction < 0
    if not against.any():
        return [du]
    back = np.where(against, np.asarray(overshoot, float) * direction, 0.0)
    return [du - back, back]


@dataclass(frozen=True)
class FinalApproach:
    """``samples`` frames per standstill, stop within ``tolerances`` (the budget's floor), the run
    ending after at most ``max_iterations`` iterations in all (at least one measurement after the
    hand-over's correction); ``budget`` kept for the log and the report."""

    budget: PrecisionBudget
    samples: int
    tolerances: np.ndarray
    overshoot: np.ndarray
    max_iterations: int = MAX_ITERATIONS
    handover: StopCondition = HANDOVER_STOP

    @classmethod
    def from_budget(
        cls,
        budget: PrecisionBudget,
        goal: StopCondition = PRECISION_GOAL,
        max_iterations: int = MAX_ITERATIONS,
    ) -> FinalApproach:
        samples = budget.samples_for(goal)
        return cls(
            budget,
            samples,
            budget.floor(samples),
            OVERSHOOT_REPEATABILITIES * np.maximum(budget.repeatability, budget.min_increment),
            max_iterations,
        )

    def header(self) -> dict[str, Any]:
        return {
            "samples": self.samples,
            "tolerances": self.tolerances,
            "overshoot": self.overshoot,
            "handover": vars(self.handover),
        }

    def run(
        self,
        rig: ServoRig,
        source: ErrorSource,
        history: History,
        handover: StepRecord,
        e: np.ndarray,
        *,
        limits: np.ndarray,
        workspace: Mapping[str, tuple[float, float]] | None,
        goal: np.ndarray | None,
        started: float,
        first_frame: float,
        direction: np.ndarray | None = None,
    ) -> ApproachOutcome:
        """Called by :func:`~.loop.run_servo` once the hand-over stop holds on ``e``: the first
        correction is made from it and logged in ``handover`` (the loop's record of that
        measurement); each further iteration is logged as a step with ``extra.phase =
        "approach"``. Times are on the rig's clock like the loop's (``started``: the run's start,
        ``first_frame``: its first frame's time), so that ``time_to_position_s`` counts the
        approach. ``direction``: each DOF's approach direction (default: that of the last move in
        ``history``). Raises only what the rig raises."""
        dofs = source.dofs
        index = [POSE_KEYS.index(d) for d in dofs]
        clock = getattr(rig, "clock", WALL_CLOCK)

        def spent() -> dict[str, float]:
            return dict(getattr(rig, "timing", {}))

        if direction is None:
            direction = approach_directions([r.command for r in history.records], len(dofs))
        history.event(
            "approach", **self.header(), direction=direction, budget=self.budget.as_dict(self.samples)
        )
        record, moves, truth_error = handover, 0, None
        measurements = max(1, self.max_iterations - (handover.step + 1))
        record.extra["phase"] = "handover"
        for i in range(measurements + 1):
            if i > 0:
                t0, before = clock.now(), spent()
                measurement = measure_mean(rig, self.samples, settled=True)
                t1, measured = clock.now(), spent()
                e, info = source.error(measurement)
                truth = measurement.truth
                truth_error = None if truth is None or goal is None else (truth - goal)[index]
                record = StepRecord.from_measurement(
                    handover.step + i,
                    t0 - started,
                    measurement.s,
                    e,
                    np.zeros(len(dofs)),
                    pose_vector(rig.position(), "rig position"),
                    info=info,
                    truth=truth,
                    truth_error=truth_error,
                    measure_s=t1 - t0,
                    compute_s=clock.now() - t1,
                    rig_time_s=(measurement.timestamp or t1) - first_frame,
                    frame_wait_s=timing_delta(measured, before, "frames_s"),
                    communication_s=timing_delta(spent(), measured, "communication_s"),
                    extra={"phase": "approach", "samples": self.samples},
                )
                if np.all(np.abs(e) <= self.tolerances) or i == measurements:
                    history.append(record)
                    done = bool(np.all(np.abs(e) <= self.tolerances))
                    return ApproachOutcome(
                        "converged" if done else "max-steps",
                        "stop-condition" if done else "max-steps",
                        f"final approach: {'within' if done else 'not within'} the budget's floor after "
                        f"{i} iterations",
                        moves,
                        i,
                        e,
                        truth_error,
                    )
            du = np.clip(e, -limits, limits)
            record.command = du.tolist()
            t2, computed = clock.now(), spent()
            for move in one_sided_moves(du, direction, self.overshoot):
                target = pose_vector(rig.position(), "rig position")
                target[index] += move
                problem = workspace_violation(workspace, target)
                failure = None if problem is None else ("outside-workspace", f"move refused, {problem}")
                if failure is None:
                    try:
                        rig.move_relative({d: float(v) for d, v in zip(dofs, move, strict=True) if v})
                    except SafetyError as exc:
                        failure = ("safety", str(exc))
                if failure is not None:
                    record.command = [0.0] * len(dofs) if moves == 0 else record.command
                    history.append(record)
                    return ApproachOutcome(
                        "halted", failure[0], f"approach: {failure[1]}", moves, i, e, truth_error
                    )
                moves += 1
            moved = spent()
            record.charge_move(clock.now() - t2, moved, computed)
            history.append(record)
        raise AssertionError("unreachable: the last iteration returns")  # pragma: no cover


@dataclass(frozen=True)
class ApproachOutcome:
    status: str
    reason: str
    message: str
    moves: int
    iterations: int
    error: np.ndarray | None
    truth_error: np.ndarray | None


def approach_after(
    approach: FinalApproach,
    rig: ServoRig,
    source: ErrorSource,
    result: ServoResult,
    *,
    limits: np.ndarray,
    goal_pose: Sequence[float] | None = None,
    workspace: Mapping[str, tuple[float, float]] | None = None,
    log_path: str | Path | None = None,
    header: Mapping[str, Any] | None = None,
) -> ServoResult:
    """The final approach after a run that ended at standstill (continuous mode: converged to its
    stop and verified at standstill): the first correction from that run's last estimate, then the
    averaged standstill measurements and one-sided corrections of :meth:`FinalApproach.run`, each
    axis approached in the direction of its last move in ``result``. Logged in its own history
    (``log_path``; the run's is finished); the result adds both phases' moves, iterations and rig
    seconds (the approach's, from the hand-over frame, also as ``extra["approach_s"]``; no total
    when the run has no ``time_to_position_s``). A run that did not converge is returned as it is.
    ``limits``: the approach's per-move clamp (mm, deg in ``source.dofs`` order), capped by the
    rig's own ``max_step``; ``workspace`` (default the rig's) is checked before every move."""
    if not result.converged:
        return result
    dofs = tuple(source.dofs)
    workspace = workspace if workspace is not None else getattr(rig, "workspace", None)
    limits = np.asarray(limits, float)
    if rig.max_step:
        limits = np.minimum(limits, [rig.max_step[d] for d in dofs])
    last = result.history.records[-1]
    history = History(
        log_path, {"phase": "approach", "after": "continuous", "dofs": list(dofs), **(header or {})}
    )
    handover = StepRecord(
        step=0,
        time_s=0.0,
        features=list(last.features),
        feature_error=list(last.feature_error),
        error=list(last.error),
        command=[0.0] * len(dofs),
        position=list(last.position),
        cond=last.cond,
        truth=last.truth,
        truth_error=last.truth_error,
        measure_s=0.0,
        compute_s=0.0,
    )
    clock = getattr(rig, "clock", WALL_CLOCK)
    goal = None if goal_pose is None else pose_vector(goal_pose, "goal_pose")
    now = clock.now()
    try:
        out = approach.run(
            rig,
            source,
            history,
            handover,
            np.asarray(last.error, float),
            limits=limits,
            workspace=workspace,
            goal=goal,
            started=now,
            first_frame=now,
            direction=approach_directions([r.command for r in result.history.records], len(dofs)),
        )
    except BaseException as exc:
        try:
            rig.halt()
        finally:  # the log ends even when the halt fails
            history.finish("aborted", type(exc).__name__, message=str(exc))
        raise
    seconds = breakdown = added = None
    if out.status == "converged":
        added, parts = time_to_position(history.records)
        if result.time_to_position_s is not None:  # a run that times itself (step mode's do)
            seconds = result.time_to_position_s + added
            before = result.time_breakdown or {}
            breakdown = {k: before.get(k, 0.0) + v for k, v in parts.items()}
    else:
        rig.halt()
    history.finish(
        out.status,
        out.reason,
        message=out.message,
        steps=out.moves,
        iterations=out.iterations,
        time_to_position_s=seconds,
        time_breakdown=breakdown,
        approach_s=added,
    )
    return ServoResult(
        out.status,
        out.reason,
        result.steps + out.moves,
        dofs,
        history,
        out.error,
        out.truth_error,
        out.message,
        extra={
            **result.extra,
            "approach_log": None if log_path is None else str(log_path),
            "approach_s": added,
        },
        iterations=result.iterations + out.iterations,
        time_to_position_s=seconds,
        time_breakdown=breakdown,
    )
