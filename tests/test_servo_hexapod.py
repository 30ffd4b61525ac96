"""IBVC and PBVC through the real device layer: ``microvis_rs.io.open_hexapod("sim://")`` (pipython
over TCP to the GCS emulator: relative moves, wait on target, safety limits, repeatability error,
minimum increment) wrapped in :class:`HexapodRig`. The cameras are stand-ins whose feature
measurement is the scene geometry at the emulator's true pose plus noise (no images yet)."""

import numpy as np
import pytest
from microvis_rs import io
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.io.safety import SafetyLimits
from microvis_rs.servo import IBVC, PBVC, HexapodRig, StopCondition, identify, teach, tune_gains
from microvis_rs.simulation.hexapod_emulator import HexapodConfig
from microvis_rs.simulation.plants import CylinderPlant
from microvis_rs.vocabulary import pose_dict
from servo_fixtures import truth_calibration

EX3 = PAPER_EXPERIMENTS["ibvc-3dof"]


class FeatureCameras:
    """Three cameras that 'see' the plant at the emulator's true pose."""

    def __init__(self, plant, emulator, seed=0):
        self.plant, self.emulator, self.rng = plant, emulator, np.random.default_rng(seed)
        self.cameras = [self] * 3

    def grab(self, timeout_s):
        from microvis_rs.io import Frame

        return Frame(image=np.zeros((1, 1), np.uint8), timestamp=0.0)

    def features(self, *_images):
        from types import SimpleNamespace

        m = self.plant.measure(np.asarray(self.emulator.true_pose()))
        s = m.s + self.rng.normal(0.0, 1.0, 16) * m.std
        edges = m.edge_centres + self.rng.normal(0.0, 1.0, (2, 2)) * m.std[14] * np.sqrt(2)
        s[14:16] = edges.mean(axis=0)
        return SimpleNamespace(
            s=s,
            std=m.std,
            ellipse1=SimpleNamespace(xc=s[0], yc=s[1]),
            ellipse2=SimpleNamespace(xc=s[5], yc=s[6]),
            side=SimpleNamespace(edges=edges),
        )


@pytest.fixture
def rig():
    config = HexapodConfig.preset(
        "fast", velocity_mm_s=20.0, max_velocity_mm_s=20.0, reference_time_s=0.01, seed=3
    )
    limits = SafetyLimits(max_step_mm=0.5, max_step_deg=0.5, workspace={"X": (-2.0, 2.0)})
    hexapod = io.open_hexapod("sim://", limits=limits, emulator_config=config)
    cameras = FeatureCameras(CylinderPlant(), hexapod.emulator)
    yield HexapodRig(hexapod, cameras.cameras, cameras.features, truth=hexapod.emulator.true_pose)
    hexapod.close()


def _go(rig, pose):
    rig.move_absolute(pose_dict(pose))


def test_rig_takes_the_hexapods_limits(rig):
    assert rig.max_step["tx"] == 0.5 and rig.max_step["rz"] == 0.5
    assert rig.workspace["tx"] == (-2.0, 2.0), "the soft limit given"
    assert set(rig.workspace) == {"tx", "ty", "tz", "rx", "ry", "rz"}, "the controller's ranges elsewhere"


def test_ibvc_3dof_on_the_emulated_hexapod(rig):
    stop = StopCondition(5.0)
    _go(rig, EX3.goal)
    goal = teach(rig, samples=4)
    model = identify(rig, EX3.dofs, stop)
    gains, _ = tune_gains(model.dofs)
    _go(rig, EX3.start)
    result = IBVC(model, goal).run(rig, gains, stop, goal_pose=EX3.goal)
    assert result.converged, result.message
    # The 1.3 mm X move is clamped to the hexapod's 0.5 mm step limit: 3 clamped moves, then 1-2 more.
    commands = np.array([r.command for r in result.history])
    assert np.max(np.abs(commands)) == pytest.approx(0.5)
    assert result.steps <= 6
    # Truth includes the hexapod's repeatability error (2 um in X and Y).
    assert np.all(np.abs(result.final_truth_error) < 0.008)
    np.testing.assert_allclose(result.history.records[-1].position[:3], EX3.goal[:3], atol=0.008)


def test_pbvc_3dof_on_the_emulated_hexapod_truth_calibration(rig):
    ex = PAPER_EXPERIMENTS["pbvc-3dof"]
    stop = StopCondition(5.0)
    _go(rig, ex.goal)
    scheme = PBVC(truth_calibration(CylinderPlant()), teach(rig, samples=4), ex.dofs)
    _go(rig, ex.start)
    result = scheme.run(rig, tune_gains(scheme.dofs)[0], stop, goal_pose=ex.goal)
    assert result.converged and result.steps <= 6
    assert np.all(np.abs(result.final_truth_error) < 0.008)
