"""The paper's figures ship inside the package (``microvis_rs/data/paper.toml``) and every figure
the code uses comes from that one copy."""

from importlib import resources
from pathlib import Path

import microvis_rs
import numpy as np
import pytest
from microvis_rs import paper
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.experiments.report import REPORTED_FINAL
from microvis_rs.simulation.hexapod_emulator import HexapodConfig
from microvis_rs.simulation.plants import PAPER_HOMOGRAPHIES, CylinderPlant
from microvis_rs.simulation.scene import Scene


def test_the_figures_are_a_resource_of_the_installed_package():
    resource = resources.files("microvis_rs").joinpath(paper.RESOURCE)
    assert resource.is_file()
    package = Path(microvis_rs.__file__).resolve().parent
    assert Path(str(resource)).resolve().is_relative_to(package)
    figures = paper.read_figures()
    assert {"optics", "robot", "features", "experiment", "jacobian"} <= set(figures)
    assert paper.read_figures() is not figures  # a fresh parse: callers cannot change the shared copy


def test_homographies_of_the_plant_and_the_scene_are_the_shipped_ones():
    shipped = paper.read_figures()["optics"]["homography"]
    for i in (1, 2, 3):
        expected = np.array(shipped[f"H{i}"])
        np.testing.assert_array_equal(paper.HOMOGRAPHIES[f"m{i}"], expected)
        np.testing.assert_array_equal(PAPER_HOMOGRAPHIES[f"m{i}"], expected)
        np.testing.assert_array_equal(CylinderPlant().microscopes[f"m{i}"].h, expected)
        np.testing.assert_array_equal(Scene().microscopes[i - 1].homography, expected)
    with pytest.raises(ValueError, match="read-only"):
        paper.HOMOGRAPHIES["m1"][0, 0] = 0.0


def test_optics_robot_and_features_are_the_shipped_ones():
    figures = paper.read_figures()
    optics, robot = figures["optics"], figures["robot"]
    scene = Scene()
    assert [scene.width, scene.height] == optics["sensor_px"]
    assert [m.depth_of_field_mm for m in scene.microscopes] == optics["depth_of_field_mm"]
    assert [m.paper_flip for m in scene.microscopes] == optics["flip_horizontal"]
    repeatability = HexapodConfig().repeatability
    np.testing.assert_allclose(repeatability[:3], np.array(robot["repeatability_translation_um"]) * 1e-3)
    np.testing.assert_allclose(
        np.radians(repeatability[3:]) * 1e6, robot["repeatability_rotation_urad"], rtol=1e-12
    )
    assert list(microvis_rs.FEATURE_NAMES[:16]) == figures["features"]["order"]


def test_experiments_and_reported_results_are_the_shipped_ones():
    table = paper.read_figures()["experiment"]
    assert [e["name"] for e in table] == list(PAPER_EXPERIMENTS)
    for e in table:
        ours = PAPER_EXPERIMENTS[e["name"]]
        assert (ours.scheme, list(ours.dofs)) == (e["scheme"], e["dofs"])
        assert (list(ours.start), list(ours.goal)) == (e["start"], e["goal"])
        assert [list(g) for g in ours.gains_kp_ki] == e["gains_kp_ki"]
        assert ours.stop.translation_um == e["stop_translation_um"]
        assert ours.stop.rotation_deg == e.get("stop_rotation_deg", 0.02)
        assert ours.reported_steps == e.get("reported_steps")
        assert [list(d) for d in ours.disturbances] == [
            [*d, 0.0, 0.0, 0.0] for d in e.get("disturbances", [])
        ]
        assert REPORTED_FINAL[e["name"]] == e.get("reported_final_after_each", [e.get("reported_final")])


def test_the_published_jacobians_are_the_shipped_ones():
    jacobians = paper.read_figures()["jacobian"]
    assert sorted(paper.JACOBIANS) == ["eq25_3dof", "eq27_5dof"]
    for name, rows in jacobians.items():
        np.testing.assert_array_equal(paper.JACOBIANS[name], np.array(rows))
    assert paper.JACOBIANS["eq25_3dof"].shape == (16, 3) and paper.JACOBIANS["eq27_5dof"].shape == (16, 5)
