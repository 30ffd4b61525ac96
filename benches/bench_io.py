"""I/O benchmarks, each against the baseline a user would write in the same run.

- triple grab (viky through harvesters; sim when the simulator is there): ``grab_all`` vs grabbing the
  three cameras one after the other;
- a relative move's round trip against the GCS emulator: pipython's ``MVR`` (+``ERR?``) through its own
  ``PISocket`` vs our checked ``move_relative`` (validation, soft limits, our gateway; with and without
  the ``VMO?`` coupled-workspace query), without and with waiting on target (pipython:
  ``pitools.waitontarget``).

Run: ``python -m pytest benches/bench_io.py --benchmark-enable --benchmark-only``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from microvis_rs.io import Camera, grab_all, open_camera, open_hexapod


def viky_addresses() -> list[str]:
    genicam = pytest.importorskip("genicam", reason="genicam bundles the viky.cti simulator")
    pytest.importorskip("harvesters")
    cti = os.path.join(os.path.dirname(genicam.__file__), "viky.cti")
    if not os.path.isfile(cti):
        pytest.skip("no viky.cti in this genicam build")
    return [f"genicam://{cti}?serial={s}" for s in "012"]


def sim_addresses() -> list[str]:
    pytest.importorskip("microvis_rs.simulation.cameras", reason="the simulated cameras have not landed yet")
    return ["sim://1", "sim://2", "sim://3"]


@pytest.fixture(scope="module", params=["viky", "sim"])
def three_cameras(request: pytest.FixtureRequest) -> Iterator[tuple[str, list[Camera]]]:
    addresses = viky_addresses() if request.param == "viky" else sim_addresses()
    cameras = [open_camera(a) for a in addresses]
    yield request.param, cameras
    for camera in cameras:
        camera.close()


@pytest.mark.parametrize("how", ["sequential", "grab_all"])
def test_triple_grab_latency(benchmark: Any, three_cameras: tuple[str, list[Camera]], how: str) -> None:
    source, cameras = three_cameras
    benchmark.group = f"io: triple grab ({source})"
    if how == "sequential":
        frames = benchmark(lambda: [c.grab(5.0) for c in cameras])
    else:
        frames = list(benchmark(grab_all, cameras, 5.0))
    assert len(frames) == 3


def emulator_module() -> Any:
    pytest.importorskip("pipython")
    return pytest.importorskip(
        "microvis_rs.simulation.hexapod_emulator", reason="the GCS hexapod emulator has not landed yet"
    )


@pytest.fixture(params=["pipython", "microvis_rs", "microvis_rs-no-vmo"])
def relative_mover(request: pytest.FixtureRequest) -> Iterator[tuple[str, Callable[[float, bool], None]]]:
    module = emulator_module()
    # Referencing is not what is measured: make it quick (pitools.startup references axis by axis).
    emulator = module.HexapodEmulator(module.HexapodConfig.preset("fast", reference_time_s=0.05), seed=0)
    host, port = emulator.start(host="127.0.0.1", port=0)
    try:
        if request.param == "pipython":
            from pipython import pitools
            from pipython.pidevice.gcscommands import GCSCommands
            from pipython.pidevice.gcsmessages import GCSMessages
            from pipython.pidevice.interfaces.pisocket import PISocket

            # PI's own sample layout: one owner of the socket (GCSDevice(gateway=...) would close it
            # twice), and the device's class-wide callback unregistered on exit.
            with PISocket(host, port) as gateway, GCSCommands(GCSMessages(gateway)) as device:
                pitools.startup(device, refmodes="FRF", servostates=True)

                def move(step: float, wait: bool) -> None:
                    device.MVR({"X": step})
                    if wait:
                        pitools.waitontarget(device, "X")

                yield request.param, move
        else:
            check_vmo = request.param == "microvis_rs"  # the coupled-workspace query costs a round trip
            with open_hexapod(f"gcs+tcp://{host}:{port}", check_vmo=check_vmo) as hexapod:

                def move(step: float, wait: bool) -> None:
                    hexapod.move_relative({"X": step}, wait=wait)

                yield request.param, move
    finally:
        emulator.stop()


@pytest.mark.parametrize("wait", [False, True], ids=["no-wait", "wait-on-target"])
def test_relative_move_round_trip(benchmark: Any, relative_mover: tuple[str, Callable], wait: bool) -> None:
    _, move = relative_mover
    benchmark.group = f"io: relative move 1 um ({'wait on target' if wait else 'command only'})"
    sign = [1.0]

    def step() -> None:
        sign[0] = -sign[0]  # alternate +-1 um so the platform stays put
        move(0.001 * sign[0], wait)

    benchmark.pedantic(step, rounds=30 if wait else 200, iterations=1, warmup_rounds=2)
