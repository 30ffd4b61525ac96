"""A run directory, written so that a run killed at any point can still be reported.

Layout: ``run.json`` (configuration, rig, software version; rewritten whole, atomically, when the
calibration lands), ``calibration.json``, ``jacobian-3dof.json`` / ``jacobian-5dof.json``,
``logs/NAME.GAINS.SEGMENT.jsonl`` (the servo's JSON-lines step logs, flushed per step),
``results.jsonl`` (one line per finished experiment, flushed), and at the end ``summary.json``,
``report.md`` and ``figures/*.png`` (rebuilt from the above by ``microvis report DIR``).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import platform
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .._native import BUILD_PROFILE, __version__
from ..servo.log import History, jsonable, read_history

RUN_FORMAT = "microvis-run"


# run.json keeps this much trailing blank space (valid JSON), so that its final status can still be
# written in place when the disk is full and the atomic rewrite cannot create its temporary file.
RUN_JSON_RESERVE = 4096


def _write_atomic(path: Path, data: Any, *, reserve: int = 0) -> None:
    """Write a temporary file and rename it over ``path``; a failed write leaves no ``.tmp`` behind."""
    text = json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n" + " " * reserve
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with tmp.open("w", encoding="utf-8") as file:
            file.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _write_in_place(path: Path, data: Any) -> None:
    """Overwrite ``path`` within its present size (no new disk blocks), blank-padded; ValueError if
    the text does not fit."""
    text = (json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n").encode("utf-8")
    size = path.stat().st_size
    if len(text) > size:
        raise ValueError(f"{path}: {len(text)} bytes do not fit in the {size} reserved")
    with path.open("r+b") as file:
        file.write(text + b" " * (size - len(text)))


class RunDirectory:
    def __init__(self, path: str | Path, info: Mapping[str, Any]) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "logs").mkdir(exist_ok=True)
        self.info: dict[str, Any] = {
            "format": RUN_FORMAT,
            "software_version": __version__,
            "native_build": BUILD_PROFILE,
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **info,
        }
        self._write_info()
        self._results = (self.path / "results.jsonl").open("a", encoding="utf-8")

    def note_calibration(self, path: Path, calibration: Any, seconds: float) -> None:
        self.info["calibration"] = {
            "file": path.name,
            "source": calibration.provenance.get("rig"),
            "wall_time_s": round(seconds, 3),
            "provenance": calibration.provenance,
            "cameras": {
                name: {"theta_deg": cam.theta_deg, "rms_px": cam.rms_px}
                for name, cam in calibration.cameras.items()
            },
        }
        self._write_info()

    def _write_info(self) -> None:
        try:
            _write_atomic(self.path / "run.json", self.info, reserve=RUN_JSON_RESERVE)
        except OSError as exc:
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT) or not (self.path / "run.json").exists():
                raise
            try:
                _write_in_place(self.path / "run.json", self.info)
            except (OSError, ValueError):
                raise exc from None

    def note(self, key: str, value: Any) -> None:
        """Record ``key`` in run.json at once (what a resumed run must check against)."""
        self.info[key] = value
        _write_atomic(self.path / "run.json", self.info)

    def save_jacobian(self, label: str, model: Any) -> None:
        _write_atomic(
            self.path / f"jacobian-{label}.json",
            {
                "dofs": model.dofs,
                "matrix": model.matrix,
                "selected": model.selected_names,
                "cond_normalised": model.cond,
                "singular_values_normalised": model.singular_values,
                "relative_error": model.relative_error,
                "rounds": model.rounds,
            },
        )

    def step_log(self, name: str, gains: str, segment: int) -> Path:
        return self.path / "logs" / f"{name}.{gains}.{segment}.jsonl"

    def append_result(self, record: Mapping[str, Any]) -> None:
        self._results.write(json.dumps(jsonable(record), allow_nan=False) + "\n")
        self._results.flush()

    def finish(self, **fields: Any) -> None:
        self.info["finished"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        self.info.update(fields)
        try:
            self._write_info()
        finally:
            with contextlib.suppress(OSError):  # a full disk fails the flush of the last line too
                self._results.close()


def read_json_lines(path: Path) -> list[dict[str, Any]]:
    """Lines of a JSON-lines file; a torn last line (an interrupted write) is skipped."""
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    out = []
    for number, line in enumerate(lines, 1):
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if number == len(lines):
                break
            raise ValueError(f"{path}:{number}: not a JSON line") from None
    return out


def read_run(path: str | Path) -> dict[str, Any]:
    run = Path(path) / "run.json"
    try:
        info = json.loads(run.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FileNotFoundError(
            f"{path}: not a run directory (no readable run.json: {exc.strerror})"
        ) from exc
    if info.get("format") != RUN_FORMAT:
        raise ValueError(f"{run}: not a microvis run (format {info.get('format')!r})")
    return info


def experiment_logs(run: str | Path, name: str, gains: str) -> list[History]:
    """The step logs (``History``) of one experiment and gain set, one per segment, in order (the
    start and each disturbance)."""
    paths = sorted(
        (Path(run) / "logs").glob(f"{name}.{gains}.*.jsonl"), key=lambda p: int(p.stem.rsplit(".", 1)[1])
    )
    return [read_history(p) for p in paths]
