"""What the microscopes see: frames with the fitted features drawn on them.

Microscopes 1 and 3 look along Y at the part's end faces (an ellipse each), microscope 2 along Z at
its side (two silhouette lines, the two end edges and their centre). :func:`overlay` turns a fit
into polylines in image coordinates (shared by the PNGs here and the live view), :func:`draw_view`
writes one annotated PNG, and :class:`ViewTap` sits between a rig's cameras and its feature tracker
to keep the first and the last frame triple of each experiment (the images and the features the
servo used: nothing is grabbed or fitted again).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import microvis_rs

MICROSCOPES = ("m1", "m2", "m3")
SEES = {
    "m1": "microscope 1, along Y: end face 1 (ellipse 1)",
    "m2": "microscope 2, along Z: side (lines, end edges)",
    "m3": "microscope 3, along Y: end face 2 (ellipse 2)",
}
# The band half-width (px) about the previous fit that the rigs' FeatureTracker searches (range_px).
TRACK_RANGE_PX = 4.0
COLOURS = {"fit": "#ff3030", "axes": "#ffd000", "edges": "#30d0ff", "roi": "#40ff40"}


@dataclass(frozen=True)
class Shape:
    """A polyline in image coordinates (px, x right, y down)."""

    label: str
    points: np.ndarray  # n x 2
    colour: str
    dashed: bool = False
    marker: bool = False  # a single point drawn as a marker


def _ellipse_points(xc: float, yc: float, a: float, b: float, theta: float, n: int = 181) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n)
    c, s = np.cos(theta), np.sin(theta)
    return np.column_stack(
        [xc + a * c * np.cos(t) - b * s * np.sin(t), yc + a * s * np.cos(t) + b * c * np.sin(t)]
    )


def _ellipse_shapes(e: Any) -> list[Shape]:
    c, s = np.cos(e.theta), np.sin(e.theta)
    centre = np.array([e.xc, e.yc])
    major = np.array([centre - e.a * np.array([c, s]), centre + e.a * np.array([c, s])])
    minor = np.array([centre - e.b * np.array([-s, c]), centre + e.b * np.array([-s, c])])
    return [
        Shape("ellipse", _ellipse_points(e.xc, e.yc, e.a, e.b, e.theta), COLOURS["fit"]),
        Shape("major axis", major, COLOURS["axes"]),
        Shape("minor axis", minor, COLOURS["axes"]),
        Shape("centre", centre[None, :], COLOURS["axes"], marker=True),
    ]


def _line_segment(line: Any, offset: float = 0.0) -> np.ndarray | None:
    """The line's fitted span (moved by ``offset`` px along its normal)."""
    if line.span is None:
        return None
    return np.array(line.span, float) + offset * np.asarray(line.normal, float)


def _side_shapes(side: Any) -> list[Shape]:
    shapes = []
    lines = side.lines
    for k, line in enumerate(lines, 1):
        segment = _line_segment(line)
        if segment is not None:
            shapes.append(Shape(f"line {k}", segment, COLOURS["fit"]))
    for k, centre in enumerate(np.asarray(side.edges, float).reshape(2, 2), 1):
        # The end edge across the silhouette: the edge centre's projections onto both lines.
        ends = np.array([centre - line.distance(*centre) * np.asarray(line.normal) for line in lines])
        shapes.append(Shape(f"end edge {k}", ends, COLOURS["edges"]))
    shapes.append(Shape("end edges' centre", np.array([[side.x0, side.y0]]), COLOURS["edges"], marker=True))
    return shapes


def _roi_shapes(previous: Any, range_px: float) -> list[Shape]:
    """The tracking band the fit searched: +-range_px about the previous result."""
    if previous is None:
        return []
    if hasattr(previous, "lines"):
        shapes = []
        for line in previous.lines:
            for sign in (-1.0, 1.0):
                segment = _line_segment(line, sign * range_px)
                if segment is not None:
                    shapes.append(Shape("tracking ROI", segment, COLOURS["roi"], dashed=True))
        return shapes
    e = previous
    return [
        Shape(
            "tracking ROI",
            _ellipse_points(
                e.xc, e.yc, max(e.a + sign * range_px, 0.0), max(e.b + sign * range_px, 0.0), e.theta
            ),
            COLOURS["roi"],
            dashed=True,
        )
        for sign in (-1.0, 1.0)
    ]


def overlay(fit: Any, previous: Any = None, range_px: float = TRACK_RANGE_PX) -> list[Shape]:
    """The shapes of one microscope's fit (an ``Ellipse`` or a ``SideView``; None: nothing fitted),
    with the tracking band about ``previous`` (the fit it tracked from; None: a full-frame search)."""
    shapes = _roi_shapes(previous, range_px)
    if fit is not None:
        shapes += _side_shapes(fit) if hasattr(fit, "lines") else _ellipse_shapes(fit)
    return shapes


@dataclass
class View:
    """One microscope's frame and what was fitted in it (``fit`` None and ``error`` set when not)."""

    microscope: str
    image: np.ndarray
    fit: Any = None
    previous: Any = None
    error: str | None = None


def views_of(images: Sequence[np.ndarray], features: Any, previous: Any = None) -> list[View]:
    """The three views of one triple measured as ``features`` (a ``microvis_rs.Features``)."""
    fits = (features.ellipse1, features.side, features.ellipse2)
    before = (None, None, None) if previous is None else (previous.ellipse1, previous.side, previous.ellipse2)
    reacquired = features.reacquired
    return [
        View(m, image, fit, None if again else prior)
        for m, image, fit, prior, again in zip(MICROSCOPES, images, fits, before, reacquired, strict=True)
    ]


def fit_each(images: Sequence[np.ndarray]) -> list[View]:
    """Fit each microscope on its own (full-frame search): every view that can be fitted is, and
    each one that cannot carries its error."""
    fitters: tuple[Callable[[np.ndarray], Any], ...] = (
        microvis_rs.fit_ellipse,
        microvis_rs.fit_side_view,
        microvis_rs.fit_ellipse,
    )
    views = []
    for number, (m, image, fit) in enumerate(zip(MICROSCOPES, images, fitters, strict=True), 1):
        try:
            views.append(View(m, image, fit(image)))
        except microvis_rs.FeatureNotFound as exc:
            what = "side view" if m == "m2" else "end face"
            views.append(View(m, image, error=f"microscope {number} ({what}): {exc}"))
    return views


def _crop(view: View, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """x0, x1, y0, y1 about the drawn features (the whole frame when nothing was fitted)."""
    height, width = shape
    points = [s.points for s in overlay(view.fit, view.previous)]
    if not points:
        return 0, width, 0, height
    p = np.concatenate(points)
    lo, hi = p.min(axis=0), p.max(axis=0)
    margin = max(0.3 * float(np.max(hi - lo)), 60.0)
    x0, y0 = (max(int(v - margin), 0) for v in lo)
    x1, y1 = (int(v + margin) for v in hi)
    return x0, min(x1, width), y0, min(y1, height)


def describe(fit: Any) -> str:
    """The fitted values of one view in one line."""
    if fit is None:
        return ""
    if hasattr(fit, "lines"):
        (l1, l2) = fit.lines
        return (
            f"rho1 {l1.rho:.2f} px, alpha1 {l1.alpha:.5f} rad, rho2 {l2.rho:.2f} px, "
            f"alpha2 {l2.alpha:.5f} rad, centre ({fit.x0:.2f}, {fit.y0:.2f}) px"
        )
    return (
        f"centre ({fit.xc:.2f}, {fit.yc:.2f}) px, axes {fit.a:.2f} / {fit.b:.2f} px, "
        f"theta {fit.theta:.4f} rad"
    )


# The drawn width of a view (px at 100 dpi): a crop is reduced to about this before it is drawn.
_DRAWN_WIDTH_PX = 700


def _display_pixels(crop: np.ndarray) -> tuple[np.ndarray, int]:
    """``crop`` as 8-bit grey, block-averaged down to about the drawn width, and the block size
    (the overlays keep their full-frame coordinates through imshow's extent); drawing the
    full-resolution crop cost ~0.8 s a view."""
    step = max(1, int(np.ceil(crop.shape[1] / _DRAWN_WIDTH_PX)))
    h, w = (crop.shape[0] // step) * step, (crop.shape[1] // step) * step
    blocks = crop[:h, :w].reshape(h // step, step, w // step, step).mean(axis=(1, 3))
    white = 65535.0 if crop.dtype == np.uint16 else 255.0
    return np.round(blocks * (255.0 / white)).astype(np.uint8), step


def draw_view(view: View, path: str | Path, title: str = "") -> Path:
    """Write ``view`` as an annotated PNG: the frame (cropped about the features, in full-frame
    pixel coordinates) with the fit, its axes or end edges, and the tracking band."""
    # imported here: the rigs import this module, and a sweep worker never draws (~0.3 s saved)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    image = np.asarray(view.image)
    x0, x1, y0, y1 = _crop(view, image.shape)
    aspect = (y1 - y0) / max(x1 - x0, 1)
    fig = Figure(figsize=(7.0, min(7.0 * aspect, 9.0) + 1.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    pixels, step = _display_pixels(image[y0:y1, x0:x1])
    ax.imshow(
        pixels,
        cmap="gray",
        vmin=0,
        vmax=255,
        extent=(x0 - 0.5, x0 + pixels.shape[1] * step - 0.5, y0 + pixels.shape[0] * step - 0.5, y0 - 0.5),
        interpolation="nearest",  # already about the output size: resampling only costs time
    )
    labelled: set[str] = set()
    for shape in overlay(view.fit, view.previous):
        kind = shape.label.rstrip(" 12")
        label = None if kind in labelled else kind
        labelled.add(kind)
        if shape.marker:
            ax.plot(*shape.points.T, "+", color=shape.colour, ms=14, mew=2, label=label)
        else:
            width = 1.0 if shape.dashed else 1.6
            ax.plot(*shape.points.T, "--" if shape.dashed else "-", color=shape.colour, lw=width, label=label)
    ax.set_xlim(x0 - 0.5, x1 - 0.5)
    ax.set_ylim(y1 - 0.5, y0 - 0.5)
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    if labelled:
        fig.legend(loc="outside lower center", ncol=4, fontsize=8)
    search = "" if view.error else " (full-frame search)" if view.previous is None else " (tracked)"
    heading = SEES[view.microscope] + f"\n{title}{search}"
    heading += f"\nNOT FOUND: {view.error}" if view.error else "\n" + describe(view.fit)
    ax.set_title(heading, fontsize=8, color="red" if view.error else "black", loc="left")
    fig.savefig(path, dpi=100, pil_kwargs={"compress_level": 1})  # fast: the views are for eyes, not archives
    return path


@dataclass
class Capture:
    """One measured triple: the images, the features (None when the fit failed), the features it
    tracked from."""

    images: tuple[np.ndarray, ...]
    features: Any
    previous: Any
    error: str | None = None

    def views(self) -> list[View]:
        if self.features is not None:
            return views_of(self.images, self.features, self.previous)
        views = fit_each(self.images)
        if self.error and not any(v.error for v in views):
            # Lost while tracking, found by a full-frame search: the message names the microscope.
            named = re.search(r"microscope ([123])", self.error)
            views[int(named.group(1)) - 1 if named else 0].error = self.error
        return views


class ViewTap:
    """A feature tracker's ``update`` that also keeps the first and the latest triple between
    :meth:`start` and :meth:`save` (references to the frames' own images; nothing is copied or
    fitted again). ``on_capture`` (e.g. the live view) is called with every capture."""

    def __init__(self, tracker: Any) -> None:
        self.tracker = tracker
        self.first: Capture | None = None
        self.latest: Capture | None = None
        self.recording = False
        self.on_capture: Callable[[Capture], None] | None = None

    def __call__(self, img1: np.ndarray, img2: np.ndarray, img3: np.ndarray) -> Any:
        previous = self.tracker.last
        try:
            features = self.tracker.update(img1, img2, img3)
        except microvis_rs.FeatureNotFound as exc:
            self._keep(Capture((img1, img2, img3), None, previous, str(exc)))
            raise
        self._keep(Capture((img1, img2, img3), features, previous))
        return features

    def _keep(self, capture: Capture) -> None:
        if self.recording:
            if self.first is None:
                self.first = capture
            self.latest = capture
        if self.on_capture is not None:
            self.on_capture(capture)

    def start(self) -> None:
        self.first = self.latest = None
        self.recording = True

    def save(self, folder: str | Path, stem: str) -> list[str]:
        """Write ``stem.first.mN.png`` and ``stem.last.mN.png`` into ``folder`` (nothing when no
        triple was measured since :meth:`start`) and stop keeping; returns the names."""
        self.recording = False
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        names = []
        for which, capture in (("first", self.first), ("last", self.latest)):
            if capture is None:
                continue
            for view in capture.views():
                name = f"{stem}.{which}.{view.microscope}.png"
                draw_view(view, folder / name, f"{stem}: {which} frame")
                names.append(name)
        self.first = self.latest = None
        return names
