"""One control step's computation, through our stack against the same in numpy, in the same run.

- ``fixed-L``: the IBVC step with the gated Jacobian (the default, no Broyden): the predicted pose
  error ``e = G (s* - s)`` (``IBVC.error``: wrapped feature difference, one matrix-vector product)
  and ``microvis_rs.IncrementalPI.step`` (PI law + clamp), against numpy doing the same.
- ``broyden``: the whole step with the Broyden update of ``L`` (``IBVC(broyden_alpha=...)``): the
  rank-one update from the last move, the condition gate on the updated ``L_n`` (cond, rank,
  smallest singular value), the new control matrix (its pinv), ``e = G (s* - s)`` and the PI step;
  against a careful numpy user's step, which gets the gate's figures and the pinv from one SVD.
Run: python -m pytest benches/bench_servo.py --benchmark-enable --benchmark-only
"""

import math

import microvis_rs
import numpy as np
import pytest
from microvis_rs.servo import IBVC, JacobianModel
from microvis_rs.servo.ibvc import GateSettings
from microvis_rs.vocabulary import Measurement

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
ALPHA = 0.5
DU = np.array([0.004, -0.003, 0.002, 0.005, -0.004])  # the last move
AFTER = Measurement(
    s=CURRENT.s + L @ (1.2 * DU), std=STD, ellipse_centres=np.zeros((2, 2)), edge_centres=np.zeros((2, 2))
)


def wrapped(d):
    d[ANGLES] = np.remainder(d[ANGLES] + math.pi, 2 * math.pi) - math.pi
    return d


class NumpyStep:
    """The fixed-L step as a numpy user writes it."""

    def __init__(self):
        self.g = TOL[:, None] * np.linalg.pinv(NORMALISED) / STD[None, :]
        self.kp, self.ki, self.limit = np.array(KP), np.array(KI), np.array(LIMIT)
        self.prev = np.zeros(5)

    def pi(self, e):
        du = np.clip(self.kp * (e - self.prev) + self.ki * e, -self.limit, self.limit)
        self.prev = e
        return du

    def __call__(self):
        return self.pi(self.g @ wrapped(GOAL.s - CURRENT.s))


class NumpyBroydenStep(NumpyStep):
    """The Broyden step as a careful numpy user writes it: one SVD for the gate and the pinv."""

    def __init__(self):
        super().__init__()
        self.ln = NORMALISED.copy()
        self.gate = GateSettings()
        self.accepted = 0

    def __call__(self):
        ds = wrapped(AFTER.s - CURRENT.s) / STD
        dr = DU / TOL
        ln = self.ln + ALPHA * np.outer(ds - self.ln @ dr, dr) / (dr @ dr)
        u, sv, vt = np.linalg.svd(ln, full_matrices=False)
        rank = int(np.sum(sv > sv[0] * max(ln.shape) * np.finfo(float).eps))
        if rank == len(sv) and sv[0] / sv[-1] <= self.gate.max_cond and sv[-1] >= self.gate.min_observability:
            self.ln, self.accepted = ln, self.accepted + 1
            self.g = TOL[:, None] * ((vt.T / sv) @ u.T) / STD[None, :]
        return self.pi(self.g @ wrapped(GOAL.s - AFTER.s))


class OurStep:
    def __init__(self):
        model = JacobianModel(DOFS, L.copy(), STD, np.ones(16, bool), TOL, 1.0, np.ones(5), np.zeros(5))
        self.scheme = IBVC(model, GOAL)
        self.pi = microvis_rs.IncrementalPI(KP, KI, LIMIT)

    def __call__(self):
        e, _ = self.scheme.error(CURRENT)
        return self.pi.step(e)


class OurBroydenStep(OurStep):
    """``IBVC.update`` (Broyden, gate, control matrix) then ``IBVC.error`` and the PI step."""

    def __init__(self):
        super().__init__()
        self.scheme = IBVC(self.scheme.model, GOAL, broyden_alpha=ALPHA)
        self.rolled_back = 0

    def __call__(self):
        if self.scheme.update(CURRENT, AFTER, DU) is not None:
            self.rolled_back += 1
        e, _ = self.scheme.error(AFTER)
        return self.pi.step(e)


IMPLEMENTATIONS = {
    ("microvis_rs", "fixed-L"): OurStep,
    ("numpy", "fixed-L"): NumpyStep,
    ("microvis_rs", "broyden"): OurBroydenStep,
    ("numpy", "broyden"): NumpyBroydenStep,
}


@pytest.mark.parametrize("impl", ["microvis_rs", "numpy"])
@pytest.mark.parametrize("variant", ["fixed-L", "broyden"])
def test_control_step(benchmark, impl, variant):
    benchmark.group = f"servo-step-{variant}"
    step = IMPLEMENTATIONS[impl, variant]()
    reference = IMPLEMENTATIONS["numpy", variant]()
    # Same figures from both before timing (a benchmark of a wrong step is worthless), twice: the
    # second step also checks the first update's L.
    for _ in range(2):
        np.testing.assert_allclose(step(), reference(), rtol=1e-9, atol=1e-12)
    du = benchmark(step)
    assert du.shape == (5,)
    if variant == "broyden":  # every update passed the gate, so every step did the whole work
        if impl == "numpy":
            assert step.accepted >= 3
        else:
            assert step.rolled_back == 0
            assert not np.allclose(step.scheme.model.matrix, L)
