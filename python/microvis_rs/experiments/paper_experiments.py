"""The experiments of the paper's section IV as runnable settings, from the shipped copy of its
figures (``microvis_rs/data/paper.toml``, read by :mod:`microvis_rs.paper`): start, goal, DOFs, PI
gains, stop condition, the steps the paper reports, and the disturbance pushes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from .. import paper
from ..servo.gains import Gains
from ..servo.model import StopCondition


@dataclass(frozen=True)
class PaperExperiment:
    name: str
    scheme: str
    dofs: tuple[str, ...]
    start: tuple[float, ...]
    goal: tuple[float, ...]
    gains_kp_ki: tuple[tuple[float, float], ...]
    stop: StopCondition
    reported_steps: int | None
    disturbances: tuple[tuple[float, ...], ...] = ()
    # Unannounced pushes of the target during one continuous run: (seconds after its start, pose
    # increment tx..rz in mm and deg), through the emulator's PUSH (the controller does not know).
    pushes: tuple[tuple[float, tuple[float, ...]], ...] = ()

    @property
    def gains(self) -> Gains:
        kp, ki = zip(*self.gains_kp_ki, strict=True)
        return Gains(self.dofs, tuple(kp), tuple(ki), source=f"paper:{self.name}")


def _paper_experiment(table: Mapping[str, Any]) -> PaperExperiment:
    """One ``[[experiment]]`` of the shipped paper figures (the disturbances are printed as robot
    positions tx ty tz; the rotations stay 0)."""
    dofs = tuple(table["dofs"])
    return PaperExperiment(
        table["name"],
        table["scheme"],
        dofs,
        tuple(float(v) for v in table["start"]),
        tuple(float(v) for v in table["goal"]),
        tuple((float(kp), float(ki)) for kp, ki in table["gains_kp_ki"]),
        StopCondition(
            float(table["stop_translation_um"]),
            float(table.get("stop_rotation_deg", StopCondition.rotation_deg)),
        ),
        table.get("reported_steps"),
        disturbances=tuple(
            tuple(float(v) for v in (*d, 0.0, 0.0, 0.0)) for d in table.get("disturbances", ())
        ),
    )


# Section IV of the paper, from the shipped copy of its figures (microvis_rs/data/paper.toml).
PAPER_EXPERIMENTS: dict[str, PaperExperiment] = {
    e["name"]: _paper_experiment(e) for e in paper.EXPERIMENT_TABLE
}


# The paper ran the disturbance experiment with IBVC as well ("similar experiments based on the
# IBVC scheme were also carried out", section IV.D) without printing it: the same start, goal and
# pushes, with the IBVC 3-DOF gains and stop condition.
_DISTURBANCE = PAPER_EXPERIMENTS["pbvc-3dof-disturbance"]
_IBVC_DISTURBANCE = replace(
    _DISTURBANCE,
    name="ibvc-3dof-disturbance",
    scheme="ibvc",
    gains_kp_ki=PAPER_EXPERIMENTS["ibvc-3dof"].gains_kp_ki,
    stop=PAPER_EXPERIMENTS["ibvc-3dof"].stop,
)

# Issue 13: the disturbance experiment as unannounced pushes during one continuous run. The target
# starts at the goal and is pushed, at set times, to the paper's two disturbed robot positions (each
# push its position less the goal: after the recovery from one push the part is back at the goal).
PUSH_TIMES_S = (1.0, 4.0)


def _push_experiment(base: PaperExperiment) -> PaperExperiment:
    pushes = tuple(
        (t, tuple(round(d - g, 9) + 0.0 for d, g in zip(disturbed, base.goal, strict=True)))
        for t, disturbed in zip(PUSH_TIMES_S, base.disturbances, strict=True)
    )
    name = base.name.replace("-disturbance", "-push")
    return replace(base, name=name, start=base.goal, disturbances=(), pushes=pushes, reported_steps=None)


PUSH_EXPERIMENTS: dict[str, PaperExperiment] = {
    e.name: e for e in (_push_experiment(_IBVC_DISTURBANCE), _push_experiment(_DISTURBANCE))
}
EXPERIMENTS: dict[str, PaperExperiment] = {
    **PAPER_EXPERIMENTS,
    _IBVC_DISTURBANCE.name: _IBVC_DISTURBANCE,
    **PUSH_EXPERIMENTS,
}


def paper_gains(experiment: str) -> Gains:
    """The paper's PI gains for one of its experiments (names as in paper.toml)."""
    if experiment not in EXPERIMENTS:
        raise ValueError(f"experiment: expected one of {sorted(EXPERIMENTS)}, got {experiment!r}")
    return EXPERIMENTS[experiment].gains
