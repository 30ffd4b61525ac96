"""Both schemes on the renderer's scene geometry (``microvis_rs.simulation.scene``): its exact
ground-truth features plus noise, and its sphere for the clear-plane calibration. An independent
model of the rig (30 mm rod, untilted planes, its own plane axes), so the schemes are not tuned to
the synthetic plant they were developed on. Images and feature extraction are not involved."""

import math

import numpy as np
import pytest
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.servo import IBVC, PBVC, LoopSettings, StopCondition, identify, teach, tune_gains
from microvis_rs.simulation import scene as scene_module
from microvis_rs.simulation.plants import PAPER_HOMOGRAPHIES, CylinderPlant, ScenePlant, SyntheticRig
from servo_fixtures import scene_truth_calibration

STOP = StopCondition(3.0, 0.02)
# With the scene's 30 mm rod a rotation error of 0.005 deg moves the platform by 2.6 um: averaging
# four measurements per step keeps the rotation noise (and so the translation error) inside 3 um.
AVERAGED = LoopSettings(samples_per_step=4)


@pytest.fixture(scope="module")
def sphere_truth_calibration():
    return scene_truth_calibration(scene_module.Scene(target="sphere"))


def test_the_scene_calibration_finds_untilted_planes_truth_calibration(sphere_truth_calibration):
    for cam in sphere_truth_calibration.cameras.values():
        assert cam.theta_deg < 0.05 and cam.rms_px < 0.05
        assert abs(cam.origin @ cam.view) < 1e-3  # the focal planes pass through the home centre


@pytest.mark.parametrize("dofs", ["3dof", "5dof"])
def test_ibvc_tuned_on_the_scene(dofs):
    ex = PAPER_EXPERIMENTS[f"ibvc-{dofs}"]
    rig = SyntheticRig(ScenePlant(scene_module.Scene()), ex.goal, seed=13)
    goal = teach(rig, samples=8)
    model = identify(rig, dofs, STOP)
    gains, _ = tune_gains(model.dofs)
    rig.move_absolute(ex.start)
    result = IBVC(model, goal).run(rig, gains, STOP, goal_pose=ex.goal, settings=AVERAGED)
    assert result.converged and result.steps <= 5
    translations = np.array([d.startswith("t") for d in model.dofs])
    assert np.all(np.abs(result.final_truth_error[translations]) <= 0.003)
    assert np.all(np.abs(result.final_truth_error[~translations]) <= 0.02)


@pytest.mark.parametrize("dofs", ["3dof", "5dof"])
def test_pbvc_tuned_on_the_scene_truth_calibration(sphere_truth_calibration, dofs):
    ex = PAPER_EXPERIMENTS[f"pbvc-{dofs}"]
    rig = SyntheticRig(ScenePlant(scene_module.Scene()), ex.goal, seed=14)
    scheme = PBVC(sphere_truth_calibration, teach(rig, samples=8), dofs)
    gains, _ = tune_gains(scheme.dofs)
    rig.move_absolute(ex.start)
    result = scheme.run(rig, gains, STOP, goal_pose=ex.goal, settings=AVERAGED)
    assert result.converged and result.steps <= 5
    translations = np.array([d.startswith("t") for d in scheme.dofs])
    assert np.all(np.abs(result.final_truth_error[translations]) <= 0.003)
    assert np.all(np.abs(result.final_truth_error[~translations]) <= 0.02)
    assert math.isfinite(result.history.records[-1].error[0])


def test_each_plant_owns_its_homographies():
    first, second = CylinderPlant(), CylinderPlant()
    first.microscopes["m1"].h[0, 0] *= 1.05  # a calibration-error study edits one plant in place
    assert second.microscopes["m1"].h[0, 0] == PAPER_HOMOGRAPHIES["m1"][0, 0] == 322.014
    with pytest.raises(ValueError, match="read-only"):
        PAPER_HOMOGRAPHIES["m1"][0, 0] = 0.0
