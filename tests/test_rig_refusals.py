"""Nothing moves until everything is checked: each bad rig file of issue 19 is refused by `microvis
servo` with exit 2, and the controller's command log shows that nothing was sent (or, for limits
only the controller knows, nothing but queries: no SVO, FRF, MOV or VLS)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from microvis_rs.cli import main
from microvis_rs.simulation.hexapod_emulator import HexapodConfig, HexapodEmulator
from microvis_rs.simulation.pose_channel import PoseServer

MOTION = ("SVO", "FRF", "MOV", "MVR", "VLS")
RIG = """
[hexapod]
address = "gcs+tcp://127.0.0.1:{gcs}"
{hexapod}
[cameras.m1]
address = "sim://1?pose=tcp://127.0.0.1:{pose}"
{m1}
[cameras.m2]
address = "{m2}"
[cameras.m3]
address = "sim://3?pose=tcp://127.0.0.1:{pose}{m3}"
[target]
diameter_mm = 1.0
length_mm = 3.0
[safety]
max_step_mm = 0.2
max_step_deg = 0.2
{safety}
[safety.workspace]
X = {x}
"""


@pytest.fixture
def emulator() -> Iterator[tuple[HexapodEmulator, int, int]]:
    # Not referenced, at X = 3: a reference move would drive it to X = 0.
    config = HexapodConfig(reference_time_s=0.0, initial_pose=(3.0, 0, 0, 0, 0, 0), max_clients=2)
    emulator = HexapodEmulator(config)
    _, gcs = emulator.start()
    pose = PoseServer(emulator)
    _, pose_port = pose.start(0)
    yield emulator, gcs, pose_port
    pose.stop()
    emulator.stop()


def rig_file(tmp_path: Path, gcs: int, pose: int, **edits: str) -> Path:
    fields = {"hexapod": "", "m1": "", "m2": f"sim://2?pose=tcp://127.0.0.1:{pose}", "m3": ""}
    fields |= {"safety": "", "x": "[-10.0, 10.0]"} | edits
    path = tmp_path / "rig.toml"
    path.write_text(RIG.format(gcs=gcs, pose=pose, **fields))
    return path


BAD_AT_LOAD = {
    "camera sim://4": ({"m2": "sim://4"}, "sim://4: the simulated rig has microscopes"),
    "velocity 1e9": ({"hexapod": "velocity = 1e9"}, r"[hexapod].velocity: expected a number in [0.0001, 10]"),
    "max_velocity below velocity": (
        {"hexapod": "velocity = 1.0", "safety": "max_velocity = 0.5"},
        "velocity: 1.0 mm/s exceeds [safety].max_velocity = 0.5 mm/s",
    ),
    "gain_db inf": (
        {"m1": "gain_db = inf"},
        "[cameras.m1].gain_db: expected a number in [-50, 50] dB, got inf",
    ),
    "roi on a sim camera": ({"m1": "roi = [0, 0, 100, 100]"}, "[cameras.m1].roi: a sim:// camera has no roi"),
    "drop_rate nan": ({"m3": "&drop_rate=nan"}, "option drop_rate='nan': expected a number in [0, 1]"),
}


@pytest.mark.parametrize("case", sorted(BAD_AT_LOAD))
def test_bad_rig_files_are_refused_at_load_with_nothing_sent(
    case: str, emulator: tuple[HexapodEmulator, int, int], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    hexapod, gcs, pose = emulator
    edits, message = BAD_AT_LOAD[case]
    out = tmp_path / "run"
    code = main(
        [
            "servo",
            "--experiment",
            "ibvc-3dof",
            "--rig",
            str(rig_file(tmp_path, gcs, pose, **edits)),
            "--out",
            str(out),
        ]
    )
    assert code == 2
    assert message in capsys.readouterr().err
    assert hexapod.log == [] and hexapod.command_count == 0  # not even a connection was made
    assert not out.exists()  # no report written


@pytest.mark.parametrize(
    ("workspace", "message"),
    [
        ("[-50.0, 50.0]", "soft limit of axis X [-50.0, 50.0] mm exceeds the controller's TMN?/TMX? range"),
        (
            "[5.0, 10.0]",
            "referencing (FRF) ends at 0 on every axis, outside the soft workspace of X [5.0, 10.0]",
        ),
    ],
)
def test_limits_only_the_controller_can_judge_are_checked_before_servo_on(
    workspace: str,
    message: str,
    emulator: tuple[HexapodEmulator, int, int],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    hexapod, gcs, pose = emulator
    rig = rig_file(tmp_path, gcs, pose, x=workspace)
    assert (
        main(["servo", "--experiment", "ibvc-3dof", "--rig", str(rig), "--out", str(tmp_path / "run")]) == 2
    )
    assert message in capsys.readouterr().err
    sent = [e.command for e in hexapod.log if e.command]
    assert "TMN? X Y Z U V W" in sent
    assert not [c for c in sent if c.split(" ")[0] in MOTION]
    assert hexapod.true_pose()[0] == pytest.approx(3.0, abs=0.01)  # FRF did not drive it to X = 0


@pytest.mark.parametrize("command", ["servo", "calibrate", "explore", "demo"])
def test_every_command_that_moves_hardware_arms_the_frame_watchdog(
    command: str, emulator: tuple[HexapodEmulator, int, int], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from microvis_rs.experiments import commands

    _, gcs, pose = emulator
    armed: list[list[int]] = []

    def phase(session: Any, *args: Any) -> bool:
        armed.append([len(c._listeners) for c in session.rig.rig.cameras])
        return True

    for name in ("_calibrate_phase", "_explore_phase", "run_experiments"):
        monkeypatch.setattr(commands, name, phase)
    args = [command, "--rig", str(rig_file(tmp_path, gcs, pose)), "--out", str(tmp_path / "run")]
    if command == "servo":
        args += ["--experiment", "ibvc-3dof"]
    assert main(args) in (0, 1)
    assert armed and all(counts == [1, 1, 1] for counts in armed)  # one watchdog per microscope


def test_pbvc_on_hardware_without_a_calibration_says_what_to_do_once_and_sends_nothing(
    emulator: tuple[HexapodEmulator, int, int], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    hexapod, gcs, pose = emulator
    rig = str(rig_file(tmp_path, gcs, pose))
    assert main(["servo", "--scheme", "pbvc", "--rig", rig, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.count("calibrat") == 3
    assert "run `microvis calibrate --rig FILE` with the sphere mounted, then pass --calibration FILE" in err
    missing = tmp_path / "missing.json"
    args = ["servo", "--experiment", "pbvc-3dof", "--rig", rig, "--calibration", str(missing)]
    assert main([*args, "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err.startswith(f"microvis servo: --calibration {missing}: ")
    assert hexapod.command_count == 0 and not (tmp_path / "run").exists()


def test_the_cameras_are_opened_and_checked_before_the_hexapod(
    emulator: tuple[HexapodEmulator, int, int], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import socket

    hexapod, gcs, pose = emulator
    with socket.socket() as probe:  # a pose channel nobody serves
        probe.bind(("127.0.0.1", 0))
        nobody = probe.getsockname()[1]
    rig = rig_file(tmp_path, gcs, pose, m2=f"sim://2?pose=tcp://127.0.0.1:{nobody}")
    assert (
        main(["servo", "--experiment", "ibvc-3dof", "--rig", str(rig), "--out", str(tmp_path / "run")]) == 3
    )
    assert "CameraNotFoundError" in capsys.readouterr().err
    assert hexapod.command_count == 0  # the hexapod was never contacted
