"""Type stubs of the Rust extension (checked against the built module by mypy's stubtest)."""

from collections.abc import Sequence
from types import TracebackType
from typing import Any, Literal, final

import numpy as np
import numpy.typing as npt

# PyO3 records every added name in the module's __all__; stubtest compares it with this list.
__all__ = [
    "BUILD_PROFILE",
    "FeatureNotFound",
    "IncrementalPI",
    "PeriodicThread",
    "Tick",
    "Ticker",
    "__version__",
    "render_ellipse_image",
    "render_polygon_image",
    "render_shapes",
]
__version__: str
BUILD_PROFILE: str

class FeatureNotFound(RuntimeError): ...

# --- control: PI law and loop clocks -------------------------------------------------------------

_Vector = npt.ArrayLike
_Overrun = Literal["skip", "catch_up"]

@final
class IncrementalPI:
    """du(k) = Kp (e(k) - e(k-1)) + Ki e(k), e(-1) = 0, each du[i] clamped to +/-limit[i]."""

    def __new__(
        cls, kp: _Vector, ki: _Vector, limit: float | Sequence[float] | npt.ArrayLike | None = None
    ) -> IncrementalPI: ...
    def step(self, e: _Vector) -> npt.NDArray[np.float64]: ...
    def step_into(self, e: _Vector, out: npt.NDArray[np.float64]) -> None: ...
    def reset(self) -> None: ...
    @property
    def kp(self) -> npt.NDArray[np.float64]: ...
    @property
    def ki(self) -> npt.NDArray[np.float64]: ...
    @property
    def limit(self) -> npt.NDArray[np.float64] | None: ...
    @property
    def previous_error(self) -> npt.NDArray[np.float64]: ...
    @property
    def steps(self) -> int: ...
    @property
    def dof(self) -> int: ...
    def __len__(self) -> int: ...

@final
class Tick:
    """One tick; times in CLOCK_MONOTONIC seconds (the clock of time.monotonic())."""

    @property
    def index(self) -> int: ...
    @property
    def deadline_s(self) -> float: ...
    @property
    def wake_s(self) -> float: ...
    @property
    def lateness_s(self) -> float: ...
    @property
    def missed(self) -> int: ...

@final
class Ticker:
    """Fixed-rate clock on absolute deadlines ``start + k * period_s`` (no drift).

    The grid starts at the first wait (tick 0 returns at once). Iterating yields the grid index k;
    ``wait()`` returns the full Tick; ``last`` is the latest one. Waits release the GIL: a coarse
    clock_nanosleep(TIMER_ABSTIME) in slices of <= 50 ms (Ctrl-C is checked in between) until
    ``deadline - spin_s`` (default 100e-6), then a spin. Overruns: "skip" (default) drops missed
    deadlines and waits for the next future grid point (indices jump; each dropped deadline counts
    as one overrun); "catch_up" returns at once for each missed deadline (each counts as one).
    ``count`` bounds the iteration. One thread at a time. The first wait on a thread sets that
    thread's timer slack to 1 ns (prctl PR_SET_TIMERSLACK; it persists for the thread). Under heavy
    CPU contention a shorter ``spin_s`` (20-50 us) gets preempted less often.
    """

    def __new__(
        cls, period_s: float, *, overrun: _Overrun = "skip", spin_s: float = ..., count: int | None = None
    ) -> Ticker: ...
    def __iter__(self) -> Ticker: ...
    def __next__(self) -> int: ...
    def wait(self) -> Tick | None: ...
    def stats(self) -> dict[str, float]: ...
    def reset(self) -> None: ...
    def close(self) -> None: ...
    def __enter__(self) -> Ticker: ...
    def __exit__(self, *_exc: type[BaseException] | BaseException | TracebackType | None) -> None: ...
    @property
    def last(self) -> Tick | None: ...
    @property
    def period_s(self) -> float: ...
    @property
    def overrun(self) -> _Overrun: ...
    @property
    def spin_s(self) -> float: ...
    @property
    def count(self) -> int | None: ...
    @property
    def closed(self) -> bool: ...

@final
class PeriodicThread:
    """Fixed-rate loop on its own Rust thread (same clock and policies as Ticker) that never touches
    Python. Each tick is queued in a channel of ``capacity`` (default 4096) ticks; when it is full the
    tick is dropped and counted (``dropped``). Read with ``recv(timeout_s)``, ``drain()`` or
    iteration (ends when the loop has finished and all ticks were read). ``priority`` requests
    SCHED_FIFO (1..99) at thread start; if refused, a RuntimeWarning is issued and it runs normally.
    ``stop()``/``close()``/``with`` end the loop within one 50 ms wait slice; starts on construction.
    """

    def __new__(
        cls,
        period_s: float,
        *,
        overrun: _Overrun = "skip",
        spin_s: float = ...,
        count: int | None = None,
        capacity: int = ...,
        priority: int | None = None,
    ) -> PeriodicThread: ...
    def recv(self, timeout_s: float | None = None) -> Tick | None: ...
    def drain(self) -> list[Tick]: ...
    def __iter__(self) -> PeriodicThread: ...
    def __next__(self) -> Tick: ...
    def stop(self) -> None: ...
    def close(self) -> None: ...
    def __enter__(self) -> PeriodicThread: ...
    def __exit__(self, *_exc: type[BaseException] | BaseException | TracebackType | None) -> None: ...
    def stats(self) -> dict[str, float]: ...
    @property
    def dropped(self) -> int: ...
    @property
    def running(self) -> bool: ...
    @property
    def realtime(self) -> bool | None: ...
    @property
    def period_s(self) -> float: ...
    @property
    def capacity(self) -> int: ...

# ---- render: exact pixel-area test images (crates/microvis-py/src/render.rs) ----
# Pixel (r, c) covers [c-0.5, c+0.5] x [r-0.5, r+0.5]. Value before blur:
# outside + (inside - outside) * exact covered area fraction. Blur: Gaussian of blur_sigma px,
# computed as "blur, then integrate over the pixel" (exact to ~1e-4 of the contrast at 1.5 px).
# Then the multiplicative gradient 1 + gx (x - W/2)/W + gy (y - H/2)/H, additive Gaussian noise
# of noise_sigma grey levels (seeded), rounding and clamping to uint8 (bits=8) or uint16 holding
# 0..4095 (bits=12) or 0..65535 (bits=16); float_output=True returns the unrounded float64 values.
# ellipse: (xc, yc, a, b, theta) or an object with those attributes (a < b is normalised).
# rim_irregularity: RMS px of a seeded radial displacement made of harmonics 3..8 of the
# parameter angle (polygonised with >= 4096 vertices). render_shapes paints (value, ellipse or
# n x 2 vertices) entries in order over `background`, with read noise (noise_sigma) and shot
# noise (variance shot_gain * value); the GIL is released while rendering.

def render_ellipse_image(
    width: int,
    height: int,
    ellipse: Any,
    *,
    inside: float = 200.0,
    outside: float = 50.0,
    blur_sigma: float = 1.5,
    noise_sigma: float = 0.0,
    gradient: Sequence[float] | None = ...,
    seed: int = 0,
    bits: int = 8,
    rim_irregularity: float = 0.0,
    float_output: bool = False,
) -> npt.NDArray[Any]: ...
def render_polygon_image(
    width: int,
    height: int,
    vertices: npt.ArrayLike,
    *,
    inside: float = 200.0,
    outside: float = 50.0,
    blur_sigma: float = 1.5,
    noise_sigma: float = 0.0,
    gradient: Sequence[float] | None = ...,
    seed: int = 0,
    bits: int = 8,
    float_output: bool = False,
) -> npt.NDArray[Any]: ...
def render_shapes(
    width: int,
    height: int,
    shapes: Sequence[tuple[float, Any]],
    *,
    background: float,
    blur_sigma: float = 0.0,
    noise_sigma: float = 0.0,
    shot_gain: float = 0.0,
    gradient: Sequence[float] | None = ...,
    seed: int = 0,
    bits: int = 8,
    float_output: bool = False,
) -> npt.NDArray[Any]: ...
