"""The PI hexapod (C-887 controller, GCS 2.0) through PI's own ``pipython``, with safety always on.

Axis keys: commands accept the GCS axis names ``X Y Z U V W`` or the pose keys ``tx ty tz rx ry rz``
(same order); :meth:`Hexapod.position` always answers with the GCS names. X Y Z are in mm, U V W in
degrees, rotations about the pivot point (``SPI?``) as GCS defines them.

Safety (see :mod:`microvis_rs.io.safety`): every command is validated before anything is written;
any exception inside a move or a :meth:`Hexapod.motion` block (Ctrl-C included), a move timeout or
an expired frame watchdog sends ``HLT`` and latches the hexapod: nothing moves until
:meth:`Hexapod.enable`. A lost link is reported in :attr:`Hexapod.events`; when it happens while
idle the next command reconnects transparently, when it happens during a move the hexapod latches.
"""

from __future__ import annotations

import contextlib
import logging
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import SplitResult, parse_qs, urlsplit

from ..clock import WALL_CLOCK, RigClock
from ..errors import (
    CannotConnectError,
    ConnectionLostError,
    FaultLatchedError,
    MotionStoppedError,
    MotionTimeoutError,
    SafetyError,
)
from ..vocabulary import GCS_AXES
from .registry import SchemeRegistry
from .safety import SafetyLimits, Watchdog, frame_watchdogs, normalize_command, unit_of

log = logging.getLogger(__name__)

Connector = Callable[[], Any]
"""Returns a connected pipython ``GCSDevice`` (or a test double with the same methods)."""


# A target read back from MOV? equals the one sent up to the controller's number format (1 nm, 1 udeg).
_TARGET_KEPT_TOL = 1e-6


def _gcs_error_class() -> type[BaseException]:
    try:
        from pipython import GCSError
    except ImportError:  # only test doubles without pipython installed
        return type("NoGCSError", (Exception,), {})
    return GCSError


def _is_link_failure(exc: BaseException) -> bool:
    """Host-side GCS errors (negative codes: -7 timeout, -1004 garbled answer...) mean the stream is
    out of step or gone; PIPython never resynchronises it, so the link must be rebuilt."""
    if isinstance(exc, ConnectionLostError | ConnectionError | BrokenPipeError):
        return True
    value = getattr(exc, "val", None)
    return isinstance(exc, _gcs_error_class()) and isinstance(value, int) and value < 0


class Hexapod:
    """One owner of one controller connection; methods are thread-safe (one command at a time)."""

    #: The in-process emulator behind a ``sim://`` address (its ``true_pose`` feeds simulated
    #: cameras); None for a real controller.
    emulator: Any = None
    #: ``(MotionModel, command_delay_s)``: the controller's motion law from the rig file's
    #: ``[hexapod.motion]`` (what the continuous servo's latency compensation plans with), or None.
    motion_law: Any = None

    def __init__(
        self,
        connect: Connector,
        *,
        address: str = "",
        limits: SafetyLimits | None = None,
        reference: bool = True,
        poll_s: float = 0.001,
        max_poll_s: float = 0.02,
        reconnect_attempts: int = 3,
        reference_timeout_s: float = 120.0,
        check_vmo: bool = True,
        on_close: Callable[[], None] | None = None,
        clock: RigClock = WALL_CLOCK,
    ) -> None:
        self.address = address
        self.clock = clock  # what waiting on target sleeps on (a VirtualClock in simulation)
        #: Rig-clock seconds of the last wait on target: ``motion_s`` (until ``#5`` said the
        #: profile ended) and ``settling_s`` (from then until ``ONT?``); all motion where the
        #: controller has no ``#5``.
        self.last_wait: dict[str, float] = {}
        self._connect = connect
        self._requested_limits = limits or SafetyLimits()
        self.limits = self._requested_limits
        self._reference = reference
        self._poll_s, self._max_poll_s = poll_s, max_poll_s
        self._reconnect_attempts = reconnect_attempts
        self._reference_timeout_s = reference_timeout_s
        self._on_close = on_close
        self._lock = threading.RLock()
        self._dev: Any = None
        self._moving = False
        self._fault: str | None = None
        self._closed = False
        self.events: list[tuple[float, str, str]] = []  # (monotonic s, kind, message)
        self.reconnects = 0
        self._info: dict[str, Any] = {}
        self._check_vmo = check_vmo  # one more round trip per move (VMO?), for the coupled workspace
        self._has_vmo = False
        try:
            try:
                self._dev = self._connect()
            except Exception as exc:
                raise CannotConnectError(f"cannot connect to {address or 'the hexapod'}: {exc}") from exc
            self._startup()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ connection
    def _event(self, kind: str, message: str) -> None:
        self.events.append((time.monotonic(), kind, message))
        (log.warning if kind in ("fault", "link-lost") else log.info)(
            "%s: %s: %s", self.address, kind, message
        )

    def _startup(self) -> None:
        dev = self._dev
        idn = str(dev.qIDN()).strip()
        axes = [str(a) for a in dev.qSAI()]
        missing = [a for a in GCS_AXES if a not in axes]
        if missing:
            raise SafetyError(f"controller {idn!r} lacks hexapod axes {missing} (SAI? gave {axes})")
        # Everything is checked before the servo goes on or anything moves.
        tmn, tmx = dev.qTMN(list(GCS_AXES)), dev.qTMX(list(GCS_AXES))
        self.limits = self._requested_limits.within(tmn, tmx)
        referenced = all(dev.qFRF(list(GCS_AXES)).values())
        if not referenced:
            if not self._reference:
                raise SafetyError("the hexapod is not referenced and reference=False; refusing to drive it")
            # FRF ends at the zero position of every axis (the C-887's reference point).
            outside = [
                f"{a} [{lo}, {hi}] {unit_of(a)}"
                for a, (lo, hi) in self.limits.workspace.items()
                if not lo <= 0.0 <= hi
            ]
            if outside:
                raise SafetyError(
                    "the hexapod is not referenced and referencing (FRF) ends at 0 on every axis, outside "
                    f"the soft workspace of {', '.join(outside)}; refusing to reference (reference it by "
                    "hand, or make the soft workspace contain 0)"
                )
        servo = dev.qSVO(list(GCS_AXES))
        if not all(servo.values()):
            dev.SVO(list(GCS_AXES), [True] * len(GCS_AXES))
        if not referenced:
            self._event("startup", "referencing (FRF)")
            dev.FRF(list(GCS_AXES))
            self._wait_referenced()
        has_vmo = getattr(dev, "HasqVMO", None)
        supported = bool(has_vmo()) if has_vmo is not None else hasattr(dev, "qVMO")
        self._has_vmo = self._check_vmo and supported
        velocity = self._optional("qVLS", lambda: float(dev.qVLS()))
        if (
            self.limits.max_velocity is not None
            and velocity is not None
            and velocity > self.limits.max_velocity
        ):
            dev.VLS(self.limits.max_velocity)
        self._info = {
            "address": self.address,
            "idn": idn,
            "axes": axes,
            "controller_limits": {a: (float(tmn[a]), float(tmx[a])) for a in GCS_AXES},
            "soft_limits": dict(self.limits.workspace),
            "max_step_mm": self.limits.max_step_mm,
            "max_step_deg": self.limits.max_step_deg,
            "vmo_check": self._has_vmo,
            "pivot": self._optional(
                "qSPI", lambda: {k: float(v) for k, v in dev.qSPI(["R", "S", "T"]).items()}
            ),
            "coordinate_system": self._optional(
                "qKEN", lambda: {str(k): str(v) for k, v in dev.qKEN().items()}
            ),
            "velocity": self._optional("qVLS", lambda: float(dev.qVLS())),
            "pipython": getattr(sys.modules.get("pipython"), "__version__", None),
        }
        self._event("startup", f"connected to {idn}")

    def _optional(self, command: str, read: Callable[[], Any]) -> Any:
        """A value not every controller answers. An unknown query gets no reply at all (a 7 s timeout
        and error 2), so ask only what the controller's ``HLP?`` lists (pipython's ``HasXXX()``)."""
        has = getattr(self._dev, f"Has{command}", None)
        if has is not None and not has():
            return None
        try:
            return read()
        except Exception as exc:
            if _is_link_failure(exc):
                raise
            return None

    def _wait_referenced(self) -> None:
        deadline = self.clock.now() + self._reference_timeout_s
        while self.clock.now() < deadline:
            if self._dev.IsControllerReady() and all(self._dev.qFRF(list(GCS_AXES)).values()):
                return
            self.clock.sleep(0.05)
        raise MotionTimeoutError(f"referencing did not finish in {self._reference_timeout_s} s")

    def _drop_link(self) -> None:
        dev, self._dev = self._dev, None
        if dev is not None:
            with contextlib.suppress(Exception):
                dev.close()

    def _reconnect(self) -> None:
        self._drop_link()
        last: BaseException | None = None
        for attempt in range(self._reconnect_attempts):
            try:
                self._dev = self._connect()
                referenced = self._dev.qFRF(list(GCS_AXES))
            except Exception as exc:
                last = exc
                self._drop_link()
                time.sleep(0.05 * 2**attempt)
                continue
            self.reconnects += 1
            self._event("reconnected", f"attempt {attempt + 1}")
            if not all(referenced.values()):
                self._latch("the controller lost its reference while disconnected")
            return
        raise ConnectionLostError(
            f"{self.address}: reconnecting failed after {self._reconnect_attempts} attempts: {last}"
        ) from last

    def _call(self, name: str, *args: Any, query: bool = True) -> Any:
        """Run one pipython command; on a lost link reconnect when idle and retry a query once."""
        with self._lock:
            if self._closed:
                raise SafetyError(f"{self.address}: the hexapod is closed")
            for retry in (True, False):
                if self._dev is None:
                    if self._moving:
                        raise ConnectionLostError(f"{self.address}: link lost during a move")
                    self._reconnect()
                try:
                    return getattr(self._dev, name)(*args)
                except (KeyboardInterrupt, SystemExit):
                    self._drop_link()  # interrupted mid-answer: the stream is out of step
                    raise
                except Exception as exc:
                    if not _is_link_failure(exc):
                        raise
                    self._event("link-lost", f"{name}: {exc}")
                    self._drop_link()
                    if self._moving or not query or not retry:
                        if self._moving:
                            self._latch(f"link lost during a move ({exc})")
                        raise ConnectionLostError(f"{self.address}: link lost during {name}: {exc}") from exc
            raise AssertionError("unreachable")

    # ------------------------------------------------------------------ state
    @property
    def faulted(self) -> str | None:
        """The reason of the latched fault, or None when enabled."""
        return self._fault

    @property
    def connected(self) -> bool:
        return self._dev is not None

    @property
    def wire(self) -> list[str]:
        """What was written to the controller recently (from the gateway's log), oldest first."""
        return list(getattr(getattr(self._dev, "_gateway", None), "sent", []))

    def info(self) -> dict[str, Any]:
        """Identity, axes, controller and soft limits, pivot (R S T, mm), coordinate system, velocity."""
        return dict(self._info)

    def _latch(self, reason: str) -> None:
        if self._fault is None:
            self._fault = reason
        self._event("fault", reason)

    def _require_enabled(self) -> None:
        if self._fault is not None:
            raise FaultLatchedError(
                f"{self.address}: motion is disabled after a fault ({self._fault}); "
                "call enable() once the cause is cleared"
            )

    def fault(self, reason: str) -> None:
        """Halt and latch: nothing moves until :meth:`enable`. Safe to call from any thread."""
        self._latch(reason)
        try:
            self.halt()
        except Exception as exc:
            self._event("fault", f"HLT failed: {exc}")

    def enable(self) -> None:
        """Clear a latched fault (reconnecting first if the link is down)."""
        with self._lock:
            if self._dev is None:
                self._reconnect()
            self._moving = False
            self._fault = None
            if not all(self._call("qFRF", list(GCS_AXES)).values()):
                self._latch("the hexapod is not referenced")
                self._require_enabled()
            self._event("enabled", "motion enabled")

    # ------------------------------------------------------------------ queries
    def position(self) -> dict[str, float]:
        """Actual position ``{"X": mm, ..., "W": deg}`` (GCS ``POS?``)."""
        answer = self._call("qPOS", list(GCS_AXES))
        return {a: float(answer[a]) for a in GCS_AXES}

    def target(self) -> dict[str, float]:
        """Commanded target (GCS ``MOV?``), the base of the next relative move."""
        answer = self._call("qMOV", list(GCS_AXES))
        return {a: float(answer[a]) for a in GCS_AXES}

    @property
    def velocity(self) -> float:
        """Platform velocity (GCS ``VLS?``)."""
        return float(self._call("qVLS"))

    def set_velocity(self, velocity: float) -> None:
        self.limits.check_velocity(velocity)
        self._require_enabled()
        self._call("VLS", float(velocity), query=False)

    # ------------------------------------------------------------------ motion
    def move_absolute(
        self, target: Mapping[str, float], *, wait: bool = True, timeout_s: float | None = None
    ) -> None:
        """Move to ``target`` (absolute, GCS ``MOV``); axes left out keep their target.

        Refused with :class:`SafetyError` if the target leaves the soft workspace or, where the
        controller answers ``VMO?``, its coupled workspace (the hexapod's ranges depend on each other).
        """
        command = normalize_command(target, "move_absolute")
        self._require_enabled()
        self.limits.check_target(command)
        with self._lock:
            # Axes left out keep the controller's target (MOV?, not a cache: see move_relative).
            base = command if len(command) == len(GCS_AXES) else {**self.target(), **command}
            self._check_reachable(base)
            self._move("MOV", command, wait, timeout_s)

    def move_relative(
        self, delta: Mapping[str, float], *, wait: bool = True, timeout_s: float | None = None
    ) -> None:
        """Move by ``delta`` from the controller's current target (``MOV?``).

        The base is read from the controller on every call, not cached: another client, a joystick or
        a macro may have moved the platform. The checked absolute target is then sent (``MOV``), so
        what was checked is what the controller gets. Refused with :class:`SafetyError` naming the
        axis if a component exceeds the per-step limit or the resulting target leaves the soft
        workspace; never clipped.
        """
        command = normalize_command(delta, "move_relative")
        self._require_enabled()
        self.limits.check_step(command)
        with self._lock:
            base = self.target()
            new_target = {a: base[a] + d for a, d in command.items()}
            self.limits.check_target(new_target)
            self._check_reachable({**base, **new_target})
            self._move("MOV", new_target, wait, timeout_s)

    def _check_reachable(self, target: dict[str, float]) -> None:
        if self._has_vmo and not self._call("qVMO", target):
            pose = ", ".join(f"{a}={v:.9g}" for a, v in target.items())
            raise SafetyError(
                f"target ({pose}) is outside the controller's coupled workspace (VMO? answered 0)"
            )

    def _move(self, name: str, command: dict[str, float], wait: bool, timeout_s: float | None) -> None:
        with self._lock:
            self._require_enabled()
            self._moving = True
            try:
                self._call(name, command, query=False)
            except BaseException as exc:
                self.fault(f"{name} failed: {type(exc).__name__}: {exc}")
                raise
        if wait:
            self.wait_on_target(list(command), timeout_s)
            self._check_target_kept(command)

    def _check_target_kept(self, command: dict[str, float]) -> None:
        """On target is not arrived: an ``HLT``/``STP`` from another client (an operator's emergency
        stop) makes the stopped pose the target, and ``ONT?`` then turns true short of ours. The
        controller's own error register cannot tell us (the other client's ``ERR?`` reads and clears
        the error 10), so compare its target with what we sent."""
        target = self.target()
        moved = {a: (v, target[a]) for a, v in command.items() if abs(target[a] - v) > _TARGET_KEPT_TOL}
        if moved:
            changed = ", ".join(f"{a} {sent:.9g} -> {now:.9g}" for a, (sent, now) in moved.items())
            reason = f"the move was stopped short of its target (controller target changed: {changed})"
            self.fault(reason)
            raise MotionStoppedError(f"{self.address}: {reason}; stopped by another client or a macro?")

    def wait_on_target(self, axes: list[str] | None = None, timeout_s: float | None = None) -> None:
        """Poll ``ONT?`` until ``axes`` (default all) are on target; halt and latch on timeout, fault or
        any exception (Ctrl-C included)."""
        axes = axes or list(GCS_AXES)
        timeout_s = self.limits.move_timeout_s if timeout_s is None else timeout_s
        started = self.clock.now()
        deadline = started + timeout_s
        ask_motion = hasattr(self._dev, "IsMoving")  # #5 tells the profile's end from settling
        profile_end: float | None = None
        # Short steps (the servo loop's) finish in a few ms; long moves should not hammer the link.
        poll_s = self._poll_s
        try:
            while True:
                self._require_enabled()
                if all(self._call("qONT", axes).values()):
                    now = self.clock.now()
                    end = now if profile_end is None else profile_end
                    self.last_wait = {"motion_s": end - started, "settling_s": now - end}
                    self._moving = False
                    return
                if ask_motion and profile_end is None and not any(self._call("IsMoving", axes).values()):
                    profile_end = self.clock.now()
                if self.clock.now() > deadline:
                    raise MotionTimeoutError(f"{self.address}: axes {axes} not on target after {timeout_s} s")
                self.clock.sleep(poll_s)  # releases the GIL for the camera threads
                poll_s = min(poll_s * 1.5, self._max_poll_s)
        except FaultLatchedError:
            raise
        except BaseException as exc:
            self.fault(f"{type(exc).__name__} while waiting on target: {exc}")
            raise

    def halt(self) -> None:
        """Stop all axes smoothly (GCS ``HLT``; the error 10 it sets is expected and masked)."""
        with self._lock:
            self._moving = False
            if self._closed:
                return
            for retry in (True, False):
                if self._dev is None:
                    self._reconnect()
                try:
                    self._dev.HLT(noraise=True)
                except Exception as exc:
                    if not (retry and _is_link_failure(exc)):
                        raise
                    self._event("link-lost", f"HLT: {exc}")
                    self._drop_link()
                    continue
                self._event("halt", "HLT sent")
                return

    def watch(
        self, cameras: Sequence[Any], timeout_s: float
    ) -> contextlib.AbstractContextManager[list[Watchdog]]:
        """Halt and latch when any of ``cameras`` delivers no frame for ``timeout_s``:
        ``with hexapod.watch(cameras, rig.frame_timeout_s): ...servo loop...``."""
        return frame_watchdogs(
            cameras, timeout_s, lambda address: self.fault(f"no frame from {address} for {timeout_s} s")
        )

    @contextlib.contextmanager
    def motion(self) -> Iterator[Hexapod]:
        """A block of motion: any exception escaping it (KeyboardInterrupt too) halts and latches."""
        try:
            yield self
        except BaseException as exc:
            self.fault(f"{type(exc).__name__} in a motion block: {exc}")
            raise

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Halt if a move is under way, then close the link (idempotent)."""
        with self._lock:
            if self._closed:
                return
            if self._moving and self._dev is not None:
                with contextlib.suppress(Exception):
                    self._dev.HLT(noraise=True)
            self._closed = True
            self._drop_link()
            if self._on_close is not None:
                self._on_close()

    def __enter__(self) -> Hexapod:
        return self

    def __exit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        if exc is not None and not self._closed:
            self.fault(f"{type(exc).__name__} with the hexapod open: {exc}")
        self.close()

    def __repr__(self) -> str:
        state = f"faulted: {self._fault}" if self._fault else "enabled"
        return f"<Hexapod {self.address} {state}>"


# ---------------------------------------------------------------------- addresses
def _pipython_device(gateway: Any) -> Any:
    from pipython import GCSDevice

    # One owner: the device closes the gateway (whose close is idempotent); never a second `with`.
    return GCSDevice(gateway=gateway)


def tcp_connector(host: str, port: int, timeout_ms: int) -> Connector:
    from .gateways import SocketGateway

    def connect() -> Any:
        gateway = SocketGateway(host, port, timeout_ms=timeout_ms)
        try:
            gateway.probe()
        except BaseException:
            gateway.close()
            raise
        return _pipython_device(gateway)

    return connect


PI_USB_VENDOR_ID = 0x1A72
_HOST = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?|\[[0-9A-Fa-f:.]+\]")
_GCS_FORMS = ("gcs+tcp://HOST:PORT", "gcs+serial://DEVICE?baud=N", "gcs+usb://SERIAL[?pid=0xPID]")


@dataclass(frozen=True)
class HexapodAddress:
    """A checked hexapod address (nothing opened): ``scheme`` is tcp, serial, usb or the scheme of a
    registered backend (:func:`register_hexapod_backend`); ``seed`` is a simulated controller's."""

    text: str
    scheme: str
    host: str = ""
    port: int = 50000
    device: str = ""
    baud: int = 115200
    serial_number: str = ""
    pid: int | None = None
    seed: int | None = None
    timeout_ms: int = 7000


@dataclass(frozen=True)
class HexapodBackend:
    """How :func:`open_hexapod` opens an address scheme other than PI's GCS links.

    ``parse(address, parts, query)`` checks the address (``parts``: its ``urlsplit``; ``query``: its
    options, from which it pops those it takes, e.g. with :func:`int_option`) without opening
    anything and returns the :class:`HexapodAddress` fields it sets; ``open(spec, limits=...,
    **options)`` opens the checked ``spec``; ``form`` is how its addresses are written (messages);
    ``scene(table)``, for a backend that renders its own cameras in-process, parses a rig file's
    ``[scene]`` table into (the scene, the camera options it gives), raising ``TypeError`` or
    ``ValueError`` naming the bad key.
    """

    form: str
    parse: Callable[[str, SplitResult, dict[str, str]], Mapping[str, Any]]
    open: Callable[..., Hexapod]
    scene: Callable[[Any], tuple[Any, dict[str, Any]]] | None = None


_BACKENDS: SchemeRegistry[HexapodBackend] = SchemeRegistry()


def register_hexapod_backend(scheme: str, backend: HexapodBackend) -> None:
    """Make ``SCHEME://...`` hexapod addresses open through ``backend`` (see :class:`SchemeRegistry`)."""
    _BACKENDS.register(scheme, backend)


def hexapod_backend(address: str) -> HexapodBackend | None:
    """The registered backend that opens ``address`` (None: PI's GCS links or an unknown scheme)."""
    return _BACKENDS.get(address.partition("://")[0])


def _address_forms() -> str:
    forms = [*_GCS_FORMS, *(backend.form for backend in _BACKENDS.all().values())]
    return ", ".join(forms[:-1]) + " or " + forms[-1]


def int_option(address: str, query: dict[str, str], key: str, lo: int, hi: int, default: Any) -> Any:
    """Pop option ``key`` of an address's ``query``: an integer in ``[lo, hi]``, else ``default``."""
    if key not in query:
        return default
    text = query.pop(key)
    try:
        value = int(text, 0)
    except ValueError:
        value = None
    if value is None or not lo <= value <= hi:
        raise ValueError(f"address {address!r}: {key}={text!r}: expected an integer in [{lo}, {hi}]")
    return value


def parse_hexapod_address(address: str) -> HexapodAddress:
    """Check a hexapod address completely (scheme, host, port, options) without opening anything.

    ``gcs+usb://SERIAL`` without ``?pid=``: the C-887's USB product id is not published (its manual
    lists TCP/IP and RS-232), so the product id is taken from the PI device (USB vendor 0x1A72) whose
    serial number is SERIAL when connecting.
    """
    if not isinstance(address, str):
        raise TypeError(f"address: expected a str, got {type(address).__name__}")
    if not address.isprintable() or any(c.isspace() for c in address):
        raise ValueError(
            f"address {address!r}: contains spaces or control characters; expected {_address_forms()}"
        )
    parts = urlsplit(address)
    if parts.fragment:
        raise ValueError(f"address {address!r}: unexpected '#...'; expected {_address_forms()}")
    raw_query = parse_qs(parts.query, keep_blank_values=True)
    query = {k: v[-1] for k, v in raw_query.items()}
    timeout_ms = int_option(address, query, "timeout_ms", 1, 600_000, 7000)
    scheme = parts.scheme
    found: HexapodAddress
    if scheme in _BACKENDS:
        found = HexapodAddress(
            address, scheme, timeout_ms=timeout_ms, **_BACKENDS[scheme].parse(address, parts, query)
        )
    elif scheme == "gcs+tcp":
        netloc = parts.netloc
        host, sep, port_text = netloc.rpartition(":")
        if not sep or netloc.endswith("]"):
            host, port_text = netloc, ""
        port = int(port_text) if port_text.isdigit() else (50000 if not port_text else 0)
        if not _HOST.fullmatch(host) or parts.path not in ("", "/") or not 1 <= port <= 65535:
            raise ValueError(
                f"address {address!r}: expected gcs+tcp://HOST:PORT with a host name or IP address "
                "and a port in [1, 65535] (C-887 default 50000)"
            )
        found = HexapodAddress(address, "tcp", host=host.strip("[]"), port=port, timeout_ms=timeout_ms)
    elif scheme == "gcs+serial":
        device = parts.netloc + parts.path
        if not device:
            raise ValueError(f"address {address!r}: expected gcs+serial://DEVICE?baud=N")
        baud = int_option(address, query, "baud", 50, 4_000_000, 115200)
        found = HexapodAddress(address, "serial", device=device, baud=baud, timeout_ms=timeout_ms)
    elif scheme == "gcs+usb":
        if not parts.netloc or parts.path not in ("", "/"):
            raise ValueError(f"address {address!r}: expected gcs+usb://SERIAL[?pid=0xPID]")
        pid = int_option(address, query, "pid", 1, 0xFFFF, None)
        found = HexapodAddress(address, "usb", serial_number=parts.netloc, pid=pid, timeout_ms=timeout_ms)
    else:
        raise ValueError(f"address {address!r}: unknown scheme {scheme!r}; expected {_address_forms()}")
    if query:
        raise ValueError(f"address {address!r}: unknown option(s) {sorted(query)}")
    return found


def usb_connector(serial_number: str, pid: int | None) -> Connector:
    def connect() -> Any:
        from pipython.pidevice.interfaces.piusb import PIUSB

        product = pid
        if product is None:
            listed = PIUSB.enumerate(PI_USB_VENDOR_ID)
            matches = [int(d["PID"], 16) for d in listed if d.get("SerialNumber") == serial_number]
            if not matches:
                serials = [d.get("SerialNumber") for d in listed]
                raise CannotConnectError(
                    f"gcs+usb://{serial_number}: no PI USB device with that serial number (found {serials})"
                )
            product = matches[0]
        gateway = PIUSB()
        gateway.connect(serial_number, product, PI_USB_VENDOR_ID)
        return _pipython_device(gateway)

    return connect


def open_hexapod(address: str = "sim://", *, limits: SafetyLimits | None = None, **options: Any) -> Hexapod:
    """Open, start up (servo on, reference if needed) and return a :class:`Hexapod`.

    Addresses (see :func:`parse_hexapod_address`): ``gcs+tcp://HOST:PORT`` (C-887 default port
    50000), ``gcs+serial://DEVICE?baud=N``, ``gcs+usb://SERIAL[?pid=0xPID]``, or the scheme of a
    registered backend: ``sim://`` (an in-process emulator on loopback; ``sim://?seed=N``; its
    ``emulator_config`` option is the emulator's ``HexapodEmulator(config)``). Optional query
    ``timeout_ms=`` (GCS read timeout). ``options`` go to :class:`Hexapod` (its ``clock`` also drives
    the ``sim://`` emulator's motion).
    """
    spec = parse_hexapod_address(address)
    backend = _BACKENDS.get(spec.scheme)
    if backend is not None:
        return backend.open(spec, limits=limits, **options)
    if spec.scheme == "tcp":
        connector = tcp_connector(spec.host, spec.port, spec.timeout_ms)
    elif spec.scheme == "serial":
        from .gateways import SerialGateway

        def connector() -> Any:
            return _pipython_device(SerialGateway(spec.device, spec.baud, timeout_ms=spec.timeout_ms))

    else:
        connector = usb_connector(spec.serial_number, spec.pid)
    return Hexapod(connector, address=address, limits=limits, **options)
