"""The hexapod layer end to end: pipython, our gateway and the GCS emulator (real GCS on loopback)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from microvis_rs import SafetyError
from microvis_rs.errors import ConnectionLostError, FaultLatchedError
from microvis_rs.io import Camera, Hexapod, SafetyLimits, Watchdog, open_hexapod
from microvis_rs.simulation import hexapod_emulator as emulator_module

LIMITS = SafetyLimits(max_step_mm=0.5, max_step_deg=0.5, workspace={"X": (-2.0, 2.0), "Z": (-1.0, 1.0)})
Connect = Callable[..., Hexapod]
MOTION = ("MOV ", "MVR ", "VLS ", "SVO ", "FRF")


def fast_config() -> emulator_module.HexapodConfig:
    """Quick referencing (the tests open the emulator many times)."""
    return emulator_module.HexapodConfig(reference_time_s=0.05)


@pytest.fixture(scope="module")
def emulator() -> Iterator[object]:
    emulator = emulator_module.HexapodEmulator(fast_config(), seed=0)
    emulator.start(host="127.0.0.1", port=0)
    yield emulator
    emulator.stop()


@pytest.fixture
def connect(emulator: object) -> Iterator[Callable[..., Hexapod]]:
    opened: list[Hexapod] = []
    host, port = emulator.address  # type: ignore[attr-defined]

    def open_(**options: object) -> Hexapod:
        hexapod = open_hexapod(f"gcs+tcp://{host}:{port}?timeout_ms=500", limits=LIMITS, **options)
        opened.append(hexapod)
        return hexapod

    yield open_
    for hexapod in opened:
        hexapod.close()
    faults = getattr(emulator, "faults", None)
    if faults is not None:
        faults.clear()


def motion_on_wire(hexapod: Hexapod) -> list[str]:
    return [line for line in hexapod.wire if line.startswith(MOTION)]


def test_sim_address_starts_an_emulator_and_records_info() -> None:
    with open_hexapod("sim://", emulator_config=fast_config()) as hexapod:
        info = hexapod.info()
        assert info["axes"][:6] == ["X", "Y", "Z", "U", "V", "W"]
        assert info["controller_limits"]["X"][0] < 0 < info["controller_limits"]["X"][1]
        assert set(info["pivot"]) == {"R", "S", "T"}
        hexapod.move_absolute({"X": 0.2, "W": 0.1})
        pose = hexapod.emulator.true_pose()  # type: ignore[attr-defined]
    assert pose[0] == pytest.approx(0.2, abs=0.01)
    assert pose[5] == pytest.approx(0.1, abs=0.01)


def test_moves_and_positions(connect: Callable[..., Hexapod], emulator: object) -> None:
    hexapod = connect()
    hexapod.move_absolute({"tx": 0.5, "Z": -0.25})
    hexapod.move_relative({"X": 0.1, "rz": 0.2})
    pos = hexapod.position()
    assert list(pos) == ["X", "Y", "Z", "U", "V", "W"]
    assert pos["X"] == pytest.approx(0.6, abs=0.01)
    assert pos["Z"] == pytest.approx(-0.25, abs=0.01)
    true = emulator.true_pose()  # type: ignore[attr-defined]
    assert true[0] == pytest.approx(0.6, abs=0.01) and true[5] == pytest.approx(
        hexapod.target()["W"], abs=0.01
    )
    # The relative move is sent as the checked absolute target (base: MOV?).
    assert motion_on_wire(hexapod)[-2:] == ["MOV X 0.5 Z -0.25\n", "MOV X 0.6 W 0.2\n"]
    hexapod.move_absolute(dict.fromkeys("XYZUVW", 0.0))


@pytest.mark.parametrize(
    ("command", "error"),
    [
        ({"X": math.nan}, ValueError),
        ({"Y": math.inf}, ValueError),
        ({"X": 2.5}, SafetyError),  # soft limit
        ({"U": -10.5}, SafetyError),  # beyond the controller's TMN?
    ],
)
def test_refused_absolute_moves_never_reach_the_wire(
    connect: Callable[..., Hexapod], command: dict[str, float], error: type
) -> None:
    hexapod = connect()
    sent = len(hexapod.wire)
    with pytest.raises(error):
        hexapod.move_absolute(command)
    assert hexapod.wire[sent:] == []


def test_oversized_relative_step_never_reaches_the_wire(connect: Callable[..., Hexapod]) -> None:
    hexapod = connect()
    sent = len(hexapod.wire)
    with pytest.raises(SafetyError, match=r"axis Z by 0\.6 mm exceeds the per-step limit 0\.5 mm"):
        hexapod.move_relative({"Z": 0.6})
    assert hexapod.wire[sent:] == []


def test_coupled_rotations_are_refused_before_the_wire(connect: Connect) -> None:
    hexapod = connect()
    hexapod.move_absolute({"U": 0.5})
    with pytest.raises(SafetyError, match="outside the controller's coupled workspace"):
        hexapod.move_absolute({"U": 9.0, "V": 9.0})  # each within TMN?/TMX?, not both at once
    assert motion_on_wire(hexapod)[-1] == "MOV U 0.5\n"
    assert hexapod.faulted is None
    hexapod.move_absolute({"U": 0.0})


def test_an_exception_in_a_servo_loop_halts(connect: Callable[..., Hexapod], emulator: object) -> None:
    hexapod = connect()
    with pytest.raises(RuntimeError, match="feature lost"), hexapod.motion():
        for step in range(10):
            hexapod.move_relative({"Y": 0.4}, wait=False)
            if step == 1:
                raise RuntimeError("feature lost")
    assert hexapod.wire[-2:] == ["HLT\n", "ERR?\n"]
    with pytest.raises(FaultLatchedError):
        hexapod.move_relative({"Y": 0.1})
    time.sleep(0.05)
    y = emulator.true_pose()[1]  # type: ignore[attr-defined]
    time.sleep(0.1)
    assert emulator.true_pose()[1] == pytest.approx(y, abs=1e-3)  # halted: no longer moving
    assert y < 0.8 - 0.05  # stopped short of the two steps' target
    hexapod.enable()
    hexapod.move_absolute({"Y": 0.0})


class StallingCamera(Camera):
    def __init__(self, frames: int) -> None:
        super().__init__("test://stalling")
        self.left = frames
        self._start_grabber()

    def _read(self, timeout_s: float) -> np.ndarray | None:
        time.sleep(0.01)
        if self.left <= 0:
            return None
        self.left -= 1
        return np.zeros((8, 8), np.uint8)


def test_watchdog_halts_a_move_when_the_camera_stalls(
    connect: Callable[..., Hexapod], emulator: object
) -> None:
    hexapod = connect()
    with StallingCamera(frames=10) as camera, Watchdog(0.2, lambda: hexapod.fault("camera stalled")) as dog:
        camera.add_frame_listener(dog.feed)
        camera.grab(1.0)
        hexapod.move_absolute({"X": 2.0}, wait=False)  # ~2 s at the emulator's speed
        with pytest.raises(FaultLatchedError, match="camera stalled"):
            hexapod.wait_on_target(timeout_s=10)
    x = emulator.true_pose()[0]  # type: ignore[attr-defined]
    assert 0.0 < x < 1.5
    assert "HLT\n" in hexapod.wire
    hexapod.enable()
    hexapod.move_absolute({"X": 0.0})


def test_link_is_recovered_after_the_emulator_drops_it(
    connect: Callable[..., Hexapod], emulator: object
) -> None:
    hexapod = connect()
    hexapod.move_absolute({"X": 0.3})
    emulator.inject_disconnect()  # type: ignore[attr-defined]
    time.sleep(0.05)
    assert hexapod.position()["X"] == pytest.approx(0.3, abs=0.01)
    assert hexapod.reconnects == 1
    assert [kind for _, kind, _ in hexapod.events][-2:] == ["link-lost", "reconnected"]
    hexapod.move_relative({"X": -0.3})
    assert hexapod.position()["X"] == pytest.approx(0.0, abs=0.01)


def test_a_dropped_reply_resynchronises_by_reconnecting(
    connect: Callable[..., Hexapod], emulator: emulator_module.HexapodEmulator
) -> None:
    hexapod = connect()
    emulator.faults.drop_next(1)
    assert hexapod.position()["X"] == pytest.approx(0.0, abs=0.01)  # -7 timeout, reconnect, retry
    assert hexapod.reconnects == 1


def test_link_lost_mid_move_latches_until_enabled(connect: Callable[..., Hexapod], emulator: object) -> None:
    hexapod = connect()
    hexapod.move_absolute({"X": 1.5}, wait=False)
    emulator.inject_disconnect()  # type: ignore[attr-defined]
    time.sleep(0.05)
    with pytest.raises(ConnectionLostError):
        hexapod.wait_on_target()
    assert "link lost during a move" in str(hexapod.faulted)
    with pytest.raises(FaultLatchedError):
        hexapod.move_relative({"X": 0.1})
    time.sleep(0.1)
    x = emulator.true_pose()[0]  # type: ignore[attr-defined]
    assert x < 1.4  # halted after reconnecting
    hexapod.enable()
    hexapod.move_absolute({"X": 0.0})
    assert hexapod.position()["X"] == pytest.approx(0.0, abs=0.01)


def test_the_default_rig_opens_the_simulated_hexapod_with_its_soft_limits() -> None:
    from microvis_rs.io import load_rig

    rig = load_rig()
    with rig.open_hexapod(emulator_config=fast_config()) as hexapod:
        assert hexapod.limits.workspace["U"] == (-3.0, 3.0)
        assert hexapod.limits.max_step_mm == rig.safety.max_step_mm
        with pytest.raises(SafetyError, match=r"axis U = 3\.5 deg is outside the soft limits"):
            hexapod.move_absolute({"U": 3.5})


def test_soft_limits_beyond_the_controller_are_refused_at_open(emulator: object) -> None:
    host, port = emulator.address  # type: ignore[attr-defined]
    wide = SafetyLimits(workspace={"Z": (-7.0, 7.0)})
    with pytest.raises(SafetyError, match=r"axis Z \[-7\.0, 7\.0\] mm exceeds the controller's TMN\?/TMX\?"):
        open_hexapod(f"gcs+tcp://{host}:{port}", limits=wide)


def test_velocity_is_set_and_checked(connect: Connect) -> None:
    hexapod = connect()
    before = hexapod.velocity
    hexapod.set_velocity(0.5)
    assert hexapod.velocity == pytest.approx(0.5)
    sent = len(hexapod.wire)
    with pytest.raises(ValueError, match="velocity: expected a finite number"):
        hexapod.set_velocity(math.nan)
    with pytest.raises(ValueError, match="velocity: expected a positive number"):
        hexapod.set_velocity(-1.0)
    assert hexapod.wire[sent:] == []
    hexapod.set_velocity(before)


def test_a_real_ctrl_c_during_a_move_halts(connect: Connect, emulator: object, send_ctrl_c) -> None:
    hexapod = connect()
    timer = send_ctrl_c(0.2)
    with pytest.raises(KeyboardInterrupt):
        hexapod.move_absolute({"Y": 1.5})  # ~1.5 s at the emulator's speed
    timer.join()
    assert "KeyboardInterrupt" in str(hexapod.faulted)
    assert "HLT\n" in hexapod.wire
    time.sleep(0.05)
    y = emulator.true_pose()[1]  # type: ignore[attr-defined]
    assert 0.0 < y < 1.0
    hexapod.enable()
    hexapod.move_absolute({"Y": 0.0})
