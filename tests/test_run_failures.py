"""Logs always end and a lost device ends the run: the servo log's end record survives a failing halt,
run.json gets its status on a full disk, device errors stop the run (exit 3) while an experiment's own
failure does not, and the file system's refusals are one-line errors."""

from __future__ import annotations

import errno
import json
from pathlib import Path
from typing import Any

import pytest
from microvis_rs.cli import main
from microvis_rs.errors import CameraError, ConnectionLostError
from microvis_rs.experiments import rundir
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.experiments.rundir import RunDirectory, read_run
from microvis_rs.servo import IBVC, ServoError, identify, read_history, teach
from microvis_rs.simulation.plants import CylinderPlant, SyntheticRig

EX = PAPER_EXPERIMENTS["ibvc-3dof"]


def test_the_log_ends_and_the_original_exception_survives_a_failing_halt(tmp_path: Path) -> None:
    rig = SyntheticRig(CylinderPlant(), EX.goal, seed=11)
    scheme = IBVC(identify(rig, EX.dofs, EX.stop), teach(rig))
    rig.move_absolute(EX.start)
    measure, calls = rig.measure, {"n": 0}

    def camera_dies() -> Any:
        calls["n"] += 1
        if calls["n"] == 3:
            raise CameraError("sim://2: the grabber failed")
        return measure()

    def halt_fails() -> None:
        raise ConnectionLostError("link gone: reconnecting failed")

    rig.measure, rig.halt = camera_dies, halt_fails  # type: ignore[method-assign]
    log = tmp_path / "steps.jsonl"
    with pytest.raises(CameraError, match="the grabber failed") as caught:
        scheme.run(rig, EX.gains, EX.stop, goal_pose=EX.goal, log_path=log)
    assert any("halting the rig failed too: ConnectionLostError" in n for n in caught.value.__notes__)
    history = read_history(log)
    assert len(history.records) == 2
    assert history.end is not None and (history.end["status"], history.end["reason"]) == (
        "aborted",
        "CameraError",
    )


class _FullDisk:
    """Opening a ``.tmp`` for writing creates it, then every write fails with ENOSPC."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        real_open = Path.open

        def open_(path: Path, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
            file = real_open(path, mode, *args, **kwargs)
            if path.suffix == ".tmp" and "w" in mode:
                file.write = self._refuse  # type: ignore[method-assign]
            return file

        monkeypatch.setattr(Path, "open", open_)

    @staticmethod
    def _refuse(_text: str) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")


def test_run_json_gets_its_status_on_a_full_disk_and_no_tmp_is_left(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = RunDirectory(tmp_path / "run", {"command": "servo"})
    _FullDisk(monkeypatch)
    run.finish(status="error: OSError: No space left on device", wall_time_s=1.0)
    assert read_run(tmp_path / "run")["status"] == "error: OSError: No space left on device"
    assert not (tmp_path / "run" / "run.json.tmp").exists()
    with pytest.raises(OSError, match="No space left"):  # other files: refused, no 0-byte .tmp
        rundir._write_atomic(tmp_path / "run" / "jacobian-3dof.json", {"a": 1})
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["logs", "results.jsonl", "run.json"]


def test_an_experiment_failure_lets_the_next_run_but_a_device_error_ends_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from microvis_rs.experiments import runner

    failures: list[BaseException] = [
        ServoError("jacobian-rejected", "refused"),
        ConnectionLostError("link lost"),
    ]
    tried: list[str] = []

    def scheme(self: Any, ex: Any) -> Any:
        tried.append(ex.name)
        raise failures.pop(0)

    monkeypatch.setattr(runner.Session, "scheme", scheme)
    out = tmp_path / "run"
    code = main(["servo", "--scheme", "ibvc", "--plant", "scene", "--quick", "--out", str(out)])
    assert code == 3
    assert tried == ["ibvc-3dof", "ibvc-3dof"]  # paper gains refused, tuned gains lost the link: stop
    info = read_run(out)
    assert info["status"] == "error: ConnectionLostError: link lost"
    assert info["error"]["type"] == "ConnectionLostError"
    results = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [r["reason"] for r in results] == ["jacobian-rejected"]


def test_out_must_be_new_or_overwritten_and_runs_go_under_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["calibrate", "--plant", "scene", "--quick"]
    monkeypatch.chdir(tmp_path)
    assert main(args) == 0
    (made,) = (tmp_path / "runs").iterdir()
    assert made.name.startswith("calibrate-") and (made / "run.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]  # nothing loose in the cwd
    assert main([*args, "--out", str(made)]) == 2
    err = capsys.readouterr().err
    assert f"--out {made}: exists and is not empty; pass --overwrite to replace it" in err
    assert main([*args, "--out", str(made), "--overwrite"]) == 0
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert main([*args, "--out", str(other), "--overwrite"]) == 2
    assert "not a microvis run directory (no run.json); not replacing it" in capsys.readouterr().err
    assert (other / "keep.txt").read_text() == "mine"


def test_file_system_refusals_are_one_line_errors(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["calibrate", "--plant", "scene", "--quick", "--out"]
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert main([*args, str(a_file)]) == 3
    err = capsys.readouterr().err.strip()
    assert err == f"microvis calibrate: exists and is not a directory: '{a_file}'"
    # Read-only --out (as root, permissions do not stop writes: the refusal is simulated).
    real_mkdir = Path.mkdir

    def read_only(path: Path, *a: Any, **k: Any) -> None:
        if tmp_path / "ro" in (path, *path.parents):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        real_mkdir(path, *a, **k)

    monkeypatch.setattr(Path, "mkdir", read_only)
    assert main([*args, str(tmp_path / "ro" / "run")]) == 3
    err = capsys.readouterr().err.strip()
    refused = tmp_path / "ro" / "run"
    assert err == f"microvis calibrate: cannot write the run directory: Permission denied: '{refused}'"


def test_report_in_a_read_only_directory_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(["calibrate", "--plant", "scene", "--quick", "--out", str(out)]) == 0
    capsys.readouterr()

    def read_only(path: Path, *a: Any, **k: Any) -> None:
        raise PermissionError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(Path, "write_text", read_only)
    assert main(["report", str(out)]) == 3
    err = capsys.readouterr().err
    assert "cannot write the report in" in err and "Read-only file system" in err
    assert "copy the run directory somewhere writable" in err and "Traceback" not in err


def test_a_full_disk_during_a_run_is_one_line_and_exit_3(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from microvis_rs.servo import log

    write = log.History._write

    def full(self: Any, record: Any) -> None:  # the header fits, the first step does not
        if record.get("kind") != "header":
            raise OSError(errno.ENOSPC, "No space left on device", "logs/explore-3dof.jsonl")
        write(self, record)

    monkeypatch.setattr(log.History, "_write", full)
    out = tmp_path / "run"
    assert main(["servo", "--experiment", "ibvc-3dof", "--plant", "scene", "--quick", "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "[microvis] error: OSError: No space left on device: 'logs/explore-3dof.jsonl'\n" in err
    assert "Traceback" not in err
    assert read_run(out)["status"] == "error: OSError: No space left on device: 'logs/explore-3dof.jsonl'"
    assert not (out / "results.jsonl").read_text()  # no experiment went on without its log
