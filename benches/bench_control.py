"""PI step call overhead from Python: ours against the same law in numpy and in plain Python.

Goal (issue 2): <= 1 us per ``IncrementalPI.step`` call with a float64 array in and out.
Run: python -m pytest benches/bench_control.py --benchmark-enable --benchmark-only
"""

import microvis_rs
import numpy as np
import pytest

DOF = 6
KP = np.linspace(0.2, 0.7, DOF)
KI = np.linspace(0.05, 0.1, DOF)
LIMIT = 0.01
GOAL_S = 1e-6


class NumpyPI:
    """The law as a numpy user writes it."""

    def __init__(self, kp, ki, limit):
        self.kp, self.ki, self.limit = np.asarray(kp, float), np.asarray(ki, float), float(limit)
        self.prev = np.zeros_like(self.kp)

    def step(self, e):
        e = np.asarray(e, dtype=float)
        du = self.kp * (e - self.prev) + self.ki * e
        np.clip(du, -self.limit, self.limit, out=du)
        self.prev = e.copy()
        return du


class PlainPI:
    """The law in plain Python on lists."""

    def __init__(self, kp, ki, limit):
        self.kp, self.ki, self.limit = list(kp), list(ki), float(limit)
        self.prev = [0.0] * len(self.kp)

    def step(self, e):
        lim = self.limit
        du = [
            min(max(p * (x - q) + i * x, -lim), lim)
            for p, i, x, q in zip(self.kp, self.ki, e, self.prev, strict=True)
        ]
        self.prev = list(e)
        return du


def _steppers():
    ours = microvis_rs.IncrementalPI(KP, KI, limit=LIMIT)
    out = np.empty(DOF)
    return {
        "microvis-step": ours.step,
        "microvis-step_into": lambda e: ours.step_into(e, out) or out,
        "numpy": NumpyPI(KP, KI, LIMIT).step,
        "python": PlainPI(KP, KI, LIMIT).step,
    }


@pytest.mark.benchmark(group="pi-step-6dof")
@pytest.mark.parametrize("impl", ["microvis-step", "microvis-step_into", "numpy", "python"])
def test_pi_step(benchmark, impl):
    step = _steppers()[impl]
    e = np.random.default_rng(1).normal(0.0, 0.02, DOF)
    e_in = e.tolist() if impl == "python" else e
    du = benchmark(step, e_in)
    # Parity: the same first step from a fresh controller, whatever was benchmarked before.
    want = NumpyPI(KP, KI, LIMIT).step(e)
    np.testing.assert_allclose(_steppers()[impl](e_in), want, rtol=0, atol=1e-15)
    assert len(du) == DOF
    if benchmark.disabled:
        return
    if microvis_rs.BUILD_PROFILE != "release":
        pytest.skip("timing goals apply to release builds")
    median = benchmark.stats.stats.median
    benchmark.extra_info["median_us"] = median * 1e6
    print(f"\n{impl}: median {median * 1e9:.0f} ns per call")
    if impl == "microvis-step":
        assert median <= GOAL_S, f"PI step {median * 1e9:.0f} ns > 1 us goal"
