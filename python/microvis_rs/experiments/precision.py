"""Every run's precision budget (servo/budget.py) in its result and the report, and the tuned runs'
optional final approach (``[run] precision = true``, servo/approach.py)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..servo.approach import FinalApproach
from ..servo.budget import PrecisionBudget
from ..servo.model import POSE_KEYS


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
        " reconstruction and calibration for PBVC), the frames averaged"
        " at the last stop, the hexapod's minimum increment, the predicted floor (3 sigma of the"
        " averaged estimate against the taught goal and of the increment's rounding) and the measured"
        " final error against the taught pose (truth, where there is any).",
        "",
        "| experiment | gains | noise / frame | samples | min increment | floor | final true error |",
        "|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        b = e["budget"]
        units = b["units"]
        gains = e["gains"] + (" + final approach" if b.get("final_approach") else "")
        lines.append(
            f"| {e['name']} | {gains} | {_cells(b['pose_noise_per_frame'], units)} | {b['samples']} "
            f"| {_cells(b['min_increment'], units)} | {_cells(b['predicted_floor'], units)} "
            f"| {_cells(b.get('final_true_error'), units)} |"
        )
    sources = sorted({e["budget"]["resolution_source"] for e in entries})
    lines += ["", f"Minimum increment from: {'; '.join(sources)}."]
    return lines


def within_floor(entry: Mapping[str, Any], factor: float = 2.0) -> bool | None:
    """Is the final true error within ``factor`` times the predicted floor on every axis (None
    without ground truth)?"""
    budget = entry.get("budget") or {}
    error = budget.get("final_true_error")
    if error is None:
        return None
    return bool(np.all(np.abs(error) <= factor * np.asarray(budget["predicted_floor"])))
