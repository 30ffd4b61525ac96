"""What sub-micrometre positioning costs: ``time_to_position_s`` at the precision goal (``[run]
precision = true``: the PI loop to the 10 um hand-over, then the final approach of
servo/approach.py to the budget's floor) against the tuned runs' 3 um goal (the 2.5 um / 0.004 deg
stop), both 5-DOF schemes from the same starts (the first of the sweep's random starts).

The in-process rendered rig (the emulated M-810 + C-887 with its realistic motion, settling and
command latency; cameras at 15 fps, 10 ms exposure) on a VirtualClock: rig seconds, not the wall
time of the simulation. The 3 um runs are the careful user's baseline, measured in the same run.
Per scheme and stop: median / 95th percentile / max of ``time_to_position_s`` and of the
iterations, in the benchmark's ``extra_info`` and printed as a Markdown table (``-s``).

Run: python -m pytest benches/bench_precision.py -m slow --benchmark-enable --benchmark-only -s
"""

from dataclasses import replace

import numpy as np
import pytest
from microvis_rs.clock import VirtualClock
from microvis_rs.experiments.config import load_config
from microvis_rs.experiments.precision import PRECISION_SWEEP_EXPERIMENTS, meets_goal, precision_sweep
from microvis_rs.experiments.rigs import open_experiment_rig
from microvis_rs.experiments.rundir import RunDirectory
from microvis_rs.experiments.runner import Session
from microvis_rs.experiments.sweep import random_starts
from microvis_rs.io import load_rig

STARTS = 10


def _three_micrometre_runs(session, starts):
    """The tuned runs' 3 um goal from ``starts``: one row per run, as :func:`precision_sweep`'s."""
    rows = []
    for name in PRECISION_SWEEP_EXPERIMENTS:
        ex = session.config.experiments[name]
        scheme, gains = session.scheme(ex), session.gains(ex, "tuned")
        for start in starts:
            session.rig.move_to(start.tolist())
            result = scheme.run(
                session.rig.rig,
                gains,
                session.config.run.tuned_stop,
                settings=session.settings,
                goal_pose=ex.goal,
            )
            rows.append(
                {
                    "name": name,
                    "status": result.status,
                    "iterations": result.iterations,
                    "time_to_position_s": result.time_to_position_s,
                }
            )
    return rows


def _run(out):
    config = load_config(None)
    config = replace(config, run=replace(config.run, precision=True))
    rig = open_experiment_rig(load_rig(None), "rendered", seed=config.run.seed, clock=VirtualClock())
    try:
        run = RunDirectory(out, {"command": "bench", "plant": "rendered", "precision": True})
        session = Session(rig, run, config, quick=False)
        try:
            session.calibrate()
            starts = random_starts(rig.scene, STARTS, config.run.seed, getattr(rig.rig, "workspace", None))
            return _three_micrometre_runs(session, starts), precision_sweep(session, STARTS, config.run.seed)
        finally:
            run.finish(status="finished")
    finally:
        rig.close()


def _figures(values):
    return [round(float(v), 3) for v in np.percentile(values, [50, 95, 100])]


@pytest.mark.slow  # 40 rendered runs: a few minutes of compute
def test_time_to_position_at_the_precision_goal_against_the_3um_stop(benchmark, tmp_path):
    coarse, precise = benchmark.pedantic(_run, args=(tmp_path / "run",), rounds=1, iterations=1)
    lines = [
        "| scheme | stop | converged | time to position (s), median / 95th / max | iterations |",
        "|---|---|---|---|---|",
    ]
    for name in PRECISION_SWEEP_EXPERIMENTS:
        for stop, rows in (("3 um (tuned)", coarse), ("precision", precise)):
            done = [r for r in rows if r["name"] == name]
            times = [r["time_to_position_s"] for r in done if r["time_to_position_s"] is not None]
            figures = {
                "converged": sum(r["status"] == "converged" for r in done),
                "runs": len(done),
                "time_to_position_s": _figures(times) if times else None,
                "iterations": _figures([r["iterations"] for r in done]),
            }
            benchmark.extra_info[f"{name}.{stop}"] = figures
            seconds = " / ".join(f"{v:.2f}" for v in figures["time_to_position_s"] or [])
            its = " / ".join(f"{v:g}" for v in figures["iterations"])
            lines.append(f"| {name} | {stop} | {figures['converged']}/{len(done)} | {seconds} | {its} |")
    print("\n" + "\n".join(lines))
    assert all(r["status"] == "converged" for r in coarse)
    assert sum(meets_goal(r) for r in precise) >= 0.95 * len(precise)
    # Every converged run is timed on the rig clock, the approach included (servo/approach.py).
    assert all(r["time_to_position_s"] > 0 for r in coarse + precise if r["status"] == "converged")
