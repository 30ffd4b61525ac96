"""What a simulated camera in another process pays for the true pose (``sim://N?pose=tcp://...``).

The emulator runs in its own process (``microvis hexapod-sim --pose-port 0``). Compared in the same
run: one ``POSE?`` round trip on loopback against reading the pose of an emulator in the camera's
own process (what ``sim://`` cameras sharing the emulator's process pay), and a full-resolution grab
of microscope 1 from the other process against the same grab in process (the channel's share of a
frame).
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Iterator

import microvis_rs
import pytest
from microvis_rs.io import open_camera
from microvis_rs.simulation.hexapod_emulator import HexapodEmulator
from microvis_rs.simulation.pose_channel import PoseClient


@pytest.fixture(scope="module")
def pose_url() -> Iterator[str]:
    command = [sys.executable, "-m", "microvis_rs.cli", "hexapod-sim", "--port", "0", "--pose-port", "0"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        process.stdout.readline()  # the GCS port
        host, port = process.stdout.readline().rsplit(" ", 1)[1].strip().rsplit(":", 1)
        yield f"tcp://{host}:{port}"
    finally:
        process.terminate()
        process.wait(timeout=10)
        assert process.stdout is not None
        process.stdout.close()


def skip_unless_release(benchmark) -> None:
    if not benchmark.disabled and microvis_rs.BUILD_PROFILE != "release":
        pytest.skip("timing needs a release build (maturin develop --release)")


@pytest.fixture
def pose_reader(request, pose_url) -> Iterator[Callable[[], object]]:
    if request.param == "pose channel, other process":
        with PoseClient(pose_url) as client:
            yield client.sample
    else:
        with HexapodEmulator() as emulator:
            yield emulator.pose_sample


@pytest.mark.parametrize(
    "pose_reader", ["pose channel, other process", "emulator in process (baseline)"], indirect=True
)
@pytest.mark.benchmark(group="true pose for a sim camera")
def test_true_pose(benchmark, pose_reader) -> None:
    skip_unless_release(benchmark)
    sample = benchmark(pose_reader)
    assert len(sample.pose) == 6  # type: ignore[attr-defined]


@pytest.fixture
def camera(request, pose_url) -> Iterator[object]:
    if request.param == "sim://1?pose=tcp://... (other process)":
        with open_camera(f"sim://1?pose={pose_url}") as cam:
            yield cam
    else:
        with HexapodEmulator() as emulator, open_camera("sim://1", pose_source=emulator.pose_sample) as cam:
            yield cam


@pytest.mark.parametrize(
    "camera",
    ["sim://1?pose=tcp://... (other process)", "sim://1, emulator in process (baseline)"],
    indirect=True,
)
@pytest.mark.benchmark(group="full-resolution grab, microscope 1")
def test_grab(benchmark, camera) -> None:
    skip_unless_release(benchmark)
    frame = benchmark(camera.grab, 2.0)  # type: ignore[attr-defined]
    assert frame.image.shape == (2048, 2448)
