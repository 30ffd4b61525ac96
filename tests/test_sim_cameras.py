"""Simulated camera timing: exposures on the frame grid after the request, delivery after readout,
timestamps on the rig clock, and motion blur as wide as the motion during the exposure."""

import numpy as np
import pytest
from microvis_rs.clock import VirtualClock
from microvis_rs.simulation.cameras import GRAS_50S5M_FPS, SimCamera, grab_together
from microvis_rs.simulation.scene import Scene

AT_REST = np.zeros(6)


def _camera(clock, scene=None, **options):
    # a small sensor keeps the renders (real compute, counted on the virtual clock) short
    scene = scene or Scene(width=320, height=256)
    return SimCamera(scene, 1, lambda: AT_REST, clock=clock, noise=False, **options)


def test_default_is_the_papers_camera_at_full_resolution():
    camera = _camera(VirtualClock(), Scene())
    assert camera.fps == GRAS_50S5M_FPS == 15.0
    assert camera.grab().image.shape == (2048, 2448)


@pytest.mark.parametrize("trigger", ["free", "software"])
def test_a_grab_returns_the_next_frame_exposed_after_the_request(trigger):
    clock = VirtualClock(start=100.0)
    camera = _camera(clock, fps=15.0, exposure_us=10_000.0, trigger=trigger)
    period = 1 / 15
    rng = np.random.default_rng(1)
    for _ in range(6):
        clock.sleep(float(rng.uniform(0, 0.2)))
        frame = camera.grab()
        start, end, requested = (frame.meta[k] for k in ("exposure_start", "exposure_end", "requested"))
        assert start >= requested  # never a frame exposed before the request
        assert start - requested < (period if trigger == "free" else 1e-9)
        assert end - start == pytest.approx(0.010, abs=1e-12)
        assert frame.timestamp >= end + camera.readout_s  # read out after the exposure
        assert camera.readout_s == pytest.approx(period)
        if trigger == "free":  # on the rig clock's frame grid
            assert start * 15 == pytest.approx(round(start * 15), abs=1e-6)


@pytest.mark.parametrize("trigger", ["free", "software"])
def test_consecutive_frames_are_one_frame_period_apart(trigger):
    clock = VirtualClock(start=3.0)
    camera = _camera(clock, fps=20.0, exposure_us=5_000.0, trigger=trigger)
    frames = grab_together([camera] * 4)  # four requests at once: the next four frames
    starts = np.array([f.meta["exposure_start"] for f in frames])
    stamps = np.array([f.timestamp for f in frames])
    ends = np.array([f.meta["exposure_end"] for f in frames])
    np.testing.assert_allclose(np.diff(starts), 0.05, atol=1e-9)
    # delivered in order, each after its readout (later only by the renders' real compute time)
    assert np.all(np.diff(stamps) > 0) and np.all(stamps >= ends + camera.readout_s)
    assert [f.index for f in frames] == [0, 1, 2, 3]


def test_exposure_longer_than_the_frame_period_is_refused():
    with pytest.raises(ValueError, match="exposure_us"):
        _camera(VirtualClock(), fps=15.0, exposure_us=70_000.0)
    camera = _camera(VirtualClock(), fps=15.0)
    with pytest.raises(ValueError, match="fps"):
        camera.fps = 200.0  # a 5 ms period for the 10 ms exposure
    with pytest.raises(ValueError, match="trigger"):
        _camera(VirtualClock(), trigger="hardware")


def _edge_width_px(image, row, columns):
    """Second moment of the edge's gradient profile along a row (px^2)."""
    g = np.abs(np.diff(image[row, columns].astype(float)))
    x = np.arange(g.size)
    mean = np.sum(x * g) / np.sum(g)
    return float(np.sum((x - mean) ** 2 * g) / np.sum(g))


def test_motion_blur_width_is_velocity_times_exposure():
    """A uniform motion of d px convolves the edge with a box of width d: its variance grows by
    d^2 / 12. The edge is the end face's left rim in microscope 1, moving along X at 2 mm/s."""
    scene, clock, velocity = Scene(), VirtualClock(), 2.0  # mm/s
    moving = SimCamera(
        scene, 1, lambda: np.array([velocity * clock.now(), 0, 0, 0, 0, 0]), clock=clock, noise=False
    )
    frame = moving.grab()
    start, end = frame.meta["exposure_start"], frame.meta["exposure_end"]
    x_start = scene.ground_truth([velocity * start, 0, 0, 0, 0, 0])["ellipse1"]
    x_end = scene.ground_truth([velocity * end, 0, 0, 0, 0, 0])["ellipse1"]
    expected_px = abs(x_end[0] - x_start[0])  # velocity x exposure, in the image
    assert expected_px == pytest.approx(velocity * 0.010 * 322, rel=0.05)
    assert frame.meta["subframes"] > 1
    still = scene.render(1, frame.meta["pose"], noise=False)
    row = round(x_start[1])
    left = int((x_start[0] + x_end[0]) / 2 - x_start[2])  # the rim's left edge, mid-exposure
    columns = slice(left - 25, left + 25)
    blur_px = np.sqrt(12 * (_edge_width_px(frame.image, row, columns) - _edge_width_px(still, row, columns)))
    assert blur_px == pytest.approx(expected_px, rel=0.1)


def test_at_rest_one_frame_is_rendered_without_blur():
    scene = Scene(width=320, height=256)
    frame = _camera(VirtualClock(), scene).grab()
    assert frame.meta["subframes"] == 1 and frame.meta["motion_px"] == 0.0
    np.testing.assert_array_equal(frame.image, scene.render(1, AT_REST, noise=False))


def test_device_clock_maps_camera_timestamps_onto_the_rig_clock():
    """A camera whose counter runs at 125 MHz from an unknown origin: after synchronising, a frame
    stamped at some tick is placed at the host time of that tick, to within the latch's round trip."""
    from microvis_rs.io.camera import DeviceClock

    host = iter([10.0, 10.002, 50.0, 50.004])  # host readings around each latch
    device_origin = 3.25  # device seconds when the host read 10.001
    # 40.001 s later by the host, 40.000 s by the camera: its clock runs slow
    ticks = iter([int(device_origin * 125e6), int((device_origin + 40.0) * 125e6)])
    clock = DeviceClock(lambda: next(ticks), 125e6, host=lambda: next(host))
    assert clock.uncertainty_s == pytest.approx(0.001)
    frame_tick = int((device_origin + 0.5) * 125e6)  # exposed 0.5 s after the latch
    meta = clock.exposure(frame_tick, 125e6, exposure_us=8000.0)
    assert meta["exposure_start"] == pytest.approx(10.501, abs=1e-7)
    assert meta["exposure_end"] - meta["exposure_start"] == pytest.approx(0.008)
    clock.synchronise()  # 40 s later, the camera's clock is found 1 ms behind: drift is corrected
    assert clock.uncertainty_s == pytest.approx(0.002)
    assert clock.exposure(frame_tick, 125e6, 8000.0)["exposure_start"] == pytest.approx(10.502, abs=1e-7)


def test_exact_instants_sample_the_pose_source_at_the_exposure_instants_however_late_the_thread():
    """On the wall clock a busy process wakes a camera's thread late; a pose source that takes the
    instant (the emulator keeps its recent past) is asked for each exposure instant itself, so
    cameras grabbed on separate threads see a moving part at the same poses."""
    asked = []

    def pose_at(t):
        asked.append(t)
        return [t, 0.0, 0.0, 0.0, 0.0, 0.0]  # tx grows with time: the rendered pose tells when

    camera = SimCamera(Scene(width=320, height=256), 1, pose_at, noise=False, exact_instants=True)
    frame = camera.grab()
    start, end = frame.meta["exposure_start"], frame.meta["exposure_end"]
    np.testing.assert_allclose(asked, np.linspace(start, end, len(asked)), rtol=0, atol=1e-12)
    assert frame.meta["pose"][0] == pytest.approx(0.5 * (start + end), abs=1e-9)
