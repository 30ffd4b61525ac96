"""Type stubs of the Rust extension (checked against the built module by mypy's stubtest)."""

from collections.abc import Iterator, Sequence
from types import TracebackType
from typing import Any, Literal, final

import numpy as np
import numpy.typing as npt

# PyO3 records every added name in the module's __all__; stubtest compares it with this list.
__all__ = [
    "BUILD_PROFILE",
    "FEATURE_NAMES",
    "FOCUS_METHODS",
    "Ellipse",
    "EllipseTracker",
    "FeatureNotFound",
    "FeatureTracker",
    "Features",
    "Homography",
    "IncrementalPI",
    "JacobianEstimate",
    "Line",
    "PeriodicThread",
    "SideView",
    "Sphere",
    "Tick",
    "Ticker",
    "__version__",
    "apply_homography",
    "apply_homography_inverse",
    "broyden_update",
    "cond",
    "detect_edges",
    "estimate_homography",
    "estimate_jacobian",
    "fit_ellipse",
    "fit_ellipse_points",
    "fit_line_points",
    "fit_side_view",
    "fit_sphere",
    "focus_measure",
    "measure_features",
    "pinv",
    "pinv_cond",
    "render_ellipse_image",
    "render_polygon_image",
    "render_realistic",
    "render_shapes",
    "singular_values",
]

__version__: str
BUILD_PROFILE: str

class FeatureNotFound(RuntimeError): ...

# --- side view, lines, focus (crates/microvis-py/src/side_view.rs) ---
FOCUS_METHODS: list[str]

@final
class Line:
    def __new__(cls, rho: float, alpha: float) -> Line: ...
    @property
    def rho(self) -> float: ...
    @property
    def alpha(self) -> float: ...
    @property
    def std(self) -> tuple[float, float]: ...
    @property
    def cov(self) -> npt.NDArray[np.float64]: ...
    @property
    def inliers(self) -> int: ...
    @property
    def rms_px(self) -> float: ...
    @property
    def span(self) -> tuple[tuple[float, float], tuple[float, float]] | None: ...
    @property
    def normal(self) -> tuple[float, float]: ...
    @property
    def direction(self) -> tuple[float, float]: ...
    def distance(self, x: float, y: float) -> float: ...
    def intersection(self, other: Line) -> tuple[float, float] | None: ...

@final
class SideView:
    @property
    def lines(self) -> tuple[Line, Line]: ...
    @property
    def edges(self) -> npt.NDArray[np.float64]: ...
    @property
    def edges_std(self) -> npt.NDArray[np.float64]: ...
    @property
    def bulge(self) -> float: ...
    @property
    def edge_points(self) -> tuple[int, int]: ...
    @property
    def x0(self) -> float: ...
    @property
    def y0(self) -> float: ...
    @property
    def std_center(self) -> tuple[float, float]: ...
    @property
    def s(self) -> npt.NDArray[np.float64]: ...
    @property
    def std(self) -> npt.NDArray[np.float64]: ...
    @property
    def polarity(self) -> str: ...
    @property
    def blur(self) -> float: ...
    @property
    def contrast(self) -> float: ...
    @property
    def tracked(self) -> bool: ...

def fit_line_points(points: npt.ArrayLike, *, robust: bool = False) -> Line: ...
def fit_side_view(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    polarity: str | None = None,
    blur_sigma: float | None = None,
    previous: SideView | None = None,
    range_px: float = 4.0,
) -> SideView: ...
def focus_measure(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    method: str = "tenengrad",
) -> float: ...

# --- 16-feature vector of eq. 11 (crates/microvis-py/src/side_view.rs) ---
FEATURE_NAMES: list[str]

@final
class Features:
    @property
    def s(self) -> npt.NDArray[np.float64]: ...
    @property
    def std(self) -> npt.NDArray[np.float64]: ...
    @property
    def names(self) -> list[str]: ...
    @property
    def ellipse1(self) -> Ellipse: ...
    @property
    def ellipse2(self) -> Ellipse: ...
    @property
    def side(self) -> SideView: ...
    @property
    def reacquired(self) -> tuple[bool, bool, bool]: ...
    def __getitem__(self, name: str, /) -> float: ...
    def __len__(self) -> int: ...

@final
class FeatureTracker:
    def __new__(
        cls,
        *,
        roi1: tuple[int, int, int, int] | None = None,
        roi2: tuple[int, int, int, int] | None = None,
        roi3: tuple[int, int, int, int] | None = None,
        polarity1: str | None = None,
        polarity2: str | None = None,
        polarity3: str | None = None,
        blur_sigma: float | None = None,
        range_px: float = 4.0,
        parallel: bool = True,
    ) -> FeatureTracker: ...
    def update(
        self,
        img1: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
        img2: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
        img3: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    ) -> Features: ...
    def reset(self) -> None: ...
    @property
    def last(self) -> Features | None: ...

def measure_features(
    img1: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    img2: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    img3: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    *,
    previous: Features | None = None,
    roi1: tuple[int, int, int, int] | None = None,
    roi2: tuple[int, int, int, int] | None = None,
    roi3: tuple[int, int, int, int] | None = None,
    polarity1: str | None = None,
    polarity2: str | None = None,
    polarity3: str | None = None,
    blur_sigma: float | None = None,
    range_px: float = 4.0,
    parallel: bool = True,
) -> Features: ...

# --- end-face ellipses, sphere, edges (crates/microvis-py/src/features.rs) ---

@final
class Ellipse:
    def __new__(cls, xc: float, yc: float, a: float, b: float, theta: float) -> Ellipse: ...
    @staticmethod
    def from_opencv(rect: tuple[tuple[float, float], tuple[float, float], float]) -> Ellipse: ...
    @property
    def xc(self) -> float: ...
    @property
    def yc(self) -> float: ...
    @property
    def a(self) -> float: ...
    @property
    def b(self) -> float: ...
    @property
    def theta(self) -> float: ...
    @property
    def std(self) -> tuple[float, float, float, float, float]: ...
    @property
    def cov(self) -> npt.NDArray[np.float64]: ...
    @property
    def inliers(self) -> int: ...
    @property
    def rms_px(self) -> float: ...
    def to_tuple(self) -> tuple[float, float, float, float, float]: ...
    def to_opencv(self) -> tuple[tuple[float, float], tuple[float, float], float]: ...
    def __iter__(self) -> Iterator[float]: ...
    def __len__(self) -> int: ...
    def __eq__(self, other: object, /) -> bool: ...
    def __hash__(self) -> int: ...

@final
class Sphere:
    @property
    def xc(self) -> float: ...
    @property
    def yc(self) -> float: ...
    @property
    def radius(self) -> float: ...
    @property
    def std(self) -> tuple[float, float, float]: ...
    @property
    def inliers(self) -> int: ...
    @property
    def rms_px(self) -> float: ...
    def to_tuple(self) -> tuple[float, float, float]: ...

@final
class EllipseTracker:
    def __new__(
        cls,
        roi: tuple[int, int, int, int] | None = None,
        *,
        polarity: str | None = None,
        blur_sigma: float | None = None,
        range_px: float = 4.0,
        site_spacing: float = 1.5,
    ) -> EllipseTracker: ...
    def update(self, image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16]) -> Ellipse: ...
    def reset(self) -> None: ...
    @property
    def ellipse(self) -> tuple[float, float, float, float, float] | None: ...
    @property
    def reacquired(self) -> bool: ...

def fit_ellipse(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    polarity: str | None = None,
    blur_sigma: float | None = None,
    site_spacing: float = 1.0,
) -> Ellipse: ...
def fit_ellipse_points(points: npt.ArrayLike, *, robust: bool = True) -> Ellipse: ...
def fit_sphere(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    polarity: str | None = None,
    blur_sigma: float | None = None,
) -> Sphere: ...
def detect_edges(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    sigma: float = 1.5,
    low: float = 5.0,
    high: float = 15.0,
    min_chain: int = 10,
) -> npt.NDArray[np.float64]: ...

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
    ``deadline - spin_s`` (default 200e-6: the tail of a VM's wake-up latency; a fifth of a core at
    1 kHz), then a spin. Overruns: "skip" (default) drops missed deadlines and waits for the next
    future grid point (indices jump; each dropped deadline counts as one overrun); "catch_up"
    returns at once for each missed deadline (each counts as one). ``count`` bounds the iteration.
    One thread at a time. The first wait on a thread (and the first with another ``spin_s``) tunes
    that thread, lastingly: timer slack 1 ns (prctl PR_SET_TIMERSLACK), and an EEVDF slice of
    ``spin_s`` + 50 us (sched_setattr sched_runtime; Linux >= 6.12, policy and nice kept, ignored
    by older kernels and for SCHED_FIFO threads), so that on a busy CPU the woken thread preempts
    at once instead of waiting up to a scheduler tick.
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
    The loop thread gets the same timer slack and EEVDF slice as a Ticker's waiting thread.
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

# render_realistic = render_shapes plus what a real microscope adds, per pixel after the blur:
# the end-face reflectance 1 + marks[0] sin(2 pi rho a / marks[1]) + mottle (seeded plane waves,
# RMS `mottle`) + highlight[3] exp(-|(u, v) - highlight[:2]|^2 / (2 highlight[2]^2)) multiplying
# the contrast above `background` near `face` (u, v face-normalised, rim at rho = 1); illumination
# gain with `vignetting` (relative loss at the corners) and the shadows of `sensor_dust` (n x 4:
# x, y, sigma px, attenuation); then noise, rounding and clamping (saturation); then
# `hot_pixel_fraction` of the pixels (fixed by sensor_seed) set to hot_level.
# Defaults: marks (0, 3), highlight (0, 0, 0.3, 0) (no marks, no highlight).
def render_realistic(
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
    face: Sequence[float] | npt.ArrayLike | None = ...,
    marks: tuple[float, float] = ...,
    mottle: float = 0.0,
    highlight: tuple[float, float, float, float] = ...,
    texture_seed: int = 0,
    vignetting: float = 0.0,
    sensor_dust: npt.ArrayLike | None = ...,
    hot_pixel_fraction: float = 0.0,
    hot_level: float = 255.0,
    sensor_seed: int = 0,
) -> npt.NDArray[Any]: ...

# ---- linalg: pinv / cond, Jacobian estimation, homographies ----

_Float2D = npt.NDArray[np.float64]
_Float1D = npt.NDArray[np.float64]

def pinv(a: npt.ArrayLike, rtol: float | None = None) -> _Float2D: ...
def cond(a: npt.ArrayLike) -> float: ...
def pinv_cond(a: npt.ArrayLike, rtol: float | None = None) -> tuple[_Float2D, float]: ...
def singular_values(a: npt.ArrayLike) -> _Float1D: ...

@final
class JacobianEstimate:
    @property
    def matrix(self) -> _Float2D: ...
    @property
    def cond(self) -> float: ...
    @property
    def rank(self) -> int: ...
    @property
    def singular_values(self) -> _Float1D: ...
    def __iter__(self) -> Iterator[_Float2D | float | int]: ...
    def __len__(self) -> int: ...
    def __getitem__(self, index: int, /) -> _Float2D | float | int: ...

def estimate_jacobian(ds: npt.ArrayLike, dr: npt.ArrayLike) -> JacobianEstimate: ...
def broyden_update(
    l: npt.ArrayLike, ds: npt.ArrayLike, dr: npt.ArrayLike, alpha: float = 1.0
) -> _Float2D: ...

@final
class Homography:
    @property
    def matrix(self) -> _Float2D: ...
    @property
    def rms_px(self) -> float: ...
    @property
    def max_px(self) -> float: ...
    @property
    def iterations(self) -> int: ...

def estimate_homography(src: npt.ArrayLike, dst: npt.ArrayLike) -> Homography: ...
def apply_homography(h: Homography | npt.ArrayLike, points: npt.ArrayLike) -> _Float2D: ...
def apply_homography_inverse(h: Homography | npt.ArrayLike, points: npt.ArrayLike) -> _Float2D: ...
