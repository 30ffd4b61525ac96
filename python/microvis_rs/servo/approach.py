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

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import SafetyError
from .budget import PrecisionBudget
from .log import History, StepRecord
from .loop import ErrorSource, measure_mean
from .model import POSE_KEYS, StopCondition, pose_vector
from .rig import Rig, workspace_violation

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
        rig: Rig,
        source: ErrorSource,
        history: History,
        handover: StepRecord,
        e: np.ndarray,
        *,
        limits: np.ndarray,
        workspace: Mapping[str, tuple[float, float]] | None,
        goal: np.ndarray | None,
        started: float,
    ) -> ApproachOutcome:
        """Called by :func:`~.loop.run_servo` once the hand-over stop holds on ``e``: the first
        correction is made from it and logged in ``handover`` (the loop's record of that
        measurement); each further iteration is logged as a step with ``extra.phase =
        "approach"``. Raises only what the rig raises."""
        dofs = source.dofs
        index = [POSE_KEYS.index(d) for d in dofs]
        direction = approach_directions([r.command for r in history.records], len(dofs))
        history.event(
            "approach", **self.header(), direction=direction, budget=self.budget.as_dict(self.samples)
        )
        record, moves, truth_error = handover, 0, None
        measurements = max(1, self.max_iterations - (handover.step + 1))
        record.extra["phase"] = "handover"
        for i in range(measurements + 1):
            if i > 0:
                t0 = time.monotonic()
                measurement = measure_mean(rig, self.samples)
                t1 = time.monotonic()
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
                    compute_s=time.monotonic() - t1,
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
            t2 = time.monotonic()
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
            record.move_s = time.monotonic() - t2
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
