"""Helpers of the tests that drive the hexapod emulator (its fixtures are in conftest.py): the fast
controller, raw-socket GCS exchanges, a hand-driven clock and ``microvis hexapod-sim`` processes."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

# The emulator tests' controller: referenced at once, fast motion, no latency.
FAST = {"preset": "fast"}

# The separate-process rig of the tests: ``microvis hexapod-sim`` with its true-pose channel. A
# smaller sensor renders faster; seeing it in the frames proves the cameras took the emulator's scene.
EMULATOR_TOML = """
preset = "fast"  # quick settling: the poses at rest compare to 1e-12
[controller]
reference_time_s = 0.0
max_clients = 2  # the tests' pipython device and the rig's hexapod at once
[motion]
velocity_mm_s = 20.0
max_velocity_mm_s = 20.0
[scene]
width = 1224
height = 1024
noise = false
rim_irregularity_mm = 0.0
"""


# --- raw sockets against the emulator ---


def read_reply(sock: socket.socket, timeout: float = 2.0) -> bytes:
    """One reply by pipython's completeness rule: ends in LF not preceded by a space."""
    sock.settimeout(timeout)
    buffer = b""
    while not (len(buffer) >= 2 and buffer.endswith(b"\n") and buffer[-2:-1] != b" "):
        chunk = sock.recv(4096)
        if not chunk:
            raise ConnectionError(f"closed after {buffer!r}")
        buffer += chunk
    return buffer


def read_bytes(sock: socket.socket, count: int, timeout: float = 2.0) -> bytes:
    sock.settimeout(timeout)
    buffer = b""
    while len(buffer) < count:
        chunk = sock.recv(count - len(buffer))
        if not chunk:
            raise ConnectionError(f"closed after {buffer!r}")
        buffer += chunk
    return buffer


def assert_silent(sock: socket.socket, seconds: float = 0.15) -> None:
    sock.settimeout(seconds)
    with pytest.raises(TimeoutError):
        data = sock.recv(4096)
        pytest.fail(f"expected no reply, got {data!r}")


def query(sock: socket.socket, text: bytes) -> bytes:
    sock.sendall(text)
    return read_reply(sock)


def reference(sock: socket.socket) -> None:
    sock.sendall(b"FRF\nSVO X 1\n")
    assert query(sock, b"ERR?\n") == b"0\n"


# --- the motion model with a hand-driven clock ---


class ManualClock:
    """A RigClock the test moves by hand (``clock.t += dt``); sleeping advances it."""

    virtual = True

    def __init__(self) -> None:
        self.t = 100.0

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)

    def sleep_until(self, deadline: float) -> None:
        self.t = max(self.t, deadline)


# --- ``microvis hexapod-sim`` in its own process ---


class EmulatorProcess:
    def __init__(self, process: subprocess.Popen[str], gcs: tuple[str, int], pose: tuple[str, int]) -> None:
        self.process, self.gcs, self.pose = process, gcs, pose

    @property
    def pose_url(self) -> str:
        return f"tcp://{self.pose[0]}:{self.pose[1]}"


def listening_address(line: str) -> tuple[str, int]:
    host, port = line.rsplit(" ", 1)[1].strip().rsplit(":", 1)
    return host, int(port)


def run_hexapod_sim(*args: str) -> subprocess.Popen[str]:
    command = [sys.executable, "-m", "microvis_rs.cli", "hexapod-sim", *args]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@contextmanager
def emulator_process_on(config: Path) -> Iterator[EmulatorProcess]:
    """``microvis hexapod-sim`` on free GCS and pose ports with ``config``; it must stop cleanly
    (SIGTERM, exit code 0) at the end."""
    process = run_hexapod_sim("--port", "0", "--pose-port", "0", "--config", str(config))
    try:
        assert process.stdout is not None
        gcs_line, pose_line = process.stdout.readline(), process.stdout.readline()
        assert "listening on" in gcs_line and pose_line.startswith("true-pose channel listening on")
        yield EmulatorProcess(process, listening_address(gcs_line), listening_address(pose_line))
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=5) == 0
    finally:
        process.kill()
        process.communicate()
