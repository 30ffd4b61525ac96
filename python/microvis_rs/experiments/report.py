"""Summary, figures and the Markdown report of a run directory, rebuilt from its logs alone (so also
for a run that was interrupted: an experiment without a result line is summarised from its log)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import paper
from ..servo.log import jsonable
from .figures import gains_text, make_figures, paper_final_error
from .paper_experiments import EXPERIMENTS
from .precision import budget_report_lines
from .rundir import experiment_logs, read_json_lines, read_run
from .runner import final_errors, final_estimate, format_vector

# The paper's final poses (section IV, from the shipped microvis_rs/data/paper.toml), mm and degrees,
# in the experiment's DOF order (5 DOF: tx ty tz rx ry rz as printed, ry unobservable and 0).
REPORTED_FINAL: dict[str, list[list[float]]] = {
    **{e["name"]: paper.reported_final(e) for e in paper.EXPERIMENT_TABLE},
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


def _from_log(run: Path, name: str, gains: str, plant: str) -> dict[str, Any] | None:
    """A summary entry for an experiment that has logs but no result line (the run was cut)."""
    segments = experiment_logs(run, name, gains)
    if not segments:
        return None
    ex = EXPERIMENTS[name]
    last = segments[-1]
    records = last.records
    goal = last.header.get("goal", ex.goal)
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
        **final_errors(last, goal),
        **final_estimate(last, ex.dofs),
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
            reported = REPORTED_FINAL.get(name, [])  # the push experiments are ours (issue 13)
            entry = {**entry, "reported_steps": ex.reported_steps, "reported_final": reported}
            experiments.append(entry)
    summary = {"plant": plant, "quick": info.get("quick", False), "mode": info.get("mode", "step")}
    if "continuous_run" in info:  # the demo's continuous part, in its own run directory
        summary["continuous_run"] = info["continuous_run"]
    return {**summary, "experiments": experiments}


def _count(value: int | None) -> str:
    return "-" if value is None else str(value)


_KEEP = {3: [0, 1, 2], 5: [0, 1, 2, 3, 5]}  # the reported pose's axes per DOF count (ry is 0)


def _final_pose(entry: Mapping[str, Any]) -> list[float] | None:
    """The final pose (mm, deg) in the experiment's axes: the true one in simulation, else POS?."""
    um, deg = entry.get("final_error_um"), entry.get("final_error_deg")
    keep = 3 if len(entry["dofs"]) == 3 else 6
    if um and deg and all(v is not None for v in [*um, *deg]):
        goal = np.asarray(EXPERIMENTS[entry["name"]].goal, float)
        return (goal + np.concatenate([np.asarray(um) * 1e-3, deg]))[:keep].tolist()
    position = entry.get("final_position")
    return None if position is None else list(position[:keep])


def has_ground_truth(summary: Mapping[str, Any]) -> bool:
    return any(v is not None for e in summary["experiments"] for v in e.get("final_error_um") or [])


def plant_text(plant: str, info: Mapping[str, Any]) -> str:
    if plant == "hardware":
        address = info.get("rig", {}).get("raw", {}).get("hexapod", {}).get("address", "?")
        return f"**hardware** (GCS at {address}; cameras as in the rig file)"
    if plant == "rendered":
        return "**simulated, rendered** (rendered images -> features -> GCS emulator)"
    if plant == "scene":
        return "**simulated, scene** (the scene's exact features plus noise, no images)"
    return f"**{plant}**"


def _time(entry: Mapping[str, Any], key: str) -> str:
    value = entry.get(key)
    return "-" if value is None else f"{value:.1f}"


def results_lines(summary: Mapping[str, Any]) -> list[str]:
    """The narrow results table: did it converge, in how many iterations, how far off, how long."""
    truth = has_ground_truth(summary)
    entries = summary["experiments"]
    time_key = "time_to_position_s" if any("time_to_position_s" in e for e in entries) else "wall_time_s"
    time_label = "time to position (s)" if time_key == "time_to_position_s" else "wall time (s)"
    error = "final error" if truth else "estimated final error"
    lines = [
        f"| experiment | gains | converged | iterations (moves) | {error} (um) | {error} (deg) "
        f"| {'vs taught (um)' if truth else 'final pose POS? (mm, deg)'} | {time_label} |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        state = "yes" if e["converged"] else f"no ({e.get('reason', '?')})"
        if truth:
            um, deg, last = e["final_error_um"], e["final_error_deg"], e.get("final_error_taught_um")
            last_text = format_vector(last)
        else:
            um, deg = e.get("estimated_error_um"), e.get("estimated_error_deg")
            last_text = format_vector(e.get("final_position"), 4)
        lines.append(
            f"| {e['name']} | {e['gains']} | {state} | {_count(e.get('iterations'))} ({_count(e['steps'])}) "
            f"| {format_vector(um)} | {format_vector(deg, 4)} | {last_text} | {_time(e, time_key)} |"
        )
    return lines


def _deviation(entry: Mapping[str, Any]) -> np.ndarray | None:
    """Our final pose minus the paper's last reported one (um for translations, deg for rotations)."""
    ours, theirs = _final_pose(entry), (entry.get("reported_final") or [None])[-1]
    if ours is None or theirs is None:
        return None
    d = np.asarray(ours, float) - np.asarray(theirs, float)
    d[:3] *= 1e3
    return d


def _deviation_text(deviation: np.ndarray | None) -> str:
    if deviation is None:
        return "-"
    um = format_vector(deviation[:3].tolist())
    return um if len(deviation) == 3 else f"{um} um, {format_vector(deviation[3:].tolist(), 4)} deg"


def paper_lines(summary: Mapping[str, Any]) -> list[str]:
    """Each experiment against the paper: iterations - paper steps, final pose - paper's final pose,
    and one line of comment per experiment where they differ."""
    lines = [
        "| experiment | gains | iterations | paper steps | iterations - paper | final pose (mm, deg) "
        "| paper final pose | final - paper (um; deg) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    comments = []
    for e in summary["experiments"]:
        iterations, reported = e.get("iterations"), e.get("reported_steps")
        delta = None if iterations is None or reported is None else iterations - reported
        deviation = _deviation(e)
        paper_final = " then ".join(format_vector(p, 3) for p in e.get("reported_final") or []) or "-"
        lines.append(
            f"| {e['name']} | {e['gains']} | {_count(iterations)} | {_count(reported)} "
            f"| {'-' if delta is None else f'{delta:+d}'} | {format_vector(_final_pose(e), 3)} "
            f"| {paper_final} "
            f"| {_deviation_text(deviation)} |"
        )
        comment = _paper_comment(e, delta, deviation)
        if comment:
            comments.append(f"- {e['name']} ({e['gains']}): {comment}")
    return lines + (["", *comments] if comments else [])


def _paper_comment(e: Mapping[str, Any], delta: int | None, deviation: np.ndarray | None) -> str:
    ex = EXPERIMENTS[e["name"]]
    parts = []
    if delta:
        why = (
            "the tuned gains (Ki ~ 1) move nearly the whole estimated error each time"
            if e["gains"] == "tuned"
            else "the paper's gains and stop condition on another plant (model error, noise)"
        )
        count = f"{abs(delta)} iteration{'s' if abs(delta) != 1 else ''}"
        parts.append(f"{count} {'more' if delta > 0 else 'fewer'} than the paper: {why}")
    if deviation is not None:
        off_um = float(np.max(np.abs(deviation[:3])))
        if off_um > ex.stop.translation_um:
            paper_um = float(np.max(np.abs(paper_final_error(e)[-1][1][:3]))) * 1e3
            parts.append(
                f"the final pose is up to {off_um:.0f} um from the paper's, whose own final error is up to "
                f"{paper_um:.0f} um (stop tolerance {ex.stop.translation_um:g} um)"
            )
    return "; ".join(parts)


def gains_lines(summary: Mapping[str, Any]) -> list[str]:
    """The gains of each experiment, with what they mean (one line per distinct set)."""
    groups: dict[str, list[str]] = {}
    for e in summary["experiments"]:
        if e.get("kp") is not None:
            groups.setdefault(gains_text(e["kp"], e["ki"]), []).append(f"{e['name']} ({e['gains']})")
    if not groups:
        return []
    return ["", "## Gains", ""] + [f"- {', '.join(names)}: {text}." for text, names in groups.items()]


def calibration_lines(run: Path, info: Mapping[str, Any]) -> list[str]:
    calibration = info.get("calibration")
    if not calibration:
        return []
    lines = [
        "",
        "## Calibration",
        "",
        f"Sphere, clear imaging planes ({calibration.get('source')}; "
        f"{calibration.get('wall_time_s', 0):.1f} s). "
        "Tilt: the angle between the fitted plane of best focus and the nominal image plane (eq. 20).",
        "",
        "| microscope | tilt (deg) | homography rms (px) |",
        "|---|---|---|",
    ]
    lines += [
        f"| {n} | {c['theta_deg']:.3f} | {c['rms_px']:.3f} |" for n, c in calibration["cameras"].items()
    ]
    return lines


def write_report(run: str | Path, summary: Mapping[str, Any], figures: Sequence[str]) -> Path:
    run = Path(run)
    info = read_run(run)
    command = info.get("command", "demo")
    truth = has_ground_truth(summary)
    lines = [
        f"# microvis {command} report",
        "",
        f"- plant: {plant_text(summary['plant'], info)}",
        f"- quick: {summary['quick']}; software {info.get('software_version')} ({info.get('native_build')}); "
        f"started {info.get('started')}; finished {info.get('finished', 'no (interrupted)')}",
        f"- rig: {info.get('rig', {}).get('source', '?')}",
        f"- mode: {summary.get('mode', 'step')}"
        + ("" if summary.get("mode") != "continuous" else " (at the camera rate, on the wall clock)"),
    ]
    if "continuous_run" in summary:
        part = summary["continuous_run"]
        lines.append(
            f"- continuous mode: [{part['path']}/report.md]({part['path']}/report.md) "
            f"({part['converged']} of {part['runs']} runs converged)"
        )
    safety = info.get("rig", {}).get("raw", {}).get("safety", {})
    if safety and summary["experiments"]:
        lines.append(
            f"- each move is clamped to the rig's step limit ({safety.get('max_step_mm')} mm, "
            f"{safety.get('max_step_deg')} deg) and along Y to the 0.43 mm depth of field of "
            "microscopes 1 and 3"
        )
    for label in ("3dof", "5dof"):
        path = run / f"jacobian-{label}.json"
        if path.exists():
            j = json.loads(path.read_text(encoding="utf-8"))
            sv = ", ".join(f"{v:.3g}" for v in j["singular_values_normalised"])
            lines.append(
                f"- Jacobian {label}: cond(W L T) = {j['cond_normalised']:.3g}, singular values [{sv}], "
                f"{len(j['selected'])} features"
            )
    lines += calibration_lines(run, info)
    if summary["experiments"]:
        lines += ["", "## Results", ""]
        if truth:
            lines += [
                "Errors are signed ground truth: the simulated final pose minus the commanded goal (as the"
                " paper compares), and minus the true pose at which the goal was taught (teach-by-showing's"
                " goal; the two differ by the hexapod's repeatability, +/-2 um).",
                "",
            ]
        else:
            lines += [
                "No ground truth on this rig: the errors are the estimated pose error at the last step"
                " (current minus goal, what the servo sees), and the final pose is the controller's `POS?`.",
                "",
            ]
        lines += [
            "Iterations: control iterations up to the one that met the stop condition (moves + 1), what the"
            " paper counts as steps; for the disturbance experiments, after the last push.",
            "",
            *results_lines(summary),
        ]
        if summary.get("mode") == "continuous":  # its iterations are ticks, not look-then-move steps
            lines += [
                "",
                "Continuous mode: an iteration is a tick of the loop (the paper's steps are moves).",
            ]
        else:
            lines += [
                "",
                "## Versus the paper",
                "",
                "Paper: steps and final pose as reported in section IV (after each push for the disturbance"
                " experiments; the last one is compared).",
                "",
                *paper_lines(summary),
            ]
        lines += gains_lines(summary)
    failures = [e for e in summary["experiments"] if not e["converged"]]
    if failures:
        lines += ["", "## Not converged", ""]
        lines += [
            f"- {e['name']} ({e['gains']}): {e.get('status')}: {e.get('message') or e.get('reason')}"
            for e in failures
        ]
    lines += budget_report_lines(summary)
    from .sweep import read_sweep, sweep_report_lines

    lines += time_report_lines(summary)
    lines += push_report_lines(summary)
    lines += loop_timing_lines(summary)
    lines += sweep_report_lines(read_sweep(run))
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{Path(f).stem}]({f})" for f in figures]
    lines += view_lines(run, summary)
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


def push_report_lines(summary: Mapping[str, Any]) -> list[str]:
    """The "Pushes" section: per push, when, by how much, and the recovery time back to tolerance."""
    rows = []
    for e in summary["experiments"]:
        for p in e.get("pushes") or []:
            recovery = "not recovered" if p["recovery_s"] is None else f"{p['recovery_s']:.3f}"
            rows.append(
                f"| {e['name']} | {e['gains']} | {p['at_s']:.1f} | {format_vector(p['delta'][:3], 3)} "
                f"| {p['peak_error_tolerances']:.1f} | {recovery} |"
            )
    if not rows:
        return []
    return [
        "",
        "## Pushes",
        "",
        "The target pushed during the run through the emulator's `PUSH` (the controller does not know)."
        " Recovery: from the push to the exposure of the first frame whose measured error is back within"
        " the stop tolerance, after one that showed it outside; peak: the largest measured error after"
        " the push, in tolerances.",
        "",
        "| experiment | gains | push at (s) | push (mm) | peak (tolerances) | recovery (s) |",
        "|---|---|---|---|---|---|",
        *rows,
    ]


def loop_timing_lines(summary: Mapping[str, Any]) -> list[str]:
    """The "Loop timing" section of continuous runs: the Ticker's lateness, overruns, stage times."""
    entries = [e for e in summary["experiments"] if e.get("loop_timing")]
    if not entries:
        return []

    def ms(stat: Mapping[str, Any]) -> str:
        return "-" if stat["p50_ms"] is None else f"{stat['p50_ms']:.2f} / {stat['p99_ms']:.2f}"

    lines = [
        "",
        "## Loop timing (continuous mode)",
        "",
        "Per run, over its ticks (ms, p50 / p99): the wake-up's lateness past the deadline, the"
        " decision's (when the new target is known), and the stages of the ticks that had a frame.",
        "",
        "| experiment | gains | ticks | commands | no frame | overruns | wake lateness | decision lateness "
        "| frame wait | features | control | command | skipped frames | dropped |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        t = e["loop_timing"]
        stages = " | ".join(ms(t["stages"][k]) for k in ("frame_wait", "features", "control", "command"))
        lines.append(
            f"| {e['name']} | {e['gains']} | {t['ticks']} | {t['commands']} | {t['no_frame_ticks']} "
            f"| {t['overruns']} | {ms(t['wake_lateness'])} | {ms(t['decision_lateness'])} | {stages} "
            f"| {t['skipped_frames']} | {t['dropped']} |"
        )
    return lines


def view_lines(run: Path, summary: Mapping[str, Any]) -> list[str]:
    """The microscope views of each experiment (``views/``): its first and last frame triple."""
    from .views import MICROSCOPES, SEES

    rows = []
    for e in summary["experiments"]:
        for which in ("first", "last"):
            names = [f"views/{e['name']}.{e['gains']}.{which}.{m}.png" for m in MICROSCOPES]
            if any((run / n).exists() for n in names):
                cells = " | ".join(
                    f"![{which} {m}]({n})" if (run / n).exists() else "-"
                    for m, n in zip(MICROSCOPES, names, strict=True)
                )
                rows.append(f"| {e['name']} ({e['gains']}) | {which} | {cells} |")
    if not rows:
        return []
    return [
        "",
        "## Views",
        "",
        "The first and the last frame of each experiment as the servo measured them, with the fitted "
        "features drawn: " + "; ".join(SEES.values()) + ". Dashed green: the tracking band about the "
        "previous fit (none after a full-frame search).",
        "",
        "| experiment | frame | m1 | m2 | m3 |",
        "|---|---|---|---|---|",
        *rows,
    ]


def rebuild(run: str | Path, *, figures: bool = True) -> dict[str, Any]:
    """Summary, figures and report of ``run`` from its logs; returns the summary."""
    run = Path(run)
    summary = build_summary(run)
    (run / "summary.json").write_text(
        json.dumps(jsonable(summary), indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    made = make_figures(run, summary) if figures else []
    write_report(run, summary, made)
    return summary


def all_converged(summary: Mapping[str, Any]) -> bool:
    """Every experiment converged (and every run of the demo's continuous part, if it had one)."""
    entries = summary["experiments"]
    part = summary.get("continuous_run")
    if part is not None and part["converged"] < part["runs"]:
        return False
    return (bool(entries) or part is not None) and all(e["converged"] for e in entries)
