"""Continuous servo tick at 15, 30 and 100 Hz while another Python thread holds the GIL (issue 13).

Both loops do the same work with the same native calls, per tick: take the newest frame triple
from a latest-wins slot, track the 16 features (``FeatureTracker``'s core), ``e = G (s* - s)``,
the PI step with its per-tick clamp, target += du. Frames (the rendered scene, full 2448 x 2048
views, two poses alternating) are pushed by a Python thread half a period before each deadline,
as a camera callback would. A third Python thread spins in pure Python the whole time, holding
the GIL but for the interpreter's switch interval (5 ms).

- ``microvis-continuous``: :class:`microvis_rs._native.ContinuousServo`, the tick on its own Rust
  thread without the GIL; Python pushes frames and reads the decisions.
- ``microvis-continuous-fifo``: the same with SCHED_FIFO priority 50 for the loop thread (granted
  to root or with CAP_SYS_NICE, else it warns and runs normally), so that on a busy machine the
  other processes' threads do not delay it either.
- ``python-loop`` (the careful baseline): a ``Ticker`` loop in Python doing the tick with
  ``FeatureTracker.update`` (GIL released inside), numpy for ``G ds`` and ``IncrementalPI.step``.

Figures (both loops timed on CLOCK_MONOTONIC; ours by the engine, the baseline by
``time.perf_counter()``): the tick's lateness, when the loop wakes with the features and control
in the loop, minus its deadline (the Ticker's lateness, the goal's figure), and the lateness of the
control decision, when the new target is known (wake + frame + features + control; the work
itself takes milliseconds on full frames, so this one measures the work as much as the clock).
Also reported: ticks without a new frame,
missed deadlines (counted from the first command: the first triple's full-frame acquisition
overruns by design), decisions dropped.
Run: python -m pytest benches/bench_continuous.py --benchmark-enable --benchmark-only -s
Asserted with --benchmark-enable on a release build (goals of issue 13): our tick lateness p99 <=
1 ms at each rate, no decision dropped, and no missed deadline at the cameras' rate (15 Hz; at
100 Hz the work on full frames, 4-9 ms, nearly fills the 10 ms period, and a late one is counted).
With --benchmark-disable each row runs 10 ticks.
"""

import threading
import time
import warnings

import microvis_rs
import numpy as np
import pytest
from microvis_rs import _native
from microvis_rs.simulation.cameras import GRAS_50S5M_FPS
from microvis_rs.simulation.scene import Scene
from microvis_rs.vocabulary import feature_difference

RATES_HZ = (15, 30, 100)
TICKS = 200
GOAL_P99_S = 1e-3
POSES = ((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), (0.004, -0.003, 0.002, 0.0, 0.0, 0.0))
RESULTS: dict[str, dict[str, float]] = {}


@pytest.fixture(scope="module")
def triples():
    scene = Scene()
    return [tuple(scene.render(i, np.array(p), seed=i, noise=True) for i in (1, 2, 3)) for p in POSES]


@pytest.fixture(scope="module")
def control(triples):
    """A 3-DOF control matrix on the selected features (x1, y1, x2, y2 and the side view's x0, y0)
    and a goal 10 um from the first pose."""
    s = np.asarray(microvis_rs.measure_features(*triples[0]).s)
    g = np.zeros((3, 16))
    g[0, 14], g[1, 0], g[2, 1] = 1e-3, 1e-3, 1e-3
    return g, s + 10.0


class GilHog:
    """A pure-Python spinning thread (holds the GIL but for the switch interval)."""

    def __init__(self):
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)

    def _spin(self):
        x = 0
        while not self.stop.is_set():
            x += 1

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()


class Camera:
    """Pushes the triples alternately, half a period before each deadline of the grid from
    ``start_s``, through ``push(img1, img2, img3, exposure_s)``."""

    def __init__(self, triples, push, period_s):
        self.triples, self.push, self.period_s = triples, push, period_s
        self.start_s = 0.0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        k = 1
        while not self.stop.is_set():
            due = self.start_s + (k - 0.5) * self.period_s
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            images = self.triples[k % 2]
            self.push(*images, time.monotonic())
            k = max(k + 1, int((time.monotonic() - self.start_s) / self.period_s + 0.5) + 1)

    def start(self, start_s):
        self.start_s = start_s
        self.thread.start()

    def close(self):
        self.stop.set()
        self.thread.join()


def _summary(lateness, wake, work, no_frame, missed, dropped):
    lateness, wake = np.asarray(lateness), np.asarray(wake)
    return {
        "ticks": len(lateness),
        "p50_s": float(np.percentile(lateness, 50)),
        "p99_s": float(np.percentile(lateness, 99)),
        "max_s": float(np.max(lateness)),
        "wake_p50_s": float(np.percentile(wake, 50)),
        "wake_p99_s": float(np.percentile(wake, 99)),
        "work_p50_s": float(np.percentile(work, 50)) if work else float("nan"),
        "no_frame": int(no_frame),
        "missed": int(missed),
        "dropped": int(dropped),
    }


def _run_continuous(triples, control, period_s, ticks, priority=None):
    g, goal = control
    with warnings.catch_warnings(record=True) as refused:
        warnings.simplefilter("always")
        servo = _native.ContinuousServo(
            g,
            goal,
            [0.0] * 3,
            [0.5] * 3,
            [0.01] * 3,
            [0.0] * 3,
            period_s=period_s,
            watchdog_periods=1000,
            priority=priority,
        )
    for w in refused:
        print(f"\n{w.message}")
    camera = Camera(triples, servo.push, period_s)
    lateness, wake, work, no_frame, missed = [], [], [], 0, 0
    try:
        while True:  # the deadline grid of the engine: from its first decision
            first = servo.recv(timeout_s=5.0)
            assert first, "the loop publishes from its first tick"
            if any(d["status"] == "no-frame" for d in first):
                break
        start = first[-1]["deadline_s"] - first[-1]["index"] * period_s
        camera.start(start)
        while len(lateness) < ticks:
            for d in servo.recv(timeout_s=5.0):
                if d["acquired"]:
                    continue
                if lateness or d["status"] == "command":  # count from the first command
                    lateness.append(d["lateness_s"])
                    wake.append(d["wake_lateness_s"])
                    if d["status"] == "command":
                        work.append(d["lateness_s"] - d["wake_lateness_s"])
                    no_frame += d["status"] == "no-frame"
                    missed += d["missed"]
                assert d["status"] in ("command", "no-frame"), servo.failure
    finally:
        camera.close()
        servo.stop()
    return _summary(lateness[:ticks], wake[:ticks], work, no_frame, missed, servo.dropped)


def _run_python(triples, control, period_s, ticks):
    g, goal = control
    tracker = microvis_rs.FeatureTracker(parallel=False)
    pi = microvis_rs.IncrementalPI([0.0] * 3, [0.5] * 3, [0.01] * 3)
    slot_lock = threading.Lock()
    slot: list = [None]

    def push(img1, img2, img3, exposure_s):
        with slot_lock:
            slot[0] = (img1, img2, img3, exposure_s)

    camera = Camera(triples, push, period_s)
    ticker = microvis_rs.Ticker(period_s, overrun="skip")
    target = np.zeros(3)
    lateness, wake, work, no_frame, missed, clock = [], [], [], 0, 0, time.perf_counter
    push(*triples[0], time.monotonic())
    start = None
    try:
        for k in ticker:
            woke = clock()
            if start is None:
                start = ticker.last.deadline_s
                camera.start(start)
            deadline = start + k * period_s
            with slot_lock:
                newest, slot[0] = slot[0], None
            if lateness:
                missed += ticker.last.missed
            if newest is None:
                if lateness:
                    no_frame += 1
                    lateness.append(clock() - deadline)
                    wake.append(woke - deadline)
            else:
                features = tracker.update(*newest[:3])
                e = g @ feature_difference(goal, np.asarray(features.s))
                target += pi.step(e)
                if k > 0:
                    lateness.append(clock() - deadline)
                    wake.append(woke - deadline)
                    work.append(lateness[-1] - wake[-1])
            if len(lateness) >= ticks:
                break
    finally:
        camera.close()
    return _summary(lateness, wake, work, no_frame, missed, 0)


LOOPS = {
    "python-loop": _run_python,
    "microvis-continuous": _run_continuous,
    "microvis-continuous-fifo": lambda *args: _run_continuous(*args, priority=50),
}


@pytest.mark.benchmark(group="continuous-tick")
@pytest.mark.parametrize("rate_hz", RATES_HZ)
@pytest.mark.parametrize("impl", list(LOOPS))
def test_decision_lateness_with_the_gil_held(benchmark, triples, control, impl, rate_hz):
    if not benchmark.disabled and microvis_rs.BUILD_PROFILE != "release":
        pytest.skip("timing goals apply to release builds")
    ticks = 10 if benchmark.disabled else TICKS
    with GilHog():
        result = benchmark.pedantic(
            LOOPS[impl], args=(triples, control, 1.0 / rate_hz, ticks), rounds=1, iterations=1
        )
    assert result["ticks"] == ticks
    benchmark.extra_info.update(result)
    RESULTS[f"{impl}@{rate_hz}"] = result
    print(
        f"\n{impl} at {rate_hz} Hz: tick (wake) lateness p50 {result['wake_p50_s'] * 1e3:.3f} ms, "
        f"p99 {result['wake_p99_s'] * 1e3:.3f} ms; decision lateness p50 {result['p50_s'] * 1e3:.3f} ms, "
        f"p99 {result['p99_s'] * 1e3:.3f} ms, max {result['max_s'] * 1e3:.3f} ms "
        f"(work: frame + features + control, median {result['work_p50_s'] * 1e3:.3f} ms); "
        f"{result['no_frame']} ticks without a new frame, {result['missed']} missed deadlines, "
        f"{result['dropped']} dropped"
    )
    if not benchmark.disabled and impl.startswith("microvis-continuous"):
        p99 = result["wake_p99_s"]
        assert p99 <= GOAL_P99_S, f"tick lateness p99 {p99 * 1e3:.3f} ms > 1 ms at {rate_hz} Hz"
        if rate_hz == GRAS_50S5M_FPS:
            assert result["missed"] == 0, "no control tick dropped at the camera rate"
        assert result["dropped"] == 0
