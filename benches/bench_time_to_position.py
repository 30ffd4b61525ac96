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
"""

import pytest
from microvis_rs.clock import VirtualClock
from microvis_rs.experiments.config import load_config
from microvis_rs.experiments.paper_experiments import EXPERIMENTS
from microvis_rs.experiments.rigs import open_experiment_rig
from microvis_rs.experiments.rundir import RunDirectory
from microvis_rs.experiments.runner import Session, run_experiments
from microvis_rs.io import load_rig
from microvis_rs.servo.log import TIME_PARTS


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
