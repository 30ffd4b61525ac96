"""Ticker and PeriodicThread: absolute deadlines, overrun policies, statistics, Ctrl-C, channel drops.

Timing is asserted with generous bounds only (CI VMs are noisy); the percentiles are benchmarked.
"""

import itertools
import math
import subprocess
import sys
import threading
import time
import warnings

import pytest
from microvis_rs import PeriodicThread, Tick, Ticker

STATS_KEYS = {"ticks", "overruns", "period_s", "mean_s", "p50_s", "p90_s", "p99_s", "p999_s", "max_s"}
STATS_KEYS |= {"elapsed_s", "drift_s"}


def test_ticks_stay_on_the_absolute_grid_without_drift():
    period = 0.005
    ticker = Ticker(period, count=200)
    first_wall = None
    indices = []
    for index in ticker:
        indices.append(index)
        if first_wall is None:
            first_wall, first = time.monotonic(), ticker.last
    last_wall, last = time.monotonic(), ticker.last
    assert first.index == 0 and last.index >= 199
    assert all(b > a for a, b in itertools.pairwise(indices))
    # Deadlines are start + k * period exactly (ns grid), whatever the wake-up jitter.
    assert last.deadline_s - first.deadline_s == pytest.approx(last.index * period, abs=2e-9)
    stats = ticker.stats()
    assert stats["ticks"] == 200
    assert last.index == 199 + stats["overruns"], "indices advance by one per tick plus skipped ones"
    elapsed = last_wall - first_wall
    assert last.index * period - 1e-3 <= elapsed <= last.index * period + 0.25, elapsed
    assert 0.0 <= stats["drift_s"] < 0.25
    # The tick times are CLOCK_MONOTONIC seconds, the clock of time.monotonic().
    assert 0.0 <= last_wall - last.wake_s < 0.25


def test_stats_keys_and_sanity():
    ticker = Ticker(0.002, count=30)
    empty = ticker.stats()
    assert set(empty) >= STATS_KEYS
    assert empty["ticks"] == 0 and math.isnan(empty["p99_s"])
    indices = list(ticker)
    s = ticker.stats()
    assert indices[0] == 0 and indices[-1] == 29 + s["overruns"]
    assert s["ticks"] == 30 and s["period_s"] == 0.002
    assert 0.0 <= s["p50_s"] <= s["p90_s"] <= s["p99_s"] <= s["p999_s"] <= s["max_s"] < 1.0
    assert 0.0 <= s["mean_s"] <= s["max_s"]
    assert s["elapsed_s"] == pytest.approx(ticker.last.index * 0.002 + s["drift_s"], abs=1e-9)


def test_skip_drops_missed_deadlines_and_counts_them():
    period = 0.05
    ticker = Ticker(period, overrun="skip")
    before = [ticker.wait() for _ in range(3)]
    overruns_before = ticker.stats()["overruns"]
    time.sleep(2.5 * period)  # the body overruns by more than two periods
    body_end = time.monotonic()
    after = ticker.wait()
    missed = after.index - before[-1].index - 1
    assert missed >= 2
    assert after.missed == missed
    assert ticker.stats()["overruns"] == overruns_before + missed
    # Realigned on the same grid, to the first deadline after the overrun.
    assert after.deadline_s == pytest.approx(before[0].deadline_s + after.index * period, abs=2e-9)
    assert after.deadline_s >= body_end - 1e-6
    assert after.deadline_s - body_end < period
    following = ticker.wait()
    assert following.index == after.index + 1 + following.missed


def test_catch_up_returns_missed_ticks_at_once_and_keeps_every_index():
    period = 0.05
    ticker = Ticker(period, overrun="catch_up")
    start = ticker.wait()
    time.sleep(2.5 * period)
    body_end = time.monotonic()
    late = [ticker.wait(), ticker.wait()]
    caught_up_at = time.monotonic()
    assert [t.index for t in late] == [1, 2]
    assert all(t.missed == 1 and t.lateness_s > 0 for t in late)
    assert caught_up_at - body_end < 0.5 * period, "missed ticks do not wait"
    on_time = ticker.wait()
    assert on_time.index == 3
    assert on_time.deadline_s == pytest.approx(start.deadline_s + 3 * period, abs=2e-9)
    assert ticker.stats()["overruns"] >= 2


def test_count_reset_close_and_context_manager():
    ticker = Ticker(0.001, count=5)
    assert len(list(ticker)) == 5
    assert next(ticker, None) is None, "a finished ticker stays finished"
    ticker.reset()
    assert ticker.stats()["ticks"] == 0 and ticker.last is None
    assert next(ticker) == 0, "reset starts a new grid"
    with ticker as t:
        assert t is ticker
    assert ticker.closed and next(ticker, None) is None
    assert ticker.wait() is None
    assert (ticker.period_s, ticker.overrun, ticker.count) == (0.001, "skip", 5)
    assert Ticker(0.001, spin_s=0.0).spin_s == 0.0


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"period_s": 0.0}, "period_s"),
        ({"period_s": -0.001}, "period_s"),
        ({"period_s": float("nan")}, "period_s"),
        ({"period_s": float("inf")}, "period_s"),
        ({"period_s": 1e9}, "period_s"),
        ({"period_s": 0.001, "overrun": "later"}, "overrun"),
        ({"period_s": 0.001, "spin_s": -1e-6}, "spin_s"),
        ({"period_s": 0.001, "count": 0}, "count"),
    ],
)
@pytest.mark.parametrize("cls", [Ticker, PeriodicThread])
def test_bad_loop_arguments_name_the_argument(cls, kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        cls(**kwargs)


def test_wrong_period_type_is_a_type_error():
    with pytest.raises(TypeError):
        Ticker("fast")


@pytest.mark.parametrize("wait", ["ticker", "periodic_recv"])
def test_ctrl_c_interrupts_a_long_wait(wait, send_ctrl_c):
    if wait == "ticker":
        loop = Ticker(30.0)
        next(loop)  # tick 0 is immediate; the next one is 30 s away
        blocking = loop.wait
    else:
        loop = PeriodicThread(30.0)
        loop.recv(1.0)
        blocking = loop.recv
    timer = send_ctrl_c(0.2)
    started = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        blocking()
    assert time.monotonic() - started < 2.0
    timer.join()
    loop.close()


def test_periodic_thread_ticks_in_order_then_stops_iteration():
    with PeriodicThread(0.002, overrun="catch_up", count=25) as loop:
        ticks = list(loop)
        assert not loop.running
    assert all(isinstance(t, Tick) for t in ticks)
    assert [t.index for t in ticks] == list(range(25))
    assert ticks[-1].deadline_s - ticks[0].deadline_s == pytest.approx(24 * 0.002, abs=2e-9)
    stats = loop.stats()
    assert set(stats) >= STATS_KEYS | {"dropped"}
    assert stats["ticks"] == 25 and stats["dropped"] == 0
    assert loop.recv(0.0) is None, "a finished loop has nothing more"


def test_full_channel_drops_and_counts():
    loop = PeriodicThread(0.0005, count=40, capacity=4)
    deadline = time.monotonic() + 5.0
    while loop.running and time.monotonic() < deadline:
        time.sleep(0.005)
    queued = loop.drain()
    assert len(queued) == 4
    assert loop.dropped == 36 and loop.stats()["dropped"] == 36
    assert loop.stats()["ticks"] == 40
    assert queued[0].index == 0, "the oldest ticks are kept, later ones dropped"


def test_recv_timeout_and_prompt_stop():
    loop = PeriodicThread(10.0)
    assert loop.recv(2.0).index == 0
    started = time.monotonic()
    assert loop.recv(0.1) is None
    assert 0.09 <= time.monotonic() - started < 1.0
    started = time.monotonic()
    loop.stop()
    assert time.monotonic() - started < 1.0
    assert not loop.running and loop.recv() is None
    with pytest.raises(ValueError, match=r"^timeout_s:"):
        loop.recv(-1.0)


def test_bad_channel_and_priority_arguments():
    with pytest.raises(ValueError, match=r"^capacity:"):
        PeriodicThread(0.001, capacity=0)
    with pytest.raises(ValueError, match=r"^priority:"):
        PeriodicThread(0.001, priority=100)


def test_realtime_priority_is_granted_or_warned_about():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loop = PeriodicThread(0.001, count=3, priority=10)
    refusals = [
        w for w in caught if issubclass(w.category, RuntimeWarning) and "SCHED_FIFO" in str(w.message)
    ]
    assert loop.realtime is (not refusals), "granted silently, or refused with a warning"
    assert len(list(loop)) == 3, "the loop runs either way"
    assert PeriodicThread(0.001, count=1).realtime is None


@pytest.mark.parametrize("wait", ["ticker", "periodic_recv"])
def test_waits_release_the_gil(wait):
    progress = [0]
    stop = threading.Event()

    def count():
        while not stop.is_set():
            progress[0] += 1

    if wait == "ticker":
        loop = Ticker(0.2)
        next(loop)
        blocking = loop.wait
    else:
        loop = PeriodicThread(0.2)
        loop.recv(1.0)
        blocking = loop.recv
    worker = threading.Thread(target=count)
    worker.start()
    time.sleep(0.01)
    before = progress[0]
    tick = blocking()
    during = progress[0] - before
    stop.set()
    worker.join()
    loop.close()
    assert tick.index == 1
    assert during > 1000, "another Python thread ran while the loop waited"


@pytest.mark.parametrize("leftover", ["PeriodicThread(0.001)", "Ticker(0.001)"])
def test_interpreter_exits_cleanly_with_an_open_loop(leftover):
    code = f"import microvis_rs as m; loop = m.{leftover}; next(iter(loop)); print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
