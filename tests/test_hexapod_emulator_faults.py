"""Communication fault injection of the hexapod emulator: delayed and dropped replies, disconnects."""

from __future__ import annotations

import socket
import time

import pytest
from emulator_fixtures import FAST, read_bytes
from microvis_rs.simulation.gcs_client import connect
from microvis_rs.simulation.hexapod_emulator import FaultInjection, FaultSettings, HexapodEmulator
from pipython import GCSError, gcserror, pitools


def test_delayed_replies_arrive_late_and_in_order(emulator) -> None:
    emulator.faults.set_reply_delay(80)
    with socket.create_connection(emulator.address) as sock:
        start = time.monotonic()
        sock.sendall(b"CSV?\nTMX? X\n")
        deadline = time.monotonic() + 2.0
        while len(emulator.log) < 2 and time.monotonic() < deadline:  # both executed, replies held
            time.sleep(0.001)
        emulator.faults.set_reply_delay(0)  # a shorter delay later must not overtake earlier replies
        sock.sendall(b"ERR?\n")
        expected = b"2.0\nX=20.000000\n0\n"
        assert read_bytes(sock, len(expected)) == expected
        assert time.monotonic() - start >= 0.075


def test_pipython_waits_out_a_delayed_reply(emulator) -> None:
    with connect(*emulator.address) as dev:
        emulator.faults.set_reply_delay(60)
        start = time.monotonic()
        assert dev.qPOS("X") == {"X": 0.0}
        assert time.monotonic() - start >= 0.11  # POS? and ERR? each delayed


def test_a_dropped_reply_times_out_and_the_stream_stays_in_step(emulator) -> None:
    with connect(*emulator.address, timeout_ms=150) as dev:
        pitools.startup(dev, servostates=True, refmodes="FRF", polldelay=0.005)
        emulator.faults.drop_next(1)
        with pytest.raises(GCSError) as excinfo:
            dev.qPOS("X")
        assert excinfo.value == gcserror.E_7_COM_TIMEOUT
        dev.MOV("X", 1.0)  # the next exchange is answered normally
        pitools.waitontarget(dev, polldelay=0.005)
        assert dev.qPOS("X") == {"X": 1.0}


def test_drop_probability_is_seeded() -> None:
    def pattern(seed: int) -> list[bool]:
        faults = FaultInjection(FaultSettings(drop_probability=0.5), seed)
        return [faults.decide(True)[0] for _ in range(400)]

    first = pattern(4)
    assert first == pattern(4) and first != pattern(5)
    assert 150 < sum(first) < 250
    faults = FaultInjection(FaultSettings(drop_probability=0.5), 4)
    assert not faults.decide(False)[0]  # commands without a reply have nothing to drop


def test_every_reply_dropped_at_probability_one(emulator) -> None:
    emulator.faults.set_drop_probability(1.0)
    with socket.create_connection(emulator.address) as sock:
        sock.sendall(b"CSV?\nERR?\n")
        sock.settimeout(0.15)
        with pytest.raises(TimeoutError):
            sock.recv(64)
        emulator.faults.clear()
        sock.sendall(b"CSV?\n")
        assert read_bytes(sock, 4) == b"2.0\n"


def test_disconnect_after_n_commands_executes_the_last_without_answering(emulator) -> None:
    emulator.faults.disconnect_after(2)
    with socket.create_connection(emulator.address) as sock:
        sock.sendall(b"SVO X 1\n")
        sock.sendall(b"SVO?X\n")  # the second command runs (error 2, unknown), then the link drops
        sock.settimeout(2.0)
        assert sock.recv(64) == b""
    with socket.create_connection(emulator.address) as sock:
        sock.sendall(b"SVO? X\nERR?\n")
        assert read_bytes(sock, 6) == b"X=1\n2\n"  # both commands took effect


def test_disconnect_on_demand_and_pipython_reconnects(emulator) -> None:
    with connect(*emulator.address, timeout_ms=150) as dev:
        pitools.startup(dev, servostates=True, refmodes="FRF", polldelay=0.005)
        dev.MOV("Y", -1.0)
        pitools.waitontarget(dev, polldelay=0.005)
        emulator.inject_disconnect()
        with pytest.raises(GCSError) as excinfo:
            dev.qPOS("Y")  # the controller is gone: pipython has no reconnect, only a timeout
        assert excinfo.value == gcserror.E_7_COM_TIMEOUT
    with connect(*emulator.address) as dev:
        assert dev.qPOS("Y") == {"Y": -1.0} and all(dev.qSVO().values())


def test_faults_from_the_config_apply_from_the_first_command() -> None:
    config = {**FAST, "faults": {"drop_next": 1, "disconnect_after_commands": 3}}
    with HexapodEmulator(config) as emu, socket.create_connection(emu.address) as sock:
        sock.sendall(b"CSV?\nTMN? X\n")
        assert read_bytes(sock, 13) == b"X=-20.000000\n"  # the first reply was dropped
        sock.sendall(b"CSV?\n")
        sock.settimeout(2.0)
        assert sock.recv(64) == b""


@pytest.mark.parametrize(
    ("call", "error"),
    [
        (lambda f: f.set_reply_delay(-1), ValueError),
        (lambda f: f.set_drop_probability(1.5), ValueError),
        (lambda f: f.drop_next(-2), ValueError),
        (lambda f: f.disconnect_after(1.5), TypeError),
    ],
)
def test_bad_fault_settings_are_refused(call, error) -> None:
    with pytest.raises(error):
        call(FaultInjection(FaultSettings(), 0))
