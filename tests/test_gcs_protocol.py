"""GCS 2.0 framing, byte for byte: the request parser alone, then raw sockets against the emulator."""

from __future__ import annotations

import random
import socket
import time

import pytest
from emulator_fixtures import FAST, assert_silent, query, read_bytes, reference
from microvis_rs.simulation.gcs_protocol import RequestParser, format_reply
from microvis_rs.simulation.hexapod_emulator import OUTGOING_LIMIT, HexapodEmulator
from microvis_rs.simulation.hexapod_emulator.commands import COMMANDS

# --- the parser and the reply framing, no network ---


def test_control_bytes_are_commands_even_inside_one_segment() -> None:
    parser = RequestParser()
    assert parser.feed(b"\x05POS? X\n\x18ERR?\n") == ["#5", "POS? X", "#24", "ERR?"]


def test_partial_lines_wait_for_their_line_feed() -> None:
    parser = RequestParser()
    assert parser.feed(b"MOV X") == []
    assert parser.feed(b" 1.5\nPO") == ["MOV X 1.5"]
    assert parser.feed(b"S?\n") == ["POS?"]


def test_a_control_byte_inside_a_line_does_not_break_the_line() -> None:
    parser = RequestParser()
    assert parser.feed(b"PO\x07S?\n") == ["#7", "POS?"]


def test_trailing_cr_is_dropped_and_cp1252_is_decoded() -> None:
    assert RequestParser().feed(b"*IDN?\r\n\xb1\n") == ["*IDN?", "\u00b1"]


def test_an_overlong_line_is_reported_once_and_the_stream_resynchronises() -> None:
    parser = RequestParser(max_line=8)
    assert parser.feed(b"A" * 5) == []
    assert parser.feed(b"A" * 5) == [None]
    assert parser.feed(b"A" * 50 + b"\nERR?\n") == ["ERR?"]


def test_parser_rejects_a_bad_limit() -> None:
    with pytest.raises(ValueError, match="max_line"):
        RequestParser(max_line=0)


def test_multi_line_replies_end_all_but_the_last_line_with_space_lf() -> None:
    assert format_reply(["X=1", "Y=2", "Z=3"]) == b"X=1 \nY=2 \nZ=3\n"
    assert format_reply(["0"]) == b"0\n"
    with pytest.raises(ValueError, match="at least one line"):
        format_reply([])


# --- raw sockets against the emulator ---


def test_multi_line_answer_for_all_axes(raw) -> None:
    reply = query(raw, b"POS?\n")
    lines = reply.split(b"\n")[:-1]
    assert [line[:2] for line in lines] == [b"X=", b"Y=", b"Z=", b"U=", b"V=", b"W="]
    assert all(line.endswith(b" ") for line in lines[:-1]) and not lines[-1].endswith(b" ")


def test_answers_follow_the_requested_axis_order(raw) -> None:
    assert query(raw, b"TMX? W X\n") == b"W=30.000000 \nX=20.000000\n"


def test_single_byte_command_sharing_a_packet_with_the_next_command(raw) -> None:
    expected = b"0\nX=0.000000\n"
    raw.sendall(b"\x05POS? X\n")
    assert read_bytes(raw, len(expected)) == expected


def test_ready_byte_and_motion_mask_during_a_move(raw) -> None:
    reference(raw)
    assert query(raw, b"\x07") == b"\xb1\n"
    raw.sendall(b"VLS 1\nMOV X 1 U 0.5\n")
    assert query(raw, b"\x05") == b"9\n"  # bits 0 (X) and 3 (U)
    assert query(raw, b"ONT? X Y U\n") == b"X=0 \nY=1 \nU=0\n"


def test_idn_and_syntax_version(raw) -> None:
    assert query(raw, b"CSV?\n") == b"2.0\n"
    idn = query(raw, b"*IDN?\n").decode()
    assert idn.split(",")[1].strip() == "C-887.52" and idn.count("\n") == 1


def test_help_has_header_footer_and_one_command_per_line(raw) -> None:
    lines = query(raw, b"HLP?\n").decode().split(" \n")
    assert lines[0] == "The following commands are valid:" and lines[-1] == "end of help\n"
    commands = {line.split()[0] for line in lines[1:-1]}
    assert {"#5", "#7", "#24", "MOV", "MVR", "POS?", "ERR?", "SPI", "VMO?"} <= commands


def test_error_register_latches_the_first_error_until_read(raw) -> None:
    raw.sendall(b"MOV X 1\nFOO 3\nMOV X\n")  # not referenced (5), unknown (2), syntax (1)
    assert query(raw, b"ERR?\n") == b"5\n"
    assert query(raw, b"ERR?\n") == b"0\n"


def test_unknown_query_gets_no_reply_and_sets_error_2(raw) -> None:
    raw.sendall(b"QQQ?\n")
    assert_silent(raw)
    assert query(raw, b"ERR?\n") == b"2\n"


def test_bad_syntax_is_error_1_and_an_unknown_axis_error_15(raw) -> None:
    reference(raw)
    for command, code in ((b"MOV X one\n", b"1\n"), (b"MOV X 1 Y\n", b"1\n"), (b"MOV Q 1\n", b"15\n")):
        raw.sendall(command)
        assert query(raw, b"ERR?\n") == code, command
    raw.sendall(b"POS? Q\n")
    assert_silent(raw)  # a failing query does not answer either
    assert query(raw, b"ERR?\n") == b"15\n"
    assert query(raw, b"MOV? X\n") == b"X=0.000000\n"  # nothing moved


@pytest.mark.parametrize(
    "command",
    [
        b"MOV X 0_5\n",
        b"MVR X 1_0\n",
        b"VLS 0_5\n",
        b"SPI T 1_0\n",
        b"MOV X inf\n",
        b"MOV X 0x1\n",
        b"MOV X 1e\n",
    ],
)
def test_numbers_a_controller_refuses_are_error_1_though_python_float_takes_them(raw, command) -> None:
    reference(raw)
    raw.sendall(command)
    assert query(raw, b"ERR?\n") == b"1\n", command
    raw.sendall(b"TRA? X 1_0\n")
    assert_silent(raw)
    assert query(raw, b"ERR?\n") == b"1\n"
    assert query(raw, b"MOV? X\n") == b"X=0.000000\n" and query(raw, b"VLS?\n") == b"50.000000\n"


def test_a_fault_inside_a_command_is_error_555_and_the_server_keeps_serving(
    emulator, raw, monkeypatch
) -> None:
    def broken(*_args: object) -> None:
        raise RuntimeError("a bug in the emulator")

    monkeypatch.setitem(COMMANDS, "POS?", broken)
    raw.sendall(b"POS?\n")
    assert_silent(raw)
    assert query(raw, b"ERR?\n") == b"555\n"
    assert query(raw, b"CSV?\n") == b"2.0\n"


def test_an_overlong_line_is_error_3_and_the_next_command_works(raw) -> None:
    raw.sendall(b"MOV X " + b"1" * 5000 + b"\n")
    assert query(raw, b"ERR?\n") == b"3\n"
    assert query(raw, b"CSV?\n") == b"2.0\n"


def test_garbage_bytes_leave_the_emulator_consistent(emulator, raw) -> None:
    rng = random.Random(7)
    garbage = bytes(rng.randrange(256) for _ in range(4000))
    raw.sendall(garbage.replace(b"\x18", b"") + b"\n")  # keep the stop byte out: it is a valid command
    raw.sendall(b"ERR?\n")
    time.sleep(0.2)
    raw.settimeout(1.0)
    raw.recv(65536)  # whatever the garbage's queries answered, and the error code
    assert query(raw, b"ERR?\n") == b"0\n"
    assert (
        query(raw, b"MOV?\n")
        == b"X=0.000000 \nY=0.000000 \nZ=0.000000 \nU=0.000000 \nV=0.000000 \nW=0.000000\n"
    )
    assert emulator.client_count == 1
    with socket.create_connection(emulator.address) as other:
        raw.close()
        assert query(other, b"CSV?\n") == b"2.0\n"


def test_one_client_too_many_gets_error_1090_while_the_others_are_served() -> None:
    with HexapodEmulator({**FAST, "controller": {"max_clients": 2}}) as emu:
        with (
            socket.create_connection(emu.address) as first,
            socket.create_connection(emu.address) as second,
            socket.create_connection(emu.address) as third,
        ):
            third.sendall(b"MOV X 1\n")
            assert query(third, b"ERR?\n") == b"1090\n"
            assert query(third, b"*IDN?\n").startswith(b"microvis_rs C-887 emulator")
            assert query(third, b"ERR?\n") == b"1090\n"
            assert query(first, b"CSV?\n") == b"2.0\n"
            assert query(second, b"ERR?\n") == b"0\n"  # the refused MOV never ran
            first.close()
            with socket.create_connection(emu.address) as fourth:  # a free slot again
                assert query(fourth, b"MOV? X\n") == b"X=0.000000\n"


def test_a_silent_client_is_disconnected_after_the_idle_timeout() -> None:
    with HexapodEmulator({**FAST, "controller": {"idle_timeout_s": 0.2}}) as emu:
        with socket.create_connection(emu.address) as silent:
            silent.settimeout(2.0)
            started = time.monotonic()
            assert silent.recv(16) == b""
            assert 0.15 < time.monotonic() - started < 1.5


def test_concurrent_clients_share_one_error_register_when_allowed() -> None:
    with HexapodEmulator(FAST) as emu:  # two clients by default
        with socket.create_connection(emu.address) as one, socket.create_connection(emu.address) as two:
            one.sendall(b"FOO\n")
            assert query(one, b"CSV?\n") == b"2.0\n"
            assert query(two, b"ERR?\n") == b"2\n"
            assert query(one, b"ERR?\n") == b"0\n"


def test_log_records_commands_and_replies(emulator, raw) -> None:
    raw.sendall(b"\x07ERR?\n")
    assert read_bytes(raw, 4) == b"\xb1\n0\n"
    entries = [(entry.command, entry.reply) for entry in emulator.log]
    assert entries == [("#7", "\u00b1\n"), ("ERR?", "0\n")]


def _tcp_wmem_max() -> int:
    try:
        with open("/proc/sys/net/ipv4/tcp_wmem") as f:
            return int(f.read().split()[2])
    except (OSError, IndexError, ValueError):
        return 4 << 20  # Linux's usual default


def test_a_client_that_does_not_read_is_throttled_not_dropped(emulator) -> None:
    with socket.socket() as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 32768)  # no receive-buffer autotuning
        sock.connect(emulator.address)
        reply = query(sock, b"POS?\n")
        # More replies than the emulator's buffer plus the largest send buffer the kernel may grow
        # the emulator's socket to (tcp_wmem max) plus our receive buffer, with margin.
        buffered = OUTGOING_LIMIT + _tcp_wmem_max() + 2 * 32768
        count = int(1.5 * buffered / len(reply)) + 1
        sock.sendall(b"POS?\n" * count)
        time.sleep(0.3)
        assert emulator.command_count < count  # it stopped reading while its replies were unread
        assert read_bytes(sock, count * len(reply), timeout=10.0) == reply * count
        assert query(sock, b"ERR?\n") == b"0\n"
