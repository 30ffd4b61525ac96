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

from ..servo.log import StepRecord
from .report import _segments

_COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _records(run: Path, name: str, gains: str) -> list[StepRecord]:
    return [r for h in _segments(run, name, gains) for r in h.records]


def _scaled_truth(records: list[StepRecord], dofs: list[str]) -> tuple[np.ndarray, list[str]]:
    rows = [r.truth_error for r in records if r.truth_error is not None]
    if not rows:
        return np.empty((0, len(dofs))), []
    err = np.array(rows, float)
    scale = np.array([1.0 if d.startswith("r") else 1e3 for d in dofs])
    labels = [f"{d} ({'deg' if d.startswith('r') else 'um'})" for d in dofs]
    return err * scale, labels


def experiment_figure(run: Path, entry: Mapping[str, Any], out: Path) -> bool:
    records = _records(run, entry["name"], entry["gains"])
    if not records:
        return False
    dofs = list(entry["dofs"])
    fig = plt.figure(figsize=(15, 8.5))
    fig.suptitle(
        f"{entry['name']} ({entry['gains']} gains): "
        + ("converged" if entry["converged"] else f"not converged ({entry.get('reason')})")
        + f", {entry['steps']} moves, {entry.get('iterations')} iterations"
    )
    steps = np.arange(len(records))

    ax = fig.add_subplot(2, 3, 1)
    if entry["scheme"] == "ibvc" and records[0].feature_error:
        fe = np.array([r.feature_error for r in records], float)
        from ..servo.model import FEATURE_NAMES

        for j in range(fe.shape[1]):
            if np.any(fe[:, j]):
                ax.plot(steps, fe[:, j], marker=".", label=FEATURE_NAMES[j])
        ax.set_title("feature errors s - s* (px, rad)")
        ax.set_yscale("symlog", linthresh=0.1)
    else:
        est = np.array([r.error for r in records], float)
        scale = np.array([1.0 if d.startswith("r") else 1e3 for d in dofs])
        for j, d in enumerate(dofs):
            ax.plot(steps, est[:, j] * scale[j], marker=".", label=d)
        ax.set_title("reconstructed pose error goal - current (um, deg)")
    ax.set_xlabel("step")
    ax.legend(fontsize=6, ncol=2)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(2, 3, 2)
    err, labels = _scaled_truth(records, dofs)
    for j, label in enumerate(labels):
        ax.plot(np.arange(len(err)), err[:, j], marker="o", label=label)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("step")
    if labels:
        ax.set_title("true pose error (pose - goal)")
        ax.set_yscale("symlog", linthresh=10.0)
        ax.legend(fontsize=7)
    else:  # a real rig: no ground truth
        ax.set_title("true pose error: not known on hardware")
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(2, 3, 3, projection="3d")
    poses = np.array([r.truth if r.truth is not None else r.position for r in records], float)
    ax.plot(poses[:, 0], poses[:, 1], poses[:, 2], marker="o", ms=3)
    ax.scatter(*poses[0, :3], color="g", label="start")
    goal = entry.get("goal") or [np.nan] * 3
    ax.scatter(*goal[:3], color="r", marker="*", s=80, label="goal")
    ax.set_xlabel("tx (mm)")
    ax.set_ylabel("ty (mm)")
    ax.set_zlabel("tz (mm)")
    ax.set_title("robot trajectory")
    ax.legend(fontsize=7)

    s = np.array([r.features for r in records], float)
    views = (
        ("microscope 1: end face 1 (x1, y1)", 0, 1),
        ("microscope 2: end-edge centre (x0, y0)", 14, 15),
        ("microscope 3: end face 2 (x2, y2)", 5, 6),
    )
    for k, (title, ix, iy) in enumerate(views):
        ax = fig.add_subplot(2, 3, 4 + k)
        ax.plot(s[:, ix], s[:, iy], marker=".", color=_COLOURS[k])
        ax.scatter(s[0, ix], s[0, iy], color="g", zorder=3)
        ax.scatter(s[-1, ix], s[-1, iy], color="r", marker="*", s=80, zorder=3)
        ax.invert_yaxis()  # image y grows down
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (px)")
        ax.set_ylabel("y (px)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return True


def comparison_figure(run: Path, summary: Mapping[str, Any], out: Path) -> bool:
    """IBVC against PBVC: the true translation error norm per step, 3 and 5 DOF, both gain sets."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    drawn = False
    for ax, dof in zip(axes, ("3dof", "5dof"), strict=True):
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
            drawn = True
        ax.set_title(f"{dof}: |translation error| per step")
        ax.set_xlabel("step")
        ax.grid(alpha=0.3, which="both")
        if ax.lines:
            ax.set_yscale("log")
            ax.legend(fontsize=8)
    axes[0].set_ylabel("um")
    fig.tight_layout()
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
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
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
        ax.legend(fontsize=8)
    axes[2].set_xlabel("iterations")
    axes[2].set_ylabel("runs")
    axes[2].legend(fontsize=8)
    fig.suptitle(f"robustness sweep: {len(rows) // max(len(names), 1)} random start poses per scheme")
    fig.tight_layout()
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
    return made
