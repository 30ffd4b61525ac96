"""IBVC on the synthetic plants: exploration, the condition gate, feature selection, convergence."""

import numpy as np
import pytest
from microvis_rs.experiments.paper_experiments import EXPERIMENTS, PAPER_EXPERIMENTS
from microvis_rs.experiments.rigs import SCENE_NOISE_PX
from microvis_rs.servo import (
    IBVC,
    ExplorationPlan,
    JacobianRejected,
    StopCondition,
    identify,
    jacobian_from_matrix,
    steps_to_converge,
    teach,
    tune_gains,
)
from microvis_rs.simulation.plants import CylinderPlant, LinearPlant, SyntheticRig
from microvis_rs.vocabulary import DOF_MASKS, POSE_KEYS
from servo_fixtures import EQ25, EQ27, plant_jacobian


def _columns(dofs):
    return [POSE_KEYS.index(d) for d in dofs]


@pytest.mark.parametrize("name", ["ibvc-3dof", "ibvc-5dof"])
def test_paper_gains_on_a_linear_plant_take_the_predicted_steps(name):
    """Noise-free linear plant with the paper's sensitivities: the identified Jacobian is exact, the
    DOFs decouple, and the step count is the slowest DOF's of the scalar analysis."""
    ex = PAPER_EXPERIMENTS[name]
    rig = SyntheticRig(LinearPlant(plant_jacobian(CylinderPlant())), ex.goal, noise=0.0)
    goal = teach(rig)
    model = identify(rig, ex.dofs, ex.stop)
    np.testing.assert_allclose(rig.pose, ex.goal, atol=1e-12, err_msg="exploration returns to its start")
    rig.move_absolute(ex.start)
    result = IBVC(model, goal).run(rig, ex.gains, ex.stop, goal_pose=ex.goal)
    e0 = (np.array(ex.goal) - np.array(ex.start))[_columns(ex.dofs)]
    tol = ex.stop.tolerances(ex.dofs)
    predicted = max(
        steps_to_converge(kp, ki, abs(e), t) if e else 0
        for kp, ki, e, t in zip(ex.gains.kp, ex.gains.ki, e0, tol, strict=True)
    )
    assert result.converged and result.reason == "stop-condition"
    assert result.steps == predicted and result.iterations == predicted + 1
    # The paper counts control iterations (initial error to the first one inside the tolerance).
    assert abs(result.iterations - ex.reported_steps) <= 2
    assert np.all(np.abs(result.final_truth_error) < tol)


@pytest.mark.parametrize("dofs", ["3dof", "5dof"])
def test_tuned_gains_on_the_noisy_cylinder_plant(dofs):
    ex = PAPER_EXPERIMENTS[f"ibvc-{dofs}"]
    stop = StopCondition(2.5, 0.004)  # the goal's 3 um / 0.005 deg less the estimate's noise
    # The rendered features' noise (with margin, as the scene plant has): 0.05 px would make a
    # 0.004 deg step invisible, and the gate would rightly refuse the 5-DOF Jacobian.
    rig = SyntheticRig(CylinderPlant(**SCENE_NOISE_PX), ex.goal, seed=3)
    goal = teach(rig, samples=4)
    model = identify(rig, dofs, stop)
    assert model.cond < 100
    # Near-circular end faces: their orientation is noise, and is not used.
    assert "theta1" not in model.selected_names and "x1" in model.selected_names
    gains, _ = tune_gains(model.dofs, model_error=0.1)
    rig.move_absolute(ex.start)
    result = IBVC(model, goal).run(rig, gains, stop, goal_pose=ex.goal)
    assert result.converged and result.iterations <= 5
    truth = result.final_truth_error
    translations = [d.startswith("t") for d in model.dofs]
    assert np.all(np.abs(truth[translations]) <= 0.003)
    rotations = ~np.array(translations)
    assert np.all(np.abs(truth[rotations]) <= 0.005)
    assert result.history.records[-1].cond == pytest.approx(model.cond)


@pytest.mark.parametrize("error", ["x0.9", "x1.1", "elements"])
def test_ten_percent_jacobian_error_and_broyden_still_converge(error, tmp_path):
    ex = PAPER_EXPERIMENTS["ibvc-5dof"]
    rig = SyntheticRig(CylinderPlant(), ex.goal, seed=4)
    goal = teach(rig, samples=4)
    model = identify(rig, ex.dofs, ex.stop)
    if error == "elements":  # each element off by up to 10 %
        model.matrix *= 1.0 + np.random.default_rng(13).uniform(-0.1, 0.1, model.matrix.shape)
    else:
        model.matrix *= float(error[1:])
    gains, _ = tune_gains(model.dofs, model_error=0.1)
    for alpha in (None, 0.5):
        before = model.matrix.copy()
        log = tmp_path / f"broyden-{alpha}.jsonl"
        rig.move_absolute(ex.start)
        result = IBVC(model, goal, broyden_alpha=alpha).run(
            rig, gains, ex.stop, goal_pose=ex.goal, log_path=log
        )
        assert result.converged and result.steps <= 6, alpha
        rolled_back = [line for line in log.read_text().splitlines() if '"kind": "model"' in line]
        if alpha is None:
            np.testing.assert_array_equal(model.matrix, before)
        else:  # one update after each move: at least one passed the gate and changed L
            assert len(rolled_back) < result.steps, rolled_back
            assert np.abs(model.matrix - before).max() > 1e-6 * np.abs(before).max()


def test_robustness_sweep_of_random_start_poses():
    ex = PAPER_EXPERIMENTS["ibvc-5dof"]
    rig = SyntheticRig(CylinderPlant(), ex.goal, seed=5)
    goal = teach(rig, samples=4)
    model = identify(rig, ex.dofs, ex.stop)
    gains, _ = tune_gains(model.dofs, model_error=0.1)
    rng = np.random.default_rng(6)
    steps = []
    for _ in range(50):
        start = np.array(ex.goal) + np.concatenate([rng.uniform(-1.0, 1.0, 3), rng.uniform(-0.5, 0.5, 3)])
        start[4] = 0.0
        rig.move_absolute(start)
        result = IBVC(model, goal).run(rig, gains, ex.stop, goal_pose=ex.goal)
        assert result.converged, result.message
        assert np.all(np.abs(result.final_truth_error) < ex.stop.tolerances(ex.dofs) * 1.5)
        steps.append(result.steps)
    assert max(steps) <= 6


@pytest.mark.parametrize(
    ("matrix", "name", "why"), [(EQ27, "ibvc-5dof", "cond"), (EQ25, "ibvc-3dof", "noise sigmas")]
)
def test_the_gate_refuses_the_papers_published_jacobians(matrix, name, why):
    """With this rig's feature noise and each experiment's own tolerances. Eq. 27 fails on the
    condition number (6e4 > 1e3); eq. 25 on observability (0.94 sigma per 10 um step < 1)."""
    ex = PAPER_EXPERIMENTS[name]
    std = CylinderPlant().measure(np.zeros(6)).std
    with pytest.raises(JacobianRejected, match=why) as info:
        jacobian_from_matrix(matrix, std, ex.dofs, ex.stop)
    assert info.value.reason == "ill-conditioned-jacobian"


def test_the_gate_accepts_the_true_jacobian_of_the_same_rig():
    plant = CylinderPlant()
    std = plant.measure(np.zeros(6)).std
    model = jacobian_from_matrix(
        plant_jacobian(plant)[:, _columns(DOF_MASKS["5dof"])], std, "5dof", StopCondition(15, 0.02)
    )
    assert model.cond < 100 and model.singular_values[-1] > 1.0


def _backlash_plant(threshold_deg):
    """rz acts on the part only beyond a backlash of +/-threshold around 0 (a weak DOF that small
    exploratory motions do not see)."""
    linear = LinearPlant(plant_jacobian(CylinderPlant()))

    def measure(pose):
        pose = np.array(pose, float)
        pose[5] = np.sign(pose[5]) * max(abs(pose[5]) - threshold_deg, 0.0)
        return linear.measure(pose)

    return measure


def test_the_gate_adds_exploration_with_larger_amplitudes():
    rig = SyntheticRig(_backlash_plant(0.15), noise=0.0)
    model = identify(rig, "5dof", StopCondition(15, 0.02), plan=ExplorationPlan(rotation_deg=(0.05, 0.1)))
    assert model.rounds == 2, "0.05 and 0.1 deg do not move the part; 0.2 deg does"


def test_a_dof_that_stays_invisible_is_refused_and_nothing_moves_after():
    rig = SyntheticRig(_backlash_plant(10.0), noise=0.0)
    with pytest.raises(JacobianRejected, match="after 3 exploration rounds"):
        identify(rig, "5dof", StopCondition(15, 0.02))
    assert rig.halts == 1
    np.testing.assert_allclose(rig.pose, 0.0, atol=1e-12)
    moves = len(rig.moves)
    assert moves == 3 * sum(len(ExplorationPlan().amplitudes(d, 0)) * 3 for d in DOF_MASKS["5dof"])


def test_converges_again_after_each_disturbance():
    """The paper's two pushes (section IV.D, run there with PBVC; "similar" IBVC runs not printed)."""
    ex = EXPERIMENTS["ibvc-3dof-disturbance"]
    assert ex.scheme == "ibvc" and ex.disturbances == EXPERIMENTS["pbvc-3dof-disturbance"].disturbances
    rig = SyntheticRig(CylinderPlant(), ex.goal, seed=11)
    goal = teach(rig, samples=4)
    scheme = IBVC(identify(rig, ex.dofs, ex.stop), goal)
    rig.move_absolute(ex.start)
    assert scheme.run(rig, ex.gains, ex.stop, goal_pose=ex.goal).converged
    for push in ex.disturbances:
        rig.disturb(push)
        result = scheme.run(rig, ex.gains, ex.stop, goal_pose=ex.goal)
        assert result.converged and result.steps >= 3
        assert np.all(np.abs(result.final_truth_error) < 1.5 * ex.stop.tolerances(ex.dofs))
