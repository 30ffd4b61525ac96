"""Edge cases at the native boundary: each once crashed, aborted or gave a wrong answer."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import microvis_rs as mv
import numpy as np
import pytest


def test_a_timeout_beyond_any_clock_waits_like_none():
    # recv(1e19) overflowed Instant and raised a Rust PanicException
    with mv.PeriodicThread(0.001, count=1) as loop:
        tick = loop.recv(1e19)
    assert tick is not None and tick.index == 0


@pytest.mark.parametrize("period", [True, False])
def test_a_bool_is_not_a_period(period):
    # Ticker(True) ran as a 1 s period
    with pytest.raises(TypeError, match=r"(?s)expected a real number, got bool.*period_s"):
        mv.Ticker(period)
    with pytest.raises(TypeError, match=r"(?s)expected a real number, got bool.*period_s"):
        mv.PeriodicThread(period)
    with pytest.raises(TypeError, match=r"(?s)got bool.*spin_s"):
        mv.Ticker(0.01, spin_s=True)


def test_step_into_names_the_dtype_and_shape_it_expects():
    # said "'ndarray' object is not an instance of 'ndarray'"
    pi = mv.IncrementalPI([1.0, 1.0], [0.5, 0.5])
    with pytest.raises(TypeError, match=r"out: expected .*float64 array of shape \(2,\), got dtype float32"):
        pi.step_into([1.0, 2.0], np.zeros(2, np.float32))
    with pytest.raises(ValueError, match=r"shape \(2,\), got shape \(3,\)"):
        pi.step_into([1.0, 2.0], np.zeros(3))
    with pytest.raises(TypeError, match=r"out: expected .* got list"):
        pi.step_into([1.0, 2.0], [0.0, 0.0])


def test_points_beyond_any_image_are_refused_not_fitted_as_nan():
    # returned Line(nan, nan) as a success
    with pytest.raises(ValueError, match="points: expected pixel coordinates within"):
        mv.fit_line_points([[1e300, -1e300], [-1e300, 1e300], [1e300, 1e300]])


def test_edge_detection_on_a_huge_image_is_refused_not_aborted():
    # 20000 x 20000 aborted the process ("memory allocation failed"): run where an abort cannot
    # take the test session down
    code = textwrap.dedent(
        """
        import numpy as np, microvis_rs as mv
        image = np.zeros((20000, 20000), np.uint8)
        try:
            mv.detect_edges(image)
        except ValueError as err:
            print(err)
        print(len(mv.detect_edges(image, roi=(0, 0, 64, 64))))
        """
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    message, points = run.stdout.splitlines()
    assert "20000 x 20000 pixels exceed the edge detector's" in message and "pass a roi" in message
    assert points == "0"
