"""Fixtures shared across test modules."""

from __future__ import annotations

import os
import signal
import socket
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from emulator_fixtures import EMULATOR_TOML, FAST, EmulatorProcess, emulator_process_on
from hypothesis import settings
from microvis_rs.calibration import Calibration
from microvis_rs.experiments.rigs import open_experiment_rig
from microvis_rs.experiments.runner import sweep_plan
from microvis_rs.io.rig import load_rig
from microvis_rs.simulation.hexapod_emulator import HexapodEmulator

# CI replays the same examples on every run, so a failure there always reproduces; local runs keep
# exploring new ones.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev")
settings.load_profile("ci" if os.environ.get("CI") else "dev")


@pytest.fixture
def send_ctrl_c() -> Iterator[Callable[[float], threading.Timer]]:
    """Returns ``start(delay_s)``: SIGINT to the main thread after ``delay_s``, as Ctrl-C would.

    Python's own SIGINT handler is installed for the test: a process started in the background by
    a non-interactive shell (as CI may start us) inherits SIGINT ignored, and then no
    KeyboardInterrupt would ever be raised.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timers: list[threading.Timer] = []

    def start(delay_s: float) -> threading.Timer:
        timer = threading.Timer(delay_s, signal.pthread_kill, (threading.main_thread().ident, signal.SIGINT))
        timer.start()
        timers.append(timer)
        return timer

    yield start
    for timer in timers:
        timer.cancel()
        timer.join()
    signal.signal(signal.SIGINT, previous)


@pytest.fixture
def emulator() -> Iterator[HexapodEmulator]:
    """An in-process emulator with the fast controller (a test file may override it)."""
    with HexapodEmulator(FAST) as emu:
        yield emu


@pytest.fixture
def raw(emulator: HexapodEmulator) -> Iterator[socket.socket]:
    """A raw TCP connection to ``emulator``'s GCS port."""
    with socket.create_connection(emulator.address) as sock:
        yield sock


@pytest.fixture(scope="module")
def emulator_process(tmp_path_factory: pytest.TempPathFactory) -> Iterator[EmulatorProcess]:
    """``microvis hexapod-sim`` in its own process with its true-pose channel (``EMULATOR_TOML``),
    shared by the tests of a module."""
    config = tmp_path_factory.mktemp("sim") / "emulator.toml"
    config.write_text(EMULATOR_TOML)
    with emulator_process_on(config) as process:
        yield process


@pytest.fixture(scope="session")
def rendered_calibration(tmp_path_factory: pytest.TempPathFactory) -> tuple[Calibration, Path]:
    """The quick clear-plane calibration of the in-process rendered rig (the sphere's pixels, 3 x 3
    points x 7 depths), measured once on that rig's virtual clock and saved as the file a lab passes
    to ``--calibration``. The continuous PBVC tests run on the wall clock, where the calibration's
    63 moves at the realistic hexapod profile would take 80-120 s each time; the microscopes and the
    scene are the same."""
    rig = open_experiment_rig(load_rig(None), "rendered", seed=4)
    try:
        calibration = rig.calibrate(sweep_plan(quick=True))
    finally:
        rig.close()
    path = tmp_path_factory.mktemp("calibration") / "calibration.json"
    calibration.save(path)
    return calibration, path
