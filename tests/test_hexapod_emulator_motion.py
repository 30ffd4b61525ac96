"""The emulated hexapod's motion through pipython: limits, durations, on-target, retargets, stops.

The in-process emulator runs on a hand-driven clock (the model is a function of ``clock.now()``),
so ``POS?`` is sampled at exact instants; one test runs ``microvis hexapod-sim`` on the wall clock.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from emulator_fixtures import ManualClock
from microvis_rs.clock import VirtualClock
from microvis_rs.errors import MotionStoppedError
from microvis_rs.simulation.gcs_client import connect
from microvis_rs.simulation.hexapod_emulator import HexapodConfig, HexapodEmulator, MotionModel
from pipython import GCSError, pitools

REALISTIC = HexapodConfig(command_latency_s=0.0)  # latency has its own test
MODEL = MotionModel(REALISTIC)
HOME = [0.0] * 6
PRINTED = 5e-7  # POS? prints 6 decimals


@pytest.fixture
def rig() -> Iterator[tuple[object, ManualClock, HexapodEmulator]]:
    clock = ManualClock()
    with HexapodEmulator(REALISTIC, clock=clock) as emu, connect(*emu.address) as dev:
        dev.errcheck = False
        command(dev, "FRF")
        clock.t += REALISTIC.reference_time_s
        assert dev.qFRF("X") == {"X": True}
        yield dev, clock, emu


def command(dev: object, text: str, error: int = 0) -> None:
    """Send a command and wait for it to have run (its ERR?), before the test moves the clock."""
    dev.send(text)  # type: ignore[attr-defined]
    assert dev.qERR() == error  # type: ignore[attr-defined]


def sample_x(dev: object, clock: ManualClock, start: float, count: int, dt: float) -> np.ndarray:
    out = []
    for k in range(count):
        clock.t = start + k * dt
        out.append(dev.qPOS("X")["X"])  # type: ignore[attr-defined]
    return np.array(out)


def test_velocity_acceleration_and_jerk_stay_within_the_limits(rig) -> None:
    dev, clock, _emu = rig
    dt = 0.005
    start = clock.t
    command(dev, "MOV X 1")
    x = sample_x(dev, clock, start, int(1.4 / dt), dt)
    velocity, acceleration, jerk = (np.diff(x, n) / dt**n for n in (1, 2, 3))
    assert np.max(np.abs(velocity)) <= REALISTIC.velocity_mm_s + 2 * PRINTED / dt
    assert np.max(np.abs(acceleration)) <= REALISTIC.acceleration_mm_s2 + 4 * PRINTED / dt**2
    assert np.max(np.abs(jerk)) <= REALISTIC.jerk_mm_s3 + 8 * PRINTED / dt**3
    # and the profile uses them: the cruise is at VLS less the servo's overshoot margin
    assert np.max(velocity) >= 0.99 * REALISTIC.velocity_mm_s / MODEL.servo_gain
    assert x[-1] == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("distance", [1.0, 0.001])
def test_move_duration_matches_the_analytic_profile_time(rig, distance) -> None:
    dev, clock, _emu = rig
    expected = MODEL.move_duration(HOME, [distance, 0, 0, 0, 0, 0])
    step = expected / 2000
    start = clock.t
    command(dev, f"MOV X {distance}")
    while dev.IsMoving("X")["X"]:
        clock.t += step
    assert clock.t - start == pytest.approx(expected, rel=0.05)
    assert clock.t - start == pytest.approx(expected, abs=2 * step)  # the model and #5 agree


def test_on_target_only_after_settling_and_the_dwell(rig) -> None:
    dev, clock, _emu = rig
    tolerance, dwell = REALISTIC.on_target_tolerance[0], REALISTIC.on_target_dwell_s
    profile = MODEL.move_duration(HOME, [1, 0, 0, 0, 0, 0])
    settle = MODEL.settle_duration(HOME, [1, 0, 0, 0, 0, 0])
    assert settle > dwell  # a settling phase really exists with these defaults
    start, dt = clock.t, 0.0005
    command(dev, "MOV X 1")
    samples = []
    while clock.t < start + profile + settle + 0.02:
        samples.append((clock.t - start, dev.IsMoving("X")["X"], dev.qONT("X")["X"], dev.qPOS("X")["X"]))
        clock.t += dt
    times = np.array([s[0] for s in samples])
    moving = np.array([s[1] for s in samples])
    on_target = np.array([s[2] for s in samples])
    error = np.abs(np.array([s[3] for s in samples]) - 1.0)
    assert not on_target[moving].any()  # never during the profile
    settling = ~moving & (times < profile + settle - dt)
    assert settling.any() and not on_target[settling].any()
    assert error[~moving][0] > tolerance  # the profile ended before the pose came within tolerance
    first = int(np.argmax(on_target))
    assert on_target[first:].all()
    assert times[first] == pytest.approx(profile + settle, abs=dt)
    window = (times > times[first] - dwell + dt) & (times <= times[first])
    assert np.all(error[window] <= tolerance + PRINTED)  # it stayed inside for the dwell


@pytest.mark.parametrize(
    "retarget",
    ["MOV X 0.3 Y 0.4", "MOV X 2", "MOV X 1.2 Y 0.004", "MOV X -0.5"],
    ids=[
        "new direction: brake, then go",
        "further ahead: keep going",
        "just off the line: keep going",
        "behind: brake, come back",
    ],
)
def test_a_retarget_mid_move_keeps_position_and_velocity_continuous(rig, retarget) -> None:
    dev, clock, _emu = rig
    dt = 0.001
    start = clock.t
    command(dev, "MOV X 1")
    poses = []
    for k in range(600):
        clock.t = start + 0.3 + k * dt
        if k == 200:
            command(dev, retarget)  # while cruising
        answer = dev.qPOS(["X", "Y"])
        poses.append([answer["X"], answer["Y"]])
    velocity = np.diff(np.array(poses), axis=0) / dt
    assert np.max(np.abs(velocity[:199, 0])) > 0.8  # it was cruising
    # finite differences bounded by the limits: no jump in position nor in velocity
    assert np.max(np.abs(velocity)) <= REALISTIC.velocity_mm_s + 2 * PRINTED / dt
    assert (
        np.max(np.abs(np.diff(velocity, axis=0))) / dt <= REALISTIC.acceleration_mm_s2 + 4 * PRINTED / dt**2
    )
    words = retarget.split()
    target = {name: float(value) for name, value in zip(words[1::2], words[2::2], strict=True)}
    clock.t += 5.0
    assert dev.qONT("X")["X"]
    assert dev.qPOS(list(target)) == pytest.approx(target, abs=1e-6)


@pytest.mark.parametrize(
    ("retarget", "keeps_going"),
    [("MOV X 2", True), ("MOV X 1.2 Y 0.004 Z -0.003", True), ("MOV X 0.3 Y 0.4", False)],
    ids=["on the line", "just off the line", "a sharp turn"],
)
def test_a_retarget_near_the_line_goes_on_without_braking_to_rest(rig, retarget, keeps_going) -> None:
    """The continuous servo's case: a new target every frame, never exactly on the line."""
    dev, clock, _emu = rig
    dt = 0.001
    start = clock.t
    command(dev, "MOV X 1")
    clock.t = start + 0.3
    cruising = sample_x(dev, clock, clock.t - 2 * dt, 2, dt)
    speed = (cruising[1] - cruising[0]) / dt
    assert speed > 0.85
    command(dev, retarget)
    poses = []
    for k in range(400):  # 0.4 s, before the final deceleration of the moves that go on
        clock.t = start + 0.3 + k * dt
        answer = dev.qPOS(["X", "Y", "Z"])
        poses.append([answer["X"], answer["Y"], answer["Z"]])
    slowest = np.min(np.max(np.abs(np.diff(np.array(poses), axis=0) / dt), axis=1))
    if keeps_going:
        assert slowest > 0.5 * speed
    else:
        assert slowest < 0.05 * speed


def test_a_halt_brakes_within_the_limits_and_sets_error_10(rig) -> None:
    dev, clock, _emu = rig
    start = clock.t
    command(dev, "MOV X 1")
    clock.t = start + 0.5
    command(dev, "HLT", error=10)
    before = dev.qPOS("X")["X"]
    clock.t += 1.0
    stopped = dev.qPOS("X")["X"]
    # braking from ~0.9 mm/s at 18 mm/s^2 takes ~25 mm/s * 0.05 s: well short of the target
    assert before < stopped < before + 0.05
    assert dev.qMOV("X")["X"] == pytest.approx(stopped, abs=1e-4)
    assert not dev.IsMoving("X")["X"]


def test_each_command_waits_for_the_latency_on_the_virtual_clock() -> None:
    clock = ManualClock()
    config = HexapodConfig.preset("fast", command_latency_s=0.004)
    with HexapodEmulator(config, clock=clock) as emu, connect(*emu.address) as dev:
        dev.errcheck = False
        before = clock.t
        dev.qPOS("X")
        assert clock.t - before == pytest.approx(0.004)  # time passed on the rig, not on the wall


def test_each_command_waits_for_the_latency_on_the_wall_clock() -> None:
    config = HexapodConfig.preset("fast", command_latency_s=0.05)
    with HexapodEmulator(config) as emu, connect(*emu.address) as dev:
        dev.errcheck = False
        started = time.monotonic()
        for _ in range(3):
            dev.qPOS("X")
        assert time.monotonic() - started >= 3 * 0.05


def test_emergency_halt_from_a_second_client_while_the_first_moves() -> None:
    with HexapodEmulator(HexapodConfig(reference_time_s=0.0)) as emu, connect(*emu.address) as servo:
        pitools.startup(servo, servostates=True, refmodes="FRF")
        servo.MOV("X", 1.0)  # ~1.2 s at the default 1 mm/s
        time.sleep(0.2)
        assert servo.IsMoving("X")["X"]
        with connect(*emu.address) as operator:
            operator.HLT(noraise=True)  # HLT sets error 10, which noraise accepts
            deadline = time.monotonic() + 1.0
            while servo.IsMoving("X")["X"] and time.monotonic() < deadline:
                time.sleep(0.01)
            assert not servo.IsMoving("X")["X"]
            assert servo.qPOS("X")["X"] < 0.5
            with pytest.raises(GCSError) as excinfo, connect(*emu.address, timeout_ms=2000) as third:
                third.qIDN()
            assert int(excinfo.value.val) == 1090  # two clients are served; one more is refused


def test_hexapod_sim_moves_1_mm_in_the_analytic_time_on_the_wall_clock(tmp_path) -> None:
    config = tmp_path / "emulator.toml"
    config.write_text("[controller]\nreference_time_s = 0.0\n")  # the motion keeps its defaults
    command = [sys.executable, "-m", "microvis_rs.cli", "hexapod-sim", "--port", "0", "--config", str(config)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        host, port = process.stdout.readline().rsplit(" ", 1)[1].strip().rsplit(":", 1)
        with connect(host, int(port)) as dev:
            pitools.startup(dev, servostates=True, refmodes="FRF")
            dev.errcheck = False
            expected = MotionModel(HexapodConfig()).move_duration(HOME, [1, 0, 0, 0, 0, 0])
            started = time.monotonic()
            dev.MOV("X", 1.0)
            while dev.IsMoving("X")["X"]:
                pass
            assert time.monotonic() - started == pytest.approx(expected, rel=0.05)
    finally:
        process.terminate()
        process.communicate(timeout=10)


def test_emergency_halt_from_a_second_client_stops_the_servo_s_move() -> None:
    from microvis_rs.io import open_hexapod

    with open_hexapod("sim://", emulator_config=HexapodConfig(reference_time_s=0.0)) as servo:
        emulator = servo.emulator
        # the servo moves and waits on target (~1.2 s at the default 1 mm/s), holding its connection
        raised: list[BaseException] = []

        def move() -> None:
            try:
                servo.move_absolute({"tx": 1.0})
            except BaseException as exc:
                raised.append(exc)

        mover = threading.Thread(target=move)
        mover.start()
        time.sleep(0.3)
        with connect(*emulator.address, timeout_ms=2000) as operator:  # the second slot
            operator.HLT(noraise=True)
        stopped_at = time.monotonic()
        mover.join(timeout=5.0)
        assert not mover.is_alive()
        # The servo is told its move was cut short (ONT? alone would say "arrived"), and latches.
        assert len(raised) == 1 and isinstance(raised[0], MotionStoppedError), raised
        assert "stopped short of its target" in str(raised[0]) and servo.faulted
        stopped = emulator.controller.encoder_pose()[0]
        assert 0.0 < stopped < 0.6
        time.sleep(max(0.0, stopped_at + 0.3 - time.monotonic()))
        assert emulator.controller.encoder_pose()[0] == pytest.approx(
            stopped, abs=REALISTIC.on_target_tolerance[0]
        )


def test_the_shared_virtual_clock_skips_the_motion_instead_of_waiting() -> None:
    clock = VirtualClock()
    with (
        HexapodEmulator(HexapodConfig(reference_time_s=0.0), clock=clock) as emu,
        connect(*emu.address) as dev,
    ):
        pitools.startup(dev, servostates=True, refmodes="FRF")
        dev.MOV("X", 1.0)
        started = time.monotonic()
        clock.sleep(
            MODEL.move_duration(HOME, [1, 0, 0, 0, 0, 0]) + MODEL.settle_duration(HOME, [1, 0, 0, 0, 0, 0])
        )
        assert dev.qONT("X")["X"] and dev.qPOS("X")["X"] == pytest.approx(1.0, abs=1e-4)
        assert time.monotonic() - started < 0.5  # 1.2 s of motion on the rig, skipped on the wall


def test_the_motion_law_refuses_bad_arguments_by_name() -> None:
    from microvis_rs import MotionModel as Law

    good = dict(
        acceleration_mm_s2=20.0,
        jerk_mm_s3=5000.0,
        servo_overshoot=0.05,
        servo_settling_time_s=0.03,
        rotation_deg_per_mm=1.375,
    )
    for name, bad in (("servo_overshoot", 1.0), ("jerk_mm_s3", float("nan")), ("rotation_deg_per_mm", 0.0)):
        with pytest.raises(ValueError, match=name):
            Law(**{**good, name: bad})
    law = Law(**good)
    rest = law.at_rest(HOME, 0.0)
    with pytest.raises(ValueError, match="end: expected 6 values"):
        law.retarget(rest, 0.0, [1.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="velocity"):
        law.retarget(rest, 0.0, [1.0, 0, 0, 0, 0, 0], 0.0)
    with pytest.raises(ValueError, match="now"):
        law.encoder(rest, float("inf"))
    # the emulator's model is this law: the same durations
    assert law.move_duration(HOME, [1, 0, 0, 0, 0, 0], 1.0) == MODEL.move_duration(HOME, [1, 0, 0, 0, 0, 0])


def test_the_true_pose_at_a_past_instant_is_what_it_was_then(rig) -> None:
    """A simulated camera samples its exposure's instants after the fact (its thread may run
    late): the pose at a past instant must be the one the platform had then, across retargets,
    a halt and a push."""
    dev, clock, emu = rig
    start = clock.t
    seen = []
    for k in range(400):
        clock.t = start + k * 0.002
        if k == 0:
            command(dev, "MOV X 1 Y 0.2")
        if k == 150:
            command(dev, "MOV X 0.3 Z 0.1")  # a retarget while moving
        if k == 250:
            emu.push([0.0, 0.003, 0.0, 0.0, 0.0, 0.0])
        if k == 300:
            command(dev, "HLT", error=10)
        seen.append((clock.t, emu.true_pose()))
    for t, pose in seen:
        assert emu.true_pose(at=t) == pytest.approx(pose, abs=1e-12), t
    assert emu.true_pose(at=clock.t + 1.0) == pytest.approx(emu.true_pose())  # the future reads now
    clock.t += 11.0
    with pytest.raises(ValueError, match=r"at most 10\.0 s ago"):
        emu.true_pose(at=start)
