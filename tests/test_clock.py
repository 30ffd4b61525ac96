"""The rig clock: the wall clock sleeps, the virtual clock skips the wait but counts compute."""

import time

import pytest
from microvis_rs.clock import WALL_CLOCK, RigClock, VirtualClock


def test_virtual_sleep_advances_without_sleeping():
    clock = VirtualClock(start=100.0)
    t0, w0 = clock.now(), time.perf_counter()
    clock.sleep(3600.0)
    assert time.perf_counter() - w0 < 0.5
    assert clock.now() - t0 == pytest.approx(3600.0, abs=0.5)
    assert clock.skipped_s == 3600.0


def test_virtual_clock_counts_compute_time():
    clock = VirtualClock()
    t0 = clock.now()
    time.sleep(0.05)  # stands for compute: real time passes on the virtual clock too
    assert clock.now() - t0 >= 0.05


def test_sleep_until_reaches_the_deadline():
    clock = VirtualClock()
    clock.sleep_until(clock.now() + 2.0)
    assert clock.now() >= 2.0
    before = clock.skipped_s
    clock.sleep_until(clock.now() - 1.0)  # in the past: nothing to wait for
    assert clock.skipped_s == before


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_virtual_sleep_refuses_nan_and_inf(bad):
    with pytest.raises(ValueError, match="sleep"):
        VirtualClock().sleep(bad)


def test_both_clocks_are_rig_clocks():
    assert isinstance(WALL_CLOCK, RigClock) and not WALL_CLOCK.virtual
    assert isinstance(VirtualClock(), RigClock) and VirtualClock().virtual
    with pytest.raises(ValueError, match="start"):
        VirtualClock(start=float("nan"))


def test_virtual_sleep_until_one_deadline_from_many_threads_advances_once():
    import threading

    clock = VirtualClock()
    deadline = clock.now() + 5.0
    threads = [threading.Thread(target=clock.sleep_until, args=(deadline,)) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert deadline <= clock.now() < deadline + 0.5  # not 8 x 5 s
    assert clock.skipped_s == pytest.approx(5.0, abs=0.5)
