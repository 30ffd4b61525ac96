"""The live view of a run: a Rerun recording (``--live FILE.rrd``) or a running Rerun viewer
(``--live rerun+http://HOST:PORT/proxy``) that gets, per experiment and step, the three microscope
frames with the fitted features drawn over them, the feature error, the pose error and the command.

Entities (under ``EXPERIMENT/GAINS/``, timeline ``step``: the experiment's control iterations,
counted across its disturbance segments): ``mN/frame`` (the image, half size, JPEG) with
``mN/frame/SHAPE`` (line strips), ``feature_error/NAME`` (s - s*, px or rad), ``pose_error/DOF``
(simulation: true pose minus goal, um or deg), ``estimated_error/DOF`` (what the scheme sees, goal
minus current, um or deg) and ``command/DOF`` (the relative move sent, um or deg).

Needs the optional ``rerun-sdk`` (``pip install "microvis-rs[viz]"``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..servo.log import StepRecord
from ..vocabulary import FEATURE_NAMES, Measurement, feature_difference
from .views import Capture, overlay

# Frames go into the recording at half size: a full 2448 x 2048 triple per step would make a demo's
# recording gigabytes.
SCALE = 0.5
JPEG_QUALITY = 85


def _rgb(colour: str) -> tuple[int, int, int]:
    value = int(colour.lstrip("#"), 16)
    return (value >> 16) & 255, (value >> 8) & 255, value & 255


def _scaled(dof: str, value: float) -> float:
    """um for translations, degrees for rotations (the logs' mm and degrees)."""
    return float(value) if dof.startswith("r") else float(value) * 1e3


class LiveViewError(RuntimeError):
    """The live view cannot be opened (rerun-sdk missing, a bad target)."""


class LiveView:
    """One Rerun recording of a run. ``target``: a ``.rrd`` path, or a viewer's gRPC address."""

    def __init__(self, target: str | Path, application: str = "microvis") -> None:
        try:
            import rerun as rr
        except ImportError as exc:
            raise LiveViewError(
                '--live: the live view needs rerun-sdk: pip install "microvis-rs[viz]" (or rerun-sdk)'
            ) from exc
        self.rr = rr
        self.recording = rr.RecordingStream(application)
        target = str(target)
        if "://" in target:
            self.recording.connect_grpc(target)
        else:
            Path(target).parent.mkdir(parents=True, exist_ok=True)
            self.recording.save(target)
        self.target = target
        self.prefix = "run"
        self.goal: np.ndarray | None = None
        self.dofs: list[str] = []
        self.steps = 0
        self._framed = -1
        self._drawn: dict[str, set[str]] = {}
        self.active = False  # inside an experiment (frames of teaching and exploration are not logged)

    def start(self, experiment: str, goal: Measurement, dofs: Sequence[str]) -> None:
        """A new experiment (``NAME.GAINS``) with its taught goal features and its DOFs."""
        self.dofs = list(dofs)
        name, _, gains = experiment.partition(".")
        self.prefix = f"{name}/{gains}" if gains else name
        self.goal = np.asarray(goal.s, float)
        self.steps = 0
        self._framed = -1
        self.active = True

    def stop(self) -> None:
        """The experiment ended: frames until the next :meth:`start` are not logged."""
        self.active = False

    def capture(self, capture: Capture) -> None:
        """The frames of a measurement (the first one of each step is kept)."""
        if not self.active or self._framed == self.steps:
            return
        self._framed = self.steps
        rr, rec = self.rr, self.recording
        rec.set_time("step", sequence=self.steps)
        for view in capture.views():
            path = f"{self.prefix}/{view.microscope}/frame"
            image = np.asarray(view.image)
            if image.dtype == np.uint16:
                image = (image >> 8).astype(np.uint8)
            small = image[:: int(1 / SCALE), :: int(1 / SCALE)]
            rec.log(path, rr.Image(small, color_model="L").compress(jpeg_quality=JPEG_QUALITY))
            shapes: dict[str, list[np.ndarray]] = {}
            colours: dict[str, str] = {}
            for shape in overlay(view.fit, view.previous):
                kind = shape.label.rstrip(" 12").replace(" ", "_").replace("'", "")
                shapes.setdefault(kind, []).append(shape.points * SCALE)
                colours[kind] = shape.colour
            for kind in self._drawn.get(path, set()) - shapes.keys():
                rec.log(f"{path}/{kind}", rr.Clear(recursive=False))  # e.g. no tracking band now
            self._drawn[path] = set(shapes)
            for kind, strips in shapes.items():
                if len(strips[0]) == 1:
                    rec.log(
                        f"{path}/{kind}",
                        rr.Points2D(np.concatenate(strips), colors=[_rgb(colours[kind])], radii=3.0),
                    )
                else:
                    rec.log(f"{path}/{kind}", rr.LineStrips2D(strips, colors=[_rgb(colours[kind])]))
            if view.error:
                rec.log(f"{path}/error", rr.TextLog(view.error, level="ERROR"))

    def step(self, record: StepRecord) -> None:
        """One control step's errors and command (the record the step log got)."""
        rr, rec = self.rr, self.recording
        rec.set_time("step", sequence=self.steps)
        dofs = self.dofs
        if self.goal is not None:
            error = feature_difference(np.asarray(record.features, float), self.goal)
            for name, value in zip(FEATURE_NAMES, error, strict=True):
                rec.log(f"{self.prefix}/feature_error/{name}", rr.Scalars(float(value)))
        series: dict[str, Any] = {"estimated_error": record.error, "command": record.command}
        if record.truth_error is not None:
            series["pose_error"] = record.truth_error
        for kind, values in series.items():
            for dof, value in zip(dofs, values, strict=True):
                rec.log(f"{self.prefix}/{kind}/{dof}", rr.Scalars(_scaled(dof, value)))
        self.steps += 1

    def close(self) -> None:
        self.recording.flush()
        self.recording.disconnect()
