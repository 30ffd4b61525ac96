"""Figures of a run (PNG, matplotlib's Agg backend), after the paper's Figs. 7, 8 and 10-13.

Per experiment and gain set: the controller's error and the true pose error per step, the robot's
3-D trajectory, and the feature trajectories in the three views. Across experiments: IBVC against
PBVC. After exploration: the Jacobian's singular values and condition number.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.ticker import MaxNLocator

from ..servo.log import StepRecord
from ..vocabulary import FEATURE_NAMES, POSE_KEYS
from .paper_experiments import EXPERIMENTS
from .rundir import experiment_logs

_COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]
_ROTATION_STYLE: dict[str, Any] = {"ls": "--", "marker": "s", "ms": 4}


def _span(values: Any) -> str:
    lo, hi = float(np.min(values)), float(np.max(values))
    return f"{lo:.3g}" if np.isclose(lo, hi, rtol=1e-3, atol=1e-6) else f"{lo:.3g}..{hi:.3g}"


def gains_text(kp: Any, ki: Any) -> str:
    """The gains of the incremental PI law (eq. 15) and what they mean, in one line."""
    kp, ki = np.asarray(kp, float), np.asarray(ki, float)
    text = (
        f"Kp = {_span(kp)}, Ki = {_span(ki)} in du = Kp (e(k) - e(k-1)) + Ki e(k): each move covers "
        f"~{100 * float(np.mean(ki)):.0f} % of the remaining error"
    )
    if np.all(np.abs(ki - 1.0) < 0.05) and np.all(kp <= 0):
        return text + (
            " (deadbeat for an exact model), and the small negative Kp holds back part of the error's "
            "last change, which damps a +/-10 % model error"
        )
    if np.all(kp > 0):
        return text + ", and Kp adds the error's last change (a hand-tuned, slower approach)"
    return text


def _records(run: Path, name: str, gains: str) -> list[StepRecord]:
    return [r for h in experiment_logs(run, name, gains) for r in h.records]


def _segment_starts(run: Path, name: str, gains: str) -> list[int]:
    """The step index at which each disturbance segment starts (where a push happened)."""
    lengths = [len(h.records) for h in experiment_logs(run, name, gains)]
    return [int(v) for v in np.cumsum(lengths)[:-1]]


def _integer_steps(ax: Axes) -> None:
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("step")


def _legend_below(ax: Axes, handles: list[Any] | None = None, ncol: int = 3) -> None:
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(
            handles=handles,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.16),
            ncol=ncol,
            fontsize=7,
            frameon=False,
        )


def _pushes(ax: Axes, starts: list[int]) -> Any:
    """Vertical lines where the target was pushed; returns the first (for a legend) or None."""
    lines = [
        ax.axvline(x - 0.5, color="m", lw=1.2, ls=":", label=None if k else "push")
        for k, x in enumerate(starts)
    ]
    return lines[0] if lines else None


def paper_final_error(entry: Mapping[str, Any]) -> list[tuple[int | None, np.ndarray]]:
    """The paper's final pose minus the goal, in the experiment's DOF order (mm, deg), with the
    step index at which the paper reports it (None: at the end of a segment after a push)."""
    ex = EXPERIMENTS[entry["name"]]
    index = [POSE_KEYS.index(d) for d in entry["dofs"]]
    goal = np.asarray(ex.goal, float)[index]
    step = None if ex.reported_steps is None else ex.reported_steps - 1
    out = []
    for pose in entry.get("reported_final") or []:
        full = np.zeros(6)
        full[: len(pose)] = pose
        out.append((step, full[index] - goal))
    return out


def pose_error_axes(
    ax: Axes,
    steps: np.ndarray,
    error: np.ndarray,
    dofs: list[str],
    stop: Mapping[str, float] | None,
    paper: list[tuple[int | None, np.ndarray]] = (),  # type: ignore[assignment]
    pushes: list[int] = (),  # type: ignore[assignment]
    segment_ends: list[int] = (),  # type: ignore[assignment]
) -> None:
    """Translations (um, left axis) and rotations (deg, right axis) of a pose error per step, with
    the stop tolerance, the paper's final error where it gives one and the pushes."""
    rotations = [j for j, d in enumerate(dofs) if d.startswith("r")]
    translations = [j for j, d in enumerate(dofs) if not d.startswith("r")]
    right = ax.twinx() if rotations else None
    handles = []
    for j in translations:
        (line,) = ax.plot(
            steps, error[:, j] * 1e3, marker="o", ms=4, color=_COLOURS[j], label=f"{dofs[j]} (um)"
        )
        handles.append(line)
    ax.set_ylabel("translation (um)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.axhline(0.0, color="k", lw=0.5)
    if stop:
        tol = stop["translation_um"]
        handles.append(ax.axhline(tol, color="k", lw=0.8, ls="-.", label=f"stop: +/-{tol:g} um"))
        ax.axhline(-tol, color="k", lw=0.8, ls="-.")
    if right is not None:
        for j in rotations:
            (line,) = right.plot(
                steps, error[:, j], color=_COLOURS[j], label=f"{dofs[j]} (deg)", **_ROTATION_STYLE
            )
            handles.append(line)
        right.set_ylabel("rotation (deg)")
        right.set_yscale("symlog", linthresh=0.01)
        if stop:
            tol = stop["rotation_deg"]
            handles.append(
                right.axhline(tol, color="grey", lw=0.8, ls=(0, (1, 3)), label=f"stop: +/-{tol:g} deg")
            )
            right.axhline(-tol, color="grey", lw=0.8, ls=(0, (1, 3)))
    # Without a step count the paper gives the final pose after each push's convergence.
    ends = list(segment_ends)[-len(paper) :] if paper else []
    for k, (step, value) in enumerate(paper):
        x = step if step is not None else ends[k]
        for j in range(len(dofs)):
            target, scale = (right, 1.0) if j in rotations else (ax, 1e3)
            assert target is not None
            marker = target.plot(
                x,
                value[j] * scale,
                marker="*",
                ms=13,
                color=_COLOURS[j],
                mec="k",
                ls="none",
                label="paper's final pose" if (k == 0 and j == 0) else None,
            )
            if k == 0 and j == 0:
                handles.append(marker[0])
    push = _pushes(ax, list(pushes))
    if push is not None:
        handles.append(push)
    _integer_steps(ax)
    ax.grid(alpha=0.3)
    _legend_below(ax, handles, ncol=4)


def _stop(run: Path, entry: Mapping[str, Any]) -> Mapping[str, float] | None:
    if entry.get("stop"):
        return dict(entry["stop"])
    logs = experiment_logs(run, entry["name"], entry["gains"])
    return logs[0].header.get("stop") if logs else None


def experiment_figure(run: Path, entry: Mapping[str, Any], out: Path) -> bool:
    records = _records(run, entry["name"], entry["gains"])
    if not records:
        return False
    dofs = list(entry["dofs"])
    stop = _stop(run, entry)
    pushes = _segment_starts(run, entry["name"], entry["gains"])
    segment_ends = [x - 1 for x in pushes] + [len(records) - 1]
    fig = plt.figure(figsize=(20, 10), layout="constrained")
    state = "converged" if entry["converged"] else f"not converged ({entry.get('reason')})"
    title = f"{entry['name']} ({entry['gains']} gains): {state}, {entry['steps']} moves"
    title += f", {entry.get('iterations')} iterations"
    if entry.get("kp") is not None:
        title += f"\n{gains_text(entry['kp'], entry['ki'])}"
    fig.suptitle(title)
    steps = np.arange(len(records))
    tolerance = (
        {"translation_um": stop["translation_um"], "rotation_deg": stop["rotation_deg"]} if stop else None
    )

    ax = fig.add_subplot(2, 4, 1)
    estimated = -np.array([r.error for r in records], float)  # current - goal, like the true error
    pose_error_axes(ax, steps, estimated, dofs, tolerance, pushes=pushes)
    ax.set_title("estimated pose error, current - goal (what the stop condition sees)", fontsize=9)

    ax = fig.add_subplot(2, 4, 2)
    truth = [r.truth_error for r in records]
    if all(t is not None for t in truth):
        paper = paper_final_error(entry)
        pose_error_axes(ax, steps, np.array(truth, float), dofs, tolerance, paper, pushes, segment_ends)
        ax.set_title("true pose error, pose - goal", fontsize=9)
    else:  # a real rig
        ax.text(0.5, 0.5, "no ground truth on hardware:\nsee the estimated error", ha="center", va="center")
        ax.set_axis_off()

    ax = fig.add_subplot(2, 4, 3)
    fe = np.array([r.feature_error for r in records], float) if records[0].feature_error else None
    if fe is not None and fe.ndim == 2:
        for j in range(fe.shape[1]):
            if np.any(fe[:, j]):
                ax.plot(
                    steps, fe[:, j], marker=".", label=FEATURE_NAMES[j], color=_COLOURS[j % len(_COLOURS)]
                )
        ax.set_title("feature errors s - s* (px, rad)", fontsize=9)
        ax.set_yscale("symlog", linthresh=0.1)
        _pushes(ax, pushes)
        _integer_steps(ax)
        ax.grid(alpha=0.3)
        _legend_below(ax, ncol=6)
    else:
        moved = np.array([r.command for r in records], float)
        pose_error_axes(ax, steps, moved, dofs, None, pushes=pushes)
        ax.set_title("commanded relative moves", fontsize=9)

    ax = fig.add_subplot(2, 4, 4, projection="3d")
    poses = np.array([r.truth if r.truth is not None else r.position for r in records], float)
    ax.plot(poses[:, 0], poses[:, 1], poses[:, 2], marker="o", ms=3)
    ax.scatter(*poses[0, :3], color="g", label="start")
    goal = entry.get("goal") or list(EXPERIMENTS[entry["name"]].goal)
    ax.scatter(*goal[:3], color="r", marker="*", s=80, label="goal")
    ax.set_xlabel("tx (mm)")
    ax.set_ylabel("ty (mm)")
    ax.set_zlabel("tz (mm)")
    ax.set_title(
        "robot trajectory" + (" (true pose)" if records[0].truth is not None else " (POS?)"), fontsize=9
    )
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, 1.0))

    s = np.array([r.features for r in records], float)
    views = (
        ("microscope 1: end face 1 (x1, y1)", 0, 1),
        ("microscope 2: end-edge centre (x0, y0)", 14, 15),
        ("microscope 3: end face 2 (x2, y2)", 5, 6),
    )
    for k, (name, ix, iy) in enumerate(views):
        ax = fig.add_subplot(2, 4, 5 + k)
        ax.plot(s[:, ix], s[:, iy], marker=".", color=_COLOURS[k])
        ax.scatter(s[0, ix], s[0, iy], color="g", zorder=3, label="start")
        ax.scatter(s[-1, ix], s[-1, iy], color="r", marker="*", s=80, zorder=3, label="end")
        ax.invert_yaxis()  # image y grows down
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("x (px)")
        ax.set_ylabel("y (px)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax = fig.add_subplot(2, 4, 8)
    if fe is not None and fe.ndim == 2:
        moved = np.array([r.command for r in records], float)
        pose_error_axes(ax, steps, moved, dofs, None, pushes=pushes)
        ax.set_title("commanded relative moves", fontsize=9)
    else:
        ax.set_axis_off()
    fig.savefig(out, dpi=70)
    plt.close(fig)
    return True


def comparison_figure(run: Path, summary: Mapping[str, Any], out: Path) -> bool:
    """IBVC against PBVC: the true translation error norm per step, 3 and 5 DOF, both gain sets."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True, layout="constrained")
    drawn = False
    for ax, dof in zip(axes, ("3dof", "5dof"), strict=True):
        tolerances = set()
        for entry in summary["experiments"]:
            if entry["name"] not in (f"ibvc-{dof}", f"pbvc-{dof}"):
                continue
            records = _records(run, entry["name"], entry["gains"])
            rows = [r.truth_error[:3] for r in records if r.truth_error is not None]
            if not rows:
                continue
            norm = np.linalg.norm(np.array(rows, float), axis=1) * 1e3
            style = "-" if entry["gains"] == "paper" else "--"
            ax.plot(norm, style, marker="o", label=f"{entry['scheme'].upper()} ({entry['gains']})")
            stop = _stop(run, entry)
            if stop:
                tolerances.add(float(stop["translation_um"]))
            drawn = True
        for k, tol in enumerate(sorted(tolerances)):
            # The stop condition bounds each axis; the norm of three axes at the bound is sqrt(3) x.
            ax.axhline(
                tol, color="k", lw=0.8, ls=("-." if k == 0 else ":"), label=f"stop: {tol:g} um per axis"
            )
        ax.set_title(f"{dof}: |translation error| per step")
        _integer_steps(ax)
        ax.grid(alpha=0.3, which="both")
        if ax.lines:
            ax.set_yscale("log")
            _legend_below(ax, ncol=3)
    axes[0].set_ylabel("um")
    if drawn:
        fig.savefig(out, dpi=80)
    plt.close(fig)
    return drawn


def jacobian_figure(run: Path, out: Path) -> bool:
    found = [(label, run / f"jacobian-{label}.json") for label in ("3dof", "5dof")]
    found = [(label, p) for label, p in found if p.exists()]
    if not found:
        return False
    fig, axes = plt.subplots(1, len(found), figsize=(5.5 * len(found), 4), squeeze=False)
    for ax, (label, path) in zip(axes[0], found, strict=True):
        j = json.loads(path.read_text(encoding="utf-8"))
        sv = np.array(j["singular_values_normalised"], float)
        ax.bar(np.arange(1, len(sv) + 1), sv, color=_COLOURS[0])
        ax.set_yscale("log")
        ax.set_xlabel("index")
        ax.set_ylabel("singular value of W L T")
        ax.set_title(f"{label} Jacobian: cond = {j['cond_normalised']:.3g} ({len(j['selected'])} features)")
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return True


def sweep_figure(run: Path, out: Path) -> bool:
    """The robustness sweep: absolute final error per axis and run, and the iterations, per scheme."""
    from .sweep import GOAL_DEG, GOAL_UM, read_sweep

    rows = [r for r in read_sweep(run) if r["kind"] == "sweep" and r.get("error_taught_um") is not None]
    if not rows:
        return False
    names = sorted({r["name"] for r in rows})
    fig, axes = plt.subplots(1, 3, figsize=(15, 5), layout="constrained")
    for n, name in enumerate(names):
        runs = [r for r in rows if r["name"] == name]
        um = np.abs(np.array([r["error_taught_um"] for r in runs], float))
        deg = np.abs(np.array([r["error_taught_deg"] for r in runs], float))[:, [0, 2]]
        offset = (n - (len(names) - 1) / 2) * 0.3
        for ax, values in ((axes[0], um), (axes[1], deg)):
            for j in range(values.shape[1]):
                x = np.full(len(values), j + offset) + np.linspace(-0.08, 0.08, len(values))
                ax.plot(x, values[:, j], ".", color=_COLOURS[n], label=name if j == 0 else None)
        iterations = [r["iterations"] for r in runs]
        bins = np.arange(0.5, max(iterations) + 1.5)
        axes[2].hist(iterations, bins=bins, alpha=0.6, color=_COLOURS[n], label=name)
    for ax, goal, ticks, unit in (
        (axes[0], GOAL_UM, ["tx", "ty", "tz"], "um"),
        (axes[1], GOAL_DEG, ["rx", "rz"], "deg"),
    ):
        ax.axhline(goal, color="k", lw=0.8, ls="--", label=f"goal {goal:g} {unit}")
        ax.set_xticks(range(len(ticks)), ticks)
        ax.set_ylabel(f"|final error| vs taught pose ({unit})")
        ax.grid(alpha=0.3)
        _legend_below(ax, ncol=3)
    axes[2].set_xlabel("iterations")
    axes[2].set_ylabel("runs")
    axes[2].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[2].yaxis.set_major_locator(MaxNLocator(integer=True))
    _legend_below(axes[2], ncol=2)
    fig.suptitle(f"robustness sweep: {len(rows) // max(len(names), 1)} random start poses per scheme")
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return True


def sweep_factors_figure(run: Path, out: Path) -> bool:
    """The sweep's success rate per factor level, failures per class, and the distributions of the
    final error and (when the rig reports it) of the time to position, per scheme."""
    from .sweep import FAILURE_CLASSES, GOAL_UM, classify, factor_levels, read_sweep, time_to_position

    rows = [r for r in read_sweep(run) if r["kind"] == "sweep"]
    if not rows:
        return False
    names = sorted({r["name"] for r in rows})
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.5))
    levels = [(f, v, cells) for f, by in factor_levels(rows).items() for v, cells in sorted(by.items())]
    width = 0.8 / len(names)
    for n, name in enumerate(names):
        runs = [r for r in rows if r["name"] == name]
        x = np.arange(len(levels)) + (n - (len(names) - 1) / 2) * width
        rates = [100 * c[name][0] / c[name][1] if name in c else np.nan for _, _, c in levels]
        axes[0].bar(x, rates, width, color=_COLOURS[n], label=name)
        counts = [sum(classify(r) == c for r in runs) for c in FAILURE_CLASSES]
        axes[1].bar(np.arange(len(FAILURE_CLASSES)) + (n - (len(names) - 1) / 2) * width, counts, width,
                    color=_COLOURS[n], label=name)  # fmt: skip
        errors = [max(abs(v) for v in r["error_taught_um"]) for r in runs if r.get("converged")]
        if errors:
            axes[2].hist(errors, bins=30, alpha=0.6, color=_COLOURS[n], label=name)
        times = [t for t in (time_to_position(r) for r in runs) if t is not None]
        if times:
            axes[3].hist(times, bins=30, alpha=0.6, color=_COLOURS[n], label=name)
    axes[0].set_xticks(
        range(len(levels)), [f"{f}={v:g}" for f, v, _ in levels] or [], rotation=30, ha="right"
    )
    axes[0].set_ylabel("success rate (%)")
    axes[0].set_title("success per factor level" if levels else "no factor varied")
    axes[1].set_xticks(range(len(FAILURE_CLASSES)), FAILURE_CLASSES, rotation=30, ha="right")
    axes[1].set_ylabel("runs")
    axes[1].set_title("failures by class")
    axes[2].axvline(GOAL_UM, color="k", lw=0.8, ls="--", label=f"goal {GOAL_UM:g} um")
    axes[2].set_xlabel("max |final translation error| vs taught pose (um), converged runs")
    axes[2].set_ylabel("runs")
    axes[3].set_xlabel("time to position (s)")
    axes[3].set_ylabel("runs")
    if not any(time_to_position(r) is not None for r in rows):
        axes[3].text(
            0.5, 0.5, "no time_to_position_s in these runs", ha="center", transform=axes[3].transAxes
        )
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.suptitle(f"robustness sweep: {len(rows)} runs")
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return True


def calibration_residuals(
    camera: Any, points: np.ndarray, pixels: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per calibration point (um): its distance from the fitted plane of best focus, and how far the
    homography puts its image from it on the plane."""
    abc = np.asarray(camera.plane, float)
    relative = points - np.asarray(camera.plane_reference, float)
    plane = (relative @ abc - 1.0) / np.linalg.norm(abc)
    on_plane = points - np.outer(plane, abc / np.linalg.norm(abc))
    mapped = camera.to_robot(pixels)
    return plane * 1e3, np.linalg.norm(mapped - on_plane, axis=1) * 1e3


def calibration_figure(run: Path, out: Path) -> bool:
    """Per microscope: the sphere centres at best focus with the fitted plane (and its tilt), and
    each point's residuals."""
    from ..calibration import Calibration

    points_file, calibration_file = run / "calibration-points.json", run / "calibration.json"
    if not (points_file.exists() and calibration_file.exists()):
        return False
    calibration = Calibration.load(calibration_file)
    observed = json.loads(points_file.read_text(encoding="utf-8"))
    fig = plt.figure(figsize=(16, 9), layout="constrained")
    fig.suptitle(
        "clear-plane calibration with the sphere: best-focus sphere centres, fitted planes, residuals"
    )
    for k, name in enumerate(("m1", "m2", "m3")):
        camera = calibration.cameras[name]
        points = np.asarray(observed[name]["points_mm"], float)
        pixels = np.asarray(observed[name]["pixels"], float)
        ax = fig.add_subplot(2, 3, 1 + k, projection="3d")
        ax.scatter(*points.T, color=_COLOURS[k], s=25, label="sphere centre at best focus")
        abc, ref = np.asarray(camera.plane, float), np.asarray(camera.plane_reference, float)
        depth = int(np.argmax(np.abs(abc)))  # solve the plane for its steepest axis
        lateral = [j for j in range(3) if j != depth]
        grid = np.meshgrid(*(np.linspace(points[:, j].min(), points[:, j].max(), 5) for j in lateral))
        surface = [np.zeros_like(grid[0])] * 3
        surface[lateral[0]], surface[lateral[1]] = grid
        rest = sum(abc[j] * (surface[j] - ref[j]) for j in lateral)
        surface[depth] = ref[depth] + (1.0 - rest) / abc[depth]
        ax.plot_surface(*surface, alpha=0.25, color=_COLOURS[k])
        ax.set_xlabel("tx (mm)")
        ax.set_ylabel("ty (mm)")
        ax.set_zlabel("tz (mm)")
        ax.set_title(f"{name}: plane tilt {camera.theta_deg:.3f} deg ({len(points)} points)", fontsize=10)
        ax.legend(fontsize=7, loc="upper left")
        plane, mapped = calibration_residuals(camera, points, pixels)
        ax = fig.add_subplot(2, 3, 4 + k)
        index = np.arange(len(points))
        ax.bar(index - 0.2, plane, width=0.4, label=f"off the plane (rms {camera.plane_rms_mm * 1e3:.2f} um)")
        ax.bar(index + 0.2, mapped, width=0.4, label=f"homography on the plane ({camera.rms_px:.3f} px rms)")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("calibration point")
        ax.set_ylabel("residual (um)")
        ax.set_title(f"{name}: residual per point", fontsize=10)
        ax.grid(alpha=0.3)
        _legend_below(ax, ncol=1)
    fig.savefig(out, dpi=70)
    plt.close(fig)
    return True


def make_figures(run: str | Path, summary: Mapping[str, Any]) -> list[str]:
    """Write the run's figures; returns their paths relative to the run directory."""
    run = Path(run)
    folder = run / "figures"
    folder.mkdir(exist_ok=True)
    made = []
    for entry in summary["experiments"]:
        name = f"figures/{entry['name']}.{entry['gains']}.png"
        if experiment_figure(run, entry, run / name):
            made.append(name)
    if comparison_figure(run, summary, folder / "ibvc-vs-pbvc.png"):
        made.append("figures/ibvc-vs-pbvc.png")
    if jacobian_figure(run, folder / "jacobian.png"):
        made.append("figures/jacobian.png")
    if sweep_figure(run, folder / "sweep.png"):
        made.append("figures/sweep.png")
    if sweep_factors_figure(run, folder / "sweep-factors.png"):
        made.append("figures/sweep-factors.png")
    if calibration_figure(run, folder / "calibration.png"):
        made.append("figures/calibration.png")
    return made
