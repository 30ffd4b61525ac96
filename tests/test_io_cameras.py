"""Camera backends: each delivers frames of the expected shape, dtype and timestamps; errors are clear."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from microvis_rs.errors import CameraError, CameraNotFoundError
from microvis_rs.io import Camera, Frame, grab_all, open_camera


def check_frames(frames: list[Frame], shape: tuple[int, int], dtype: type, address: str) -> None:
    for i, frame in enumerate(frames):
        assert frame.image.shape == shape
        assert frame.image.dtype == dtype
        assert frame.image.flags.owndata or frame.image.base is None or frame.image.flags.c_contiguous
        assert frame.camera == address
        if i:
            assert frame.timestamp > frames[i - 1].timestamp
            assert frame.index > frames[i - 1].index
    assert abs(frames[-1].timestamp - time.monotonic()) < 5.0  # monotonic clock, taken on arrival


def write_sequence(folder: Path, dtype: type, n: int, suffix: str) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    images = [rng.integers(0, np.iinfo(dtype).max, (48, 64), dtype=dtype, endpoint=True) for _ in range(n)]
    for i, image in enumerate(images):
        assert cv2.imwrite(str(folder / f"img_{i:03d}{suffix}"), image)
    return images


# ---------------------------------------------------------------------- file replay
@pytest.mark.parametrize(("dtype", "suffix"), [(np.uint8, ".png"), (np.uint16, ".png"), (np.uint16, ".tif")])
def test_file_replay_delivers_every_frame_in_order(tmp_path: Path, dtype: type, suffix: str) -> None:
    images = write_sequence(tmp_path, dtype, 4, suffix)
    address = f"file://{tmp_path}"
    with open_camera(address) as camera:
        frames = [camera.grab(2.0) for _ in images]
        with pytest.raises(EOFError, match="end of the recorded sequence"):
            camera.grab(2.0)
    check_frames(frames, (48, 64), dtype, address)
    for frame, image in zip(frames, images, strict=True):
        np.testing.assert_array_equal(frame.image, image)


def test_file_replay_glob_loop_and_pacing(tmp_path: Path) -> None:
    images = write_sequence(tmp_path, np.uint8, 3, ".png")
    (tmp_path / "notes.txt").write_text("not an image")
    with open_camera(f"file://{tmp_path}/img_00?.png?loop=1&fps=200") as camera:
        frames = [camera.grab(2.0) for _ in range(7)]
    np.testing.assert_array_equal(frames[6].image, images[0])  # looped: 0 1 2 0 1 2 0
    assert [f.index for f in frames] == list(range(7))
    # Paced at 200 fps (a read every 5 ms, give or take the read's own jitter), not as fast as the disk.
    assert frames[6].timestamp - frames[1].timestamp > 5 * 0.005 - 0.005


def test_file_replay_errors(tmp_path: Path) -> None:
    with pytest.raises(CameraNotFoundError, match="no PNG/TIFF images match"):
        open_camera(f"file://{tmp_path}")
    write_sequence(tmp_path, np.uint8, 1, ".png")
    with pytest.raises(ValueError, match=r"option fps=.-1.: expected a number in \[0, 1000\]"):
        open_camera(f"file://{tmp_path}?fps=-1")


def test_colour_images_become_mono(tmp_path: Path) -> None:
    colour = np.zeros((10, 12, 3), np.uint8)
    colour[..., 2] = 255  # pure red in BGR
    cv2.imwrite(str(tmp_path / "c.png"), colour)
    with open_camera(f"file://{tmp_path}") as camera:
        frame = camera.grab(2.0)
    assert frame.image.shape == (10, 12)
    assert frame.image.dtype == np.uint8
    assert frame.image[0, 0] == 76  # ITU-R BT.601 luma of pure red


# ---------------------------------------------------------------------- opencv
def test_opencv_image_sequence(tmp_path: Path) -> None:
    images = write_sequence(tmp_path, np.uint16, 3, ".png")
    address = f"opencv://{tmp_path}/img_%03d.png"
    with open_camera(address) as camera:
        frames = [camera.grab(2.0) for _ in images]
        with pytest.raises(EOFError):
            camera.grab(2.0)
    check_frames(frames, (48, 64), np.uint16, address)
    np.testing.assert_array_equal(frames[1].image, images[1])


def test_opencv_missing_device() -> None:
    with pytest.raises(CameraNotFoundError, match="OpenCV cannot open"):
        open_camera("opencv:///nonexistent/clip.avi")


# ---------------------------------------------------------------------- errors and grab semantics
@pytest.mark.parametrize(
    ("address", "error", "match"),
    [
        ("webcam://0", ValueError, "unknown scheme 'webcam'"),
        ("no-scheme", ValueError, "unknown scheme 'no-scheme'"),
        ("sim://7", CameraNotFoundError, "sim://1, sim://2 and sim://3"),
    ],
)
def test_bad_addresses(address: str, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        open_camera(address)


def test_bad_address_type() -> None:
    with pytest.raises(TypeError, match="address: expected a str"):
        open_camera(3)  # type: ignore[arg-type]


class StalledCamera(Camera):
    """Delivers ``n`` frames and then nothing (a stalled camera)."""

    def __init__(self, n: int, period_s: float = 0.0) -> None:
        super().__init__("test://stalled")
        self.left, self.period_s = n, period_s
        self._start_grabber()

    def _read(self, timeout_s: float) -> np.ndarray | None:
        time.sleep(self.period_s or timeout_s)
        if self.left == 0:
            return None
        self.left -= 1
        return np.full((4, 5), self.left % 256, np.uint8)


def test_grab_times_out_and_features_are_reported_missing() -> None:
    with StalledCamera(0) as camera:
        with pytest.raises(TimeoutError, match=r"test://stalled: no frame within 0\.05 s"):
            camera.grab(0.05)
        with pytest.raises(CameraError, match="exposure is not available"):
            _ = camera.exposure_us
        with pytest.raises(ValueError, match="timeout_s: expected a non-negative number"):
            camera.grab(-1)
    with pytest.raises(CameraError, match="closed"):
        camera.grab(0.05)


def test_grab_returns_a_frame_that_arrived_after_the_call() -> None:
    with StalledCamera(1000, period_s=0.005) as camera:
        first = camera.grab(1.0)
        time.sleep(0.03)  # several frames arrive meanwhile
        called = time.monotonic()
        later = camera.grab(1.0)
    assert later.timestamp >= called
    assert later.index > first.index + 2


def test_frame_listeners_feed_a_watchdog() -> None:
    from microvis_rs.io import Watchdog

    expired: list[float] = []
    with (
        StalledCamera(5, period_s=0.01) as camera,
        Watchdog(0.15, lambda: expired.append(time.monotonic())) as dog,
    ):
        camera.add_frame_listener(dog.feed)
        camera.grab(1.0)
        assert not dog.expired
        deadline = time.monotonic() + 3
        while not expired and time.monotonic() < deadline:
            time.sleep(0.01)
    assert len(expired) == 1  # fired once, after the 5 frames stopped


def test_grab_all_spread_and_errors() -> None:
    cameras = [StalledCamera(1000, period_s=0.004) for _ in range(3)]
    try:
        frames = grab_all(cameras, timeout_s=1.0)
        assert len(frames) == 3
        assert frames.spread_s == max(frames.timestamps) - min(frames.timestamps)
        assert frames.spread_s < 0.5
        stalled = StalledCamera(0)
        with pytest.raises(TimeoutError, match=r"no frame within 0\.1 s"):
            grab_all([*cameras, stalled], timeout_s=0.1)
        stalled.close()
        with pytest.raises(ValueError, match="at least one camera"):
            grab_all([])
    finally:
        for camera in cameras:
            camera.close()


def test_roi_validation() -> None:
    with StalledCamera(0) as camera:
        with pytest.raises(TypeError, match=r"roi: expected \(x, y, width, height\)"):
            camera.roi = (0, 0, 10)  # type: ignore[assignment]
        with pytest.raises(ValueError, match="width, height > 0"):
            camera.roi = (0, 0, 0, 10)


# ---------------------------------------------------------------------- sim
def test_sim_backend_renders_one_frame_per_grab_at_the_current_pose() -> None:
    pose = [0.0] * 6
    cameras = [open_camera(f"sim://{i}", pose_source=lambda: list(pose)) for i in (1, 2, 3)]
    try:
        first = grab_all(cameras, timeout_s=30.0)
        pose[0] = 0.05  # the platform moved
        called = time.monotonic()
        second = grab_all(cameras, timeout_s=30.0)
    finally:
        for camera in cameras:
            camera.close()
    for i, frame in enumerate(second, start=1):
        assert frame.image.shape == (2048, 2448) and frame.image.dtype in (np.uint8, np.uint16)
        assert frame.camera == f"sim://{i}"
        assert frame.index == 1  # on demand: nothing rendered between the grabs
        assert frame.timestamp >= called
        assert frame.meta["pose"][0] == pytest.approx(0.05)  # rendered after the move
    assert [f.meta["pose"][0] for f in first] == [0.0, 0.0, 0.0]


# ---------------------------------------------------------------------- genicam (harvesters + viky.cti)
def viky_cti() -> str:
    import genicam  # in the cameras and test extras, with harvesters

    path = os.path.join(os.path.dirname(genicam.__file__), "viky.cti")
    if not os.path.isfile(path):
        pytest.skip(f"this genicam build has no viky.cti ({path})")
    return path


def test_genicam_viky_three_cameras() -> None:
    cti = viky_cti()
    addresses = [f"genicam://{cti}?serial={s}" for s in "012"]
    cameras = [open_camera(a) for a in addresses]
    try:
        assert cameras[0].roi == (0, 0, 400, 400)
        with pytest.raises(CameraError, match="ExposureTime is not available"):
            cameras[0].exposure_us = 1000.0  # viky has no exposure feature
        cameras[1].roi = (0, 0, 320, 240)
        sets = [grab_all(cameras, timeout_s=3.0) for _ in range(2)]
    finally:
        for camera in cameras:
            camera.close()
    for frames in sets:
        assert frames.spread_s < 1.0
        check_frames([frames[0]], (400, 400), np.uint8, addresses[0])
        check_frames([frames[1]], (240, 320), np.uint8, addresses[1])
    assert sets[1][2].timestamp > sets[0][2].timestamp


def test_genicam_keeps_ctrl_c_a_keyboard_interrupt() -> None:
    import signal

    before = signal.getsignal(signal.SIGINT)
    with open_camera(f"genicam://{viky_cti()}?serial=0") as camera:
        camera.grab(3.0)
        assert signal.getsignal(signal.SIGINT) is before  # harvesters' create() replaces it


def test_genicam_errors() -> None:
    cti = viky_cti()
    with pytest.raises(
        CameraNotFoundError, match=r"no camera with serial '9'; producer lists \['0', '1', '2'\]"
    ):
        open_camera(f"genicam://{cti}?serial=9")
    with pytest.raises(CameraNotFoundError, match="does not exist"):
        open_camera("genicam:///nonexistent/producer.cti")
    with pytest.raises(ValueError, match="unknown option 'serail'"):
        open_camera(f"genicam://{cti}?serail=0")


# ---------------------------------------------------------------------- aravis (fake GigE Vision camera)
def free_udp_port_is_3956() -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", 3956))
        except OSError:
            return False
    return True


@pytest.fixture(scope="module")
def fake_gv_camera() -> Iterator[str]:
    import gi  # PyGObject is in the cameras and test extras: its absence fails, not skips

    try:
        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis  # noqa: F401
    except (ImportError, ValueError) as exc:  # a Debian package, outside pip's reach
        pytest.skip(f"the Aravis typelib is not installed (Debian package gir1.2-aravis-0.8): {exc}")
    program = shutil.which("arv-fake-gv-camera-0.8")
    if program is None:
        pytest.skip("arv-fake-gv-camera-0.8 not installed (Debian package aravis-tools)")
    if not free_udp_port_is_3956():
        pytest.skip("UDP port 3956 (GigE Vision control) is taken on 127.0.0.1")
    serial = f"T{os.getpid()}"
    process = subprocess.Popen(
        [program, "-i", "127.0.0.1", "-s", serial], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        time.sleep(0.5)
        yield f"Aravis-Fake-{serial}"
    finally:
        process.terminate()
        process.wait(5)


def test_aravis_fake_camera_frames_and_features(fake_gv_camera: str) -> None:
    address = f"aravis://{fake_gv_camera}"
    with open_camera(address) as camera:
        assert camera.roi == (0, 0, 512, 512)
        camera.exposure_us = 2000.0
        assert camera.exposure_us == pytest.approx(2000.0)
        camera.gain_db = 1.0
        assert camera.gain_db == pytest.approx(1.0)
        frames = [camera.grab(3.0) for _ in range(3)]
        check_frames(frames, (512, 512), np.uint8, address)
        camera.roi = (0, 0, 640, 480)
        check_frames([camera.grab(3.0)], (480, 640), np.uint8, address)


def test_aravis_missing_camera(fake_gv_camera: str) -> None:
    with pytest.raises(CameraNotFoundError, match="not found"):
        open_camera("aravis://no-such-camera")
