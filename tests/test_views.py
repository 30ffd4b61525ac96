"""What the microscopes see: the annotated views of a run, ``microvis snapshot`` and the live view."""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

import cv2
import matplotlib.image
import microvis_rs
import numpy as np
import pytest
from microvis_rs.cli import main
from microvis_rs.experiments.views import MICROSCOPES, TRACK_RANGE_PX, ViewTap, overlay
from microvis_rs.simulation.cameras import SimCamera
from microvis_rs.simulation.scene import Scene

POSE = [0.2, 0.0, 0.1, 0.1, 0.0, 0.2]


def triple(pose: list[float]) -> tuple[np.ndarray, ...]:
    scene = Scene()
    return tuple(SimCamera(scene, i, lambda: pose, seed=i).grab(1.0).image for i in (1, 2, 3))


@pytest.fixture(scope="module")
def images() -> tuple[np.ndarray, ...]:
    return triple(POSE)


def shapes_by_label(fit, previous=None):
    out: dict[str, list[np.ndarray]] = {}
    for shape in overlay(fit, previous):
        out.setdefault(shape.label, []).append(shape.points)
    return out


def test_the_ellipse_overlay_is_the_fitted_ellipse_with_its_axes(images):
    e = microvis_rs.fit_ellipse(images[0])
    shapes = shapes_by_label(e)
    x, y = shapes["ellipse"][0].T - np.array([[e.xc], [e.yc]])
    c, s = np.cos(e.theta), np.sin(e.theta)
    u, v = c * x + s * y, -s * x + c * y
    np.testing.assert_allclose((u / e.a) ** 2 + (v / e.b) ** 2, 1.0, atol=1e-9)
    major, minor = shapes["major axis"][0], shapes["minor axis"][0]
    assert np.linalg.norm(major[1] - major[0]) == pytest.approx(2 * e.a)
    assert np.linalg.norm(minor[1] - minor[0]) == pytest.approx(2 * e.b)
    np.testing.assert_allclose(shapes["centre"][0], [[e.xc, e.yc]])
    assert "tracking ROI" not in shapes  # a full-frame search has no band


def test_the_side_overlay_has_both_lines_the_end_edges_across_them_and_their_centre(images):
    side = microvis_rs.fit_side_view(images[1])
    shapes = shapes_by_label(side)
    for k, line in enumerate(side.lines, 1):
        np.testing.assert_allclose(shapes[f"line {k}"][0], np.array(line.span))
    for k in (1, 2):
        edge = shapes[f"end edge {k}"][0]
        # Each end edge runs from one silhouette line to the other through its fitted centre.
        assert abs(side.lines[0].distance(*edge[0])) < 1e-6 and abs(side.lines[1].distance(*edge[1])) < 1e-6
        centre = np.asarray(side.edges, float).reshape(2, 2)[k - 1]
        (dx, dy), (cx, cy) = edge[1] - edge[0], centre - edge[0]
        # The centre is on the edge (to the lines' slight non-parallelism: 0.0006 rad over 100 px).
        assert abs(dx * cy - dy * cx) / np.hypot(dx, dy) < 0.1
    np.testing.assert_allclose(shapes["end edges' centre"][0], [[side.x0, side.y0]])


def test_the_tracking_roi_is_the_band_about_the_previous_fit(images):
    e = microvis_rs.fit_ellipse(images[0])
    inner, outer = shapes_by_label(e, previous=e)["tracking ROI"]
    radius = np.linalg.norm(outer - [e.xc, e.yc], axis=1)
    assert radius.max() == pytest.approx(max(e.a, e.b) + TRACK_RANGE_PX, rel=1e-6)
    assert np.linalg.norm(inner - [e.xc, e.yc], axis=1).min() == pytest.approx(
        min(e.a, e.b) - TRACK_RANGE_PX, rel=1e-6
    )
    side = microvis_rs.fit_side_view(images[1])
    band = shapes_by_label(side, previous=side)["tracking ROI"]
    assert len(band) == 4
    assert sorted(abs(side.lines[0].distance(*b[0])) for b in band)[:2] == pytest.approx([TRACK_RANGE_PX] * 2)


def test_the_tap_keeps_the_first_and_last_triple_between_start_and_save(images, tmp_path):
    tap = ViewTap(microvis_rs.FeatureTracker())
    tap(*images)  # before start: not kept
    assert tap.first is None
    tap.start()
    later = triple([0.201, *POSE[1:]])
    first = tap(*images)
    last = tap(*later)
    assert tap.first.features is first and tap.latest.features is last
    assert tap.first.images[0] is images[0]  # the frame's own image, not a copy
    assert tap.latest.previous is not None  # tracked from the first one
    names = tap.save(tmp_path, "x")
    assert names == [f"x.{w}.{m}.png" for w in ("first", "last") for m in MICROSCOPES]
    png = matplotlib.image.imread(tmp_path / "x.last.m1.png")
    assert png.shape[1] == 700 and png.std() > 0.05
    assert tap.first is None and tap.save(tmp_path, "y") == []


def test_a_failed_triple_is_drawn_with_what_was_not_found(images, tmp_path):
    tap = ViewTap(microvis_rs.FeatureTracker())
    tap.start()
    blank = np.full_like(images[2], 90)
    with pytest.raises(microvis_rs.FeatureNotFound):
        tap(images[0], images[1], blank)
    views = tap.latest.views()
    assert [v.error is None for v in views] == [True, True, False]
    assert views[2].error.startswith("microscope 3 (end face): no target")
    assert len(tap.save(tmp_path, "z")) == 6


def test_snapshot_on_the_simulated_rig_writes_the_three_annotated_frames(tmp_path, capsys):
    assert main(["snapshot", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line.split() for line in out[1:17]}
    assert list(rows) == microvis_rs.FEATURE_NAMES
    assert all(float(r[2]) > 0 for r in rows.values())  # each feature with its std
    for m in MICROSCOPES:
        assert matplotlib.image.imread(tmp_path / f"snapshot.{m}.png").std() > 0.05
    record = json.loads((tmp_path / "snapshot.json").read_text())
    assert record["errors"] == [] and set(record["std"]) == set(microvis_rs.FEATURE_NAMES)
    assert record["features"]["x1"] == pytest.approx(float(rows["x1"][1]), abs=1e-4)


def test_snapshot_without_a_target_names_the_microscope_and_still_writes_its_frame(images, tmp_path, capsys):
    frames = tmp_path / "frames"
    for m, image in zip(MICROSCOPES, images, strict=True):
        (frames / m).mkdir(parents=True)
        cv2.imwrite(str(frames / m / "0.png"), np.full_like(image, 90) if m == "m2" else image)
    # The lab's rig file with recorded frames; its controller (nobody listens) is never opened.
    text = (Path(microvis_rs.__file__).parent / "rigs" / "sim-processes.toml").read_text()
    for n, m in enumerate(MICROSCOPES, 1):
        text = text.replace(f"sim://{n}?pose=tcp://127.0.0.1:50001", f"file://{frames / m}")
    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    assert main(["snapshot", "--rig", str(rig), "--out", str(tmp_path / "shot")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["microvis snapshot: microscope 2 (side view): side view: image is constant, no silhouette"]
    assert all((tmp_path / "shot" / f"snapshot.{m}.png").exists() for m in MICROSCOPES)


def test_a_bad_snapshot_rig_is_a_usage_error(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text("[hexapod]\naddress = 'sim://'\nspeed = 3\n")
    assert main(["snapshot", "--rig", str(rig), "--out", str(tmp_path / "shot")]) == 2
    assert "`[hexapod].speed`: unknown key" in capsys.readouterr().err
    assert not (tmp_path / "shot").exists()


@pytest.fixture(scope="module")
def servo_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "servo"
    args = ["servo", "--scheme", "ibvc", "--experiment", "ibvc-3dof", "--gains", "tuned", "--quick"]
    assert main([*args, "--live", str(out / "live.rrd"), "--out", str(out)]) == 0
    return out


def test_a_run_saves_first_and_last_views_and_links_them_from_the_report(servo_run):
    names = [f"ibvc-3dof.tuned.{w}.{m}.png" for w in ("first", "last") for m in MICROSCOPES]
    assert sorted(p.name for p in (servo_run / "views").iterdir()) == sorted(names)
    result = json.loads((servo_run / "results.jsonl").read_text().splitlines()[0])
    assert result["views"] == names
    report = (servo_run / "report.md").read_text()
    for name in names:
        assert f"(views/{name})" in report


def test_the_live_recording_has_every_step_of_every_entity(servo_run):
    from rerun.chunk import RrdReader

    rows: Counter[str] = Counter()
    for chunk in RrdReader(servo_run / "live.rrd").stream():
        if not chunk.is_static:
            assert "step" in chunk.timeline_names
            rows[chunk.entity_path] += chunk.num_rows
    iterations = json.loads((servo_run / "results.jsonl").read_text().splitlines()[0])["iterations"]
    prefix = "/ibvc-3dof/tuned"
    expected = [f"{prefix}/{m}/frame" for m in MICROSCOPES]
    expected += [f"{prefix}/m1/frame/ellipse", f"{prefix}/m2/frame/line", f"{prefix}/m3/frame/centre"]
    expected += [f"{prefix}/feature_error/{n}" for n in microvis_rs.FEATURE_NAMES]
    expected += [
        f"{prefix}/{k}/{d}" for k in ("pose_error", "estimated_error", "command") for d in "tx ty tz".split()
    ]
    assert {e: rows[e] for e in expected} == dict.fromkeys(expected, iterations)


def test_live_without_rerun_is_a_usage_error_before_anything_runs(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # as if the [viz] extra were missing
    out = tmp_path / "run"
    args = [
        "servo",
        "--scheme",
        "ibvc",
        "--plant",
        "scene",
        "--live",
        str(tmp_path / "x.rrd"),
        "--out",
        str(out),
    ]
    assert main(args) == 2
    assert 'needs rerun-sdk: pip install "microvis-rs[viz]"' in capsys.readouterr().err
    assert not out.exists()


def test_a_triple_lost_while_tracking_marks_the_microscope_its_message_names(images):
    from microvis_rs.experiments.views import Capture

    views = Capture(images, None, None, "microscope 2 (side view): lost in the tracking band").views()
    assert [v.error for v in views] == [None, "microscope 2 (side view): lost in the tracking band", None]
    assert all(v.fit is not None for v in views)  # the full-frame fits are still drawn
