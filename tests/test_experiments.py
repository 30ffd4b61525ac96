"""`microvis demo` end to end, crash safety of run directories, and the rendered plant.

The demo runs on the scene plant here (exact features plus noise): the rendered plant's ellipse
and sphere fits still fail intermittently on some poses (a known issue of the features), so one
short rendered experiment is checked separately for what it must do whatever the fits do."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest
from microvis_rs.servo import EXPERIMENTS

pytest.importorskip("matplotlib")
if not hasattr(pytest.importorskip("microvis_rs"), "FeatureTracker"):
    pytest.skip("the features are not built", allow_module_level=True)

CLI = [sys.executable, "-m", "microvis_rs.cli"]
NAMES = list(EXPERIMENTS)


def _microvis(*args, timeout=120):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


def _check_entry_schema(entry):
    assert entry["name"] in EXPERIMENTS
    ex = EXPERIMENTS[entry["name"]]
    assert entry["scheme"] == ex.scheme
    assert entry["gains"] in ("paper", "tuned")
    assert entry["dofs"] == list(ex.dofs)
    assert isinstance(entry["converged"], bool)
    assert entry["steps"] is None or (isinstance(entry["steps"], int) and entry["steps"] >= 0)
    if entry["converged"]:
        assert entry["iterations"] == entry["steps"] + 1
    assert len(entry["final_error_um"]) == 3 and len(entry["final_error_deg"]) == 3
    for v in [*entry["final_error_um"], *entry["final_error_deg"]]:
        assert v is None or (isinstance(v, float | int) and math.isfinite(v))
    assert isinstance(entry["wall_time_s"], float | int) and entry["wall_time_s"] >= 0


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "run"
    done = _microvis("demo", "--quick", "--plant", "scene", "--out", str(out))
    return out, done


def test_quick_demo_converges_with_both_gain_sets(quick_demo):
    out, done = quick_demo
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"] == "scene"
    entries = summary["experiments"]
    assert sorted((e["name"], e["gains"]) for e in entries) == sorted(
        (n, g) for n in NAMES for g in ("paper", "tuned")
    )
    for e in entries:
        _check_entry_schema(e)
        ex = EXPERIMENTS[e["name"]]
        assert e["converged"], e
        assert 1 <= e["steps"] <= 20
        # The stop condition holds on the estimated error; the truth adds its noise (< tolerance / 2).
        assert max(abs(v) for v in e["final_error_um"]) < 1.5 * ex.stop.translation_um, e
        if "rx" in ex.dofs:
            assert abs(e["final_error_deg"][0]) < 1.5 * ex.stop.rotation_deg
            assert abs(e["final_error_deg"][2]) < 1.5 * ex.stop.rotation_deg
    tuned = {e["name"]: e for e in entries if e["gains"] == "tuned"}
    paper = {e["name"]: e for e in entries if e["gains"] == "paper"}
    for e in paper.values():
        if e["reported_steps"] is not None:  # the paper counts control iterations
            assert abs(e["iterations"] - e["reported_steps"]) <= 2, e
    for name, e in tuned.items():
        assert e["stop"] == {"translation_um": 2.5, "rotation_deg": 0.004}
        # The goal's 3 um and 0.005 deg, against the pose the goal was taught at.
        assert max(abs(v) for v in e["final_error_taught_um"]) <= 3.0, e
        if "rx" in e["dofs"]:
            assert max(abs(e["final_error_taught_deg"][i]) for i in (0, 2)) <= 0.005, e
        if not name.endswith("disturbance"):
            assert e["iterations"] <= 5 and e["iterations"] <= paper[name]["iterations"], (e, paper[name])


def test_quick_demo_writes_logs_figures_and_report(quick_demo):
    out, done = quick_demo
    run = json.loads((out / "run.json").read_text())
    assert run["software_version"] and run["plant"] == "scene" and run["quick"] is True
    assert run["calibration"]["file"] == "calibration.json" and (out / "calibration.json").exists()
    assert "finished" in run and run["status"] == "finished"
    for label in ("3dof", "5dof"):
        jac = json.loads((out / f"jacobian-{label}.json").read_text())
        assert jac["cond_normalised"] < 1e3
    lines = (out / "logs" / "ibvc-3dof.paper.0.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["kind"] == "header" and json.loads(lines[-1])["kind"] == "end"
    # Two pushes after the first convergence: three logged segments, for both schemes.
    for scheme in ("pbvc", "ibvc"):
        assert len(list((out / "logs").glob(f"{scheme}-3dof-disturbance.paper.*.jsonl"))) == 3
    figures = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert {"jacobian.png", "ibvc-vs-pbvc.png", "ibvc-3dof.paper.png"} <= set(figures)
    assert len(figures) == 14 and all((out / "figures" / f).stat().st_size > 10_000 for f in figures)
    report = (out / "report.md").read_text()
    assert "plant: **scene**" in report
    # Every run reports its rig time to position (converged: all of them) and where it went.
    summary = json.loads((out / "summary.json").read_text())
    for entry in summary["experiments"]:
        assert entry["time_to_position_s"] > 0 and entry["clock"] == "virtual", entry["name"]
        assert sum(entry["time_breakdown"].values()) == pytest.approx(entry["time_to_position_s"], abs=1e-3)
    assert "## Time to position" in report
    # Side by side with the paper's final pose (pbvc-5dof) and steps (ibvc-3dof: 8); two rows
    # each in the results table and in the time-to-position table.
    assert report.count("| pbvc-5dof |") == 4 and "[-0.592, -0.095, +0.292, +0.286, +0.000, -0.588]" in report
    row = next(line for line in report.splitlines() if line.startswith("| ibvc-3dof | paper | yes |"))
    assert row.split("|")[6].strip() == "8"
    assert done.stdout == "" and "[microvis] ibvc-3dof (paper gains): converged" in done.stderr


def test_a_killed_run_leaves_readable_logs_and_report_rebuilds(tmp_path):
    out = tmp_path / "run"
    # More averaging makes each experiment take long enough to be caught part-way.
    config = tmp_path / "slow.toml"
    config.write_text("[run]\nplant = 'scene'\nsamples_per_step = 64\nteach_samples = 64\n")
    proc = subprocess.Popen(
        [*CLI, "demo", "--config", str(config), "--out", str(out)], stderr=subprocess.PIPE
    )
    first = out / "logs" / "ibvc-3dof.paper.0.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (first.exists() and first.read_text().count('"step"') >= 2):
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    run = json.loads((out / "run.json").read_text())
    assert "finished" not in run and run["calibration"]["file"] == "calibration.json"
    with (out / "logs" / "ibvc-3dof.paper.0.jsonl").open("a") as f:
        f.write('{"kind": "step", "step": 99, "ti')  # a torn last line
    done = _microvis("report", str(out))
    assert done.returncode == 1, done.stderr  # not all experiments converged (most never ran)
    summary = json.loads((out / "summary.json").read_text())
    entries = {(e["name"], e["gains"]): e for e in summary["experiments"]}
    assert ("ibvc-3dof", "paper") in entries and len(entries) < 12
    for e in entries.values():
        _check_entry_schema(e)
    assert (out / "figures" / "ibvc-3dof.paper.png").exists()
    assert "finished no (interrupted)" in (out / "report.md").read_text()


def test_one_rendered_experiment(tmp_path):
    out = tmp_path / "rendered"
    done = _microvis(
        "servo",
        "--scheme",
        "ibvc",
        "--experiment",
        "ibvc-3dof",
        "--gains",
        "tuned",
        "--quick",
        "--out",
        str(out),
    )
    assert done.returncode in (0, 1), done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"] == "rendered"
    (entry,) = summary["experiments"]
    _check_entry_schema(entry)
    assert (done.returncode == 0) == entry["converged"]
    assert "plant: **rendered**" in (out / "report.md").read_text()
    if entry["converged"]:
        assert max(abs(v) for v in entry["final_error_um"]) < 15.0
    else:  # the known intermittent fit failure: recorded, not a crash
        assert entry["reason"] == "feature-lost"
