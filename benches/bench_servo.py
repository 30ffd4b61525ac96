"""One control step's computation, through our stack against the same in numpy, in the same run.

- ``fixed-L``: the IBVC step with the gated Jacobian (the default, no Broyden): the predicted pose
  error ``e = G (s* - s)`` (``IBVC.error``: wrapped feature difference, one matrix-vector product)
  and ``microvis_rs.IncrementalPI.step`` (PI law + clamp), against numpy doing the same.
- ``pinv-each-step``: with the Broyden update ``L`` changes every step, so ``pinv(L_n)`` is
  recomputed (``microvis_rs.pinv``, 16 x 5) before ``L^+ e``, PI and clamp; against
  ``numpy.linalg.pinv``. Skipped while the native ``pinv`` is not built.
Run: python -m pytest benches/bench_servo.py --benchmark-enable --benchmark-only
"""

import math

import microvis_rs
import numpy as np
import pytest
from microvis_rs.servo import IBVC, JacobianModel, Measurement

DOFS = ("tx", "ty", "tz", "rx", "rz")
RNG = np.random.default_rng(0)
L = RNG.normal(0.0, 100.0, (16, 5))
STD = np.full(16, 0.05)
TOL = np.array([0.015, 0.015, 0.015, 0.02, 0.02])
KP, KI, LIMIT = [0.05, 0.06, 0.05, 0.06, 0.07], [0.6, 0.7, 0.8, 0.8, 0.45], [1.0, 1.0, 1.0, 1.0, 1.0]
ANGLES = np.array([4, 9, 11, 13])
GOAL = Measurement(
    s=RNG.normal(1000.0, 10.0, 16), std=STD, ellipse_centres=np.zeros((2, 2)), edge_centres=np.zeros((2, 2))
)
CURRENT = Measurement(
    s=GOAL.s + RNG.normal(0, 1, 16), std=STD, ellipse_centres=np.zeros((2, 2)), edge_centres=np.zeros((2, 2))
)
NORMALISED = L / STD[:, None] * TOL[None, :]


def _numpy_pinv_control_matrix():
    return TOL[:, None] * np.linalg.pinv(NORMALISED) / STD[None, :]


class NumpyStep:
    """The same step as a numpy user writes it."""

    def __init__(self, recompute_pinv):
        self.recompute = recompute_pinv
        self.g = _numpy_pinv_control_matrix()
        self.kp, self.ki, self.limit = np.array(KP), np.array(KI), np.array(LIMIT)
        self.prev = np.zeros(5)

    def __call__(self, s, s_star):
        g = TOL[:, None] * np.linalg.pinv(NORMALISED) / STD[None, :] if self.recompute else self.g
        d = s_star - s
        d[ANGLES] = np.remainder(d[ANGLES] + math.pi, 2 * math.pi) - math.pi
        e = g @ d
        du = np.clip(self.kp * (e - self.prev) + self.ki * e, -self.limit, self.limit)
        self.prev = e
        return du


class OurStep:
    def __init__(self, recompute_pinv):
        self.recompute = recompute_pinv
        model = JacobianModel(DOFS, L.copy(), STD, np.ones(16, bool), TOL, 1.0, np.ones(5), np.zeros(5))
        self.model = model
        self.scheme = IBVC(model, GOAL) if not recompute_pinv else None
        self.pi = microvis_rs.IncrementalPI(KP, KI, LIMIT)
        self.d = np.empty(16)

    def __call__(self, s, s_star):
        if self.recompute:
            g = TOL[:, None] * microvis_rs.pinv(NORMALISED) / STD[None, :]
            d = s_star - s
            d[ANGLES] = np.remainder(d[ANGLES] + math.pi, 2 * math.pi) - math.pi
            return self.pi.step(g @ d)
        e, _ = self.scheme.error(CURRENT)
        return self.pi.step(e)


IMPLEMENTATIONS = {"microvis_rs": OurStep, "numpy": NumpyStep}


@pytest.mark.parametrize("impl", sorted(IMPLEMENTATIONS))
@pytest.mark.parametrize("variant", ["fixed-L", "pinv-each-step"])
def test_control_step(benchmark, monkeypatch, impl, variant):
    recompute = variant == "pinv-each-step"
    if impl == "microvis_rs" and recompute and not hasattr(microvis_rs, "pinv"):
        pytest.skip("microvis_rs.pinv is not built yet (branch linalg)")
    if impl == "microvis_rs" and not recompute and not hasattr(microvis_rs, "pinv"):
        # IBVC builds its control matrix with the native pinv once; numpy's stands in until it lands.
        monkeypatch.setattr(microvis_rs, "pinv", lambda a, rtol=None: np.linalg.pinv(a), raising=False)
    benchmark.group = f"servo-step-{variant}"
    step = IMPLEMENTATIONS[impl](recompute)
    reference = NumpyStep(recompute)
    # Same figures from both before timing (a benchmark of a wrong step is worthless).
    np.testing.assert_allclose(
        step(CURRENT.s.copy(), GOAL.s), reference(CURRENT.s.copy(), GOAL.s), rtol=1e-9, atol=1e-12
    )
    du = benchmark(step, CURRENT.s.copy(), GOAL.s)
    assert du.shape == (5,)
