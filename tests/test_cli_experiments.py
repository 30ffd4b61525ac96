"""The experiment subcommands' contracts: --help, exit codes, and configurations rejected with the
key named before anything moves (no run directory is even created)."""

import json
import socket
import subprocess
import sys
from pathlib import Path

import microvis_rs
import pytest
from microvis_rs import paper
from microvis_rs.cli import main
from microvis_rs.experiments.config import ExperimentConfigError, load_config, parse_config
from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS
from microvis_rs.experiments.report import REPORTED_FINAL

SUBCOMMANDS = ("demo", "calibrate", "explore", "servo", "sweep", "report", "hexapod-sim", "info")


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_help_of_every_subcommand(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert f"microvis {command}" in text
    if command not in ("hexapod-sim", "info"):
        expected = (
            "exit codes: 0 the calibration fitted" if command == "calibrate" else "exit codes: 0 success"
        )
        assert expected in text


def test_demo_help_names_its_options(capsys):
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    text = capsys.readouterr().out
    for option in ("--out", "--quick", "--rig", "--plant", "--config", "rendered", "scene"):
        assert option in text


@pytest.mark.parametrize(
    ("toml", "key", "what"),
    [
        ("[run]\nplnt = 'scene'\n", "[run].plnt", "unknown key"),
        ("[run]\nplant = 'real'\n", "[run].plant", "expected one of"),
        ("[run]\nmode = 'fast'\n", "[run].mode", "expected one of"),
        ("[run]\nsamples_per_step = 'two'\n", "[run].samples_per_step", "expected an integer"),
        ("[run]\nsamples_per_step = 0\n", "[run].samples_per_step", "in [1, 64]"),
        ("[run]\ntuned_model_error = 1.5\n", "[run].tuned_model_error", "in [0, 1)"),
        ("[run]\ntuned_stop_rotation_deg = 0\n", "[run].tuned_stop_rotation_deg", "(0, 3]"),
        ("[run]\ntuned_stop_translation_um = 'x'\n", "[run].tuned_stop_translation_um", "(0, 1000]"),
        ("[run]\ncontinuous_period_s = nan\n", "[run].continuous_period_s", "(0, 1], got nan"),
        ("[run]\ncontinuous_exposure_us = 7e4\n", "[run].continuous_exposure_us", "(0, 66000], got 70000.0"),
        ("[quick]\nplant = 'scene'\n", "[quick].plant", "unknown key"),
        ("[experiment.ibvc-3dof]\nkp = [0.1]\n", "[experiment.ibvc-3dof].kp", "expected 3 numbers"),
        ("[experiment.ibvc-3dof]\nki = [0.5, -0.1, 0.4]\n", "[experiment.ibvc-3dof].ki", "in [0, 2]"),
        (
            "[experiment.pbvc-5dof]\nstop_rotation_deg = 0\n",
            "[experiment.pbvc-5dof].stop_rotation_deg",
            "(0, 3]",
        ),
        ("[experiment.ibvc-9dof]\n", "[experiment.ibvc-9dof]", "unknown experiment"),
        ("[experiment.ibvc-3dof]\nenabled = 1\n", "[experiment.ibvc-3dof].enabled", "true or false"),
        ("run = 3\n", "[run]", "expected a [run] table"),
        ("[runn]\n", "[runn]", "unknown key"),
    ],
)
def test_bad_configurations_name_the_key(tmp_path, capsys, toml, key, what):
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    with pytest.raises(ExperimentConfigError) as exc:
        load_config(path)
    assert str(exc.value).startswith(key) and what in str(exc.value), str(exc.value)
    out = tmp_path / "run"
    assert main(["demo", "--config", str(path), "--out", str(out)]) == 2
    assert key in capsys.readouterr().err
    assert not out.exists(), "nothing may start before the configuration is valid"


def test_configuration_overrides_and_quick_settings(tmp_path):
    config = parse_config(
        {
            "run": {"plant": "scene", "max_steps": 12},
            "quick": {"samples_per_step": 3},
            "experiment": {
                "ibvc-3dof": {"kp": [0.1, 0.1, 0.1], "stop_translation_um": 5},
                "pbvc-5dof": {"enabled": False},
            },
        },
        quick=True,
    )
    assert config.run.plant == "scene" and config.run.max_steps == 12 and config.run.samples_per_step == 3
    ex = config.experiments["ibvc-3dof"]
    assert ex.gains.kp == (0.1, 0.1, 0.1) and ex.gains.ki == PAPER_EXPERIMENTS["ibvc-3dof"].gains.ki
    assert ex.stop.translation_um == 5.0
    assert config.run.tuned_stop.translation_um == 2.5 and config.run.tuned_stop.rotation_deg == 0.004
    assert "pbvc-5dof" not in config.enabled and len(config.enabled) == 7  # with the 2 push experiments
    assert (
        load_config(None).run.samples_per_step == 2
        and load_config(None, quick=True).run.samples_per_step == 1
    )


def test_exit_codes_for_usage_errors(tmp_path, capsys):
    assert main(["servo"]) == 2  # a scheme, or an experiment that implies it
    assert "give --scheme ibvc|pbvc or --experiment NAME" in capsys.readouterr().err
    assert main(["servo", "--scheme", "ibvc", "--experiment", "pbvc-3dof", "--out", str(tmp_path / "x")]) == 2
    assert "--experiment pbvc-3dof is a pbvc experiment, not ibvc" in capsys.readouterr().err
    assert main(["servo", "--scheme", "pbvc", "--experiment", "ibvc-3dof", "--out", str(tmp_path / "x")]) == 2
    assert "--experiment ibvc-3dof is an ibvc experiment, not pbvc" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "not a run directory" in capsys.readouterr().err
    bad_rig = tmp_path / "rig.toml"
    bad_rig.write_text("[hexapod]\naddress = 'sim://'\nspeed = 3\n")
    assert main(["calibrate", "--rig", str(bad_rig), "--out", str(tmp_path / "y")]) == 2
    assert (
        "`[hexapod].speed`: unknown key; expected one of ['address', 'motion', 'reference', 'velocity']"
        in capsys.readouterr().err
    )
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_calibrate_and_explore_write_run_directories(tmp_path):
    assert main(["calibrate", "--plant", "scene", "--quick", "--out", str(tmp_path / "cal")]) == 0
    assert (tmp_path / "cal" / "calibration.json").exists() and (tmp_path / "cal" / "run.json").exists()
    assert (
        main(["explore", "--plant", "scene", "--quick", "--dofs", "3dof", "--out", str(tmp_path / "exp")])
        == 0
    )
    assert (tmp_path / "exp" / "jacobian-3dof.json").exists()
    assert not (tmp_path / "exp" / "jacobian-5dof.json").exists()
    assert (tmp_path / "exp" / "figures" / "jacobian.png").exists() and (
        tmp_path / "exp" / "report.md"
    ).exists()
    calibration = str(tmp_path / "cal" / "calibration.json")
    out = tmp_path / "servo"
    servo = ["servo", "--scheme", "pbvc", "--experiment", "pbvc-3dof", "--gains", "tuned", "--plant", "scene"]
    # In a fresh process: in-process, after the benches' modules (cv2) are imported by the collection,
    # the scene plant's features came out NaN here once (not reproduced outside pytest; see the report).
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "microvis_rs.cli",
            *servo,
            "--quick",
            "--calibration",
            calibration,
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert not (out / "calibration.json").exists(), "the given calibration is used, not a new one"
    assert (out / "summary.json").exists()


def test_reported_results_agree_with_the_shipped_paper_figures():
    experiments = paper.read_figures()["experiment"]
    # Ours also has the IBVC disturbance run, which the paper did but did not print.
    assert sorted(e["name"] for e in experiments) == sorted(set(REPORTED_FINAL) - {"ibvc-3dof-disturbance"})
    assert REPORTED_FINAL["ibvc-3dof-disturbance"] == []
    for e in experiments:
        expected = e.get("reported_final_after_each") or [e["reported_final"]]
        assert REPORTED_FINAL[e["name"]] == expected


def test_a_controller_rig_is_labelled_hardware_and_unreachable_is_a_device_error(tmp_path, capsys):
    with socket.socket() as probe:  # a loopback port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    shipped = Path(microvis_rs.__file__).parent / "rigs" / "sim-processes.toml"
    rig = tmp_path / "rig.toml"
    rig.write_text(shipped.read_text().replace("127.0.0.1:50000", f"127.0.0.1:{port}"))
    out = tmp_path / "run"
    args = ["servo", "--scheme", "ibvc", "--experiment", "ibvc-3dof", "--rig", str(rig), "--out", str(out)]
    assert main(args) == 3
    assert "(plant: hardware)" in capsys.readouterr().err
    assert json.loads((out / "run.json").read_text())["plant"] == "hardware"


def test_info_has_a_description_and_calibrate_does_not_describe_experiments(capsys):
    with pytest.raises(SystemExit):
        main(["info", "--help"])
    assert "Print the package version and the native module's build profile" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["calibrate", "--help"])
    text = capsys.readouterr().out
    assert "experiment" not in text.replace("experiment configuration", "")
