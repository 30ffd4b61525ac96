"""The hexapod emulator driven by PI's own pipython over loopback, plus its motion model and CLI."""

from __future__ import annotations

import itertools
import signal
import socket
import subprocess
import sys
import threading
import time
from importlib import resources

import numpy as np
import pytest
from emulator_fixtures import FAST, ManualClock, run_hexapod_sim
from microvis_rs.simulation.gcs_client import connect
from microvis_rs.simulation.hexapod_emulator import (
    KEYS,
    HexapodConfig,
    HexapodController,
    HexapodEmulator,
)
from microvis_rs.vocabulary import GCS_AXES as AXES
from pipython import GCSError, gcserror, pitools

POLL = {"polldelay": 0.005}
REPEATABILITY = HexapodConfig().repeatability


@pytest.fixture
def emulator():
    with HexapodEmulator(FAST, seed=3) as emu:
        yield emu


@pytest.fixture
def device(emulator):
    with connect(*emulator.address) as dev:
        pitools.startup(dev, servostates=True, refmodes="FRF", **POLL)
        yield dev


def gcs_code(excinfo: pytest.ExceptionInfo[GCSError]) -> int:
    return int(excinfo.value.val)


# --- pipython end to end ---


def test_pipython_identifies_a_c887_with_six_axes(emulator) -> None:
    with connect(*emulator.address) as dev:
        assert dev.devname == "C-887.52"
        assert dev.axes == list(AXES) and dev.allaxes == list(AXES)
        assert dev.qCSV() == 2.0
        assert dev.HasIsMoving() and dev.HasIsControllerReady() and dev.HasStopAll() and dev.HasqVMO()
        assert not dev.HasINI() and not dev.HasRON()


def test_startup_references_and_switches_the_servo_on(emulator) -> None:
    with connect(*emulator.address) as dev:
        assert not any(dev.qFRF().values())
        pitools.startup(dev, servostates=True, refmodes="FRF", **POLL)
        assert all(dev.qFRF().values()) and all(dev.qSVO().values())
        assert dev.qERR() == 0
    sent = [entry.command for entry in emulator.log]
    assert sent[:2] == ["CSV?", "ERR?"]  # pipython's handshake; it asks the rest when first needed
    assert {"*IDN?", "SAI?", "SAI? ALL", "HLP?"} <= set(sent)
    assert "#24" in sent and "FRF X" in sent and "SVO W 1" in sent


def test_referencing_takes_time_and_reports_busy() -> None:
    with HexapodEmulator({"controller": {"reference_time_s": 0.4}}) as emu, connect(*emu.address) as dev:
        dev.FRF()
        assert not dev.IsControllerReady() and not any(dev.qFRF().values())
        pitools.waitonreferencing(dev, **POLL)
        assert dev.IsControllerReady() and all(dev.qFRF().values())


def test_absolute_and_relative_moves_reach_their_targets(emulator, device) -> None:
    device.MOV({"X": 1.25, "Y": -0.5, "W": 0.75})
    pitools.waitontarget(device, **POLL)
    device.MVR({"X": 0.25, "U": -0.1})
    assert device.qMOV(["X", "U"]) == {"X": 1.5, "U": -0.1}
    pitools.waitontarget(device, **POLL)
    expected = [1.5, -0.5, 0.0, -0.1, 0.0, 0.75]
    assert list(device.qPOS().values()) == pytest.approx(expected, abs=1e-9)
    assert all(device.qONT().values()) and not any(device.IsMoving().values())
    true = emulator.true_pose()
    for axis, (value, target, bound) in enumerate(zip(true, expected, REPEATABILITY, strict=True)):
        assert abs(value - target) <= bound, AXES[axis]
    assert emulator.commanded_pose() == pytest.approx(expected)


def test_move_outside_the_travel_is_refused_whole_with_error_7(device) -> None:
    device.MOV({"X": 1.0})
    pitools.waitontarget(device, **POLL)
    for targets in ({"X": 2.0, "Y": 25.0}, {"U": 8.0, "V": 8.0}):  # Y beyond TMX; U, V jointly too far
        with pytest.raises(GCSError) as excinfo:
            device.MOV(targets)
        assert excinfo.value == gcserror.E7_PI_CNTR_POS_OUT_OF_LIMITS
        assert not device.qVMO(targets)
        assert device.qMOV()["X"] == 1.0 and device.qPOS()["X"] == 1.0 and not any(device.IsMoving().values())
    with pytest.raises(GCSError) as excinfo:
        device.MVR({"Z": 7.0})
    assert gcs_code(excinfo) == 7
    assert device.qVMO({"U": 8.0}) and device.qTMX("Z") == {"Z": 6.5} and device.qTMN("W") == {"W": -30.0}


def test_moves_need_referencing_and_servo_error_5(emulator) -> None:
    with connect(*emulator.address) as dev:
        dev.SVO("X", True)
        with pytest.raises(GCSError) as excinfo:
            dev.MOV("X", 1.0)
        assert gcs_code(excinfo) == gcserror.E5_PI_CNTR_MOVE_WITHOUT_REF_OR_NO_SERVO
        dev.FRF()
        dev.SVO("X", False)
        with pytest.raises(GCSError) as excinfo:
            dev.MVR("Y", 1.0)
        assert gcs_code(excinfo) == 5
        assert dev.qPOS() == dict.fromkeys(AXES, 0.0)


def test_unknown_command_is_error_2_and_an_unknown_query_times_out(emulator, device) -> None:
    with pytest.raises(GCSError) as excinfo:
        device.send("XYZ 1")
    assert gcs_code(excinfo) == gcserror.E2_PI_CNTR_UNKNOWN_COMMAND
    device.timeout = 200
    with pytest.raises(GCSError) as excinfo:
        device.read("XYZ?")  # no answer at all: pipython waits for its timeout
    assert gcs_code(excinfo) == gcserror.E_7_COM_TIMEOUT
    assert device.qERR() == 2


def test_halt_stops_where_the_platform_is_with_error_10(emulator, device) -> None:
    device.VLS(2.0)
    device.MOV("X", 2.0)  # one second of travel
    time.sleep(0.1)
    with pytest.raises(GCSError) as excinfo:
        device.HLT()
    assert gcs_code(excinfo) == gcserror.E10_PI_CNTR_STOP
    pitools.waitontarget(device, **POLL)  # braking and settling: a few microseconds in this preset
    stopped = device.qPOS("X")["X"]
    assert 0.0 < stopped < 2.0
    assert device.qMOV("X")["X"] == stopped
    time.sleep(0.05)
    assert device.qPOS("X")["X"] == stopped
    device.MOV("X", 1.0)
    device.StopAll(noraise=True)
    with pytest.raises(GCSError) as excinfo:
        device.STP()
    assert gcs_code(excinfo) == 10
    assert not any(device.IsMoving().values())


def test_velocity_is_settable_only_within_range_and_at_rest(device) -> None:
    device.VLS(10.0)
    assert device.qVLS() == 10.0
    with pytest.raises(GCSError) as excinfo:
        device.VLS(1000.0)
    assert excinfo.value == gcserror.E8_PI_CNTR_VEL_OUT_OF_LIMITS
    device.VLS(1.0)
    device.MOV("X", 1.0)
    with pytest.raises(GCSError) as excinfo:
        device.VLS(2.0)
    assert gcs_code(excinfo) == 53
    assert device.qVLS() == 1.0


def test_pivot_is_settable_only_at_zero_rotation(emulator, device) -> None:
    device.SPI({"R": 1.0, "S": -2.0, "T": 30.0})
    assert device.qSPI() == {"R": 1.0, "S": -2.0, "T": 30.0}
    assert device.qSPI("T") == {"T": 30.0}
    assert emulator.pivot() == [1.0, -2.0, 30.0]
    device.MOV({"X": 1.0, "V": 0.5})
    pitools.waitontarget(device, **POLL)
    with pytest.raises(GCSError) as excinfo:
        device.SPI("T", 0.0)
    assert excinfo.value == gcserror.E9_PI_CNTR_SET_PIVOT_NOT_POSSIBLE
    assert emulator.pivot() == [1.0, -2.0, 30.0]


def test_moves_smaller_than_the_minimum_increment_are_quantised(emulator, device) -> None:
    device.MVR("X", 0.00004)
    assert device.qMOV("X")["X"] == pytest.approx(0.00004)
    assert device.qPOS("X")["X"] == 0.0 and device.qONT("X")["X"]
    device.MVR("X", 0.00004)  # the accumulated target now rounds to one increment
    pitools.waitontarget(device, **POLL)
    assert device.qPOS("X")["X"] == pytest.approx(0.0001, abs=1e-12)


def test_true_pose_is_readable_from_another_thread_during_motion(emulator, device) -> None:
    device.VLS(2.0)
    samples: list[float] = []
    arrived = threading.Event()

    def sample() -> None:
        while not arrived.is_set():
            samples.append(emulator.true_pose()[1])
            time.sleep(0.002)
        samples.append(emulator.true_pose()[1])

    reader = threading.Thread(target=sample)
    reader.start()
    device.MOV("Y", 1.0)  # 0.5 s
    pitools.waitontarget(device, **POLL)
    arrived.set()
    reader.join()
    assert any(0.1 < y < 0.9 for y in samples)  # seen in motion
    assert all(b >= a - 2 * REPEATABILITY[1] for a, b in itertools.pairwise(samples))
    assert abs(samples[-1] - 1.0) <= REPEATABILITY[1]


def test_reconnect_and_clients_in_sequence_keep_the_state(emulator) -> None:
    with connect(*emulator.address) as dev:
        pitools.startup(dev, servostates=True, refmodes="FRF", **POLL)
        dev.MOV("Z", 0.5)
        pitools.waitontarget(dev, **POLL)
        emulator.inject_disconnect()
        # leave the block before reconnecting: pipython calls every live GCSDevice back on any
        # new connection (class-level callback list), and this one's socket is dead
    for visit in range(2):
        with connect(*emulator.address) as again:
            assert again.qPOS("Z") == {"Z": 0.5 + 0.25 * visit} and all(again.qFRF().values())
            again.MVR("Z", 0.25)
            pitools.waitontarget(again, **POLL)
    with connect(*emulator.address) as last:
        assert last.qPOS("Z") == {"Z": 1.0}
        assert emulator.client_count == 1


def test_a_move_continues_when_its_client_disconnects(emulator) -> None:
    with connect(*emulator.address) as dev:
        pitools.startup(dev, servostates=True, refmodes="FRF", **POLL)
        dev.VLS(5.0)
        dev.MOV("X", 1.0)  # 0.2 s
    with connect(*emulator.address) as dev:
        assert dev.qMOV("X") == {"X": 1.0}
        pitools.waitontarget(dev, **POLL)
        assert dev.qPOS("X") == {"X": 1.0}


# --- the motion model with a hand-driven clock ---


def referenced_controller(**motion: float) -> tuple[HexapodController, ManualClock]:
    clock = ManualClock()
    config = HexapodConfig.from_mapping({"controller": {"reference_time_s": 0.5}, "motion": motion})
    controller = HexapodController(config, seed=1, clock=clock)
    controller.execute("FRF")
    clock.t += 0.5
    assert controller.execute("FRF? X") == ["X=1"]
    return controller, clock


def test_all_axes_arrive_together_the_slowest_setting_the_pace() -> None:
    controller, clock = referenced_controller(velocity_mm_s=2.0, rotation_deg_per_mm=0.5)
    start = clock.t
    controller.execute("MOV X 1 Y 0.5 W 2")  # W's 2 deg count as 4 mm of path at 0.5 deg/mm
    duration = controller.motion.move_duration([0.0] * 6, [1, 0.5, 0, 0, 0, 2])
    assert duration == pytest.approx(controller.motion.move_duration([0.0] * 6, [4, 0, 0, 0, 0, 0]))
    clock.t = start + duration / 2
    pose = controller.encoder_pose()
    assert 0.2 < pose[0] < 0.8
    assert pose == pytest.approx([pose[0], pose[0] / 2, 0, 0, 0, 2 * pose[0]], abs=1e-12)  # in step
    assert controller.execute("ONT?") == ["X=0", "Y=0", "Z=1", "U=1", "V=1", "W=0"]
    assert controller.execute("#5") == ["23"]
    clock.t = start + duration + controller.motion.settle_duration([0.0] * 6, [1, 0.5, 0, 0, 0, 2]) + 1e-9
    assert controller.encoder_pose() == pytest.approx([1.0, 0.5, 0, 0, 0, 2.0], abs=1e-4)
    assert controller.execute("#5") == ["0"]
    assert controller.execute("ONT?") == ["X=1", "Y=1", "Z=1", "U=1", "V=1", "W=1"]


def error_controller(seed: int = 5, **overrides: object) -> tuple[HexapodController, ManualClock]:
    clock = ManualClock()
    controller = HexapodController(HexapodConfig.preset("fast", **overrides), seed=seed, clock=clock)
    controller.execute("FRF")
    return controller, clock


def arrive(controller: HexapodController, clock: ManualClock, pose: list[float]) -> np.ndarray:
    """Move to ``pose`` and return the arrival error (true - encoder pose)."""
    controller.execute("MOV " + " ".join(f"{a} {v!r}" for a, v in zip(AXES, pose, strict=True)))
    clock.t += 1.0
    return np.array(controller.true_pose()) - np.array(controller.encoder_pose())


def test_long_reversing_moves_see_the_repeatability_with_its_reversal_error() -> None:
    controller, clock = error_controller()
    far = [1.0, 1.0, 1.0, 0.5, 0.5, 0.5]  # 1 mm, 0.5 deg: longer than error_correlation_mm
    sides: dict[int, list[np.ndarray]] = {1: [], -1: []}
    for k in range(300):
        side = 1 if k % 2 else -1
        arrive(controller, clock, [-side * v for v in far])
        sides[side].append(arrive(controller, clock, [0.0] * 6))  # at 0 the scale error is 0
    r = np.array(REPEATABILITY)
    both = np.array(sides[1] + sides[-1])
    assert np.all(np.abs(both) <= r)
    assert np.all((0.4 * r < both.std(axis=0)) & (both.std(axis=0) < 0.6 * r))  # sigma = r / 2
    reversal = np.mean(sides[1], axis=0) - np.mean(sides[-1], axis=0)  # 2 h = r / 2
    assert reversal == pytest.approx(2 * 0.25 * r, abs=0.1 * r.max())
    assert np.all(np.abs(reversal - 0.5 * r) < 0.1 * r)


def test_short_moves_in_one_direction_err_by_scale_times_length_plus_the_increment() -> None:
    controller, clock = error_controller()
    arrive(controller, clock, [-0.5, 0, 0, 0, 0, 0])
    errors = [arrive(controller, clock, [0.0] * 6)]  # approached from below, as all the steps
    for step in range(1, 60):
        errors.append(arrive(controller, clock, [step * 0.001, 0, 0, 0, 0, 0]))  # 1 um steps
    move_errors = np.diff(np.array(errors)[:, 0])  # realised - commanded displacement of X
    bound = abs(controller.errors.scale[0]) * 0.001 + controller.config.min_increment[0]
    assert np.max(np.abs(move_errors)) <= bound
    assert np.max(np.abs(move_errors)) < 0.1 * REPEATABILITY[0]  # far below a fresh draw's error


def test_the_scale_error_grows_with_the_position() -> None:
    controller, clock = error_controller(scale_error_fixed=(1e-3, 0, 0, 0, 0, 0), scale_error_sigma=0.0)
    at_zero, at_five = [], []
    for _ in range(60):
        at_five.append(arrive(controller, clock, [5.0, 0, 0, 0, 0, 0])[0])
        at_zero.append(arrive(controller, clock, [0.0] * 6)[0])
    hysteresis = 2 * 0.25 * REPEATABILITY[0]  # at 5 from below, at 0 from above
    assert np.mean(at_five) - np.mean(at_zero) == pytest.approx(5e-3 + hysteresis, abs=0.3 * REPEATABILITY[0])


def test_drift_and_vibration_at_rest_are_optional_and_seeded() -> None:
    controller, clock = error_controller()
    first = controller.true_pose()
    clock.t += 100.0
    assert controller.true_pose() == first  # off by default
    controller, clock = error_controller(drift=(1e-6, 0, 0, 0, 0, 2e-6))  # 1 nm/s, 2 micro-deg/s
    start = np.array(controller.true_pose())
    clock.t += 1000.0
    assert np.array(controller.true_pose()) - start == pytest.approx([1e-3, 0, 0, 0, 0, 2e-3])
    controller, clock = error_controller(vibration=(2e-5, 0, 0, 0, 0, 0))
    samples = np.array([controller.true_pose() for _ in range(400)])
    assert samples[:, 0].std() == pytest.approx(2e-5, rel=0.2)  # vibration while at rest
    assert np.all(samples[:, 1:] == samples[0, 1:])
    controller.execute("MOV X 1")
    clock.t += 0.001
    moving = [controller.true_pose()[0] for _ in range(3)]
    assert moving[0] == moving[1] == moving[2]  # no vibration while moving


def test_move_errors_are_seeded_and_vary_per_move() -> None:
    def arrivals(seed: int) -> list[list[float]]:
        controller, clock = error_controller(seed)
        return [list(arrive(controller, clock, [0.5 * (k % 2), 0, 0, 0, 0, 0])) for k in range(10)]

    first, again, other = arrivals(5), arrivals(5), arrivals(6)
    assert first == again and first != other
    assert len({tuple(a) for a in first}) == len(first)


# --- configuration and command line ---


def test_the_shipped_example_config_is_the_defaults_and_what_print_config_prints() -> None:
    example = resources.files("microvis_rs").joinpath("rigs/emulator.example.toml")
    assert HexapodConfig.from_toml(str(example)) == HexapodConfig()
    printed = subprocess.run(
        [sys.executable, "-m", "microvis_rs.cli", "hexapod-sim", "--print-config"],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    ).stdout
    assert printed == example.read_text()
    lines = [line for line in printed.splitlines() if " = " in line and not line.startswith("#")]
    assert sorted(line.split(" = ")[0] for line in lines) == sorted(["preset", *(key.name for key in KEYS)])
    assert all("  # " in line for line in lines[1:])  # every key but the preset says its unit and source


def test_presets_differ_only_where_they_say() -> None:
    fast = HexapodConfig.preset("fast")
    assert fast.command_latency_s == 0 and fast.reference_time_s == 0
    assert HexapodConfig.from_mapping({"preset": "fast", "seed": 4}) == HexapodConfig.preset("fast", seed=4)
    assert HexapodConfig.preset("realistic") == HexapodConfig()


def test_config_from_toml(tmp_path) -> None:
    path = tmp_path / "rig.toml"
    path.write_text(
        "seed = 9\n[travel]\nmin = [-5, -5, -2, -1, -1, -3]\nmax = [5, 5, 2, 1, 1, 3]\n"
        "coupled_rotation = false\n"
        "[motion]\nvelocity_mm_s = 0.5\nrepeatability_mm = [0.001, 0.001, 0.001]\n"
        "min_increment_deg = [0.001, 0.001, 0.001]\npivot = [0, 0, 12.5]\n[faults]\nreply_delay_ms = 5\n"
    )
    config = HexapodConfig.from_toml(path)
    assert config.seed == 9 and config.travel_max == (5, 5, 2, 1, 1, 3) and not config.coupled_rotation_limit
    assert config.repeatability[:3] == (0.001,) * 3 and config.repeatability[3:] == REPEATABILITY[3:]
    assert config.min_increment == (1e-4, 1e-4, 1e-4, 0.001, 0.001, 0.001)
    assert config.pivot == (0.0, 0.0, 12.5) and config.faults.reply_delay_ms == 5
    with HexapodEmulator(path) as emu:
        assert emu.seed == 9 and emu.pivot() == [0.0, 0.0, 12.5]


@pytest.mark.parametrize(
    ("data", "error", "match"),
    [
        ({"motion": {"speed": 1}}, ValueError, "unknown key 'speed'"),
        ({"axes": {}}, ValueError, r"unknown config section \[axes\]"),
        ({"travel": {"min": [0, 0, 0]}}, ValueError, "travel_min must have 6 entries"),
        ({"travel": {"max": [1, 1, 1, 1, 1, "a"]}}, TypeError, "travel_max entries must be numbers"),
        ({"travel": {"min": [1, 0, 0, 0, 0, 0]}}, ValueError, "travel range of X"),
        ({"motion": {"velocity_mm_s": 5.0}}, ValueError, r"velocity_mm_s must be in \(0.0, 2.5\]"),
        ({"motion": {"repeatability_deg": [0, 0, float("nan")]}}, ValueError, "must be finite"),
        ({"faults": {"drop_probability": 2}}, ValueError, "drop_probability"),
        ({"controller": {"model": "C,887"}}, ValueError, "model"),
        ({"seed": -1}, ValueError, "seed must be >= 0"),
        ({"preset": "slow"}, ValueError, "preset must be one of"),
        ({"servo": {"overshoot": 0.0}}, ValueError, "servo_overshoot must be in"),
        ({"scene": {"width": 100000}}, ValueError, r"\[scene\].width: expected an integer in \[16, 16384\]"),
    ],
)
def test_bad_config_names_the_key(data, error, match) -> None:
    with pytest.raises(error, match=match):
        HexapodConfig.from_mapping(data)


def test_bad_start_arguments() -> None:
    emu = HexapodEmulator()
    with pytest.raises(ValueError, match="port"):
        emu.start(port=70000)
    with pytest.raises(TypeError, match="host"):
        emu.start(host=1)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="config"):
        HexapodEmulator(3)  # type: ignore[arg-type]


def test_cli_serves_on_a_free_port_until_sigterm() -> None:
    process = run_hexapod_sim("--port", "0")
    try:
        assert process.stdout is not None
        line = process.stdout.readline()
        host, port = line.rsplit(" ", 1)[1].strip().rsplit(":", 1)
        assert host == "127.0.0.1"
        with socket.create_connection((host, int(port)), timeout=2.0) as sock:
            sock.sendall(b"CSV?\n")
            assert sock.recv(64) == b"2.0\n"
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=5) == 0
    finally:
        process.kill()
        process.communicate()


def test_cli_reports_a_port_in_use(emulator) -> None:
    process = run_hexapod_sim("--port", str(emulator.address[1]))
    _out, err = process.communicate(timeout=10)
    assert process.returncode == 1
    assert f"port {emulator.address[1]} on 127.0.0.1 is already in use" in err


def test_cli_refuses_a_bad_config(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[motion]\nvelocity_mm_s = -1\n")
    process = run_hexapod_sim("--port", "0", "--config", str(path))
    _out, err = process.communicate(timeout=10)
    assert process.returncode == 2
    assert "bad config" in err and "velocity_mm_s" in err
