"""End to end on the simulated rig: the GCS hexapod emulator (``open_hexapod("sim://")``), three
rendered microscopes (``SimCamera``) and the sub-pixel features (``FeatureTracker``), driven by IBVC
through :class:`HexapodRig`. Short: 3 DOF, one exploratory amplitude (IBVC) or a quick calibration
from the rendered sphere's pixels (PBVC), a few steps. The scene keeps its default 2 um rim
irregularity."""

import microvis_rs
import numpy as np
import pytest
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.experiments.rigs import open_experiment_rig
from microvis_rs.experiments.runner import sweep_plan
from microvis_rs.io import open_hexapod
from microvis_rs.io.rig import load_rig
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
from microvis_rs.simulation.cameras import SimCamera
from microvis_rs.simulation.hexapod_emulator import HexapodConfig
from microvis_rs.simulation.scene import Scene
from microvis_rs.vocabulary import pose_dict

EX = PAPER_EXPERIMENTS["ibvc-3dof"]
STOP = StopCondition(5.0)


@pytest.fixture
def rig():
    config = HexapodConfig.preset(
        "fast", velocity_mm_s=20.0, max_velocity_mm_s=20.0, reference_time_s=0.01, seed=4
    )
    hexapod = open_hexapod("sim://", limits=SafetyLimits(max_step_mm=1.0), emulator_config=config)
    scene = Scene()
    true_pose = hexapod.emulator.true_pose
    cameras = [SimCamera(scene, i, true_pose, seed=i) for i in (1, 2, 3)]
    tracker = microvis_rs.FeatureTracker()
    yield HexapodRig(hexapod, cameras, tracker.update, truth=true_pose, reset=tracker.reset)
    hexapod.close()


def _go(rig, pose):
    rig.move_absolute(pose_dict(pose))


def test_ibvc_3dof_on_the_rendered_rig(rig, tmp_path):
    _go(rig, EX.goal)
    goal = teach(rig, samples=2)
    model = identify(rig, EX.dofs, STOP, plan=ExplorationPlan(translation_mm=(0.05,)))
    gains, _ = tune_gains(model.dofs)
    _go(rig, EX.start)
    result = IBVC(model, goal).run(rig, gains, STOP, goal_pose=EX.goal, log_path=tmp_path / "ibvc.jsonl")
    assert result.converged, result.message
    assert result.steps <= 5
    # Ground truth includes the hexapod's repeatability error (2, 2, 0.5 um).
    assert np.all(np.abs(result.final_truth_error) < 0.008), result.final_truth_error


def test_pbvc_3dof_on_the_rendered_rig_calibrated_from_pixels():
    """PBVC with the quick clear-plane calibration measured on the rendered rig: the sphere imaged
    by the three microscopes and fitted in its pixels, as on hardware."""
    ex = PAPER_EXPERIMENTS["pbvc-3dof"]
    rig = open_experiment_rig(load_rig(None), "rendered", seed=4)
    try:
        calibration = rig.calibrate(sweep_plan(quick=True))
        assert calibration.provenance["rig"] == "sim-rendered"
        assert all(c.points == 9 and 0.0 < c.rms_px < 1.0 for c in calibration.cameras.values())
        rig.move_to(ex.goal)
        scheme = PBVC(calibration, teach(rig.rig, samples=2), ex.dofs)
        gains, _ = tune_gains(scheme.dofs, model_error=0.1)
        rig.move_to(ex.start)
        result = scheme.run(rig.rig, gains, STOP, goal_pose=ex.goal)
    finally:
        rig.close()
    assert result.converged, result.message
    assert result.steps <= 5
    # Ground truth includes the hexapod's repeatability error (2, 2, 0.5 um).
    assert np.all(np.abs(result.final_truth_error) < 0.008), result.final_truth_error


def test_rendered_features_agree_with_the_scene_truth(rig):
    _go(rig, EX.start)
    m = rig.measure()
    truth = Scene().ground_truth(m.truth)["features"]
    assert np.max(np.abs(m.s[:4] - truth[:4])) < 0.05
