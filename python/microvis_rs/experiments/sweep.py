"""Robustness beyond the paper's start pose, and sensitivity to model errors (``microvis sweep``).

- Sweep: seeded random start poses inside the workspace and the depth of field of all three
  microscopes; both schemes (5 DOF, the paper's goal, tuned gains and stop) from each of them.
  A run succeeds when it converges and its final pose is within the goal's 3 um and 0.005 deg of
  the pose the goal was taught at (ground truth).
- Sensitivity, from the paper's start pose: PBVC with every calibrated homography's scale off by
  -5 % and +5 %; IBVC with the identified Jacobian scaled by 0.9 and 1.1 and with each element
  perturbed by up to +/-10 %.

Each run appends one line to ``sweep.jsonl`` (flushed) and keeps its step log under
``logs/sweep.*``; the report's section and ``figures/sweep.png`` are rebuilt from the lines.
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..servo import IBVC, PBVC
from ..servo.model import POSE_KEYS
from .runner import Session, final_errors, progress

SWEEP_EXPERIMENTS = ("ibvc-5dof", "pbvc-5dof")
# Where start poses are drawn (mm, deg): +/-1.3 mm in X (the paper's approach is 1.3 mm), Y and Z
# within the depths of field of microscopes 1 and 3 (0.43 mm) and 2 (1.73 mm), rotations around
# the goal's; a draw whose end faces or side are outside a depth of field is drawn again.
START_BOX = {"tx": (-1.3, 1.3), "ty": (-0.2, 0.2), "tz": (-0.8, 0.8), "rx": (-0.3, 0.6), "rz": (-1.2, 0.3)}
GOAL_UM, GOAL_DEG = 3.0, 0.005  # the goal for the tuned gains
CALIBRATION_SCALES = (0.95, 1.05)
JACOBIAN_SCALES = (0.9, 1.1)
JACOBIAN_ELEMENT_ERROR = 0.1
SWEEP_FILE = "sweep.jsonl"


def in_depth_of_field(scene: Any, pose: np.ndarray) -> bool:
    """Every microscope sees its feature no more blurred than at the edge of its depth of field."""
    return all(scene.defocus_sigma(i, pose) <= scene.microscopes[i - 1].sigma_dof_edge_px for i in (1, 2, 3))


def random_starts(
    scene: Any, n: int, seed: int, workspace: Mapping[str, tuple[float, float]] | None = None
) -> list[np.ndarray]:
    """``n`` seeded start poses from :data:`START_BOX`, inside the depth of field and ``workspace``."""
    if n < 1:
        raise ValueError(f"poses: expected at least 1, got {n}")
    rng = np.random.default_rng(seed)
    starts: list[np.ndarray] = []
    while len(starts) < n:
        pose = np.zeros(6)
        for key, (lo, hi) in START_BOX.items():
            pose[POSE_KEYS.index(key)] = rng.uniform(lo, hi)
        inside = all(lo <= pose[POSE_KEYS.index(k)] <= hi for k, (lo, hi) in (workspace or {}).items())
        if inside and in_depth_of_field(scene, pose):
            starts.append(pose)
    return starts


def _success(row: Mapping[str, Any]) -> bool:
    um, deg = row.get("error_taught_um"), row.get("error_taught_deg")
    if not row.get("converged") or um is None or deg is None or None in um or None in deg:
        return False
    rotations = [deg[i] for i in (0, 2)] if "rx" in row["dofs"] else []
    return max(abs(v) for v in um) <= GOAL_UM and all(abs(v) <= GOAL_DEG for v in rotations)


class _Writer:
    def __init__(self, session: Session) -> None:
        self.session = session
        self.file = (session.run.path / SWEEP_FILE).open("a", encoding="utf-8")

    def run(
        self, kind: str, label: str, ex_name: str, scheme: IBVC | PBVC, start: Sequence[float] | np.ndarray
    ) -> dict[str, Any]:
        s = self.session
        start = [float(v) for v in start]
        ex = s.config.experiments[ex_name]
        gains, stop = s.gains(ex, "tuned"), s.stop(ex, "tuned")
        row: dict[str, Any] = {"kind": kind, "case": label, "name": ex_name, "scheme": ex.scheme}
        row.update(dofs=list(ex.dofs), start=[round(v, 6) for v in start])
        started = time.monotonic()
        try:
            if s.live is not None:
                s.live.start(f"sweep-{ex_name}.{kind}-{label}", s.goal(ex.goal), ex.dofs)
            s.rig.move_to(start)
            result = scheme.run(
                s.rig.rig,
                gains,
                stop,
                settings=s.settings,
                goal_pose=ex.goal,
                log_path=s.run.path / "logs" / f"sweep.{ex_name}.{label}.jsonl",
                on_step=None if s.live is None else s.live.step,
                header={"experiment": ex_name, "sweep": kind, "case": label, "start": list(start)},
            )
            row.update(status=result.status, reason=result.reason, iterations=result.iterations)
            row["time_to_position_s"] = result.time_to_position_s
            row["converged"] = result.converged
            taught = s.goal(ex.goal).truth
            errors = final_errors(result.history, ex.goal if taught is None else taught)
            row["error_taught_um"], row["error_taught_deg"] = (
                errors["final_error_um"],
                errors["final_error_deg"],
            )
        except Exception as exc:  # one bad run is a data point, not the end of the sweep
            row.update(status="failed", reason=type(exc).__name__, message=str(exc), converged=False)
        if s.live is not None:
            s.live.stop()
        row["success"] = _success(row)
        row["wall_time_s"] = round(time.monotonic() - started, 3)
        self.file.write(json.dumps(row, allow_nan=False) + "\n")
        self.file.flush()
        return row

    def close(self) -> None:
        self.file.close()


def sensitivity_schemes(session: Session, seed: int) -> Iterable[tuple[str, str, IBVC | PBVC]]:
    """(case label, experiment, scheme with the model error) for the sensitivity runs."""
    ex = session.config.experiments["pbvc-5dof"]
    for scale in CALIBRATION_SCALES:
        calibration = copy.deepcopy(session.calibration)
        assert calibration is not None
        for cam in calibration.cameras.values():
            cam.homography[:2, :2] *= scale  # every pixel scale off by the same factor
        yield f"calibration-x{scale:g}", ex.name, PBVC(calibration, session.goal(ex.goal), ex.dofs)
    ex = session.config.experiments["ibvc-5dof"]
    model = session.explore(ex)
    rng = np.random.default_rng(seed)
    perturbations: list[tuple[str, float | np.ndarray]] = [(f"jacobian-x{s:g}", s) for s in JACOBIAN_SCALES]
    perturbations.append(
        ("jacobian-elements-10pct", 1.0 + rng.uniform(-1.0, 1.0, model.matrix.shape) * JACOBIAN_ELEMENT_ERROR)
    )
    for label, factor in perturbations:
        wrong = copy.deepcopy(model)
        wrong.matrix = wrong.matrix * factor
        yield label, ex.name, IBVC(wrong, session.goal(ex.goal))


def run_sweep(
    session: Session, poses: int, seed: int, report: Callable[[str], None] = progress
) -> list[dict[str, Any]]:
    """The sweep and the sensitivity runs; returns their rows (also in ``sweep.jsonl``)."""
    scene = session.rig.scene
    if scene is None:
        raise ValueError("the sweep draws start poses inside the simulated depth of field: simulation only")
    workspace = getattr(session.rig.rig, "workspace", None)
    starts = random_starts(scene, poses, seed, workspace)
    writer = _Writer(session)
    rows = []
    try:
        for name in SWEEP_EXPERIMENTS:
            ex = session.config.experiments[name]
            scheme = session.scheme(ex)
            for i, start in enumerate(starts):
                rows.append(writer.run("sweep", f"{i:03d}", name, scheme, start))
            done = [r for r in rows if r["name"] == name]
            report(f"sweep {name}: {sum(r['success'] for r in done)}/{len(done)} within the goal")
        for label, name, scheme in sensitivity_schemes(session, seed):
            row = writer.run("sensitivity", label, name, scheme, session.config.experiments[name].start)
            rows.append(row)
            report(
                f"sensitivity {name} {label}: {'ok' if row['success'] else 'FAILED'} "
                f"({row.get('status')}, {row.get('iterations')} iterations)"
            )
    finally:
        writer.close()
    return rows


def read_sweep(run: str | Path) -> list[dict[str, Any]]:
    from .rundir import read_json_lines

    return read_json_lines(Path(run) / SWEEP_FILE)


def sweep_statistics(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per scheme: runs, successes, and median / 95th percentile / max of the absolute final error
    per axis (um for tx ty tz, deg for rx rz) and of the iterations, over converged runs."""
    stats: dict[str, dict[str, Any]] = {}
    for name in sorted({r["name"] for r in rows if r["kind"] == "sweep"}):
        runs = [r for r in rows if r["kind"] == "sweep" and r["name"] == name]
        good = [r for r in runs if r.get("converged") and r.get("error_taught_um") is not None]
        entry: dict[str, Any] = {
            "runs": len(runs),
            "successes": sum(bool(r["success"]) for r in runs),
            "converged": len(good),
        }
        if good:
            errors = {
                "tx_um": [abs(r["error_taught_um"][0]) for r in good],
                "ty_um": [abs(r["error_taught_um"][1]) for r in good],
                "tz_um": [abs(r["error_taught_um"][2]) for r in good],
                "rx_deg": [abs(r["error_taught_deg"][0]) for r in good],
                "rz_deg": [abs(r["error_taught_deg"][2]) for r in good],
                "iterations": [r["iterations"] for r in good],
            }
            entry["distribution"] = {
                k: {
                    "median": float(np.median(v)),
                    "p95": float(np.percentile(v, 95)),
                    "max": float(np.max(v)),
                }
                for k, v in errors.items()
            }
        stats[name] = entry
    return stats


def sweep_report_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The report's Markdown section for ``rows`` (empty when there was no sweep)."""
    if not rows:
        return []
    stats = sweep_statistics(rows)
    lines = [
        "",
        "## Robustness sweep and sensitivity",
        "",
        f"Random start poses inside the depth of field (box {START_BOX}), the 5-DOF goal, tuned gains. "
        f"Success: converged and within {GOAL_UM:g} um / {GOAL_DEG:g} deg of the taught pose (truth). "
        "Absolute final errors over the converged runs: median / 95th percentile / max.",
        "",
        "| scheme | success | tx (um) | ty (um) | tz (um) | rx (deg) | rz (deg) | iterations |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in stats.items():
        d = s.get("distribution", {})

        def cell(key: str, digits: int, d: Mapping[str, Any] = d) -> str:
            if key not in d:
                return "-"
            return " / ".join(f"{d[key][q]:.{digits}f}" for q in ("median", "p95", "max"))

        lines.append(
            f"| {name} | {s['successes']}/{s['runs']} | {cell('tx_um', 2)} | {cell('ty_um', 2)} "
            f"| {cell('tz_um', 2)} | {cell('rx_deg', 4)} | {cell('rz_deg', 4)} | {cell('iterations', 0)} |"
        )
    sensitivity = [r for r in rows if r["kind"] == "sensitivity"]
    if sensitivity:
        lines += [
            "",
            "Sensitivity (from the paper's start pose, tuned gains):",
            "",
            "| experiment | model error | result | iterations | error vs taught (um) | (deg) |",
            "|---|---|---|---|---|---|",
        ]
        for r in sensitivity:
            um = r.get("error_taught_um")
            deg = r.get("error_taught_deg")
            lines.append(
                f"| {r['name']} | {r['case']} | {'ok' if r['success'] else r.get('status')} "
                f"| {r.get('iterations', '-')} "
                f"| {'-' if um is None else ', '.join(f'{v:+.2f}' for v in um)} "
                f"| {'-' if deg is None else ', '.join(f'{v:+.4f}' for v in deg)} |"
            )
    return lines
