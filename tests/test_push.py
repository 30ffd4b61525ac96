"""The push experiments (issue 13): the target pushed through the emulator's PUSH during one
continuous run, the recovery time after each push, and the refusals (step mode, a rig that
cannot push)."""

import json
import math
import threading
import time
from importlib import resources

import numpy as np
import pytest
from microvis_rs.cli import build_parser, main
from microvis_rs.experiments.commands import demo_mode
from microvis_rs.experiments.paper_experiments import EXPERIMENTS, PUSH_EXPERIMENTS
from microvis_rs.experiments.push import Pusher, recovery_times
from microvis_rs.servo.log import History, StepRecord


def test_the_push_experiments_are_the_paper_disturbances_from_the_goal():
    base = EXPERIMENTS["pbvc-3dof-disturbance"]
    for name in ("ibvc-3dof-push", "pbvc-3dof-push"):
        ex = PUSH_EXPERIMENTS[name]
        assert EXPERIMENTS[name] is ex and ex.start == ex.goal == base.goal and not ex.disturbances
        disturbed = [np.asarray(ex.goal) + np.asarray(d) for _, d in ex.pushes]
        assert np.allclose(disturbed, base.disturbances, atol=1e-12)
        assert [t for t, _ in ex.pushes] == [1.0, 4.0]
    assert PUSH_EXPERIMENTS["ibvc-3dof-push"].gains_kp_ki == EXPERIMENTS["ibvc-3dof-disturbance"].gains_kp_ki


def _tick(exposure, error):
    return StepRecord(
        step=0,
        time_s=0.0,
        features=[],
        feature_error=[],
        error=error,
        command=[0.0] * len(error),
        position=[0.0] * 6,
        extra={"tick": {"status": "command", "exposure_s": exposure}},
    )


def test_recovery_is_from_the_push_to_the_first_frame_back_within_the_tolerance():
    history = History()
    # tolerance 10 um; pushed at t = 10 and t = 20
    for t, e in [(9.9, 0.001), (10.05, 0.001), (10.1, 0.3), (10.2, 0.1), (10.5, 0.004), (10.6, 0.002)]:
        history.append(_tick(t, [e, 0.0]))
    for t, e in [(20.1, 0.2), (20.2, 0.05), (20.3, 0.03)]:  # never back before the end
        history.append(_tick(t, [0.0, -e]))
    schedule = [(1.0, [0.3, 0, 0, 0, 0, 0]), (11.0, [0, -0.2, 0, 0, 0, 0])]
    pushes = recovery_times(history, [10.0, 20.0], np.array([0.01, 0.01]), schedule)
    assert pushes[0]["seen"] and pushes[0]["recovery_s"] == pytest.approx(0.5)
    assert pushes[0]["peak_error_tolerances"] == pytest.approx(30.0) and pushes[0]["at_s"] == 1.0
    assert pushes[1]["seen"] and pushes[1]["recovery_s"] is None
    # a push the frames never showed outside the tolerance took no recovery
    small = recovery_times(history, [9.95], np.array([1.0, 1.0]), schedule[:1])
    assert not small[0]["seen"] and small[0]["recovery_s"] == 0.0


def test_the_pusher_pushes_at_its_times_and_pushes_the_total_back():
    made = []
    lock = threading.Lock()

    def push(delta):
        with lock:
            made.append((time.monotonic(), list(delta)))

    pusher = Pusher(push, [(0.05, [0.1, 0, 0, 0, 0, 0]), (0.15, [0, 0.2, 0, 0, 0, 0])]).start()
    time.sleep(0.4)
    pusher.stop()
    assert [d for _, d in made] == [[0.1, 0, 0, 0, 0, 0], [0, 0.2, 0, 0, 0, 0], [-0.1, -0.2, 0, 0, 0, 0]]
    assert len(pusher.times) == 2 and all(
        t - pusher.started >= at for t, at in zip(pusher.times, (0.05, 0.15), strict=True)
    )
    assert pusher.error is None


def test_a_pusher_waits_for_the_middle_between_two_exposures():
    made = []
    pusher = Pusher(made.append, [(0.01, [0.1, 0, 0, 0, 0, 0])], frame_period_s=0.1).start()
    time.sleep(0.3)
    pusher.stop()
    # the first instant (k + 1/2) x 100 ms of the monotonic clock at or after the scheduled one
    due = (math.ceil((pusher.started + 0.01) / 0.1 - 0.5) + 0.5) * 0.1
    assert len(pusher.times) == 1 and due <= pusher.times[0]
    assert due - pusher.started <= 0.01 + 0.1


def test_a_pusher_stopped_before_its_pushes_makes_none():
    made = []
    pusher = Pusher(made.append, [(5.0, [0.1, 0, 0, 0, 0, 0])]).start()
    pusher.stop()
    assert made == [] and pusher.times == []


@pytest.fixture
def patient_rig(tmp_path):
    """The default simulated rig with a 3 s grab timeout: on the loaded 2-core machine a rendered
    frame triple can take over the default 1 s, and a grab that times out stops the feeding."""
    text = resources.files("microvis_rs").joinpath("rigs/sim.toml").read_text(encoding="utf-8")
    path = tmp_path / "rig.toml"
    path.write_text(text.replace("frame_timeout_s = 1.0", "frame_timeout_s = 3.0"))
    assert "frame_timeout_s = 3.0" in path.read_text()
    return str(path)


def _servo(tmp_path, name, *extra):
    out = tmp_path / name
    code = main(["servo", "--experiment", name, "--gains", "tuned", "--quick", "--out", str(out), *extra])
    (entry,) = json.loads((out / "summary.json").read_text())["experiments"]
    return code, entry, out


@pytest.mark.parametrize("name", ["ibvc-3dof-push", "pbvc-3dof-push"])
def test_a_push_is_recovered_from_in_continuous_mode(tmp_path, patient_rig, rendered_calibration, name):
    # The loaded 2-core machine renders the frame a push lands in slowly (its motion blur): a
    # watchdog of 3 s here, not the default 1 s. PBVC takes the calibration file a lab would pass.
    config = tmp_path / "c.toml"
    config.write_text("[run]\nwatchdog_periods = 30\n")
    extra = ["--calibration", str(rendered_calibration[1])] if name.startswith("pbvc") else []
    code, entry, out = _servo(
        tmp_path, name, "--mode", "continuous", "--config", str(config), "--rig", patient_rig, *extra
    )
    assert entry["mode"] == "continuous" and entry["clock"] == "wall"
    assert code == 0 and entry["converged"], entry["message"]
    pushes = entry["pushes"]
    assert [p["at_s"] for p in pushes] == [1.0, 4.0]
    for p in pushes:
        # each push (0.2-0.3 mm) shows as tens of tolerances, and the loop brings the part back
        assert p["seen"] and p["peak_error_tolerances"] > 10
        assert p["recovery_s"] is not None and 0 < p["recovery_s"] < 3.0, p
    # the run ends within the tuned tolerance (2.5 um) plus the hexapod's repeatability (2 um)
    assert max(abs(v) for v in entry["final_error_um"]) < 4.5, entry["final_error_um"]
    report = (out / "report.md").read_text()
    assert "## Pushes" in report and "## Loop timing (continuous mode)" in report
    assert entry["loop_timing"]["commands"] == entry["steps"] and entry["loop_timing"]["dropped"] == 0
    header = json.loads((out / "logs" / entry["logs"][0]).read_text().splitlines()[0])
    assert header["pushes"] == [
        [1.0, [0.294, -0.15, 0.149, 0.0, 0.0, 0.0]],
        [4.0, [-0.247, 0.146, -0.146, 0.0, 0.0, 0.0]],
    ]


def test_a_push_experiment_in_step_mode_is_refused_before_anything_moves(tmp_path):
    code, entry, _ = _servo(tmp_path, "ibvc-3dof-push", "--mode", "step")
    assert code == 1 and entry["status"] == "failed" and entry["reason"] == "unsupported-mode"
    assert "use --mode continuous" in entry["message"] and entry["steps"] is None


def test_a_push_needs_a_rig_that_can_push(tmp_path):
    code, entry, _ = _servo(tmp_path, "ibvc-3dof-push", "--mode", "continuous", "--plant", "scene")
    assert code == 1 and entry["status"] == "failed" and entry["reason"] == "no-push"
    assert "cannot push the target" in entry["message"]


def test_the_demo_runs_both_modes_by_default_and_step_mode_alone_under_quick():
    assert demo_mode(None, quick=False) == "both" and demo_mode(None, quick=True) == "step"
    assert demo_mode("continuous", quick=True) == "continuous" and demo_mode("both", quick=True) == "both"
    assert build_parser().parse_args(["demo"]).mode is None


def test_the_demo_runs_step_and_continuous_mode_with_the_push_experiment(tmp_path, patient_rig):
    names = [n for n in EXPERIMENTS if n not in ("ibvc-3dof", "ibvc-3dof-push")]
    config = tmp_path / "demo.toml"
    config.write_text(
        "[run]\nwatchdog_periods = 30\n" + "".join(f"[experiment.{n}]\nenabled = false\n" for n in names)
    )
    out = tmp_path / "demo"
    assert (
        main(
            [
                "demo",
                "--quick",
                "--mode",
                "both",
                "--config",
                str(config),
                "--rig",
                patient_rig,
                "--out",
                str(out),
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "step" and [(e["name"], e["mode"]) for e in summary["experiments"]] == [
        ("ibvc-3dof", "step"),
        ("ibvc-3dof", "step"),
    ]
    assert summary["continuous_run"] == {"path": "continuous", "runs": 2, "converged": 2}
    part = json.loads((out / "continuous" / "summary.json").read_text())
    assert part["mode"] == "continuous"
    entries = {e["name"]: e for e in part["experiments"]}
    assert sorted(entries) == ["ibvc-3dof", "ibvc-3dof-push"]
    assert all(
        e["mode"] == "continuous" and e["gains"] == "tuned" and e["converged"] for e in entries.values()
    )
    assert all(p["recovery_s"] is not None for p in entries["ibvc-3dof-push"]["pushes"])
    assert entries["ibvc-3dof"]["time_to_position_s"] > 0 and entries["ibvc-3dof"]["clock"] == "wall"
    report = (out / "report.md").read_text()
    assert "- mode: step" in report and "[continuous/report.md](continuous/report.md) (2 of 2" in report
    assert "- mode: continuous" in (out / "continuous" / "report.md").read_text()
