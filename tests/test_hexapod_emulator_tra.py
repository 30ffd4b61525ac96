"""``TRA?`` (maximum travel along a direction) on the wire and through pipython."""

from __future__ import annotations

import math

import pytest
from emulator_fixtures import assert_silent, query, reference
from microvis_rs.simulation.gcs_client import connect
from microvis_rs.simulation.hexapod_emulator import HexapodConfig, max_travel
from pipython import pitools


def test_travel_along_one_axis_reaches_its_limit(raw) -> None:
    assert query(raw, b"TRA? X 1\n") == b"X=20.000000\n"
    assert query(raw, b"TRA? Z -0.5\n") == b"Z=-6.500000\n"
    assert query(raw, b"ERR?\n") == b"0\n"


def test_the_first_limit_met_stops_every_axis_in_request_order(raw) -> None:
    # Y at twice X's rate meets Y's limit (20) first, at t = 10: X has travelled 10.
    assert query(raw, b"TRA? Y 2 X 1\n") == b"Y=20.000000 \nX=10.000000\n"
    assert query(raw, b"TRA? X -1 W 1\n") == b"X=-20.000000 \nW=20.000000\n"


def test_travel_starts_from_the_current_position(emulator, raw) -> None:
    reference(raw)
    raw.sendall(b"MOV X 5 Y -3\n")
    assert query(raw, b"ERR?\n") == b"0\n"
    while b"=0" in query(raw, b"ONT?\n"):  # wait until the platform has settled
        pass
    assert query(raw, b"TRA? X 1 Y 1\n") == b"X=20.000000 \nY=12.000000\n"
    assert query(raw, b"TRA? X -1\n") == b"X=-20.000000\n"


def test_coupled_rotations_limit_the_travel_and_a_move_there_is_accepted(raw) -> None:
    # (U/10)^2 + (V/10)^2 <= 1 along U = V: t = 10 / sqrt(2), truncated toward zero.
    edge = math.trunc(10 / math.sqrt(2) * 1e6) / 1e6
    expected = f"U={edge:.6f} \nV={edge:.6f}\n".encode()
    assert query(raw, b"TRA? U 1 V 1\n") == expected
    reference(raw)
    raw.sendall(f"MOV U {edge:.6f} V {edge:.6f}\n".encode())
    assert query(raw, b"ERR?\n") == b"0\n"
    raw.sendall(f"MOV U {edge + 1e-5:.6f} V {edge + 1e-5:.6f}\n".encode())
    assert query(raw, b"ERR?\n") == b"7\n"  # just beyond: out of limits


@pytest.mark.parametrize(
    ("command", "code"),
    [
        (b"TRA? X 0 Y 0\n", b"17"),  # a zero direction has no travel
        (b"TRA?\n", b"26"),
        (b"TRA? Q 1\n", b"15"),
        (b"TRA? X one\n", b"1"),
        (b"TRA? X 1 Y\n", b"1"),
    ],
)
def test_bad_travel_queries_get_no_reply_and_set_the_error(raw, command, code) -> None:
    raw.sendall(command)
    assert_silent(raw)
    assert query(raw, b"ERR?\n") == code + b"\n"


def test_max_travel_without_the_coupled_limit_is_the_box() -> None:
    config = HexapodConfig(coupled_rotation_limit=False)
    assert max_travel(config, [0.0] * 6, [0, 0, 0, 1, 1, 0]) == [0, 0, 0, 10, 10, 0]


def test_pipython_reads_travel_in_request_order(emulator) -> None:
    with connect(*emulator.address) as dev:
        pitools.startup(dev, servostates=True, refmodes="FRF", polldelay=0.005)
        assert dev.HasqTRA()
        answer = dev.qTRA(["Z", "X"], [1, -1])
        assert list(answer.items()) == [("Z", 6.5), ("X", -6.5)]  # Z's 6.5 mm limit comes first
