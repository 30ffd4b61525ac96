"""The rig file: the shipped default, good files and bad files (errors name the key)."""

from __future__ import annotations

import copy
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from microvis_rs.errors import RigConfigError
from microvis_rs.io import load_rig, parse_rig


def sim_rig() -> dict[str, Any]:
    return tomllib.loads(resources.files("microvis_rs").joinpath("rigs/sim.toml").read_text())


def test_default_is_the_simulated_rig() -> None:
    rig = load_rig()
    assert rig.hexapod_address == "sim://"
    assert [c.address for c in rig.cameras.values()] == ["sim://1", "sim://2", "sim://3"]
    assert rig.safety.max_step_mm == 1.0 and rig.safety.max_step_deg == 0.5  # see the file's comment
    assert rig.safety.workspace["U"] == (-3.0, 3.0)
    assert rig.frame_timeout_s == 1.0


def test_a_real_rig_file(tmp_path: Path) -> None:
    path = tmp_path / "lab.toml"
    path.write_text(
        """
[hexapod]
address = "gcs+tcp://192.0.2.10:50000"
velocity = 0.5
[cameras.m1]
address = "genicam:///opt/producer.cti?serial=A1"
exposure_us = 5000
roi = [100, 0, 2048, 2048]
[cameras.m2]
address = "aravis://Basler-123"
gain_db = 0
[cameras.m3]
address = "file:///data/m3/*.png"
[target]
diameter_mm = 0.8
length_mm = 2.5
[safety]
max_step_mm = 0.05
max_step_deg = 0.1
max_velocity = 1.0
[safety.workspace]
Z = [-1, 1]
"""
    )
    rig = load_rig(path)
    assert rig.velocity == 0.5 and rig.reference is True
    assert rig.cameras["m1"].roi == (100, 0, 2048, 2048)
    assert rig.cameras["m1"].exposure_us == 5000.0
    assert rig.cameras["m2"].gain_db == 0.0
    assert rig.safety.workspace == {"Z": (-1.0, 1.0)}
    assert rig.safety.max_velocity == 1.0
    assert rig.target_diameter_mm == 0.8


def edit(path: tuple[str, ...], value: Any) -> dict[str, Any]:
    data = sim_rig()
    table = data
    for key in path[:-1]:
        table = table[key]
    if value is KeyError:
        del table[path[-1]]
    else:
        table[path[-1]] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (
            ("safety", "max_step_mm"),
            -1,
            r"\[safety\]\.max_step_mm: expected a number in \[0.0001, 5\] mm, got -1",
        ),
        (
            ("safety", "max_step_deg"),
            "0.1",
            r"\[safety\]\.max_step_deg: expected a number in \[0.0001, 10\] deg, got '0.1'",
        ),
        (("safety", "max_step_mm"), KeyError, r"\[safety\]\.max_step_mm: missing"),
        (
            ("safety", "frame_timeout_s"),
            float("nan"),
            r"\[safety\]\.frame_timeout_s: expected a number in \[0.05, 60\] s, got nan",
        ),
        (
            ("safety", "max_stp_mm"),
            1.0,
            r"`\[safety\]\.max_stp_mm`: unknown key; did you mean `max_step_mm`\?",
        ),
        (("safety", "workspace", "X"), [1, -1], r"\[safety.workspace\]\.X: expected \[min, max\]"),
        (("safety", "workspace", "Q"), [0, 1], r"`\[safety.workspace\]\.Q`: unknown key; expected one of"),
        (("hexapod", "address"), 5, r"\[hexapod\]\.address: expected an address"),
        (("hexapod", "reference"), "yes", r"\[hexapod\]\.reference: expected true or false"),
        (("hexapod", "velocity"), True, r"\[hexapod\]\.velocity: expected a number in .* mm/s, got True"),
        (("cameras", "m2"), KeyError, r"\[cameras\]\.m2: missing"),
        (("cameras", "m4"), {"address": "sim://1"}, r"`\[cameras\]\.m4`: unknown key"),
        (("cameras", "m1", "roi"), [0, 0, 10], r"\[cameras.m1\]\.roi: expected \[x, y, width, height\]"),
        (
            ("cameras", "m1", "exposure_us"),
            0,
            r"\[cameras.m1\]\.exposure_us: expected a number in \[1, 1e\+07\] us",
        ),
        (("target", "diameter_mm"), -0.1, r"\[target\]\.diameter_mm: expected a number in \[0.001, 100\] mm"),
        (("target",), KeyError, r"\[target\]: missing"),
        (("extra",), {}, r"`\[extra\]`: unknown key"),
    ],
)
def test_bad_rig_files_name_the_key(path: tuple[str, ...], value: Any, message: str) -> None:
    with pytest.raises(RigConfigError, match=message):
        parse_rig(edit(path, value), "bad.toml")


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(RigConfigError, match="cannot read rig file"):
        load_rig(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[hexapod\n")
    with pytest.raises(RigConfigError, match="not valid TOML"):
        load_rig(broken)


def test_validation_happens_before_anything_opens(monkeypatch: pytest.MonkeyPatch) -> None:
    import microvis_rs.io.rig as rig_module

    opened: list[str] = []
    monkeypatch.setattr(rig_module, "open_hexapod", lambda *a, **k: opened.append("hexapod"))
    data = copy.deepcopy(sim_rig())
    data["safety"]["max_step_mm"] = 0
    with pytest.raises(RigConfigError):
        parse_rig(data).open_hexapod()
    assert opened == []


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (
            ("safety", "max_step_mm"),
            1e9,
            r"max_step_mm: expected a number in \[0.0001, 5\] mm, got 1000000000.0",
        ),
        (
            ("safety", "max_step_mm"),
            5e-324,
            r"max_step_mm: expected a number in \[0.0001, 5\] mm, got 5e-324",
        ),
        (("safety", "frame_timeout_s"), 1e-300, r"frame_timeout_s: expected a number in \[0.05, 60\] s"),
        (("hexapod", "velocity"), 1e9, r"\[hexapod\]\.velocity: expected a number in \[0.0001, 10\] mm/s"),
        (
            ("cameras", "m1", "gain_db"),
            float("inf"),
            r"gain_db: expected a number in \[-50, 50\] dB, got inf",
        ),
        (("cameras", "m1", "roi"), [0, 0, 100, 100], r"\[cameras.m1\]\.roi: a sim:// camera has no roi"),
        (("cameras", "m2", "address"), "sim://4", r"\[cameras.m2\]\.address: sim://4: the simulated rig has"),
        (("cameras", "m2", "address"), "usb://2", r"\[cameras.m2\]\.address: .*unknown scheme 'usb'"),
        (
            ("cameras", "m3", "address"),
            "sim://3?drop_rate=nan",
            r"drop_rate='nan': expected a number in \[0, 1\]",
        ),
        (("cameras", "m3", "address"), "genicam://", r"expected genicam://PATH.cti"),
        (("hexapod", "address"), "gcs+tcp://192.0.2.1:50000;rm -rf /", r"\[hexapod\]\.address: .*spaces"),
        (
            ("hexapod", "address"),
            "gcs+tcp://192.0.2.1:99999",
            r"\[hexapod\]\.address: .*port in \[1, 65535\]",
        ),
        (
            ("hexapod", "address"),
            "gcs+tcp://192.0.2.1?timeout_ms=abc",
            r"timeout_ms='abc': expected an integer",
        ),
    ],
)
def test_absurd_values_and_hostile_addresses_are_refused_at_load(
    path: tuple[str, ...], value: Any, message: str
) -> None:
    with pytest.raises(RigConfigError, match=message):
        parse_rig(edit(path, value), "bad.toml")


def test_max_velocity_below_velocity_is_refused() -> None:
    data = edit(("hexapod", "velocity"), 2.0)
    data["safety"]["max_velocity"] = 1.0
    with pytest.raises(RigConfigError, match=r"velocity: 2.0 mm/s exceeds \[safety\]\.max_velocity = 1.0"):
        parse_rig(data)


def test_an_unknown_key_is_named_before_the_missing_key_it_displaced() -> None:
    data = sim_rig()
    data["safety"]["max_stepmm"] = data["safety"].pop("max_step_mm")
    with pytest.raises(
        RigConfigError, match=r"^`\[safety\]\.max_stepmm`: unknown key; did you mean `max_step_mm`\?"
    ):
        parse_rig(data)


def test_nested_and_non_utf8_files_are_one_line_errors(tmp_path: Path) -> None:
    nested = tmp_path / "nested.toml"
    nested.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(RigConfigError, match="nested too deeply") as caught:
        load_rig(nested)
    assert "\n" not in str(caught.value) and caught.value.__cause__ is None
    latin = tmp_path / "latin.toml"
    latin.write_bytes("# r\xe9glage\n".encode("latin-1"))
    with pytest.raises(RigConfigError, match=f"rig file '{latin}' is not UTF-8 text"):
        load_rig(latin)


def test_the_in_process_rigs_scene_table_and_the_scene_option() -> None:
    data = sim_rig()
    data["scene"] = {"preset": "realistic", "occlusion_fraction": 0.0, "noise": False}
    rig = parse_rig(data, "rig.toml")
    scene, camera = rig.simulated_scene()
    assert scene.occlusion_fraction == 0.0 and scene.vignetting == 0.3 and camera == {"noise": False}
    assert load_rig().simulated_scene()[0].vignetting == 0.0  # no [scene]: today's clean images
    assert load_rig().with_scene("realistic").simulated_scene()[0].occlusion_fraction == 0.15
    assert rig.with_scene("default").simulated_scene()[0].occlusion_fraction == 0.0  # the table still wins
    with pytest.raises(RigConfigError, match=r"^--scene: \[scene\].preset: expected one of"):
        load_rig().with_scene("studio")
    for table, message in (
        (
            {"vignetting": 1.5},
            r"^\[scene\].vignetting: expected a number in \[0, 1\), got 1.5 \(in rig.toml\)",
        ),
        ({"dust": 3}, r"^\[scene\].dust: unknown key"),
        ({"seed": 3}, r"^\[scene\]: `seed`: the in-process rig's noise is seeded by the experiment"),
    ):
        with pytest.raises(RigConfigError, match=message):
            parse_rig({**sim_rig(), "scene": table}, "rig.toml")
    real = sim_rig()
    real["hexapod"]["address"] = "gcs+tcp://192.0.2.10:50000"
    with pytest.raises(
        RigConfigError, match=r"^\[scene\]: a scene is rendered by the in-process simulated rig"
    ):
        parse_rig({**real, "scene": {"preset": "realistic"}}, "lab.toml")
    with pytest.raises(
        RigConfigError, match=r"^--scene: a scene is rendered by the in-process simulated rig"
    ):
        parse_rig(real, "lab.toml").with_scene("realistic")


def test_the_separate_process_rig_carries_the_emulators_motion_law() -> None:
    """sim-processes.toml's [hexapod.motion] is the hexapod-sim's default config: the law continuous
    mode's latency compensation plans with, and the command latency."""
    from microvis_rs.simulation.hexapod_emulator import HexapodConfig

    path = resources.files("microvis_rs").joinpath("rigs/sim-processes.toml")
    rig = load_rig(Path(str(path)))
    config = HexapodConfig()
    keys = ("acceleration_mm_s2", "jerk_mm_s3", "servo_overshoot", "servo_settling_time_s")
    assert rig.motion == {
        **{k: getattr(config, k) for k in (*keys, "rotation_deg_per_mm")},
        "command_delay_s": config.command_latency_s,
    }
    law, delay = rig.motion_law()
    assert delay == config.command_latency_s
    assert law.rotation_deg_per_mm == config.rotation_deg_per_mm
    assert law.servo_gain == pytest.approx((1 + config.servo_overshoot) / (1 - config.servo_overshoot))
    assert load_rig().motion is None and load_rig().motion_law() is None  # sim://: the emulator's own


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("servo_overshoot", 0.7, r"\[hexapod.motion\]\.servo_overshoot: expected a number in \[1e-06, 0.5\]"),
        ("jerk_mm_s", 1.0, r"`\[hexapod.motion\]\.jerk_mm_s`: unknown key; did you mean `jerk_mm_s3`\?"),
        ("acceleration_mm_s2", KeyError, r"\[hexapod.motion\]\.acceleration_mm_s2: missing"),
    ],
)
def test_a_bad_motion_table_names_the_key(key: str, value: Any, message: str) -> None:
    data = sim_rig()
    data["hexapod"]["motion"] = {
        "acceleration_mm_s2": 20.0,
        "jerk_mm_s3": 5000.0,
        "servo_overshoot": 0.05,
        "servo_settling_time_s": 0.03,
        "rotation_deg_per_mm": 1.375,
    }
    if value is KeyError:
        del data["hexapod"]["motion"][key]
    else:
        data["hexapod"]["motion"][key] = value
    with pytest.raises(RigConfigError, match=message):
        parse_rig(data, "bad.toml")
