"""Robustness beyond the paper's start pose, and sensitivity to model errors (``microvis sweep``).

- Sweep: seeded random start poses inside the workspace and the depth of field of all three
  microscopes; both schemes (5 DOF, the paper's goal, tuned gains and stop) from each of them,
  crossed with the levels of the varied factors (:data:`FACTORS`) that act on the scheme; PBVC in
  the platform's frame (its lever measured once, servo/pbvc.py), so its stop is on the pose judged.
  A run succeeds when it converges and its final pose is within the goal's 3 um and 0.005 deg of
  the pose the goal was taught at (ground truth); every other run gets one of :data:`FAILURE_CLASSES`.
- Sensitivity, from the paper's start pose: PBVC with every calibrated homography's scale off by
  -5 % and +5 %; IBVC with the identified Jacobian scaled by 0.9 and 1.1 and with each element
  perturbed by up to +/-10 %.

Every run is a :class:`SweepTask` run by :func:`run_task` on a fresh rig seeded by the task alone,
from the calibration, Jacobians and goals in a :class:`SweepContext` learnt once: so a run gives the
same row wherever and in whichever order it runs (:mod:`.parallel`). Each row is appended to
``sweep.jsonl`` as it arrives (flushed); its step log is ``logs/sweep.NAME.CASE.jsonl``.
What depends on the wall clock (``timing``) and on where a run ran (``execution``) is kept apart
from the results (:func:`comparable`). The report's section and figures are rebuilt from the lines.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import itertools
import json
import os
import socket
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import _native
from ..clock import VirtualClock
from ..errors import SafetyError
from ..servo import IBVC, PBVC
from ..servo.model import ServoError
from ..servo.pbvc import measure_lever
from ..vocabulary import POSE_KEYS
from .runner import Session, final_errors

SWEEP_EXPERIMENTS = ("ibvc-5dof", "pbvc-5dof")
# Where start poses are drawn (mm, deg): +/-1.3 mm in X (the paper's approach is 1.3 mm), Y and Z
# within the depths of field of microscopes 1 and 3 (0.43 mm) and 2 (1.73 mm), rotations around
# the goal's; a draw whose end faces or side are outside a depth of field is drawn again.
START_BOX = {"tx": (-1.3, 1.3), "ty": (-0.2, 0.2), "tz": (-0.8, 0.8), "rx": (-0.3, 0.6), "rz": (-1.2, 0.3)}
GOAL_UM, GOAL_DEG = 3.0, 0.005  # the issue's goal for the tuned gains
SWEEP_FILE = "sweep.jsonl"
FAILURE_CLASSES = (
    "feature-lost",
    "diverging",
    "max-steps",
    "safety",
    "outside-workspace",
    "calibration-failed",
    "off-goal",  # converged on the estimate, but the true pose is outside the goal's tolerance
    "error",
)
# Row fields that depend on the wall clock or on where the run ran, not on the run itself.
VOLATILE_FIELDS = ("timing", "execution")


@dataclass(frozen=True)
class Factor:
    """A model error or rig property a sweep can vary; ``schemes``: the schemes it acts on."""

    nominal: float
    lo: float
    hi: float
    schemes: tuple[str, ...]
    meaning: str
    refused: str | None = None  # why the rigs cannot apply it yet (never silently ignored)


FACTORS = {
    "noise": Factor(1.0, 0.0, 100.0, ("ibvc", "pbvc"), "feature noise, times the scene plant's"),
    "calibration_scale": Factor(1.0, 0.5, 2.0, ("pbvc",), "every calibrated homography's scale, times"),
    "jacobian_scale": Factor(1.0, 0.2, 5.0, ("ibvc",), "the identified Jacobian, times"),
    "jacobian_error": Factor(0.0, 0.0, 0.9, ("ibvc",), "each Jacobian element off by up to +/- this"),
    "latency_s": Factor(
        0.0,
        0.0,
        10.0,
        ("ibvc", "pbvc"),
        "measurement latency (s)",
        refused="the simulated rigs do not model measurement latency in seconds yet",
    ),
    "frame_rate_hz": Factor(
        0.0,
        0.1,
        1000.0,
        ("ibvc", "pbvc"),
        "camera frame rate (Hz)",
        refused="the simulated rigs do not model the cameras' frame rate yet",
    ),
}
# The sensitivity runs: (case, experiment, factors), from the paper's start pose.
SENSITIVITY = (
    ("calibration-x0.95", "pbvc-5dof", {"calibration_scale": 0.95}),
    ("calibration-x1.05", "pbvc-5dof", {"calibration_scale": 1.05}),
    ("jacobian-x0.9", "ibvc-5dof", {"jacobian_scale": 0.9}),
    ("jacobian-x1.1", "ibvc-5dof", {"jacobian_scale": 1.1}),
    ("jacobian-elements-10pct", "ibvc-5dof", {"jacobian_error": 0.1}),
)


class FactorError(ValueError):
    """A factor grid that names an unknown factor, a bad level, or one the rig cannot apply."""


def parse_vary(items: Iterable[str]) -> dict[str, tuple[float, ...]]:
    """``--vary name=v1,v2,...`` options as a grid: factor name -> levels."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        name, sep, values = item.partition("=")
        if not sep or not values.strip():
            raise FactorError(f"--vary {item!r}: expected NAME=V1,V2,... (factors: {', '.join(FACTORS)})")
        grid[name.strip()] = [v.strip() for v in values.split(",")]
    return check_grid(grid, "--vary")


def check_grid(grid: Mapping[str, Any], where: str) -> dict[str, tuple[float, ...]]:
    """Validate factor levels (``where`` names the source in the message)."""
    checked: dict[str, tuple[float, ...]] = {}
    for name, values in grid.items():
        factor = FACTORS.get(name)
        if factor is None:
            raise FactorError(f"{where} {name}: unknown factor; expected one of {', '.join(FACTORS)}")
        if factor.refused:
            raise FactorError(f"{where} {name}: refused, {factor.refused} (it would be silently ignored)")
        if not isinstance(values, list | tuple) or not values:
            raise FactorError(f"{where} {name}: expected a non-empty list of levels, got {values!r}")
        levels = []
        for v in values:
            try:
                level = float(v)
            except (TypeError, ValueError):
                raise FactorError(f"{where} {name}: {v!r} is not a number") from None
            if not factor.lo <= level <= factor.hi:
                raise FactorError(f"{where} {name}: {level:g} outside [{factor.lo:g}, {factor.hi:g}]")
            levels.append(level)
        if len(set(levels)) != len(levels):
            raise FactorError(f"{where} {name}: repeated level in {levels}")
        checked[name] = tuple(levels)
    return checked


def config_grid(raw: Mapping[str, Any]) -> dict[str, tuple[float, ...]]:
    """The experiment configuration's ``[sweep.vary]`` table (``name = [levels]``)."""
    table = raw.get("sweep", {})
    if not isinstance(table, dict) or set(table) - {"vary"} or not isinstance(table.get("vary", {}), dict):
        raise FactorError(f"[sweep]: expected only a [sweep.vary] table of factor = [levels], got {table!r}")
    return check_grid(table.get("vary", {}), "[sweep.vary]")


def check_plant(grid: Mapping[str, Sequence[float]], plant: str) -> None:
    """Refuse factors the plant cannot apply (before anything moves)."""
    if plant != "scene" and any(v != FACTORS["noise"].nominal for v in grid.get("noise", ())):
        raise FactorError(
            f"--vary noise: the {plant} plant's feature noise comes from its images and cannot be "
            "scaled; vary it on the scene plant (--plant scene)"
        )


def in_depth_of_field(scene: Any, pose: np.ndarray) -> bool:
    """Every microscope sees its feature no more blurred than at the edge of its depth of field."""
    return all(scene.defocus_sigma(i, pose) <= scene.microscopes[i - 1].sigma_dof_edge_px for i in (1, 2, 3))


def random_starts(
    scene: Any, n: int, seed: int, workspace: Mapping[str, tuple[float, float]] | None = None
) -> list[np.ndarray]:
    """``n`` seeded start poses from :data:`START_BOX`, inside the depth of field and ``workspace``."""
    if n < 1:
        raise ValueError(f"poses: expected at least 1, got {n}")
    rng = np.random.default_rng(seed)
    starts: list[np.ndarray] = []
    while len(starts) < n:
        pose = np.zeros(6)
        for key, (lo, hi) in START_BOX.items():
            pose[POSE_KEYS.index(key)] = rng.uniform(lo, hi)
        inside = all(lo <= pose[POSE_KEYS.index(k)] <= hi for k, (lo, hi) in (workspace or {}).items())
        if inside and in_depth_of_field(scene, pose):
            starts.append(pose)
    return starts


@dataclass(frozen=True)
class SweepTask:
    """One run: ``noise_key`` seeds the rig, so every level of a factor meets the same noise."""

    index: int
    kind: str  # "sweep" or "sensitivity"
    case: str
    name: str
    start: tuple[float, ...]
    factors: tuple[tuple[str, float], ...]
    noise_key: tuple[int, ...]

    @property
    def run_id(self) -> str:
        return f"{self.kind}/{self.name}/{self.case}"


def build_tasks(
    starts: Sequence[np.ndarray], grid: Mapping[str, Sequence[float]], config: Any
) -> list[SweepTask]:
    """The sweep's runs (each start x each scheme x the levels of the factors acting on it), then
    the sensitivity runs."""
    tasks: list[SweepTask] = []
    for e, name in enumerate(SWEEP_EXPERIMENTS):
        scheme = config.experiments[name].scheme
        names = [f for f in grid if scheme in FACTORS[f].schemes]
        for i, start in enumerate(starts):
            for levels in itertools.product(*(grid[f] for f in names)):
                factors = tuple(zip(names, levels, strict=True))
                case = ".".join([f"{i:03d}", *(f"{f}={v:g}" for f, v in factors)])
                pose = tuple(round(float(v), 6) for v in start)
                tasks.append(SweepTask(len(tasks), "sweep", case, name, pose, factors, (e, i)))
    for k, (label, name, errors) in enumerate(SENSITIVITY):
        paper_start = tuple(float(v) for v in config.experiments[name].start)
        tasks.append(
            SweepTask(len(tasks), "sensitivity", label, name, paper_start, tuple(errors.items()), (9, k))
        )
    return tasks


@dataclass
class SweepContext:
    """What every run needs, learnt once by the sweep's own session (picklable, sent to workers)."""

    rig_spec: Any
    plant: str
    seed: int  # the configuration's: the rigs' noise and the Jacobian element errors
    config: Any
    settings: Any
    goals: dict[str, Any]  # experiment -> taught goal Measurement
    gains: dict[str, Any]
    stops: dict[str, Any]
    calibration: Any = None
    models: dict[str, Any] | None = None
    failures: dict[str, tuple[str, str]] | None = None  # experiment -> (failure class, message)
    log_dir: Path | None = None
    # PBVC's lever (servo/pbvc.py) per calibration scale, measured through that calibration: the
    # tuned runs servo the platform's pose, which success is judged on.
    levers: dict[float, Any] | None = None

    def digest(self) -> str:
        """A hash of the learnt models: a resumed sweep must run on the same ones."""
        h = hashlib.sha256()
        for name in sorted(self.goals):
            h.update(np.ascontiguousarray(self.goals[name].s, float).tobytes())
        for name in sorted(self.models or {}):
            h.update(np.ascontiguousarray((self.models or {})[name].matrix, float).tobytes())
        if self.calibration is not None:
            for cam in self.calibration.cameras.values():
                h.update(np.ascontiguousarray(cam.homography, float).tobytes())
        for scale in sorted(self.levers or {}):
            h.update(np.ascontiguousarray((self.levers or {})[scale], float).tobytes())
        return h.hexdigest()[:16]


def prepare_context(
    session: Session, rig_spec: Any, calibrated: bool, grid: Mapping[str, Sequence[float]] | None = None
) -> SweepContext:
    """Teach the goals and collect the models of the session (exploration done, calibration done
    when ``calibrated``), and measure PBVC's lever at its goal through each calibration the runs use
    (the nominal, the sensitivity runs' and ``grid``'s scales); a failed phase becomes the failure
    of every run that needs it."""
    context = SweepContext(
        rig_spec,
        session.rig.plant,
        session.config.run.seed,
        session.config,
        session.settings,
        {},
        {},
        {},
        models={},
        failures={},
        log_dir=(session.run.path / "logs").resolve(),
        levers={},
    )
    assert context.models is not None and context.failures is not None and context.levers is not None
    scales = {1.0, *(grid or {}).get("calibration_scale", ())}
    scales |= {f["calibration_scale"] for _, _, f in SENSITIVITY if "calibration_scale" in f}
    for name in SWEEP_EXPERIMENTS:
        ex = session.config.experiments[name]
        context.goals[name] = session.goal(ex.goal)
        context.stops[name] = session.stop(ex, "tuned")
        if ex.scheme == "ibvc":
            try:
                context.models[name] = session.explore(ex)
            except ServoError as exc:
                context.failures[name] = ("error", str(exc))
        elif calibrated and session.calibration is not None:
            context.calibration = session.calibration
            try:
                for scale in sorted(scales):
                    session.rig.move_to(ex.goal)
                    part = PBVC(scaled(session.calibration, scale), context.goals[name], ex.dofs)
                    context.levers[scale] = measure_lever(session.rig.rig, part)
            except (ServoError, _native.FeatureNotFound) as exc:
                context.failures[name] = (_failure_of(exc), f"measuring PBVC's lever: {exc}")
        else:
            failed = session.failures.get("calibration")
            context.failures[name] = ("calibration-failed", str(failed or "not calibrated"))
        context.gains[name] = session.gains(ex, "tuned")
    return context


class _RunRefused(Exception):
    def __init__(self, failure: str, message: str) -> None:
        super().__init__(message)
        self.failure = failure


def _scheme(context: SweepContext, name: str, factors: Mapping[str, float]) -> IBVC | PBVC:
    ex = context.config.experiments[name]
    if name in (context.failures or {}):
        raise _RunRefused(*(context.failures or {})[name])
    goal = context.goals[name]
    if ex.scheme == "pbvc":
        scale = factors.get("calibration_scale", 1.0)
        return PBVC(scaled(context.calibration, scale), goal, ex.dofs, (context.levers or {})[scale])
    model = (context.models or {})[name]
    scale, element = factors.get("jacobian_scale", 1.0), factors.get("jacobian_error", 0.0)
    if scale != 1.0 or element != 0.0:
        model = copy.deepcopy(model)
        # One seeded pattern of element errors, scaled by the level: levels differ only in size.
        pattern = np.random.default_rng(context.seed).uniform(-1.0, 1.0, model.matrix.shape)
        model.matrix = model.matrix * scale * (1.0 + pattern * element)
    return IBVC(model, goal)


def scaled(calibration: Any, scale: float) -> Any:
    """``calibration`` with every pixel scale off by ``scale`` (itself at 1)."""
    if scale == 1.0:
        return calibration
    calibration = copy.deepcopy(calibration)
    for cam in calibration.cameras.values():
        cam.homography[:2, :2] *= scale
    return calibration


def rig_seed(seed: int, noise_key: Sequence[int]) -> int:
    return int(np.random.SeedSequence([seed, *noise_key]).generate_state(1)[0])


def _failure_of(exc: BaseException) -> str:
    if isinstance(exc, _RunRefused):
        return exc.failure
    if isinstance(exc, _native.FeatureNotFound):
        return "feature-lost"
    if isinstance(exc, ServoError) and exc.reason == "goal-outside-workspace":
        return "outside-workspace"
    if isinstance(exc, SafetyError):
        return "safety"
    return "error"


def base_row(context: SweepContext, task: SweepTask) -> dict[str, Any]:
    ex = context.config.experiments[task.name]
    return {
        "run_id": task.run_id,
        "index": task.index,
        "kind": task.kind,
        "case": task.case,
        "name": task.name,
        "scheme": ex.scheme,
        "dofs": list(ex.dofs),
        "start": list(task.start),
        "factors": dict(task.factors),
    }


def run_task(context: SweepContext, task: SweepTask, live: Any = None) -> dict[str, Any]:
    """One run on its own freshly opened simulated rig; never raises for a failure of the run.
    ``live``: the session's live view (in-process runs only)."""
    from .rigs import open_experiment_rig

    row = base_row(context, task)
    started = time.monotonic()
    result = rig = None
    try:
        factors = dict(task.factors)
        scheme = _scheme(context, task.name, factors)
        # Computing takes no rig time: the row depends on the task alone, not on the worker's load.
        clock = VirtualClock(measured_compute=False) if context.plant == "rendered" else None
        rig = open_experiment_rig(
            context.rig_spec, context.plant, seed=rig_seed(context.seed, task.noise_key), clock=clock
        )
        if "noise" in factors:
            rig.rig.noise = factors["noise"]  # the scene plant's SyntheticRig (checked by check_plant)
        ex = context.config.experiments[task.name]
        if live is not None:
            live.start(f"sweep-{task.name}.{task.kind}-{task.case}", context.goals[task.name], ex.dofs)
        rig.move_to(task.start)
        log_dir = context.log_dir
        result = scheme.run(
            rig.rig,
            context.gains[task.name],
            context.stops[task.name],
            settings=context.settings,
            goal_pose=ex.goal,
            # A cluster worker without the run directory (no shared file system) keeps no step log.
            log_path=log_dir / f"sweep.{task.name}.{task.case}.jsonl"
            if log_dir and log_dir.is_dir()
            else None,
            on_step=None if live is None else live.step,
            header={
                "experiment": task.name,
                "sweep": task.kind,
                "case": task.case,
                "start": list(task.start),
            },
        )
        row.update(status=result.status, reason=result.reason, iterations=result.iterations)
        row["converged"] = result.converged
        taught = context.goals[task.name].truth
        errors = final_errors(result.history, ex.goal if taught is None else taught)
        row["error_taught_um"], row["error_taught_deg"] = errors["final_error_um"], errors["final_error_deg"]
    except Exception as exc:  # one bad run is a data point, not the end of the sweep
        row.update(status="failed", reason=getattr(exc, "reason", type(exc).__name__), converged=False)
        row.update(message=str(exc), failure=_failure_of(exc))
    finally:
        if rig is not None:
            rig.close()
        if live is not None:
            live.stop()
    row["success"] = _success(row)
    row["failure"] = None if row["success"] else row.get("failure") or classify(row)
    row["timing"] = {
        "wall_time_s": round(time.monotonic() - started, 3),
        "time_to_position_s": getattr(result, "time_to_position_s", None),
    }
    row["execution"] = {"worker": f"{socket.gethostname()}:{os.getpid()}"}
    return row


def lost_row(context: SweepContext, task: SweepTask, exc: BaseException, attempts: int) -> dict[str, Any]:
    """The row of a run whose worker died on every attempt."""
    row = base_row(context, task)
    row.update(status="failed", reason="worker-lost", converged=False, success=False, failure="error")
    row["message"] = f"the worker died {attempts} times running it ({type(exc).__name__}: {exc})"
    row["timing"] = {"wall_time_s": None, "time_to_position_s": None}
    row["execution"] = {"worker": None}
    return row


def _success(row: Mapping[str, Any]) -> bool:
    um, deg = row.get("error_taught_um"), row.get("error_taught_deg")
    if not row.get("converged") or um is None or deg is None or None in um or None in deg:
        return False
    rotations = [deg[i] for i in (0, 2)] if "rx" in row["dofs"] else []
    return max(abs(v) for v in um) <= GOAL_UM and all(abs(v) <= GOAL_DEG for v in rotations)


def classify(row: Mapping[str, Any]) -> str | None:
    """The failure class of ``row`` (None for a success)."""
    if row.get("success"):
        return None
    if row.get("failure") in FAILURE_CLASSES:
        return str(row["failure"])
    if row.get("converged"):
        return "off-goal"
    reason = row.get("reason")
    return str(reason) if reason in FAILURE_CLASSES else "error"


def comparable(row: Mapping[str, Any]) -> dict[str, Any]:
    """``row`` without what depends on the wall clock or on where it ran."""
    return {k: v for k, v in row.items() if k not in VOLATILE_FIELDS}


def time_to_position(row: Mapping[str, Any]) -> float | None:
    """The run's time to position (s), when the rig's timing model provides it."""
    value = (row.get("timing") or {}).get("time_to_position_s", row.get("time_to_position_s"))
    return None if value is None else float(value)


class SweepFile:
    """``sweep.jsonl``, appended one whole line per run and flushed at once, so a killed sweep loses
    at most the line being written; fsync'd at most every ``sync_s`` and on closing (an fsync a line
    cost ~2 ms, a quarter of a scene-plant run), so a power cut loses at most that much more. A torn
    last line (an interrupted write) is cut before appending."""

    def __init__(self, path: Path, sync_s: float = 1.0) -> None:
        if path.exists():
            data = path.read_bytes()
            if data and not data.endswith(b"\n"):
                with path.open("r+b") as f:
                    f.truncate(data.rfind(b"\n") + 1)
        self.file = path.open("a", encoding="utf-8")
        self.sync_s = sync_s
        self.synced = time.monotonic()

    def append(self, row: Mapping[str, Any]) -> None:
        self.file.write(json.dumps(row, allow_nan=False) + "\n")
        self.file.flush()
        if time.monotonic() - self.synced >= self.sync_s:
            self.sync()

    def sync(self) -> None:
        os.fsync(self.file.fileno())
        self.synced = time.monotonic()

    def close(self) -> None:
        if not self.file.closed:
            self.sync()
            self.file.close()


def read_sweep(run: str | Path) -> list[dict[str, Any]]:
    """The sweep's rows in task order, each run once (a torn last line skipped)."""
    from .rundir import read_json_lines

    rows: dict[str, dict[str, Any]] = {}
    for n, row in enumerate(read_json_lines(Path(run) / SWEEP_FILE)):
        rows.setdefault(row.get("run_id", str(n)), row)
    return sorted(rows.values(), key=lambda r: r.get("index", 0))


def unfinished(run: str | Path, info: Mapping[str, Any]) -> str | None:
    """Why the sweep in ``run`` (``info``: its run.json) is not complete, or None when it is: it
    finished and ``sweep.jsonl`` holds every one of its runs."""
    done, runs = len(read_sweep(run)), info.get("sweep", {}).get("runs")
    status = info.get("status")
    if status != "finished" or (runs is not None and done < runs):
        of = "" if runs is None else f" of {runs}"
        return (
            f"the sweep did not complete ({status or 'no status'}, {done}{of} runs in {SWEEP_FILE}): "
            f"complete it with microvis sweep --resume {run}"
        )
    return None


def sweep_statistics(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per scheme: runs, successes, failures per class, and median / 95th percentile / max of the
    absolute final error per axis (um for tx ty tz, deg for rx rz) and of the iterations, over
    converged runs."""
    stats: dict[str, dict[str, Any]] = {}
    for name in sorted({r["name"] for r in rows if r["kind"] == "sweep"}):
        runs = [r for r in rows if r["kind"] == "sweep" and r["name"] == name]
        good = [r for r in runs if r.get("converged") and r.get("error_taught_um") is not None]
        failures = [classify(r) for r in runs if not r["success"]]
        entry: dict[str, Any] = {
            "runs": len(runs),
            "successes": sum(bool(r["success"]) for r in runs),
            "converged": len(good),
            "failures": {c: failures.count(c) for c in FAILURE_CLASSES if c in failures},
        }
        if good:
            errors = {
                "tx_um": [abs(r["error_taught_um"][0]) for r in good],
                "ty_um": [abs(r["error_taught_um"][1]) for r in good],
                "tz_um": [abs(r["error_taught_um"][2]) for r in good],
                "rx_deg": [abs(r["error_taught_deg"][0]) for r in good],
                "rz_deg": [abs(r["error_taught_deg"][2]) for r in good],
                "iterations": [r["iterations"] for r in good],
            }
            entry["distribution"] = {
                k: {
                    "median": float(np.median(v)),
                    "p95": float(np.percentile(v, 95)),
                    "max": float(np.max(v)),
                }
                for k, v in errors.items()
            }
        stats[name] = entry
    return stats


def factor_levels(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[float, dict[str, list[int]]]]:
    """Varied factor -> level -> experiment -> [successes, runs], over the sweep's runs."""
    table: dict[str, dict[float, dict[str, list[int]]]] = {}
    for r in rows:
        if r["kind"] != "sweep":
            continue
        for factor, level in (r.get("factors") or {}).items():
            cell = table.setdefault(factor, {}).setdefault(level, {}).setdefault(r["name"], [0, 0])
            cell[0] += bool(r["success"])
            cell[1] += 1
    return table


def sweep_report_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The report's Markdown section for ``rows`` (empty when there was no sweep)."""
    if not rows:
        return []
    stats = sweep_statistics(rows)
    lines = [
        "",
        "## Robustness sweep and sensitivity",
        "",
        f"Random start poses inside the depth of field (box {START_BOX}), the 5-DOF goal, tuned gains. "
        f"Success: converged and within {GOAL_UM:g} um / {GOAL_DEG:g} deg of the taught pose (truth). "
        "Absolute final errors over the converged runs: median / 95th percentile / max.",
        "",
        "| scheme | success | tx (um) | ty (um) | tz (um) | rx (deg) | rz (deg) | iterations |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in stats.items():
        d = s.get("distribution", {})

        def cell(key: str, digits: int, d: Mapping[str, Any] = d) -> str:
            if key not in d:
                return "-"
            return " / ".join(f"{d[key][q]:.{digits}f}" for q in ("median", "p95", "max"))

        lines.append(
            f"| {name} | {s['successes']}/{s['runs']} | {cell('tx_um', 2)} | {cell('ty_um', 2)} "
            f"| {cell('tz_um', 2)} | {cell('rx_deg', 4)} | {cell('rz_deg', 4)} | {cell('iterations', 0)} |"
        )
    names = list(stats)
    lines += ["", "Failures by class (sweep runs):", ""]
    lines += ["| class | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for c in FAILURE_CLASSES:
        lines.append(f"| {c} | " + " | ".join(str(stats[n]["failures"].get(c, 0)) for n in names) + " |")
    levels = factor_levels(rows)
    if levels:
        lines += ["", "Success rate per factor level (a factor crosses only the schemes it acts on):", ""]
        lines += ["| factor | level | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
        for factor, by_level in levels.items():
            for level in sorted(by_level):
                cells = [by_level[level].get(n) for n in names]
                text = ["-" if c is None else f"{c[0]}/{c[1]} ({100 * c[0] / c[1]:.0f} %)" for c in cells]
                lines.append(
                    f"| {factor} ({FACTORS[factor].meaning}) | {level:g} | " + " | ".join(text) + " |"
                )
    sensitivity = [r for r in rows if r["kind"] == "sensitivity"]
    if sensitivity:
        lines += [
            "",
            "Sensitivity (from the paper's start pose, tuned gains):",
            "",
            "| experiment | model error | result | iterations | error vs taught (um) | (deg) |",
            "|---|---|---|---|---|---|",
        ]
        for r in sensitivity:
            um = r.get("error_taught_um")
            deg = r.get("error_taught_deg")
            lines.append(
                f"| {r['name']} | {r['case']} | {'ok' if r['success'] else classify(r)} "
                f"| {r.get('iterations', '-')} "
                f"| {'-' if um is None else ', '.join(f'{v:+.2f}' for v in um)} "
                f"| {'-' if deg is None else ', '.join(f'{v:+.4f}' for v in deg)} |"
            )
    timed = [t for t in (time_to_position(r) for r in rows if r["kind"] == "sweep") if t is not None]
    lines += [
        "",
        f"Time to position: {len(timed)} of the runs report it"
        + (
            " (its distribution is in the figure; on the rendered plant it is virtual rig time, on which"
            " computing takes none, so it does not depend on the machine; on the scene plant wall time)."
            if timed
            else "."
        ),
    ]
    return lines


def resumed_arguments(args: Any) -> Any:
    """The options of the interrupted sweep in ``args.resume`` (its run.json), with ``out`` there;
    refused when its configuration or rig file changed since."""
    import argparse

    from ..io.rig import load_rig
    from .config import load_config
    from .rundir import read_run

    info = read_run(args.resume)
    sweep = info.get("sweep")
    if info.get("command") != "sweep" or not isinstance(sweep, dict):
        raise ValueError(f"--resume {args.resume}: not a sweep's run directory")
    config = info["config"]["source"]
    config = None if config == "<defaults>" else config
    rig = info["rig"]["source"]
    rig = None if rig == load_rig(None).source else rig
    if (
        load_config(config, quick=info["quick"]).raw != info["config"]["raw"]
        or load_rig(rig).raw != info["rig"]["raw"]
    ):
        raise ValueError(f"--resume {args.resume}: its configuration or rig file changed since it started")
    vary = [f"{k}={','.join(str(v) for v in levels)}" for k, levels in sweep["vary"].items()]
    resumed = {
        "out": args.resume,
        "config": config,
        "rig": rig,
        "scene": info["rig"].get("scene", {}).get("preset"),
        "quick": info["quick"],
        "plant": info["plant"],
        "poses": sweep["poses"],
        "seed": sweep["seed"],
        "vary": vary,
        "resumed": sweep.get("resumed", 0) + 1,
        "context": sweep.get("context"),
    }
    return argparse.Namespace(**{**vars(args), **resumed})


def run_sweep(
    session: Session,
    rig_spec: Any,
    poses: int,
    seed: int,
    grid: Mapping[str, Sequence[float]] | None = None,
    *,
    calibrated: bool = True,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    report: Any = None,
) -> list[dict[str, Any]]:
    """The sweep and the sensitivity runs, on ``workers`` local processes or a Dask ``scheduler``;
    returns every row in task order (also in ``sweep.jsonl``). With ``resume``, the runs already
    in ``sweep.jsonl`` are kept and only the others run."""
    from contextlib import closing

    from .parallel import Progress, execute
    from .runner import progress

    report = report or progress
    grid = dict(grid or {})
    scene = session.rig.scene
    if scene is None:
        raise ValueError("the sweep draws start poses inside the simulated depth of field: simulation only")
    check_plant(grid, session.rig.plant)
    starts = random_starts(scene, poses, seed, getattr(session.rig.rig, "workspace", None))
    context = prepare_context(session, rig_spec, calibrated, grid)
    tasks = build_tasks(starts, grid, session.config)
    run_ids = {t.run_id for t in tasks}
    done = {r["run_id"]: r for r in read_sweep(session.run.path)} if resume else {}
    if set(done) - run_ids:
        raise ValueError(f"{session.run.path}: its sweep.jsonl has runs this sweep does not make")
    noted = dict(session.run.info.get("sweep", {}))
    if resume and noted.get("context") not in (None, context.digest()):
        raise ValueError(
            f"{session.run.path}: the calibration, Jacobian or goals learnt now differ from the interrupted "
            "sweep's (software or configuration changed): start a new sweep"
        )
    session.run.note("sweep", {**noted, "context": context.digest(), "runs": len(tasks)})
    remaining = [t for t in tasks if t.run_id not in done]
    where = f"Dask scheduler {scheduler}" if scheduler else f"{workers} worker process(es)"
    report(f"sweep: {len(remaining)} of {len(tasks)} runs to do ({len(done)} done) on {where}")
    rows = list(done.values())
    started = time.monotonic()
    bar = Progress(len(tasks), len(done), sum(not r["success"] for r in rows))
    file = SweepFile(session.run.path / SWEEP_FILE)
    try:
        function = run_task if session.live is None else functools.partial(run_task, live=session.live)
        outcomes = execute(function, context, remaining, workers=workers, scheduler=scheduler)
        with closing(outcomes):  # an interrupt stops the workers before the file closes
            for task, outcome, attempts in outcomes:
                row = outcome if isinstance(outcome, dict) else lost_row(context, task, outcome, attempts)
                row["execution"]["attempts"] = attempts
                file.append(row)
                rows.append(row)
                bar.update(row["success"])
    finally:
        bar.close()
        file.close()
    rows.sort(key=lambda r: r["index"])
    seconds = time.monotonic() - started
    throughput = {"runs": len(remaining), "seconds": round(seconds, 3), "where": where}
    throughput["runs_per_minute"] = round(60 * len(remaining) / seconds, 1) if seconds > 0 else None
    session.run.note("sweep", {**session.run.info["sweep"], "throughput": throughput})
    for name in SWEEP_EXPERIMENTS:
        done_rows = [r for r in rows if r["kind"] == "sweep" and r["name"] == name]
        report(f"sweep {name}: {sum(r['success'] for r in done_rows)}/{len(done_rows)} within the goal")
    for r in rows:
        if r["kind"] == "sensitivity":
            state = "ok" if r["success"] else f"FAILED ({r['failure']})"
            report(
                f"sensitivity {r['name']} {r['case']}: {state} "
                f"({r.get('status')}, {r.get('iterations')} iterations)"
            )
    return rows
