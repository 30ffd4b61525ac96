"""Cameras: one grabber thread per camera copying frames into :class:`Frame`, and ``open_camera``.

Two delivery modes:

* live cameras (``genicam://``, ``aravis://``, ``opencv://INDEX``) run free; ``grab`` returns the
  first frame that *arrives after the call* (never a stale one, which matters after a move);
  ``sim://`` renders one frame per grab, at the pose of that moment;
* recorded sequences (``file://``, ``opencv://PATH``) are lossless: ``grab`` returns the next frame of
  the sequence in order; at the end it raises ``EOFError`` unless the address asks to ``loop``.

Exposure (``exposure_us``), frame rate (``fps``), gain (``gain_db``) and ``roi`` ``(x, y, width,
height)`` are properties where the backend has them, otherwise they raise :class:`CameraError`.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs

import numpy as np

from ..errors import CameraError
from .frames import Frame
from .registry import SchemeRegistry

FrameListener = Callable[[Frame], object]
#: (latch command, latched value) of a camera's timestamp counter: GenICam SFNC, GigE Vision 1.x.
TIMESTAMP_LATCHES = (
    ("TimestampLatch", "TimestampLatchValue"),
    ("GevTimestampControlLatch", "GevTimestampValue"),
)


class DeviceClock:
    """A camera's own clock mapped onto the rig's (wall) clock, so that frames can carry their
    exposure in rig time: ``exposure_start`` / ``exposure_end`` in :attr:`Frame.meta`.

    ``latch()`` latches and returns the camera's timestamp counter (GenICam SFNC
    ``TimestampLatch`` + ``TimestampLatchValue``, or GigE Vision ``GevTimestampControlLatch`` +
    ``GevTimestampValue``), ``ticks_per_s`` its rate. :meth:`synchronise` reads it between two
    host readings: rig time = ticks / rate + offset, to within half that round trip
    (:attr:`uncertainty_s`). The camera's clock drifts (crystal, some ppm): the backends
    synchronise again at every acquisition start. The frame's device timestamp is taken as the
    start of its exposure, which is what GigE Vision cameras latch (frame start); a camera that
    stamps the end of readout instead would need its readout time subtracted.
    """

    def __init__(
        self, latch: Callable[[], int], ticks_per_s: float, host: Callable[[], float] = time.monotonic
    ):
        if not (ticks_per_s > 0 and np.isfinite(ticks_per_s)):
            raise ValueError(f"ticks_per_s: expected a positive rate, got {ticks_per_s!r}")
        self._latch, self.ticks_per_s, self._host = latch, float(ticks_per_s), host
        self.offset_s = self.uncertainty_s = 0.0
        self.synchronise()

    def synchronise(self) -> None:
        before = self._host()
        ticks = self._latch()
        after = self._host()
        self.offset_s = 0.5 * (before + after) - ticks / self.ticks_per_s
        self.uncertainty_s = 0.5 * (after - before)

    def exposure(self, ticks: int, ticks_per_s: float, exposure_us: float) -> dict[str, float]:
        """The ``meta`` of a frame stamped ``ticks`` (at ``ticks_per_s``) exposed ``exposure_us``."""
        start = ticks / ticks_per_s + self.offset_s
        return {"exposure_start": start, "exposure_end": start + exposure_us * 1e-6, "device_ticks": ticks}


class EndOfSequence(Exception):
    """Raised by a recorded backend's ``_read`` after its last frame."""


def to_mono(image: np.ndarray, what: str) -> np.ndarray:
    """A mono uint8/uint16 ``(h, w)`` array: colour (BGR/BGRA or RGBa planes) is converted to grey."""
    if image.ndim == 3:
        if image.shape[2] == 1:
            image = image[:, :, 0]
        else:
            import cv2

            code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
            image = cv2.cvtColor(np.ascontiguousarray(image), code)
    if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
        raise CameraError(f"{what}: expected a mono uint8/uint16 image, got {image.dtype} {image.shape}")
    return image


def parse_options(query: str, allowed: dict[str, Callable[[str], Any]], address: str) -> dict[str, Any]:
    """``?a=1&b=x`` -> typed dict; an unknown key is a ValueError naming it and the allowed ones."""
    options: dict[str, Any] = {}
    for key, values in parse_qs(query, keep_blank_values=True).items():
        if key not in allowed:
            raise ValueError(
                f"camera address {address!r}: unknown option {key!r}; expected one of {sorted(allowed)}"
            )
        try:
            options[key] = allowed[key](values[-1])
        except ValueError as exc:
            raise ValueError(f"camera address {address!r}: option {key}={values[-1]!r}: {exc}") from exc
    return options


def parse_bool(text: str) -> bool:
    if text.lower() in ("", "1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError("expected a boolean (1/0, true/false)")


class Camera:
    """Base class: subclasses implement ``_read(timeout_s)`` (an owned array or a :class:`Frame` they
    stamped, or None when nothing arrived yet) and may implement ``_stop_acquisition``,
    ``_start_acquisition``, ``_release`` and the ``_get_*``/``_set_*`` feature hooks."""

    lossless = False
    queue_depth = 2  # recorded sequences: frames read ahead
    on_demand = False  # render-on-request backends (sim): read one frame per grab, none in between

    def __init__(self, address: str) -> None:
        self.address = address
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._queue: collections.deque[Frame] = collections.deque()
        self._count = 0
        self._ended = False
        self._error: BaseException | None = None
        self._listeners: list[FrameListener] = []
        self._idle_listeners: list[Callable[[], object]] = []
        self._stop = threading.Event()
        self._wanted = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    # ------------------------------------------------------------------ grabber thread
    def _start_grabber(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._grab_loop, name=f"grabber {self.address}", daemon=True)
        self._thread.start()

    def _stop_grabber(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        self._thread = None

    def _grab_loop(self) -> None:
        while not self._stop.is_set():
            if self.lossless:  # room first, so pacing and timestamps follow delivery, not read-ahead
                with self._cond:
                    while len(self._queue) >= self.queue_depth and not self._stop.is_set():
                        self._cond.wait(0.1)
                        self._notify_idle()  # frames wait for the consumer: not a stall
            if self.on_demand:
                if not self._wanted.wait(0.1):
                    self._notify_idle()  # nothing asked for: not a stall
                    continue
                self._wanted.clear()
            try:
                image = self._read(0.1)
            except EndOfSequence:
                with self._cond:
                    self._ended = True
                    self._cond.notify_all()
                return
            except BaseException as exc:
                with self._cond:
                    self._error = exc
                    self._cond.notify_all()
                return
            if image is None:
                if self.on_demand:
                    self._wanted.set()  # nothing came (a dropped frame): try again
                continue
            if isinstance(image, Frame):  # the backend stamped it itself (when the image was ready)
                arrived, meta, image = image.timestamp, image.meta, image.image
            else:
                arrived, meta = time.monotonic(), {}
            with self._cond:
                frame = Frame(to_mono(image, self.address), arrived, self._count, self.address, meta)
                self._count += 1
                if self.lossless:
                    self._queue.append(frame)
                self._latest = frame
                self._cond.notify_all()
            for listener in list(self._listeners):
                listener(frame)

    def add_frame_listener(self, listener: FrameListener) -> None:
        """Call ``listener(frame)`` from the grabber thread on every frame (e.g. ``Watchdog.feed``)."""
        self._listeners.append(listener)

    def remove_frame_listener(self, listener: FrameListener) -> None:
        self._listeners.remove(listener)

    def add_idle_listener(self, listener: Callable[[], object]) -> None:
        """Call ``listener()`` about every 0.1 s while the camera waits for its consumer: an on-demand
        camera (sim) with no frame asked for, a recorded sequence with its read-ahead queue full. A
        watchdog fed by it counts only a camera that does not deliver what is asked for."""
        self._idle_listeners.append(listener)

    def _notify_idle(self) -> None:
        for listener in list(self._idle_listeners):
            listener()

    def remove_idle_listener(self, listener: Callable[[], object]) -> None:
        self._idle_listeners.remove(listener)

    # ------------------------------------------------------------------ grabbing
    def _mark(self) -> int:
        with self._cond:
            if self.on_demand:
                self._wanted.set()
            return self._count

    def _wait(self, mark: int, deadline: float, timeout_s: float) -> Frame:
        with self._cond:
            while True:
                if self.lossless and self._queue:
                    frame = self._queue.popleft()
                    self._cond.notify_all()
                    return frame
                if not self.lossless and self._count > mark and self._latest is not None:
                    return self._latest
                if self._error is not None:
                    raise CameraError(f"{self.address}: the grabber failed: {self._error}") from self._error
                if self._ended:
                    raise EOFError(f"{self.address}: end of the recorded sequence ({self._count} frames)")
                if self._closed:
                    raise CameraError(f"{self.address}: the camera is closed")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"{self.address}: no frame within {timeout_s} s")
                self._cond.wait(remaining)

    def grab(self, timeout_s: float = 1.0) -> Frame:
        """The next frame (see the module doc); ``TimeoutError`` if none comes within ``timeout_s``."""
        timeout_s = _check_timeout(timeout_s)
        return self._wait(self._mark(), time.monotonic() + timeout_s, timeout_s)

    # ------------------------------------------------------------------ features
    def _unsupported(self, name: str) -> CameraError:
        return CameraError(f"{self.address}: {name} is not available on this backend")

    def _reconfigure(self, apply: Callable[[], None]) -> None:
        """Apply a setting that needs acquisition stopped (ROI, pixel format)."""
        self._stop_grabber()
        self._stop_acquisition()
        try:
            apply()
        finally:
            self._start_acquisition()
            self._start_grabber()

    @property
    def exposure_us(self) -> float:
        return self._get_exposure_us()

    @exposure_us.setter
    def exposure_us(self, value: float) -> None:
        self._set_exposure_us(_positive("exposure_us", value))

    @property
    def fps(self) -> float:
        return self._get_fps()

    @fps.setter
    def fps(self, value: float) -> None:
        self._set_fps(_positive("fps", value))

    @property
    def gain_db(self) -> float:
        return self._get_gain_db()

    @gain_db.setter
    def gain_db(self, value: float) -> None:
        self._set_gain_db(_finite("gain_db", value))

    @property
    def roi(self) -> tuple[int, int, int, int]:
        return self._get_roi()

    @roi.setter
    def roi(self, value: Sequence[int]) -> None:
        if len(value) != 4 or not all(isinstance(v, int | np.integer) for v in value):
            raise TypeError(f"roi: expected (x, y, width, height) integers, got {value!r}")
        x, y, w, h = (int(v) for v in value)
        if x < 0 or y < 0 or w <= 0 or h <= 0:
            raise ValueError(f"roi: expected x, y >= 0 and width, height > 0, got {(x, y, w, h)}")
        self._reconfigure(lambda: self._set_roi(x, y, w, h))

    def _get_exposure_us(self) -> float:
        raise self._unsupported("exposure")

    def _set_exposure_us(self, value: float) -> None:
        raise self._unsupported("exposure")

    def _get_fps(self) -> float:
        raise self._unsupported("frame rate")

    def _set_fps(self, value: float) -> None:
        raise self._unsupported("frame rate")

    def _get_gain_db(self) -> float:
        raise self._unsupported("gain")

    def _set_gain_db(self, value: float) -> None:
        raise self._unsupported("gain")

    def _get_roi(self) -> tuple[int, int, int, int]:
        raise self._unsupported("roi")

    def _set_roi(self, x: int, y: int, width: int, height: int) -> None:
        raise self._unsupported("roi")

    # ------------------------------------------------------------------ backend hooks
    def _read(self, timeout_s: float) -> np.ndarray | Frame | None:
        raise NotImplementedError

    def _start_acquisition(self) -> None:
        """Resume after ``_stop_acquisition`` (the grabber calls ``_read`` only while started)."""

    def _stop_acquisition(self) -> None:
        """Stop streaming so settings can change."""

    def _release(self) -> None:
        """Free the driver's resources (called once, after the grabber has stopped)."""

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Stop the grabber and release the device (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop_grabber()
        try:
            self._stop_acquisition()
        finally:
            self._release()

    def __enter__(self) -> Camera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.address}>"


def _check_timeout(timeout_s: float) -> float:
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, int | float) or not timeout_s >= 0:
        raise ValueError(f"timeout_s: expected a non-negative number of seconds, got {timeout_s!r}")
    return float(timeout_s)


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def _positive(name: str, value: float) -> float:
    if _finite(name, value) <= 0:
        raise ValueError(f"{name}: expected a positive number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class FrameSet:
    """Frames of several cameras grabbed together; ``spread_s`` = latest minus earliest timestamp."""

    frames: tuple[Frame, ...]

    @property
    def timestamps(self) -> tuple[float, ...]:
        return tuple(f.timestamp for f in self.frames)

    @property
    def spread_s(self) -> float:
        return max(self.timestamps) - min(self.timestamps)

    def __iter__(self) -> Iterator[Frame]:
        return iter(self.frames)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> Frame:
        return self.frames[index]


def grab_all(cameras: Sequence[Camera], timeout_s: float = 1.0) -> FrameSet:
    """One frame from each camera, all arriving after this call, waited for in parallel (the grabber
    threads run concurrently, so the cost is the slowest camera's next frame, not the sum)."""
    timeout_s = _check_timeout(timeout_s)
    if not cameras:
        raise ValueError("cameras: expected at least one camera")
    marks = [camera._mark() for camera in cameras]
    deadline = time.monotonic() + timeout_s
    return FrameSet(tuple(c._wait(m, deadline, timeout_s) for c, m in zip(cameras, marks, strict=True)))


@dataclass(frozen=True)
class CameraBackend:
    """How :func:`open_camera` opens one address scheme.

    ``check(address, rest)`` checks an address completely without opening anything (``rest`` is the
    part after ``SCHEME://``; ValueError naming what is wrong); ``open(address, rest, **options)``
    opens it; ``features`` names the settable properties the backend has (of ``exposure_us``,
    ``gain_db``, ``roi``, ``fps``; the others raise :class:`CameraError`).
    """

    check: Callable[[str, str], None]
    open: Callable[..., Camera]
    features: tuple[str, ...] = ()


_BACKENDS: SchemeRegistry[CameraBackend] = SchemeRegistry()


def register_camera_backend(scheme: str, backend: CameraBackend) -> None:
    """Make ``SCHEME://...`` camera addresses open through ``backend`` (see :class:`SchemeRegistry`)."""
    _BACKENDS.register(scheme, backend)


def camera_backends() -> dict[str, CameraBackend]:
    """The registered backends by scheme, in registration order."""
    return _BACKENDS.all()


def bounded(lo: float, hi: float, kind: Callable[[str], Any] = float) -> Callable[[str], Any]:
    """An address option's parser: ``kind(text)``, refused outside ``[lo, hi]``."""

    def parse(text: str) -> Any:
        value = kind(text)
        if not lo <= value <= hi:  # also refuses nan
            raise ValueError(f"expected a number in [{lo:g}, {hi:g}]")
        return value

    return parse


GENICAM_OPTIONS: dict[str, Callable[[str], Any]] = {"serial": str, "pixel_format": str}
FILE_OPTIONS: dict[str, Callable[[str], Any]] = {"loop": parse_bool, "fps": bounded(0.0, 1000.0)}


def split_file_query(rest: str) -> tuple[str, str]:
    """``FOLDER-OR-GLOB[?loop=1&fps=F]``: '?' is also a glob wildcard, so only a trailing query of
    known keys is one."""
    head, sep, tail = rest.rpartition("?")
    if sep and tail and all(part.split("=")[0] in FILE_OPTIONS for part in tail.split("&")):
        return head, tail
    return rest, ""


def check_camera_address(address: str) -> str:
    """Check an address completely (scheme, required parts, options) without opening anything;
    returns the scheme. ValueError naming what is wrong."""
    if not isinstance(address, str):
        raise TypeError(f"address: expected a str, got {type(address).__name__}")
    scheme, sep, rest = address.partition("://")
    if not sep or scheme not in _BACKENDS:
        schemes = ", ".join(s + "://" for s in _BACKENDS.all())
        raise ValueError(
            f"camera address {address!r}: unknown scheme {scheme if sep else address!r} "
            f"(no camera backend registered for it); expected one of {schemes}"
        )
    _BACKENDS[scheme].check(address, rest)
    return scheme


def open_camera(address: str, **options: Any) -> Camera:
    """Open a camera by address (see docs/conventions.md, "Device addresses"); grabbing starts at once.

    ``sim://N`` (simulated microscope N; ``options`` go to the simulator; ``sim://N?pose=tcp://HOST:PORT``
    renders from an emulator in another process), ``genicam://PATH.cti?serial=S``,
    ``aravis://DEVICE-ID``, ``opencv://INDEX-OR-PATH``, ``file://FOLDER-OR-GLOB[?loop=1&fps=F]``;
    any other scheme a backend registered (:func:`register_camera_backend`).
    """
    scheme = check_camera_address(address)
    return _BACKENDS[scheme].open(address, address.partition("://")[2], **options)


# The live and recorded backends of this package; each imports its driver only when opened.
def _check_genicam(address: str, rest: str) -> None:
    cti, _, query = rest.partition("?")
    parse_options(query, GENICAM_OPTIONS, address)
    if not cti.endswith(".cti"):
        raise ValueError(f"camera address {address!r}: expected genicam://PATH.cti?serial=S")


def _check_file(address: str, rest: str) -> None:
    spec, query = split_file_query(rest)
    parse_options(query, FILE_OPTIONS, address)
    if not spec:
        raise ValueError(f"camera address {address!r}: expected file://FOLDER-OR-GLOB")


def _check_device(form: str) -> Callable[[str, str], None]:
    def check(address: str, rest: str) -> None:
        if not rest:
            raise ValueError(f"camera address {address!r}: expected {form}")

    return check


def _open_genicam(address: str, rest: str) -> Camera:
    from .cameras.genicam import GenICamCamera

    return GenICamCamera(address, rest)


def _open_aravis(address: str, rest: str) -> Camera:
    from .cameras.aravis import AravisCamera

    return AravisCamera(address, rest)


def _open_opencv(address: str, rest: str) -> Camera:
    from .cameras.opencv import OpenCVCamera

    return OpenCVCamera(address, rest)


def _open_file(address: str, rest: str) -> Camera:
    from .cameras.replay import FileCamera

    return FileCamera(address, rest)


_LIVE_FEATURES = ("exposure_us", "gain_db", "roi")
register_camera_backend("genicam", CameraBackend(_check_genicam, _open_genicam, _LIVE_FEATURES))
register_camera_backend(
    "aravis", CameraBackend(_check_device("aravis://DEVICE-ID"), _open_aravis, _LIVE_FEATURES)
)
register_camera_backend(
    "opencv", CameraBackend(_check_device("opencv://INDEX or opencv://PATH"), _open_opencv)
)
register_camera_backend("file", CameraBackend(_check_file, _open_file))
