"""Every run's precision budget (servo/budget.py) in its result and the report, and the tuned runs'
optional final approach (``[run] precision = true``, servo/approach.py)."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..servo.approach import MAX_ITERATIONS, PRECISION_GOAL, FinalApproach
from ..servo.budget import PrecisionBudget, calibrated_std, precision_budget
from ..servo.ibvc import IBVC
from ..servo.pbvc import PBVC, measure_lever
from ..vocabulary import FEATURE_NAMES, POSE_KEYS

if TYPE_CHECKING:
    from .paper_experiments import PaperExperiment
    from .runner import Session


def precision_scheme(session: Session, ex: PaperExperiment, scheme: IBVC | PBVC) -> IBVC | PBVC:
    """The scheme of a precision run (the PI loop and the final approach), weighted by the features'
    noise measured at standstill at the goal (:func:`~..servo.budget.calibrated_std`: the side
    view's reported std is ~15x its scatter); PBVC also in the platform's frame, its lever measured
    once per goal at the goal (see servo/pbvc.py: the true pose error, its budget and the one-step
    corrections are in that frame)."""
    std = calibrated_std(session.standstill[tuple(ex.goal)])
    if isinstance(scheme, IBVC):
        model = replace(scheme.model, std=std.features, matrix=scheme.model.matrix.copy())
        return IBVC(model, scheme.goal, broyden_alpha=scheme.broyden_alpha)
    return platform_frame(session, ex, scheme, std.edge_centre_px)


def platform_frame(
    session: Session, ex: PaperExperiment, scheme: PBVC, edge_std_px: float | None = None
) -> PBVC:
    """``scheme`` with its error in the platform's frame (the tuned runs': their stop is then on the
    platform's pose error, which success is judged on), its lever measured once per goal at the
    goal through the reconstruction; ``edge_std_px`` as :meth:`~..servo.pbvc.PBVC.refined`."""
    key = tuple(ex.goal)
    if key not in session.levers:
        session.rig.move_to(ex.goal)
        session.levers[key] = measure_lever(session.rig.rig, scheme)
    return scheme.refined(session.levers[key], edge_std_px)


def final_true_error(record: Mapping[str, Any], dofs: list[str]) -> list[float | None] | None:
    """The result's error against the taught pose (truth), mm and deg in ``dofs`` order; None
    without ground truth."""
    um, deg = record.get("final_error_taught_um"), record.get("final_error_taught_deg")
    if not um or not deg or None in um or None in deg:
        return None
    pose = [*(v * 1e-3 for v in um), *deg]
    return [pose[POSE_KEYS.index(d)] for d in dofs]


def budget_entry(
    budget: PrecisionBudget, approach: FinalApproach | None, samples_per_step: int, record: Mapping[str, Any]
) -> dict[str, Any]:
    """The budget of one result at the samples its last stop used, with the measured true error."""
    samples = samples_per_step if approach is None else approach.samples
    entry = budget.as_dict(samples, final_true_error(record, list(budget.dofs)))
    entry["final_approach"] = approach is not None
    return entry


def _cells(values: list[float | None] | None, units: list[str]) -> str:
    if values is None:
        return "-"
    return ", ".join(
        "-" if v is None else (f"{v:.4f}" if u == "um" else f"{v:.5f}")
        for v, u in zip(values, units, strict=True)
    )


def budget_report_lines(summary: Mapping[str, Any]) -> list[str]:
    """The report's precision-budget section (empty when no result has a budget)."""
    entries = [e for e in summary["experiments"] if e.get("budget")]
    if not entries:
        return []
    lines = [
        "",
        "## Precision budget",
        "",
        "Per servoed axis (um for translations, deg for rotations): the pose noise of one frame (the"
        " features' scatter over frames at standstill at the goal, through L^+ for IBVC, through the"
        " reconstruction and calibration for PBVC, in the platform's frame for a final approach),"
        " the frames averaged"
        " at the last stop, the hexapod's minimum increment, the predicted floor (3 sigma of the"
        " averaged estimate against the taught goal and of the increment's rounding) and the measured"
        " final error against the taught pose (truth, where there is any).",
        "",
        "| run | noise / frame | samples | min increment | floor | final true error |",
        "|---|---|---|---|---|---|",
    ]
    for e in entries:
        b = e["budget"]
        units = b["units"]
        gains = e["gains"] + (" + final approach" if b.get("final_approach") else "")
        lines.append(
            f"| {e['name']} ({gains}) | {_cells(b['pose_noise_per_frame'], units)} | {b['samples']} "
            f"| {_cells(b['min_increment'], units)} | {_cells(b['predicted_floor'], units)} "
            f"| {_cells(b.get('final_true_error'), units)} |"
        )
    sources = sorted({e["budget"]["resolution_source"] for e in entries})
    lines += ["", f"Minimum increment from: {'; '.join(sources)}."]
    hidden = sorted({name for e in entries for name in rim_biased_features(e["budget"])})
    if hidden:
        lines += [
            "",
            f"Features whose fit's bias bound (a partly hidden rim, uneven face reflectance) is over "
            f"{RIM_BIAS_RATIO:g}x their scatter: {', '.join(hidden)}. Teaching by showing cancels a bias"
            " the fit reproduces, so it is not in the floor; these features are only as repeatable as"
            " their fits.",
        ]
    return lines


# A feature's bias bound this many times its scatter: named in the report (its fit is biased,
# e.g. by a partly hidden rim, and only as repeatable as the fit).
RIM_BIAS_RATIO = 10.0


def rim_biased_features(budget: Mapping[str, Any]) -> list[str]:
    """The features of a budget entry whose bias bound is over :data:`RIM_BIAS_RATIO` times their
    scatter (none without bias bounds)."""
    bound = budget.get("feature_bias_bound")
    if bound is None:
        return []
    scatter = budget["feature_scatter"]
    return [n for n, b, s in zip(FEATURE_NAMES, bound, scatter, strict=True) if b > RIM_BIAS_RATIO * s]


def within_floor(entry: Mapping[str, Any], factor: float = 2.0) -> bool | None:
    """Is the final true error within ``factor`` times the predicted floor on every axis (None
    without ground truth)?"""
    budget = entry.get("budget") or {}
    error = budget.get("final_true_error")
    if error is None:
        return None
    return bool(np.all(np.abs(error) <= factor * np.asarray(budget["predicted_floor"])))


PRECISION_SWEEP_EXPERIMENTS = ("ibvc-5dof", "pbvc-5dof")


def precision_sweep(
    session: Session,
    poses: int,
    seed: int,
    report: Callable[[str], None] | None = None,
    experiments: tuple[str, ...] = PRECISION_SWEEP_EXPERIMENTS,
) -> list[dict[str, Any]]:
    """The 5-DOF ``experiments`` (default both schemes) with tuned gains and the final approach from
    the first ``poses`` of the sweep's random starts (:func:`~.sweep.random_starts`); one row per
    run: iterations, the true error against the taught pose and the floor (dofs order, mm and deg),
    ``time_to_position_s`` (rig seconds, converged runs) and the rig seconds the approach added
    after the first iteration whose estimate met the tuned stop (the 3 um goal's 2.5 um / 0.004
    deg)."""
    from .sweep import random_starts

    if session.rig.scene is None:
        raise ValueError(
            "the precision sweep draws start poses in the simulated depth of field: simulation only"
        )
    starts = random_starts(session.rig.scene, poses, seed, getattr(session.rig.rig, "workspace", None))
    rows = []
    for name in experiments:
        ex = session.config.experiments[name]
        scheme = precision_scheme(session, ex, session.scheme(ex))
        gains = session.gains(ex, "tuned")
        frames = session.standstill[tuple(ex.goal)]
        approach = FinalApproach.from_budget(
            precision_budget(scheme, frames, session.rig.rig, session.config.run.teach_samples)
        )
        settings = replace(session.settings, approach=approach)
        taught = session.goal(ex.goal).truth
        index = [POSE_KEYS.index(d) for d in ex.dofs]
        tuned_tolerance = session.config.run.tuned_stop.tolerances(ex.dofs)
        for start in starts:
            session.rig.move_to(start.tolist())
            started = time.monotonic()
            result = scheme.run(
                session.rig.rig, gains, approach.handover, settings=settings, goal_pose=ex.goal
            )
            wall = time.monotonic() - started
            last = result.history.records[-1]
            coarse = next(r for r in result.history.records if np.all(np.abs(r.error) < tuned_tolerance))
            error = None if taught is None or last.truth is None else (np.asarray(last.truth) - taught)[index]
            rows.append(
                {
                    "name": name,
                    "dofs": list(ex.dofs),
                    "start": [round(float(v), 6) for v in start],
                    "status": result.status,
                    "iterations": result.iterations,
                    "error": None if error is None else error.tolist(),
                    "floor": approach.tolerances.tolist(),
                    "samples": approach.samples,
                    "wall_time_s": round(wall, 3),
                    "approach_s": round(last.time_s - coarse.time_s, 3),
                    "time_to_position_s": result.time_to_position_s,
                }
            )
        done = [r for r in rows if r["name"] == name]
        if report is not None:
            report(f"precision sweep {name}: {sum(meets_goal(r) for r in done)}/{len(done)} within the goal")
    return rows


def meets_goal(row: Mapping[str, Any], floor_factor: float | None = 2.0) -> bool:
    """Within the precision goal (1 um, 0.002 deg of the taught pose) in <= 8 iterations and, unless
    ``floor_factor`` is None, converged within ``floor_factor`` times the predicted floor."""
    if row["error"] is None or row["iterations"] > MAX_ITERATIONS:
        return False
    error = np.abs(row["error"])
    if not np.all(error <= PRECISION_GOAL.tolerances(row["dofs"])):
        return False
    if floor_factor is None:
        return True
    return row["status"] == "converged" and bool(np.all(error <= floor_factor * np.asarray(row["floor"])))
