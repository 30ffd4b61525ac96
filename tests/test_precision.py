"""The precision budget (servo/budget.py) and the final approach (servo/approach.py): their
arithmetic, one-sided moves on the emulated hexapod's reversal error, PBVC in the platform's frame
(servo/pbvc.py), both schemes to the sub-micrometre goal on the rendered rig, the first 12 of the
sweep's starts for PBVC, and (slow) the 50-start sweep at that goal."""

import json
import math
import subprocess
import sys
from dataclasses import replace
from types import SimpleNamespace

import microvis_rs
import numpy as np
import pytest
from microvis_rs.calibration.planes import rotation_error_deg
from microvis_rs.experiments.config import ExperimentConfigError, load_config, parse_config
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.experiments.precision import MAX_ITERATIONS, meets_goal, precision_sweep, within_floor
from microvis_rs.experiments.rigs import open_experiment_rig
from microvis_rs.experiments.rundir import RunDirectory
from microvis_rs.experiments.runner import Session
from microvis_rs.experiments.sweep import SweepTask, prepare_context, run_task
from microvis_rs.io import open_hexapod
from microvis_rs.io.rig import load_rig
from microvis_rs.io.safety import SafetyLimits
from microvis_rs.servo import (
    IBVC,
    ExplorationPlan,
    HexapodRig,
    StopCondition,
    identify,
    teach,
    tune_gains,
)
from microvis_rs.servo.approach import (
    PRECISION_GOAL,
    FinalApproach,
    approach_after,
    approach_directions,
    one_sided_moves,
)
from microvis_rs.servo.budget import (
    ASSUMED_HEXAPOD,
    MAX_SAMPLES,
    SIDE_VIEW_EDGE,
    PrecisionBudget,
    calibrated_std,
    feature_scatter,
    hexapod_resolution,
    measured_pose_noise,
    precision_budget,
)
from microvis_rs.servo.continuous import ContinuousSettings, run_continuous
from microvis_rs.servo.log import History
from microvis_rs.servo.loop import LoopSettings, ServoResult, average_measurements, measure_mean
from microvis_rs.servo.pbvc import PBVC, measure_lever, platform_move
from microvis_rs.servo.rig import measure_settled
from microvis_rs.simulation.cameras import SimCamera
from microvis_rs.simulation.hexapod_emulator import HexapodConfig
from microvis_rs.simulation.plants import CylinderPlant, SyntheticRig
from microvis_rs.simulation.scene import Scene
from microvis_rs.vocabulary import FEATURE_NAMES, POSE_KEYS, Measurement
from servo_fixtures import truth_calibration

CLI = [sys.executable, "-m", "microvis_rs.cli"]
DOFS = ("tx", "ty", "tz", "rx", "rz")


def _budget(noise_um=0.01, noise_deg=1e-4, teach=4):
    noise = np.array([noise_um * 1e-3] * 3 + [noise_deg] * 2)
    return PrecisionBudget(DOFS, noise, np.full(5, 1e-4), np.full(5, 2e-3), teach, "test", 12, np.zeros(16))


def test_the_floor_is_three_sigma_of_the_averaged_estimate_and_the_rounding():
    b = _budget()
    expected = 3 * math.sqrt((1e-5) ** 2 * (1 / 2 + 1 / 4) + (1e-4) ** 2 / 12)
    assert b.floor(2)[0] == pytest.approx(expected)
    # 0.01 um of noise: one frame keeps twice the floor within the goal (the increment dominates).
    assert b.samples_for(PRECISION_GOAL) == 1
    # 0.4 um per frame: the 4-frame goal's noise alone, 3 * 0.4 / 2 = 0.6 um, is more than half the goal.
    noisy = _budget(noise_um=0.4)
    assert noisy.samples_for(PRECISION_GOAL) == MAX_SAMPLES
    assert not noisy.reachable(PRECISION_GOAL, MAX_SAMPLES)
    # 0.15 um per frame: the fewest frames that do it.
    mid = _budget(noise_um=0.15)
    n = mid.samples_for(PRECISION_GOAL)
    assert mid.reachable(PRECISION_GOAL, n) and not mid.reachable(PRECISION_GOAL, n - 1)
    with pytest.raises(ValueError, match="samples"):
        b.floor(0)


def test_measured_pose_noise_is_the_scatter_of_the_schemes_estimate():
    rng = np.random.default_rng(1)

    class Linear:
        dofs = ("tx", "rz")

        def error(self, m):
            return np.array([m.s[0] * 2e-3, m.s[1] * 1e-4]), {}

    frames = [
        Measurement(np.r_[rng.normal(0, 1, 2), np.zeros(14)], np.ones(16), np.zeros((2, 2)), np.zeros((2, 2)))
        for _ in range(4000)
    ]
    noise = measured_pose_noise(Linear(), frames)
    assert noise == pytest.approx([2e-3, 1e-4], rel=0.05)
    with pytest.raises(ValueError, match="frames"):
        measured_pose_noise(Linear(), frames[:1])


def test_one_sided_moves_end_every_axis_in_its_direction():
    direction = np.array([1.0, -1.0, 1.0])
    overshoot = np.array([4e-3, 4e-3, 1e-3])
    (only,) = one_sided_moves(np.array([1e-3, -2e-3, 0.0]), direction, overshoot)
    assert only.tolist() == [1e-3, -2e-3, 0.0]
    first, back = one_sided_moves(np.array([-1e-3, 2e-3, 3e-4]), direction, overshoot)
    assert (first + back).tolist() == pytest.approx([-1e-3, 2e-3, 3e-4])
    assert back.tolist() == [4e-3, -4e-3, 0.0]  # the axes that went against it come back along it
    assert approach_directions([[1, -1, 0], [0, 2, 0]], 3).tolist() == [1.0, 1.0, 1.0]
    assert approach_directions([[-1, 0, 0], [0, -2, 0]], 3).tolist() == [-1.0, -1.0, 1.0]


def test_the_resolution_comes_from_the_emulator_config_or_a_named_assumption():
    config = HexapodConfig.preset("fast", min_increment=(2e-4,) * 6)
    hexapod = open_hexapod("sim://", emulator_config=config)
    try:
        resolution = hexapod_resolution(type("R", (), {"hexapod": hexapod})())
    finally:
        hexapod.close()
    assert resolution.min_increment == (2e-4,) * 6 and resolution.source == "emulator configuration"
    assumed = hexapod_resolution(object())
    assert assumed.min_increment == ASSUMED_HEXAPOD["min_increment"] and assumed.source.startswith(
        "assumption"
    )


def test_a_correction_against_the_last_direction_lands_only_when_made_from_the_same_side():
    """On the emulator's reversal model (h = 0.25 * 2 um in X): a 1 um correction back lands 2 h
    off, the same correction made with overshoot and return lands within an increment."""
    config = HexapodConfig.preset("fast", seed=3)
    hexapod = open_hexapod("sim://", emulator_config=config)
    true_pose = hexapod.emulator.true_pose
    try:
        h = config.reversal_fraction * config.repeatability[0]
        hexapod.move_absolute({"X": 0.5})
        hexapod.move_relative({"X": 0.01})  # the approach direction of X is now +
        before = true_pose()[0]
        hexapod.move_relative({"X": -1e-3})  # reversed
        reversed_error = true_pose()[0] - before + 1e-3
        hexapod.move_relative({"X": 0.01})
        before = true_pose()[0]
        for move in one_sided_moves(np.array([-1e-3]), np.array([1.0]), np.array([4e-3])):
            hexapod.move_relative({"X": float(move[0])})
        one_sided_error = true_pose()[0] - before + 1e-3
    finally:
        hexapod.close()
    assert abs(reversed_error + 2 * h) < 0.2e-3
    assert abs(one_sided_error) <= config.min_increment[0] + 0.1e-3


def test_a_settled_measurement_is_kept_only_once_the_tracker_has_tracked_its_settle_frames():
    """After an absolute move (a tracker reset), measure_settled keeps the 4th triple of a rig that
    settles in 3 and plain measurements count towards them; relative moves reset nothing; a
    re-grab inside the measurement (a reset) makes it settle again."""

    class Tracker:
        since_reset = 0

        def update(self, *images):
            self.since_reset += 1
            ellipse = SimpleNamespace(xc=0.0, yc=0.0)
            side = SimpleNamespace(edges=np.zeros((2, 2)))
            s = np.full(16, float(self.since_reset))
            return SimpleNamespace(s=s, std=np.ones(16), ellipse1=ellipse, ellipse2=ellipse, side=side)

        def reset(self):
            self.since_reset = 0

    tracker = Tracker()
    hexapod = SimpleNamespace(move_absolute=lambda axes: None, move_relative=lambda axes: None)
    camera = SimpleNamespace(grab=lambda timeout: SimpleNamespace(image=np.zeros((2, 2)), timestamp=0.0))
    rig = HexapodRig(hexapod, [camera] * 3, tracker.update, reset=tracker.reset, settle_frames=3)
    assert measure_settled(rig).s[0] == 1  # never reset: settled
    rig.move_absolute({"tx": 1.0})
    assert rig.measure().s[0] == 1 and not rig.settled
    assert measure_settled(rig).s[0] == 4 and rig.settled
    rig.move_relative({"tx": 1e-3})
    assert measure_settled(rig).s[0] == 5

    class Regrabbing(HexapodRig):
        lost = False

        def measure(self):
            if self.lost:  # as RegrabbingRig does on a lost feature
                self.lost = False
                self.reset()
            return super().measure()

    rig = Regrabbing(hexapod, [camera] * 3, tracker.update, reset=tracker.reset, settle_frames=3)
    rig.measure()
    rig.lost = True
    assert measure_settled(rig).s[0] == 4
    with pytest.raises(ValueError, match="settle_frames"):
        HexapodRig(hexapod, [camera] * 3, tracker.update, settle_frames=-1)


def test_a_platform_move_takes_back_what_its_rotation_does_to_the_part():
    lever = np.array([0.5, -1.0, 30.0])
    dp, dr_deg = np.array([1e-3, -2e-3, 0.5e-3]), np.array([2e-3, 0.0, -1e-3])
    move = platform_move(np.r_[dp, dr_deg], lever)
    # The platform's translation plus the rotation's displacement of the part is the part's move.
    assert move[:3] + np.cross(np.radians(dr_deg), lever) == pytest.approx(dp, abs=1e-15)
    assert move[3:].tolist() == dr_deg.tolist()


def test_pbvc_in_the_platforms_frame_sees_a_rotation_as_the_hexapod_makes_it_truth_calibration():
    """The lever measured by the reconstruction is the plant's rod (15 mm); with it, a rotation of
    the platform about X is a PBVC error in rx alone, where the part's pose error carries the rod's
    15 mm x rx in ty (what made PBVC's true ty miss its budget)."""
    ex = PAPER_EXPERIMENTS["pbvc-5dof"]
    plant = CylinderPlant(centre_std_px=0.003, edge_std_px=0.01)
    rig = SyntheticRig(plant, ex.goal, seed=4)
    part = PBVC(truth_calibration(plant), teach(rig, samples=4), ex.dofs)
    lever = measure_lever(rig, part)
    goal = np.asarray(ex.goal, float)
    rod = sum(plant.end_centres(goal)[:2]) / 2 - plant.pivot - goal[:3]  # the rotated rod
    assert lever == pytest.approx(rod, abs=0.05)  # mm; the rod is 15 mm
    platform = part.refined(lever)
    rig.move_absolute(ex.goal)
    rig.move_relative({"rx": 0.01})
    measurement = measure_mean(rig, 8)
    ty_from_rod = 15.0 * math.radians(0.01)  # 2.6 um
    assert part.error(measurement)[0][1] == pytest.approx(ty_from_rod, rel=0.05)
    e = platform.error(measurement)[0]
    # The rotation as the plant's axes show it, to the reconstruction's 3 % (seen: 0.0003 deg in rz).
    turned_axis = plant.end_centres(goal + np.array([0, 0, 0, 0.01, 0, 0]))[2]
    turned = rotation_error_deg(turned_axis, plant.end_centres(goal)[2])
    assert e[3:] == pytest.approx(turned[[0, 2]], abs=4e-4)
    assert np.all(np.abs(e[:3]) < 0.05 * ty_from_rod)
    with pytest.raises(ValueError, match="lever"):
        part.refined([0.0, 1.0])
    with pytest.raises(ValueError, match="edge_std_px"):
        part.refined(lever, 0.0)


def test_the_side_views_calibrated_std_is_its_scatter_where_the_reported_one_is_not():
    """Rendered rig at the 5-DOF goal: x0 and the end-edge centres, calibrated from 16 frames at
    standstill, are within 2x of their scatter over 24 further frames; the tracker's x0 std is
    > 5x it (measured ~15x), while its rim-fit stds stay within 2x (measured 1.1-1.8x)."""
    rig = open_experiment_rig(load_rig(None), "rendered", seed=0)
    try:
        rig.move_to(PAPER_EXPERIMENTS["pbvc-5dof"].goal)
        std = calibrated_std([rig.rig.measure() for _ in range(16)])
        fresh = [rig.rig.measure() for _ in range(24)]
    finally:
        rig.close()
    scatter = feature_scatter(fresh)
    x0 = SIDE_VIEW_EDGE
    assert 0.5 <= std.features[x0] / scatter[x0] <= 2.0, (std.features[x0], scatter[x0])
    edges = np.std([f.edge_centres.ravel() for f in fresh], axis=0, ddof=1)
    assert 0.5 <= std.edge_centre_px / np.sqrt(np.mean(edges**2)) <= 2.0
    reported = np.median([f.std for f in fresh], axis=0)
    assert reported[x0] > 5.0 * scatter[x0]
    rims = [FEATURE_NAMES.index(n) for n in ("x1", "y1", "x2", "y2")]
    assert np.all(reported[rims] <= 2.0 * scatter[rims])


def _continuous_then_approach(tmp_path, scheme, calibration):
    """``scheme`` (ibvc or pbvc) 3 DOF, continuous to the tuned 2.5 um stop on the rendered rig (a
    hexapod that reaches its speed at once, as in test_servo_continuous.py), then the final
    approach; PBVC with the quick clear-plane calibration measured on the rendered sphere's pixels
    (``rendered_calibration``) and weighted as the precision runs weight it
    (experiments/precision.py). Returns the continuous result, the approach's, the approach and
    the taught pose (truth)."""
    ex = PAPER_EXPERIMENTS[f"{scheme}-3dof"]
    config = HexapodConfig(
        velocity_mm_s=2.0, max_velocity_mm_s=2.0, acceleration_mm_s2=1e6, jerk_mm_s3=1e11, seed=4
    )
    hexapod = open_hexapod("sim://", limits=SafetyLimits(max_step_mm=1.0), emulator_config=config)
    try:
        true_pose = hexapod.emulator.true_pose
        cameras = [SimCamera(Scene(), i, true_pose, seed=i, exposure_us=50.0) for i in (1, 2, 3)]
        tracker = microvis_rs.FeatureTracker()
        rig = HexapodRig(hexapod, cameras, tracker.update, truth=true_pose, reset=tracker.reset)
        rig.move_absolute(dict(zip(POSE_KEYS, ex.goal, strict=True)))
        frames = [rig.measure() for _ in range(16)]
        goal = average_measurements(frames[:4])
        if scheme == "ibvc":
            plan = ExplorationPlan(translation_mm=(0.05,))
            source = IBVC(identify(rig, ex.dofs, StopCondition(5.0), plan=plan), goal)
            gains, _ = tune_gains(source.dofs)
        else:
            part = PBVC(calibration, goal, ex.dofs)
            source = part.refined(measure_lever(rig, part), calibrated_std(frames).edge_centre_px)
            gains, _ = tune_gains(source.dofs, model_error=0.1)
        approach = FinalApproach.from_budget(precision_budget(source, frames, rig, teach_samples=4))
        rig.move_absolute(dict(zip(POSE_KEYS, ex.start, strict=True)))
        settings = ContinuousSettings(period_s=0.1, watchdog_periods=40, max_time_s=30.0)
        coarse = run_continuous(rig, source, gains, StopCondition(2.5), settings=settings, goal_pose=ex.goal)
        result = approach_after(
            approach,
            rig,
            source,
            coarse,
            limits=LoopSettings().limits(source.dofs),
            goal_pose=ex.goal,
            log_path=tmp_path / "approach.jsonl",
        )
    finally:
        hexapod.close()
    return coarse, result, approach, goal.truth


@pytest.mark.parametrize("scheme", ["ibvc", "pbvc"])
def test_continuous_mode_to_the_3um_stop_then_the_final_approach_reaches_the_floor(
    tmp_path, scheme, rendered_calibration
):
    """Both schemes, 3 DOF, continuous to the tuned 2.5 um stop, then the averaged standstill
    measurements and one-sided corrections: within 1 um of the taught pose and twice the floor,
    logged in the approach's own history, timed on top of the continuous phase."""
    coarse, result, approach, taught = _continuous_then_approach(tmp_path, scheme, rendered_calibration[0])
    assert coarse.converged, coarse.message
    assert result.converged, result.message
    error = np.abs(np.asarray(result.history.records[-1].truth)[:3] - taught[:3])
    assert np.all(error <= 1e-3) and np.all(error <= 2 * approach.tolerances), (error, approach.tolerances)
    lines = (tmp_path / "approach.jsonl").read_text().splitlines()
    phases = [json.loads(line).get("extra", {}).get("phase") for line in lines]
    assert phases.count("handover") == 1 and phases.count("approach") >= 1
    # The whole time to position: the continuous run's, then the approach's own rig seconds.
    assert coarse.time_to_position_s is not None and result.extra["approach_s"] > 0
    assert result.time_to_position_s == pytest.approx(coarse.time_to_position_s + result.extra["approach_s"])
    assert result.iterations > coarse.iterations and result.steps >= coarse.steps + 1


def test_no_final_approach_after_a_run_that_did_not_converge():
    halted = ServoResult("halted", "watchdog", 3, ("tx",), History())

    class Untouchable:  # any call on the rig fails the test
        def __getattr__(self, name):
            raise AssertionError(f"rig.{name} used")

    assert approach_after(None, Untouchable(), None, halted, limits=np.ones(1)) is halted


def test_precision_is_off_by_default_and_checked():
    assert load_config(None).run.precision is False
    assert parse_config({"run": {"precision": True}}).run.precision is True
    with pytest.raises(ExperimentConfigError, match=r"\[run\]\.precision: expected true or false, got 1"):
        parse_config({"run": {"precision": 1}})


@pytest.mark.parametrize("experiment", ["ibvc-5dof", "pbvc-5dof"])
def test_both_schemes_reach_the_sub_micrometre_goal_on_the_rendered_rig(tmp_path, experiment):
    """5 DOF, tuned gains, final approach, rendered rig, default scene (the realistic preset's in
    test_servo_realistic.py): within 1 um and 0.002 deg of the taught pose, within twice the
    predicted floor, in at most 8 iterations."""
    config = tmp_path / "precision.toml"
    config.write_text("[run]\nprecision = true\n[quick]\nprecision = true\n")
    out = tmp_path / "run"
    args = ["servo", "--experiment", experiment, "--gains", "tuned", "--quick", "--config", str(config)]
    done = subprocess.run([*CLI, *args, "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (entry,) = json.loads((out / "summary.json").read_text())["experiments"]
    assert entry["converged"] and entry["budget"]["final_approach"], entry
    error = np.abs(entry["budget"]["final_true_error"])
    assert np.all(error[:3] <= 1.0) and np.all(error[3:] <= 0.002), entry["budget"]
    assert within_floor(entry), entry["budget"]
    assert entry["iterations"] <= MAX_ITERATIONS, entry
    assert "## Precision budget" in (out / "report.md").read_text()


def _sweep_session(tmp_path, scene="default"):
    spec = load_rig(None) if scene == "default" else load_rig(None).with_scene(scene)
    rig = open_experiment_rig(spec, "rendered", seed=0)
    run = RunDirectory(tmp_path, {"command": "test"})
    config = load_config(None)
    config = replace(config, run=replace(config.run, precision=True))  # 12 more frames at the goal
    session = Session(rig, run, config, quick=False)
    session.calibrate()
    return session


def test_pbvc_stops_within_its_budget_from_the_sweeps_first_twelve_starts(tmp_path):
    """PBVC, rendered rig, the first 12 of the sweep's starts: every run converges within twice
    its floor (measured 12/12; before PBVC worked in the platform's frame, 10/12: two runs with the
    rod's rx x 30 mm in ty, or never within the part-frame floor in 8 iterations)."""
    session = _sweep_session(tmp_path)
    try:
        rows = precision_sweep(session, 12, seed=0, experiments=("pbvc-5dof",))
    finally:
        session.rig.close()
        session.run.finish(status="finished")
    assert sum(meets_goal(r) for r in rows) == 12, [(r["status"], r["error"], r["floor"]) for r in rows]


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["default", "realistic"])
def test_the_fifty_start_sweep_reaches_the_sub_micrometre_goal(tmp_path, scene):
    session = _sweep_session(tmp_path, scene)
    try:
        rows = precision_sweep(session, 50, seed=0, report=print)
    finally:
        session.rig.close()
        session.run.finish(status="finished")
    (tmp_path / "precision-sweep.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    runs = {name: [r for r in rows if r["name"] == name] for name in ("ibvc-5dof", "pbvc-5dof")}
    assert [len(r) for r in runs.values()] == [50, 50]
    # Both: within 1 um / 0.002 deg of the taught pose in <= 8 iterations, stopped within the
    # budget's floor, the true error within twice it: >= 95 % (measured: 50/50 each on both scenes;
    # IBVC 49/50 on an earlier main, its miss within twice the floor but never stopped within it in
    # 8 iterations).
    for name, done in runs.items():
        assert sum(meets_goal(r) for r in done) >= 48, name


def test_tuned_pbvc_stops_on_the_platforms_pose_error_in_the_demo_and_the_sweep(tmp_path):
    """Scene plant (exact moves, a 30 mm lever): from the goal moved by 3.2 um in Y and 0.0035 deg
    about X the part's pose error is within the tuned stop (ty 3.2 - 30 mm x 0.0035 deg = 1.4 um)
    but the platform's, which success is judged on, is not. The tuned PBVC runs, the demo's and the
    sweep's, move and stop within the tuned stop of the taught pose (before they worked in the
    platform's frame, both stopped at once, 3.2 um off: the sweep's off-goal)."""
    rig = open_experiment_rig(load_rig(None), "scene", seed=0)
    run = RunDirectory(tmp_path, {"command": "test"})
    config = load_config(None, quick=True)
    session = Session(rig, run, config, quick=True)
    try:
        session.calibrate()
        ex = config.experiments["pbvc-5dof"]
        start = np.asarray(ex.goal, float) + np.array([0.0, 3.2e-3, 0.0, 0.0035, 0.0, 0.0])
        record = session.servo(replace(ex, start=tuple(start)), "tuned")
        context = prepare_context(session, load_rig(None), calibrated=True)
    finally:
        rig.close()
        run.finish(status="finished")
    tolerance_um, tolerance_deg = config.run.tuned_stop_translation_um, config.run.tuned_stop_rotation_deg
    assert record["converged"] and record["steps"] >= 1, record
    assert np.all(np.abs(record["final_error_taught_um"]) <= tolerance_um), record
    assert np.all(np.abs(record["final_error_taught_deg"]) <= tolerance_deg), record
    task = SweepTask(0, "sweep", "000", "pbvc-5dof", tuple(start), (), (1, 0))
    row = run_task(context, task)
    assert row["success"] and row["iterations"] >= 2, row
    assert np.all(np.abs(row["error_taught_um"]) <= tolerance_um), row
    assert np.all(np.abs(row["error_taught_deg"]) <= tolerance_deg), row
    lever = session.levers[tuple(ex.goal)]
    assert lever[2] == pytest.approx(30.0, abs=0.5) and np.all(np.abs(lever[:2]) < 0.5), lever
    assert context.levers is not None and context.levers[1.0] == pytest.approx(lever, abs=0.1)
    # The sensitivity runs' levers, measured through their calibrations (each homography's pixel
    # scale times ``scale``, so the reconstructed millimetres over it).
    for scale in (0.95, 1.05):
        assert context.levers[scale] == pytest.approx(lever / scale, abs=0.15), scale
