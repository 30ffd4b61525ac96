"""Per-step history of a servo run: dataclass records in memory, and JSON lines on disk.

The file starts with one ``{"kind": "header", ...}`` line (scheme, DOFs, gains, goal, software
version), then one ``{"kind": "step", ...}`` line per control step, flushed as it is written, and
ends with ``{"kind": "end", "status": ..., "reason": ...}``. A run that is killed part-way leaves
every completed step readable; :func:`read_history` ignores a torn last line.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from .._native import __version__


@dataclass
class StepRecord:
    """One control step. Errors and commands follow ``dofs``; poses are ``[tx..rz]`` (mm, deg).

    ``error``: the controller's input (IBVC: the predicted pose error L^+ (s* - s); PBVC: the
    reconstructed pose error), goal minus current; ``command``: the clamped relative move sent
    (zeros on the step that met the stop condition); ``truth_error``: in simulation, the true pose
    minus the goal pose, else None.

    Times are seconds on the rig clock: ``time_s`` since the run started, ``rig_time_s`` of this
    step's frame since the first step's frame; ``measure_s`` (grab and features; ``frame_wait_s``
    of it waiting for frames), ``compute_s`` (error, stop check, PI, and the position query, whose
    round trip is also in ``communication_s``), ``move_s`` (the move: ``motion_s`` until the profile
    ended, ``settling_s`` until on target, the rest in ``communication_s``).
    """

    step: int
    time_s: float
    features: list[float]
    feature_error: list[float]
    error: list[float]
    command: list[float]
    position: list[float]
    cond: float | None = None
    truth: list[float] | None = None
    truth_error: list[float] | None = None
    measure_s: float = 0.0
    compute_s: float = 0.0
    move_s: float = 0.0
    rig_time_s: float = 0.0
    frame_wait_s: float = 0.0
    motion_s: float = 0.0
    settling_s: float = 0.0
    communication_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_measurement(
        cls,
        step: int,
        time_s: float,
        features: Any,
        error: Any,
        command: Any,
        position: Any | None,
        *,
        info: Mapping[str, Any] | None = None,
        truth: Any | None = None,
        truth_error: Any | None = None,
        **fields: Any,
    ) -> StepRecord:
        """A step's record from what it measured and did: arrays become lists; ``position`` None:
        not queried (NaN); ``info``: the scheme's ``feature_error`` and ``cond``; ``fields``: the
        times and ``extra``."""
        info = info or {}

        def values(x: Any) -> list[float]:
            return np.asarray(x, dtype=float).tolist()

        return cls(
            step=step,
            time_s=time_s,
            features=values(features),
            feature_error=list(info.get("feature_error", [])),
            error=values(error),
            command=values(command),
            position=[math.nan] * 6 if position is None else values(position),
            cond=info.get("cond"),
            truth=None if truth is None else values(truth),
            truth_error=None if truth_error is None else values(truth_error),
            **fields,
        )

    def charge_move(self, move_s: float, after: Mapping[str, float], before: Mapping[str, float]) -> None:
        """The move's ``move_s`` and its parts, from the rig's cumulative ``timing`` snapshots
        before and after it (its round trips added to the step's ``communication_s``)."""
        self.move_s = move_s
        self.motion_s = timing_delta(after, before, "motion_s")
        self.settling_s = timing_delta(after, before, "settling_s")
        self.communication_s += timing_delta(after, before, "communication_s")


def timing_delta(after: Mapping[str, float], before: Mapping[str, float], part: str) -> float:
    """How much of the rig's cumulative ``timing`` ``part`` went by between two snapshots."""
    return after.get(part, 0.0) - before.get(part, 0.0)


#: The parts of :func:`time_to_position`'s breakdown.
TIME_PARTS = ("motion_s", "settling_s", "frames_s", "compute_s", "communication_s", "other_s")


def time_to_position(records: list[StepRecord]) -> tuple[float, dict[str, float]]:
    """Rig seconds from the first step's frame to the last step's (the one that met the stop
    condition, taken with the hexapod on target), and where they went: for the steps before the
    last, their moves (``motion_s``, ``settling_s``, command and query round trips in
    ``communication_s``) and computation (features, error, control law: ``compute_s``); for the
    steps after the first, waiting for their frames (``frames_s``); ``other_s`` is the rest
    (logging, the loop's own overhead)."""
    if not records:
        return 0.0, dict.fromkeys(TIME_PARTS, 0.0)
    done, waited = records[:-1], records[1:]
    move_communication = [r.move_s - r.motion_s - r.settling_s for r in done]
    query_communication = [r.communication_s - m for r, m in zip(done, move_communication, strict=True)]
    parts = {
        "motion_s": sum(r.motion_s for r in done),
        "settling_s": sum(r.settling_s for r in done),
        "frames_s": sum(r.frame_wait_s for r in waited),
        "compute_s": sum(
            r.measure_s - r.frame_wait_s + r.compute_s - q
            for r, q in zip(done, query_communication, strict=True)
        ),
        "communication_s": sum(r.communication_s for r in done),
    }
    total = records[-1].rig_time_s - records[0].rig_time_s
    parts["other_s"] = total - sum(parts.values())
    return total, parts


def jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no inf/nan
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


class History:
    """Step records of one run, streamed to ``path`` (JSON lines) when given, and to ``on_step``
    (e.g. a live view) as each is appended."""

    def __init__(
        self,
        path: str | Path | None = None,
        header: Mapping[str, Any] | None = None,
        on_step: Callable[[StepRecord], None] | None = None,
    ) -> None:
        self.records: list[StepRecord] = []
        self.on_step = on_step
        self.header: dict[str, Any] = {"software_version": __version__, **(header or {})}
        self.end: dict[str, Any] | None = None
        self.path = Path(path) if path is not None else None
        self._file: IO[str] | None = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("w", encoding="utf-8")
            self._write({"kind": "header", **self.header})

    def _write(self, obj: Mapping[str, Any]) -> None:
        if self._file is not None:
            self._file.write(json.dumps(jsonable(obj), allow_nan=False) + "\n")
            self._file.flush()

    def append(self, record: StepRecord) -> None:
        self.records.append(record)
        self._write({"kind": "step", **dataclasses.asdict(record)})
        if self.on_step is not None:
            self.on_step(record)

    def event(self, kind: str, **fields: Any) -> None:
        """A line that is not a step (e.g. exploration, a Broyden rollback)."""
        self._write({"kind": kind, **fields})

    def finish(self, status: str, reason: str, **fields: Any) -> None:
        self.end = {"status": status, "reason": reason, **fields}
        self._write({"kind": "end", **self.end})
        self.close()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[StepRecord]:
        return iter(self.records)

    def column(self, name: str) -> np.ndarray:
        """One field over all steps, as an array (e.g. ``history.column("truth_error")``)."""
        return np.array([getattr(r, name) for r in self.records], dtype=float)


_STEP_FIELDS = {f.name for f in dataclasses.fields(StepRecord)}


def read_history(path: str | Path) -> History:
    """Read a JSON-lines log back (also one that was cut short: a torn last line is skipped)."""
    history = History()
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    for number, line in enumerate(lines, 1):
        try:
            obj = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                break  # the write that was interrupted
            raise ValueError(f"{path}:{number}: not a JSON line") from None
        kind = obj.pop("kind", None)
        if kind == "header":
            history.header = obj
        elif kind == "step":
            history.records.append(StepRecord(**{k: v for k, v in obj.items() if k in _STEP_FIELDS}))
        elif kind == "end":
            history.end = obj
    return history
