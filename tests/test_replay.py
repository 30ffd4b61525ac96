"""Recorded frames (--record-frames) and `microvis replay`: the same features bit for bit, a tampered
frame reported as a mismatch, a bad run directory refused with a clear message."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from microvis_rs.cli import main
from microvis_rs.experiments.replay import FRAMES_FILE, ReplayError, replay, report_lines


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short rendered run (IBVC 3 DOF, tuned gains, quick) with its frames recorded."""
    out = tmp_path_factory.mktemp("replay") / "run"
    argv = ["servo", "--experiment", "ibvc-3dof", "--gains", "tuned", "--quick", "--record-frames"]
    assert main([*argv, "--out", str(out)]) == 0
    return out


def triples(run):
    lines = (run / "frames" / FRAMES_FILE).read_text(encoding="utf-8").splitlines()
    return [json.loads(line) for line in lines[1:]]


def test_the_recording_holds_every_measured_triple_with_its_metadata(recorded):
    records = triples(recorded)
    steps = sum(
        1
        for log in (recorded / "logs").glob("ibvc-3dof.tuned.*.jsonl")
        for line in log.read_text(encoding="utf-8").splitlines()
        if json.loads(line).get("kind") == "step"
    )
    servo = [r for r in records if r["label"].startswith("logs/ibvc-3dof.tuned")]
    assert len(servo) == steps  # samples_per_step 1 under --quick: one triple per step
    assert records[0]["label"].startswith("teach") and not records[0]["tracked"]
    assert any(r["tracked"] for r in records)
    for record in records:
        assert [f["camera"] for f in record["frames"]] == ["sim://1", "sim://2", "sim://3"]
        for frame in record["frames"]:
            assert frame["meta"]["exposure_end"] > frame["meta"]["exposure_start"]
            image = cv2.imread(str(recorded / "frames" / frame["file"]), cv2.IMREAD_UNCHANGED)
            assert image.dtype == np.uint8 and list(image.shape) == frame["shape"] == [2048, 2448]
        assert len(record["features"]["s"]) == 16


def test_replay_gives_the_recorded_features_bit_for_bit(recorded, capsys):
    result = replay(recorded)
    assert result.triples == len(triples(recorded)) and result.identical
    assert main(["replay", str(recorded)]) == 0
    assert "features identical bit for bit" in capsys.readouterr().out


def test_a_tampered_frame_is_reported_as_a_mismatch(recorded, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(recorded, run)
    record = triples(run)[3]
    s = np.array([float.fromhex(v) for v in record["features"]["s"]])
    path = run / "frames" / record["frames"][0]["file"]
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    x, y = int(s[0] + s[2] * np.cos(s[4])), int(s[1] + s[2] * np.sin(s[4]))  # on microscope 1's rim
    image[y - 3 : y + 4, x - 3 : x + 4] = 255
    cv2.imwrite(str(path), image)
    result = replay(run)
    assert [d.index for d in result.differences][:1] == [3]
    what = result.differences[0].what
    assert what[0] == f"m1: the frame {path.name} is not the one recorded (SHA-256 differs)"
    assert any(w.startswith(("x1:", "y1:", "a1:", "b1:", "theta1:")) for w in what), what
    assert main(["replay", str(run)]) == 1
    out = capsys.readouterr().out
    assert f"of {result.triples} triples differ from the recording" in out and "triple 3 (" in out


def test_a_bad_run_directory_is_refused_with_a_clear_error(recorded, tmp_path, capsys):
    assert main(["replay", str(tmp_path / "missing")]) == 2
    assert "missing: not a directory" in capsys.readouterr().err
    assert main(["replay", str(tmp_path)]) == 2
    assert "no recorded frames (frames/frames.jsonl is missing); record them with --record-frames" in (
        capsys.readouterr().err
    )
    run = tmp_path / "run"
    shutil.copytree(recorded, run)
    first = run / "frames" / triples(run)[0]["frames"][1]["file"]
    first.unlink()
    with pytest.raises(ReplayError, match=r"1 recorded m2 frame\(s\) missing, the first .*000000\.m2\.tif"):
        replay(run)
    (run / "frames" / FRAMES_FILE).write_text('{"kind": "step"}\n', encoding="utf-8")
    assert main(["replay", str(run)]) == 2
    assert "not a microvis-frames recording" in capsys.readouterr().err


def test_a_failed_fit_is_recorded_and_replayed_as_the_same_failure(tmp_path):
    import microvis_rs
    from microvis_rs.experiments.replay import FrameRecorder

    recorder = FrameRecorder(tmp_path / "frames", microvis_rs.FeatureTracker(range_px=4.0), {"range_px": 4.0})
    blank = np.full((64, 80), 40, np.uint8)
    with pytest.raises(microvis_rs.FeatureNotFound) as lost:
        recorder.update(blank, blank, blank)
    recorder.close()
    assert triples(tmp_path)[0]["error"] == str(lost.value)
    result = replay(tmp_path)
    assert result.identical and report_lines(result) == ["replay: 1 triples, features identical bit for bit"]


def test_recording_frames_needs_images():
    assert main(["servo", "--scheme", "ibvc", "--plant", "scene", "--record-frames"]) == 2
