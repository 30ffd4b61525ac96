"""`microvis demo` end to end, crash safety of run directories, and the rendered plant.

The demo runs on the scene plant here (exact features plus noise; the whole demo on the rendered
plant takes minutes): one short tuned experiment on the rendered plant checks the same goal through
images, and a failed calibration is checked to fail the PBVC runs and the exit code."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import microvis_rs
import pytest
from microvis_rs import cli
from microvis_rs.calibration import CalibrationError
from microvis_rs.experiments.paper_experiments import EXPERIMENTS
from microvis_rs.experiments.rigs import REGRABS, ExperimentRig, open_experiment_rig
from microvis_rs.experiments.runner import sweep_plan
from microvis_rs.io.rig import load_rig

CLI = [sys.executable, "-m", "microvis_rs.cli"]
NAMES = [n for n, e in EXPERIMENTS.items() if not e.pushes]  # the push experiments: continuous mode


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
    assert {"jacobian.png", "ibvc-vs-pbvc.png", "ibvc-3dof.paper.png", "calibration.png"} <= set(figures)
    assert len(figures) == 15 and all((out / "figures" / f).stat().st_size > 10_000 for f in figures)
    report = (out / "report.md").read_text()
    assert report.startswith("# microvis demo report\n") and "plant: **simulated, scene**" in report
    results, versus = report.split("## Results")[1].split("## Versus the paper")
    versus, times = versus.split("## Time to position")
    # Every run reports its rig time to position (converged: all of them) and where it went.
    summary = json.loads((out / "summary.json").read_text())
    for entry in summary["experiments"]:
        assert entry["time_to_position_s"] > 0 and entry["clock"] == "virtual", entry["name"]
        assert sum(entry["time_breakdown"].values()) == pytest.approx(entry["time_to_position_s"], abs=1e-3)
    assert times.count("| pbvc-5dof |") == 2
    row = next(line for line in results.splitlines() if line.startswith("| ibvc-3dof | paper | yes |"))
    assert len(row.split("|")) == 10  # 8 columns
    # Side by side with the paper's final pose (pbvc-5dof) and steps (ibvc-3dof: 8), with deviations.
    assert versus.count("| pbvc-5dof |") == 2 and "[-0.592, -0.095, +0.292, +0.286, +0.000, -0.588]" in versus
    row = next(line for line in versus.splitlines() if line.startswith("| ibvc-3dof | paper |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    iterations, paper_steps, delta = int(cells[2]), int(cells[3]), int(cells[4])
    assert paper_steps == 8 and delta == iterations - paper_steps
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
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"] == "rendered"
    (entry,) = summary["experiments"]
    _check_entry_schema(entry)
    assert entry["converged"], entry
    report = (out / "report.md").read_text()
    assert report.startswith("# microvis servo report\n") and "plant: **simulated, rendered**" in report
    # The tuned run's goal: 3 um of the pose the goal was taught at (truth, repeatability included).
    assert entry["stop"] == {"translation_um": 2.5, "rotation_deg": 0.004}
    assert max(abs(v) for v in entry["final_error_taught_um"]) <= 3.0, entry
    assert entry["iterations"] <= 5, entry


def test_the_rendered_calibration_fails_loudly_when_the_sphere_is_not_found(monkeypatch):
    """No fallback to the scene's exact sphere centres: a sphere that cannot be fitted fails the
    calibration with the fit's reason."""

    def lost(image):
        raise microvis_rs.FeatureNotFound("sphere: no outline found")

    monkeypatch.setattr(microvis_rs, "fit_sphere", lost)
    rig = open_experiment_rig(load_rig(None), "rendered")
    try:
        with pytest.raises(microvis_rs.FeatureNotFound, match="sphere: no outline found"):
            rig.calibrate(sweep_plan(quick=True))
        assert rig.rig.regrabs == REGRABS  # grabbed again, then gave up
    finally:
        rig.close()


def test_a_failed_calibration_fails_the_demo_pbvc_runs_and_its_exit_code(tmp_path, monkeypatch, capsys):
    def failed(self, plan):
        raise CalibrationError("m1: homography residual 3.2 px rms > 1 px")

    monkeypatch.setattr(ExperimentRig, "calibrate", failed)
    out = tmp_path / "run"
    assert cli.main(["demo", "--quick", "--plant", "scene", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "calibration failed: CalibrationError: m1: homography residual 3.2 px rms > 1 px" in err
    entries = json.loads((out / "summary.json").read_text())["experiments"]
    pbvc = [e for e in entries if e["scheme"] == "pbvc"]
    assert len(pbvc) == 6
    for e in pbvc:
        assert not e["converged"] and e["reason"] == "calibration-failed", e
        assert "m1: homography residual" in e["message"], e
    assert all(e["converged"] for e in entries if e["scheme"] == "ibvc")
    assert "calibration" not in json.loads((out / "run.json").read_text())
    assert "(exit code 1)" in err
