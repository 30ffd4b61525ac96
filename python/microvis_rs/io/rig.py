"""The rig file (TOML): hexapod address, the three cameras, the target's geometry and the safety limits.

Validated completely before anything is opened: an unknown key, a wrong type or a value out of range
raises :class:`RigConfigError` naming the key, e.g. ``[safety].max_step_mm: expected a positive
number, got -1``. ``load_rig()`` without a path loads the simulated rig shipped with the package
(``microvis_rs/rigs/sim.toml``); see that file for every key.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from .. import _native
from ..errors import CameraError, RigConfigError
from ..vocabulary import GCS_AXES
from .camera import Camera, camera_backends, check_camera_address, open_camera
from .hexapod import Hexapod, hexapod_backend, open_hexapod, parse_hexapod_address
from .safety import SafetyLimits

CAMERA_NAMES = ("m1", "m2", "m3")


@dataclass(frozen=True)
class CameraSpec:
    address: str
    exposure_us: float | None = None
    fps: float | None = None
    gain_db: float | None = None
    roi: tuple[int, int, int, int] | None = None

    def open(self, **options: Any) -> Camera:
        """Open the camera and apply its settings."""
        camera = open_camera(self.address, **options)
        try:
            if self.fps is not None:  # first: the exposure must fit in the frame period
                camera.fps = self.fps
            if self.exposure_us is not None:
                camera.exposure_us = self.exposure_us
            if self.gain_db is not None:
                camera.gain_db = self.gain_db
            if self.roi is not None:
                camera.roi = self.roi
        except BaseException:
            camera.close()
            raise
        return camera


@dataclass(frozen=True)
class RigSpec:
    hexapod_address: str
    reference: bool
    velocity: float | None
    cameras: dict[str, CameraSpec]
    target_diameter_mm: float
    target_length_mm: float
    safety: SafetyLimits
    frame_timeout_s: float
    source: str = "<builtin sim>"
    raw: dict[str, Any] = field(default_factory=dict, repr=False)
    #: The in-process simulated rig's ``[scene]`` table (``simulation.scene.SCENE_KEYS``; validated).
    scene: dict[str, Any] = field(default_factory=dict)
    #: ``[hexapod.motion]``: the controller's motion law (``MOTION_KEYS``; ``command_delay_s``
    #: defaults to 0), or None.
    motion: dict[str, float] | None = None

    def motion_law(self) -> tuple[_native.MotionModel, float] | None:
        """``[hexapod.motion]`` as the continuous servo's ``(MotionModel, command_delay_s)``, or None."""
        if self.motion is None:
            return None
        law = {k: v for k, v in self.motion.items() if k != "command_delay_s"}
        return _native.MotionModel(**law), self.motion.get("command_delay_s", 0.0)

    def with_scene(self, preset: str) -> RigSpec:
        """This rig with its scene on ``preset`` (the ``[scene]`` table's other keys still override it)."""
        return _checked_scene(replace(self, scene={**self.scene, "preset": preset}), "--scene")

    def simulated_scene(self) -> tuple[Any, dict[str, Any]]:
        """The in-process simulated rig's :class:`~microvis_rs.simulation.scene.Scene` and the camera
        options (``noise``, ``seed``) its ``[scene]`` gives."""
        return _scene_parser(self)(self.scene)

    def open_hexapod(self, **options: Any) -> Hexapod:
        hexapod = open_hexapod(self.hexapod_address, limits=self.safety, reference=self.reference, **options)
        hexapod.motion_law = self.motion_law()
        try:
            if self.velocity is not None:
                hexapod.set_velocity(self.velocity)
        except BaseException:
            hexapod.close()
            raise
        return hexapod

    def open_cameras(self, **options: Any) -> dict[str, Camera]:
        """Open m1, m2, m3 (all or none: a failure closes those already open)."""
        opened: dict[str, Camera] = {}
        try:
            for name, spec in self.cameras.items():
                opened[name] = spec.open(**options)
        except BaseException:
            for camera in opened.values():
                camera.close()
            raise
        return opened


# Accepted ranges (units of the rig file): wide enough for any M-810/C-887 rig, narrow enough to
# refuse a typo (1e9, 5e-324) before it reaches the controller.
RANGES = {
    "velocity": (1e-4, 10.0, "mm/s"),  # the M-810 moves at most a few mm/s
    "max_velocity": (1e-4, 10.0, "mm/s"),
    "max_step_mm": (1e-4, 5.0, "mm"),  # 0.1 um (the hexapod's resolution) .. a quarter of its travel
    "max_step_deg": (1e-4, 10.0, "deg"),
    "frame_timeout_s": (0.05, 60.0, "s"),
    "move_timeout_s": (0.1, 3600.0, "s"),
    "exposure_us": (1.0, 1e7, "us"),
    "fps": (0.1, 1000.0, "frames/s"),
    "gain_db": (-50.0, 50.0, "dB"),
    "diameter_mm": (1e-3, 100.0, "mm"),
    "length_mm": (1e-3, 100.0, "mm"),
    # [hexapod.motion]: the controller's motion law (what the continuous servo's latency
    # compensation plans with on a hexapod that is not the in-process emulator); the emulator's
    # own config ranges
    "acceleration_mm_s2": (1e-6, 1e9, "mm/s^2"),
    "jerk_mm_s3": (1e-6, 1e12, "mm/s^3"),
    "servo_overshoot": (1e-6, 0.5, "(a fraction)"),
    "servo_settling_time_s": (1e-5, 10.0, "s"),
    "rotation_deg_per_mm": (1e-6, 1e3, "deg/mm"),
    "command_delay_s": (0.0, 0.99, "s"),
}
MOTION_KEYS = (
    "acceleration_mm_s2",
    "jerk_mm_s3",
    "servo_overshoot",
    "servo_settling_time_s",
    "rotation_deg_per_mm",
    "command_delay_s",
)


class TomlTable:
    """Typed reads from one TOML table. ``keys``: the valid keys, so that an unknown key (a typo) is
    named, with the nearest valid one, before any "missing" message for the key it displaced."""

    def __init__(self, data: Any, name: str, keys: Iterable[str] | None = None) -> None:
        if not isinstance(data, dict):
            raise RigConfigError(f"{name or 'the file'}: expected a table, got {type(data).__name__}")
        self.data, self.name, self.seen = data, name, set[str]()
        if keys is not None:
            self._refuse_unknown(set(keys))

    def key(self, key: str) -> str:
        return f"{self.name}.{key}" if self.name else f"[{key}]"

    def _refuse_unknown(self, valid: set[str]) -> None:
        unknown = sorted(set(self.data) - valid)
        if unknown:
            near = difflib.get_close_matches(unknown[0], sorted(valid), n=1)
            hint = f"; did you mean `{near[0]}`?" if near else f"; expected one of {sorted(valid)}"
            raise RigConfigError(f"`{self.key(unknown[0])}`: unknown key{hint}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = ..., *, what: str) -> Any:
        self.seen.add(key)
        if key not in self.data:
            if default is ...:
                raise RigConfigError(f"{self.key(key)}: missing; expected {what}")
            return default
        value = self.data[key]
        if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
            raise RigConfigError(f"{self.key(key)}: expected {what}, got {value!r}")
        if not isinstance(value, kind):
            raise RigConfigError(f"{self.key(key)}: expected {what}, got {value!r}")
        return value

    def number(self, key: str, default: Any = ...) -> Any:
        """A number inside ``RANGES[key]`` (nan and inf refused), or ``default``."""
        lo, hi, unit = RANGES[key]
        what = f"a number in [{lo:g}, {hi:g}] {unit}"
        value = self.get(key, (int, float), default, what=what)
        if value is None or value is default:
            return value
        if not lo <= value <= hi:
            raise RigConfigError(f"{self.key(key)}: expected {what}, got {value!r}")
        return float(value)

    def table(self, key: str, default: Any = ..., keys: Iterable[str] | None = None) -> TomlTable | None:
        value = self.get(key, dict, default, what="a table")
        return None if value is None else TomlTable(value, f"[{self.name.strip('[]')}.{key}]", keys)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.seen)
        if unknown:
            raise RigConfigError(f"{self.key(unknown[0])}: unknown key")


def parse_rig(data: dict[str, Any], source: str = "<dict>") -> RigSpec:
    """Validate a parsed rig file; raise :class:`RigConfigError` naming the first bad key."""
    try:
        return _parse(data, source)
    except RigConfigError as exc:
        raise RigConfigError(f"{exc} (in {source})") from None


def _camera(spec: TomlTable, name: str) -> CameraSpec:
    address = spec.get("address", str, what="a camera address such as 'sim://1'")
    try:
        scheme = check_camera_address(address)
    except (ValueError, CameraError) as exc:
        raise RigConfigError(f"{spec.key('address')}: {exc}") from None
    roi = spec.get("roi", list, None, what="[x, y, width, height] integers")
    if roi is not None and (
        len(roi) != 4
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in roi)
        or min(roi[:2]) < 0
        or min(roi[2:]) <= 0
    ):
        raise RigConfigError(f"{spec.key('roi')}: expected [x, y, width, height] integers, got {roi!r}")
    camera = CameraSpec(
        address=address,
        exposure_us=spec.number("exposure_us", None),
        fps=spec.number("fps", None),
        gain_db=spec.number("gain_db", None),
        roi=None if roi is None else (roi[0], roi[1], roi[2], roi[3]),
    )
    backends = camera_backends()
    for feature in ("exposure_us", "fps", "gain_db", "roi"):
        if getattr(camera, feature) is not None and feature not in backends[scheme].features:
            having = " and ".join(f"{s}://" for s, b in backends.items() if feature in b.features)
            raise RigConfigError(
                f"{spec.key(feature)}: a {scheme}:// camera has no {feature}; only {having} cameras do"
            )
    return camera


def _parse(data: dict[str, Any], source: str) -> RigSpec:
    root = TomlTable(data, "", ("hexapod", "cameras", "target", "safety", "scene"))

    hexapod = TomlTable(
        root.get("hexapod", dict, what="a [hexapod] table"),
        "[hexapod]",
        ("address", "reference", "velocity", "motion"),
    )
    address = hexapod.get("address", str, what="an address such as 'sim://' or 'gcs+tcp://HOST:PORT'")
    try:
        parse_hexapod_address(address)
    except ValueError as exc:
        raise RigConfigError(f"{hexapod.key('address')}: {exc}") from None
    reference = hexapod.get("reference", bool, True, what="true or false")
    velocity = hexapod.number("velocity", None)
    motion_table = hexapod.table("motion", None, MOTION_KEYS)
    motion = None
    if motion_table is not None:
        motion = {k: motion_table.number(k) for k in MOTION_KEYS if k != "command_delay_s"}
        motion["command_delay_s"] = motion_table.number("command_delay_s", 0.0)
        law = {k: v for k, v in motion.items() if k != "command_delay_s"}
        try:
            _native.MotionModel(**law)
        except ValueError as exc:
            raise RigConfigError(f"[hexapod.motion]: {exc}") from None

    cameras_table = TomlTable(
        root.get("cameras", dict, what="a [cameras] table with m1, m2, m3"), "[cameras]", CAMERA_NAMES
    )
    cameras: dict[str, CameraSpec] = {}
    for name in CAMERA_NAMES:
        table = cameras_table.get(name, dict, what=f"a [cameras.{name}] table")
        spec = TomlTable(table, f"[cameras.{name}]", ("address", "exposure_us", "fps", "gain_db", "roi"))
        cameras[name] = _camera(spec, name)

    target = TomlTable(
        root.get("target", dict, what="a [target] table"), "[target]", ("diameter_mm", "length_mm")
    )
    diameter = target.number("diameter_mm")
    length = target.number("length_mm")

    safety_keys = (
        "max_step_mm",
        "max_step_deg",
        "frame_timeout_s",
        "move_timeout_s",
        "max_velocity",
        "workspace",
    )
    safety = TomlTable(root.get("safety", dict, what="a [safety] table"), "[safety]", safety_keys)
    max_step_mm = safety.number("max_step_mm")
    max_step_deg = safety.number("max_step_deg")
    frame_timeout_s = safety.number("frame_timeout_s", 1.0)
    move_timeout_s = safety.number("move_timeout_s", 30.0)
    max_velocity = safety.number("max_velocity", None)
    if velocity is not None and max_velocity is not None and velocity > max_velocity:
        raise RigConfigError(
            f"{hexapod.key('velocity')}: {velocity} mm/s exceeds [safety].max_velocity = {max_velocity} mm/s"
        )
    workspace: dict[str, tuple[float, float]] = {}
    limits = safety.table("workspace", None, GCS_AXES)
    if limits is not None:
        for axis in GCS_AXES:
            pair = limits.get(axis, list, None, what="[min, max] numbers with min < max")
            if pair is None:
                continue
            if (
                len(pair) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in pair)
                or not all(math.isfinite(v) for v in pair)
                or not pair[0] < pair[1]
            ):
                raise RigConfigError(
                    f"{limits.key(axis)}: expected [min, max] numbers with min < max, got {pair!r}"
                )
            workspace[axis] = (float(pair[0]), float(pair[1]))
    rig = RigSpec(
        hexapod_address=address,
        reference=reference,
        velocity=velocity,
        cameras=cameras,
        target_diameter_mm=diameter,
        target_length_mm=length,
        safety=SafetyLimits(max_step_mm, max_step_deg, workspace, max_velocity, move_timeout_s),
        frame_timeout_s=frame_timeout_s,
        source=source,
        raw=data,
        scene=root.get("scene", dict, {}, what="a [scene] table"),
        motion=motion,
    )
    return _checked_scene(rig, "[scene]")


def _checked_scene(rig: RigSpec, what: str) -> RigSpec:
    """``rig`` once its scene is valid; a scene needs the in-process simulated rig (the emulator in
    another process has its own ``--config`` ``[scene]``, a real rig none)."""
    if not rig.scene:
        return rig
    parse_scene_table = _scene_parser(rig, what)
    if "seed" in rig.scene:
        raise RigConfigError(
            f"{what}: `seed`: the in-process rig's noise is seeded by the experiment configuration's "
            "[run] seed"
        )
    try:
        parse_scene_table(rig.scene)
    except (TypeError, ValueError) as exc:
        raise RigConfigError(str(exc) if what == "[scene]" else f"{what}: {exc}") from None
    return rig


def _scene_parser(rig: RigSpec, what: str = "[scene]") -> Callable[[Any], tuple[Any, dict[str, Any]]]:
    """How ``rig``'s hexapod backend parses a ``[scene]`` table; only a backend that renders its
    cameras in-process (the simulated rig, ``sim://``) has one."""
    backend = hexapod_backend(rig.hexapod_address)
    if backend is None or backend.scene is None:
        raise RigConfigError(
            f"{what}: a scene is rendered by the in-process simulated rig (hexapod 'sim://') only; "
            f"{rig.hexapod_address} images its own (an emulator in another process: its --config [scene])"
        )
    return backend.scene


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; every failure (unreadable, not UTF-8, bad or absurdly nested TOML) is
    one :class:`RigConfigError` line naming the file."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise RigConfigError(f"cannot read {what} {source!r}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise RigConfigError(
            f"{what} {source!r} is not UTF-8 text (byte {exc.start}: {exc.reason})"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigConfigError(f"{source}: not valid TOML: {exc}") from exc
    except RecursionError:
        raise RigConfigError(f"{source}: not valid TOML: tables or arrays nested too deeply") from None


def load_rig(path: str | Path | None = None) -> RigSpec:
    """Read and validate a rig file; ``None`` loads the simulated rig shipped with the package."""
    if path is None:
        text = resources.files("microvis_rs").joinpath("rigs/sim.toml").read_text(encoding="utf-8")
        source = "microvis_rs/rigs/sim.toml"
        return parse_rig(tomllib.loads(text), source)
    return parse_rig(read_toml(path, "rig file"), str(path))
