"""Bad situations: the loop halts the hexapod, says why, and leaves the log intact."""

import json

import numpy as np
import pytest
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.servo import (
    IBVC,
    GateSettings,
    GoalOutsideWorkspace,
    History,
    JacobianRejected,
    LoopSettings,
    check_goal,
    identify,
    read_history,
    teach,
    tune_gains,
)
from microvis_rs.simulation.plants import CylinderPlant, LinearPlant, SyntheticRig

EX = PAPER_EXPERIMENTS["ibvc-3dof"]


def _prepared(**rig_options):
    rig = SyntheticRig(CylinderPlant(), EX.goal, seed=11, **rig_options)
    goal = teach(rig)
    model = identify(rig, EX.dofs, EX.stop)
    rig.move_absolute(EX.start)
    return rig, IBVC(model, goal)


def _log_kinds(path):
    return [json.loads(line)["kind"] for line in path.read_text().splitlines()]


def test_feature_lost_mid_run(tmp_path):
    rig, scheme = _prepared()
    rig.lose_feature_after = rig.measurements + 3
    log = tmp_path / "steps.jsonl"
    result = scheme.run(rig, EX.gains, EX.stop, goal_pose=EX.goal, log_path=log)
    assert (result.status, result.reason) == ("halted", "feature-lost")
    assert "microscope 3" in result.message and rig.halts == 1
    assert result.steps == 3 and len(result.history) == 3 and result.iterations == 3
    history = read_history(log)
    assert [r.step for r in history.records] == [0, 1, 2]
    assert history.end["reason"] == "feature-lost" and history.end["steps"] == 3
    assert history.records[0].truth_error is not None


def test_divergence_from_a_sign_error_halts(tmp_path):
    rig, scheme = _prepared()
    rig.actuator_scale[:] = -1.0  # the hexapod moves the other way than the model says
    result = scheme.run(rig, EX.gains, EX.stop, goal_pose=EX.goal, log_path=tmp_path / "s.jsonl")
    assert (result.status, result.reason) == ("halted", "diverging") and rig.halts == 1
    sizes = [np.max(np.abs(r.error)) for r in result.history]
    assert all(b > a for a, b in zip(sizes[-4:], sizes[-3:], strict=False))
    assert _log_kinds(tmp_path / "s.jsonl")[-1] == "end"


def test_goal_outside_the_workspace_is_refused_before_moving():
    workspace = {"tx": (-0.5, 0.5)}
    rig = SyntheticRig(CylinderPlant(), EX.start)
    with pytest.raises(GoalOutsideWorkspace, match=r"tx = -0\.6"):
        check_goal(EX.goal, workspace)
    assert rig.moves == []


def test_a_move_leaving_the_workspace_halts():
    rig, scheme = _prepared()
    result = scheme.run(rig, EX.gains, EX.stop, goal_pose=EX.goal, workspace={"tx": (-0.4, 1.0)})
    assert (result.status, result.reason) == ("halted", "outside-workspace") and rig.halts == 1
    assert "tx" in result.message
    assert rig.pose[0] >= -0.4, "the refused move was not sent"


def test_a_safety_refusal_of_the_rig_halts():
    rig, scheme = _prepared()
    rig.workspace = {"tz": (0.0, 0.2)}
    result = scheme.run(rig, EX.gains, EX.stop, goal_pose=EX.goal)
    assert (result.status, result.reason) == ("halted", "safety") and rig.halts == 1
    assert "move refused" in result.message


def test_an_interrupt_halts_logs_and_propagates(tmp_path):
    rig, scheme = _prepared()
    calls = {"n": 0}
    measure = rig.measure

    def interrupted():
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return measure()

    rig.measure = interrupted
    with pytest.raises(KeyboardInterrupt):
        scheme.run(rig, EX.gains, EX.stop, goal_pose=EX.goal, log_path=tmp_path / "s.jsonl")
    assert rig.halts == 1
    history = read_history(tmp_path / "s.jsonl")
    assert len(history.records) == 2 and history.end["status"] == "aborted"


def test_max_steps_without_convergence_halts():
    rig, scheme = _prepared()
    gains, _ = tune_gains(EX.dofs)
    slow = type(gains)(gains.dofs, (0.0,) * 3, (0.05,) * 3)
    result = scheme.run(rig, slow, EX.stop, goal_pose=EX.goal, settings=LoopSettings(max_steps=4))
    assert (result.status, result.steps, result.iterations, rig.halts) == ("max-steps", 4, 5, 1)
    assert len(result.history) == 5 and result.history.records[-1].command == [0.0, 0.0, 0.0]


def test_mismatched_gains_are_refused():
    rig, scheme = _prepared()
    with pytest.raises(ValueError, match="gains"):
        scheme.run(rig, PAPER_EXPERIMENTS["ibvc-5dof"].gains, EX.stop)


def test_a_jacobian_refused_by_the_gate_halts_says_why_and_logs_each_round(tmp_path):
    """A DOF that no exploration amplitude makes visible: singular L, refused after every round."""
    rig = SyntheticRig(LinearPlant(np.zeros((16, 6))), noise=0.0)
    log = tmp_path / "explore.jsonl"
    history = History(log, {"phase": "explore"})
    with pytest.raises(JacobianRejected, match="after 3 exploration rounds") as info:
        identify(rig, EX.dofs, EX.stop, history=history)
    assert info.value.reason == "ill-conditioned-jacobian" and rig.halts == 1
    history.close()
    events = [json.loads(line) for line in log.read_text().splitlines()]
    rounds = [e for e in events if e["kind"] == "exploration"]
    assert [e["round"] for e in rounds] == [0, 1, 2] and not any(e["accepted"] for e in rounds)
    assert all("no feature is both precise and observable" in e["message"] for e in rounds)
    np.testing.assert_allclose(rig.pose, 0.0, atol=1e-12)


def test_a_broyden_update_that_fails_the_gate_is_rolled_back_and_logged(tmp_path):
    rig, scheme = _prepared()
    model = scheme.model
    # A gate a little tighter than the identified matrix's own condition (a Jacobian that has
    # drifted to the gate's edge): an update that does not improve it is refused.
    model.gate = GateSettings(max_cond=model.cond * 0.999)
    ibvc = IBVC(model, scheme.goal, broyden_alpha=1.0)
    before = model.matrix.copy()
    log = tmp_path / "s.jsonl"
    result = ibvc.run(rig, EX.gains, EX.stop, goal_pose=EX.goal, log_path=log)
    assert result.converged, result.message
    events = [json.loads(line) for line in log.read_text().splitlines()]
    rolled = [e for e in events if e["kind"] == "model"]
    prefix = "rolled back: ill-conditioned-jacobian: Broyden update: cond"
    assert rolled and all(e["message"].startswith(prefix) for e in rolled)
    if len(rolled) == result.steps:  # one update per move: all refused, the model is untouched
        np.testing.assert_array_equal(model.matrix, before)


def test_a_dof_limit_clamps_that_dof_only():
    """E.g. a move along microscopes 1 and 3's optical axis kept within their depth of field."""
    rig, scheme = _prepared()
    settings = LoopSettings(dof_limits={"ty": 0.05})
    assert settings.limits(EX.dofs).tolist() == [1.0, 0.05, 1.0]
    result = scheme.run(rig, EX.gains, EX.stop, goal_pose=EX.goal, settings=settings)
    assert result.converged
    commands = np.array([r.command for r in result.history.records])
    assert np.max(np.abs(commands[:, 1])) == pytest.approx(0.05) and np.max(np.abs(commands[:, 0])) > 0.5
