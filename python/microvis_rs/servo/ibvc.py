"""Image-based visual control (paper II): teach-by-showing, exploratory Jacobian, gated control.

Scaling (why): features mix px and rad and DOFs mix mm and degrees, so the raw ``cond(L)`` mostly
measures units. The gate works on ``L_n = W L T``: rows weighted by ``W = diag(1 / std)`` (each
feature in units of its own measured noise) and columns scaled by ``T = diag(tolerance)`` (each DOF
in units of its stop tolerance). Then ``sigma_min(L_n)`` is how many noise sigmas the least visible
combination of DOFs moves the features by when it moves by one tolerance, and ``cond(L_n)`` how much
worse that direction is seen than the best one. A usable Jacobian needs both: ``cond(L_n) <=
max_cond`` and ``sigma_min(L_n) >= min_observability``. Matrices explored along a single direction
(the paper's eqs. 25, 27: singular values ~[463, 0.99, 0.26, 0.21, 0.0094]) fail it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _native
from ..vocabulary import ANGLE_FEATURES, FEATURE_NAMES, Measurement, feature_difference, is_rotation
from .log import History
from .loop import Scheme, measure_mean
from .model import JacobianRejected, StopCondition, resolve_dofs
from .rig import ServoRig

# Largest exploratory amplitude per DOF (mm, deg): inside the 0.43 mm depth of field of microscopes
# 1 and 3 (they look along Y) and well inside the fields of view.
DEFAULT_BOUNDS = {"tx": 0.3, "ty": 0.15, "tz": 0.3, "rx": 0.3, "ry": 0.3, "rz": 0.3}


def teach(rig: ServoRig, samples: int = 1) -> Measurement:
    """Teach-by-showing: the features at the current pose (the mean of ``samples`` measurements of
    a settled tracker, :func:`~.rig.measure_settled`)."""
    return measure_mean(rig, samples, settled=True)


@dataclass(frozen=True)
class ExplorationPlan:
    """Central-difference exploration: for each DOF and amplitude a, move +a, measure, move -2a,
    measure, move +a back. Round r uses the amplitudes times ``growth**r``, capped at ``bounds``.
    ``samples``: measurements averaged at each stop; use the loop's ``samples_per_step``, since the
    gate judges observability against the noise of one (averaged) step."""

    translation_mm: tuple[float, ...] = (0.02, 0.05)
    rotation_deg: tuple[float, ...] = (0.05, 0.1)
    bounds: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_BOUNDS))
    growth: float = 2.0
    max_rounds: int = 3
    samples: int = 1

    def amplitudes(self, dof: str, round_index: int) -> list[float]:
        base = self.rotation_deg if is_rotation(dof) else self.translation_mm
        bound = self.bounds.get(dof, DEFAULT_BOUNDS[dof])
        return sorted({min(a * self.growth**round_index, bound) for a in base})


@dataclass
class Exploration:
    ds: np.ndarray  # m x n feature changes
    dr: np.ndarray  # k x n robot motions (dofs order)
    std: np.ndarray  # per-feature noise (median over the exploration)
    dofs: tuple[str, ...]


def explore(rig: ServoRig, dofs: Sequence[str], plan: ExplorationPlan, round_index: int = 0) -> Exploration:
    """Exploratory motions about the current pose (the rig ends where it started)."""
    dofs = resolve_dofs(dofs)
    ds, dr, stds = [], [], [measure_mean(rig, plan.samples).std]
    max_step = getattr(rig, "max_step", None) or {}  # the rig's per-move limit: the -2a move within it
    for j, dof in enumerate(dofs):
        amplitudes = plan.amplitudes(dof, round_index)
        if dof in max_step:
            amplitudes = sorted({min(a, 0.5 * max_step[dof]) for a in amplitudes})
        for a in amplitudes:
            rig.move_relative({dof: a})
            plus = measure_mean(rig, plan.samples)
            rig.move_relative({dof: -2 * a})
            minus = measure_mean(rig, plan.samples)
            rig.move_relative({dof: a})
            ds.append(feature_difference(plus.s, minus.s))
            column = np.zeros(len(dofs))
            column[j] = 2 * a
            dr.append(column)
            stds += [plus.std, minus.std]
    return Exploration(np.array(ds).T, np.array(dr).T, np.median(stds, axis=0), dofs)


@dataclass(frozen=True)
class GateSettings:
    """Feature selection and the condition gate (see the module docstring).

    ``max_std_px`` / ``max_std_rad``: features noisier than this are dropped (e.g. the orientation of
    a near-circular ellipse); ``min_row_snr``: features that move by less than this many noise
    sigmas per tolerance step of every DOF are dropped as unobservable for the DOF mask."""

    max_cond: float = 1e3
    min_observability: float = 1.0
    max_std_px: float = 2.0
    max_std_rad: float = 0.02
    min_row_snr: float = 0.05


@dataclass
class JacobianModel:
    """An identified, gated image Jacobian and the control matrix ``G`` with ``e = G (s* - s)``."""

    dofs: tuple[str, ...]
    matrix: np.ndarray  # 16 x k, per mm / deg; rows of dropped features are 0
    std: np.ndarray  # 16, the weights' noise
    selected: np.ndarray  # 16 bools
    tolerances: np.ndarray  # k
    cond: float  # cond(L_n)
    singular_values: np.ndarray  # of L_n
    relative_error: np.ndarray  # k, exploration residual per DOF relative to its signal
    gate: GateSettings = field(default_factory=GateSettings)
    rounds: int = 1

    @property
    def normalised(self) -> np.ndarray:
        """``L_n = W L T`` on the selected rows."""
        return self.matrix[self.selected] / self.std[self.selected, None] * self.tolerances[None, :]

    @property
    def control_matrix(self) -> np.ndarray:
        """``G = T pinv(L_n) W`` (k x 16, zero columns for dropped features)."""
        g = np.zeros((len(self.dofs), 16))
        g[:, self.selected] = (
            self.tolerances[:, None] * _native.pinv(self.normalised) / self.std[None, self.selected]
        )
        return g

    @property
    def selected_names(self) -> list[str]:
        return [n for n, keep in zip(FEATURE_NAMES, self.selected, strict=True) if keep]


def _select_features(std: np.ndarray, gate: GateSettings) -> np.ndarray:
    limits = np.array([gate.max_std_rad if n in ANGLE_FEATURES else gate.max_std_px for n in FEATURE_NAMES])
    return np.isfinite(std) & (std > 0) & (std <= limits)


def _gate(ln_estimate: Any, dofs: tuple[str, ...], gate: GateSettings, context: str) -> None:
    sv = np.asarray(ln_estimate.singular_values, float)
    cond = float(ln_estimate.cond)
    if len(sv) < len(dofs) or ln_estimate.rank < len(dofs):
        raise JacobianRejected(f"{context}: rank {ln_estimate.rank} < {len(dofs)} DOFs {dofs}")
    smallest = float(sv[len(dofs) - 1])
    if not np.isfinite(cond) or cond > gate.max_cond:
        raise JacobianRejected(
            f"{context}: cond(W L T) = {cond:.4g} > {gate.max_cond:g} "
            f"(singular values {np.round(sv, 4).tolist()})"
        )
    if smallest < gate.min_observability:
        raise JacobianRejected(
            f"{context}: the least visible DOF combination moves the features by {smallest:.3g} noise sigmas "
            f"per tolerance step (< {gate.min_observability:g})"
        )


def jacobian_from_exploration(
    exploration: Exploration, stop: StopCondition, gate: GateSettings | None = None, rounds: int = 1
) -> JacobianModel:
    """``L = dS dR^+`` (``microvis_rs.estimate_jacobian``) on the weighted, normalised data, with
    feature selection and the gate; raises :class:`JacobianRejected`."""
    gate = gate or GateSettings()
    dofs, std = exploration.dofs, exploration.std
    tol = stop.tolerances(dofs)
    usable = _select_features(std, gate)
    dr_n = exploration.dr / tol[:, None]
    weighted = exploration.ds / np.where(usable, std, 1.0)[:, None]
    estimate = _native.estimate_jacobian(weighted[usable], dr_n)
    ln = np.asarray(estimate.matrix, float)
    # Unobservable for this mask: the feature hardly moves for any DOF.
    observable = np.max(np.abs(ln), axis=1) >= gate.min_row_snr
    selected = usable.copy()
    selected[np.flatnonzero(usable)[~observable]] = False
    if not selected.any():
        raise JacobianRejected(f"no feature is both precise and observable for {dofs}")
    estimate = _native.estimate_jacobian(weighted[selected], dr_n)
    ln = np.asarray(estimate.matrix, float)
    _gate(estimate, dofs, gate, "estimated Jacobian")
    residual = weighted[selected] - ln @ dr_n
    relative_error = np.array(
        [
            float(np.linalg.norm(residual[:, c]))
            / max(float(np.linalg.norm(weighted[selected][:, c])), 1e-300)
            for c in range(dr_n.shape[1])
        ]
    )
    per_dof = np.array([relative_error[np.abs(dr_n[j]) > 0].max(initial=0.0) for j in range(len(dofs))])
    matrix = np.zeros((16, len(dofs)))
    matrix[selected] = ln * std[selected, None] / tol[None, :]
    return JacobianModel(
        dofs,
        matrix,
        std,
        selected,
        tol,
        float(estimate.cond),
        np.asarray(estimate.singular_values, float),
        per_dof,
        gate,
        rounds,
    )


def jacobian_from_matrix(
    matrix: np.ndarray,
    std: np.ndarray,
    dofs: Sequence[str] | str,
    stop: StopCondition,
    gate: GateSettings | None = None,
) -> JacobianModel:
    """Gate a given Jacobian (16 x k, per mm/deg), e.g. a published one or one loaded from a file."""
    dofs = resolve_dofs(dofs)
    matrix = np.asarray(matrix, float)
    if matrix.shape != (16, len(dofs)):
        raise ValueError(f"matrix: expected shape (16, {len(dofs)}) for {dofs}, got {matrix.shape}")
    std = np.broadcast_to(np.asarray(std, float), (16,)).copy()
    # A given L is exploration data with unit motions along each DOF: dS = L, dR = I.
    return jacobian_from_exploration(Exploration(matrix, np.eye(len(dofs)), std, dofs), stop, gate)


def identify(
    rig: ServoRig,
    dofs: Sequence[str] | str,
    stop: StopCondition,
    *,
    plan: ExplorationPlan | None = None,
    gate: GateSettings | None = None,
    history: History | None = None,
) -> JacobianModel:
    """Explore and estimate; while the gate refuses, explore again with larger amplitudes (up to
    ``plan.max_rounds``). Refusal halts the rig and raises :class:`JacobianRejected`; nothing moves
    after it (the exploration returns the rig to its start pose)."""
    dofs = resolve_dofs(dofs)
    plan = plan or ExplorationPlan()
    last: JacobianRejected | None = None
    for r in range(plan.max_rounds):
        exploration = explore(rig, dofs, plan, r)
        try:
            model = jacobian_from_exploration(exploration, stop, gate, rounds=r + 1)
        except JacobianRejected as exc:
            last = exc
            if history is not None:
                history.event("exploration", round=r, accepted=False, message=str(exc))
            continue
        if history is not None:
            history.event(
                "exploration",
                round=r,
                accepted=True,
                cond=model.cond,
                singular_values=model.singular_values,
                selected=model.selected_names,
            )
        return model
    rig.halt()
    assert last is not None
    raise JacobianRejected(f"after {plan.max_rounds} exploration rounds: {last}")


class IBVC(Scheme):
    """The IBVC error source: ``e = G (s* - s)``, with an optional Broyden update of ``L`` after each
    move (``broyden_alpha``; an update that fails the gate is rolled back and logged)."""

    def __init__(
        self, model: JacobianModel, goal: Measurement, *, broyden_alpha: float | None = None
    ) -> None:
        self.model = model
        self.dofs = model.dofs
        self.goal = goal
        self.broyden_alpha = broyden_alpha
        self._g = model.control_matrix

    def error(self, measurement: Measurement) -> tuple[np.ndarray, dict[str, Any]]:
        ds = feature_difference(self.goal.s, measurement.s)
        return self._g @ ds, {"feature_error": (-ds).tolist(), "cond": self.model.cond}

    def update(self, before: Measurement, after: Measurement, du: np.ndarray) -> str | None:
        if self.broyden_alpha is None or not np.any(du):
            return None
        return self.broyden_update(feature_difference(after.s, before.s), du)

    def broyden_update(self, ds: np.ndarray, dr: np.ndarray) -> str | None:
        """Broyden's update of ``L`` from a feature change ``ds`` and the motion ``dr`` (DOFs) that
        caused it; None when accepted, else why it was rolled back (the gate refused it)."""
        assert self.broyden_alpha is not None
        m = self.model
        sel, tol = m.selected, m.tolerances
        ds_w = ds[sel] / m.std[sel]
        updated = _native.broyden_update(m.normalised, ds_w, dr / tol, self.broyden_alpha)
        trial = _native.estimate_jacobian(updated, np.eye(len(self.dofs)))
        try:
            _gate(trial, self.dofs, m.gate, "Broyden update")
        except JacobianRejected as exc:
            return f"rolled back: {exc}"
        m.matrix[sel] = np.asarray(updated) * m.std[sel, None] / tol[None, :]
        m.cond, m.singular_values = float(trial.cond), np.asarray(trial.singular_values, float)
        self._g = m.control_matrix
        return None

    def log_header(self) -> dict[str, Any]:
        return {
            "scheme": "ibvc",
            "cond": self.model.cond,
            "selected": self.model.selected_names,
            "jacobian": self.model.matrix,
            "goal_features": self.goal.s,
        }
