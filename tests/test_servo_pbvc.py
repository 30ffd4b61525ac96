"""PBVC on the synthetic cylinder plant: paper and tuned gains, disturbances, calibration error."""

import dataclasses

import numpy as np
import pytest
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.experiments.rigs import SCENE_NOISE_PX
from microvis_rs.servo import PBVC, StopCondition, teach, tune_gains
from microvis_rs.simulation.plants import CylinderPlant, SyntheticRig
from microvis_rs.simulation.scene import rotation_matrix
from servo_fixtures import truth_calibration


@pytest.fixture(scope="module")
def plant():
    return CylinderPlant()


@pytest.mark.parametrize("name", ["pbvc-3dof", "pbvc-5dof"])
def test_paper_gains_converge_truth_calibration(plant, name):
    ex = PAPER_EXPERIMENTS[name]
    rig = SyntheticRig(plant, ex.goal, seed=7)
    scheme = PBVC(truth_calibration(plant), teach(rig, samples=4), ex.dofs)
    rig.move_absolute(ex.start)
    result = scheme.run(rig, ex.gains, ex.stop, goal_pose=ex.goal)
    assert result.converged
    assert result.iterations == result.steps + 1
    assert abs(result.iterations - ex.reported_steps) <= 2  # the paper counts control iterations
    # Stopped on the reconstructed error; the true one is within 1.5 tolerances.
    assert np.all(np.abs(result.final_truth_error) < 1.5 * ex.stop.tolerances(ex.dofs))


@pytest.mark.parametrize("dofs", ["3dof", "5dof"])
def test_tuned_gains_reach_three_micrometres_in_five_steps_truth_calibration(plant, dofs):
    ex = PAPER_EXPERIMENTS[f"pbvc-{dofs}"]
    stop = StopCondition(2.5, 0.004)  # the goal's 3 um / 0.005 deg less the estimate's noise
    plant = CylinderPlant(**SCENE_NOISE_PX)  # the rendered features' noise, with margin
    rig = SyntheticRig(plant, ex.goal, seed=8)
    scheme = PBVC(truth_calibration(plant), teach(rig, samples=4), ex.dofs)
    gains, _ = tune_gains(scheme.dofs, model_error=0.1)
    rig.move_absolute(ex.start)
    result = scheme.run(rig, gains, stop, goal_pose=ex.goal)
    assert result.converged and result.iterations <= 5
    translations = np.array([d.startswith("t") for d in scheme.dofs])
    assert np.all(np.abs(result.final_truth_error[translations]) <= 0.003)
    assert np.all(np.abs(result.final_truth_error[~translations]) <= 0.005)


def test_converges_again_after_each_disturbance_truth_calibration(plant):
    ex = PAPER_EXPERIMENTS["pbvc-3dof-disturbance"]
    rig = SyntheticRig(plant, ex.goal, seed=9)
    scheme = PBVC(truth_calibration(plant), teach(rig, samples=4), ex.dofs)
    rig.move_absolute(ex.start)
    assert scheme.run(rig, ex.gains, ex.stop, goal_pose=ex.goal).converged
    for push in ex.disturbances:
        rig.disturb(push)
        result = scheme.run(rig, ex.gains, ex.stop, goal_pose=ex.goal)
        assert result.converged and result.steps >= 3
        assert np.all(np.abs(result.final_truth_error) < 1.5 * ex.stop.tolerances(ex.dofs))


def _unit(v):
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("error", ["x0.95", "x1.05", "planes"])
def test_five_percent_calibration_error_still_converges_truth_calibration(plant, error):
    ex = PAPER_EXPERIMENTS["pbvc-5dof"]
    rig = SyntheticRig(plant, ex.goal, seed=10)
    calibration = truth_calibration(plant)
    rng = np.random.default_rng(12)
    for cam in calibration.cameras.values():
        if error == "planes":  # each homography element off by up to 5 %, each plane tilted by 0.05 rad
            cam.homography[:2] *= 1.0 + rng.uniform(-0.05, 0.05, (2, 3))
            tilt = rotation_matrix(*np.degrees(0.05 * _unit(rng.normal(size=3))))
            cam.view[:] = tilt @ cam.view
            cam.axes[:] = cam.axes @ tilt.T
        else:  # every pixel scale off by 5 %
            cam.homography[:2, :2] *= float(error[1:])
    scheme = PBVC(calibration, teach(rig, samples=4), ex.dofs)
    gains, _ = tune_gains(scheme.dofs, model_error=0.1)
    rig.move_absolute(ex.start)
    result = scheme.run(rig, gains, ex.stop, goal_pose=ex.goal)
    assert result.converged and result.steps <= 6
    assert np.all(np.abs(result.final_truth_error) < 1.5 * ex.stop.tolerances(ex.dofs))


def test_rotation_about_the_cylinder_axis_is_refused_truth_calibration(plant):
    rig = SyntheticRig(plant)
    with pytest.raises(ValueError, match="ry"):
        PBVC(truth_calibration(plant), teach(rig), "6dof")


def test_the_reconstruction_does_not_follow_each_frames_noise_estimate_truth_calibration(plant):
    """The views are weighted by the goal's noise for the whole run: a frame that reports other
    stds (as rendered frames do, by up to 10x) is reconstructed by the same function."""
    rig = SyntheticRig(plant, PAPER_EXPERIMENTS["pbvc-5dof"].goal, seed=14)
    goal = teach(rig, samples=4)
    scheme = PBVC(truth_calibration(plant), goal, "5dof")
    m = rig.measure()
    noisier = dataclasses.replace(m, std=m.std * np.where(np.arange(16) < 10, 10.0, 1.0))
    np.testing.assert_array_equal(scheme.error(noisier)[0], scheme.error(m)[0])
