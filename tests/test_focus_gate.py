"""Focus gating: a rendered view too defocused to trust halts the servo (reason ``defocused``)
before any move; views inside the depth of field pass."""

from __future__ import annotations

import numpy as np
import pytest
from microvis_rs.experiments.paper_experiments import EXPERIMENTS
from microvis_rs.experiments.rigs import open_experiment_rig
from microvis_rs.io.rig import load_rig
from microvis_rs.servo import Gains, StopCondition, run_servo
from microvis_rs.servo.focus import FocusGate, ViewDefocused

GOAL = np.array(EXPERIMENTS["ibvc-3dof"].goal, float)


class _NeverAsked:
    """An error source the servo must not reach: the defocused view is refused before."""

    dofs = ("tx", "ty", "tz")

    def error(self, measurement):
        raise AssertionError("the servo acted on a defocused view")

    def update(self, before, after, du):
        raise AssertionError("the servo acted on a defocused view")


@pytest.fixture
def taught_rig():
    rig = open_experiment_rig(load_rig(), "rendered")
    rig.move_to(GOAL)
    rig.rig.measure()
    rig.rig.focus_gate.teach()
    yield rig
    rig.close()


def test_a_view_inside_the_depth_of_field_passes_and_one_beyond_it_is_refused(taught_rig):
    gate = taught_rig.rig.focus_gate
    inside, beyond = GOAL + [0.0, 0.2, 0.0, 0.0, 0.0, 0.0], GOAL + [0.0, 0.9, 0.0, 0.0, 0.0, 0.0]  # noqa: RUF005
    blur = {
        name: taught_rig.scene.ground_truth(p)["blur_sigma"]
        for name, p in (("goal", GOAL), ("beyond", beyond))
    }
    assert blur["beyond"][0] > 2.5 * blur["goal"][0]  # the end faces out of the depth of field
    taught_rig.move_to(inside)
    taught_rig.rig.measure()
    assert min(np.array(gate.last) / gate.reference) > 0.9
    taught_rig.move_to(beyond)
    with pytest.raises(ViewDefocused, match=r"microscope 1 \(end face 1\) is too defocused to trust: "):
        taught_rig.rig.measure()
    ratios = np.array(gate.last) / gate.reference
    assert ratios[0] < 0.4 and ratios[2] < 0.4 and ratios[1] > 0.9, ratios


def test_the_servo_halts_on_a_defocused_view_and_does_not_move(taught_rig, tmp_path):
    taught_rig.move_to(GOAL + [0.0, 0.9, 0.0, 0.0, 0.0, 0.0])  # noqa: RUF005
    gains = Gains(("tx", "ty", "tz"), (0.5,) * 3, (0.5,) * 3, "test")
    result = run_servo(
        taught_rig.rig, _NeverAsked(), gains, StopCondition(3.0, 0.005), log_path=tmp_path / "s.jsonl"
    )
    assert (result.status, result.reason, result.steps) == ("halted", "defocused", 0)
    assert "step 0: defocused: microscope 1 (end face 1) is too defocused to trust" in result.message
    assert result.history.records == []  # nothing measured reached the servo, nothing was sent


def test_no_gating_before_the_goal_is_taught_and_bad_thresholds():
    gate = FocusGate()
    assert gate.reference is None
    with pytest.raises(ValueError, match="min_ratio: expected a fraction in"):
        FocusGate(min_ratio=1.5)
    with pytest.raises(ValueError, match="three positive scores"):
        gate.teach([1.0, 0.0, 2.0])
