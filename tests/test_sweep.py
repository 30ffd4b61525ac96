"""The robustness sweep and the sensitivity runs (``microvis sweep``): the fast scene plant with 50
poses, six poses on the rendered plant, and (slow) the full sweep on the rendered plant."""

import json
import subprocess
import sys

import numpy as np
import pytest
from microvis_rs.experiments.paper_experiments import EXPERIMENTS
from microvis_rs.experiments.sweep import (
    GOAL_DEG,
    GOAL_UM,
    START_BOX,
    in_depth_of_field,
    random_starts,
    sweep_statistics,
)
from microvis_rs.simulation.scene import Scene
from microvis_rs.vocabulary import POSE_KEYS

CLI = [sys.executable, "-m", "microvis_rs.cli"]


def _sweep(out, *args, timeout):
    return subprocess.run(
        [*CLI, "sweep", "--out", str(out), *args], capture_output=True, text=True, timeout=timeout
    )


def _check_sweep_run(out, poses):
    rows = [json.loads(line) for line in (out / "sweep.jsonl").read_text().splitlines()]
    sweep = [r for r in rows if r["kind"] == "sweep"]
    assert len(sweep) == 2 * poses
    scene = Scene(rim_irregularity_mm=0.0)
    starts = {tuple(r["start"]) for r in sweep}
    assert len(starts) == poses, "both schemes start from the same poses, all distinct"
    for start in starts:
        assert in_depth_of_field(scene, np.array(start))
        for key, (lo, hi) in START_BOX.items():
            assert lo <= start[POSE_KEYS.index(key)] <= hi
    stats = sweep_statistics(rows)
    assert sorted(stats) == ["ibvc-5dof", "pbvc-5dof"]
    for s in stats.values():
        assert s["runs"] == poses and s["successes"] == poses, s
        d = s["distribution"]
        for axis in ("tx_um", "ty_um", "tz_um"):
            assert d[axis]["median"] <= d[axis]["p95"] <= d[axis]["max"] <= GOAL_UM
        for axis in ("rx_deg", "rz_deg"):
            assert d[axis]["max"] <= GOAL_DEG
        assert d["iterations"]["max"] <= 6
    sensitivity = {r["case"]: r for r in rows if r["kind"] == "sensitivity"}
    assert sorted(sensitivity) == [
        "calibration-x0.95",
        "calibration-x1.05",
        "jacobian-elements-10pct",
        "jacobian-x0.9",
        "jacobian-x1.1",
    ]
    assert all(r["success"] for r in sensitivity.values()), sensitivity
    report = (out / "report.md").read_text()
    assert "## Robustness sweep and sensitivity" in report and f"| ibvc-5dof | {poses}/{poses} |" in report
    assert (out / "figures" / "sweep.png").stat().st_size > 10_000
    assert len(list((out / "logs").glob("sweep.*.jsonl"))) == len(rows)


def test_random_starts_are_seeded_and_inside_the_depth_of_field():
    scene = Scene(rim_irregularity_mm=0.0)
    a, b = random_starts(scene, 20, seed=3), random_starts(scene, 20, seed=3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, random_starts(scene, 20, seed=4))
    assert all(in_depth_of_field(scene, p) for p in a)
    # The paper's start pose is outside microscope 1's and 3's 0.43 mm depth of field (Y = 0.3 mm).
    assert not in_depth_of_field(scene, np.array(EXPERIMENTS["ibvc-5dof"].start))
    with pytest.raises(ValueError, match="poses"):
        random_starts(scene, 0, seed=0)


def test_fifty_poses_on_the_scene_plant(tmp_path):
    out = tmp_path / "sweep"
    done = _sweep(out, "--plant", "scene", "--quick", "--poses", "50", timeout=120)
    assert done.returncode == 0, done.stderr
    _check_sweep_run(out, 50)
    assert "sweep ibvc-5dof: 50/50 within the goal" in done.stderr


def test_bad_pose_count_is_a_usage_error(tmp_path):
    done = _sweep(tmp_path / "x", "--poses", "0", timeout=30)
    assert done.returncode == 2 and "--poses" in done.stderr
    assert not (tmp_path / "x").exists()


def test_six_poses_on_the_rendered_plant(tmp_path):
    """The sweep's claim in small on the rendered plant: six seeded starts, both schemes, through
    images, features, the GCS emulator and a calibration from the rendered sphere's pixels (about
    25 s); every run within 3 um / 0.005 deg in at most 6 iterations, as the 50-pose sweep claims."""
    out = tmp_path / "sweep"
    done = _sweep(out, "--quick", "--poses", "6", timeout=300)
    assert done.returncode == 0, done.stderr
    _check_sweep_run(out, 6)
    assert json.loads((out / "run.json").read_text())["calibration"]["source"] == "sim-rendered"
    assert "sweep pbvc-5dof: 6/6 within the goal" in done.stderr


@pytest.mark.slow
def test_full_sweep_on_the_rendered_plant(tmp_path):
    out = tmp_path / "sweep"
    done = _sweep(out, "--poses", "50", timeout=1200)
    assert done.returncode == 0, done.stderr
    _check_sweep_run(out, 50)
