"""The emulated rig's configuration: :class:`HexapodConfig`, its presets, validation and TOML layout.

Defaults are a hexapod of the paper's class (PI M-810 with a C-887-class controller). Each key of
:data:`KEYS` names its unit and where its default comes from; "assumption" marks the values no
datasheet at hand confirms (no M-810 datasheet was found: the travel and velocity are recalled
values, to be read from a real controller with ``TMN?``/``TMX?``/``VLS?``). ``microvis hexapod-sim
--print-config`` prints them all as a commented TOML file (:func:`config_toml`).

Presets: ``realistic`` (the defaults) and ``fast`` (quick motion, no latency, instant settling and
referencing, for unit tests). A TOML file picks one with the top-level key ``preset``; every other
key overrides it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from ... import paper
from ...vocabulary import GCS_AXES
from ..scene import SCENE_KEYS, parse_scene_table
from .checks import check_count, check_real, check_vector
from .faults import FaultSettings
from .workspace import within_travel

PIVOT_COORDINATES = ("R", "S", "T")


def _rotation_repeatability_deg(microradians: Sequence[float]) -> tuple[float, ...]:
    return tuple(math.degrees(value * 1e-6) for value in microradians)


_RECALLED = "M-810 value recalled without a datasheet (assumption)"


@dataclass(frozen=True)
class HexapodConfig:
    """Everything that makes one emulated rig. Units: mm, deg, s (see :data:`KEYS`)."""

    travel_min: tuple[float, ...] = (-20.0, -20.0, -6.5, -10.0, -10.0, -30.0)
    travel_max: tuple[float, ...] = (20.0, 20.0, 6.5, 10.0, 10.0, 30.0)
    coupled_rotation_limit: bool = True
    velocity_mm_s: float = 1.0
    max_velocity_mm_s: float = 2.5
    rotation_deg_per_mm: float = 1.375
    acceleration_mm_s2: float = 20.0
    jerk_mm_s3: float = 5000.0
    # The paper's M-810 (microvis_rs.paper): 2/2/0.5 um and 3/3/15 urad
    repeatability: tuple[float, ...] = (
        *(um * 1e-3 for um in paper.REPEATABILITY_UM),
        *_rotation_repeatability_deg(paper.REPEATABILITY_URAD),
    )
    min_increment: tuple[float, ...] = (1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4)
    initial_pose: tuple[float, ...] = (0.0,) * 6
    pivot: tuple[float, ...] = (0.0, 0.0, 0.0)
    reversal_fraction: float = 0.25
    scale_error_fixed: tuple[float, ...] = (0.0,) * 6
    scale_error_sigma: float = 5e-5
    error_correlation_mm: float = 0.1
    drift: tuple[float, ...] = (0.0,) * 6
    vibration: tuple[float, ...] = (0.0,) * 6
    servo_overshoot: float = 0.05
    servo_settling_time_s: float = 0.03
    on_target_tolerance: tuple[float, ...] = (1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4)
    on_target_dwell_s: float = 0.01
    reference_time_s: float = 1.0
    command_latency_s: float = 0.002
    seed: int = 0
    model: str = "C-887.52"
    serial_number: str = "0"
    firmware: str = "1.0.0.0"
    max_clients: int = 2
    idle_timeout_s: float = 60.0
    max_line_length: int = 512
    faults: FaultSettings = field(default_factory=FaultSettings)
    scene: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in (
            "travel_min",
            "travel_max",
            "repeatability",
            "min_increment",
            "initial_pose",
            "on_target_tolerance",
            "scale_error_fixed",
            "drift",
            "vibration",
        ):
            object.__setattr__(self, name, check_vector(name, getattr(self, name), 6))
        object.__setattr__(self, "pivot", check_vector("pivot", self.pivot, 3))
        for axis, low, high in zip(GCS_AXES, self.travel_min, self.travel_max, strict=True):
            if not low <= 0.0 <= high or low == high:
                raise ValueError(
                    f"travel range of {axis} must contain 0 and be non-empty, got [{low}, {high}]"
                )
        if any(value < 0 for value in self.repeatability):
            raise ValueError(f"repeatability must be >= 0, got {self.repeatability}")
        if any(value <= 0 for value in self.min_increment):
            raise ValueError(f"min_increment must be > 0, got {self.min_increment}")
        if any(value < 0 for value in self.vibration):
            raise ValueError(f"vibration must be >= 0, got {self.vibration}")
        if any(abs(value) > 0.01 for value in self.scale_error_fixed):
            raise ValueError(f"scale_error_fixed must be within +/-0.01 (1 %), got {self.scale_error_fixed}")
        check_real("reversal_fraction", self.reversal_fraction, minimum=0.0, maximum=1.0)
        check_real("scale_error_sigma", self.scale_error_sigma, minimum=0.0, maximum=0.01)
        check_real("error_correlation_mm", self.error_correlation_mm, minimum=1e-9, maximum=1e3)
        if any(value <= 0 for value in self.on_target_tolerance):
            raise ValueError(f"on_target_tolerance must be > 0, got {self.on_target_tolerance}")
        if not within_travel(self, self.initial_pose):
            raise ValueError(f"initial_pose {self.initial_pose} is outside the travel range")
        check_real("max_velocity_mm_s", self.max_velocity_mm_s, maximum=1e3, minimum=0.0, open_minimum=True)
        check_real(
            "velocity_mm_s",
            self.velocity_mm_s,
            maximum=self.max_velocity_mm_s,
            minimum=0.0,
            open_minimum=True,
        )
        check_real(
            "rotation_deg_per_mm", self.rotation_deg_per_mm, maximum=1e3, minimum=0.0, open_minimum=True
        )
        check_real("acceleration_mm_s2", self.acceleration_mm_s2, maximum=1e9, minimum=0.0, open_minimum=True)
        check_real("jerk_mm_s3", self.jerk_mm_s3, maximum=1e12, minimum=0.0, open_minimum=True)
        check_real("servo_overshoot", self.servo_overshoot, minimum=1e-6, maximum=0.5)
        check_real("servo_settling_time_s", self.servo_settling_time_s, minimum=1e-5, maximum=10.0)
        check_real("on_target_dwell_s", self.on_target_dwell_s, minimum=0.0, maximum=10.0)
        check_real("reference_time_s", self.reference_time_s, minimum=0.0, maximum=3600.0)
        check_real("command_latency_s", self.command_latency_s, minimum=0.0, maximum=1.0)
        check_real("idle_timeout_s", self.idle_timeout_s, maximum=86400.0, minimum=0.0, open_minimum=True)
        for name in ("seed", "max_clients", "max_line_length"):
            check_count(name, getattr(self, name))
        if self.max_clients < 1 or self.max_line_length < 1:
            raise ValueError("max_clients and max_line_length must be >= 1")
        for name in ("model", "serial_number", "firmware"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value or "," in value or not value.isprintable():
                raise ValueError(f"{name} must be a non-empty printable string without commas, got {value!r}")
        if not isinstance(self.faults, FaultSettings):
            raise TypeError(f"faults must be a FaultSettings, got {type(self.faults).__name__}")
        parse_scene_table(self.scene)  # validated here, so a bad [scene] stops the emulator at start-up
        object.__setattr__(self, "scene", dict(self.scene))

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> HexapodConfig:
        """The preset ``name`` (see :data:`PRESETS`) with some fields replaced."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
        return cls(**{**PRESETS[name], **overrides})

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> HexapodConfig:
        """Build from the TOML layout (see :data:`KEYS`); unknown keys are errors."""
        preset = data.get("preset", "realistic")
        if not isinstance(preset, str) or preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
        base = cls.preset(preset)
        values: dict[str, Any] = {}
        faults: dict[str, Any] = {}
        by_place = {(key.section, key.name): key for key in KEYS}
        sections = sorted({key.section for key in KEYS if key.section} | {"scene"})
        for section, content in data.items():
            if section == "preset":
                continue
            if section == "scene":  # checked as a whole by parse_scene_table
                values["scene"] = content
                continue
            if (None, section) in by_place:
                values[by_place[None, section].field] = content
                continue
            if section not in sections:
                raise ValueError(
                    f"unknown config section [{section}]; expected 'preset', 'seed' or one of {sections}"
                )
            if not isinstance(content, Mapping):
                raise TypeError(f"config section [{section}] must be a table")
            for name, value in content.items():
                key = by_place.get((section, name))
                if key is None:
                    known = sorted(k.name for k in KEYS if k.section == section)
                    raise ValueError(f"unknown key {name!r} in [{section}]; expected one of {known}")
                if section == "faults":
                    faults[key.field] = value
                elif key.half is None:
                    values[key.field] = value
                else:
                    values.setdefault(key.field, list(getattr(base, key.field)))
                    values[key.field][3 * key.half : 3 * key.half + 3] = check_vector(
                        f"[{section}].{name}", value, 3
                    )
        return dataclasses.replace(
            base, **values, faults=dataclasses.replace(base.faults, **faults) if faults else base.faults
        )

    @classmethod
    def from_toml(cls, path: str | Path) -> HexapodConfig:
        with open(path, "rb") as handle:
            return cls.from_mapping(tomllib.load(handle))


class Key(NamedTuple):
    """One TOML key: its section (None = top level), name, the config field it sets (``half``: 0 for
    X Y Z, 1 for U V W of a 6-vector), its unit and the source of its default."""

    section: str | None
    name: str
    field: str
    half: int | None
    unit: str
    source: str


_XYZ, _UVW = 0, 1
KEYS: tuple[Key, ...] = (
    Key(None, "seed", "seed", None, "", "repeatability noise and fault draws"),
    Key("controller", "model", "model", None, "", "second field of *IDN?; PIPython sees a C-887"),
    Key("controller", "serial_number", "serial_number", None, "", "third field of *IDN?"),
    Key("controller", "firmware", "firmware", None, "", "fourth field of *IDN?"),
    Key("controller", "max_clients", "max_clients", None, "connections",
        "simultaneous TCP clients; one more gets error 1090 (assumption: 2, so an emergency HLT "
        "gets through while the servo is connected)"),
    Key("controller", "idle_timeout_s", "idle_timeout_s", None, "s",
        "a client silent this long is disconnected (assumption)"),
    Key("controller", "max_line_length", "max_line_length", None, "bytes",
        "longer lines are error 3 (assumption)"),
    Key("controller", "reference_time_s", "reference_time_s", None, "s",
        "least duration of FRF (assumption)"),
    Key("controller", "command_latency_s", "command_latency_s", None, "s",
        "processing time before each command takes effect and answers (assumption)"),
    Key("travel", "min", "travel_min", None, "mm, deg", f"TMN? for X Y Z U V W; {_RECALLED}"),
    Key("travel", "max", "travel_max", None, "mm, deg", f"TMX?; {_RECALLED}"),
    Key("travel", "coupled_rotation", "coupled_rotation_limit", None, "",
        "also limit (U/Umax)^2 + (V/Vmax)^2 + (W/Wmax)^2 <= 1, a stand-in for the strut lengths"),
    Key("motion", "velocity_mm_s", "velocity_mm_s", None, "mm/s", "VLS at power-up (assumption)"),
    Key("motion", "max_velocity_mm_s", "max_velocity_mm_s", None, "mm/s", f"VLS limit; {_RECALLED}"),
    Key("motion", "rotation_deg_per_mm", "rotation_deg_per_mm", None, "deg/mm",
        f"rotation speed per VLS (3.4 deg/s at 2.5 mm/s); {_RECALLED}"),
    Key("motion", "acceleration_mm_s2", "acceleration_mm_s2", None, "mm/s^2",
        "path acceleration limit (assumption)"),
    Key("motion", "jerk_mm_s3", "jerk_mm_s3", None, "mm/s^3", "path jerk limit (assumption)"),
    Key("motion", "repeatability_mm", "repeatability", _XYZ, "mm",
        "per-move error bound X Y Z, the paper's table (2, 2, 0.5 um)"),
    Key("motion", "repeatability_deg", "repeatability", _UVW, "deg",
        "per-move error bound U V W, the paper's table (3, 3, 15 urad)"),
    Key("motion", "min_increment_mm", "min_increment", _XYZ, "mm",
        "smallest step X Y Z (assumption; M-810 recalled ~0.2 um)"),
    Key("motion", "min_increment_deg", "min_increment", _UVW, "deg", "smallest step U V W (assumption)"),
    Key("motion", "initial_pose", "initial_pose", None, "mm, deg", "pose at power-up"),
    Key("motion", "pivot", "pivot", None, "mm", "SPI R S T at power-up"),
    Key("errors", "reversal_fraction", "reversal_fraction", None, "fraction of the repeatability",
        "hysteresis +/-h on each axis after a move in each direction, h = this * repeatability (assumption)"),
    Key("errors", "scale_error_fixed", "scale_error_fixed", None, "fraction",
        "fixed scale (calibration) error per axis X..W (assumption: calibrated, 0)"),
    Key("errors", "scale_error_sigma", "scale_error_sigma", None, "fraction",
        "sigma of the random scale error drawn per unit (seed) and axis (assumption: 50 ppm)"),
    Key("errors", "error_correlation_mm", "error_correlation_mm", None, "mm",
        "path length beyond which a move's random error is drawn afresh (assumption)"),
    Key("errors", "drift_mm_s", "drift", _XYZ, "mm/s", "slow drift X Y Z, e.g. thermal (off)"),
    Key("errors", "drift_deg_s", "drift", _UVW, "deg/s", "slow drift U V W (off)"),
    Key("errors", "vibration_mm", "vibration", _XYZ, "mm", "sigma of the noise at rest X Y Z (off)"),
    Key("errors", "vibration_deg", "vibration", _UVW, "deg", "sigma of the noise at rest U V W (off)"),
    Key("servo", "overshoot", "servo_overshoot", None, "fraction",
        "step-response overshoot of the position servo (assumption)"),
    Key("servo", "settling_time_s", "servo_settling_time_s", None, "s",
        "2 % step settling time of the servo (assumption: tens of ms for this class)"),
    Key("servo", "on_target_tolerance_mm", "on_target_tolerance", _XYZ, "mm",
        "ONT? window X Y Z (0.1 um, as acquaman issue 1461 saw on a C-887)"),
    Key("servo", "on_target_tolerance_deg", "on_target_tolerance", _UVW, "deg",
        "ONT? window U V W (assumption)"),
    Key("servo", "on_target_dwell_s", "on_target_dwell_s", None, "s",
        "time inside the window before ONT? turns true (assumption)"),
    *(
        Key("faults", f.name, f.name, None, "ms" if f.name.endswith("_ms") else "",
            "communication fault injection at start-up (0 = none)")
        for f in dataclasses.fields(FaultSettings)
    ),
)  # fmt: skip

PRESETS: dict[str, dict[str, Any]] = {
    "realistic": {},
    "fast": {
        "velocity_mm_s": 50.0,
        "max_velocity_mm_s": 100.0,
        "acceleration_mm_s2": 1e6,
        "jerk_mm_s3": 1e10,
        "servo_settling_time_s": 1e-4,
        "on_target_dwell_s": 1e-3,  # the ringing is gone (e^-40) by the time ONT? turns true
        "reference_time_s": 0.0,
        "command_latency_s": 0.0,
    },
}


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def config_toml(config: HexapodConfig | None = None) -> str:
    """``config`` (default: the defaults) as a commented TOML file that :meth:`HexapodConfig.from_toml`
    reads back to an equal config: every key, with its unit and the source of its value."""
    config = config or HexapodConfig()
    lines = [
        "# The emulated PI C-887 + M-810 hexapod (`microvis hexapod-sim --config FILE`).",
        "# Units: mm, deg, s. Every key is optional; 'preset = \"fast\"' starts from the unit-test preset.",
        'preset = "realistic"',
    ]
    section: str | None = None
    for key in KEYS:
        if key.section != section:
            section = key.section
            lines += ["", f"[{section}]"]
        source = config.faults if section == "faults" else config
        value = getattr(source, key.field)
        if key.half is not None:
            value = value[3 * key.half : 3 * key.half + 3]
        unit = f"{key.unit}; " if key.unit else ""
        lines.append(f"{key.name} = {_toml_value(value)}  # {unit}{key.source}")
    lines += ["", "# What the simulated cameras render, also published on the pose channel. Keys:"]
    lines += [f"#   {name}: {what}" for name, (what, _check) in SCENE_KEYS.items()]
    lines.append("[scene]")
    lines += [f"{name} = {_toml_value(value)}" for name, value in config.scene.items()]
    return "\n".join(lines) + "\n"


def coerce_config(config: HexapodConfig | Mapping[str, Any] | str | Path | None) -> HexapodConfig:
    if config is None:
        return HexapodConfig()
    if isinstance(config, HexapodConfig):
        return config
    if isinstance(config, Mapping):
        return HexapodConfig.from_mapping(config)
    if isinstance(config, str | Path):
        return HexapodConfig.from_toml(config)
    raise TypeError(
        f"config must be a HexapodConfig, a mapping, a TOML path or None, got {type(config).__name__}"
    )
