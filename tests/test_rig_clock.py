"""The rig clock: the in-process simulated rig on a VirtualClock gives the same time to position as
on the wall clock, and every rig reports where its time went."""

import microvis_rs
import numpy as np
import pytest
from microvis_rs.clock import WALL_CLOCK, VirtualClock
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.experiments.rigs import open_experiment_rig
from microvis_rs.io import load_rig, open_hexapod, parse_rig
from microvis_rs.io.safety import SafetyLimits
from microvis_rs.servo import PBVC, HexapodRig, StopCondition, teach, tune_gains
from microvis_rs.servo.log import TIME_PARTS, read_history
from microvis_rs.simulation.cameras import SimCamera
from microvis_rs.simulation.hexapod_emulator import HexapodConfig
from microvis_rs.simulation.scene import Scene
from microvis_rs.vocabulary import pose_dict
from servo_fixtures import scene_truth_calibration

EX = PAPER_EXPERIMENTS["pbvc-3dof"]


def _positioning(clock, log_path):
    """PBVC 3 DOF from the paper's start on the rendered rig running on ``clock``. The cameras are
    software-triggered: free-running, the phase of the frame grid would add a random wait of up to
    a frame period per step, different on each clock."""
    config = HexapodConfig(velocity_mm_s=2.0, max_velocity_mm_s=20.0, reference_time_s=0.01, seed=4)
    hexapod = open_hexapod(
        "sim://", limits=SafetyLimits(max_step_mm=1.0), emulator_config=config, clock=clock
    )
    try:
        assert hexapod.clock is clock and hexapod.emulator.clock is clock
        pose = hexapod.emulator.true_pose
        cameras = [SimCamera(Scene(), i, pose, seed=i, clock=clock, trigger="software") for i in (1, 2, 3)]
        tracker = microvis_rs.FeatureTracker()
        rig = HexapodRig(hexapod, cameras, tracker.update, truth=pose, reset=tracker.reset)
        assert rig.clock is clock
        rig.move_absolute(pose_dict(EX.goal))
        scheme = PBVC(scene_truth_calibration(Scene(target="sphere")), teach(rig, samples=1), EX.dofs)
        rig.move_absolute(pose_dict(EX.start))
        gains, _ = tune_gains(scheme.dofs, model_error=0.1)
        return scheme.run(rig, gains, StopCondition(5.0), goal_pose=EX.goal, log_path=log_path)
    finally:
        hexapod.close()


def test_virtual_and_wall_clock_give_the_same_time_to_position(tmp_path):
    virtual = _positioning(VirtualClock(), tmp_path / "virtual.jsonl")
    wall = _positioning(WALL_CLOCK, tmp_path / "wall.jsonl")
    assert virtual.converged and wall.converged
    assert virtual.steps == wall.steps
    assert virtual.time_to_position_s == pytest.approx(wall.time_to_position_s, rel=0.10)
    for result in (virtual, wall):
        parts = result.time_breakdown
        assert set(parts) == set(TIME_PARTS)
        # Each step waits for an exposure (10 ms) and its readout (1/15 s); the moves of up to
        # 0.6 mm at 2 mm/s take tenths of a second.
        assert parts["frames_s"] >= result.steps * (0.010 + 1 / 15)
        assert parts["motion_s"] > 0.1 and parts["compute_s"] > 0 and parts["communication_s"] > 0
        assert sum(parts.values()) == pytest.approx(result.time_to_position_s, abs=1e-9)
        assert abs(parts["other_s"]) < 0.05 * result.time_to_position_s
    # the step log carries the same figures
    log = read_history(tmp_path / "virtual.jsonl")
    assert log.end["time_to_position_s"] == virtual.time_to_position_s and log.end["clock"] == "virtual"
    assert log.records[-1].rig_time_s == pytest.approx(virtual.time_to_position_s)
    assert np.all(np.diff([r.rig_time_s for r in log.records]) > 0)


def test_the_in_process_rig_runs_on_a_virtual_clock_others_on_the_wall_clock():
    rig = open_experiment_rig(load_rig(None), "rendered")
    try:
        assert rig.clock.virtual and rig.hexapod.clock is rig.clock
        assert all(camera.clock is rig.clock for camera in rig.rig.cameras)
    finally:
        rig.close()
    assert open_experiment_rig(load_rig(None), "scene").clock is WALL_CLOCK
    spec = load_rig(None).raw | {"hexapod": {"address": "gcs+tcp://127.0.0.1:9"}}
    with pytest.raises(ValueError, match="virtual clock needs the in-process simulated rig"):
        open_experiment_rig(parse_rig(spec), "rendered", clock=VirtualClock())


def test_rig_file_camera_timing_reaches_the_simulated_cameras():
    raw = load_rig(None).raw
    cameras = {k: {**v, "fps": 7.5, "exposure_us": 2000.0} for k, v in raw["cameras"].items()}
    rig = open_experiment_rig(parse_rig({**raw, "cameras": cameras}), "rendered")
    try:
        assert {(c.fps, c.exposure_us) for c in rig.rig.cameras} == {(7.5, 2000.0)}
    finally:
        rig.close()
