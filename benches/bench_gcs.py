"""``MOV`` + ``ERR?`` round trip on loopback (goal <= 1 ms through pipython).

The emulator runs in its own process, as a controller would, so the client and the server do not
share a GIL. Baselines in the same run: a raw-socket client sending the same bytes (server and
kernel cost without pipython), pipython against its own ``ReplyServer`` mock (pipython's cost with
a trivial server), and pipython against an emulator thread in the client's process (what
in-process tests pay).
"""

from __future__ import annotations

import itertools
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator

import microvis_rs
import pytest
from microvis_rs.simulation.gcs_client import connect
from microvis_rs.simulation.hexapod_emulator import HexapodEmulator
from pipython import pitools
from pipython.pitools.replyserver import ReplyServer

GOAL_S = 1e-3
CONFIG = (  # the protocol's cost only: the fast preset has no command latency
    'preset = "fast"\n[controller]\nreference_time_s = 0.0\nmax_clients = 2\n'
    "[motion]\nvelocity_mm_s = 100.0\nmax_velocity_mm_s = 100.0\n"
)
TARGETS = ("0", "0.001")  # alternate between two reachable targets


@pytest.fixture(scope="module")
def emulator_process(tmp_path_factory) -> Iterator[tuple[str, int]]:
    path = tmp_path_factory.mktemp("gcs") / "bench.toml"
    path.write_text(CONFIG)
    command = [sys.executable, "-m", "microvis_rs.cli", "hexapod-sim", "--port", "0", "--config", str(path)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        host, port = process.stdout.readline().rsplit(" ", 1)[1].strip().rsplit(":", 1)
        yield host, int(port)
    finally:
        process.terminate()
        process.wait(timeout=10)
        process.stdout.close()


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.fixture
def round_trip(request, emulator_process) -> Iterator[Callable[[], None]]:
    targets = itertools.cycle(TARGETS)
    kind = request.param
    if kind == "raw-socket->emulator":
        with socket.create_connection(emulator_process) as sock:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with connect(*emulator_process) as dev:
                pitools.startup(dev, servostates=True, refmodes="FRF", polldelay=0.005)

            def raw() -> None:
                sock.sendall(f"MOV X {next(targets)}\n".encode())
                sock.sendall(b"ERR?\n")
                reply = sock.recv(64)
                if reply != b"0\n":
                    raise AssertionError(reply)

            yield raw
        return
    if kind == "pipython->replyserver":
        port = free_port()
        with ReplyServer("127.0.0.1", port) as server:
            for query, answer in (("CSV?\n", "2.0\n"), ("ERR?\n", "0\n")):
                server.append(query, answer)
            for target in TARGETS:
                server.append(f"MOV X {target}\n", "")
            with connect("127.0.0.1", port) as dev:
                yield lambda: dev.MOV("X", float(next(targets)))
        return
    if kind == "pipython->emulator-thread":
        with (
            HexapodEmulator({"preset": "fast"}) as emu,
            connect(*emu.address) as dev,
        ):
            pitools.startup(dev, servostates=True, refmodes="FRF", polldelay=0.005)
            yield lambda: dev.MOV("X", float(next(targets)))
        return
    with connect(*emulator_process) as dev:
        pitools.startup(dev, servostates=True, refmodes="FRF", polldelay=0.005)
        yield lambda: dev.MOV("X", float(next(targets)))


@pytest.mark.parametrize(
    "round_trip",
    ["pipython->emulator", "raw-socket->emulator", "pipython->replyserver", "pipython->emulator-thread"],
    indirect=True,
)
@pytest.mark.benchmark(group="gcs MOV+ERR? round trip")
def test_mov_err_round_trip(benchmark, round_trip, request) -> None:
    benchmark(round_trip)
    if benchmark.disabled or request.node.callspec.id != "pipython->emulator":
        return
    if microvis_rs.BUILD_PROFILE != "release":
        pytest.skip("timing goal is checked on release builds only")
    assert benchmark.stats.stats.median <= GOAL_S
