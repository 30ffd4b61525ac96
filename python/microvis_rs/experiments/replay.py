"""Record the frames a run measured, and replay the feature pipeline on them offline.

``--record-frames`` (demo, servo, explore) keeps every triple the servo's feature tracker measures
in ``RUN_DIR/frames/``: the three images as uncompressed TIFFs (lossless, 8 or 16 bit as grabbed; a
PNG's compression took ~0.4 s an image, stolen from the servo), and one line per triple in
``frames.jsonl`` with each frame's timestamp, index, camera and metadata, the image's SHA-256, the
tracking state (tracked from the previous triple, or a full-frame search after a start, reset or
loss), the tracker's options, and the features measured (``s``, ``std`` as exact hexadecimal floats,
the views searched again) or the ``FeatureNotFound``
message. The clear-plane calibration's sphere frames are not the feature pipeline's and are not kept.

``microvis replay RUN_DIR`` (:func:`replay`) plays the images back through ``file://`` cameras into a
new tracker with the recorded options and tracking state, and compares every result with the
recorded one bit for bit: a frame whose file changed, a feature value, its std, a view searched
again, a fit that failed or succeeded differently.
"""

from __future__ import annotations

import hashlib
import json
import math
import queue
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import microvis_rs

from .. import __version__
from .._native import BUILD_PROFILE
from ..servo.log import jsonable
from ..vocabulary import FEATURE_NAMES

FRAMES_DIR = "frames"
FRAMES_FILE = "frames.jsonl"
FRAMES_FORMAT = "microvis-frames"
MICROSCOPES = ("m1", "m2", "m3")


class ReplayError(Exception):
    """A run directory that cannot be replayed (no recorded frames, a bad or incomplete recording)."""


def _hex(values: Any) -> list[str]:
    return [float(v).hex() for v in np.asarray(values, float).ravel()]


def _digest(image: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(image).tobytes()).hexdigest()


def _frame_meta(frame: Any) -> dict[str, Any]:
    return {
        "timestamp": frame.timestamp,
        "index": frame.index,
        "camera": frame.camera,
        "meta": {k: v for k, v in frame.meta.items() if isinstance(v, int | float | str | list | np.ndarray)},
    }


def features_record(features: Any) -> dict[str, Any]:
    """What is compared of one measured triple, exactly."""
    return {"s": _hex(features.s), "std": _hex(features.std), "reacquired": list(features.reacquired)}


class FrameRecorder:
    """A feature tracker (``update``, ``last``, ``reset``) that records every triple it measures
    into ``folder`` (see the module doc); a :class:`~microvis_rs.servo.HexapodRig` hands it the
    frames first (its ``on_frames``). Files are written by one background thread, in order;
    :meth:`close` waits for them. ``label`` (e.g. the step log's name) is noted with each triple."""

    def __init__(self, folder: str | Path, tracker: Any, options: Mapping[str, Any]) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.tracker = tracker
        self.label = ""
        self.count = 0
        self._frames: Sequence[Any] | None = None
        self._file = (self.folder / FRAMES_FILE).open("w", encoding="utf-8")
        self._queue: queue.Queue[tuple[list[np.ndarray], dict[str, Any]] | None] = queue.Queue(maxsize=8)
        self._error: BaseException | None = None
        self._write_line(
            {
                "kind": "header",
                "format": FRAMES_FORMAT,
                "version": 1,
                "software_version": __version__,
                "native_build": BUILD_PROFILE,
                "tracker": dict(options),
            }
        )
        self._writer = threading.Thread(target=self._write_loop, name="frame recorder", daemon=True)
        self._writer.start()

    @property
    def last(self) -> Any:
        return self.tracker.last

    def reset(self) -> None:
        self.tracker.reset()

    def frames(self, frames: Sequence[Any]) -> None:
        """The frames of the next :meth:`update` (their timestamps and metadata are recorded)."""
        self._frames = frames

    def update(self, img1: np.ndarray, img2: np.ndarray, img3: np.ndarray) -> Any:
        images = [img1, img2, img3]
        frames, self._frames = self._frames, None
        index, self.count = self.count, self.count + 1
        record: dict[str, Any] = {
            "kind": "triple",
            "index": index,
            "label": self.label,
            "tracked": self.tracker.last is not None,
            "frames": [
                {"file": f"{index:06d}.{m}.tif", **({} if frames is None else _frame_meta(f))}
                for m, f in zip(MICROSCOPES, frames or [None] * 3, strict=True)
            ],
        }
        try:
            features = self.tracker.update(img1, img2, img3)
        except microvis_rs.FeatureNotFound as exc:
            record["error"] = str(exc)
            self._put(images, record)
            raise
        record["features"] = features_record(features)
        self._put(images, record)
        return features

    def _put(self, images: list[np.ndarray], record: dict[str, Any]) -> None:
        if self._error is not None:
            raise OSError(f"recording the frames in {self.folder} failed: {self._error}") from self._error
        self._queue.put((images, record))

    def _write_line(self, record: Mapping[str, Any]) -> None:
        self._file.write(json.dumps(jsonable(record), allow_nan=False) + "\n")
        self._file.flush()

    def _write_loop(self) -> None:
        import cv2

        while (item := self._queue.get()) is not None:
            if self._error is not None:
                continue
            images, record = item
            try:
                for image, entry in zip(images, record["frames"], strict=True):
                    entry.update(sha256=_digest(image), dtype=str(image.dtype), shape=list(image.shape))
                    path = self.folder / entry["file"]
                    if not cv2.imwrite(str(path), image, [cv2.IMWRITE_TIFF_COMPRESSION, 1]):
                        raise OSError(f"cannot write {path}")
                self._write_line(record)
            except BaseException as exc:  # noted, raised by the next update or by close()
                self._error = exc

    def close(self) -> None:
        """Write what is queued and close the file (idempotent); raises a failed write."""
        if self._writer.is_alive():
            self._queue.put(None)
            self._writer.join()
        if not self._file.closed:
            self._file.close()
        if self._error is not None:
            error, self._error = self._error, None
            raise OSError(f"recording the frames in {self.folder} failed: {error}") from error


# -- replay -------------------------------------------------------------------------------------


@dataclass
class Difference:
    """One recorded triple whose replay differs; ``what``: one line per difference."""

    index: int
    label: str
    what: list[str] = field(default_factory=list)


@dataclass
class ReplayResult:
    triples: int
    differences: list[Difference]
    header: dict[str, Any]

    @property
    def identical(self) -> bool:
        return not self.differences


def read_recording(run_dir: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The header and the triples of ``RUN_DIR/frames/frames.jsonl``; :class:`ReplayError` says what
    is wrong with a directory that has none or a damaged one."""
    run = Path(run_dir)
    if not run.is_dir():
        raise ReplayError(f"{run}: not a directory")
    path = run / FRAMES_DIR / FRAMES_FILE
    if not path.is_file():
        raise ReplayError(
            f"{run}: no recorded frames ({FRAMES_DIR}/{FRAMES_FILE} is missing); "
            "record them with --record-frames (demo, servo, explore)"
        )
    lines = path.read_text(encoding="utf-8").splitlines()
    try:
        records = [json.loads(line) for line in lines if line.strip()]
    except json.JSONDecodeError as exc:
        raise ReplayError(f"{path}: line {exc.lineno} is not JSON: {exc.msg}") from None
    if not records or records[0].get("kind") != "header" or records[0].get("format") != FRAMES_FORMAT:
        raise ReplayError(f"{path}: not a {FRAMES_FORMAT} recording (its first line is not its header)")
    triples = [r for r in records[1:] if r.get("kind") == "triple"]
    for k, record in enumerate(triples):
        if record.get("index") != k or len(record.get("frames", ())) != 3:
            raise ReplayError(f"{path}: triple {k} is missing or damaged (got index {record.get('index')})")
    return records[0], triples


def _compare(recorded: Mapping[str, Any], replayed: Mapping[str, Any]) -> list[str]:
    what = []
    for key, names in (("s", FEATURE_NAMES), ("std", [f"std {n}" for n in FEATURE_NAMES])):
        for name, a, b in zip(names, recorded[key], replayed[key], strict=True):
            if a != b:
                ra, rb = float.fromhex(a), float.fromhex(b)
                delta = rb - ra if math.isfinite(ra) and math.isfinite(rb) else math.nan
                what.append(f"{name}: recorded {ra!r}, replayed {rb!r} ({delta:+.3g})")
    for m, a, b in zip(MICROSCOPES, recorded["reacquired"], replayed["reacquired"], strict=True):
        if a != b:
            searched = {True: "searched the whole frame", False: "tracked"}
            what.append(f"{m}: recorded {searched[a]}, replayed {searched[b]}")
    return what


def _outcome(result: Mapping[str, Any] | str) -> str:
    return f"FeatureNotFound: {result}" if isinstance(result, str) else "the features found"


def _cameras(folder: Path, triples: Sequence[Mapping[str, Any]]) -> list[Any]:
    """One ``file://`` camera per microscope over the recorded images, checked against the record."""
    from ..io.camera import open_camera

    cameras: list[Any] = []
    try:
        for k, m in enumerate(MICROSCOPES):
            expected = [str(folder / t["frames"][k]["file"]) for t in triples]
            missing = [p for p in expected if not Path(p).is_file()]
            if missing:
                raise ReplayError(
                    f"{folder}: {len(missing)} recorded {m} frame(s) missing, the first {missing[0]}"
                )
            camera = open_camera(f"file://{folder}/*.{m}.tif")
            if list(camera.paths) != expected:  # type: ignore[attr-defined]
                camera.close()
                raise ReplayError(f"{folder}: {m} frames that the recording does not list")
            cameras.append(camera)
    except BaseException:
        for camera in cameras:
            camera.close()
        raise
    return cameras


def replay(run_dir: str | Path) -> ReplayResult:
    """Re-run the feature pipeline on the frames recorded in ``run_dir`` (see the module doc)."""
    header, triples = read_recording(run_dir)
    folder = Path(run_dir) / FRAMES_DIR
    try:
        tracker = microvis_rs.FeatureTracker(**header.get("tracker", {}))
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"{folder / FRAMES_FILE}: recorded tracker options not usable: {exc}") from exc
    differences = []
    cameras = _cameras(folder, triples) if triples else []
    try:
        for record in triples:
            images = [camera.grab(10.0).image for camera in cameras]
            what = []
            for m, image, entry in zip(MICROSCOPES, images, record["frames"], strict=True):
                if _digest(image) != entry.get("sha256"):
                    what.append(f"{m}: the frame {entry['file']} is not the one recorded (SHA-256 differs)")
            if not record["tracked"]:
                tracker.reset()
            elif tracker.last is None:
                what.append("tracking: recorded as tracked from the previous triple, the replay had none")
            try:
                replayed: dict[str, Any] | str = features_record(tracker.update(*images))
            except microvis_rs.FeatureNotFound as exc:
                replayed = str(exc)
            recorded: dict[str, Any] | str = record["features"] if "features" in record else record["error"]
            if isinstance(recorded, str) or isinstance(replayed, str):
                if recorded != replayed:
                    what.append(f"fit: recorded {_outcome(recorded)}, replayed {_outcome(replayed)}")
            else:
                what += _compare(recorded, replayed)
            if what:
                differences.append(Difference(record["index"], record.get("label", ""), what))
    finally:
        for camera in cameras:
            camera.close()
    return ReplayResult(len(triples), differences, header)


def report_lines(result: ReplayResult, limit: int = 20) -> list[str]:
    """The replay's outcome for a terminal: a summary, then each differing triple (the first ``limit``)."""
    header = result.header
    version = ""
    if (header.get("software_version"), header.get("native_build")) != (__version__, BUILD_PROFILE):
        version = (
            f" (recorded with microvis_rs {header.get('software_version')} "
            f"({header.get('native_build')}), replayed with {__version__} ({BUILD_PROFILE}))"
        )
    if result.identical:
        return [f"replay: {result.triples} triples, features identical bit for bit{version}"]
    lines = [
        f"replay: {len(result.differences)} of {result.triples} triples differ from the recording{version}"
    ]
    for difference in result.differences[:limit]:
        where = f" ({difference.label})" if difference.label else ""
        lines.append(f"triple {difference.index}{where}:")
        lines += [f"  {w}" for w in difference.what]
    if len(result.differences) > limit:
        lines.append(f"... and {len(result.differences) - limit} more triples")
    return lines
