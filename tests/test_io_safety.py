"""Safety rules, the fault latch, the watchdog and link recovery, against a fake of pipython."""

from __future__ import annotations

import math
import threading
import time

import pytest
from io_fake_gcs import FakeController
from microvis_rs import SafetyError
from microvis_rs.errors import ConnectionLostError, FaultLatchedError, MotionTimeoutError
from microvis_rs.io.hexapod import Hexapod
from microvis_rs.io.safety import SafetyLimits, Watchdog, normalize_command

MOTION = {"MOV", "MVR", "VLS", "SVO", "FRF"}


def open_fake(controller: FakeController | None = None, **limits: object) -> tuple[Hexapod, FakeController]:
    controller = controller or FakeController()
    limits.setdefault("workspace", {"X": (-5.0, 5.0), "Z": (-2.0, 2.0)})
    hexapod = Hexapod(controller.connect, address="fake://", limits=SafetyLimits(**limits), poll_s=0.0)
    controller.wire.clear()
    return hexapod, controller


def motion_sent(controller: FakeController) -> list[tuple[str, object]]:
    return [w for w in controller.wire if w[0] in MOTION]


def test_startup_switches_servo_on_references_and_records_info() -> None:
    controller = FakeController(referenced=False)
    hexapod = Hexapod(controller.connect, address="fake://")
    sent = [w[0] for w in controller.wire]
    # Limits are read and checked before the servo goes on and the reference move.
    assert sent.index("TMN?") < sent.index("SVO") < sent.index("FRF")
    info = hexapod.info()
    assert info["idn"].startswith("(c)2026 Physik Instrumente")
    assert info["pivot"] == {"R": 0.0, "S": 0.0, "T": 10.0}
    assert info["coordinate_system"] == {"ZERO": "ZERO"}
    assert info["controller_limits"]["W"] == (-30.0, 30.0)
    # Axes without a soft limit get the controller's range.
    assert hexapod.limits.workspace["Y"] == (-20.0, 20.0)


def test_unreferenced_hexapod_is_refused_without_referencing() -> None:
    with pytest.raises(SafetyError, match="not referenced"):
        Hexapod(FakeController(referenced=False).connect, reference=False)


def test_soft_limits_beyond_the_controller_range_are_refused() -> None:
    with pytest.raises(SafetyError, match=r"axis Z \[-7.0, 2.0\] mm exceeds the controller's TMN\?/TMX\?"):
        open_fake(workspace={"Z": (-7.0, 2.0)})


def test_moves_reach_the_wire_and_position_uses_gcs_names() -> None:
    hexapod, controller = open_fake()
    hexapod.move_absolute({"tx": 1.5, "W": 2.0})
    hexapod.move_relative({"X": 0.25, "rz": -0.5})
    # A relative move is sent as its checked absolute target.
    assert motion_sent(controller) == [("MOV", {"X": 1.5, "W": 2.0}), ("MOV", {"X": 1.75, "W": 1.5})]
    pos = hexapod.position()
    assert list(pos) == ["X", "Y", "Z", "U", "V", "W"]
    assert pos["X"] == pytest.approx(1.75) and pos["W"] == pytest.approx(1.5)


@pytest.mark.parametrize(
    ("call", "command", "error", "match"),
    [
        ("move_absolute", {"X": math.nan}, ValueError, r"\['X'\]: expected a finite number"),
        ("move_relative", {"ty": math.inf}, ValueError, r"\['ty'\]: expected a finite number"),
        ("move_absolute", {"Q": 1.0}, ValueError, "unknown axis 'Q'"),
        ("move_absolute", {"X": 1.0, "tx": 1.0}, ValueError, "axis X given twice"),
        ("move_absolute", {"X": "1"}, TypeError, "expected a real number, got str"),
        ("move_absolute", {"X": True}, TypeError, "expected a real number, got bool"),
        ("move_absolute", [1.0], TypeError, "expected a dict"),
        ("move_absolute", {}, ValueError, "no axis given"),
        (
            "move_absolute",
            {"X": 5.01},
            SafetyError,
            r"axis X = 5.01 mm is outside the soft limits \[-5.0, 5.0\]",
        ),
        ("move_absolute", {"W": -31.0}, SafetyError, r"axis W = -31 deg is outside the soft limits"),
        ("move_relative", {"Y": 0.51}, SafetyError, "axis Y by 0.51 mm exceeds the per-step limit 0.5 mm"),
        ("move_relative", {"rx": -0.6}, SafetyError, "axis U by -0.6 deg exceeds the per-step limit 0.5 deg"),
    ],
)
def test_bad_commands_never_reach_the_wire(call: str, command: object, error: type, match: str) -> None:
    hexapod, controller = open_fake()
    with pytest.raises(error, match=match):
        getattr(hexapod, call)(command)
    assert motion_sent(controller) == []
    assert hexapod.faulted is None  # a refused command is not a fault


def test_relative_moves_are_checked_against_the_accumulated_target() -> None:
    hexapod, controller = open_fake()
    for _ in range(10):
        hexapod.move_relative({"Z": 0.2})  # reaches Z = 2.0, the soft limit
    with pytest.raises(SafetyError, match=r"axis Z = 2\.2 mm"):
        hexapod.move_relative({"Z": 0.2})
    assert len(motion_sent(controller)) == 10
    assert hexapod.position()["Z"] == pytest.approx(2.0)


def test_an_exception_in_a_motion_block_halts_and_latches() -> None:
    hexapod, controller = open_fake()
    with pytest.raises(ZeroDivisionError), hexapod.motion():
        for step in range(5):
            hexapod.move_relative({"X": 0.1})
            if step == 2:
                _ = 1 / 0
    assert controller.wire[-1][0] == "HLT"
    assert "ZeroDivisionError" in str(hexapod.faulted)
    with pytest.raises(FaultLatchedError, match="call enable"):
        hexapod.move_relative({"X": 0.1})
    assert [w[0] for w in motion_sent(controller)] == ["MOV"] * 3
    hexapod.enable()
    hexapod.move_relative({"X": 0.1})
    assert hexapod.position()["X"] == pytest.approx(0.4)


def test_ctrl_c_while_waiting_on_target_halts_and_latches() -> None:
    hexapod, controller = open_fake(FakeController(settle_polls=10**9))
    original = hexapod._call

    def interrupt_on_ont(name: str, *args: object, **kw: object) -> object:
        if name == "qONT":
            raise KeyboardInterrupt
        return original(name, *args, **kw)

    hexapod._call = interrupt_on_ont  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        hexapod.move_relative({"Y": 0.1})
    assert controller.wire[-1][0] == "HLT"
    assert "KeyboardInterrupt" in str(hexapod.faulted)


def test_move_timeout_halts_and_latches() -> None:
    hexapod, controller = open_fake(FakeController(settle_polls=10**9))
    with pytest.raises(MotionTimeoutError, match=r"not on target after 0\.05 s"):
        hexapod.move_relative({"Y": 0.1}, timeout_s=0.05)
    assert controller.wire[-1][0] == "HLT"
    assert hexapod.faulted is not None


def test_controller_rejection_faults() -> None:
    # Soft limits equal to the controller's, but the controller refuses the move (error 7).
    hexapod, controller = open_fake()
    controller.servo = False  # e.g. servo switched off by a motion error -> GCS error 5
    with pytest.raises(Exception, match="5"):
        hexapod.move_absolute({"X": 1.0})
    assert controller.wire[-1][0] == "HLT"
    assert hexapod.faulted is not None


def test_watchdog_fires_once_on_stalled_frames_and_halts() -> None:
    hexapod, controller = open_fake(FakeController(settle_polls=10**9))
    fired = threading.Event()

    def on_expire() -> None:
        hexapod.fault("camera frames stopped")
        fired.set()

    with Watchdog(0.05, on_expire) as watchdog:
        for _ in range(5):  # frames arriving: no expiry
            watchdog.feed()
            time.sleep(0.01)
        assert not watchdog.expired
        with pytest.raises(FaultLatchedError, match="camera frames stopped"):
            hexapod.move_relative({"X": 0.1})  # waits on target; the camera has stalled
        assert fired.wait(2.0)
    assert watchdog.expired
    assert [w[0] for w in controller.wire].count("HLT") == 1
    assert hexapod.faulted == "camera frames stopped"


def test_watchdog_rejects_a_bad_timeout() -> None:
    with pytest.raises(ValueError, match="timeout_s: expected a positive number"):
        Watchdog(0, lambda: None)


def test_link_lost_while_idle_is_recovered_transparently() -> None:
    hexapod, controller = open_fake()
    hexapod.move_absolute({"X": 1.0})
    controller.drop_link()
    assert hexapod.position()["X"] == pytest.approx(1.0)
    assert hexapod.reconnects == 1
    assert [kind for _, kind, _ in hexapod.events][-2:] == ["link-lost", "reconnected"]
    hexapod.move_relative({"X": 0.5})
    assert hexapod.position()["X"] == pytest.approx(1.5)


def test_link_lost_while_idle_is_recovered_before_a_move() -> None:
    hexapod, controller = open_fake()
    controller.drop_link()
    hexapod.move_relative({"X": 0.1})  # the MOV? query finds the link down and reconnects
    assert hexapod.reconnects == 1
    assert motion_sent(controller) == [("MOV", {"X": 0.1})]


def test_link_lost_on_a_motion_command_is_not_retried() -> None:
    hexapod, controller = open_fake()
    controller.drop_on = "MOV"  # a relative move is sent as its absolute target
    with pytest.raises(ConnectionLostError):
        hexapod.move_relative({"X": 0.1})
    assert motion_sent(controller) == []  # never re-sent blindly
    assert "link lost during a move" in str(hexapod.faulted)
    assert controller.wire[-1][0] == "HLT"  # reconnected to halt, in case it did arrive


def test_link_lost_during_a_move_latches() -> None:
    hexapod, controller = open_fake(FakeController(settle_polls=10**9))
    hexapod.move_relative({"X": 0.1}, wait=False)
    controller.drop_link()
    with pytest.raises(ConnectionLostError, match="link lost"):
        hexapod.wait_on_target()
    assert "link lost during a move" in str(hexapod.faulted)
    assert controller.wire[-1][0] == "HLT"  # reconnected to halt
    hexapod.enable()
    hexapod.move_relative({"X": 0.1}, wait=False)


def test_reconnect_gives_up_after_the_attempts() -> None:
    hexapod, controller = open_fake()
    controller.drop_link()
    controller.refuse_connections = 99
    with pytest.raises(ConnectionLostError, match="reconnecting failed after 3 attempts"):
        hexapod.position()


def test_close_is_idempotent_and_final() -> None:
    hexapod, _ = open_fake()
    hexapod.close()
    hexapod.close()
    with pytest.raises(SafetyError, match="closed"):
        hexapod.position()


def test_limits_validate_themselves() -> None:
    with pytest.raises(ValueError, match="max_step_mm: expected a positive number"):
        SafetyLimits(max_step_mm=-1)
    with pytest.raises(ValueError, match=r"workspace\['X'\]: expected finite min < max"):
        SafetyLimits(workspace={"X": (1.0, -1.0)})
    assert normalize_command({"rz": 1, "tx": 2}, "cmd") == {"X": 2.0, "W": 1.0}


def test_coupled_workspace_is_checked_with_vmo_before_moving() -> None:
    hexapod, controller = open_fake()
    hexapod.move_absolute({"U": 8.0})  # inside every per-axis range, and reachable alone
    with pytest.raises(SafetyError, match=r"U=8, V=8.*outside the controller's coupled workspace"):
        hexapod.move_absolute({"V": 8.0})  # together with U = 8 it is not
    hexapod.move_relative({"V": 0.5})
    assert [w for w in controller.wire if w[0] == "VMO?"][-1] == (
        "VMO?",
        {**dict.fromkeys("XYZW", 0.0), "U": 8.0, "V": 0.5},
    )
    assert [w[0] for w in motion_sent(controller)] == ["MOV", "MOV"]
    assert hexapod.faulted is None


def test_frame_watchdogs_fire_for_the_one_camera_that_stalls() -> None:
    from microvis_rs.io.safety import frame_watchdogs

    class Feeder:
        def __init__(self, address: str) -> None:
            self.address, self.listeners = address, []

        def add_frame_listener(self, listener) -> None:  # type: ignore[no-untyped-def]
            self.listeners.append(listener)

        def remove_frame_listener(self, listener) -> None:  # type: ignore[no-untyped-def]
            self.listeners.remove(listener)

    cameras = [Feeder(f"sim://{i}") for i in (1, 2, 3)]
    hexapod, controller = open_fake(FakeController(settle_polls=10**9))
    with hexapod.watch(cameras, 0.1):
        hexapod.move_relative({"X": 0.1}, wait=False)
        deadline = time.monotonic() + 3
        while hexapod.faulted is None and time.monotonic() < deadline:
            for camera in cameras[::2]:  # sim://2 has stalled
                for listener in camera.listeners:
                    listener(None)
            time.sleep(0.01)
    assert hexapod.faulted == "no frame from sim://2 for 0.1 s"
    assert controller.wire[-1][0] == "HLT"
    assert all(camera.listeners == [] for camera in cameras)
    fired: list[str] = []
    with frame_watchdogs(cameras, 0.05, fired.append):
        time.sleep(0.3)
    assert sorted(fired) == ["sim://1", "sim://2", "sim://3"]


def test_velocity_above_the_safety_limit_is_refused() -> None:
    hexapod, controller = open_fake(max_velocity=2.0)
    hexapod.set_velocity(1.5)
    with pytest.raises(SafetyError, match=r"velocity 2\.5 exceeds the safety limit 2\.0"):
        hexapod.set_velocity(2.5)
    assert motion_sent(controller) == [("VLS", 1.5)]


def test_the_vmo_query_can_be_switched_off() -> None:
    controller = FakeController()
    hexapod = Hexapod(controller.connect, check_vmo=False, poll_s=0.0)
    hexapod.move_relative({"U": 0.5})
    assert "VMO?" not in [w[0] for w in controller.wire]
    assert hexapod.info()["vmo_check"] is False
