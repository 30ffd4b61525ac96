"""Type stubs of the Rust extension (checked against the built module by mypy's stubtest)."""

from collections.abc import Iterator, Sequence
from types import TracebackType
from typing import Any, Literal, TypedDict, Unpack, final

import numpy as np
import numpy.typing as npt

# PyO3 records every added name in the module's __all__; stubtest compares it with this list.
__all__ = [
    "BUILD_PROFILE",
    "FEATURE_NAMES",
    "FOCUS_METHODS",
    "MAX_TRUSTED_BLUR_PX",
    "ContinuousServo",
    "Ellipse",
    "EllipseTracker",
    "FeatureNotFound",
    "FeatureTracker",
    "Features",
    "Homography",
    "IncrementalPI",
    "JacobianEstimate",
    "Line",
    "MotionModel",
    "MotionProfile",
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

class FeatureNotFound(RuntimeError):
    """An image measurement found nothing to measure; the message says what was missing."""

# --- side view, lines, focus (crates/microvis-py/src/side_view.rs) ---
FOCUS_METHODS: list[str]
#: Largest edge blur sigma (px) of a view the servo trusts (`Ellipse.defocused`).
MAX_TRUSTED_BLUR_PX: float

@final
class Line:
    """A straight line `x cos(alpha) + y sin(alpha) = rho` (px, radians), canonical sign
    `rho >= 0`, `alpha` in `(-pi, pi]`.
    """
    def __new__(cls, rho: float, alpha: float) -> Line: ...
    @property
    def rho(self) -> float: ...
    @property
    def alpha(self) -> float: ...
    @property
    def std(self) -> tuple[float, float]:
        """`(std_rho, std_alpha)`: rho about the image origin, px; alpha, rad."""
    @property
    def cov(self) -> npt.NDArray[np.float64]:
        """Covariance matrix of `(rho, alpha)`."""
    @property
    def inliers(self) -> int: ...
    @property
    def rms_px(self) -> float: ...
    @property
    def span(self) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """The two extreme supporting points projected on the line, `((x, y), (x, y))`; None for a
        line that was given, not fitted.
        """
    @property
    def normal(self) -> tuple[float, float]:
        """Unit normal `(cos alpha, sin alpha)`."""
    @property
    def direction(self) -> tuple[float, float]:
        """Unit direction `(-sin alpha, cos alpha)`."""
    def distance(self, x: float, y: float) -> float:
        """Signed orthogonal distance of `(x, y)` in px, positive on the side away from the origin."""
    def intersection(self, other: Line) -> tuple[float, float] | None:
        """The intersection `(x, y)` with `other`, or None when parallel."""

@final
class SideView:
    """The side view: two silhouette lines and two end-edge centres (see `fit_side_view`)."""
    @property
    def lines(self) -> tuple[Line, Line]:
        """The two silhouette lines, nearer the image origin first."""
    @property
    def edges(self) -> npt.NDArray[np.float64]:
        """The two end-edge centres as a 2 x 2 array of rows (x, y), first along the axis first."""
    @property
    def edges_std(self) -> npt.NDArray[np.float64]:
        """Standard deviations of `edges` (same layout)."""
    @property
    def bulge(self) -> float:
        """Semi-axis along the cylinder axis of the end faces' thin ellipses, px (0: flat ends)."""
    @property
    def edge_points(self) -> tuple[int, int]:
        """Numbers of edge points used for the two end edges."""
    @property
    def x0(self) -> float: ...
    @property
    def y0(self) -> float: ...
    @property
    def std_center(self) -> tuple[float, float]:
        """`(std_x0, std_y0)`."""
    @property
    def s(self) -> npt.NDArray[np.float64]:
        """`[rho1, alpha1, rho2, alpha2, x0, y0]`, the side-view part of the feature vector."""
    @property
    def std(self) -> npt.NDArray[np.float64]:
        """Standard deviations of `s` from the image noise (the scatter over repeated frames)."""
    @property
    def polarity(self) -> str:
        """`"dark"` (part darker than the background) or `"bright"`."""
    @property
    def blur(self) -> float:
        """Optical blur sigma of the edges, px (estimated unless given)."""
    @property
    def contrast(self) -> float:
        """Grey-level step between part and background."""
    @property
    def tracked(self) -> bool:
        """True when tracked from `previous`, False after a full-frame detection."""

def fit_line_points(points: npt.ArrayLike, *, robust: bool = False) -> Line:
    """Total-least-squares line through `points` (n x 2, columns x, y); `robust`: Tukey IRLS with
    MAD-scaled weights.
    """

def fit_side_view(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    polarity: str | None = None,
    blur_sigma: float | None = None,
    previous: SideView | None = None,
    range_px: float = 4.0,
) -> SideView:
    """Measures microscope 2's side view (uint8/uint16 image, `roi = (x, y, width, height)`,
    results in full-image pixels): the two silhouette lines (`lines[0]` nearer the image origin,
    each `rho >= 0`, `alpha` in `(-pi, pi]`) and the two end-edge centres (the centres of the end
    faces' thin ellipses on the mid-line between the lines, i.e. the projections of the end-face
    centres; `edges[0]` first along `u = (sin alpha0, -cos alpha0)`), from sub-pixel edge points
    (grey-level centroids of 1-D profiles). With `previous`, tracks it in bands of `range_px`
    and falls back to full-frame detection on loss (`tracked` tells which). `polarity`: None,
    "dark" (part darker than the background) or "bright"; `blur_sigma`: the optical blur in px,
    estimated when None. Raises FeatureNotFound naming what is missing.
    """

def focus_measure(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    method: str = "tenengrad",
) -> float:
    """Sharpness score of `image` (or its `roi`): larger is sharper, 0 for a constant image."""

# --- 16-feature vector of eq. 11 (crates/microvis-py/src/vector.rs) ---
FEATURE_NAMES: list[str]

class _ViewOptions(TypedDict, total=False):
    """The views' keywords (all None by default): `roi1..3` `(x, y, width, height)` and
    `polarity1..3` ("dark", "bright"; None: either) of views 1, 2, 3, `blur_sigma` (None:
    estimated); and `range_px` (4.0), the half-width of both tracking bands.
    """

    roi1: tuple[int, int, int, int] | None
    roi2: tuple[int, int, int, int] | None
    roi3: tuple[int, int, int, int] | None
    polarity1: str | None
    polarity2: str | None
    polarity3: str | None
    blur_sigma: float | None
    range_px: float

class _FeatureOptions(_ViewOptions, total=False):
    """`parallel` (True): the three views measured on three threads."""

    parallel: bool

@final
class Features:
    """The 16 features of eq. 11 from the three views, with their standard deviations and parts."""
    @property
    def s(self) -> npt.NDArray[np.float64]:
        """`[x1, y1, a1, b1, theta1, x2, y2, a2, b2, theta2, rho1, alpha1, rho2, alpha2, x0, y0]`."""
    @property
    def std(self) -> npt.NDArray[np.float64]:
        """Standard deviations of `s` from the image noise (the scatter over repeated frames)."""
    @property
    def bias_bound(self) -> npt.NDArray[np.float64]:
        """Bounds on the systematic error of `s` from a gap in an end-face rim (occlusion) or uneven
        face reflectance seen through defocus (the centres); zeros for a whole, sharp, evenly lit
        rim and for the side view. Total uncertainty: `hypot(std, bias_bound)`."""
    @property
    def names(self) -> list[str]:
        """The names of the entries of `s` (`FEATURE_NAMES`)."""
    @property
    def ellipse1(self) -> Ellipse:
        """The end-face ellipse of microscope 1."""
    @property
    def ellipse2(self) -> Ellipse:
        """The end-face ellipse of microscope 3."""
    @property
    def side(self) -> SideView:
        """Microscope 2's side view (both lines and both end-edge centres)."""
    @property
    def reacquired(self) -> tuple[bool, bool, bool]:
        """Per view (1, 2, 3): True when searched over the whole frame instead of tracked."""
    def __getitem__(self, name: str, /) -> float: ...
    def __len__(self) -> int: ...

@final
class FeatureTracker:
    """Tracks the three views from one `update(img1, img2, img3)` to the next (the control loop's
    path): narrow bands around the last result, full-frame search at the start, after `reset()`
    and on loss.
    """
    def __new__(cls, **options: Unpack[_FeatureOptions]) -> FeatureTracker: ...
    def update(
        self,
        img1: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
        img2: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
        img3: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    ) -> Features:
        """The features of the three images, tracked from the last ones."""
    def reset(self) -> None:
        """Forgets the targets: the next update searches the whole frames."""
    @property
    def last(self) -> Features | None:
        """The last features measured, or None."""

def measure_features(
    img1: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    img2: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    img3: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    *,
    previous: Features | None = None,
    **options: Unpack[_FeatureOptions],
) -> Features:
    """The 16-element feature vector from microscopes 1, 2, 3 (`img1`, `img2`, `img3`); with
    `previous`, each view is tracked from it (full-frame search on loss).
    """

# --- end-face ellipses, sphere, edges (crates/microvis-py/src/features.rs) ---

@final
class Ellipse:
    """An ellipse `(xc, yc, a, b, theta)`: centre px, semi-axes `a >= b` px, `theta` the major axis
    from +x towards +y in radians, in `(-pi/2, pi/2]`. `std` holds the standard deviations of
    the same five numbers from the image noise (zeros for a given ellipse), `bias_bound` the bound
    on their systematic error from a gap in the rim or, for the centre, uneven face reflectance
    seen through defocus (zeros for a whole, sharp, evenly lit rim; total uncertainty
    `hypot(std, bias_bound)`), `inliers` the supporting edge points.
    """
    def __new__(cls, xc: float, yc: float, a: float, b: float, theta: float) -> Ellipse: ...
    @staticmethod
    def from_opencv(rect: tuple[tuple[float, float], tuple[float, float], float]) -> Ellipse:
        """From OpenCV's `fitEllipse` result `((cx, cy), (width, height), angle_deg)`: full axes,
        the angle of the `width` side in degrees.
        """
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
    def std(self) -> tuple[float, float, float, float, float]:
        """Standard deviations of `(xc, yc, a, b, theta)` from the image noise."""
    @property
    def bias_bound(self) -> tuple[float, float, float, float, float]:
        """Bound on the systematic error of `(xc, yc, a, b, theta)` from a gap in the rim or, for
        the centre, uneven face reflectance seen through defocus (zeros for a whole, sharp, evenly
        lit rim)."""
    @property
    def cov(self) -> npt.NDArray[np.float64]:
        """5x5 covariance of `(xc, yc, a, b, theta)`."""
    @property
    def inliers(self) -> int: ...
    @property
    def rms_px(self) -> float: ...
    @property
    def blur_px(self) -> float:
        """Optical blur sigma measured on the rim's edge profiles, px (NaN for a given ellipse)."""
    @property
    def defocused(self) -> bool:
        """Whether the view is too defocused to trust (`blur_px > MAX_TRUSTED_BLUR_PX`)."""
    def to_tuple(self) -> tuple[float, float, float, float, float]:
        """`(xc, yc, a, b, theta)`."""
    def to_opencv(self) -> tuple[tuple[float, float], tuple[float, float], float]:
        """OpenCV's `RotatedRect` form `((cx, cy), (2 b, 2 a), angle of the minor axis in degrees)`."""
    def __iter__(self) -> Iterator[float]: ...
    def __len__(self) -> int: ...
    def __eq__(self, other: object, /) -> bool: ...
    def __hash__(self) -> int: ...

@final
class Sphere:
    """A disc (the calibration sphere): centre and radius in px, `std` of `(xc, yc, radius)`."""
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
    def to_tuple(self) -> tuple[float, float, float]:
        """`(xc, yc, radius)`."""

@final
class EllipseTracker:
    """Tracking mode: `update(image)` measures in a band of `range_px` around the last ellipse and
    searches the whole frame (or `roi`) at the start, after `reset()` and when the target is lost.
    Sites every `site_spacing` px of arc (1.5 by default: neighbouring profiles overlap, so this
    costs ~3 % of centre precision against 1.0 and saves a fifth of the time), and at most
    540-700 sites a view (a large ellipse's are sparser).
    """
    def __new__(
        cls,
        roi: tuple[int, int, int, int] | None = None,
        *,
        polarity: str | None = None,
        blur_sigma: float | None = None,
        range_px: float = 4.0,
        site_spacing: float = 1.5,
    ) -> EllipseTracker: ...
    def update(self, image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16]) -> Ellipse:
        """The ellipse in `image`, tracked from the last one (whole-frame search when lost)."""
    def reset(self) -> None:
        """Forgets the target: the next update searches the whole frame."""
    @property
    def ellipse(self) -> tuple[float, float, float, float, float] | None:
        """The last ellipse measured, or None."""
    @property
    def reacquired(self) -> bool:
        """Whether the last update searched the whole frame (start, reset or loss)."""

def fit_ellipse(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    polarity: str | None = None,
    blur_sigma: float | None = None,
    site_spacing: float = 1.0,
) -> Ellipse:
    """The dominant ellipse of an end-face image (uint8 or uint16, `roi = (x, y, width, height)`),
    sub-pixel, bias-corrected, with per-parameter standard deviations.
    """

def fit_ellipse_points(points: npt.ArrayLike, *, robust: bool = True) -> Ellipse:
    """The ellipse through n x 2 points `(x, y)` (n >= 5; with exactly 5 the std are NaN): Taubin's
    fit refined by orthogonal distances, with Tukey weights when `robust`.
    """

def fit_sphere(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    polarity: str | None = None,
    blur_sigma: float | None = None,
) -> Sphere:
    """Centre and radius of the calibration sphere's disc."""

def detect_edges(
    image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
    roi: tuple[int, int, int, int] | None = None,
    *,
    sigma: float = 1.5,
    low: float = 5.0,
    high: float = 15.0,
    min_chain: int = 10,
) -> npt.NDArray[np.float64]:
    """Sub-pixel edge points of an image as an (n, 6) float64 array with columns
    `x, y, nx, ny, magnitude, chain` (unit gradient direction dark -> bright, chain index).
    """

# --- control: PI law and loop clocks -------------------------------------------------------------

_Vector = npt.ArrayLike
_Overrun = Literal["skip", "catch_up"]

@final
class IncrementalPI:
    """du(k) = Kp (e(k) - e(k-1)) + Ki e(k), e(-1) = 0, each du[i] clamped to +/-limit[i]."""

    def __new__(
        cls, kp: _Vector, ki: _Vector, limit: float | Sequence[float] | npt.ArrayLike | None = None
    ) -> IncrementalPI: ...
    def step(self, e: _Vector) -> npt.NDArray[np.float64]:
        """One step: returns du(k) as a new float64 array and remembers e as e(k-1)."""
    def step_into(self, e: _Vector, out: npt.NDArray[np.float64]) -> None:
        """One step writing du(k) into ``out`` (a contiguous float64 array of the controller's length)."""
    def reset(self) -> None:
        """Back to e(-1) = 0."""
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
    def index(self) -> int:
        """Grid index k of the deadline ``start + k * period`` (skipped deadlines leave gaps)."""
    @property
    def deadline_s(self) -> float: ...
    @property
    def wake_s(self) -> float: ...
    @property
    def lateness_s(self) -> float: ...
    @property
    def missed(self) -> int:
        """Deadlines missed just before this tick (skipped, or this one when it came late)."""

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
    def wait(self) -> Tick | None:
        """Like ``next(ticker)`` but returns the full Tick (None once finished or closed)."""
    def stats(self) -> dict[str, float]:
        """Lateness statistics since the start (or the last reset)."""
    def reset(self) -> None:
        """Restarts the grid at the next wait, clears the statistics and reopens a closed ticker."""
    def close(self) -> None:
        """Ends iteration: further waits return at once (StopIteration)."""
    def __enter__(self) -> Ticker: ...
    def __exit__(self, *_exc: type[BaseException] | BaseException | TracebackType | None) -> None: ...
    @property
    def last(self) -> Tick | None:
        """The latest tick, or None before the first."""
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
    def recv(self, timeout_s: float | None = None) -> Tick | None:
        """The next tick: waits up to ``timeout_s`` (None: until one arrives), GIL released, Ctrl-C
        honoured. None on timeout, or when the loop has ended and every tick has been read.
        """
    def drain(self) -> list[Tick]:
        """Every tick queued now, oldest first, without waiting."""
    def __iter__(self) -> PeriodicThread: ...
    def __next__(self) -> Tick: ...
    def stop(self) -> None:
        """Ends the loop and joins its thread (GIL released); queued ticks stay readable."""
    def close(self) -> None:
        """Same as ``stop()``."""
    def __enter__(self) -> PeriodicThread: ...
    def __exit__(self, *_exc: type[BaseException] | BaseException | TracebackType | None) -> None: ...
    def stats(self) -> dict[str, float]:
        """Lateness statistics (as ``Ticker.stats()``) plus ``dropped``: ticks the channel had no room for."""
    @property
    def dropped(self) -> int: ...
    @property
    def running(self) -> bool: ...
    @property
    def realtime(self) -> bool | None:
        """None when no priority was requested, else whether SCHED_FIFO was granted."""
    @property
    def period_s(self) -> float: ...
    @property
    def capacity(self) -> int: ...

@final
class MotionProfile:
    """One planned motion of :class:`MotionModel` (immutable); times in the planner's seconds."""

    @property
    def start(self) -> float: ...
    @property
    def profile_end(self) -> float: ...
    @property
    def end(self) -> list[float]: ...
    @property
    def moving_axes(self) -> list[bool]: ...
    @property
    def rest_at(self) -> float: ...
    def moving(self, now: float) -> bool: ...

@final
class MotionModel:
    """The hexapod's motion law: jerk-limited straight moves in pose space through a second-order
    position servo (the emulator's motion and the continuous servo's latency compensation).
    Poses are 6 values X..W (mm, deg)."""

    def __new__(
        cls,
        *,
        acceleration_mm_s2: float,
        jerk_mm_s3: float,
        servo_overshoot: float,
        servo_settling_time_s: float,
        rotation_deg_per_mm: float,
    ) -> MotionModel: ...
    @property
    def servo_gain(self) -> float: ...
    @property
    def rotation_deg_per_mm(self) -> float: ...
    @property
    def zeta(self) -> float: ...
    @property
    def natural_frequency(self) -> float: ...
    def limits(self, velocity: float) -> tuple[float, float, float]: ...
    def path_length(self, start: _Vector, end: _Vector) -> float: ...
    def move_duration(self, start: _Vector, end: _Vector, velocity: float) -> float: ...
    def at_rest(self, pose: _Vector, now: float) -> MotionProfile: ...
    def retarget(
        self, current: MotionProfile, now: float, end: _Vector, velocity: float
    ) -> MotionProfile: ...
    def brake(self, current: MotionProfile, now: float, velocity: float) -> MotionProfile: ...
    def encoder(self, profile: MotionProfile, now: float) -> list[float]: ...
    def settled_after(self, profile: MotionProfile, tolerance: _Vector) -> list[float]: ...

@final
class ContinuousServo:
    """The continuous visual servo loop on its own Rust thread: per tick, the newest frame triple
    from a latest-wins mailbox (``push``), the 16 features in tracking mode, ``e = G (s* - s)``,
    the error referred to the exposure time (``motion``: latency compensation on, through that
    motion law), the PI step (times the ``adaptive_gain`` schedule's factor) with its per-tick
    clamp, and the new absolute target, published with the tick's timing (``recv``). No command
    without a new frame, nor when the error is within ``hold_band`` (per DOF, mm/deg) on every
    DOF (status ``"hold"``: the target stays); the loop halts itself after ``watchdog_periods``
    without one or when a measurement fails (``failure``). GIL released in every blocking call."""

    def __new__(
        cls,
        control: _Vector,
        goal: _Vector,
        kp: _Vector,
        ki: _Vector,
        limit: _Vector,
        start_target: _Vector,
        *,
        period_s: float,
        spin_s: float = ...,
        priority: int | None = None,
        motion: MotionModel | None = None,
        axes: Sequence[int] | None = None,
        velocity_mm_s: float | None = None,
        command_delay_s: float = 0.0,
        adaptive_gain: tuple[float, float, float] | None = None,
        hold_band: _Vector | None = None,
        watchdog_periods: int = 3,
        capacity: int = 1024,
        **options: Unpack[_ViewOptions],
    ) -> ContinuousServo: ...
    def push(
        self,
        img1: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
        img2: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
        img3: npt.NDArray[np.uint8] | npt.NDArray[np.uint16],
        exposure_s: float,
    ) -> int: ...
    def recv(self, timeout_s: float | None = None) -> list[dict[str, Any]]: ...
    def sent(self, index: int, sent_s: float) -> None: ...
    def set_control(self, control: _Vector) -> None: ...
    def stop(self) -> None: ...
    def halt(self) -> None: ...
    @property
    def tick_stats(self) -> dict[str, float]: ...
    @property
    def decision_stats(self) -> dict[str, float]: ...
    @property
    def dof(self) -> int: ...
    @property
    def dropped(self) -> int: ...
    @property
    def pushed(self) -> int: ...
    @property
    def skipped(self) -> int: ...
    @property
    def running(self) -> bool: ...
    @property
    def halted(self) -> bool: ...
    @property
    def failure(self) -> str | None: ...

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

# The keywords are `**options` at runtime; these TypedDicts declare them once, with the defaults.
class _Output(TypedDict, total=False):
    """What every renderer takes: `gradient` (gx, gy) (None: flat), `seed` (0) of the noise,
    `bits` 8, 12 or 16 (8), `float_output` (False).
    """

    gradient: Sequence[float] | None
    seed: int
    bits: int
    float_output: bool

class _TestImageOptions(_Output, total=False):
    """`inside` (200), `outside` (50), `blur_sigma` (1.5), `noise_sigma` (0)."""

    inside: float
    outside: float
    blur_sigma: float
    noise_sigma: float

class _EllipseImageOptions(_TestImageOptions, total=False):
    """`rim_irregularity` (0)."""

    rim_irregularity: float

class _ShapesOptions(_Output, total=False):
    """`blur_sigma`, `noise_sigma` (read noise), `shot_gain` (all 0)."""

    blur_sigma: float
    noise_sigma: float
    shot_gain: float

class _RealisticOptions(_ShapesOptions, total=False):
    """The effects (none by default): `face` (xc, yc, a, b, theta) or None, `marks` (0, 3),
    `mottle` (0), `highlight` (0, 0, 0.3, 0), `texture_seed` (0), `vignetting` (0), `sensor_dust`
    (None), `hot_pixel_fraction` (0), `hot_level` (255), `sensor_seed` (0).
    """

    face: Sequence[float] | npt.ArrayLike | None
    marks: tuple[float, float]
    mottle: float
    highlight: tuple[float, float, float, float]
    texture_seed: int
    vignetting: float
    sensor_dust: npt.ArrayLike | None
    hot_pixel_fraction: float
    hot_level: float
    sensor_seed: int

def render_ellipse_image(
    width: int, height: int, ellipse: Any, **options: Unpack[_EllipseImageOptions]
) -> npt.NDArray[Any]:
    """A filled ellipse on a uniform background, with exact pixel-area coverage (see the stub)."""

def render_polygon_image(
    width: int, height: int, vertices: npt.ArrayLike, **options: Unpack[_TestImageOptions]
) -> npt.NDArray[Any]:
    """A filled simple polygon on a uniform background, with exact pixel-area coverage."""

def render_shapes(
    width: int,
    height: int,
    shapes: Sequence[tuple[float, Any]],
    *,
    background: float,
    **options: Unpack[_ShapesOptions],
) -> npt.NDArray[Any]:
    """Several shapes painted in order over a background, blurred, with read and shot noise."""

# render_realistic = render_shapes plus what a real microscope adds, per pixel: before the blur,
# the end-face reflectance 1 + marks[0] sin(2 pi rho a / marks[1]) + mottle (seeded plane waves,
# RMS `mottle`) + highlight[3] exp(-|(u, v) - highlight[:2]|^2 / (2 highlight[2]^2)) multiplying
# the contrast above `background` on `face` (u, v face-normalised, rim at rho = 1, out to 2 px
# beyond it); after the blur, illumination gain with `vignetting` (relative loss at the corners)
# and the shadows of `sensor_dust` (n x 4: x, y, sigma px, attenuation); then noise, rounding and
# clamping (saturation); then `hot_pixel_fraction` of the pixels (fixed by sensor_seed) set to
# hot_level.
def render_realistic(
    width: int,
    height: int,
    shapes: Sequence[tuple[float, Any]],
    *,
    background: float,
    **options: Unpack[_RealisticOptions],
) -> npt.NDArray[Any]:
    """`render_shapes` plus face texture, vignetting, sensor dust and hot pixels (see the stub)."""

# ---- linalg: pinv / cond, Jacobian estimation, homographies ----

_Float2D = npt.NDArray[np.float64]
_Float1D = npt.NDArray[np.float64]

def pinv(a: npt.ArrayLike, rtol: float | None = None) -> _Float2D:
    """Moore-Penrose pseudo-inverse, as `numpy.linalg.pinv(a)`: singular values `<= rtol * s_max` are
    dropped (`rtol=None`: numpy's default call, 1e-15).
    """

def cond(a: npt.ArrayLike) -> float:
    """2-norm condition number `s_max / s_min`, as `numpy.linalg.cond(a)` (inf when singular)."""

def pinv_cond(a: npt.ArrayLike, rtol: float | None = None) -> tuple[_Float2D, float]:
    """`(pinv(a, rtol), cond(a))` from one SVD: what the servo needs every step."""

def singular_values(a: npt.ArrayLike) -> _Float1D:
    """Singular values of `a`, descending (`numpy.linalg.svd(a, compute_uv=False)`)."""

@final
class JacobianEstimate:
    """`L = dS dR^+` (paper eq. 13) with its condition number, rank and singular values. Unpacks as
    `L, cond, rank = estimate_jacobian(ds, dr)`.
    """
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

def estimate_jacobian(ds: npt.ArrayLike, dr: npt.ArrayLike) -> JacobianEstimate:
    """`L = dS dR^+` (paper eq. 13) from `n` exploratory motions: `ds` is `m x n` (feature changes,
    one column per motion), `dr` is `k x n` (the robot motions), `n >= k`."""

def broyden_update(l: npt.ArrayLike, ds: npt.ArrayLike, dr: npt.ArrayLike, alpha: float = 1.0) -> _Float2D:
    """Broyden's rank-one update `L + alpha (ds - L dr) dr^T / (dr^T dr)`, as a new array."""

@final
class Homography:
    """A fitted homography `dst ~ H src` (normalised DLT + Levenberg-Marquardt)."""
    @property
    def matrix(self) -> _Float2D: ...
    @property
    def rms_px(self) -> float: ...
    @property
    def max_px(self) -> float: ...
    @property
    def iterations(self) -> int: ...

def estimate_homography(src: npt.ArrayLike, dst: npt.ArrayLike) -> Homography:
    """The homography `dst ~ H src` from n >= 4 point pairs (n x 2 each)."""

def apply_homography(h: Homography | npt.ArrayLike, points: npt.ArrayLike) -> _Float2D:
    """Maps the `n x 2` `points` through `h` (a `Homography` or a 3 x 3 matrix)."""

def apply_homography_inverse(h: Homography | npt.ArrayLike, points: npt.ArrayLike) -> _Float2D:
    """Maps the `n x 2` `points` through the inverse of `h`."""
