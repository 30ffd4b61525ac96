"""The rigs the experiments drive: the rendered simulated rig, the scene plant, or real hardware.

- ``rendered``: the GCS emulator through ``open_hexapod`` (pipython over TCP), the three microscopes
  rendered by ``SimCamera`` at the emulator's true pose, features by ``FeatureTracker``.
- ``scene``: the scene's exact features at a simulated pose plus noise (``SyntheticRig`` around
  ``ScenePlant``): no images, no GCS, fast.
- a rig file whose hexapod is not ``sim://``: the real devices (no ground truth).

Each gives a :class:`~microvis_rs.servo.ServoRig`, absolute moves, the disturbance push, and a
sphere rig for the clear-plane calibration, and has a rig clock (:attr:`ExperimentRig.clock`): the
rendered rig in process runs on a :class:`~microvis_rs.clock.VirtualClock` by default (waiting for
motion, settling and frames is simulated, not slept; compute time passes as measured), hardware and
the separate-process simulated rig on the wall clock.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np

import microvis_rs

from ..calibration import Calibration, SweepPlan, calibrate_with_sphere
from ..clock import WALL_CLOCK, RigClock, VirtualClock
from ..io.rig import RigSpec
from ..servo import HexapodRig
from ..servo.focus import FocusGate
from ..servo.model import ServoError
from ..simulation.plants import ScenePlant, SyntheticRig
from ..vocabulary import DOF_MASKS, GCS_AXES, POSE_KEYS, Measurement, pose_dict
from .replay import FrameRecorder
from .views import TRACK_RANGE_PX, ViewTap

_T = DOF_MASKS["3dof"]
# The rendered rig's ellipse and sphere fits fail intermittently on some noise realisations (a
# known issue of the features, being fixed): a failed frame is grabbed again, up to this many
# times, and every re-grab is counted in the results. A real rig profits from the same tolerance
# of single bad frames; a feature that is really lost still fails every time.
REGRABS = 4
# The scene plant's feature noise (1 sigma): 4-5 times what the rendered plant's features scatter
# by at the 5-DOF goal (20 frames: ellipse centres and axes 0.0025-0.0037 px, end-edge centres
# 0.005-0.008 px), so that the fast plant is not kinder than the rendered one.
SCENE_NOISE_PX = {"centre_std_px": 0.012, "edge_std_px": 0.03}
# The options of the rigs' FeatureTracker (recorded with the frames, for the replay).
TRACKER_OPTIONS: dict[str, Any] = {"range_px": TRACK_RANGE_PX}
# Triples the tracker takes to settle after a full-frame search (servo.rig.measure_settled).
TRACKER_SETTLE_FRAMES = 4


def _workspace(spec: RigSpec) -> dict[str, tuple[float, float]]:
    return {POSE_KEYS[GCS_AXES.index(a)]: lim for a, lim in spec.safety.workspace.items()}


class _SceneSphere:
    """The scene's calibration sphere on a simulated pose: an 'image' is the sphere's exact centre
    and a focus score falling with the defocus blur (no rendering)."""

    def __init__(self, scene: Any) -> None:
        self.scene = scene
        self.pose = np.zeros(6)

    def move_absolute(self, pose: Mapping[str, float]) -> None:
        for key, value in pose.items():
            self.pose[POSE_KEYS.index(key)] = value

    def position(self) -> dict[str, float]:
        return dict(zip(_T, self.pose[:3].tolist(), strict=True))

    def halt(self) -> None:
        pass

    def grab(self, camera: str) -> Any:
        index = int(camera[1])
        centre = self.scene.ground_truth(self.pose)["sphere_ellipses"][index][:2]
        return SimpleNamespace(focus=1.0 / self.scene.defocus_sigma(index, self.pose) ** 2, pixel=centre)


class RegrabbingRig(HexapodRig):
    """A :class:`HexapodRig` that grabs again (tracker reset) when a frame's features fail."""

    regrabs = 0

    def measure(self) -> Measurement:
        for attempt in range(REGRABS + 1):
            try:
                return super().measure()
            except microvis_rs.FeatureNotFound:
                if attempt == REGRABS:
                    raise
                self.regrabs += 1
                if self.reset is not None:
                    self.reset()
        raise AssertionError("unreachable")  # pragma: no cover


class _RenderedSphere:
    """The calibration sphere on the emulated hexapod, imaged by rendered microscopes."""

    def __init__(self, rig: RegrabbingRig, cameras: Mapping[str, Any]) -> None:
        self.rig, self.cameras = rig, cameras
        self._last = "m1"

    def move_absolute(self, pose: Mapping[str, float]) -> None:
        self.rig.move_absolute(pose)

    def position(self) -> dict[str, float]:
        return {k: v for k, v in self.rig.position().items() if k in _T}

    def halt(self) -> None:
        self.rig.halt()

    def grab(self, camera: str) -> Any:
        self._last = camera
        return self.cameras[camera].grab(1.0).image

    def locate(self, image: Any) -> Sequence[float]:
        """The sphere's centre in ``image`` (the last grab); a failed fit grabs again."""
        for attempt in range(REGRABS + 1):
            try:
                sphere = microvis_rs.fit_sphere(image)
                return (sphere.xc, sphere.yc)
            except microvis_rs.FeatureNotFound:
                if attempt == REGRABS:
                    raise
                self.rig.regrabs += 1
                image = self.grab(self._last)
        raise AssertionError("unreachable")  # pragma: no cover


class _Observed:
    """A sphere rig that notes each calibration point as ``acquire_plane`` takes it: the pose of
    the last absolute move (best focus) and the sphere centre located in the frame grabbed there."""

    def __init__(self, rig: Any, locate: Any) -> None:
        self.rig, self._locate = rig, locate
        self.pose: dict[str, float] = {}
        self.camera = ""
        self.points: dict[str, dict[str, list[list[float]]]] = {}

    def move_absolute(self, pose: Mapping[str, float]) -> None:
        self.pose.update(pose)
        self.rig.move_absolute(pose)

    def position(self) -> dict[str, float]:
        return dict(self.rig.position())

    def halt(self) -> None:
        self.rig.halt()

    def grab(self, camera: str) -> Any:
        self.camera = camera
        return self.rig.grab(camera)

    def locate(self, image: Any) -> Sequence[float]:
        pixel = self._locate(image)
        seen = self.points.setdefault(self.camera, {"points_mm": [], "pixels": []})
        seen["points_mm"].append([float(self.pose[k]) for k in _T])
        seen["pixels"].append([float(v) for v in pixel[:2]])
        return pixel


@dataclass
class ExperimentRig:
    """A servo rig plus what the experiments need around it."""

    rig: Any
    plant: str  # "rendered", "scene" or "hardware"
    scene: Any = None
    hexapod: Any = None
    sphere_cameras: Mapping[str, Any] | None = None
    views: ViewTap | None = None  # the frames the servo measured (rigs with images)
    # The last calibration's sphere centres: camera -> {"points_mm": n x 3, "pixels": n x 2}.
    calibration_points: dict[str, Any] | None = None
    recorder: FrameRecorder | None = None  # --record-frames

    def record_frames(self, folder: str | Path) -> FrameRecorder:
        """Record every triple the servo measures from now on into ``folder`` (see :mod:`.replay`)."""
        if self.views is None or not isinstance(self.rig, HexapodRig):
            raise ValueError(f"recording frames needs a rig with cameras; the {self.plant} plant has none")
        self.recorder = FrameRecorder(folder, self.views.tracker, TRACKER_OPTIONS)
        self.views.tracker = self.recorder
        self.rig.on_frames = self.recorder.frames
        return self.recorder

    # The emulator's true-pose channel (tcp://HOST:PORT) of a separate-process simulated rig.
    pose_channel: str | None = None

    @property
    def clock(self) -> RigClock:
        return getattr(self.rig, "clock", WALL_CLOCK)

    @property
    def simulated(self) -> bool:
        return self.plant != "hardware"

    def move_to(self, pose: Sequence[float]) -> None:
        self.rig.move_absolute(pose_dict(pose))

    def disturb(self, pose: Sequence[float]) -> None:
        """Push the target to ``pose`` (the paper's disturbance; on the emulated hexapod an
        absolute move, which also resets the feature tracker as a real push would lose it)."""
        if isinstance(self.rig, SyntheticRig):
            self.rig.disturb(pose)
        else:
            self.move_to(pose)

    def push(self, delta: Sequence[float]) -> list[float]:
        """Push the target by ``delta`` (tx..rz, mm and deg) behind the controller's back: the
        emulator's ``PUSH``, in process or over its pose channel; returns the total push. Raises
        ServoError ``no-push`` on a rig without one (hardware, the scene plant)."""
        emulator = getattr(self.hexapod, "emulator", None)
        if emulator is not None:
            return list(emulator.push(delta))
        if self.pose_channel is not None:
            from ..simulation.pose_channel import PoseClient

            with PoseClient(self.pose_channel) as channel:
                return channel.push(delta)
        raise ServoError(
            "no-push",
            f"the {self.plant} rig cannot push the target: pushes need the simulated hexapod's PUSH",
        )

    def calibrate(self, plan: SweepPlan) -> Calibration:
        """Clear-plane calibration with the sphere (paper III.A) about the home pose. On the rendered
        rig the sphere is imaged and fitted like on hardware: a failed fit or calibration raises
        (there is no fallback to the scene's exact sphere centres)."""
        home = {"tx": 0.0, "ty": 0.0, "tz": 0.0}
        centres = dict.fromkeys(("m1", "m2", "m3"), home)
        if self.sphere_cameras is not None:
            rendered = _RenderedSphere(self.rig, self.sphere_cameras)
            sphere = _Observed(rendered, rendered.locate)
            calibration = calibrate_with_sphere(
                sphere, centres, plan=plan, locate=sphere.locate, rig_name="sim-rendered"
            )
            self.calibration_points = sphere.points
            return calibration
        if self.plant != "scene":
            raise RuntimeError("calibration on hardware needs the sphere mounted and a sphere camera set")
        # The scene plant has no images to fit: its sphere centres are the scene's exact projections
        # (its model of a measurement, as its features are; never a stand-in for a failed fit).
        scene_sphere = _Observed(_SceneSphere(replace(self.scene, target="sphere")), lambda img: img.pixel)
        calibration = calibrate_with_sphere(
            scene_sphere,
            centres,
            plan=plan,
            focus=lambda img: img.focus,
            locate=scene_sphere.locate,
            rig_name="sim-scene",
        )
        self.calibration_points = scene_sphere.points
        return calibration

    def close(self) -> None:
        try:
            if self.plant == "hardware":
                for camera in self.rig.cameras:
                    camera.close()
            if self.sphere_cameras:
                for camera in self.sphere_cameras.values():
                    camera.close()
            if self.hexapod is not None:
                self.hexapod.close()
        finally:  # the recorded frames are written even when a device fails to close
            if self.recorder is not None:
                self.recorder.close()


def _pose_channel(spec: RigSpec) -> str | None:
    """The pose channel the rig's simulated cameras render from (``sim://N?pose=...``), if any."""
    for camera in spec.cameras.values():
        parts = urlsplit(camera.address)
        if parts.scheme == "sim" and "pose" in parse_qs(parts.query):
            return parse_qs(parts.query)["pose"][0]
    return None


def open_experiment_rig(
    spec: RigSpec,
    plant: str,
    seed: int = 0,
    clock: RigClock | None = None,
    exposure_us: float | None = None,
) -> ExperimentRig:
    """Open ``spec`` for the experiments; ``plant`` ("rendered" or "scene") applies to a simulated rig.
    ``clock``: the rig clock of the in-process simulated rig (default: a new VirtualClock); any other
    rig runs on the wall clock. ``exposure_us``: the in-process rendered cameras' exposure where
    the rig file sets none (default: the camera's)."""
    in_process = spec.hexapod_address.startswith("sim://")
    if not in_process and clock is not None and clock.virtual:
        raise ValueError(
            f"rig {spec.source}: a virtual clock needs the in-process simulated rig (hexapod 'sim://'); "
            f"{spec.hexapod_address} runs in real time"
        )
    if not in_process:
        cameras = spec.open_cameras()  # checked before the hexapod is switched on
        try:
            hexapod = spec.open_hexapod()
        except BaseException:
            for camera in cameras.values():
                camera.close()
            raise
        try:
            tracker = microvis_rs.FeatureTracker(**TRACKER_OPTIONS)
            tap = ViewTap(tracker)
            rig = RegrabbingRig(
                hexapod,
                [cameras[n] for n in ("m1", "m2", "m3")],
                tap,
                frame_timeout_s=spec.frame_timeout_s,
                reset=tracker.reset,
                settle_frames=TRACKER_SETTLE_FRAMES,
            )
            rig.focus_gate = FocusGate()
        except BaseException:
            hexapod.close()
            for camera in cameras.values():
                camera.close()
            raise
        return ExperimentRig(rig, "hardware", hexapod=hexapod, views=tap, pose_channel=_pose_channel(spec))
    # The rig's [scene] (default: the part, 1 mm x 3 mm with a 2 um irregular rim, on clean images).
    scene, camera_options = spec.simulated_scene()
    if plant == "scene":
        synthetic = SyntheticRig(
            ScenePlant(scene, **SCENE_NOISE_PX),
            seed=seed,
            workspace=_workspace(spec) or None,
            max_step={
                k: spec.safety.max_step_deg if k.startswith("r") else spec.safety.max_step_mm
                for k in POSE_KEYS
            },
            clock=clock or WALL_CLOCK,
        )
        return ExperimentRig(synthetic, "scene", scene=scene)
    from ..simulation.cameras import SimCamera
    from ..simulation.hexapod_emulator import HexapodConfig

    clock = clock or VirtualClock()
    config = HexapodConfig(seed=seed)  # the realistic M-810 + C-887 (motion, settling, latency)
    hexapod = spec.open_hexapod(emulator_config=config, clock=clock)
    true_pose = hexapod.emulator.true_pose
    timing: dict[str, dict[str, Any]] = {  # the rig file's camera settings (default: the paper's)
        name: {
            "clock": clock,
            **({"fps": c.fps} if c.fps is not None else {}),
            **({"exposure_us": c.exposure_us} if c.exposure_us is not None else {}),
            **({"exposure_us": exposure_us} if c.exposure_us is None and exposure_us is not None else {}),
        }
        for name, c in spec.cameras.items()
    }
    noise = {"noise": camera_options["noise"]} if "noise" in camera_options else {}
    views = [
        SimCamera(scene, i, true_pose, seed=seed * 10 + i, exact_instants=True, **noise, **timing[f"m{i}"])
        for i in (1, 2, 3)
    ]
    sphere = replace(scene, target="sphere")  # the same optics and sensor image the sphere
    sphere_cameras = {
        f"m{i}": SimCamera(
            sphere, i, true_pose, seed=seed * 10 + i, exact_instants=True, **noise, **timing[f"m{i}"]
        )
        for i in (1, 2, 3)
    }
    tracker = microvis_rs.FeatureTracker(**TRACKER_OPTIONS)
    tap = ViewTap(tracker)
    rig = RegrabbingRig(
        hexapod,
        views,
        tap,
        truth=true_pose,
        reset=tracker.reset,
        clock=clock,
        settle_frames=TRACKER_SETTLE_FRAMES,
    )
    rig.focus_gate = FocusGate()
    return ExperimentRig(
        rig, "rendered", scene=scene, hexapod=hexapod, sphere_cameras=sphere_cameras, views=tap
    )
