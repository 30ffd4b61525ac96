"""Summary, figures and the Markdown report of a run directory, rebuilt from its logs alone (so also
for a run that was interrupted: an experiment without a result line is summarised from its log)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..servo import EXPERIMENTS
from ..servo.log import History, _jsonable, read_history
from .rundir import read_json_lines, read_run

# The paper's final poses (section IV; shared/reference/paper.toml), mm and degrees, in the
# experiment's DOF order (5 DOF: tx ty tz rx ry rz as printed, ry unobservable and 0).
REPORTED_FINAL: dict[str, list[list[float]]] = {
    "ibvc-3dof": [[-0.593, -0.099, 0.306]],
    "pbvc-3dof": [[-0.592, -0.094, 0.297]],
    "ibvc-5dof": [[-0.591, -0.095, 0.29, 0.294, 0.0, -0.602]],
    "pbvc-5dof": [[-0.592, -0.095, 0.292, 0.286, 0.0, -0.588]],
    "pbvc-3dof-disturbance": [[-0.592, -0.107, 0.309], [-0.605, -0.099, 0.292]],
    "ibvc-3dof-disturbance": [],  # run by the paper, not printed
}
SUMMARY_KEYS = (
    "name",
    "scheme",
    "gains",
    "dofs",
    "converged",
    "steps",
    "iterations",
    "final_error_um",
    "final_error_deg",
)


def _segments(run: Path, name: str, gains: str) -> list[History]:
    paths = sorted(
        (run / "logs").glob(f"{name}.{gains}.*.jsonl"), key=lambda p: int(p.stem.rsplit(".", 1)[1])
    )
    return [read_history(p) for p in paths]


def _from_log(run: Path, name: str, gains: str, plant: str) -> dict[str, Any] | None:
    """A summary entry for an experiment that has logs but no result line (the run was cut)."""
    segments = _segments(run, name, gains)
    if not segments:
        return None
    ex = EXPERIMENTS[name]
    last = segments[-1]
    records = last.records
    truth = next((r.truth for r in reversed(records) if r.truth is not None), None)
    goal = np.asarray(last.header.get("goal", ex.goal), float)
    error = None if truth is None else np.asarray(truth, float) - goal
    end = last.end or {"status": "interrupted", "reason": "no end line in the log (run interrupted)"}
    moves = sum(1 for r in records if any(r.command))
    return {
        "name": name,
        "scheme": ex.scheme,
        "gains": gains,
        "dofs": list(ex.dofs),
        "plant": plant,
        "converged": False,
        "status": "interrupted" if last.end is None else end["status"],
        "reason": end["reason"],
        "steps": int(end.get("steps", moves)),
        "iterations": int(end.get("iterations", len(records))),
        "final_error_um": [None] * 3 if error is None else [round(float(v) * 1e3, 3) for v in error[:3]],
        "final_error_deg": [None] * 3 if error is None else [round(float(v), 5) for v in error[3:]],
        "wall_time_s": round(records[-1].time_s, 3) if records else 0.0,
        "logs": [f"{name}.{gains}.{i}.jsonl" for i in range(len(segments))],
    }


def build_summary(run: str | Path) -> dict[str, Any]:
    run = Path(run)
    info = read_run(run)
    plant = info.get("plant", "unknown")
    done = {(r["name"], r["gains"]): r for r in read_json_lines(run / "results.jsonl")}
    experiments = []
    for name in info.get("experiments", list(EXPERIMENTS)):
        for gains in info.get("gain_sets", ["paper", "tuned"]):
            entry = done.get((name, gains)) or _from_log(run, name, gains, plant)
            if entry is None:
                continue
            ex = EXPERIMENTS[name]
            entry = {**entry, "reported_steps": ex.reported_steps, "reported_final": REPORTED_FINAL[name]}
            experiments.append(entry)
    return {"plant": plant, "quick": info.get("quick", False), "experiments": experiments}


def _fmt(values: Sequence[float | None] | None, digits: int = 1) -> str:
    if values is None or any(v is None for v in values):
        return "-"
    return "[" + ", ".join(f"{v:+.{digits}f}" for v in values) + "]"


def _count(value: int | None) -> str:
    return "-" if value is None else str(value)


def _final_pose(entry: Mapping[str, Any]) -> list[float] | None:
    um, deg = entry.get("final_error_um"), entry.get("final_error_deg")
    if not um or not deg or any(v is None for v in [*um, *deg]):
        return None
    goal = np.asarray(EXPERIMENTS[entry["name"]].goal, float)
    pose = goal + np.concatenate([np.asarray(um) * 1e-3, deg])
    keep = 3 if len(entry["dofs"]) == 3 else 6
    return pose[:keep].tolist()


def write_report(run: str | Path, summary: Mapping[str, Any], figures: Sequence[str]) -> Path:
    run = Path(run)
    info = read_run(run)
    lines = [
        "# microvis demo report",
        "",
        f"- plant: **{summary['plant']}** "
        + (
            "(rendered images -> features -> GCS emulator)"
            if summary["plant"] == "rendered"
            else "(the scene's exact features plus noise, no images)"
        ),
        f"- quick: {summary['quick']}; software {info.get('software_version')} ({info.get('native_build')}); "
        f"started {info.get('started')}; finished {info.get('finished', 'no (interrupted)')}",
        f"- rig: {info.get('rig', {}).get('source', '?')}",
    ]
    safety = info.get("rig", {}).get("raw", {}).get("safety", {})
    if safety:
        lines.append(
            f"- each move is clamped to the rig's step limit ({safety.get('max_step_mm')} mm, "
            f"{safety.get('max_step_deg')} deg) and along Y to the 0.43 mm depth of field of "
            "microscopes 1 and 3"
        )
    calibration = info.get("calibration")
    if calibration:
        cams = ", ".join(
            f"{n}: tilt {c['theta_deg']:.3f} deg, rms {c['rms_px']:.3f} px"
            for n, c in calibration["cameras"].items()
        )
        lines.append(f"- calibration (sphere, clear imaging planes; {calibration.get('source')}): {cams}")
        if calibration.get("fallback"):
            lines.append(f"- **calibration fallback**: {calibration['fallback']}")
    for label in ("3dof", "5dof"):
        path = run / f"jacobian-{label}.json"
        if path.exists():
            j = json.loads(path.read_text(encoding="utf-8"))
            sv = ", ".join(f"{v:.3g}" for v in j["singular_values_normalised"])
            lines.append(
                f"- Jacobian {label}: cond(W L T) = {j['cond_normalised']:.3g}, singular values [{sv}], "
                f"{len(j['selected'])} features"
            )
    lines += [
        "",
        "Errors are signed ground truth: the simulated final pose minus the commanded goal (as the paper"
        " compares), and minus the true pose at which the goal was taught (teach-by-showing's goal; the"
        " two differ by the hexapod's repeatability, +/-2 um). Moves: relative moves made; iterations:"
        " control iterations up to the one that met the stop condition (moves + 1), which is what the"
        " paper counts as steps. For the disturbance experiments, after the last push. Paper: steps"
        " and final pose as reported in section IV.",
        "",
        "| experiment | gains | converged | moves | iterations | paper steps | final error (um) "
        "| final error (deg) | vs taught (um) | vs taught (deg) | final pose (mm, deg) | paper final pose "
        "| time (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in summary["experiments"]:
        state = "yes" if e["converged"] else f"no ({e.get('reason', '?')})"
        paper_final = " then ".join(_fmt(p, 3) for p in e["reported_final"]) or "-"
        lines.append(
            f"| {e['name']} | {e['gains']} | {state} | {_count(e['steps'])} | {_count(e.get('iterations'))} "
            f"| {_count(e['reported_steps'])} "
            f"| {_fmt(e['final_error_um'])} | {_fmt(e['final_error_deg'], 4)} "
            f"| {_fmt(e.get('final_error_taught_um'))} | {_fmt(e.get('final_error_taught_deg'), 4)} "
            f"| {_fmt(_final_pose(e), 3)} | {paper_final} | {e.get('wall_time_s', 0):.1f} |"
        )
    failures = [e for e in summary["experiments"] if not e["converged"]]
    if failures:
        lines += ["", "## Not converged", ""]
        lines += [
            f"- {e['name']} ({e['gains']}): {e.get('status')}: {e.get('message', e.get('reason'))}"
            for e in failures
        ]
    from .sweep import read_sweep, sweep_report_lines

    lines += time_report_lines(summary)
    lines += sweep_report_lines(read_sweep(run))
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{Path(f).stem}]({f})" for f in figures]
    path = run / "report.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def time_report_lines(summary: Mapping[str, Any]) -> list[str]:
    """The "Time to position" section: rig seconds per experiment and where they went."""
    from ..servo.log import TIME_PARTS

    entries = [e for e in summary["experiments"] if "time_to_position_s" in e]
    if not entries:
        return []
    clocks = sorted({str(e.get("clock")) for e in entries})
    lines = [
        "",
        "## Time to position",
        "",
        f"Rig seconds ({' and '.join(clocks)} clock) from the first frame to the frame that met the "
        "stop condition with the hexapod on target, summed over the segments of the disturbance "
        "experiments; the parts are the moves of the steps before the last (motion, settling, "
        "command round trips), waiting for frames, and computing (features, control law).",
        "",
        "| experiment | gains | time to position (s) | " + " | ".join(p[:-2] for p in TIME_PARTS) + " |",
        "|---|---|---|" + "---|" * len(TIME_PARTS),
    ]
    for e in entries:
        seconds, parts = e.get("time_to_position_s"), e.get("time_breakdown") or {}
        cells = [f"{parts[p]:.3f}" if p in parts else "-" for p in TIME_PARTS]
        shown = "-" if seconds is None else f"{seconds:.3f}"
        lines.append(f"| {e['name']} | {e['gains']} | {shown} | " + " | ".join(cells) + " |")
    return lines


def rebuild(run: str | Path, *, figures: bool = True) -> dict[str, Any]:
    """Summary, figures and report of ``run`` from its logs; returns the summary."""
    from .figures import make_figures

    run = Path(run)
    summary = build_summary(run)
    (run / "summary.json").write_text(
        json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    made = make_figures(run, summary) if figures else []
    write_report(run, summary, made)
    return summary


def all_converged(summary: Mapping[str, Any]) -> bool:
    entries = summary["experiments"]
    return bool(entries) and all(e["converged"] for e in entries)
