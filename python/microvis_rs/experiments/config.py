"""Experiment configuration (TOML): the demo's settings, validated before anything moves.

Every key is optional; the defaults reproduce the paper. A bad file raises :class:`ExperimentConfigError`
naming the key, e.g. ``[experiment.ibvc-3dof].kp: expected 3 numbers (one per DOF), got [0.1]``.

```toml
[run]                       # applies to every run
plant = "rendered"          # "rendered" (images + features + GCS emulator) or "scene" (exact features)
seed = 0
teach_samples = 4           # measurements averaged when teaching the goal
samples_per_step = 2        # measurements averaged before each control step
exploration_samples = 2     # measurements averaged at each exploratory stop
max_steps = 30
tuned_model_error = 0.1     # relative Jacobian uncertainty the tuned gains must tolerate, [0, 1)
tuned_stop_translation_um = 2.5  # the tuned gains' stop condition (the paper's gains keep the
tuned_stop_rotation_deg = 0.004  # paper's): the goal's 3 um / 0.005 deg less the estimate's noise
precision = false           # tuned runs end with the final approach to the precision budget's floor

[quick]                     # under --quick: these, else [run]'s, else the quick defaults
samples_per_step = 1        # (teach 2, samples_per_step 1, exploration 1, max_steps 20)

[experiment.ibvc-3dof]      # per paper experiment (names of paper.toml)
kp = [0.08, 0.08, 0.06]     # paper gains, one per DOF
ki = [0.56, 0.52, 0.42]
stop_translation_um = 10.0
stop_rotation_deg = 0.02
enabled = true

[sweep.vary]                # microvis sweep: cross the start poses with these factor levels
noise = [1.0, 2.0]          # (experiments/sweep.py FACTORS; --vary NAME=V1,V2 overrides a factor)
```
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import RigConfigError
from ..io.rig import TomlTable
from ..servo import StopCondition
from .paper_experiments import EXPERIMENTS, PaperExperiment

PLANTS = ("rendered", "scene")


class ExperimentConfigError(RigConfigError):
    """An experiment configuration is invalid; the message starts with the offending key."""


@dataclass(frozen=True)
class RunSettings:
    plant: str = "rendered"
    seed: int = 0
    mode: str = "step"  # "step" (look-then-move) or "continuous" (servo/continuous.py)
    # Continuous mode: the loop's period (the simulated cameras' frame period, 15 fps; they render
    # on demand, 20-130 ms per triple on the shared 2-vCPU machine) and the frame watchdog's
    # periods: 3 s, because a simulated exposure that a push spans renders up to 41 motion-blur
    # sub-frames per camera (seconds on 2 cores; 1 s halted the demo's pbvc-3dof-push on an idle
    # machine). Without frames the hexapod only finishes its last target, one velocity-bounded tick
    # away; a real rig can set fewer.
    continuous_period_s: float = 1 / 15
    watchdog_periods: int = 45
    # Continuous mode on the in-process rendered rig: its cameras' exposure (where the rig file sets
    # none). At the default 10 ms the moving part's motion blur is rendered from 13 or more
    # sub-frames per view (4-6 s a triple here, far behind the frame rate); at 0.5 ms it moves
    # 0.5 um (0.16 px) at 1 mm/s and renders as one frame. A real rig's exposure is its rig file's.
    continuous_exposure_us: float = 500.0
    teach_samples: int = 4
    samples_per_step: int = 2
    exploration_samples: int = 2
    max_steps: int = 30
    tuned_model_error: float = 0.1
    tuned_stop_translation_um: float = 2.5
    tuned_stop_rotation_deg: float = 0.004
    # The tuned runs end with the final approach to the precision budget's floor (servo/approach.py).
    precision: bool = False

    @property
    def tuned_stop(self) -> StopCondition:
        return StopCondition(self.tuned_stop_translation_um, self.tuned_stop_rotation_deg)


MODES = ("step", "continuous")
QUICK_DEFAULTS = {"teach_samples": 2, "samples_per_step": 1, "exploration_samples": 1, "max_steps": 20}


@dataclass(frozen=True)
class ExperimentConfig:
    run: RunSettings = field(default_factory=RunSettings)
    experiments: dict[str, PaperExperiment] = field(default_factory=lambda: dict(EXPERIMENTS))
    enabled: tuple[str, ...] = tuple(EXPERIMENTS)
    raw: dict[str, Any] = field(default_factory=dict, repr=False)


def _int(section: TomlTable, key: str, default: int, lo: int, hi: int) -> int:
    value = section.get(key, int, default, what=f"an integer in [{lo}, {hi}]")
    if not lo <= value <= hi:
        raise ExperimentConfigError(f"{section.key(key)}: expected an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def _number(
    section: TomlTable, key: str, default: float, lo: float, hi: float, *, hi_open: bool = False
) -> float:
    """A finite number in (lo, hi], or in [lo, hi) with ``hi_open``."""
    interval = f"[{lo:g}, {hi:g})" if hi_open else f"({lo:g}, {hi:g}]"
    value = section.get(key, (int, float), default, what=f"a number in {interval}")
    inside = lo <= value < hi if hi_open else lo < value <= hi
    if not (math.isfinite(value) and inside):
        raise ExperimentConfigError(f"{section.key(key)}: expected a number in {interval}, got {value!r}")
    return float(value)


def _run_settings(section: TomlTable, base: RunSettings, *, quick: bool) -> RunSettings:
    values: dict[str, Any] = {}
    if not quick:
        plant = section.get("plant", str, base.plant, what=f"one of {list(PLANTS)}")
        if plant not in PLANTS:
            raise ExperimentConfigError(
                f"{section.key('plant')}: expected one of {list(PLANTS)}, got {plant!r}"
            )
        values["plant"] = plant
        values["seed"] = _int(section, "seed", base.seed, 0, 2**31 - 1)
    mode = section.get("mode", str, base.mode, what=f"one of {list(MODES)}")
    if mode not in MODES:
        raise ExperimentConfigError(f"{section.key('mode')}: expected one of {list(MODES)}, got {mode!r}")
    values["mode"] = mode
    values["watchdog_periods"] = _int(section, "watchdog_periods", base.watchdog_periods, 1, 1000)
    values["continuous_period_s"] = _number(section, "continuous_period_s", base.continuous_period_s, 0, 1)
    values["continuous_exposure_us"] = _number(
        section, "continuous_exposure_us", base.continuous_exposure_us, 0, 66000
    )
    for key in ("teach_samples", "samples_per_step", "exploration_samples"):
        values[key] = _int(section, key, getattr(base, key), 1, 64)
    values["max_steps"] = _int(section, "max_steps", base.max_steps, 1, 1000)
    values["tuned_model_error"] = _number(
        section, "tuned_model_error", base.tuned_model_error, 0, 1, hi_open=True
    )
    values["precision"] = section.get("precision", bool, base.precision, what="true or false")
    for key, hi in (("tuned_stop_translation_um", 1000.0), ("tuned_stop_rotation_deg", 3.0)):
        values[key] = _number(section, key, getattr(base, key), 0, hi)
    section.done()
    return replace(base, **values)


def _gain_list(section: TomlTable, key: str, default: tuple[float, ...]) -> tuple[float, ...]:
    n = len(default)
    what = f"{n} numbers (one per DOF)"
    value = section.get(key, list, None, what=what)
    if value is None:
        return default
    if len(value) != n or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value
    ):
        raise ExperimentConfigError(f"{section.key(key)}: expected {what}, got {value!r}")
    if any(v < 0 or v > 2 for v in value):
        raise ExperimentConfigError(f"{section.key(key)}: expected gains in [0, 2], got {value!r}")
    return tuple(float(v) for v in value)


def _experiment(section: TomlTable, ex: PaperExperiment) -> tuple[PaperExperiment, bool]:
    paper = ex.gains
    kp = _gain_list(section, "kp", paper.kp)
    ki = _gain_list(section, "ki", paper.ki)
    stop = {}
    for key, default, hi in (
        ("stop_translation_um", ex.stop.translation_um, 1000.0),
        ("stop_rotation_deg", ex.stop.rotation_deg, 3.0),
    ):
        stop[key.removeprefix("stop_")] = _number(section, key, default, 0, hi)
    enabled = section.get("enabled", bool, True, what="true or false")
    section.done()
    updated = replace(ex, gains_kp_ki=tuple(zip(kp, ki, strict=True)), stop=StopCondition(**stop))
    return updated, enabled


def parse_config(data: dict[str, Any], source: str = "<dict>", *, quick: bool = False) -> ExperimentConfig:
    """Validate a parsed configuration; raise :class:`ExperimentConfigError` naming the first bad key."""
    try:
        root = TomlTable(data, "")
        run = _run_settings(
            TomlTable(root.get("run", dict, {}, what="a [run] table"), "[run]"), RunSettings(), quick=False
        )
        quick_table = TomlTable(root.get("quick", dict, {}, what="a [quick] table"), "[quick]")
        # Under --quick: [quick], else what [run] sets, else the quick defaults.
        run_keys = data.get("run", {})
        quick_overrides: dict[str, Any] = {k: v for k, v in QUICK_DEFAULTS.items() if k not in run_keys}
        quick_base = replace(run, **quick_overrides)
        quick_run = _run_settings(quick_table, quick_base, quick=True)
        if quick:
            run = quick_run
        experiments = dict(EXPERIMENTS)
        enabled = list(EXPERIMENTS)
        table = root.get("experiment", dict, {}, what="an [experiment.NAME] table per experiment")
        for name, value in table.items():
            if name not in EXPERIMENTS:
                raise ExperimentConfigError(
                    f"[experiment.{name}]: unknown experiment; expected one of {sorted(EXPERIMENTS)}"
                )
            experiments[name], on = _experiment(TomlTable(value, f"[experiment.{name}]"), experiments[name])
            if not on:
                enabled.remove(name)
        root.seen.add("experiment")
        root.seen.add("sweep")  # [sweep.vary]: checked by the sweep (experiments/sweep.py, config_grid)
        root.done()
    except ExperimentConfigError as exc:
        raise ExperimentConfigError(f"{exc} (in {source})") from None
    except RigConfigError as exc:
        raise ExperimentConfigError(f"{exc} (in {source})") from None
    return ExperimentConfig(run, experiments, tuple(enabled), data)


def load_config(path: str | Path | None = None, *, quick: bool = False) -> ExperimentConfig:
    """Read and validate a configuration file; ``None`` gives the defaults (the paper's)."""
    if path is None:
        return parse_config({}, "<defaults>", quick=quick)
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ExperimentConfigError(f"cannot read configuration {source!r}: {exc.strerror}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentConfigError(f"{source}: not valid TOML: {exc}") from exc
    return parse_config(data, source, quick=quick)
