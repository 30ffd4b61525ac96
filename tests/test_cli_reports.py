"""The commands' reports and lines as a lab sees them: the hardware path (the emulator in its own
process, reached over GCS, no ground truth) and the calibration report."""

from __future__ import annotations

import io
import json
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from emulator_fixtures import EmulatorProcess
from microvis_rs.calibration import Calibration
from microvis_rs.cli import main
from microvis_rs.experiments.figures import calibration_residuals


@pytest.fixture(scope="module")
def hardware_run(
    emulator_process: EmulatorProcess, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, str, str]:
    """``microvis servo`` on the shipped separate-process rig: the hardware path."""
    text = resources.files("microvis_rs").joinpath("rigs/sim-processes.toml").read_text(encoding="utf-8")
    address = "{}:{}".format(*emulator_process.gcs)
    text = text.replace("127.0.0.1:50000", address).replace(
        "tcp://127.0.0.1:50001", emulator_process.pose_url
    )
    folder = tmp_path_factory.mktemp("hardware")
    rig = folder / "rig.toml"
    rig.write_text(text)
    out = folder / "run"
    capture = pytest.MonkeyPatch()  # capsys is function-scoped
    err = io.StringIO()
    capture.setattr(sys, "stderr", err)
    try:
        args = [
            "servo",
            "--rig",
            str(rig),
            "--scheme",
            "ibvc",
            "--experiment",
            "ibvc-3dof",
            "--gains",
            "tuned",
        ]
        code = main([*args, "--quick", "--out", str(out)])
    finally:
        capture.undo()
    assert code == 0, err.getvalue()
    return out, err.getvalue(), address


def test_the_hardware_lines_show_the_estimated_error_and_pos_never_none(hardware_run):
    out, err, _ = hardware_run
    assert "None" not in err
    line = next(x for x in err.splitlines() if "ibvc-3dof (tuned gains): converged" in x)
    assert "estimated error [" in line and "(no ground truth)" in line and "final POS? [" in line
    result = json.loads((out / "results.jsonl").read_text().splitlines()[0])
    assert result["final_error_um"] == [None, None, None]  # JSON null: nothing is made up
    estimated = np.array(result["estimated_error_um"])
    assert np.all(np.abs(estimated) <= result["stop"]["translation_um"])  # it converged on what it sees
    assert f"[{result['estimated_error_um'][0]:+.3f}," in line
    assert len(result["final_position"]) == 6


def test_the_hardware_report_has_its_title_plant_and_no_ground_truth(hardware_run):
    out, _, address = hardware_run
    report = (out / "report.md").read_text()
    assert "None" not in report
    assert report.startswith("# microvis servo report\n")
    assert f"- plant: **hardware** (GCS at gcs+tcp://{address}" in report
    assert "No ground truth on this rig" in report and "signed ground truth" not in report
    results = report.split("## Results")[1].split("## Versus the paper")[0]
    assert "| estimated final error (um) |" in results and "| final pose POS? (mm, deg) |" in results
    row = next(x for x in results.splitlines() if x.startswith("| ibvc-3dof | tuned | yes |"))
    result = json.loads((out / "results.jsonl").read_text().splitlines()[0])
    assert "[" + ", ".join(f"{v:+.4f}" for v in result["final_position"]) + "]" in row
    # The views of the hardware path are its own frames.
    assert len(list((out / "views").glob("ibvc-3dof.tuned.*.png"))) == 6
    assert "(views/ibvc-3dof.tuned.last.m2.png)" in report


def test_calibrate_writes_a_calibration_report_with_its_figure(tmp_path):
    out = tmp_path / "cal"
    assert main(["calibrate", "--plant", "scene", "--quick", "--out", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert report.startswith("# microvis calibrate report\n") and "None" not in report
    assert "## Results" not in report and "signed ground truth" not in report
    calibration = Calibration.load(out / "calibration.json")
    for name, camera in calibration.cameras.items():
        assert f"| {name} | {camera.theta_deg:.3f} | {camera.rms_px:.3f} |" in report
    assert (
        "![calibration](figures/calibration.png)" in report and (out / "figures" / "calibration.png").exists()
    )
    observed = json.loads((out / "calibration-points.json").read_text())
    for name, camera in calibration.cameras.items():
        points = np.array(observed[name]["points_mm"])
        assert points.shape == (camera.points, 3)
        plane, _ = calibration_residuals(camera, points, np.array(observed[name]["pixels"]))
        # The points behind the plane: their distances are the fit's own residuals.
        assert np.sqrt(np.mean(plane**2)) == pytest.approx(camera.plane_rms_mm * 1e3, rel=1e-6, abs=1e-9)
