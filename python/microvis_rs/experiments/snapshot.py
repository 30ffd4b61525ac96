"""``microvis snapshot``: one frame triple from the rig's microscopes, its 16 features with their
stds, and the annotated frames: the first look at a new rig. Nothing moves: on a rig with a real
controller only the cameras are opened (the simulated rig's in-process emulator stays at home).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import microvis_rs

from ..vocabulary import ANGLE_FEATURES, FEATURE_NAMES
from .views import MICROSCOPES, View, draw_view, fit_each, views_of


@dataclass
class Snapshot:
    views: list[View]
    features: Any  # microvis_rs.Features, None when a microscope did not find its target
    files: list[Path]

    @property
    def errors(self) -> list[str]:
        return [v.error for v in self.views if v.error]


def grab_triple(spec: Any) -> tuple[np.ndarray, ...]:
    """One image per microscope (m1, m2, m3) of the rig ``spec`` (a ``microvis_rs.io.RigSpec``)."""
    if spec.hexapod_address.startswith("sim://"):
        from .rigs import open_experiment_rig

        rig = open_experiment_rig(spec, "rendered")
        try:
            return tuple(camera.grab(spec.frame_timeout_s).image for camera in rig.rig.cameras)
        finally:
            rig.close()
    cameras = spec.open_cameras()
    try:
        return tuple(cameras[m].grab(spec.frame_timeout_s).image for m in MICROSCOPES)
    finally:
        for camera in cameras.values():
            camera.close()


def measure(images: tuple[np.ndarray, ...]) -> tuple[list[View], Any]:
    """The triple's views and features; when the 16-feature measurement fails, each microscope is
    fitted on its own so that the views that work are still drawn and the others say why."""
    try:
        features = microvis_rs.measure_features(*images)
    except microvis_rs.FeatureNotFound:
        return fit_each(images), None
    return views_of(images, features), features


def take_snapshot(spec: Any, out: str | Path) -> Snapshot:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    images = grab_triple(spec)
    views, features = measure(images)
    files = [draw_view(v, out / f"snapshot.{v.microscope}.png", "snapshot") for v in views]
    record: dict[str, Any] = {"rig": spec.source, "errors": [v.error for v in views if v.error]}
    if features is not None:
        record["features"] = dict(zip(FEATURE_NAMES, np.asarray(features.s).tolist(), strict=True))
        record["std"] = dict(zip(FEATURE_NAMES, np.asarray(features.std).tolist(), strict=True))
    (out / "snapshot.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return Snapshot(views, features, files)


def feature_lines(features: Any) -> list[str]:
    """The 16 features and their stds, one per line, with units."""
    lines = [f"{'feature':<8} {'value':>14} {'std':>12}"]
    for name, value, std in zip(FEATURE_NAMES, features.s, features.std, strict=True):
        unit = "rad" if name in ANGLE_FEATURES else "px"
        lines.append(f"{name:<8} {value:>14.4f} {std:>12.5f} {unit}")
    return lines
