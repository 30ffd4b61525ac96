"""Time to position: the demo's look-then-move experiments on the realistic simulated rig.

The in-process rendered rig (the emulated M-810 + C-887 with its realistic motion, settling and
command latency; three cameras at the GRAS-50S5M-C's 15 fps with a 10 ms exposure) on a
VirtualClock: the figures are rig seconds, as on the wall clock (tests/test_rig_clock.py), while
the run itself takes only the computing time. Per experiment and gain set: ``time_to_position_s``
(first frame to the frame that met the stop condition, summed over the disturbance experiments'
segments) and its breakdown, in the benchmark's ``extra_info`` and printed as a Markdown table
(``-s``). This is the baseline the continuous servo has to beat. The benchmark's own timing is the
wall time of the whole run (calibration, explorations and the twelve runs), one round.

Run: python -m pytest benches/bench_time_to_position.py --benchmark-enable --benchmark-only -s

``test_time_to_position_continuous_against_step`` (issue 13): in one run, over seeded start poses
(the sweep's box inside the depth of field; 20 with --benchmark-enable, 2 without), 5 DOF, each
scheme (IBVC and PBVC): step mode with the paper's and the
tuned gains on the VirtualClock, continuous mode (tuned gains) on the wall clock, each start's
physical limit (the emulator's analytic profile: ``MotionModel.move_duration`` +
``settle_duration`` for that start error at VLS, plus two frame periods), median and worst.
Both modes see the same cameras: 0.5 ms exposure (``[run] continuous_exposure_us``; at 10 ms the
motion blur of the moving part is rendered too slowly for continuous mode), the default scene.
Asserted with --benchmark-enable (goals of issue 13): the continuous median of time / physical
limit <= 1.5, and continuous median <= 0.5 x the tuned step median where that is not below the
physical limit's median (tuned step mode came within 1.8-2.3x of the limit: half of it is below
the motion's own time, which no servo can beat; the bench then prints and records it).
Run: python -m pytest benches/bench_time_to_position.py -k continuous --benchmark-enable --benchmark-only -s
"""

from dataclasses import replace

import numpy as np
import pytest
from microvis_rs.clock import WALL_CLOCK, VirtualClock
from microvis_rs.experiments.config import load_config
from microvis_rs.experiments.paper_experiments import EXPERIMENTS
from microvis_rs.experiments.rigs import open_experiment_rig
from microvis_rs.experiments.rundir import RunDirectory
from microvis_rs.experiments.runner import GAIN_SETS, Session, run_experiments
from microvis_rs.experiments.sweep import random_starts
from microvis_rs.io import load_rig
from microvis_rs.servo.log import TIME_PARTS
from microvis_rs.simulation.cameras import GRAS_50S5M_FPS
from microvis_rs.simulation.hexapod_emulator import HexapodConfig
from microvis_rs.simulation.hexapod_emulator.motion import MotionModel

STARTS_TIMED, STARTS_SMOKE, START_SEED = 20, 2, 13
CONTINUOUS_VS_STEP_GOAL, PHYSICAL_LIMIT_GOAL = 0.5, 1.5
# The in-process renderer shares the 2 cores with the loop: on a loaded machine a frame triple can
# take seconds, so the frame watchdog waits 3 s here (45 periods of 1/15 s).
WATCHDOG_PERIODS = 45


def _run_demo(out, quick):
    config = load_config(None, quick=quick)
    names = [n for n in EXPERIMENTS if n in config.enabled]
    rig = open_experiment_rig(load_rig(None), "rendered", seed=config.run.seed, clock=VirtualClock())
    try:
        run = RunDirectory(
            out, {"command": "bench", "plant": "rendered", "quick": quick, "experiments": names}
        )
        session = Session(rig, run, config, quick)
        try:
            session.calibrate()
            return run_experiments(session, names, report=lambda message: None)
        finally:
            run.finish(status="finished")
    finally:
        rig.close()


@pytest.mark.slow  # the full demo: minutes of compute
@pytest.mark.parametrize("quick", [False], ids=["full"])
def test_time_to_position_look_then_move(benchmark, tmp_path, quick):
    records = benchmark.pedantic(_run_demo, args=(tmp_path / "run", quick), rounds=1, iterations=1)
    lines = [
        "| experiment | gains | iterations | time to position (s) | "
        + " | ".join(p[:-2] for p in TIME_PARTS)
        + " |",
        "|---|---|---|---|" + "---|" * len(TIME_PARTS),
    ]
    for r in records:
        key = f"{r['name']}.{r['gains']}"
        benchmark.extra_info[key] = {
            "time_to_position_s": r["time_to_position_s"],
            **(r["time_breakdown"] or {}),
        }
        parts = r["time_breakdown"] or {}
        cells = " | ".join(f"{parts[p]:.2f}" if p in parts else "-" for p in TIME_PARTS)
        seconds = "-" if r["time_to_position_s"] is None else f"{r['time_to_position_s']:.2f}"
        lines.append(f"| {r['name']} | {r['gains']} | {r['iterations']} | {seconds} | {cells} |")
    print("\n" + "\n".join(lines))
    assert all(r["converged"] for r in records), [r["name"] for r in records if not r["converged"]]
    assert all(r["clock"] == "virtual" and r["time_to_position_s"] > 0 for r in records)


def physical_limit_s(start, goal, config=None):
    """The least time to position for this start error: the profile at VLS and its settling into
    ``ONT?`` (the emulator's analytic motion model), plus two frame periods (one frame to see the
    error, one to verify the pose at standstill)."""
    model = MotionModel(config or HexapodConfig())
    return model.move_duration(start, goal) + model.settle_duration(start, goal) + 2 / GRAS_50S5M_FPS


def _sessions(out, exposure_us):
    config = load_config(None)
    spec = load_rig(None)
    sessions = {}
    for mode, clock in (("step", VirtualClock()), ("continuous", WALL_CLOCK)):
        rig = open_experiment_rig(
            spec, "rendered", seed=config.run.seed, clock=clock, exposure_us=exposure_us
        )
        rig.views = None  # no view images per run
        run = RunDirectory(out / mode, {"command": "bench", "plant": "rendered", "mode": mode})
        settings = replace(config.run, mode=mode, watchdog_periods=WATCHDOG_PERIODS)
        sessions[mode] = Session(rig, run, replace(config, run=settings), False)
    return sessions


def _compare(out, starts_n):
    config = load_config(None)
    sessions = _sessions(out, config.run.continuous_exposure_us)
    step, continuous = sessions["step"], sessions["continuous"]
    rows = []
    try:
        schemes = ("ibvc", "pbvc")
        continuous.calibration = step.calibrate()
        starts = random_starts(step.rig.scene, starts_n, START_SEED)
        for scheme in schemes:
            base = EXPERIMENTS[f"{scheme}-5dof"]
            for k, start in enumerate(starts):
                ex = replace(base, start=tuple(float(v) for v in start))
                row = {"scheme": scheme, "start": k, "limit_s": physical_limit_s(ex.start, ex.goal)}
                for which in GAIN_SETS:
                    row[f"step_{which}"] = step.servo(ex, which)
                continuous.models.update(step.models)  # the Jacobian explored on the step rig
                row["continuous"] = continuous.servo(ex, "tuned")
                rows.append(row)
    finally:
        for session in sessions.values():
            session.run.finish(status="finished")
            session.rig.close()
    return rows


def _stats(values):
    return float(np.median(values)), float(np.max(values))


@pytest.mark.slow  # 20 starts x 3 runs on the rendered rig, the continuous ones in real time: minutes
def test_time_to_position_continuous_against_step(benchmark, tmp_path, request):
    enabled = bool(request.config.getoption("benchmark_enable"))
    starts = STARTS_TIMED if enabled else STARTS_SMOKE
    rows = benchmark.pedantic(_compare, args=(tmp_path / "run", starts), rounds=1, iterations=1)
    runs = ("step_paper", "step_tuned", "continuous")
    failed = [
        (r["scheme"], r["start"], k, r[k]["reason"]) for r in rows for k in runs if not r[k]["converged"]
    ]
    lines = [
        "| scheme | mode (gains) | converged | time to position median / worst (s) | "
        "/ physical limit median / worst | true error max (um; deg) |",
        "|---|---|---|---|---|---|",
    ]
    summary = {}
    for scheme in sorted({r["scheme"] for r in rows}):
        mine = [r for r in rows if r["scheme"] == scheme]
        limit = [r["limit_s"] for r in mine]
        summary[f"{scheme}.physical_limit"] = dict(zip(("median_s", "worst_s"), _stats(limit), strict=True))
        lines.append(
            f"| {scheme} | physical limit | - | {_stats(limit)[0]:.2f} / {_stats(limit)[1]:.2f} | 1 | - |"
        )
        for key in runs:
            done = [r for r in mine if r[key]["converged"]]
            seconds = [r[key]["time_to_position_s"] for r in done]
            ratios = [r[key]["time_to_position_s"] / r["limit_s"] for r in done]
            um = max((abs(v) for r in done for v in r[key]["final_error_taught_um"]), default=float("nan"))
            deg = max((abs(v) for r in done for v in r[key]["final_error_taught_deg"]), default=float("nan"))
            if not done:
                lines.append(f"| {scheme} | {key} | 0/{len(mine)} | - | - | - |")
                continue
            (t50, tmax), (q50, qmax) = _stats(seconds), _stats(ratios)
            summary[f"{scheme}.{key}"] = {
                "converged": len(done),
                "median_s": t50,
                "worst_s": tmax,
                "limit_ratio_median": q50,
                "limit_ratio_worst": qmax,
            }
            lines.append(
                f"| {scheme} | {key} | {len(done)}/{len(mine)} | {t50:.2f} / {tmax:.2f} "
                f"| {q50:.2f} / {qmax:.2f} | {um:.2f}; {deg:.4f} |"
            )
    benchmark.extra_info.update(summary)
    print("\n" + "\n".join(lines))
    assert not failed, failed
    if enabled:
        unreachable = []
        for scheme in sorted({r["scheme"] for r in rows}):
            cont, step = summary[f"{scheme}.continuous"], summary[f"{scheme}.step_tuned"]
            limit = summary[f"{scheme}.physical_limit"]["median_s"]
            assert cont["limit_ratio_median"] <= PHYSICAL_LIMIT_GOAL, (scheme, cont)
            half_step = CONTINUOUS_VS_STEP_GOAL * step["median_s"]
            if half_step >= limit:
                assert cont["median_s"] <= half_step, (scheme, cont, step)
            else:  # no servo reaches it: tuned step mode is already within 2x of the motion itself
                unreachable.append(
                    f"{scheme}: half the tuned step median {half_step:.2f} s < limit {limit:.2f} s"
                )
        benchmark.extra_info["continuous_vs_step_goal_unreachable"] = unreachable
        if unreachable:
            print(
                "continuous <= 0.5 x tuned step: below the physical limit, not reachable: "
                + "; ".join(unreachable)
            )
