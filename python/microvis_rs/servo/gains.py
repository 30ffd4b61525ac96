"""PI gains: the paper's presets and automatic tuning from the identified model.

Tuning (look-and-move, one relative move per measurement). With an identified Jacobian the servo
decouples the DOFs: each sees the pose error ``e(k) = r* - r(k)`` and the plant ``r(k+1) = r(k) +
gamma du(k - d)``, where ``gamma`` is the true/estimated gain ratio (1 for an exact model) and ``d``
the measurement delay in moves. The incremental PI law (eq. 15) ``du(k) = Kp (e(k) - e(k-1)) + Ki
e(k)`` gives the closed loop

    z^(d+2) - z^(d+1) + gamma (Kp + Ki) z - gamma Kp = 0        (d = 0: z^2 - (1 - gamma K) z - gamma Kp)

A pure integral gain g (Kp = 0, d = 0) gives e(k+1) = (1 - gamma g) e(k): deadbeat for g = 1 with an
exact model. :func:`tune_gains` picks (Kp, Ki) that minimise the worst spectral radius over gamma in
[1 - model_error, 1 + model_error] (a grid search, refined twice around the best point). Without
delay a pure integral gain Ki = 2 / ((1 - eps) + (1 + eps)) = 1 already gives radius eps; the search
finds slightly better, Kp ~ -0.003, Ki ~ 0.997: a complex pole pair of radius ~0.06 over the whole
+/-10 % range, so the error shrinks ~16x per move (1.3 mm -> 3 um in 3 moves, 2 when the model is
exact). With a delay the proportional zero matters (Ki = 1 alone is then unstable) and the search
finds it. The paper's gains (Ziegler-Nichols by hand), e.g. Kp = 0.08, Ki = 0.56, give poles 0.515
and -0.155: 7 moves from 1.3 mm to 10 um (the paper reports 8).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .. import paper
from .model import StopCondition


@dataclass(frozen=True)
class Gains:
    """Diagonal PI gains, one per DOF, in the order of ``dofs``."""

    dofs: tuple[str, ...]
    kp: tuple[float, ...]
    ki: tuple[float, ...]
    source: str = "custom"

    def __post_init__(self) -> None:
        if not (len(self.dofs) == len(self.kp) == len(self.ki)):
            raise ValueError(
                f"Gains: dofs, kp and ki must have equal lengths, got {self.dofs}, {self.kp}, {self.ki}"
            )
        if not all(np.isfinite(self.kp)) or not all(np.isfinite(self.ki)):
            raise ValueError(f"Gains: expected finite gains, got kp={self.kp}, ki={self.ki}")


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


def _companions(kp: np.ndarray, ki: np.ndarray, gamma: np.ndarray, delay: int) -> np.ndarray:
    """Companion matrices (..., d+2, d+2) of the closed-loop polynomials, for one batched eigvals."""
    kp, ki, gamma = np.broadcast_arrays(
        np.asarray(kp, float), np.asarray(ki, float), np.asarray(gamma, float)
    )
    n = delay + 2
    c = np.zeros((*kp.shape, n, n))
    c[..., 0, 0] = 1.0
    c[..., 0, n - 2] -= gamma * (kp + ki)
    c[..., 0, n - 1] += gamma * kp
    c[..., np.arange(1, n), np.arange(n - 1)] = 1.0
    return c


def closed_loop_poles(kp: float, ki: float, *, gamma: float = 1.0, delay: int = 0) -> np.ndarray:
    """Roots of ``z^(d+2) - z^(d+1) + gamma (kp + ki) z - gamma kp`` (see the module docstring)."""
    if delay < 0:
        raise ValueError(f"delay: expected a number of moves >= 0, got {delay}")
    return np.linalg.eigvals(_companions(np.asarray(kp), np.asarray(ki), np.asarray(gamma), delay))


def _worst_radius(kp: np.ndarray, ki: np.ndarray, model_error: float, delay: int) -> np.ndarray:
    gammas = np.linspace(1.0 - model_error, 1.0 + model_error, 9) if model_error > 0 else np.array([1.0])
    poles = np.linalg.eigvals(_companions(kp[..., None], ki[..., None], gammas, delay))
    return np.abs(poles).max(axis=(-1, -2))


def spectral_radius(kp: float, ki: float, *, model_error: float = 0.0, delay: int = 0) -> float:
    """Worst pole magnitude over ``gamma`` in ``[1 - model_error, 1 + model_error]``."""
    return float(_worst_radius(np.asarray(kp, float), np.asarray(ki, float), model_error, delay))


def simulate_error(
    kp: float, ki: float, e0: float, steps: int, *, gamma: float = 1.0, delay: int = 0
) -> np.ndarray:
    """Scalar error sequence ``e(0..steps)`` of the decoupled loop (no clamp, no noise)."""
    e = [e0]
    du: list[float] = []
    previous = 0.0
    for _ in range(steps):
        du.append(kp * (e[-1] - previous) + ki * e[-1])
        previous = e[-1]
        applied = du[-1 - delay] if len(du) > delay else 0.0
        e.append(e[-1] - gamma * applied)
    return np.array(e)


def steps_to_converge(
    kp: float,
    ki: float,
    e0: float,
    tolerance: float,
    *,
    gamma: float = 1.0,
    delay: int = 0,
    max_steps: int = 200,
) -> int | None:
    """Moves until ``|e| < tolerance`` (the stop condition is checked before each move)."""
    for k, e in enumerate(simulate_error(kp, ki, e0, max_steps, gamma=gamma, delay=delay)):
        if abs(e) < tolerance:
            return k
    return None


def _tune_one(model_error: float, delay: int) -> tuple[float, float, float]:
    kp_grid, ki_grid = np.linspace(-0.4, 0.8, 61), np.linspace(0.05, 1.6, 63)
    for width in (0.04, 0.004, 0.0004):
        kp, ki = np.meshgrid(kp_grid, ki_grid, indexing="ij")
        radius = _worst_radius(kp, ki, model_error, delay)
        best = np.unravel_index(np.argmin(radius), radius.shape)
        kp0, ki0, r0 = float(kp[best]), float(ki[best]), float(radius[best])
        kp_grid = np.linspace(kp0 - width, kp0 + width, 21)
        ki_grid = np.linspace(max(ki0 - width, 1e-3), ki0 + width, 21)
    return round(kp0, 4) + 0.0, round(ki0, 4), r0


def tune_gains(
    dofs: Sequence[str], *, model_error: float | Sequence[float] = 0.1, delay: int = 0
) -> tuple[Gains, np.ndarray]:
    """Gains minimising the worst-case spectral radius per DOF; returns ``(gains, radii)``.

    ``model_error`` (relative, per DOF or one for all) is the Jacobian's uncertainty, e.g. from the
    exploration residuals (:attr:`~microvis_rs.servo.ibvc.JacobianModel.relative_error`) with margin.
    """
    dofs = tuple(dofs)
    errors = np.broadcast_to(np.asarray(model_error, float), (len(dofs),))
    if np.any(errors < 0) or np.any(errors >= 1) or not np.all(np.isfinite(errors)):
        raise ValueError(f"model_error: expected values in [0, 1), got {errors.tolist()}")
    solved = {eps: _tune_one(eps, delay) for eps in {float(e) for e in errors}}
    results = [solved[float(eps)] for eps in errors]
    kp, ki, radii = zip(*results, strict=True)
    label = f"tuned:model_error={errors.max():g},delay={delay}"
    return Gains(dofs, tuple(kp), tuple(ki), source=label), np.array(radii)
