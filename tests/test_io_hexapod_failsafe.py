"""Fail safe at start-up and per move, on the GCS emulator (what reaches the wire is its command log):
the workspace is checked before the servo goes on, a reference move never ends outside it, and a
relative move is checked against where the controller is really going."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from microvis_rs.errors import CannotConnectError, FaultLatchedError, SafetyError
from microvis_rs.io import Camera, SafetyLimits
from microvis_rs.io.hexapod import Hexapod, tcp_connector
from microvis_rs.simulation.gcs_client import connect
from microvis_rs.simulation.hexapod_emulator import HexapodConfig, HexapodEmulator
from pipython import pitools

MOTION = ("SVO", "FRF", "MOV", "MVR", "VLS")


@pytest.fixture
def emulator(request: pytest.FixtureRequest) -> Iterator[HexapodEmulator]:
    options = {"reference_time_s": 0.0, "velocity_mm_s": 20.0, "max_velocity_mm_s": 20.0, "max_clients": 2}
    options.update(getattr(request, "param", {}))
    emulator = HexapodEmulator(HexapodConfig(**options))
    emulator.start()
    yield emulator
    emulator.stop()


def open_on(emulator: HexapodEmulator, limits: SafetyLimits, **options: object) -> Hexapod:
    assert emulator.address is not None
    host, port = emulator.address
    return Hexapod(tcp_connector(host, port, 2000), address="gcs+tcp://emulator", limits=limits, **options)


def motion_received(emulator: HexapodEmulator) -> list[str]:
    return [e.command for e in emulator.log if e.command and e.command.split(" ")[0] in MOTION]


@pytest.mark.parametrize("emulator", [{"initial_pose": (3.0, 0, 0, 0, 0, 0)}], indirect=True)
def test_a_reference_move_that_ends_outside_the_workspace_is_refused_before_anything_moves(
    emulator: HexapodEmulator,
) -> None:
    limits = SafetyLimits(workspace={"X": (5.0, 10.0)})
    with pytest.raises(SafetyError, match=r"referencing \(FRF\) ends at 0 .*X \[5.0, 10.0\] mm"):
        open_on(emulator, limits)
    assert motion_received(emulator) == []  # no SVO, no FRF: the platform stayed at X = 3
    assert emulator.true_pose()[0] == pytest.approx(3.0, abs=0.01)


def test_reference_false_refuses_before_the_servo_goes_on(emulator: HexapodEmulator) -> None:
    with pytest.raises(SafetyError, match="not referenced and reference=False"):
        open_on(emulator, SafetyLimits(), reference=False)
    assert motion_received(emulator) == []


def test_a_workspace_beyond_the_controller_is_refused_before_the_servo_goes_on(
    emulator: HexapodEmulator,
) -> None:
    with pytest.raises(SafetyError, match=r"exceeds the controller's TMN\?/TMX\? range"):
        open_on(emulator, SafetyLimits(workspace={"X": (-50.0, 50.0)}))
    assert motion_received(emulator) == []


def test_a_connection_that_never_opened_is_cannot_connect() -> None:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(CannotConnectError, match=f"cannot connect to gcs\\+tcp://127.0.0.1:{port}"):
        Hexapod(tcp_connector("127.0.0.1", port, 500), address=f"gcs+tcp://127.0.0.1:{port}")


def test_a_relative_move_is_checked_against_the_target_another_client_set(emulator: HexapodEmulator) -> None:
    limits = SafetyLimits(max_step_mm=0.5, workspace={"X": (-10.0, 10.0)})
    hexapod = open_on(emulator, limits)
    try:
        hexapod.move_relative({"X": 0.1})
        assert emulator.address is not None
        with connect(*emulator.address) as other:  # a second client (a joystick, a macro) moves it
            other.MOV("X", 9.95)
            pitools.waitontarget(other, polldelay=0.005)
        sent = len(emulator.log)
        with pytest.raises(SafetyError, match=r"target of axis X = 10.15 mm is outside the soft limits"):
            hexapod.move_relative({"X": 0.2})
        assert not [e for e in emulator.log[sent:] if e.command.startswith("MOV ")]
        assert hexapod.position()["X"] == pytest.approx(9.95, abs=0.01)
        hexapod.move_relative({"X": -0.2})  # from where the platform really is
        assert hexapod.position()["X"] == pytest.approx(9.75, abs=0.01)
        vmo = [e.command for e in emulator.log if e.command and e.command.startswith("VMO?")]
        assert vmo[-1].startswith("VMO? X 9.75")  # VMO? checks the same base
    finally:
        hexapod.close()


class _FreeRunningCamera(Camera):
    """Delivers a frame every 20 ms until ``stall`` is set, then nothing (a hung driver)."""

    def __init__(self) -> None:
        super().__init__("fake://stalling")
        self.stall = threading.Event()
        self._start_grabber()

    def _read(self, timeout_s: float) -> np.ndarray | None:
        time.sleep(0.02)
        return None if self.stall.is_set() else np.zeros((4, 4), np.uint8)


@pytest.mark.parametrize("emulator", [{"velocity_mm_s": 1.0}], indirect=True)
def test_a_camera_that_stalls_mid_move_halts_the_hexapod_within_frame_timeout(
    emulator: HexapodEmulator,
) -> None:
    timeout_s = 0.3
    hexapod = open_on(emulator, SafetyLimits(max_step_mm=5.0, workspace={"X": (-10.0, 10.0)}))
    camera = _FreeRunningCamera()
    try:
        with hexapod.watch([camera], timeout_s):
            time.sleep(2 * timeout_s)  # frames flowing: no fault
            assert hexapod.faulted is None
            hexapod.move_absolute({"X": 3.0}, wait=False)  # 3 s at 1 mm/s
            time.sleep(0.2)
            stalled = time.monotonic()
            camera.stall.set()
            with pytest.raises(FaultLatchedError, match=r"no frame from fake://stalling for 0.3 s"):
                hexapod.wait_on_target()
        halts = [e.time for e in emulator.log if e.command == "HLT"]
        assert halts and stalled + timeout_s - 0.05 <= halts[0] <= stalled + timeout_s + 0.25
        assert 0.1 < emulator.true_pose()[0] < 1.0  # stopped early, nowhere near X = 3
    finally:
        camera.close()
        hexapod.close()
