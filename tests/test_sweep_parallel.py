"""The sweep at scale (``microvis sweep --workers/--scheduler/--vary/--resume``) on the scene plant:
identical rows serially, with 2 worker processes and on a Dask cluster; factor grids and failure
classes in the report; an interrupted sweep resumed; a worker killed mid-sweep."""

import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

import psutil
import pytest
from microvis_rs.cli import main
from microvis_rs.experiments.config import load_config
from microvis_rs.experiments.parallel import ClusterUnavailable, Progress, check_cluster, chunk_size, execute
from microvis_rs.experiments.rundir import read_json_lines
from microvis_rs.experiments.sweep import (
    FAILURE_CLASSES,
    SweepContext,
    SweepTask,
    classify,
    comparable,
    config_grid,
    factor_levels,
    parse_vary,
    read_sweep,
    run_task,
)
from microvis_rs.io.rig import load_rig

CLI = [sys.executable, "-m", "microvis_rs.cli", "sweep", "--plant", "scene", "--quick"]
GRID = ["--vary", "noise=1,8", "--vary", "calibration_scale=0.9,1.2"]
POSES = 3  # x (2 noise levels for IBVC, 4 noise x calibration levels for PBVC) + 5 sensitivity runs
RUNS = POSES * 2 + POSES * 4 + 5


def _sweep(out, *args, timeout=120):
    return subprocess.run([*CLI, "--out", str(out), *args], capture_output=True, text=True, timeout=timeout)


def _section(out):
    report = (out / "report.md").read_text()
    return report[report.index("## Robustness sweep") : report.index("## Figures")]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "sweep"
    done = _sweep(out, "--poses", str(POSES), "--workers", "1", *GRID)
    assert done.returncode == 1, done.stderr  # some runs fail at noise x8 and calibration x1.2
    return out


def test_two_workers_give_the_serial_rows_and_report(serial, tmp_path):
    out = tmp_path / "two"
    done = _sweep(out, "--poses", str(POSES), "--workers", "2", *GRID)
    assert done.returncode == 1, done.stderr
    assert "on 2 worker process(es)" in done.stderr
    rows = read_sweep(out)
    assert len(rows) == RUNS
    assert [comparable(r) for r in rows] == [comparable(r) for r in read_sweep(serial)]
    assert _section(out) == _section(serial)


def test_report_rebuilds_a_completed_sweep_and_exits_0_though_runs_failed(serial, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(serial, out)
    before = _section(out)
    (out / "report.md").unlink()
    assert main(["report", str(out)]) == 0  # failed runs are the sweep's data
    assert _section(out) == before
    assert "did not complete" not in capsys.readouterr().err


def test_two_workers_give_the_serial_rows_on_the_rendered_plant(tmp_path):
    """The rendered rig's virtual clock lets no measured compute time into a sweep's results: the
    learnt models and every row are the same in one process and on two workers."""
    rendered = [sys.executable, "-m", "microvis_rs.cli", "sweep", "--quick", "--poses", "1"]
    rows = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        done = subprocess.run(
            [*rendered, "--workers", str(workers), "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr
        rows[workers] = [comparable(r) for r in read_sweep(out)]
    assert len(rows[1]) == 2 + 5
    assert rows[2] == rows[1]
    assert _section(tmp_path / "w2") == _section(tmp_path / "w1")


@dataclass(frozen=True)
class _Task:
    index: int


def _dies_on(context, task):
    """A run that kills its worker: once for the tasks in ``context["once"]``, always for those in
    ``context["always"]``."""
    marker = context["dir"] / str(task.index)
    if task.index in context["always"] or (task.index in context["once"] and not marker.exists()):
        marker.touch()
        os._exit(1)
    return {"index": task.index, "pid": os.getpid()}


def test_a_dying_run_is_retried_once_and_counted_once_and_workers_are_reused(tmp_path):
    tasks = [_Task(i) for i in range(60)]
    context = {"dir": tmp_path, "once": {5, 33}, "always": {20}}
    outcomes = list(execute(_dies_on, context, tasks, workers=2))
    assert sorted(t.index for t, _, _ in outcomes) == list(range(60)), "each run once"
    by_index = {t.index: (outcome, attempts) for t, outcome, attempts in outcomes}
    assert isinstance(by_index[20][0], ChildProcessError) and by_index[20][1] == 2
    assert {i for i, (_, attempts) in by_index.items() if attempts == 2} == {5, 20, 33}
    rows = [o for o, _ in by_index.values() if isinstance(o, dict)]
    assert all(r["index"] == i for i, (r, _) in by_index.items() if isinstance(r, dict))
    # two workers for the sweep, plus one started for each of the 4 that died
    assert len({r["pid"] for r in rows}) <= 2 + 4


def _revive(marker, how):
    """Unpickled in each worker as it starts: the first worker to start is killed by a signal
    (``how="killed"``), or every worker fails by itself (``how="fails"``)."""
    if how == "fails":
        raise RuntimeError("cannot start")
    if not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return {"dir": marker.parent, "once": set(), "always": set()}


class _StartingContext:
    def __init__(self, marker, how):
        self.marker, self.how = marker, how

    def __reduce__(self):
        return _revive, (self.marker, self.how)


def test_a_worker_killed_while_starting_is_replaced_and_one_that_cannot_start_is_an_error(tmp_path):
    tasks = [_Task(i) for i in range(8)]
    killed = _StartingContext(tmp_path / "killed", "killed")
    outcomes = list(execute(_dies_on, killed, tasks, workers=2))
    assert sorted(t.index for t, _, _ in outcomes) == list(range(8)) and (tmp_path / "killed").exists()
    assert all(isinstance(o, dict) and attempts == 1 for _, o, attempts in outcomes), "no run charged"
    with pytest.raises(RuntimeError, match=r"a sweep worker failed to start \(exit code 1\)"):
        list(execute(_dies_on, _StartingContext(tmp_path / "fails", "fails"), tasks, workers=2))


class _DyingContext(dict):
    def digest(self):
        return "dying"


def test_a_dask_chunk_whose_worker_died_has_each_run_retried_once_alone(tmp_path):
    """Dask told to give up on a task at its first dead worker: the chunks that were on it (the
    dying run's and any queued there) are run again run by run, each once, nothing lost."""
    distributed = pytest.importorskip("distributed")
    import dask

    tasks = [_Task(i) for i in range(12)]
    context = _DyingContext(dir=tmp_path, once={2}, always=set())
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
    ):
        outcomes = list(execute(_dies_on, context, tasks, scheduler=cluster.scheduler_address))
    assert sorted(t.index for t, _, _ in outcomes) == list(range(12)), "each run once"
    assert all(isinstance(o, dict) and o["index"] == t.index for t, o, _ in outcomes), "nothing lost"
    retried = {t.index for t, _, attempts in outcomes if attempts == 2}
    assert 2 in retried and 3 in retried, "the dying run's chunk (2, 3), run again run by run"


def test_chunks_shrink_towards_the_end_of_the_sweep():
    assert [chunk_size(n, 2) for n in (1000, 100, 24, 8, 3, 1)] == [16, 13, 3, 1, 1, 1]


def test_a_dask_cluster_gives_the_serial_rows_and_report(serial, tmp_path):
    distributed = pytest.importorskip("distributed")  # the optional [cluster] extra (in [test])
    out = tmp_path / "dask"
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        args = ["--plant", "scene", "--quick", "--poses", str(POSES), *GRID, "--out", str(out)]
        assert main(["sweep", *args, "--scheduler", cluster.scheduler_address]) == 1
    rows = read_sweep(out)
    assert [comparable(r) for r in rows] == [comparable(r) for r in read_sweep(serial)]
    assert _section(out) == _section(serial)


def test_factor_levels_and_failure_classes_are_reported(serial):
    rows = read_sweep(serial)
    sweep = [r for r in rows if r["kind"] == "sweep"]
    assert {r["scheme"]: sorted(r["factors"]) for r in sweep} == {
        "ibvc": ["noise"],
        "pbvc": ["calibration_scale", "noise"],
    }
    failed = [r for r in sweep if not r["success"]]
    assert failed and all(r["failure"] in FAILURE_CLASSES and r["failure"] == classify(r) for r in failed)
    assert all(r["failure"] is None for r in sweep if r["success"])
    section = _section(serial)
    for c in FAILURE_CLASSES:
        counts = [sum(r["failure"] == c for r in sweep if r["name"] == n) for n in ("ibvc-5dof", "pbvc-5dof")]
        assert f"| {c} | {counts[0]} | {counts[1]} |" in section
    levels = factor_levels(rows)
    assert sorted(levels) == ["calibration_scale", "noise"]
    assert levels["noise"][1.0]["ibvc-5dof"][1] == POSES and levels["noise"][8.0]["pbvc-5dof"][1] == 2 * POSES
    for level, cells in levels["noise"].items():
        ok, n = cells["ibvc-5dof"]
        assert ok == sum(
            r["success"] for r in sweep if r["scheme"] == "ibvc" and r["factors"]["noise"] == level
        )
        assert f"| {level:g} | {ok}/{n} ({100 * ok / n:.0f} %) |" in section
    assert "calibration_scale (every calibrated homography's scale, times) | 0.9 | - |" in section
    assert (serial / "figures" / "sweep-factors.png").stat().st_size > 10_000


def test_a_failed_phase_fails_its_runs_as_their_class():
    config = load_config(None, quick=True)
    context = SweepContext(
        load_rig(None),
        "scene",
        0,
        config,
        None,
        {},
        {},
        {},
        failures={"pbvc-5dof": ("calibration-failed", "no")},
    )
    task = SweepTask(0, "sweep", "000", "pbvc-5dof", (0.0,) * 6, (), (0, 0))
    row = run_task(context, task)
    assert (row["success"], row["failure"], row["message"]) == (False, "calibration-failed", "no")


def test_classes_of_loop_outcomes():
    assert classify({"success": True}) is None
    assert classify({"success": False, "converged": True}) == "off-goal"
    for reason in ("feature-lost", "diverging", "max-steps", "safety", "outside-workspace"):
        assert classify({"success": False, "converged": False, "reason": reason}) == reason
    assert classify({"success": False, "converged": False, "reason": "ZeroDivisionError"}) == "error"


@pytest.mark.parametrize(
    ("vary", "message"),
    [
        ("latency_s=0.01", "latency_s: refused, the simulated rigs do not model measurement latency"),
        (
            "frame_rate_hz=30",
            "frame_rate_hz: refused, the simulated rigs do not model the cameras' frame rate",
        ),
        ("gain=1", "gain: unknown factor"),
        ("noise=1,x", "noise: 'x' is not a number"),
        ("noise=-1", "noise: -1 outside [0, 100]"),
        ("noise=1,1", "repeated level"),
        ("noise", "expected NAME=V1,V2"),
    ],
)
def test_bad_or_unmodelled_factors_are_refused_before_anything_starts(tmp_path, vary, message):
    done = _sweep(tmp_path / "x", "--poses", "1", "--vary", vary, timeout=30)
    assert done.returncode == 2 and message in done.stderr, done.stderr
    assert not (tmp_path / "x").exists()


def test_noise_cannot_be_scaled_on_the_rendered_plant(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "microvis_rs.cli", "sweep", "--poses", "1", "--vary", "noise=2", "--out",
         str(tmp_path / "x")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2 and "the rendered plant's feature noise comes from its images" in done.stderr
    assert not (tmp_path / "x" / "sweep.jsonl").exists()


def test_the_grid_of_the_configuration_table(tmp_path):
    assert parse_vary(["noise=1,2", "jacobian_scale=0.9"]) == {"noise": (1.0, 2.0), "jacobian_scale": (0.9,)}
    path = tmp_path / "c.toml"
    path.write_text("[sweep.vary]\njacobian_error = [0.0, 0.2]\n")
    assert config_grid(load_config(path).raw) == {"jacobian_error": (0.0, 0.2)}
    path.write_text("[sweep]\nposes = 3\n")
    with pytest.raises(ValueError, match=r"\[sweep\]: expected only a \[sweep.vary\] table"):
        config_grid(load_config(path).raw)
    path.write_text("[sweep.vary]\nlatency_s = [0.1]\n")
    with pytest.raises(ValueError, match=r"\[sweep.vary\] latency_s: refused"):
        config_grid(load_config(path).raw)


def test_scheduler_without_dask_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ClusterUnavailable, match=r"pip install 'microvis-rs\[cluster\]'"):
        check_cluster()


def test_a_new_sweep_never_appends_to_an_old_one(serial):
    done = _sweep(serial, "--poses", "1", timeout=30)
    assert done.returncode == 2 and f"--resume {serial}" in done.stderr


def test_plain_progress_lines_off_a_terminal():
    stream = io.StringIO()
    progress = Progress(4, done=1, failed=1, stream=stream, every_s=0.0)
    progress.update(True)
    progress.update(False)
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("[microvis] sweep: 2/4 runs, 1 failed, ") and "ETA 00:00:0" in lines[0]
    assert lines[1].startswith("[microvis] sweep: 3/4 runs, 2 failed, ")


def test_a_progress_bar_on_a_terminal():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stream = Terminal()
    progress = Progress(5, done=1, failed=0, stream=stream)
    for success in (True, False, True, True):
        progress.update(success)
    progress.close()
    assert "5/5 [" in stream.getvalue() and "failed=1]" in stream.getvalue()
    assert "|##########|" in stream.getvalue()


def _start(out, poses, workers):
    return subprocess.Popen(
        [*CLI, "--out", str(out), "--poses", str(poses), "--workers", str(workers)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_lines(path, n, proc, timeout=60):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and path.read_text().count("\n") >= n:
            return
        time.sleep(0.02)
    raise AssertionError(f"{path}: fewer than {n} lines (exit {proc.poll()})")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference") / "sweep"
    assert _sweep(out, "--poses", "30", "--workers", "1").returncode == 0
    return [comparable(r) for r in read_sweep(out)]


def test_an_interrupted_sweep_is_reported_and_resumed(tmp_path, reference):
    out = tmp_path / "sweep"
    proc = _start(out, 30, 2)
    _wait_for_lines(out / "sweep.jsonl", 6, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    lines = read_json_lines(out / "sweep.jsonl")
    assert 6 <= len(lines) < len(reference)
    report = subprocess.run(
        [sys.executable, "-m", "microvis_rs.cli", "report", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert report.returncode == 1, report.stderr
    assert f"the sweep did not complete (interrupted, {len(lines)} of {len(reference)} runs" in report.stderr
    assert f"microvis sweep --resume {out}" in report.stderr
    assert f"| ibvc-5dof | {sum(r['name'] == 'ibvc-5dof' for r in lines)}/" in _section(out)
    with (out / "sweep.jsonl").open("a") as f:
        f.write('{"run_id": "sweep/ibvc-5dof/0')  # a line torn by a crash mid-write
    done = subprocess.run(
        [sys.executable, "-m", "microvis_rs.cli", "sweep", "--resume", str(out), "--workers", "2"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"{len(reference) - len(lines)} of {len(reference)} runs to do ({len(lines)} done)" in done.stderr
    raw = read_json_lines(out / "sweep.jsonl")
    assert len(raw) == len({r["run_id"] for r in raw}) == len(reference), "nothing redone, nothing lost"
    assert raw[: len(lines)] == lines
    assert [comparable(r) for r in read_sweep(out)] == reference
    assert json.loads((out / "run.json").read_text())["sweep"]["resumed"] == 1
    assert main(["report", str(out), "--no-figures"]) == 0, "the resumed sweep is complete"


def _workers_of(pid):
    """The pool's worker processes (spawned children of ``pid``, not its resource tracker)."""
    found = []
    for child in psutil.Process(pid).children():
        try:
            if any("spawn_main" in part for part in child.cmdline()):
                found.append(child.pid)
        except psutil.Error:  # gone meanwhile
            continue
    return found


def _workers_with_rows(out, workers):
    done = {r["execution"]["worker"] for r in read_json_lines(out / "sweep.jsonl")}
    return [pid for pid in workers if f"{socket.gethostname()}:{pid}" in done]


def test_a_worker_killed_mid_sweep_loses_nothing_and_counts_nothing_twice(tmp_path, reference):
    out = tmp_path / "sweep"
    proc = _start(out, 30, 2)
    _wait_for_lines(out / "sweep.jsonl", 4, proc)
    workers = _workers_of(proc.pid)
    assert len(workers) == 2
    # Kill one that has run already (it is past its start-up, so a run is in flight on it).
    deadline = time.monotonic() + 60
    while not (running := _workers_with_rows(out, workers)) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(running[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    raw = read_json_lines(out / "sweep.jsonl")
    assert len(raw) == len({r["run_id"] for r in raw}) == len(reference)
    assert [comparable(r) for r in read_sweep(out)] == reference
    retried = [r for r in raw if r["execution"]["attempts"] == 2]
    assert 1 <= len(retried) <= 2, "the runs in flight on the broken pool, run again once"


def test_dask_scheduler_and_worker_processes_with_a_worker_killed_mid_sweep(tmp_path, reference):
    """``dask scheduler`` and two ``dask worker`` processes on loopback; one worker is killed
    mid-sweep: the scheduler runs its task elsewhere, and every run lands once, as serially."""
    pytest.importorskip("distributed")
    info = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen(
        [
            *dask,
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--no-dashboard",
            "--scheduler-file",
            str(info),
        ],
        **quiet,
    )
    workers = []
    try:
        worker = [
            *dask,
            "worker",
            "--scheduler-file",
            str(info),
            "--nthreads",
            "1",
            "--no-nanny",
            "--no-dashboard",
        ]
        deadline = time.monotonic() + 60
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        workers = [subprocess.Popen(worker, **quiet) for _ in range(2)]
        address = json.loads(info.read_text())["address"]
        out = tmp_path / "sweep"
        proc = subprocess.Popen(
            [*CLI, "--out", str(out), "--poses", "30", "--scheduler", address],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        _wait_for_lines(out / "sweep.jsonl", 4, proc, timeout=120)
        workers[0].kill()
        _, err = proc.communicate(timeout=180)
        assert proc.returncode == 0, err
        raw = read_json_lines(out / "sweep.jsonl")
        assert len(raw) == len({r["run_id"] for r in raw}) == len(reference)
        assert [comparable(r) for r in read_sweep(out)] == reference
    finally:
        for p in [*workers, scheduler]:
            p.terminate()
            p.wait(timeout=30)


def test_the_live_view_is_refused_with_worker_processes(tmp_path):
    done = _sweep(
        tmp_path / "x", "--poses", "1", "--workers", "2", "--live", str(tmp_path / "v.rrd"), timeout=30
    )
    assert done.returncode == 2 and "--live records the runs of this process" in done.stderr
    assert not (tmp_path / "x").exists()
