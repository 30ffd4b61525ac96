"""The tuned servo on the full realistic preset (rendered rig, --quick; BENCHMARKS.md, "The servo on
the realistic preset"): the clear-plane calibration finds the sphere under the illumination
gradient and the vignetting; the Jacobian's gate passes with the ellipses weighted by their
noise-only std, the occlusion's bias bound apart; and the end-face fit beside the holder's jaw
repeats (the jaw-edge points at the ends of the rim's gap trimmed): PBVC 3 DOF and both schemes
in 5 DOF reach the goal, and the precision mode positions below a micrometre. Before the trim,
microscope 3's fit was bistable (0.33 px apart in y2, ~3 um of ty through the 30 mm rod), and the
5-DOF runs stopped ~3 um / 0.006 deg off.
"""

from __future__ import annotations

import json
from importlib import resources

import pytest
from microvis_rs.cli import main
from microvis_rs.experiments.precision import rim_biased_features
from microvis_rs.vocabulary import FEATURE_NAMES

GOAL_UM, GOAL_DEG = 3.0, 0.005  # the goal for the tuned gains


def rig_file(tmp_path):
    text = resources.files("microvis_rs").joinpath("rigs/sim.toml").read_text(encoding="utf-8")
    path = tmp_path / "rig.toml"
    path.write_text(text + '\n[scene]\npreset = "realistic"\n', encoding="utf-8")
    return path


@pytest.mark.parametrize("experiment", ["pbvc-3dof", "ibvc-5dof", "pbvc-5dof"])
def test_a_tuned_run_on_the_realistic_preset_reaches_the_goal(tmp_path, experiment):
    out = tmp_path / "run"
    argv = ["servo", "--rig", str(rig_file(tmp_path)), "--experiment", experiment, "--gains", "tuned"]
    assert main([*argv, "--quick", "--out", str(out)]) == 0
    (result,) = [
        json.loads(line) for line in (out / "results.jsonl").read_text(encoding="utf-8").splitlines()
    ]
    assert result["converged"], result["message"]
    # Against the taught pose (the sweep's criterion): the nominal goal adds the hexapod's arrival
    # error when the goal was taught.
    assert max(abs(v) for v in result["final_error_taught_um"]) <= GOAL_UM, result["final_error_taught_um"]
    assert max(abs(v) for v in result["final_error_taught_deg"]) <= GOAL_DEG, result["final_error_taught_deg"]
    run = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert run["rig"]["scene"]["preset"] == "realistic"
    # The budget names the biased fits: end-face features only, some always on the full preset.
    biased = rim_biased_features(result["budget"])
    assert biased and set(biased) <= set(FEATURE_NAMES[:10]), biased


@pytest.mark.parametrize("experiment", ["ibvc-5dof", "pbvc-5dof"])
def test_the_precision_mode_positions_below_a_micrometre_on_the_realistic_preset(tmp_path, experiment):
    """Issue 18's goal, 5 DOF, tuned gains, [run] precision, the full preset: <= 1 um
    and <= 0.002 deg from the taught goal (the true pose the servo was shown), within 2x the
    predicted floor, <= 8 iterations."""
    config = tmp_path / "precision.toml"
    config.write_text("[run]\nprecision = true\n", encoding="utf-8")
    out = tmp_path / "run"
    rig = rig_file(tmp_path)
    argv = [
        "servo",
        "--rig",
        str(rig),
        "--config",
        str(config),
        "--experiment",
        experiment,
        "--gains",
        "tuned",
    ]
    assert main([*argv, "--quick", "--out", str(out)]) == 0
    (result,) = [
        json.loads(line) for line in (out / "results.jsonl").read_text(encoding="utf-8").splitlines()
    ]
    budget = result["budget"]
    assert result["converged"] and budget["final_approach"] and result["iterations"] <= 8, result["message"]
    error, floor = budget["final_true_error"], budget["predicted_floor"]  # um for tx..tz, deg for rx, rz
    assert max(abs(v) for v in error[:3]) <= 1.0 and max(abs(v) for v in error[3:]) <= 0.002, error
    assert all(abs(e) <= 2.0 * f for e, f in zip(error, floor, strict=True)), (error, floor)
