"""The rig the schemes drive: the same servo code runs on a simulated rig and on a real one.

A :class:`ServoRig` measures the 16 features and moves the hexapod by relative steps. Poses and
moves use the pose keys ``tx..rz`` (mm, degrees); :class:`HexapodRig`, the servo rig of real (or
emulated) devices, maps them onto the GCS axes ``X..W``. (The rig *file*, the devices' addresses
and safety limits, is :class:`microvis_rs.io.RigSpec`; what the experiments open around a servo rig
is :class:`microvis_rs.experiments.rigs.ExperimentRig`.)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..clock import WALL_CLOCK, RigClock
from ..vocabulary import GCS_AXES, POSE_KEYS, Measurement, pose_dict, pose_vector
from .focus import FocusGate

#: The rig-clock time a rig spends, by cause (cumulative seconds in :attr:`HexapodRig.timing`).
RIG_TIME_PARTS = ("frames_s", "motion_s", "settling_s", "communication_s")
# How often measure_settled retakes a measurement that reset the tracker again (a re-grab).
SETTLE_RETRIES = 3


@runtime_checkable
class ServoRig(Protocol):
    """What a servo scheme drives. ``max_step`` (pose keys -> mm or degrees, or None) is the rig's
    own per-move limit, which caps the servo's clamp so that the loop halts cleanly instead of having
    a move refused. Optionally also ``clock`` (a :class:`~microvis_rs.clock.RigClock`, default the
    wall clock) and ``timing`` (cumulative seconds by :data:`RIG_TIME_PARTS`), which the loop reads."""

    max_step: dict[str, float] | None

    def measure(self) -> Measurement:
        """Features of the current images; raises ``microvis_rs.FeatureNotFound`` when one is lost."""
        ...

    def move_relative(self, du: Mapping[str, float]) -> None:
        """Relative move (GCS ``MVR``) by ``du`` (pose keys, mm and degrees); returns when on target."""
        ...

    def position(self) -> dict[str, float]:
        """The hexapod's reported pose, pose keys -> mm/degrees."""
        ...

    def halt(self) -> None: ...


class HexapodRig:
    """A real (or emulated) rig: a hexapod from ``microvis_rs.io.open_hexapod`` plus the three
    cameras and a feature-measurement function.

    ``measure_images(img1, img2, img3) -> Features`` is e.g. a ``microvis_rs.FeatureTracker``'s
    ``update``; its result must have ``s``, ``std``, ``ellipse1``/``ellipse2`` (``xc``, ``yc``) and
    ``side.edges`` (the two end-edge centres, 2 x 2 px). ``workspace`` (pose keys -> (lo, hi);
    default: the hexapod's soft workspace ``limits.workspace``) is checked before each move, and
    :attr:`max_step` (from ``limits.max_step_mm/deg``) caps the servo's clamp, so that the loop halts
    cleanly instead of having a move refused. ``truth`` (simulation only, e.g. the emulator's
    ``true_pose``) fills :attr:`Measurement.truth` for the logs. ``reset`` (e.g. a
    ``FeatureTracker``'s ``reset``) is called after each absolute move: a jump invalidates tracking.
    ``settle_frames``: the triples tracked after a reset before :func:`measure_settled` keeps one
    (see there).
    ``clock`` (default: the hexapod's) is the rig clock; :attr:`timing` adds up, on it, the time spent
    waiting for frames and, from the hexapod's :attr:`~microvis_rs.io.Hexapod.last_wait`, in motion,
    in settling and in the rest of each hexapod call (communication: commands, replies, checks).
    The three cameras are grabbed together: simulated ones through their ``group_grab`` (one
    exposure for all three), live ones with ``grab_all``.
    """

    def __init__(
        self,
        hexapod: Any,
        cameras: Sequence[Any],
        measure_images: Callable[[np.ndarray, np.ndarray, np.ndarray], Any],
        *,
        frame_timeout_s: float = 1.0,
        workspace: Mapping[str, tuple[float, float]] | None = None,
        truth: Callable[[], Sequence[float]] | None = None,
        reset: Callable[[], None] | None = None,
        clock: RigClock | None = None,
        settle_frames: int = 0,
    ) -> None:
        if len(cameras) != 3:
            raise ValueError(f"cameras: expected the three microscopes (m1, m2, m3), got {len(cameras)}")
        self.hexapod = hexapod
        self.cameras = list(cameras)
        self.measure_images = measure_images
        self.frame_timeout_s = frame_timeout_s
        self.truth = truth
        if settle_frames < 0:
            raise ValueError(f"settle_frames: expected >= 0, got {settle_frames}")
        self.settle_frames = settle_frames
        self._unsettled = 0  # triples still to track since the last reset (settle)
        self.reset = None if reset is None else self._settling_after(reset)
        self.clock: RigClock = clock if clock is not None else getattr(hexapod, "clock", WALL_CLOCK)
        self.timing = dict.fromkeys(RIG_TIME_PARTS, 0.0)
        limits = getattr(hexapod, "limits", None)
        if workspace is None and limits is not None:
            workspace = {POSE_KEYS[GCS_AXES.index(a)]: (lo, hi) for a, (lo, hi) in limits.workspace.items()}
        self.workspace = dict(workspace) if workspace else None
        self.max_step: dict[str, float] | None = None
        #: Called with each grabbed triple's frames before they are measured (e.g. a frame recorder).
        self.on_frames: Callable[[Sequence[Any]], None] | None = None
        #: Refuses views too defocused to trust (:class:`~.focus.FocusGate`; None: no gating).
        self.focus_gate: FocusGate | None = None
        if limits is not None:
            self.max_step = {
                k: float(limits.max_step_deg if k.startswith("r") else limits.max_step_mm) for k in POSE_KEYS
            }

    def _grab(self) -> list[Any]:
        return grab_triple(self.cameras, self.frame_timeout_s)

    def _settling_after(self, reset: Callable[[], None]) -> Callable[[], None]:
        def settling_reset() -> None:
            reset()
            self._unsettled = self.settle_frames

        return settling_reset

    def settle(self) -> None:
        """Measure and discard triples until ``settle_frames`` have been tracked since the last
        reset (none if settled; a re-grab among them starts the count again, up to
        :data:`SETTLE_RETRIES` times)."""
        for _ in range(self.settle_frames * SETTLE_RETRIES):
            if self._unsettled == 0:
                return
            self.measure()

    @property
    def settled(self) -> bool:
        return self._unsettled == 0

    def measure(self) -> Measurement:
        started = self.clock.now()
        frames = self._grab()
        self.timing["frames_s"] += self.clock.now() - started
        return self.measure_frames(frames)

    def measure_frames(self, frames: Sequence[Any]) -> Measurement:
        """The measurement of a triple grabbed elsewhere (continuous mode's frame feeder)."""
        if self.on_frames is not None:
            self.on_frames(frames)
        images = [frame.image for frame in frames]
        features = self.measure_images(*images)
        self._unsettled = max(0, self._unsettled - 1)
        if self.focus_gate is not None:
            self.focus_gate.check(images, features)
        e1, e2 = features.ellipse1, features.ellipse2
        return Measurement(
            s=np.asarray(features.s, dtype=float),
            std=np.asarray(features.std, dtype=float),
            ellipse_centres=np.array([[e1.xc, e1.yc], [e2.xc, e2.yc]]),
            edge_centres=np.asarray(features.side.edges, dtype=float).reshape(2, 2),
            truth=None if self.truth is None else pose_vector(self.truth(), "truth"),
            timestamp=max(frame.timestamp for frame in frames),
            bias_bound=getattr(features, "bias_bound", None),
        )

    def _timed_call(self, call: Callable[[], Any], moves: bool) -> Any:
        """Run one hexapod call, adding its rig time to :attr:`timing`."""
        started = self.clock.now()
        if moves:
            self.hexapod.last_wait = {}
        result = call()
        total = self.clock.now() - started
        wait = getattr(self.hexapod, "last_wait", {}) if moves else {}
        self.timing["motion_s"] += wait.get("motion_s", 0.0)
        self.timing["settling_s"] += wait.get("settling_s", 0.0)
        self.timing["communication_s"] += total - wait.get("motion_s", 0.0) - wait.get("settling_s", 0.0)
        return result

    def move_relative(self, du: Mapping[str, float]) -> None:
        axes = {GCS_AXES[POSE_KEYS.index(k)]: float(v) for k, v in du.items()}
        self._timed_call(lambda: self.hexapod.move_relative(axes), moves=True)

    def move_absolute(self, pose: Mapping[str, float]) -> None:
        axes = {GCS_AXES[POSE_KEYS.index(k)]: float(v) for k, v in pose.items()}
        self._timed_call(lambda: self.hexapod.move_absolute(axes), moves=True)
        if self.reset is not None:
            self.reset()

    def position(self) -> dict[str, float]:
        position = self._timed_call(self.hexapod.position, moves=False)
        return pose_dict(pose_vector(position, "hexapod position"))

    def halt(self) -> None:
        self.hexapod.halt()


#: Threads for cameras grabbed neither as a group nor as live cameras (6: two triples in flight).
_GRABBERS = ThreadPoolExecutor(6, thread_name_prefix="microvis-camera")


def grab_triple(cameras: Sequence[Any], timeout_s: float) -> list[Any]:
    """One frame from each camera, grabbed together: simulated ones through their ``group_grab``
    (one request time for all, so they expose the same frame of their grid; grabbed one by one, a
    request can fall on either side of a frame boundary), live ones with ``grab_all``, others each
    on a thread of its own."""
    from ..io.camera import Camera, grab_all

    first = cameras[0]
    group = getattr(first, "group_grab", None)
    if group is not None and all(type(c) is type(first) for c in cameras):
        return list(group(cameras, timeout_s))
    if all(isinstance(c, Camera) for c in cameras):
        return list(grab_all(cameras, timeout_s))
    return list(_GRABBERS.map(lambda camera: camera.grab(timeout_s), cameras))


def measure_settled(rig: ServoRig) -> Measurement:
    """One measurement of a settled tracker, for what is compared with a steady state (the taught
    goal, the budget's scatter, the final approach): a tracker's full-frame search (after an
    absolute move or a re-grab) can differ from its steady band-tracked result, which it reaches
    over a few frames (on the realistic preset, the holder hiding part of microscope 3's rim: 0.3 px
    in y at the first frame, 0.06 px at the second, within the frames' scatter after four), and a
    goal taught from that transient is a pose the settled servo never sees again. A
    :class:`HexapodRig` first tracks (and discards) triples until ``settle_frames`` have been
    tracked since its last reset, and measures again (at most :data:`SETTLE_RETRIES` times) when
    the measurement itself reset the tracker; any other rig just measures."""
    if not isinstance(rig, HexapodRig):
        return rig.measure()
    for _ in range(SETTLE_RETRIES):
        rig.settle()
        measurement = rig.measure()
        if rig.settled:
            return measurement
    return measurement
