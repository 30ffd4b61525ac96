"""Continuous mode on the rendered simulated rig (GCS emulator, three ``SimCamera``): IBVC converges
with the tick in Rust, the latency compensation removes the overshoot the loop's own delay causes,
a stalled camera halts the hexapod within the watchdog's periods, and the engine's tick records
obey its contract (one command per new triple, none without one)."""

import json
import threading
import time

import microvis_rs
import numpy as np
import pytest
from microvis_rs import _native
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.io import open_hexapod
from microvis_rs.io.safety import SafetyLimits
from microvis_rs.servo import IBVC, ExplorationPlan, HexapodRig, StopCondition, identify, teach, tune_gains
from microvis_rs.servo.continuous import ContinuousSettings, exposure_time, run_continuous
from microvis_rs.simulation.cameras import SimCamera
from microvis_rs.simulation.hexapod_emulator import HexapodConfig
from microvis_rs.simulation.scene import Scene

EX = PAPER_EXPERIMENTS["ibvc-3dof"]
STOP = StopCondition(5.0)
# Slow enough that the 1.3 mm start error takes several frame periods to travel.
VELOCITY_MM_S = 2.0
# The watchdog is tested on its own below (3 periods); here it only must not cut a run short when
# the in-process renderer, sharing 2 cores with the servo and the emulator, is late by seconds.
SETTINGS = ContinuousSettings(period_s=0.1, watchdog_periods=40, max_time_s=20.0)


class Stallable:
    """A camera whose grabs block (as a stalled camera's do) once ``stalled`` is set."""

    def __init__(self, camera):
        self.camera, self.stalled = camera, False

    def grab(self, timeout_s=1.0):
        if self.stalled:
            time.sleep(timeout_s)
            raise TimeoutError("stalled")
        return self.camera.grab(timeout_s)


@pytest.fixture(scope="module")
def setup():
    # The latency compensation models a retargeted move as a straight one at the set speed: a rig
    # whose acceleration and jerk reach that speed at once. On the realistic profile (20 mm/s^2)
    # it does not hold yet (the note of issue 13: it must follow the commanded profile).
    config = HexapodConfig(
        velocity_mm_s=VELOCITY_MM_S,
        max_velocity_mm_s=VELOCITY_MM_S,
        acceleration_mm_s2=1e6,
        jerk_mm_s3=1e11,
        reference_time_s=0.01,
        seed=4,
    )
    hexapod = open_hexapod("sim://", limits=SafetyLimits(max_step_mm=1.0), emulator_config=config)
    true_pose = hexapod.emulator.true_pose
    # A 50 us exposure: no motion blur to render at 2 mm/s, so a triple renders within a period.
    cameras = [Stallable(SimCamera(Scene(), i, true_pose, seed=i, exposure_us=50.0)) for i in (1, 2, 3)]
    tracker = microvis_rs.FeatureTracker()
    rig = HexapodRig(
        hexapod, cameras, tracker.update, truth=true_pose, reset=tracker.reset, frame_timeout_s=2.0
    )
    _go(rig, EX.goal)
    goal = teach(rig, samples=2)
    model = identify(rig, EX.dofs, STOP, plan=ExplorationPlan(translation_mm=(0.05,)))
    gains, _ = tune_gains(model.dofs)
    yield rig, IBVC(model, goal), gains
    hexapod.close()


def _go(rig, pose):
    rig.move_absolute(dict(zip(("tx", "ty", "tz", "rx", "ry", "rz"), pose, strict=True)))


def _overshoot(result):
    """How far the measured error went past zero, against the sign of the start error, per DOF."""
    errors = np.array([r.error for r in result.history if r.extra.get("tick", {}).get("status") == "command"])
    return np.max(-errors * np.sign(errors[0]), axis=0)


def test_ibvc_converges_in_continuous_mode(setup, tmp_path):
    rig, ibvc, gains = setup
    _go(rig, EX.start)
    result = run_continuous(
        rig, ibvc, gains, STOP, settings=SETTINGS, goal_pose=EX.goal, log_path=tmp_path / "c.jsonl"
    )
    assert result.converged, result.message
    # The truth includes the hexapod's repeatability error (2, 2, 0.5 um) on top of the 5 um tolerance.
    assert np.all(np.abs(result.final_truth_error) < STOP.tolerances(EX.dofs) + 3e-3), (
        result.final_truth_error
    )
    ticks = [r.extra["tick"] for r in result.history if "tick" in r.extra]
    assert result.history.records[-1].extra["verify"], "verified at standstill"
    commands = [t for t in ticks if t["status"] == "command"]
    assert len(commands) == result.steps
    seqs = [t["frame_seq"] for t in commands]
    assert seqs == sorted(set(seqs)), "a triple is acted on once"
    assert all(r.move_s > 0 for r in result.history if r.extra.get("tick", {}).get("status") == "command")
    stats = result.extra["decision_stats"]
    assert stats["ticks"] >= len([t for t in ticks if t["status"] != "acquired"])
    assert result.history.end["tick_stats"]["ticks"] >= len(ticks)
    assert result.history.header["mode"] == "continuous"


def test_latency_compensation_removes_the_overshoot(setup):
    rig, ibvc, gains = setup
    overshoot = {}
    for compensate in (True, False):
        _go(rig, EX.start)
        settings = ContinuousSettings(
            period_s=SETTINGS.period_s,
            watchdog_periods=SETTINGS.watchdog_periods,
            max_time_s=20.0,
            latency_compensation=compensate,
        )
        result = run_continuous(rig, ibvc, gains, STOP, settings=settings, goal_pose=EX.goal)
        assert result.status in ("converged", "halted", "max-time"), result.message
        overshoot[compensate] = _overshoot(result)
    tx = 0  # the DOF of the largest start error (1.3 mm)
    tol_mm = STOP.translation_um * 1e-3
    # Measured on the timed rig (15 fps cameras, settling, 2 ms latency): ~0.03 mm with, ~0.26 mm
    # without; the compensation's constant-speed model of a retarget leaves the rest (issue 13).
    assert overshoot[True][tx] < 10 * tol_mm, overshoot
    assert overshoot[False][tx] > 10 * tol_mm, overshoot
    assert overshoot[False][tx] > 5 * overshoot[True][tx], overshoot


def test_a_stalled_camera_halts_within_the_watchdog_periods(setup):
    rig, ibvc, gains = setup
    _go(rig, EX.start)
    settings = ContinuousSettings(period_s=0.1, watchdog_periods=3, max_time_s=20.0)

    def stall_soon():
        time.sleep(0.4)  # mid-motion: 1.3 mm at 2 mm/s takes 0.65 s
        for camera in rig.cameras:
            camera.stalled = True

    staller = threading.Thread(target=stall_soon)
    staller.start()
    try:
        result = run_continuous(rig, ibvc, gains, STOP, settings=settings)
    finally:
        staller.join()
        for camera in rig.cameras:
            camera.stalled = False
    assert (result.status, result.reason) == ("halted", "watchdog"), result.message
    assert "no new frame for 3 periods" in result.message
    ticks = [r.extra["tick"] for r in result.history if "tick" in r.extra]
    last_command = max(i for i, t in enumerate(ticks) if t["status"] == "command")
    assert all(t["status"] == "no-frame" for t in ticks[last_command + 1 :])
    assert len(ticks) - 1 - last_command < settings.watchdog_periods
    # HLT: the platform stopped where it was, short of the goal.
    position, target = rig.hexapod.position(), rig.hexapod.target()
    assert all(abs(position[a] - target[a]) < 1e-6 for a in position), (position, target)
    assert abs(position["X"] - EX.goal[0]) > 0.01


def test_exposure_time_prefers_the_cameras_own_stamps():
    class Frame:
        def __init__(self, timestamp, meta):
            self.timestamp, self.meta = timestamp, meta

    assert exposure_time(Frame(5.0, {"exposure_start": 1.0, "exposure_end": 2.0, "pose_time": 3.0})) == 1.5
    assert exposure_time(Frame(5.0, {"pose_time": 3.0})) == 3.0
    assert exposure_time(Frame(5.0, {"render_s": 0.25})) == 4.75
    assert exposure_time(Frame(5.0, {})) == 5.0


def test_engine_refuses_bad_arguments():
    g = np.zeros((3, 16))
    with pytest.raises(ValueError, match="control: expected a \\(dof, 16\\) matrix"):
        _native.ContinuousServo(
            np.zeros((3, 15)), np.zeros(16), [0] * 3, [0.5] * 3, [1] * 3, [0] * 3, period_s=0.1
        )
    with pytest.raises(ValueError, match="goal: expected the 16 features"):
        _native.ContinuousServo(g, np.zeros(15), [0] * 3, [0.5] * 3, [1] * 3, [0] * 3, period_s=0.1)
    with pytest.raises(ValueError, match="period_s"):
        _native.ContinuousServo(g, np.zeros(16), [0] * 3, [0.5] * 3, [1] * 3, [0] * 3, period_s=0.0)
    with pytest.raises(ValueError, match="speeds"):
        _native.ContinuousServo(
            g, np.zeros(16), [0] * 3, [0.5] * 3, [1] * 3, [0] * 3, period_s=0.1, speeds=[0, 1, 1]
        )
    servo = _native.ContinuousServo(g, np.zeros(16), [0] * 3, [0.5] * 3, [1] * 3, [0] * 3, period_s=0.01)
    with pytest.raises(TypeError, match="img2"):
        servo.push(np.zeros((4, 4), np.uint8), np.zeros((4, 4)), np.zeros((4, 4), np.uint8), 0.0)
    with pytest.raises(ValueError, match="exposure_s"):
        servo.push(*(np.zeros((4, 4), np.uint8),) * 3, float("nan"))
    decisions = servo.recv(timeout_s=1.0)
    assert decisions and all(d["status"] == "no-frame" and d["du"] == [0.0] * 3 for d in decisions)
    servo.halt()
    assert servo.recv(timeout_s=0.1) == [] and not servo.running


def test_servo_command_runs_continuously_and_records_the_mode(tmp_path):
    from microvis_rs.cli import main

    out = tmp_path / "run"
    argv = ["servo", "--scheme", "ibvc", "--experiment", "ibvc-3dof", "--gains", "tuned", "--quick"]
    # The realistic rig's moving frames render slowly here (sub-frames for the motion blur): a
    # longer period and watchdog than a real camera's frame rate would need.
    config = tmp_path / "continuous.toml"
    config.write_text("[run]\ncontinuous_period_s = 0.3\nwatchdog_periods = 20\n")
    code = main([*argv, "--mode", "continuous", "--config", str(config), "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    (entry,) = summary["experiments"]
    assert entry["mode"] == "continuous"
    assert code == 0 and entry["converged"], entry["message"]
    assert max(abs(v) for v in entry["final_error_um"]) < 15.0
    (log,) = entry["logs"]
    header = json.loads((out / "logs" / log).read_text().splitlines()[0])
    assert header["mode"] == "continuous" and header["kind"] == "header"
