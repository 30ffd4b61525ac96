"""The paper's published figures, shipped with the package as ``data/paper.toml``.

The experiments of section IV (poses, PI gains, stop tolerances, step counts, final poses), the
normalised homographies (eq. 26), the estimated Jacobians (eqs. 25 and 27), the optics and the
robot's repeatability, in millimetres and degrees, poses ``[tx, ty, tz, rx, ry, rz]``. Every module,
test and bench takes the paper's figures from this one copy.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from importlib import resources
from typing import Any

import numpy as np

RESOURCE = "data/paper.toml"  # inside the microvis_rs package


def read_figures() -> dict[str, Any]:
    """A fresh parse of the shipped ``data/paper.toml`` (the caller may change it freely)."""
    text = resources.files("microvis_rs").joinpath(RESOURCE).read_text(encoding="utf-8")
    return tomllib.loads(text)


def _read_only(rows: Any) -> np.ndarray:
    array = np.array(rows, float)
    array.flags.writeable = False  # shared by every user: copy before changing
    return array


_FIGURES = read_figures()
_OPTICS, _ROBOT = _FIGURES["optics"], _FIGURES["robot"]

SENSOR_PX: tuple[int, int] = (int(_OPTICS["sensor_px"][0]), int(_OPTICS["sensor_px"][1]))  # width, height
WORKING_DISTANCE_MM: tuple[float, ...] = tuple(_OPTICS["working_distance_mm"])  # microscopes 1, 2, 3
DEPTH_OF_FIELD_MM: tuple[float, ...] = tuple(_OPTICS["depth_of_field_mm"])
FLIP_HORIZONTAL: tuple[bool, ...] = tuple(_OPTICS["flip_horizontal"])
#: Eq. 26, clear imaging plane (mm) -> image (px), normalised; read-only arrays keyed m1, m2, m3.
HOMOGRAPHIES: dict[str, np.ndarray] = {f"m{i}": _read_only(_OPTICS["homography"][f"H{i}"]) for i in (1, 2, 3)}
REPEATABILITY_UM: tuple[float, ...] = tuple(_ROBOT["repeatability_translation_um"])  # X, Y, Z
REPEATABILITY_URAD: tuple[float, ...] = tuple(_ROBOT["repeatability_rotation_urad"])  # U, V, W
FEATURE_ORDER: tuple[str, ...] = tuple(_FIGURES["features"]["order"])  # eq. 11
#: Eqs. 25 (3 DOF) and 27 (5 DOF): rows in FEATURE_ORDER, columns the experiment's DOFs.
JACOBIANS: dict[str, np.ndarray] = {name: _read_only(rows) for name, rows in _FIGURES["jacobian"].items()}
#: The ``[[experiment]]`` tables, in the file's order.
EXPERIMENT_TABLE: tuple[Mapping[str, Any], ...] = tuple(_FIGURES["experiment"])


def reported_final(experiment: Mapping[str, Any]) -> list[list[float]]:
    """The final pose(s) the paper printed for ``experiment``: one, or one after each disturbance."""
    if "reported_final_after_each" in experiment:
        return [list(pose) for pose in experiment["reported_final_after_each"]]
    return [list(experiment["reported_final"])]
