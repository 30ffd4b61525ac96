"""Simulated cameras in another process than the hexapod emulator: ``microvis hexapod-sim
--pose-port`` publishes the true pose, ``sim://N?pose=tcp://HOST:PORT`` renders from it."""

from __future__ import annotations

import math
import socket
import threading
import time
import tomllib
from collections.abc import Iterator
from dataclasses import replace
from importlib import resources

import microvis_rs
import numpy as np
import pytest
from emulator_fixtures import EMULATOR_TOML, EmulatorProcess, run_hexapod_sim
from microvis_rs.errors import CameraError, CameraNotFoundError
from microvis_rs.io import grab_all, open_camera, open_hexapod, parse_rig
from microvis_rs.simulation.cameras import EXPOSURE_SAMPLES, SimCamera
from microvis_rs.simulation.gcs_client import connect
from microvis_rs.simulation.hexapod_emulator import HexapodConfig, HexapodEmulator
from microvis_rs.simulation.pose_channel import PoseClient, PoseServer
from microvis_rs.simulation.scene import Scene, parse_scene_table
from microvis_rs.vocabulary import pose_dict
from pipython import pitools
from servo_fixtures import assert_halted_by_the_watchdog

# The scene of emulator_fixtures.EMULATOR_TOML (a smaller sensor renders faster; seeing it in the
# frames proves the cameras took the emulator's scene).
SCENE = {"width": 1224, "height": 1024, "noise": False, "rim_irregularity_mm": 0.0}
REPEATABILITY = HexapodConfig().repeatability
POLL = {"polldelay": 0.005}
CENTRE_PX = 0.05


@pytest.fixture(scope="module")
def device(emulator_process: EmulatorProcess) -> Iterator[object]:
    with connect(*emulator_process.gcs) as dev:
        pitools.startup(dev, servostates=True, refmodes="FRF", **POLL)
        yield dev


def move(dev: object, target: dict[str, float]) -> np.ndarray:
    dev.MOV(target)  # type: ignore[attr-defined]
    pitools.waitontarget(dev, **POLL)
    answer = dev.qPOS()  # type: ignore[attr-defined]
    return np.array([answer[a] for a in "XYZUVW"])


def end_face_centre_error(scene: Scene, image: np.ndarray, pose: object) -> float:
    truth = scene.ground_truth(pose)["ellipse1"]
    fit = microvis_rs.fit_ellipse(image)
    return float(np.hypot(fit.xc - truth[0], fit.yc - truth[1]))


def test_a_camera_in_another_process_renders_the_true_pose(emulator_process, device) -> None:
    scene, _ = parse_scene_table(SCENE)
    with open_camera(f"sim://1?pose={emulator_process.pose_url}") as camera:
        encoder = move(device, {"X": 0.1, "Z": -0.05})
        before = time.monotonic()
        frame = camera.grab(2.0)
        after = time.monotonic()
    assert frame.image.shape == (1024, 1224)  # the emulator's [scene], not the default sensor
    assert before <= frame.meta["pose_time"] <= frame.timestamp <= after  # one machine, one clock
    pose = frame.meta["pose"]
    # The true pose: POS? plus the repeatability error the controller cannot see.
    assert np.all(np.abs(pose - encoder) <= np.array(REPEATABILITY) + 1e-9)
    assert not np.allclose(pose, encoder, rtol=0, atol=1e-9)
    assert end_face_centre_error(scene, frame.image, pose) < CENTRE_PX
    moved = scene.ground_truth(pose)["ellipse1"][:2] - scene.ground_truth(np.zeros(6))["ellipse1"][:2]
    assert np.hypot(*moved) > 30  # 0.1 mm at ~320 px/mm: the target really moved in the image


def test_a_camera_in_another_process_samples_the_pose_at_its_exposure_instants(
    emulator_process, device
) -> None:
    """During a motion, the frame's poses are the emulator's at the exposure's instants, not when
    the camera's thread got to ask (it asked 'POSE?' without a time before)."""
    move(device, {"X": 0.0, "Z": 0.0})
    with (
        open_camera(f"sim://1?pose={emulator_process.pose_url}") as camera,
        PoseClient(emulator_process.pose_url) as channel,
    ):
        device.MOV({"X": 2.0})  # type: ignore[attr-defined]  # >= 100 ms at 20 mm/s: > a frame period
        frame = camera.grab(2.0)
        start, end = frame.meta["exposure_start"], frame.meta["exposure_end"]
        instants = np.linspace(start, end, EXPOSURE_SAMPLES)
        seen = np.array([channel.sample(t).pose for t in instants])
        pitools.waitontarget(device, **POLL)
    move(device, {"X": 0.0})
    assert frame.meta["pose_time"] == start
    assert seen[-1][0] > seen[0][0], "the platform moved during the exposure"
    # The rendered pose: the mean over the motion blur's sub-frames, interpolated between the
    # samples (SimCamera), or the samples' mean for a still frame.
    count = frame.meta["subframes"]
    at = start + (np.arange(count) + 0.5) / count * (end - start)
    rendered = (
        [np.interp(at, instants, seen[:, j]).mean() for j in range(6)] if count > 1 else seen.mean(axis=0)
    )
    np.testing.assert_allclose(frame.meta["pose"], rendered, rtol=0, atol=1e-12)


def test_a_push_reaches_the_other_process_but_not_pos(emulator_process, device) -> None:
    scene, _ = parse_scene_table(SCENE)
    encoder = move(device, {"X": 0.0, "Z": 0.0})
    with (
        open_camera(f"sim://1?pose={emulator_process.pose_url}") as camera,
        PoseClient(emulator_process.pose_url) as hand,
    ):
        rest = camera.grab(2.0).meta["pose"]
        assert hand.push([0.05, 0, 0.02, 0, 0, 0]) == pytest.approx([0.05, 0, 0.02, 0, 0, 0])
        try:
            frame = camera.grab(2.0)
            answer = device.qPOS()
        finally:
            hand.push([-0.05, 0, -0.02, 0, 0, 0])
    assert frame.meta["pose"] - rest == pytest.approx([0.05, 0, 0.02, 0, 0, 0], abs=1e-12)
    assert [answer[a] for a in "XYZUVW"] == pytest.approx(encoder, abs=1e-12)  # the controller cannot tell
    assert end_face_centre_error(scene, frame.image, frame.meta["pose"]) < CENTRE_PX


def shipped_rig_on(emulator_process: EmulatorProcess) -> object:
    """``rigs/sim-processes.toml`` with its fixed ports replaced by the test emulator's."""
    text = resources.files("microvis_rs").joinpath("rigs/sim-processes.toml").read_text(encoding="utf-8")
    text = text.replace("127.0.0.1:50000", "{}:{}".format(*emulator_process.gcs))
    text = text.replace("tcp://127.0.0.1:50001", emulator_process.pose_url)
    return parse_rig(tomllib.loads(text), "sim-processes.toml (test ports)")


def test_the_shipped_separate_process_rig_works_end_to_end(emulator_process, device) -> None:
    rig = shipped_rig_on(emulator_process)
    with rig.open_hexapod() as hexapod:  # type: ignore[attr-defined]
        cameras = rig.open_cameras()  # type: ignore[attr-defined]
        try:
            with hexapod.watch(list(cameras.values()), rig.frame_timeout_s):  # type: ignore[attr-defined]
                hexapod.move_absolute({"X": 0.0, "Y": 0.0, "Z": 0.0})
                hexapod.move_relative({"X": 0.1, "Y": -0.05})
                frames = grab_all(list(cameras.values()), timeout_s=2.0)
                position = hexapod.position()
            assert hexapod.faulted is None
        finally:
            for camera in cameras.values():
                camera.close()
    encoder = np.array([position[a] for a in "XYZUVW"])
    for frame in frames:
        assert frame.image.shape == (1024, 1224)
        assert np.all(np.abs(frame.meta["pose"] - encoder) <= np.array(REPEATABILITY) + 1e-9)
    assert frames.spread_s < 1.0


# --- bad input and failures ---


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_no_pose_server_is_camera_not_found_naming_the_address() -> None:
    address = f"sim://2?pose=tcp://127.0.0.1:{free_port()}"
    with pytest.raises(CameraNotFoundError, match=r"sim://2\?pose=tcp://127\.0\.0\.1:\d+: no pose server"):
        open_camera(address)


@pytest.mark.parametrize(
    ("address", "match"),
    [
        ("sim://1?pose=udp://127.0.0.1:5", "expected tcp://HOST:PORT"),
        ("sim://1?pose=tcp://127.0.0.1", "expected tcp://HOST:PORT"),
        ("sim://1?pose=tcp://127.0.0.1:port", "expected tcp://HOST:PORT"),
        ("sim://1?timeout_ms=100", "timeout_ms needs a pose"),
        ("sim://1?pose=tcp://127.0.0.1:9&timeout_ms=0", "timeout_ms"),
        ("sim://1?colour=1", "unknown option 'colour'"),
    ],
)
def test_bad_sim_addresses_are_value_errors(address, match) -> None:
    with pytest.raises(ValueError, match=match):
        open_camera(address)


def test_scene_and_pose_source_cannot_override_the_channel() -> None:
    with pytest.raises(ValueError, match="scene comes from the emulator's pose channel"):
        open_camera(f"sim://1?pose=tcp://127.0.0.1:{free_port()}", scene=object())


class SilentServer:
    """Accepts connections and answers only ``answers`` (in order), then stays silent."""

    def __init__(self, answers: list[bytes]) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.answers, self.connections = answers, list[socket.socket]()
        threading.Thread(target=self._serve, daemon=True).start()

    @property
    def url(self) -> str:
        return f"tcp://127.0.0.1:{self.listener.getsockname()[1]}"

    def _serve(self) -> None:
        try:
            sock, _ = self.listener.accept()
        except OSError:
            return
        self.connections.append(sock)
        for answer in self.answers:
            sock.recv(4096)
            sock.sendall(answer)

    def close(self) -> None:
        self.listener.close()
        for sock in self.connections:
            sock.close()


def test_a_pose_server_that_does_not_answer_times_out_at_open() -> None:
    server = SilentServer([])
    try:
        match = r"sim://3\?pose=.*: pose server .*no reply to SCENE\? within 0\.2 s"
        with pytest.raises(CameraError, match=match):
            open_camera(f"sim://3?pose={server.url}&timeout_ms=200")
    finally:
        server.close()


def test_a_pose_timeout_during_a_run_is_a_camera_error() -> None:
    server = SilentServer([b'SCENE {"width": 64, "height": 64}\n'])
    try:
        with open_camera(f"sim://1?pose={server.url}&timeout_ms=200") as camera:
            with pytest.raises(CameraError, match=r"sim://1\?pose=.*no reply to POSE\? within 0\.2 s"):
                camera.grab(2.0)
    finally:
        server.close()


def test_a_wrong_reply_is_a_camera_error() -> None:
    server = SilentServer([b"GCS 2.0\n"])
    try:
        with pytest.raises(CameraError, match=r"SCENE\? was answered 'GCS 2\.0'"):
            open_camera(f"sim://1?pose={server.url}")
    finally:
        server.close()


def test_a_lost_pose_channel_fails_the_grab_and_the_watchdog_halts() -> None:
    config = HexapodConfig(reference_time_s=0.0, scene={"width": 320, "height": 256, "noise": False})
    with open_hexapod("sim://", emulator_config=config) as hexapod:
        server = PoseServer(hexapod.emulator)
        host, port = server.start()
        camera = open_camera(f"sim://2?pose=tcp://{host}:{port}")
        try:
            with hexapod.watch([camera], 0.3):
                deadline = time.monotonic() + 0.5
                while time.monotonic() < deadline:  # a servo loop: frames keep the watchdog fed
                    camera.grab(1.0)
                assert hexapod.faulted is None
                server.stop()
                with pytest.raises(CameraError, match=r"sim://2\?pose=.*connection lost"):
                    camera.grab(1.0)
                deadline = time.monotonic() + 2.0
                while hexapod.faulted is None and time.monotonic() < deadline:
                    time.sleep(0.02)
            assert hexapod.faulted is not None and "no frame from sim://2?pose=" in hexapod.faulted
        finally:
            camera.close()
            server.stop()


# --- the channel on the wire ---


@pytest.fixture
def channel() -> Iterator[tuple[HexapodEmulator, socket.socket]]:
    emulator = HexapodEmulator({"scene": {"target": "sphere", "seed": 4}})
    with emulator, PoseServer(emulator) as server:
        assert server.address is not None
        with socket.create_connection(server.address, timeout=2.0) as sock:
            yield emulator, sock


def read_lines(sock: socket.socket, count: int) -> list[bytes]:
    buffer = b""
    while buffer.count(b"\n") < count:
        chunk = sock.recv(4096)
        if not chunk:
            break
        buffer += chunk
    return buffer.split(b"\n")[:-1]


def test_pose_replies_carry_time_true_pose_and_pivot(channel) -> None:
    emulator, sock = channel
    emulator.push([0.001, 0, 0, 0, 0, 0.5])
    before = time.monotonic()
    sock.sendall(b"POSE?\n")
    words = read_lines(sock, 1)[0].split()
    assert words[0] == b"POSE" and len(words) == 11
    values = [float(w) for w in words[1:]]
    assert before <= values[0] <= time.monotonic()
    assert values[1:7] == [0.001, 0, 0, 0, 0, 0.5] and values[7:] == [0, 0, 0]


def test_a_pose_at_an_instant_is_the_emulators_pose_then(channel) -> None:
    emulator, sock = channel
    before = time.monotonic()
    time.sleep(0.01)
    emulator.push([0.001, 0, 0, 0, 0, 0])
    sock.sendall(f"POSE? {before!r}\nPOSE? {time.monotonic() + 5.0!r}\n".encode())
    past, future = ([float(w) for w in line.split()[1:]] for line in read_lines(sock, 2))
    assert past[:7] == [before, 0, 0, 0, 0, 0, 0], "before the push"
    assert past[1:7] == list(emulator.pose_sample(before).pose)
    assert future[1:7] == [0.001, 0, 0, 0, 0, 0]
    assert before < future[0] <= time.monotonic(), "a later instant reads now"


@pytest.mark.parametrize(
    "request_line, match",
    [
        (b"POSE? nan", b"ERR POSE?: the time 'nan' is not a finite decimal number"),
        (b"POSE? soon", b"ERR POSE?: the time 'soon' is not a finite decimal number"),
        (b"POSE? 1 2", b"ERR POSE?: expected no argument or one time t, got 2 words"),
        (b"POSE? 0.5", b"ERR POSE?: at: expected a time at most 10.0 s ago"),
    ],
)
def test_a_bad_pose_instant_is_refused_by_name(channel, request_line, match) -> None:
    _emulator, sock = channel
    sock.sendall(request_line + b"\n")
    assert read_lines(sock, 1)[0].startswith(match)
    sock.sendall(b"POSE?\n")
    assert read_lines(sock, 1)[0].startswith(b"POSE "), "the channel keeps serving"


def test_the_client_refuses_a_bad_instant_without_asking() -> None:
    emulator = HexapodEmulator()
    with emulator, PoseServer(emulator) as server:
        host, port = server.address
        client = PoseClient(f"tcp://{host}:{port}")
        for bad in (math.nan, math.inf, "1.0", True):
            with pytest.raises(ValueError, match="at: expected a finite time in seconds"):
                client.sample(bad)  # type: ignore[arg-type]
        assert client.sample(time.monotonic()).time <= time.monotonic()
        client.close()


def test_requests_sharing_a_segment_are_answered_in_order(channel) -> None:
    _emulator, sock = channel
    sock.sendall(b"SCENE?\r\nPUSH 0 0 0 0 0 0\nPUSH 1 2\nWHAT\n")
    scene, push, short, unknown = read_lines(sock, 4)
    assert scene == b'SCENE {"target":"sphere","seed":4}'
    assert push == b"PUSH 0.0 0.0 0.0 0.0 0.0 0.0"
    assert short.startswith(b"ERR PUSH: expected 6 finite numbers") and unknown.startswith(b"ERR unknown")


def test_a_non_ascii_request_is_answered_and_the_channel_keeps_serving(channel) -> None:
    _emulator, sock = channel
    sock.sendall(b"POSE\xe9?\n")
    assert read_lines(sock, 1)[0].startswith(b"ERR unknown request")
    sock.sendall(b"POSE?\n")
    assert read_lines(sock, 1)[0].startswith(b"POSE ")


def test_a_push_that_would_not_stay_finite_is_refused_and_the_total_kept(channel) -> None:
    emulator, sock = channel
    sock.sendall(b"PUSH 1e308 0 0 0 0 0\n")
    assert read_lines(sock, 1)[0] == b"PUSH 1e+308 0.0 0.0 0.0 0.0 0.0"
    sock.sendall(b"PUSH 1e308 0 0 0 0 0\n")
    assert read_lines(sock, 1)[0].startswith(b"ERR PUSH: the total push")
    sock.sendall(b"PUSH -1e308 0 0 0 0 0\n")
    assert read_lines(sock, 1)[0] == b"PUSH 0.0 0.0 0.0 0.0 0.0 0.0"  # recoverable: it never became inf
    assert emulator.true_pose() == [0.0] * 6


@pytest.mark.parametrize("word", [b"-inf", b"nan", b"0_5", b"1e999"])
def test_a_push_names_the_number_it_refuses(channel, word) -> None:
    _emulator, sock = channel
    sock.sendall(b"PUSH 0 0 " + word + b" 0 0 0\n")
    reply = read_lines(sock, 1)[0]
    assert (
        reply.startswith(b"ERR PUSH: expected 6 finite numbers") and word in reply and b"got 6" not in reply
    )


def test_an_overlong_request_is_refused_and_closed(channel) -> None:
    _emulator, sock = channel
    sock.sendall(b"x" * 2000)
    assert read_lines(sock, 1)[0].startswith(b"ERR request longer than")
    assert sock.recv(16) == b""


def test_push_is_checked_and_additive() -> None:
    emulator = HexapodEmulator()
    assert emulator.push([0.1, 0, 0, 0, 0, 0]) == [0.1, 0, 0, 0, 0, 0]
    assert emulator.push([0.1, 0, 0, 0, 0, 1]) == pytest.approx([0.2, 0, 0, 0, 0, 1])
    assert emulator.true_pose() == pytest.approx([0.2, 0, 0, 0, 0, 1])
    assert emulator.controller.encoder_pose() == [0.0] * 6
    with pytest.raises(ValueError, match="delta must have 6 entries"):
        emulator.push([1.0])
    with pytest.raises(ValueError, match="delta entries must be finite"):
        emulator.push([float("nan")] * 6)


def test_the_published_pivot_is_the_one_rendered() -> None:
    emulator = HexapodEmulator()
    emulator.controller.execute("SPI R 0 S 0 T 30")  # the pivot at the target's centre
    sample = emulator.pose_sample()
    assert sample.pivot == (0.0, 0.0, 30.0)
    tilted = sample._replace(pose=(0.0, 0.0, 0.0, 0.0, 0.3, 0.0))
    scene = Scene(width=640, height=512, rim_irregularity_mm=0.0)
    image = SimCamera(scene, 1, lambda: tilted, noise=False).grab().image
    assert end_face_centre_error(replace(scene, pivot=(0.0, 0.0, 30.0)), image, tilted.pose) < CENTRE_PX
    assert end_face_centre_error(scene, image, tilted.pose) > 20  # about the origin it would swing away


@pytest.mark.parametrize(
    ("scene", "match"),
    [
        ({"bits": 10}, r"\[scene\].bits: expected 8, 12 or 16, got 10"),
        ({"lighting": ["front", "side", "front"]}, r"\[scene\].lighting"),
        ({"colour": 1}, r"\[scene\].colour: unknown key"),
        ({"noise": 1}, r"\[scene\].noise: expected true or false"),
    ],
)
def test_a_bad_scene_table_stops_the_emulator_config(scene, match) -> None:
    with pytest.raises(ValueError, match=match):
        HexapodConfig.from_mapping({"scene": scene})


def test_scene_lighting_and_camera_options_from_the_table() -> None:
    scene, camera = parse_scene_table({"lighting": ["back", "back", "front"], "bits": 12, "seed": 2})
    assert [m.lighting for m in scene.microscopes] == ["back", "back", "front"] and scene.bits == 12
    assert camera == {"seed": 2}


def test_cli_reports_a_pose_port_in_use(emulator_process) -> None:
    process = run_hexapod_sim("--port", "0", "--pose-port", str(emulator_process.pose[1]))
    _out, err = process.communicate(timeout=10)
    assert process.returncode == 1
    assert f"port {emulator_process.pose[1]} on 127.0.0.1 is already in use" in err


# --- continuous mode over GCS against the separate-process emulator (issue 13) ---


class Stallable:
    """A camera whose grabs block, as a stalled camera's do, once ``stalled`` is set."""

    def __init__(self, camera: object) -> None:
        self.camera, self.stalled = camera, False

    def grab(self, timeout_s: float = 1.0) -> object:
        if self.stalled:
            time.sleep(timeout_s)
            raise TimeoutError("stalled")
        return self.camera.grab(timeout_s)  # type: ignore[attr-defined]


GOAL = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
START = (0.15, -0.06, 0.08, 0.0, 0.0, 0.0)


def emulator_motion() -> dict[str, float]:
    """The rig file's [hexapod.motion] for the emulator process's config: the law the latency
    compensation plans with (the servo cannot read it from a controller in another process)."""
    config = HexapodConfig.from_mapping(tomllib.loads(EMULATOR_TOML))
    keys = (
        "acceleration_mm_s2",
        "jerk_mm_s3",
        "servo_overshoot",
        "servo_settling_time_s",
        "rotation_deg_per_mm",
    )
    return {**{k: getattr(config, k) for k in keys}, "command_delay_s": config.command_latency_s}


def _to(rig: object, pose: tuple[float, ...]) -> None:
    rig.move_absolute(pose_dict(pose))  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def continuous_rig(emulator_process: EmulatorProcess) -> Iterator[tuple[object, object, object]]:
    from microvis_rs.servo import (
        IBVC,
        ExplorationPlan,
        HexapodRig,
        StopCondition,
        identify,
        teach,
        tune_gains,
    )

    text = resources.files("microvis_rs").joinpath("rigs/sim-processes.toml").read_text(encoding="utf-8")
    text = text.replace("127.0.0.1:50000", "{}:{}".format(*emulator_process.gcs))
    text = text.replace("tcp://127.0.0.1:50001", emulator_process.pose_url)
    # A 0.1 ms exposure: the platform moves at 20 mm/s here, 2 um (0.6 px) per exposure.
    text = text.replace(f'{emulator_process.pose_url}"', f'{emulator_process.pose_url}"\nexposure_us = 100')
    spec = parse_rig(tomllib.loads(text), "sim-processes.toml (test ports, 0.1 ms exposure)")
    spec = replace(spec, motion=emulator_motion())  # the test emulator's fast preset
    hexapod = spec.open_hexapod()  # type: ignore[attr-defined]
    cameras = spec.open_cameras()  # type: ignore[attr-defined]
    try:
        tracker = microvis_rs.FeatureTracker()
        views = [Stallable(cameras[m]) for m in ("m1", "m2", "m3")]
        rig = HexapodRig(hexapod, views, tracker.update, reset=tracker.reset, frame_timeout_s=2.0)
        _to(rig, GOAL)
        goal = teach(rig, samples=2)
        stop = StopCondition(5.0)
        model = identify(rig, ("tx", "ty", "tz"), stop, plan=ExplorationPlan(translation_mm=(0.05,)))
        yield rig, IBVC(model, goal), tune_gains(model.dofs)[0]
    finally:
        for camera in cameras.values():
            camera.close()
        hexapod.close()


def test_continuous_mode_converges_over_gcs_on_the_separate_process_rig(continuous_rig) -> None:
    from microvis_rs.servo import StopCondition
    from microvis_rs.servo.continuous import ContinuousSettings, run_continuous

    rig, ibvc, gains = continuous_rig
    _to(rig, START)
    stop = StopCondition(5.0)
    settings = ContinuousSettings(period_s=0.1, watchdog_periods=20, max_time_s=20.0)
    result = run_continuous(rig, ibvc, gains, stop, settings=settings)
    assert result.converged, result.message
    # compensated with the rig file's law (the hexapod in another process lends none)
    header = result.history.header
    assert (
        header["latency_compensation"] and header["command_delay_s"] == emulator_motion()["command_delay_s"]
    )
    statuses = [r.extra["tick"]["status"] for r in result.history if "tick" in r.extra]
    # the fast preset (20 mm/s) can reach the goal on its first command, seen by the next frame
    measured = [s for s in statuses if s in ("command", "hold")]
    assert statuses.count("command") == result.steps >= 1 and len(measured) >= 2, statuses
    assert result.history.records[-1].extra["verify"]
    # Judged by the true pose the emulator publishes (the frames' meta): within the 5 um stop
    # plus the hexapod's repeatability.
    true_pose = rig.cameras[0].camera.grab(2.0).meta["pose"]  # type: ignore[attr-defined]
    assert np.all(np.abs(true_pose[:3] - np.asarray(GOAL[:3])) < 5e-3 + np.array(REPEATABILITY[:3])), (
        true_pose
    )


def test_a_stalled_camera_halts_continuous_mode_within_k_periods_over_gcs(continuous_rig) -> None:
    from microvis_rs.servo import StopCondition
    from microvis_rs.servo.continuous import ContinuousSettings, run_continuous

    rig, ibvc, gains = continuous_rig
    _to(rig, START)
    # Slow enough that the move takes several periods: 0.15 mm at the loop's 0.2 mm/s bound.
    settings = ContinuousSettings(period_s=0.1, watchdog_periods=3, max_time_s=20.0, velocity_mm_s=0.2)

    def stall_soon() -> None:
        time.sleep(0.4)
        for camera in rig.cameras:  # type: ignore[attr-defined]
            camera.stalled = True

    staller = threading.Thread(target=stall_soon)
    staller.start()
    try:
        result = run_continuous(rig, ibvc, gains, StopCondition(5.0), settings=settings)
    finally:
        staller.join()
        for camera in rig.cameras:  # type: ignore[attr-defined]
            camera.stalled = False
    assert_halted_by_the_watchdog(result, settings, periods=3)
    # HLT over GCS: the platform stopped where it was, short of the goal.
    position, target = rig.hexapod.position(), rig.hexapod.target()  # type: ignore[attr-defined]
    assert all(abs(position[a] - target[a]) < 1e-6 for a in position), (position, target)
    assert abs(position["X"] - GOAL[0]) > 0.01
