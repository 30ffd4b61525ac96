"""Loop clock at 1 kHz: Ticker and PeriodicThread against a plain Python loop sleeping to the same
absolute deadlines, all in the same run.

Goal (issue 2): p99 lateness <= 100 us and at most a third of the Python loop's, zero drift.
Every loop skips missed deadlines (the Ticker's default policy), so a stall of the machine counts as
one late tick, not as a run of catch-up ticks. Every row is timed the same way, from outside the
loop: ``time.perf_counter()`` in the Python code that the tick hands control to (right after the
wait returns; for the PeriodicThread, right after its tick arrives through the channel), minus the
deadline ``start + k * period`` with ``start`` the deadline of tick 0 (perf_counter is
CLOCK_MONOTONIC on Linux, the loops' clock). Drift, the same for every row: the least lateness of
the last ``DRIFT_WINDOW`` ticks minus that of the first. The lower envelope is where the loop sits
on its grid: scheduling delays only ever add to it, so a loop that slips off its grid shows, and a
busy machine's late wake-ups do not. The "-fifo" variant requests SCHED_FIFO priority 50 for the
PeriodicThread (granted to root or with CAP_SYS_NICE, else it warns and runs normally).
Run: python -m pytest benches/bench_ticker.py --benchmark-enable --benchmark-only -s
(5 s per loop; with --benchmark-disable, as in the normal suite, each loop runs 0.2 s.)
Asserted with --benchmark-enable on a release build: the p99 goal, and drift <= 50 us after
5000 ticks for our loops.
"""

import math
import time
import warnings

import microvis_rs
import numpy as np
import pytest

PERIOD_S = 0.001
DRIFT_WINDOW = 1000
DRIFT_GOAL_S = 50e-6
RESULTS: dict[str, dict[str, float]] = {}


def _summary(lateness, overruns):
    window = min(DRIFT_WINDOW, len(lateness) // 4)
    drift_s = np.min(lateness[-window:]) - np.min(lateness[:window])
    return {
        "overruns": int(overruns),
        "p50_s": float(np.percentile(lateness, 50)),
        "p99_s": float(np.percentile(lateness, 99)),
        "max_s": float(np.max(lateness)),
        "drift_s": float(drift_s),
        "ticks": len(lateness),
    }


def _run_ticker(n):
    lateness = np.empty(n)
    ticker = microvis_rs.Ticker(PERIOD_S, overrun="skip", count=n)
    clock = time.perf_counter
    start = None
    for i, k in enumerate(ticker):
        now = clock()
        if start is None:
            start = ticker.last.deadline_s
        lateness[i] = now - (start + k * PERIOD_S)
    return _summary(lateness, ticker.stats()["overruns"])


def _run_python(n):
    """Sleeps to absolute deadlines and skips missed ones, as the Ticker's "skip" policy does."""
    lateness = np.empty(n)
    clock, sleep = time.perf_counter, time.sleep
    start = clock()
    k, overruns = 0, 0
    for i in range(n):
        now = clock()
        if start + k * PERIOD_S < now and i > 0:
            first_future = math.ceil((now - start) / PERIOD_S)
            overruns += first_future - k
            k = first_future
        deadline = start + k * PERIOD_S
        remaining = deadline - clock()
        if remaining > 0:
            sleep(remaining)
        now = clock()
        lateness[i] = now - deadline
        k += 1
    summary = _summary(lateness, overruns)
    summary["timer_slack_ns"] = _timer_slack_ns()
    return summary


def _timer_slack_ns():
    try:
        # per task, but only exposed for the thread-group leader: the main thread, which runs this
        with open("/proc/self/timerslack_ns") as f:
            return int(f.read())
    except OSError:
        return -1


def _run_periodic_thread(n, priority=None):
    with warnings.catch_warnings(record=True) as refused:
        warnings.simplefilter("always")
        loop = microvis_rs.PeriodicThread(PERIOD_S, count=n, capacity=n, priority=priority)
    lateness = np.empty(n)
    clock = time.perf_counter
    with loop:
        start = None
        for i, tick in enumerate(loop):
            now = clock()
            if start is None:
                start = tick.deadline_s
            lateness[i] = now - (start + tick.index * PERIOD_S)
        stats = loop.stats()
    summary = _summary(lateness[: i + 1], stats["overruns"])
    summary["dropped"] = stats["dropped"]
    summary["own_telemetry_p99_s"] = stats["p99_s"]  # the thread's wake-up, before the channel
    if priority is not None:
        summary["sched_fifo"] = bool(loop.realtime)
        for w in refused:
            print(f"\n{w.message}")
    return summary


# The baseline runs first: the Ticker sets its thread's timer slack to 1 ns (a lasting, per-thread
# setting), and the baseline should run as a plain Python loop would, with the default slack.
LOOPS = {
    "python-sleep": _run_python,
    "microvis-ticker": _run_ticker,
    "microvis-thread": _run_periodic_thread,
    "microvis-thread-fifo": lambda n: _run_periodic_thread(n, priority=50),
}


@pytest.mark.benchmark(group="ticker-1khz")
@pytest.mark.parametrize("impl", list(LOOPS))
def test_loop_lateness(benchmark, impl):
    if not benchmark.disabled and microvis_rs.BUILD_PROFILE != "release":
        pytest.skip("timing goals apply to release builds")
    seconds = 0.2 if benchmark.disabled else 5.0
    n = round(seconds / PERIOD_S)
    result = benchmark.pedantic(LOOPS[impl], args=(n,), rounds=1, iterations=1)
    assert result["ticks"] == n
    if "dropped" in result:
        assert result["dropped"] == 0
    assert abs(result["drift_s"]) < 0.05, "absolute deadlines: drift stays bounded"
    benchmark.extra_info.update(result)
    RESULTS[impl] = result
    print(
        f"\n{impl}: p50 {result['p50_s'] * 1e6:.1f} us, p99 {result['p99_s'] * 1e6:.1f} us, "
        f"max {result['max_s'] * 1e6:.1f} us, drift {result['drift_s'] * 1e6:.1f} us over {n} ticks"
    )
    if not benchmark.disabled and impl != "python-sleep":
        drift = abs(result["drift_s"])
        assert drift <= DRIFT_GOAL_S, f"{impl}: drift {drift * 1e6:.1f} us after {n} ticks > 50 us"
    # The goal compares two loops of this run: checked by whichever of the two runs second.
    pair = {"microvis-ticker", "python-sleep"}
    if not benchmark.disabled and impl in pair and pair <= set(RESULTS):
        ours, python = RESULTS["microvis-ticker"]["p99_s"], RESULTS["python-sleep"]["p99_s"]
        assert ours <= 100e-6, f"Ticker p99 {ours * 1e6:.1f} us > 100 us"
        assert ours <= python / 3, f"Ticker p99 {ours * 1e6:.1f} us > Python's {python * 1e6:.1f} us / 3"
