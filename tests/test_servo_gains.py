"""PI gains: the paper's presets, the closed-loop analysis and the automatic tuning."""

import numpy as np
import pytest
from microvis_rs import paper
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS, paper_gains
from microvis_rs.servo import closed_loop_poles, steps_to_converge, tune_gains
from microvis_rs.servo.gains import simulate_error, spectral_radius


def test_presets_match_the_shipped_paper_figures():
    experiments = paper.read_figures()["experiment"]
    assert sorted(e["name"] for e in experiments) == sorted(PAPER_EXPERIMENTS)
    for e in experiments:
        ours = PAPER_EXPERIMENTS[e["name"]]
        assert ours.scheme == e["scheme"] and list(ours.dofs) == e["dofs"]
        assert [list(g) for g in ours.gains_kp_ki] == e["gains_kp_ki"]
        assert list(ours.start) == e["start"] and list(ours.goal) == e["goal"]
        assert ours.stop.translation_um == e["stop_translation_um"]
        if "stop_rotation_deg" in e:
            assert ours.stop.rotation_deg == e["stop_rotation_deg"]
        assert ours.reported_steps == e.get("reported_steps")
        assert [list(d[:3]) for d in ours.disturbances] == e.get("disturbances", [])


def test_paper_gains_poles_explain_the_reported_eight_steps():
    gains = paper_gains("ibvc-3dof")
    assert gains.kp == (0.08, 0.08, 0.06) and gains.ki == (0.56, 0.52, 0.42)
    poles = sorted(closed_loop_poles(0.08, 0.56).real)
    np.testing.assert_allclose(poles, [-0.155261, 0.515261], atol=1e-6)
    # 1.3 mm (start -> goal along X) to 10 um: 7 moves, the paper reports 8.
    assert steps_to_converge(0.08, 0.56, 1.3, 0.010) == 7
    # The recursion and the poles agree: the error ratio tends to the dominant pole.
    e = simulate_error(0.08, 0.56, 1.0, 30)
    assert e[30] / e[29] == pytest.approx(0.515261, rel=1e-5)
    with pytest.raises(ValueError, match="experiment"):
        paper_gains("ibvc-7dof")


def test_tuned_gains_are_fast_with_ten_percent_model_error():
    gains, radii = tune_gains(["tx", "ty", "tz"], model_error=0.1)
    assert radii.max() < 0.07
    for kp, ki in zip(gains.kp, gains.ki, strict=True):
        assert abs(kp) < 0.02 and ki == pytest.approx(1.0, abs=0.02)
        for gamma in (0.9, 1.0, 1.1):
            # 1.3 mm to 3 um within 3 moves wherever the true gain lies in +/-10 %.
            assert steps_to_converge(kp, ki, 1.3, 0.003, gamma=gamma) <= 3
    # The paper's gains are much slower on the same criterion.
    assert spectral_radius(0.08, 0.56, model_error=0.1) > 0.5


def test_tuning_with_a_measurement_delay_needs_the_proportional_zero():
    gains, radii = tune_gains(["tx"], model_error=0.1, delay=1)
    assert spectral_radius(0.0, 1.0, delay=1) >= 1.0, "pure integral 1 is unstable with one move of delay"
    assert radii[0] < 0.6 and gains.kp[0] > 0.02
    assert steps_to_converge(gains.kp[0], gains.ki[0], 1.3, 0.003, gamma=1.1, delay=1) < 20


@pytest.mark.parametrize("bad", [-0.1, 1.0, float("nan")])
def test_tuning_rejects_bad_model_errors(bad):
    with pytest.raises(ValueError, match="model_error"):
        tune_gains(["tx"], model_error=bad)
