"""I/O benchmarks, each against the baseline a user would write in the same run.

- triple grab (viky through harvesters; sim when the simulator is there): ``grab_all`` vs grabbing the
  three cameras one after the other;
- a relative move's round trip against the GCS emulator: pipython's ``MVR`` (+``ERR?``) through its own
  ``PISocket`` vs our checked ``move_relative`` (validation, soft limits, our gateway; with and without
  the ``VMO?`` coupled-workspace query), without and with waiting on target (pipython:
  ``pitools.waitontarget``, with its default 0.1 s poll and with our 1 ms);
- CPU time burnt while waiting for three delayed replies (an emulator in its own process delaying
  every reply): pipython's ``PISocket`` against our select-based ``SocketGateway``, both under
  pipython's ``GCSCommands``.

Run: ``python -m pytest benches/bench_io.py --benchmark-enable --benchmark-only``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from microvis_rs.io import Camera, grab_all, open_camera, open_hexapod
from microvis_rs.io.gateways import SocketGateway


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


OUR_POLL_S = 0.001  # Hexapod's first ONT? poll interval (it backs off from there)


@pytest.fixture
def relative_mover(request: pytest.FixtureRequest) -> Iterator[Callable[[float, str], None]]:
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

                def move(step: float, wait: str) -> None:
                    device.MVR({"X": step})
                    if wait == "wait-on-target":
                        pitools.waitontarget(device, "X")  # its default poll, 0.1 s
                    elif wait == "wait-on-target-1ms-poll":
                        pitools.waitontarget(device, "X", polldelay=OUR_POLL_S)

                yield move
        else:
            check_vmo = request.param == "microvis_rs"  # the coupled-workspace query costs a round trip
            with open_hexapod(f"gcs+tcp://{host}:{port}", check_vmo=check_vmo, poll_s=OUR_POLL_S) as hexapod:

                def move(step: float, wait: str) -> None:
                    hexapod.move_relative({"X": step}, wait=wait != "no-wait")

                yield move
    finally:
        emulator.stop()


MOVES = [
    (client, wait)
    for wait in ("no-wait", "wait-on-target")
    for client in ("pipython", "microvis_rs", "microvis_rs-no-vmo")
]
MOVES.insert(MOVES.index(("pipython", "wait-on-target")) + 1, ("pipython", "wait-on-target-1ms-poll"))


@pytest.mark.parametrize(("relative_mover", "wait"), MOVES, indirect=["relative_mover"])
def test_relative_move_round_trip(
    benchmark: Any, relative_mover: Callable[[float, str], None], wait: str
) -> None:
    move = relative_mover
    benchmark.group = f"io: relative move 1 um ({'command only' if wait == 'no-wait' else 'wait on target'})"
    sign = [1.0]

    def step() -> None:
        sign[0] = -sign[0]  # alternate +-1 um so the platform stays put
        move(0.001 * sign[0], wait)

    benchmark.pedantic(step, rounds=200 if wait == "no-wait" else 30, iterations=1, warmup_rounds=2)


REPLIES = 3
OUR_CPU_SHARE = 0.05  # at most this fraction of the wait (asserted with --benchmark-enable)


@pytest.fixture(scope="module")
def delayed_replies(
    request: pytest.FixtureRequest, tmp_path_factory: Any
) -> Iterator[tuple[str, int, float]]:
    """An emulator in its own process (so its CPU is not the client's) delaying every reply."""
    enabled = request.config.getoption("benchmark_enable") or not request.config.getoption(
        "benchmark_disable"
    )
    delay_s = 0.6 if enabled else 0.05
    path = tmp_path_factory.mktemp("io") / "delayed.toml"
    path.write_text(f"[faults]\nreply_delay_ms = {delay_s * 1000:g}\n")
    command = [sys.executable, "-m", "microvis_rs.cli", "hexapod-sim", "--port", "0", "--config", str(path)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        host, port = process.stdout.readline().rsplit(" ", 1)[1].strip().rsplit(":", 1)
        yield host, int(port), delay_s
    finally:
        process.terminate()
        process.wait(timeout=10)
        assert process.stdout is not None
        process.stdout.close()


@pytest.mark.parametrize("gateway", ["pipython-PISocket", "microvis-SocketGateway"])
def test_cpu_while_waiting(benchmark: Any, delayed_replies: tuple[str, int, float], gateway: str) -> None:
    from pipython.pidevice.gcscommands import GCSCommands
    from pipython.pidevice.gcsmessages import GCSMessages
    from pipython.pidevice.interfaces.pisocket import PISocket

    host, port, delay_s = delayed_replies
    benchmark.group = f"io: {REPLIES} replies delayed {delay_s:g} s each"
    link = PISocket(host, port) if gateway == "pipython-PISocket" else SocketGateway(host, port)
    with link, GCSCommands(GCSMessages(link)) as device:
        device.errcheck = False  # one delayed reply per query, no ERR? after it

        def wait_for_replies() -> tuple[float, float]:
            wall, cpu = time.perf_counter(), time.process_time()
            for _ in range(REPLIES):
                device.qPOS("X")
            return time.perf_counter() - wall, time.process_time() - cpu

        wall, cpu = benchmark.pedantic(wait_for_replies, rounds=1, iterations=1)
    benchmark.extra_info.update(wall_s=wall, cpu_s=cpu)
    print(f"\n{gateway}: {cpu:.3f} s CPU over {wall:.2f} s waiting for {REPLIES} delayed replies")
    assert wall >= REPLIES * delay_s
    if not benchmark.disabled and gateway == "microvis-SocketGateway":
        assert cpu <= OUR_CPU_SHARE * wall, f"our gateway burnt {cpu:.3f} s CPU in {wall:.2f} s"
