"""Continuous mode on the rendered simulated rig (GCS emulator on the realistic motion profile, three
``SimCamera``): IBVC and PBVC converge with the tick in Rust, the latency compensation (the motion
law the emulator runs) removes the overshoot the loop's own delay causes, Broyden corrects a wrong
Jacobian, the adaptive gain follows its schedule, a stalled camera halts the hexapod within the
watchdog's periods, and the engine's tick records obey its contract (one command per new triple,
none without one)."""

import copy
import json
import sys
import threading
import time

import microvis_rs
import numpy as np
import pytest
from microvis_rs import _native
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.io import open_hexapod
from microvis_rs.io.safety import SafetyLimits
from microvis_rs.servo import (
    IBVC,
    PBVC,
    ExplorationPlan,
    HexapodRig,
    StopCondition,
    identify,
    teach,
    tune_gains,
)
from microvis_rs.servo.continuous import ContinuousSettings, FrameFeeder, exposure_time, run_continuous
from microvis_rs.servo.log import read_history
from microvis_rs.simulation.cameras import SimCamera
from microvis_rs.simulation.hexapod_emulator import HexapodConfig
from microvis_rs.simulation.scene import Scene
from microvis_rs.vocabulary import POSE_KEYS
from servo_fixtures import assert_halted_by_the_watchdog

EX = PAPER_EXPERIMENTS["ibvc-3dof"]
STOP = StopCondition(5.0)
# The watchdog is tested on its own below (3 periods); here it only must not cut a run short when
# the in-process renderer, sharing 2 cores with the servo and the emulator, is late by seconds:
# traced to the renders themselves (a triple of 2448 x 2048 frames is 0.1-0.2 s of CPU at rest,
# seconds when moving with motion blur), not to a lock: the feeder's push is <= 45 ms, and on a
# machine at load 6-9 the gaps between pushes stay within 0.23 s (p50 0.13 s).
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
    # The realistic M-810 profile (1 mm/s, 20 mm/s^2, 5000 mm/s^3, a 30 ms servo, 2 ms command
    # latency): the 1.3 mm start error takes many frame periods to travel. Only the referencing
    # is quick, for the test's time.
    config = HexapodConfig(reference_time_s=0.01, seed=4)
    hexapod = open_hexapod("sim://", limits=SafetyLimits(max_step_mm=1.0), emulator_config=config)
    true_pose = hexapod.emulator.true_pose
    # A 50 us exposure: no motion blur to render at 1 mm/s, so a triple renders within a period.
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
    for camera in cameras:
        camera.camera.close()


def _go(rig, pose):
    rig.move_absolute(dict(zip(("tx", "ty", "tz", "rx", "ry", "rz"), pose, strict=True)))


def _overshoot(result):
    """How far the true pose went past the goal, against the sign of the start error, per DOF (the
    simulator's truth, sampled as each tick's decision was handled)."""
    errors = np.array([r.truth_error for r in result.history if "tick" in r.extra])
    return np.max(errors * np.sign(errors[0]) * -1, axis=0)


def test_ibvc_converges_in_continuous_mode(setup, tmp_path):
    rig, ibvc, gains = setup
    _go(rig, EX.start)
    sys.setswitchinterval(0.005)
    result = run_continuous(
        rig, ibvc, gains, STOP, settings=SETTINGS, goal_pose=EX.goal, log_path=tmp_path / "c.jsonl"
    )
    assert result.converged, result.message
    assert sys.getswitchinterval() == pytest.approx(0.005), "the loop's switch interval is restored"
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
    # The log file holds what memory holds: each command's move time too (it was written as 0).
    logged = read_history(tmp_path / "c.jsonl")
    assert [r.move_s for r in logged.records] == [r.move_s for r in result.history.records]
    assert [r.step for r in logged.records] == [r.step for r in result.history.records]
    stats = result.extra["decision_stats"]
    assert stats["ticks"] >= len([t for t in ticks if not t["acquired"]])
    assert result.history.end["tick_stats"]["ticks"] >= len(ticks)
    assert result.history.header["mode"] == "continuous"


def test_latency_compensation_removes_the_overshoot(setup):
    rig, ibvc, gains = setup
    overshoot = {}
    # Without the compensation the loop never settles (a limit cycle until max_time_s): its largest
    # overshoot is its first pass past the goal, 2.1 s in (measured; 0.22 mm on tx). 6 s holds that
    # pass with margin on a loaded machine and saves the 14 s of cycling after it; the bound on it
    # below is a lower one, so a shorter run can only make the check harder to pass.
    for compensate, max_time_s in ((True, 20.0), (False, 6.0)):
        _go(rig, EX.start)
        settings = ContinuousSettings(
            period_s=SETTINGS.period_s,
            watchdog_periods=SETTINGS.watchdog_periods,
            max_time_s=max_time_s,
            latency_compensation=compensate,
        )
        result = run_continuous(rig, ibvc, gains, STOP, settings=settings, goal_pose=EX.goal)
        assert result.status in ("converged", "halted", "max-time"), result.message
        overshoot[compensate] = _overshoot(result)
    tx = 0  # the DOF of the largest start error (1.3 mm): its overshoot is the loop's delay's
    tol_mm = STOP.translation_um * 1e-3
    # Measured on the realistic profile (10 fps here, 2 ms command latency, decisions up to 0.1 s
    # late on the loaded machine): tx 0-6 um with the compensation, 0.19-0.29 mm without (the
    # less, the less late the decisions: 0.19 mm on an idle CI machine). The truth carries the
    # repeatability error the loop cannot see (2 um on tx), as in the bound of the convergence
    # test: no overshoot beyond the stop tolerance with it.
    assert overshoot[True][tx] < tol_mm + 3e-3, overshoot
    # The clamp keeps the step's direction, so the DOFs arrive together: ty and tz (0.4 and 0.2 mm
    # off) pass the goal by 3 um at most with the compensation (15-50 um under the old per-axis
    # clamp, ty's error predicted off by the Jacobian's cross-coupling while tx still travelled).
    assert np.all(overshoot[True] < 0.02), overshoot
    # Without it each DOF overshoots by its own speed along the line times the delay: more than
    # 1.5 frame periods of travel at 1 mm/s, scaled by its share of the start error (tx the most;
    # measured ty 0.23 mm, tz 0.044 mm).
    start = np.abs(np.array(EX.start) - np.array(EX.goal))[[POSE_KEYS.index(d) for d in EX.dofs]]
    assert np.all(overshoot[False] > 0.15 * start / start.max()), (overshoot, start)


def test_the_adaptive_gain_is_high_near_the_goal_and_lower_far_from_it(setup):
    rig, ibvc, gains = setup
    _go(rig, EX.start)
    schedule = (1.0, 0.25, 3.0)
    settings = ContinuousSettings(
        period_s=SETTINGS.period_s, watchdog_periods=40, max_time_s=20.0, adaptive_gain=schedule
    )
    result = run_continuous(rig, ibvc, gains, STOP, settings=settings, goal_pose=EX.goal)
    assert result.converged, result.message
    ticks = [r.extra for r in result.history if r.extra.get("tick", {}).get("status") == "command"]
    size = np.array([np.max(np.abs(t["compensated"])) for t in ticks])
    gain = np.array([t["gain"] for t in ticks])
    assert np.all((gain >= schedule[1]) & (gain <= schedule[0])), gain
    order = np.argsort(size)
    assert np.all(np.diff(gain[order]) <= 1e-12), "the gain falls as the error grows"
    # 1.3 mm of start error: close to the far gain; within the tolerance: the near one.
    assert gain[np.argmax(size)] < schedule[1] + 0.1 * (schedule[0] - schedule[1])
    assert np.all(gain[size < STOP.translation_um * 1e-3] > 0.98 * schedule[0])


def test_broyden_corrects_a_wrong_jacobian_in_continuous_mode(setup):
    rig, ibvc, gains = setup
    wrong = copy.deepcopy(ibvc.model)
    wrong.matrix[:, 0] *= 1.8  # tx seen 1.8 times as large: G under-drives it
    wrong.matrix[:, 1] *= 0.6
    source = IBVC(wrong, ibvc.goal, broyden_alpha=0.5)
    start, before = wrong.matrix.copy(), source.model.control_matrix.copy()
    _go(rig, EX.start)
    settings = ContinuousSettings(period_s=SETTINGS.period_s, watchdog_periods=40, max_time_s=25.0)
    result = run_continuous(rig, source, gains, STOP, settings=settings, goal_pose=EX.goal)
    assert result.converged, result.message
    assert result.extra["broyden_updates"] >= 1, result.extra
    assert np.abs(source.model.control_matrix - before).max() > 1e-3 * np.abs(before).max()
    # The updated L is nearer the identified one than the wrong start was.
    assert np.linalg.norm(wrong.matrix - ibvc.model.matrix) < np.linalg.norm(start - ibvc.model.matrix)
    assert np.all(np.abs(result.final_truth_error) < STOP.tolerances(EX.dofs) + 3e-3)


def test_pbvc_converges_in_continuous_mode(setup, rendered_calibration):
    """PBVC with the quick clear-plane calibration measured on the rendered sphere's pixels (the
    same microscopes, calibrated once on the virtual clock: ``rendered_calibration``)."""
    rig, _ibvc, _gains = setup
    ex = PAPER_EXPERIMENTS["pbvc-3dof"]
    calibration, _ = rendered_calibration
    _go(rig, ex.goal)
    pbvc = PBVC(calibration, teach(rig, samples=2), ex.dofs)
    gains, _ = tune_gains(pbvc.dofs, model_error=0.1)
    stop = StopCondition(3.0, 0.005)
    _go(rig, ex.start)
    settings = ContinuousSettings(period_s=SETTINGS.period_s, watchdog_periods=40, max_time_s=30.0)
    result = run_continuous(rig, pbvc, gains, stop, settings=settings, goal_pose=ex.goal)
    assert result.converged, result.message
    assert result.history.records[-1].extra["verify"]
    # The true error, repeatability (2, 2, 0.5 um; 3, 3, 15 urad) on top of the 3 um / 0.005 deg stop.
    tolerance = stop.tolerances(ex.dofs) + np.array([0.002 if d.startswith("t") else 0.001 for d in ex.dofs])
    assert np.all(np.abs(result.final_truth_error) < tolerance), result.final_truth_error


def test_a_stalled_camera_halts_within_the_watchdog_periods(setup):
    rig, ibvc, gains = setup
    _go(rig, EX.start)
    settings = ContinuousSettings(period_s=0.1, watchdog_periods=3, max_time_s=20.0)

    def stall_soon():
        time.sleep(0.4)  # mid-motion: 1.3 mm at 1 mm/s takes over 1.3 s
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
    assert_halted_by_the_watchdog(result, settings, periods=3)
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


def test_the_feeder_delivers_every_frame_of_the_grid_with_the_three_views_on_one_frame():
    """Simulated cameras expose only the frames asked for: the feeder asks for the next triple
    while the last is read out (15 Hz, not every other frame), and one request time for the three
    puts their exposures on the same frame of the grid."""
    pushed = []

    class Engine:
        def push(self, img1, img2, img3, exposure_s):
            pushed.append(exposure_s)

    scene = Scene(width=320, height=256)
    cameras = [SimCamera(scene, i, lambda: np.zeros(6), exposure_us=500.0) for i in (1, 2, 3)]
    starts = []
    for camera in cameras:
        grab = camera.grab

        def recorded(timeout_s=1.0, grab=grab, index=camera.index):
            frame = grab(timeout_s)
            starts.append((index, frame.meta["exposure_start"]))
            return frame

        camera.grab = recorded  # per-camera grabs: the feeder must not use them
    feeder = FrameFeeder(cameras, Engine(), 1 / 15, 1.0)
    assert feeder.in_flight == 2
    feeder.start()
    time.sleep(1.0)
    after = time.monotonic()  # the verification at standstill takes the stream's next triple
    verified = feeder.triple_after(after, 1.0)
    assert all(f.meta["exposure_start"] >= after for f in verified)
    assert verified[0].meta["exposure_start"] - after < 1 / 15 + 1e-6, "the first exposure after it"
    feeder.stop()
    assert not starts and feeder.error is None
    period = 1 / cameras[0].fps
    gaps = np.diff(pushed) / period
    assert len(pushed) >= 12 and np.allclose(gaps, 1.0, atol=1e-6), gaps
    with pytest.raises(TimeoutError, match="no frame triple exposed after"):
        feeder.triple_after(time.monotonic() + 10.0, 0.2)  # stopped: none comes


def test_a_hold_band_holds_the_target_and_sends_nothing():
    views = [Scene().render(i, np.zeros(6), seed=i) for i in (1, 2, 3)]
    args = (np.zeros((3, 16)), np.zeros(16), [0.0] * 3, [1.0] * 3, [1.0] * 3, [0.1, 0.2, 0.3])
    for band, status in (([1e-3] * 3, "hold"), (None, "command")):
        servo = _native.ContinuousServo(*args, period_s=0.02, hold_band=band)
        measured = []
        while len(measured) < 3:
            servo.push(*views, time.monotonic())
            measured += [d for d in servo.recv(timeout_s=2.0) if d["status"] != "no-frame"]
        servo.stop()
        assert all(d["status"] == status and d["target"] == [0.1, 0.2, 0.3] for d in measured), measured
    with pytest.raises(ValueError, match="hold_band"):
        _native.ContinuousServo(*args, period_s=0.02, hold_band=[-1.0, 0.0, 0.0])
    for bad in ({"hold_band": 1.0}, {"hold_band": -0.1}, {"switch_interval_s": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ContinuousSettings(**bad)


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
    law = _native.MotionModel(
        acceleration_mm_s2=20.0,
        jerk_mm_s3=5000.0,
        servo_overshoot=0.05,
        servo_settling_time_s=0.03,
        rotation_deg_per_mm=1.375,
    )
    with pytest.raises(ValueError, match="motion, axes and velocity_mm_s"):
        _native.ContinuousServo(
            g, np.zeros(16), [0] * 3, [0.5] * 3, [1] * 3, [0] * 3, period_s=0.1, motion=law
        )
    with pytest.raises(ValueError, match="axes: expected distinct"):
        _native.ContinuousServo(
            g,
            np.zeros(16),
            [0] * 3,
            [0.5] * 3,
            [1] * 3,
            [0] * 3,
            period_s=0.1,
            motion=law,
            axes=[0, 0, 5],
            velocity_mm_s=1.0,
        )
    with pytest.raises(ValueError, match="adaptive gain"):
        _native.ContinuousServo(
            g, np.zeros(16), [0] * 3, [0.5] * 3, [1] * 3, [0] * 3, period_s=0.1, adaptive_gain=(0.1, 1.0, 1.0)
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
    # The realistic rig's moving frames render slowly here: a 10 ms exposure at 1 mm/s is 9-15
    # sub-frames for the motion blur, 1.7-5.5 s per triple on the loaded machine (0.1-0.2 s at
    # rest). A longer period and watchdog than a real camera's frame rate would need.
    config = tmp_path / "continuous.toml"
    config.write_text("[run]\ncontinuous_period_s = 0.3\nwatchdog_periods = 40\n")
    code = main([*argv, "--mode", "continuous", "--config", str(config), "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    (entry,) = summary["experiments"]
    assert entry["mode"] == "continuous"
    assert code == 0 and entry["converged"], entry["message"]
    assert max(abs(v) for v in entry["final_error_um"]) < 15.0
    (log,) = entry["logs"]
    header = json.loads((out / "logs" / log).read_text().splitlines()[0])
    assert header["mode"] == "continuous" and header["kind"] == "header"
