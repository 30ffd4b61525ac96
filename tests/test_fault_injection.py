"""Fault injection on the separate-process rig: ``microvis hexapod-sim`` in one process, ``microvis
servo --rig FILE`` in another, a logging TCP proxy between them (pipython reads the error 10 that
``HLT`` sets itself, so a halt is seen on the wire, not in the servo's output). kill -9, SIGSTOP and
SIGINT hit the emulator or the servo at a seeded random moment after the first move; then: the exit
code, the hexapod halted (``HLT`` on the wire, or the platform found at rest), every log complete and
parseable up to the fault, and ``microvis report`` rebuilding the report."""

from __future__ import annotations

import json
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from emulator_fixtures import listening_address, run_hexapod_sim
from microvis_rs.experiments.rundir import read_run
from microvis_rs.servo import read_history
from microvis_rs.simulation.gcs_client import connect

EMULATOR_TOML = """
[controller]
reference_time_s = 0.0
max_clients = 2  # the servo and the test's own check
[motion]
velocity_mm_s = 5.0
max_velocity_mm_s = 5.0
[scene]
width = 1224
height = 1024
noise = false
rim_irregularity_mm = 0.0
"""
RIG = """
[hexapod]
address = "gcs+tcp://127.0.0.1:{gcs}?timeout_ms=500"
[cameras.m1]
address = "sim://1?pose=tcp://127.0.0.1:{pose}&timeout_ms=500"
[cameras.m2]
address = "sim://2?pose=tcp://127.0.0.1:{pose}&timeout_ms=500"
[cameras.m3]
address = "sim://3?pose=tcp://127.0.0.1:{pose}&timeout_ms=500"
[target]
diameter_mm = 1.0
length_mm = 3.0
[safety]
max_step_mm = 1.0
max_step_deg = 0.5
frame_timeout_s = 2.0
[safety.workspace]
X = [-10.0, 10.0]
Y = [-10.0, 10.0]
Z = [-5.0, 5.0]
U = [-3.0, 3.0]
V = [-3.0, 3.0]
W = [-3.0, 3.0]
"""
SEED = 19


class LoggingProxy:
    """Forwards TCP connections to ``upstream`` and logs what the clients send, with the time."""

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self.sent: list[tuple[float, bytes]] = []
        self._lock = threading.Lock()
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self._sockets: list[socket.socket] = [self._listener]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            try:
                server = socket.create_connection(self.upstream, timeout=2.0)
                server.settimeout(None)
            except OSError:
                client.close()
                continue
            self._sockets += [client, server]
            threading.Thread(target=self._pump, args=(client, server, True), daemon=True).start()
            threading.Thread(target=self._pump, args=(server, client, False), daemon=True).start()

    def _pump(self, source: socket.socket, sink: socket.socket, logged: bool) -> None:
        try:
            while data := source.recv(65536):
                if logged:
                    with self._lock:
                        self.sent.append((time.monotonic(), data))
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for end in (source, sink):
                try:
                    end.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def commands(self, since: float = 0.0) -> list[str]:
        with self._lock:
            stream = b"".join(data for t, data in self.sent if t >= since)
        return stream.decode("cp1252").replace("\x18", "#24\n").splitlines()

    def first(self, prefix: str) -> float | None:
        with self._lock:
            return next((t for t, data in self.sent if prefix.encode() in data), None)

    def close(self) -> None:
        for sock in self._sockets:
            sock.close()


def microvis(*args: str) -> subprocess.Popen[str]:
    command = [sys.executable, "-m", "microvis_rs.cli", *args]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


class Rig:
    def __init__(self, tmp_path: Path) -> None:
        config = tmp_path / "emulator.toml"
        config.write_text(EMULATOR_TOML)
        self.emulator = run_hexapod_sim("--port", "0", "--pose-port", "0", "--config", str(config))
        assert self.emulator.stdout is not None
        self.gcs = listening_address(self.emulator.stdout.readline())
        pose = listening_address(self.emulator.stdout.readline())
        self.proxy = LoggingProxy(self.gcs)
        self.rig_file = tmp_path / "rig.toml"
        self.rig_file.write_text(RIG.format(gcs=self.proxy.port, pose=pose[1]))
        self.out = tmp_path / "run"
        self.servo: subprocess.Popen[str] | None = None

    def start_servo(self) -> subprocess.Popen[str]:
        self.servo = microvis(
            *("servo", "--experiment", "ibvc-3dof", "--quick"),
            *("--rig", str(self.rig_file), "--out", str(self.out)),
        )
        return self.servo

    def wait_for_moves(self, count: int, timeout_s: float = 60.0) -> None:
        """Until ``count`` moves went over the wire (the first opens the exploration's step log)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            assert self.servo is not None and self.servo.poll() is None, self.servo_output()
            if sum(c.startswith("MOV ") for c in self.proxy.commands()) >= count:
                return
            time.sleep(0.01)
        raise AssertionError(f"the servo did not make {count} moves")

    def servo_output(self) -> str:
        if self.servo is None or self.servo.poll() is None:
            return ""
        return self.servo.communicate()[1]

    def at_rest(self) -> bool:
        """Asked by a second client: no axis moving (``#5``), whatever the servo left behind."""
        with connect(*self.gcs, timeout_ms=2000) as device:
            deadline = time.monotonic() + 5.0
            while any(device.IsMoving().values()):
                if time.monotonic() > deadline:
                    return False
                time.sleep(0.05)
            return True

    def close(self) -> None:
        for process in (self.servo, self.emulator):
            if process is not None:
                if process.poll() is None:
                    process.send_signal(signal.SIGCONT)
                    process.kill()
                process.communicate()
        self.proxy.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    rig = Rig(tmp_path)
    yield rig
    rig.close()


def check_logs(out: Path, *, all_ended: bool) -> None:
    """Every step log parses; each has its end record, or (a killed servo) only the last one lacks it."""
    logs = sorted((out / "logs").glob("*.jsonl"), key=lambda p: p.stat().st_mtime)
    assert logs, "no step log was written before the fault"
    for path in logs:
        history = read_history(path)
        if all_ended or path != logs[-1]:
            assert history.end is not None, f"{path.name} has no end record"
    for line in (out / "results.jsonl").read_text().splitlines():
        json.loads(line)


def check_report(out: Path) -> None:
    report = microvis("report", str(out), "--no-figures")
    _, err = report.communicate(timeout=60)
    assert report.returncode in (0, 1), err
    assert (out / "report.md").is_file() and json.loads((out / "summary.json").read_text())


# (process, signal): the servo's exit code, or None when the servo itself is killed.
FAULTS = [
    ("emulator", signal.SIGKILL),
    ("emulator", signal.SIGSTOP),
    ("emulator", signal.SIGINT),
    ("servo", signal.SIGKILL),
    ("servo", signal.SIGSTOP),
    ("servo", signal.SIGINT),
]


@pytest.mark.parametrize(("target", "sig"), FAULTS, ids=[f"{t}-{s.name}" for t, s in FAULTS])
def test_fault_injection(rig: Rig, target: str, sig: signal.Signals) -> None:
    # A seeded random moment: after the k-th move (teach, exploration or servo), plus up to 0.2 s.
    chance = random.Random(f"{SEED}-{target}-{sig.name}")
    moves, delay = chance.randint(3, 12), chance.uniform(0.0, 0.2)
    servo = rig.start_servo()
    rig.wait_for_moves(moves)
    time.sleep(delay)
    struck = time.monotonic()
    victim = rig.emulator if target == "emulator" else servo
    victim.send_signal(sig)
    if target == "servo" and sig == signal.SIGSTOP:
        time.sleep(1.0)  # hung: the operator kills it
        servo.kill()
    _, err = servo.communicate(timeout=60)
    if target == "emulator":
        # A lost controller (and its pose channel) ends the run at once with the reason.
        assert servo.returncode == 3, err
        info = read_run(rig.out)
        assert info["error"]["type"] in ("ConnectionLostError", "CameraError"), info["status"]
        assert info["status"].startswith(f"error: {info['error']['type']}: ")
        assert "127.0.0.1" in info["error"]["message"]  # names the device
        assert "Traceback" not in err
        if sig == signal.SIGSTOP:  # frozen, not dead: once it runs again the platform is at rest
            rig.emulator.send_signal(signal.SIGCONT)
            assert rig.at_rest()
        check_logs(rig.out, all_ended=True)
    elif sig == signal.SIGINT:
        assert servo.returncode == 130, err
        assert read_run(rig.out)["status"] == "interrupted"
        assert "HLT" in rig.proxy.commands(since=struck), rig.proxy.commands(since=struck)[-10:]
        assert rig.at_rest()
        check_logs(rig.out, all_ended=True)
    else:  # the servo killed: nothing can send HLT; the controller ends its bounded step and rests
        assert servo.returncode == -signal.SIGKILL
        assert rig.at_rest()
        check_logs(rig.out, all_ended=False)
    check_report(rig.out)
