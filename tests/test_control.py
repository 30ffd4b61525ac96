"""IncrementalPI: the paper's eq. 15 against a plain-Python reference, and its argument checks."""

import microvis_rs
import numpy as np
import pytest
from microvis_rs import IncrementalPI


class ReferencePI:
    """du(k) = Kp (e(k) - e(k-1)) + Ki e(k), e(-1) = 0, clamp to +/-limit (docs/conventions.md)."""

    def __init__(self, kp, ki, limit=None):
        self.kp, self.ki = list(kp), list(ki)
        if limit is None or np.ndim(limit) == 1:
            self.limit = limit
        else:
            self.limit = [limit] * len(self.kp)
        self.prev = [0.0] * len(self.kp)

    def step(self, e):
        du = [kp * (ek - pk) + ki * ek for kp, ki, ek, pk in zip(self.kp, self.ki, e, self.prev, strict=True)]
        if self.limit is not None:
            du = [min(max(d, -lim), lim) for d, lim in zip(du, self.limit, strict=True)]
        self.prev = list(e)
        return du


@pytest.mark.parametrize("dof", [1, 3, 5, 6, 16])
@pytest.mark.parametrize("limit_kind", ["none", "scalar", "per_axis"])
def test_matches_reference_on_random_sequences(dof, limit_kind):
    rng = np.random.default_rng(dof * 10 + len(limit_kind))
    kp = rng.uniform(0.0, 2.0, dof)
    ki = rng.uniform(0.0, 1.0, dof)
    limit = {"none": None, "scalar": 0.3, "per_axis": rng.uniform(0.05, 1.0, dof)}[limit_kind]
    ours, ref = IncrementalPI(kp, ki, limit), ReferencePI(kp, ki, limit)
    clamped = 0
    for e in rng.normal(0.0, 1.0, (200, dof)):
        du = ours.step(e)
        want = ref.step(e.tolist())
        np.testing.assert_allclose(du, want, rtol=0, atol=1e-15)
        assert du.tolist() == want, "same operations in the same order give identical doubles"
        if limit is not None:
            clamped += int(np.sum(np.abs(du) == np.broadcast_to(limit, dof)))
    assert ours.steps == 200
    np.testing.assert_array_equal(ours.previous_error, e)
    if limit is not None:
        assert clamped > 0, "the clamp was exercised"


def test_hand_computed_steps_and_reset():
    pi = IncrementalPI([0.5, 2.0], [0.25, 1.0])
    assert pi.step([1.0, -2.0]).tolist() == [0.75, -6.0]
    assert pi.step([0.5, -1.0]).tolist() == [-0.125, 1.0]
    pi.reset()
    assert pi.steps == 0
    np.testing.assert_array_equal(pi.previous_error, [0.0, 0.0])
    assert pi.step([1.0, -2.0]).tolist() == [0.75, -6.0]


def test_every_input_form_gives_the_same_step():
    forms = [
        np.array([1.0, -2.0, 3.0]),
        [1.0, -2.0, 3.0],
        (1, -2, 3),
        np.array([1, -2, 3], dtype=np.int32),
        np.array([1.0, 9.0, -2.0, 9.0, 3.0, 9.0])[::2],  # strided view
        np.array([1.0, -2.0, 3.0], dtype=np.float32),
    ]
    results = []
    for e in forms:
        pi = IncrementalPI([1.0, 0.5, 0.25], [0.1, 0.2, 0.3], limit=[5.0, 5.0, 5.0])
        results.append(pi.step(e).tolist())
    assert all(r == results[0] for r in results)


def test_step_returns_a_fresh_float64_array_and_step_into_fills_out():
    pi = IncrementalPI([1.0, 1.0], [0.5, 0.5])
    first, second = pi.step(np.array([1.0, 2.0])), pi.step(np.array([1.0, 2.0]))
    assert first.dtype == np.float64 and first.shape == (2,)
    assert first.tolist() == [1.5, 3.0] and second.tolist() == [0.5, 1.0]
    out = np.full(2, np.nan)
    twin = IncrementalPI([1.0, 1.0], [0.5, 0.5])
    twin.step_into(np.array([1.0, 2.0]), out)
    assert out.tolist() == first.tolist()
    with pytest.raises(ValueError, match="out"):
        twin.step_into([1.0, 2.0], np.zeros(3))
    with pytest.raises(TypeError):
        twin.step_into([1.0, 2.0], np.zeros(2, dtype=np.float32))
    read_only = np.zeros(2)
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match="out"):
        twin.step_into([1.0, 2.0], read_only)
    assert twin.steps == 1, "refused calls do not step"


def test_properties_report_the_configuration():
    pi = IncrementalPI([1.0, 2.0, 3.0], (0.1, 0.2, 0.3), limit=0.5)
    assert pi.kp.tolist() == [1.0, 2.0, 3.0]
    assert pi.ki.tolist() == [0.1, 0.2, 0.3]
    assert pi.limit.tolist() == [0.5, 0.5, 0.5]
    assert pi.dof == len(pi) == 3
    assert IncrementalPI([1.0], [1.0]).limit is None
    assert "IncrementalPI" in repr(pi)
    assert microvis_rs.IncrementalPI is IncrementalPI


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"kp": [], "ki": []}, "kp"),
        ({"kp": [1.0] * 17, "ki": [1.0] * 17}, "kp"),
        ({"kp": [1.0, 2.0], "ki": [1.0]}, "ki"),
        ({"kp": [np.nan], "ki": [1.0]}, "kp"),
        ({"kp": [1.0], "ki": [np.inf]}, "ki"),
        ({"kp": [[1.0]], "ki": [1.0]}, "kp"),
        ({"kp": [1.0], "ki": [1.0], "limit": 0.0}, "limit"),
        ({"kp": [1.0], "ki": [1.0], "limit": -1}, "limit"),
        ({"kp": [1.0], "ki": [1.0], "limit": [1.0, 2.0]}, "limit"),
        ({"kp": [1.0], "ki": [1.0], "limit": float("nan")}, "limit"),
    ],
)
def test_bad_construction_names_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        IncrementalPI(**kwargs)


def test_bad_types_are_type_errors():
    with pytest.raises(TypeError, match="kp"):
        IncrementalPI(["a"], [1.0])
    pi = IncrementalPI([1.0, 1.0], [1.0, 1.0])
    with pytest.raises(TypeError, match="e"):
        pi.step(["x", "y"])


@pytest.mark.parametrize(
    "e",
    [[1.0], [1.0, 2.0, 3.0], [np.nan, 0.0], np.array([0.0, np.inf]), [[1.0, 2.0]], [1e308, 0.0]],
)
def test_bad_error_vectors_are_refused_and_leave_the_state(e):
    pi = IncrementalPI([2.0, 1.0], [1.0, 1.0])
    pi.step([0.5, 0.5])
    with pytest.raises(ValueError, match=r"^e:"):
        pi.step(e)
    assert pi.steps == 1
    np.testing.assert_array_equal(pi.previous_error, [0.5, 0.5])


@pytest.mark.parametrize("limit", [0.5, 1, np.float64(0.5), np.int64(1), np.float32(0.5), np.array(0.5)])
def test_scalar_limits_of_any_kind_apply_to_every_axis(limit):
    pi = IncrementalPI([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], limit=limit)
    assert pi.limit.tolist() == [float(limit)] * 3
    assert pi.step([5.0, -5.0, 0.1]).tolist() == [float(limit), -float(limit), 0.1]


def test_step_into_may_overwrite_its_own_input():
    x = np.array([1.0, 2.0])
    IncrementalPI([1.0, 1.0], [0.5, 0.5]).step_into(x, x)
    assert x.tolist() == [1.5, 3.0]
