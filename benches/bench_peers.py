"""Peers side by side on the same degraded end-face images (``realistic.degraded_ellipse``):
centre error and time per degradation for microvis_rs.fit_ellipse, OpenCV (Otsu + findContours +
fitEllipse; Canny + fitEllipseAMS), scikit-image (EllipseModel with RANSAC on Canny edges) and
the partial-area-effect edges of ``subpixel-edges`` + fitEllipseAMS (benchmark-only deps: the
``bench`` extra; a missing peer is skipped).

Table for BENCHMARKS.md: ``python benches/bench_peers.py`` (prints markdown); where microvis_rs's
error comes from, bias against noise per degradation: ``python benches/bench_peers.py --split``.
Goals: >= 3x the accuracy (centre RMS) of the most accurate peer on every degradation (asserted
against the OpenCV peers in the default run, against every installed peer with ``-m slow``), at
no more than the most accurate OpenCV peer's time. The time is measured
interleaved, the same images to both sides, on the generator's 400x340 crops and on frames of the
rig's cameras (2448x2048, the part as large): with --benchmark-enable on a release build,
``test_time_against_the_most_accurate_fast_peer`` asserts it on the camera frames and records the
crops' ratio, which it does not meet (the OpenCV pipelines' cost grows with the pixels, ours with
the rim and the decimated frame). On the crops it also times one tracked band pass alone, the
probes and fits of the rim without any search: the least a full-frame fit of ours costs. It takes
longer than Otsu + ``fitEllipse``'s whole pipeline there, so on the rows where that is the most
accurate OpenCV peer no search however fast would meet its time at this accuracy.
"""

from __future__ import annotations

import importlib.util
import math
import time
from collections.abc import Callable

import cv2
import microvis_rs as mv
import numpy as np
import pytest
from microvis_rs.simulation.realistic import DEGRADATIONS, degraded_ellipse

Fit = Callable[[np.ndarray], tuple[float, float] | None]


def microvis(img: np.ndarray) -> tuple[float, float] | None:
    try:
        f = mv.fit_ellipse(img, polarity="bright")
    except mv.FeatureNotFound:
        return None
    return f.xc, f.yc


def otsu_contours(img: np.ndarray) -> tuple[float, float] | None:
    _, binary = cv2.threshold(img, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    (cx, cy), _, _ = cv2.fitEllipse(max(contours, key=len))
    return cx, cy


def _longest_canny_chain(img: np.ndarray) -> np.ndarray | None:
    edges = cv2.Canny(cv2.GaussianBlur(img, (0, 0), 1.5), 30, 90)
    contours, _ = cv2.findContours(edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    return max(contours, key=len).reshape(-1, 2)


def canny_ams(img: np.ndarray) -> tuple[float, float] | None:
    pts = _longest_canny_chain(img)
    if pts is None or len(pts) < 6:
        return None
    (cx, cy), _, _ = cv2.fitEllipseAMS(pts.astype(np.float32))
    return cx, cy


def skimage_ransac(img: np.ndarray) -> tuple[float, float] | None:
    from skimage.feature import canny
    from skimage.measure import EllipseModel, ransac

    rows, cols = np.nonzero(canny(img.astype(float), sigma=2.0, low_threshold=10, high_threshold=30))
    pts = np.column_stack([cols, rows]).astype(float)[::2]
    if len(pts) < 6:
        return None
    model, _ = ransac(pts, EllipseModel, min_samples=5, residual_threshold=1.0, max_trials=20, rng=0)
    if model is None:
        return None
    cx, cy = model.center
    return float(cx), float(cy)


def pae_ams(img: np.ndarray) -> tuple[float, float] | None:
    import subpixel_edges

    edges = subpixel_edges.subpixel_edges(img.astype(float), 25, 0, 2)
    pts = np.column_stack([edges.x, edges.y]).astype(np.float32)
    if len(pts) < 6:
        return None
    (cx, cy), _, _ = cv2.fitEllipseAMS(pts)
    return cx, cy


def _installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


METHODS: dict[str, tuple[Fit, bool]] = {  # name -> (fit, available)
    "microvis_rs": (microvis, True),
    "opencv-otsu-fitEllipse": (otsu_contours, True),
    "opencv-canny-fitEllipseAMS": (canny_ams, True),
    "skimage-canny-ransac": (skimage_ransac, _installed("skimage")),
    "subpixel-edges-pae-AMS": (pae_ams, _installed("subpixel_edges")),
}
#: Images per degradation. The slow peers (pure Python: 0.1-1 s per image here, 10-100 s on a
#: loaded 2-core VM) are compared in the slow test and the table only.
IMAGES = 24
SLOW_PEERS = ("skimage-canny-ransac", "subpixel-edges-pae-AMS")


CROP = (400, 340)
CAMERA_FRAME = (2448, 2048)


def images(degradation: str, n: int, size: tuple[int, int] = CROP) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng([16, DEGRADATIONS.index(degradation)])
    width, height = size
    return [degraded_ellipse(rng, degradation, width=width, height=height) for _ in range(n)]


def accuracy(
    method: str, degradation: str, data: list[tuple[np.ndarray, np.ndarray]] | None = None
) -> tuple[float, float, float]:
    """(centre RMS px over the fits that returned, fraction returned, seconds per image), on
    ``data`` or the degradation's crops."""
    fit, _ = METHODS[method]
    errs, t = [], 0.0
    if data is None:
        data = images(degradation, IMAGES)
    for img, truth in data:
        t0 = time.perf_counter()
        c = fit(img)
        t += time.perf_counter() - t0
        if c is not None:
            errs.append(math.hypot(c[0] - truth[0], c[1] - truth[1]))
    rms = math.sqrt(np.mean(np.square(errs))) if errs else math.inf
    return rms, len(errs) / len(data), t / len(data)


def _skip_missing(method: str) -> None:
    if not METHODS[method][1]:
        pytest.skip(f"{method}: not installed (pip install -e '.[bench]')")


@pytest.mark.benchmark(group="peers-400x340")
@pytest.mark.parametrize("degradation", ["clean", "all"])
@pytest.mark.parametrize("method", list(METHODS))
def test_time_per_image(benchmark, method, degradation):
    _skip_missing(method)
    img, _ = images(degradation, 1)[0]
    fit, _ = METHODS[method]
    rounds = 1 if method in SLOW_PEERS else 5
    benchmark.pedantic(fit, args=(img,), rounds=rounds, iterations=1)


FAST_PEERS = ("opencv-otsu-fitEllipse", "opencv-canny-fitEllipseAMS")
INSTALLED_PEERS = tuple(m for m, (_, ok) in METHODS.items() if ok and m != "microvis_rs")


def most_accurate_peer(degradation: str, among=FAST_PEERS, data=None) -> tuple[str, float, dict]:
    """(name, centre RMS) of the peer of ``among`` that is most accurate (of those finding >= 90 %
    of the images), and each one's (RMS, fraction found, s per image)."""
    peers = {m: accuracy(m, degradation, data) for m in among}
    name = min((m for m in peers if peers[m][1] >= 0.9), key=lambda m: peers[m][0])
    return name, peers[name][0], peers


@pytest.mark.parametrize("degradation", DEGRADATIONS)
def test_three_times_the_accuracy_of_the_best_fast_peer(degradation):
    ours, found, _ = accuracy("microvis_rs", degradation)
    assert found >= 0.95
    _, best, peers = most_accurate_peer(degradation)
    assert ours * 3 <= best, (ours, peers)


@pytest.mark.slow
@pytest.mark.parametrize("degradation", DEGRADATIONS)
def test_three_times_the_accuracy_of_every_installed_peer(degradation):
    """The goal against every peer, the slow ones too (~3 min: ``-m slow``)."""
    ours, _, _ = accuracy("microvis_rs", degradation)
    _, best, peers = most_accurate_peer(degradation, INSTALLED_PEERS)
    assert ours * 3 <= best, (ours, peers)


#: Images and interleaved rounds of the time comparison.
TIME_IMAGES, TIME_ROUNDS = 6, 5


def interleaved_medians(fits: dict[str, Fit], data) -> dict[str, float]:
    """Median seconds per image of each fit, the fits taking turns on every image (first one,
    then the other: a load change hits both alike)."""
    times: dict[str, list[float]] = {name: [] for name in fits}
    order = list(fits)
    for r in range(TIME_ROUNDS):
        for img, _ in data:
            for name in order if r % 2 == 0 else order[::-1]:
                t0 = time.perf_counter()
                fits[name](img)
                times[name].append(time.perf_counter() - t0)
    return {name: float(np.median(t)) for name, t in times.items()}


def band_pass_alone(data) -> Fit:
    """A tracked band pass on each image of ``data`` (a tracker warmed on it; 1 px sites as in
    ``fit_ellipse``'s narrow pass, or fewer under the tracker's cap on sites): the sub-pixel
    measurement without the search, less than any full-frame fit of ours does."""
    trackers = {}
    for img, _ in data:
        trackers[id(img)] = mv.EllipseTracker(polarity="bright", site_spacing=1.0)
        trackers[id(img)].update(img)

    def fit(img: np.ndarray) -> tuple[float, float]:
        e = trackers[id(img)].update(img)
        return e.xc, e.yc

    return fit


@pytest.mark.benchmark(group="peers-time-goal")
@pytest.mark.parametrize("size", [CROP, CAMERA_FRAME], ids=["crop-400x340", "camera-2448x2048"])
@pytest.mark.parametrize("degradation", DEGRADATIONS)
def test_time_against_the_most_accurate_fast_peer(benchmark, degradation, size):
    if benchmark.disabled:  # a timing goal (--benchmark-enable): one untimed fit
        benchmark(microvis, images(degradation, 1)[0][0])
        return
    if mv.BUILD_PROFILE != "release":
        pytest.skip("timing goals apply to release builds")
    data = images(degradation, TIME_IMAGES, size)
    peer, _, _ = most_accurate_peer(degradation, data=data)
    fits = {"microvis_rs": microvis, peer: METHODS[peer][0]}
    if size == CROP:  # the floor of our time there (module documentation)
        fits["band-pass-alone"] = band_pass_alone(data)
    medians = interleaved_medians(fits, data)
    ratio = medians["microvis_rs"] / medians[peer]
    benchmark.extra_info.update(peer=peer, medians_s=medians, time_ratio=ratio)
    benchmark.pedantic(microvis, args=(data[0][0],), rounds=TIME_ROUNDS, iterations=1)
    ms = {name: f"{m * 1e3:.2f} ms" for name, m in medians.items()}
    print(f"\n{degradation} {size}: " + ", ".join(f"{name} {t}" for name, t in ms.items()))
    if size == CAMERA_FRAME:
        assert ratio <= 1.0, f"{degradation}: {ratio:.2f}x the time of {peer} on camera frames"


def table() -> str:
    lines = [
        "| degradation | " + " | ".join(m for m, (_, ok) in METHODS.items() if ok) + " |",
        "|---|" + "---|" * sum(ok for _, ok in METHODS.values()),
    ]
    for d in DEGRADATIONS:
        cells = []
        for m, (_, ok) in METHODS.items():
            if ok:
                rms, frac, t = accuracy(m, d)
                cells.append(f"{rms:.4f} px, {frac:.0%}, {t * 1e3:.1f} ms")
        lines.append(f"| {d} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def error_split(degradation: str, parts: int = 16, films: int = 8) -> tuple[float, float, float]:
    """microvis_rs's centre error on ``parts`` parts of a degradation, each filmed ``films`` times
    (new noise, same part): (RMS of the per-part mean error, the bias; RMS scatter about it, the
    noise's share; mean RMS residual of the rim points about the fit), px."""
    bias2, scatter2, residual = [], [], []
    for part in range(parts):
        errors = []
        for film in range(films):
            rng = np.random.default_rng([99, part, DEGRADATIONS.index(degradation)])
            img, truth = degraded_ellipse(rng, degradation, noise_seed=1000 + film)
            f = mv.fit_ellipse(img, polarity="bright")
            errors.append([f.xc - truth[0], f.yc - truth[1]])
            residual.append(f.rms_px)
        e = np.array(errors)
        mean = e.mean(axis=0)
        bias2.append(mean @ mean)
        scatter2.append(((e - mean) ** 2).sum(axis=1).mean() * films / (films - 1))
    return math.sqrt(np.mean(bias2)), math.sqrt(np.mean(scatter2)), float(np.mean(residual))


def split_table() -> str:
    lines = ["| degradation | bias px | scatter px | rim residual px |", "|---|---|---|---|"]
    for d in DEGRADATIONS:
        bias, scatter, residual = error_split(d)
        lines.append(f"| {d} | {bias:.4f} | {scatter:.4f} | {residual:.4f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    print(split_table() if "--split" in sys.argv[1:] else table())
