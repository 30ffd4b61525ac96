"""Focus gating: the servo refuses to act on a view too defocused to trust.

Each view's sharpness is ``microvis_rs.focus_measure`` (Tenengrad) in a box about its fitted features
(the end-face ellipse of microscopes 1 and 3; the silhouette about both end edges for microscope 2),
so that it follows the part and compares like with like. :meth:`FocusGate.teach` keeps the scores of
the taught goal (in focus: the operator sets it up so); afterwards a view whose score falls below
``min_ratio`` of its taught one raises :class:`ViewDefocused` before the measurement reaches the
servo, which then halts (status ``halted``, reason ``defocused``) instead of moving.

Why 0.4: the simulated microscopes' blur grows from 1 px in focus to 2.5 px at the edge of their
depth of field, and on their rendered views the score falls about as the blur grows (0.6 for 1.8x
the blur, 0.46 for 2.7x): below 0.4 a view is some 2.5x blurrier than when it was taught, outside
the depth of field whatever its own. A fit there is imprecise and, with a chamfer or texture, biased.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _native
from .model import ServoError

MICROSCOPES = ("microscope 1 (end face 1)", "microscope 2 (side)", "microscope 3 (end face 2)")
#: The margin (px) about the fitted features of the box each view's sharpness is measured in.
FOCUS_MARGIN_PX = 30.0


class ViewDefocused(ServoError):
    """A view is too defocused to trust: the servo does not act on it."""

    def __init__(self, message: str) -> None:
        super().__init__("defocused", message)


def _box(lo: np.ndarray, hi: np.ndarray, shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    x0, y0 = (max(int(v), 0) for v in lo)
    x1, y1 = min(int(np.ceil(hi[0])), shape[1]), min(int(np.ceil(hi[1])), shape[0])
    if x1 - x0 < 3 or y1 - y0 < 3:  # the features left the frame: the whole frame then
        return 0, 0, shape[1], shape[0]
    return x0, y0, x1 - x0, y1 - y0


def focus_rois(features: Any, shapes: Sequence[tuple[int, ...]]) -> list[tuple[int, int, int, int]]:
    """The boxes (x, y, width, height) about each view's features where its sharpness is measured."""
    m = FOCUS_MARGIN_PX
    boxes = []
    for e, shape in ((features.ellipse1, shapes[0]), (features.ellipse2, shapes[2])):
        centre, reach = np.array([e.xc, e.yc]), e.a + m
        boxes.append(_box(centre - reach, centre + reach, shape))
    side = features.side
    edges = np.asarray(side.edges, float).reshape(2, 2)
    reach = abs(side.lines[1].rho - side.lines[0].rho) + m  # the silhouette's width about its axis
    boxes.insert(1, _box(edges.min(axis=0) - reach, edges.max(axis=0) + reach, shapes[1]))
    return boxes


@dataclass
class FocusGate:
    """Refuse views whose sharpness is below ``min_ratio`` of the taught one (module doc)."""

    min_ratio: float = 0.4
    method: str = "tenengrad"
    reference: list[float] | None = None
    last: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not 0.0 < self.min_ratio < 1.0:
            raise ValueError(f"min_ratio: expected a fraction in (0, 1), got {self.min_ratio!r}")

    def scores(self, images: Sequence[np.ndarray], features: Any) -> list[float]:
        rois = focus_rois(features, [np.shape(i) for i in images])
        self.last = [
            _native.focus_measure(image, roi, method=self.method)
            for image, roi in zip(images, rois, strict=True)
        ]
        return self.last

    def teach(self, scores: Sequence[float] | None = None) -> None:
        """The scores of the in-focus goal (default: those of the last measurement)."""
        taught = list(self.last if scores is None else scores)
        if len(taught) != 3 or not all(np.isfinite(s) and s > 0 for s in taught):
            raise ValueError(f"focus scores: expected three positive scores, got {taught!r}")
        self.reference = taught

    def check(self, images: Sequence[np.ndarray], features: Any) -> None:
        """Raise :class:`ViewDefocused` naming the first view below the threshold (none before
        :meth:`teach`)."""
        scores = self.scores(images, features)
        if self.reference is None:
            return
        for name, score, taught in zip(MICROSCOPES, scores, self.reference, strict=True):
            if score < self.min_ratio * taught:
                raise ViewDefocused(
                    f"{name} is too defocused to trust: sharpness {score / taught:.2f} of the taught goal's "
                    f"(threshold {self.min_ratio:g}); refocus or move the part back into the depth of field"
                )
