"""The step history: in memory and as JSON lines flushed each step; interrupted logs read back."""

import json

import numpy as np
import pytest
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.servo import IBVC, History, StepRecord, identify, read_history, teach
from microvis_rs.simulation.plants import CylinderPlant, SyntheticRig


def _record(step, **extra):
    return StepRecord(
        step=step,
        time_s=0.1 * step,
        features=[1.0] * 16,
        feature_error=[0.5] * 16,
        error=[0.1, 0.2, 0.3],
        command=[0.01, 0.02, 0.03],
        position=[0.0] * 6,
        **extra,
    )


def test_each_step_is_on_disk_before_the_next(tmp_path):
    path = tmp_path / "run" / "steps.jsonl"
    history = History(path, {"scheme": "ibvc"})
    for k in range(3):
        history.append(_record(k, cond=float("inf")))
        lines = path.read_text().splitlines()
        assert len(lines) == k + 2, "header + every step so far, flushed"
    assert json.loads(lines[0])["kind"] == "header" and json.loads(lines[0])["scheme"] == "ibvc"
    assert json.loads(lines[1])["cond"] is None, "inf is not JSON: written as null"
    history.finish("converged", "stop-condition")
    back = read_history(path)
    assert [r.step for r in back] == [0, 1, 2] and back.end["status"] == "converged"
    assert back.header["software_version"]


def test_a_torn_last_line_is_skipped_and_a_torn_middle_line_is_an_error(tmp_path):
    path = tmp_path / "steps.jsonl"
    history = History(path)
    for k in range(4):
        history.append(_record(k))
    history.close()
    text = path.read_text()
    path.write_text(text[: len(text) - 40])  # killed mid-write
    back = read_history(path)
    assert [r.step for r in back] == [0, 1, 2] and back.end is None
    lines = text.splitlines()
    lines[2] = lines[2][:10]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=":3: not a JSON line"):
        read_history(path)


def test_a_real_run_logs_features_errors_commands_timings_and_truth(tmp_path):
    ex = PAPER_EXPERIMENTS["ibvc-3dof"]
    rig = SyntheticRig(CylinderPlant(), ex.goal, seed=12)
    goal = teach(rig)
    model = identify(rig, ex.dofs, ex.stop)
    rig.move_absolute(ex.start)
    path = tmp_path / "steps.jsonl"
    result = IBVC(model, goal).run(rig, ex.gains, ex.stop, goal_pose=ex.goal, log_path=path)
    back = read_history(path)
    assert len(back) == len(result.history) == result.steps + 1
    for ours, theirs in zip(result.history, back, strict=True):
        assert ours == theirs
    first = back.records[0]
    assert len(first.features) == 16 and len(first.feature_error) == 16
    np.testing.assert_allclose(first.truth, ex.start, atol=1e-12)
    np.testing.assert_allclose(first.truth_error, np.subtract(ex.start, ex.goal)[:3], atol=1e-12)
    assert first.measure_s >= 0 and first.compute_s > 0 and first.move_s > 0
    # The commands sent add up to the distance travelled (the synthetic actuator is exact).
    travelled = np.subtract(back.records[-1].truth, first.truth)[:3]
    np.testing.assert_allclose(back.column("command").sum(axis=0), travelled, atol=1e-12)
    assert back.header["scheme"] == "ibvc" and back.header["kp"] == list(ex.gains.kp)
    assert back.end["status"] == "converged"
