"""The plant protocol: the hexapod adapter, measurement checks, exploration bounds, Broyden rollback."""

import dataclasses
import json
from types import SimpleNamespace

import numpy as np
import pytest
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.servo import (
    IBVC,
    ExplorationPlan,
    GateSettings,
    HexapodRig,
    ServoRig,
    StopCondition,
    explore,
    identify,
    teach,
)
from microvis_rs.simulation.plants import CylinderPlant, SyntheticRig
from microvis_rs.vocabulary import Measurement


class FakeHexapod:
    def __init__(self):
        self.calls = []

    def move_relative(self, delta):
        self.calls.append(("MVR", delta))

    def move_absolute(self, target):
        self.calls.append(("MOV", target))

    def position(self):
        return {"X": 0.1, "Y": 0.2, "Z": 0.3, "U": 0.01, "V": 0.0, "W": -0.02}

    def halt(self):
        self.calls.append(("HLT", None))


def _features():
    ellipse = SimpleNamespace(xc=1.0, yc=2.0)
    return SimpleNamespace(
        s=np.arange(16.0), std=np.full(16, 0.1), ellipse1=ellipse, ellipse2=SimpleNamespace(xc=3.0, yc=4.0),
        side=SimpleNamespace(edges=np.array([[5.0, 6.0], [7.0, 8.0]])),
    )  # fmt: skip


def test_hexapod_rig_maps_pose_keys_to_gcs_axes_and_assembles_measurements():
    hexapod = FakeHexapod()
    cameras = [SimpleNamespace(grab=lambda timeout, t=t: SimpleNamespace(image=np.zeros((2, 2)), timestamp=t))
               for t in (1.0, 3.0, 2.0)]  # fmt: skip
    seen = []
    rig = HexapodRig(hexapod, cameras, lambda a, b, c: seen.append((a, b, c)) or _features())
    assert isinstance(rig, ServoRig)
    rig.move_relative({"tx": 0.01, "rz": -0.02})
    rig.move_absolute({"ty": 1.0})
    rig.halt()
    assert hexapod.calls == [("MVR", {"X": 0.01, "W": -0.02}), ("MOV", {"Y": 1.0}), ("HLT", None)]
    assert rig.position() == {"tx": 0.1, "ty": 0.2, "tz": 0.3, "rx": 0.01, "ry": 0.0, "rz": -0.02}
    m = rig.measure()
    assert len(seen) == 1 and m.timestamp == 3.0 and m.truth is None
    np.testing.assert_array_equal(m.ellipse_centres, [[1, 2], [3, 4]])
    np.testing.assert_array_equal(m.edge_centres, [[5, 6], [7, 8]])
    with pytest.raises(ValueError, match="three microscopes"):
        HexapodRig(hexapod, cameras[:2], lambda *a: None)


def test_measurement_shapes_are_checked():
    with pytest.raises(ValueError, match=r"Measurement.std: expected shape \(16,\)"):
        Measurement(
            s=np.zeros(16), std=np.zeros(15), ellipse_centres=np.zeros((2, 2)), edge_centres=np.zeros((2, 2))
        )


def test_exploration_stays_inside_its_bounds_and_returns():
    rig = SyntheticRig(CylinderPlant(), noise=0.0)
    plan = ExplorationPlan(translation_mm=(0.05, 0.1), bounds={"ty": 0.06})
    exploration = explore(rig, ["tx", "ty"], plan, round_index=1)
    visited = np.array(rig.history)
    assert np.abs(visited[:, 1]).max() == pytest.approx(0.06)
    assert np.abs(visited[:, 0]).max() == pytest.approx(0.2)
    np.testing.assert_allclose(rig.pose, 0.0, atol=1e-12)
    assert exploration.ds.shape == (16, 3) and exploration.dr.shape == (2, 3)
    np.testing.assert_allclose(exploration.dr, [[0.2, 0.4, 0.0], [0.0, 0.0, 0.12]])


def test_a_broyden_update_that_fails_the_gate_is_rolled_back_and_logged(tmp_path):
    ex = PAPER_EXPERIMENTS["ibvc-3dof"]
    rig = SyntheticRig(CylinderPlant(), ex.goal, seed=15)
    goal = teach(rig)
    model = identify(rig, ex.dofs, ex.stop)
    before = model.matrix.copy()
    # Tighten the gate after identification: every update now fails it.
    model.gate = dataclasses.replace(GateSettings(), max_cond=model.cond * 0.5)
    rig.move_absolute(ex.start)
    path = tmp_path / "s.jsonl"
    result = IBVC(model, goal, broyden_alpha=1.0).run(
        rig, ex.gains, ex.stop, goal_pose=ex.goal, log_path=path
    )
    assert result.converged
    np.testing.assert_array_equal(model.matrix, before)
    events = [json.loads(line) for line in path.read_text().splitlines() if '"kind": "model"' in line]
    assert len(events) == result.steps and all("rolled back" in e["message"] for e in events)


def test_stop_condition_checks_its_values():
    with pytest.raises(ValueError, match="translation_um"):
        StopCondition(translation_um=-1.0)
    assert StopCondition(10.0, 0.02).met(np.array([0.009, -0.009, 0.019]), ["tx", "ty", "rz"])
    assert not StopCondition(10.0, 0.02).met(np.array([0.011, 0.0, 0.0]), ["tx", "ty", "rz"])
