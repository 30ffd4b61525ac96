"""The shipped experiment configuration example names every key, and every value is the default."""

import dataclasses
import tomllib
from importlib import resources

from microvis_rs.experiments.config import RunSettings, load_config
from microvis_rs.experiments.paper_experiments import EXPERIMENTS

EXAMPLE = resources.files("microvis_rs") / "rigs" / "experiment.example.toml"


def test_the_example_is_the_defaults_in_both_modes():
    with resources.as_file(EXAMPLE) as path:
        for quick in (False, True):
            example, defaults = load_config(path, quick=quick), load_config(None, quick=quick)
            assert example.run == defaults.run
            assert example.experiments == defaults.experiments
            assert example.enabled == defaults.enabled


def test_the_example_names_every_key():
    data = tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))
    assert set(data["run"]) == {f.name for f in dataclasses.fields(RunSettings)}
    assert set(data["experiment"]) == set(EXPERIMENTS)
    for table in data["experiment"].values():
        assert set(table) == {"kp", "ki", "stop_translation_um", "stop_rotation_deg", "enabled"}
