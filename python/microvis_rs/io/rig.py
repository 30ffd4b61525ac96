"""The rig file (TOML): hexapod address, the three cameras, the target's geometry and the safety limits.

Validated completely before anything is opened: an unknown key, a wrong type or a value out of range
raises :class:`RigConfigError` naming the key, e.g. ``[safety].max_step_mm: expected a positive
number, got -1``. ``load_rig()`` without a path loads the simulated rig shipped with the package
(``microvis_rs/rigs/sim.toml``); see that file for every key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import RigConfigError
from .camera import Camera, open_camera
from .hexapod import Hexapod, open_hexapod
from .safety import AXES, SafetyLimits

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
class Rig:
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

    def open_hexapod(self, **options: Any) -> Hexapod:
        hexapod = open_hexapod(self.hexapod_address, limits=self.safety, reference=self.reference, **options)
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


class _Section:
    """Typed reads from one TOML table; leftover keys are reported as unknown."""

    def __init__(self, data: Any, name: str) -> None:
        if not isinstance(data, dict):
            raise RigConfigError(f"{name}: expected a table, got {type(data).__name__}")
        self.data, self.name, self.seen = data, name, set[str]()

    def key(self, key: str) -> str:
        return f"{self.name}.{key}" if self.name else f"[{key}]"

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

    def positive(self, key: str, default: Any = ...) -> Any:
        value = self.get(key, (int, float), default, what="a positive number")
        if value is not None and value is not default and not (math.isfinite(value) and value > 0):
            raise RigConfigError(f"{self.key(key)}: expected a positive number, got {value!r}")
        return None if value is None else float(value)

    def table(self, key: str, default: Any = ...) -> _Section | None:
        value = self.get(key, dict, default, what="a table")
        return None if value is None else _Section(value, f"[{self.name.strip('[]')}.{key}]")

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.seen)
        if unknown:
            raise RigConfigError(f"{self.key(unknown[0])}: unknown key")


def parse_rig(data: dict[str, Any], source: str = "<dict>") -> Rig:
    """Validate a parsed rig file; raise :class:`RigConfigError` naming the first bad key."""
    try:
        return _parse(data, source)
    except RigConfigError as exc:
        raise RigConfigError(f"{exc} (in {source})") from None


def _parse(data: dict[str, Any], source: str) -> Rig:
    root = _Section(data, "")

    hexapod = _Section(root.get("hexapod", dict, what="a [hexapod] table"), "[hexapod]")
    address = hexapod.get("address", str, what="an address such as 'sim://' or 'gcs+tcp://HOST:PORT'")
    reference = hexapod.get("reference", bool, True, what="true or false")
    velocity = hexapod.positive("velocity", None)
    hexapod.done()

    cameras_table = _Section(root.get("cameras", dict, what="a [cameras] table with m1, m2, m3"), "[cameras]")
    cameras: dict[str, CameraSpec] = {}
    for name in CAMERA_NAMES:
        spec = _Section(cameras_table.get(name, dict, what=f"a [cameras.{name}] table"), f"[cameras.{name}]")
        roi = spec.get("roi", list, None, what="[x, y, width, height] integers")
        if roi is not None and (
            len(roi) != 4
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in roi)
            or min(roi[:2]) < 0
            or min(roi[2:]) <= 0
        ):
            raise RigConfigError(f"{spec.key('roi')}: expected [x, y, width, height] integers, got {roi!r}")
        gain = spec.get("gain_db", (int, float), None, what="a number (dB)")
        cameras[name] = CameraSpec(
            address=spec.get("address", str, what="a camera address such as 'sim://1'"),
            exposure_us=spec.positive("exposure_us", None),
            fps=spec.positive("fps", None),
            gain_db=None if gain is None else float(gain),
            roi=None if roi is None else (roi[0], roi[1], roi[2], roi[3]),
        )
        spec.done()
    cameras_table.done()

    target = _Section(root.get("target", dict, what="a [target] table"), "[target]")
    diameter = target.positive("diameter_mm")
    length = target.positive("length_mm")
    target.done()

    safety = _Section(root.get("safety", dict, what="a [safety] table"), "[safety]")
    max_step_mm = safety.positive("max_step_mm")
    max_step_deg = safety.positive("max_step_deg")
    frame_timeout_s = safety.positive("frame_timeout_s", 1.0)
    move_timeout_s = safety.positive("move_timeout_s", 30.0)
    max_velocity = safety.positive("max_velocity", None)
    workspace: dict[str, tuple[float, float]] = {}
    limits = safety.table("workspace", None)
    if limits is not None:
        for axis in AXES:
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
        limits.done()
    safety.done()
    root.done()
    return Rig(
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
    )


def load_rig(path: str | Path | None = None) -> Rig:
    """Read and validate a rig file; ``None`` loads the simulated rig shipped with the package."""
    if path is None:
        text = resources.files("microvis_rs").joinpath("rigs/sim.toml").read_text(encoding="utf-8")
        source = "microvis_rs/rigs/sim.toml"
    else:
        source = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise RigConfigError(f"cannot read rig file {source!r}: {exc.strerror}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigConfigError(f"{source}: not valid TOML: {exc}") from exc
    return parse_rig(data, source)
