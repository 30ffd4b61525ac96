"""Sweep throughput (issue 15): runs per minute of the same seeded sweep serially, in 2 local worker
processes and on 1 and 2 local Dask workers, in one run. The sweep is the issue's 1,000 starts on
the scene plant (2,005 runs, ~20 s serially on an idle machine), so that the workers' start-up
(~1 s each: Python, numpy and the package) weighs in it as in a real sweep. The context (calibration,
Jacobian, goals) is learnt once, outside the timing; the timing covers what ``microvis sweep`` does
after it: starting the workers, the runs, and writing each row to ``sweep.jsonl`` with the progress.

Run: python -m pytest benches/bench_sweep.py --benchmark-enable --benchmark-only -s
The long sweeps (1,000 starts x both schemes on the scene plant, 200 starts on the rendered plant,
each within 10 minutes on 2 workers) are marked slow: python -m pytest benches/bench_sweep.py -m slow -s
"""

import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from microvis_rs.experiments.config import load_config
from microvis_rs.experiments.parallel import Progress, execute
from microvis_rs.experiments.rigs import open_experiment_rig
from microvis_rs.experiments.rundir import RunDirectory
from microvis_rs.experiments.runner import Session
from microvis_rs.experiments.sweep import (
    SWEEP_EXPERIMENTS,
    SWEEP_FILE,
    SweepFile,
    build_tasks,
    comparable,
    prepare_context,
    random_starts,
    run_task,
)
from microvis_rs.io.rig import load_rig

SPEED_UP_GOAL = 1.7
DASK_RATES: dict[int, float] = {}  # Dask workers -> runs per minute, this run


@pytest.fixture(scope="module")
def sweep(tmp_path_factory, request):
    """(context, tasks) of a scene-plant sweep: 1,000 starts (2,005 runs) when measuring, 3 to smoke-test."""
    poses = 1000 if request.config.getoption("benchmark_enable") else 3
    spec, config = load_rig(None), load_config(None, quick=True)
    rig = open_experiment_rig(spec, "scene", seed=config.run.seed)
    run = RunDirectory(tmp_path_factory.mktemp("bench"), {"command": "bench"})
    try:
        session = Session(rig, run, config, True)
        session.calibrate()
        for name in SWEEP_EXPERIMENTS:
            if name.startswith("ibvc"):
                session.explore(config.experiments[name])
        context = prepare_context(session, spec, calibrated=True)
        starts = random_starts(rig.scene, poses, 0, rig.rig.workspace)
    finally:
        rig.close()
        run.finish(status="finished")
    return context, build_tasks(starts, {}, config)


def _rows(context, tasks, **where):
    """The sweep's rows as ``microvis sweep`` collects them: each written to ``sweep.jsonl`` as it
    arrives, the progress counted (plain lines: not a terminal)."""
    rows = []
    with tempfile.TemporaryDirectory() as directory:
        file, bar = SweepFile(Path(directory) / SWEEP_FILE), Progress(len(tasks), stream=io.StringIO())
        try:
            for _, row, _ in execute(run_task, context, tasks, **where):
                file.append(row)
                bar.update(row["success"])
                rows.append(row)
        finally:
            file.close()
    return sorted(rows, key=lambda r: r["index"])


def _rate(tasks, seconds):
    return 60 * len(tasks) / seconds


def test_throughput_serial_against_two_workers(benchmark, sweep):
    context, tasks = sweep
    t0 = time.perf_counter()
    serial = _rows(context, tasks, workers=1)
    serial_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    parallel = benchmark.pedantic(_rows, args=(context, tasks), kwargs={"workers": 2}, rounds=1, iterations=1)
    parallel_s = time.perf_counter() - t0
    assert [comparable(r) for r in parallel] == [comparable(r) for r in serial]
    speed_up = serial_s / parallel_s
    print(
        f"\n{len(tasks)} runs: serial {_rate(tasks, serial_s):.0f} runs/min, --workers 2 "
        f"{_rate(tasks, parallel_s):.0f} runs/min, x{speed_up:.2f} (load {os.getloadavg()[0]:.1f})"
    )
    if not benchmark.disabled:
        assert speed_up >= SPEED_UP_GOAL


@pytest.mark.parametrize("workers", [1, 2])
def test_throughput_on_local_dask_workers(benchmark, sweep, workers):
    distributed = pytest.importorskip("distributed")
    context, tasks = sweep
    with distributed.LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        t0 = time.perf_counter()
        benchmark.pedantic(
            _rows,
            args=(context, tasks),
            kwargs={"scheduler": cluster.scheduler_address},
            rounds=1,
            iterations=1,
        )
        seconds = time.perf_counter() - t0
    DASK_RATES[workers] = _rate(tasks, seconds)
    scaling = f", x{DASK_RATES[2] / DASK_RATES[1]:.2f} of 1 worker" if len(DASK_RATES) == 2 else ""
    print(
        f"\n{len(tasks)} runs on {workers} Dask worker(s): {DASK_RATES[workers]:.0f} runs/min{scaling} "
        f"(load {os.getloadavg()[0]:.1f})"
    )


def _cli_sweep(tmp_path, *args):
    out = tmp_path / "sweep"
    t0 = time.perf_counter()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "microvis_rs.cli",
            "sweep",
            "--quick",
            "--workers",
            "2",
            "--out",
            str(out),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    seconds = time.perf_counter() - t0
    print(f"\nmicrovis sweep {' '.join(args)}: exit {done.returncode}, {seconds:.0f} s wall")
    print("\n".join(line for line in done.stderr.splitlines() if " within the goal" in line))
    assert done.returncode in (0, 1), done.stderr
    print(json.loads((out / "run.json").read_text())["sweep"]["throughput"])
    report = (out / "report.md").read_text()
    failures = report[report.index("Failures by class") : report.index("Sensitivity")]
    print(
        "\n".join(line for line in failures.splitlines() if line.startswith("| ") and "| 0 | 0 |" not in line)
    )
    return seconds


@pytest.mark.slow
def test_a_thousand_starts_on_the_scene_plant_within_ten_minutes(tmp_path):
    assert _cli_sweep(tmp_path, "--plant", "scene", "--poses", "1000") <= 600


@pytest.mark.slow
def test_two_hundred_starts_on_the_rendered_plant_within_ten_minutes(tmp_path):
    assert _cli_sweep(tmp_path, "--plant", "rendered", "--poses", "200") <= 600
