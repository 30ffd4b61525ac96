"""The package imports, reports its build and exposes its command line."""

import importlib.metadata
import subprocess
import sys
import tomllib
from pathlib import Path

import microvis_rs

ROOT = Path(__file__).resolve().parents[1]


def test_version_and_profile_are_exposed():
    assert microvis_rs.__version__ == "0.1.0"
    assert microvis_rs.BUILD_PROFILE in {"release", "debug"}


def test_the_version_has_one_source_cargo_toml():
    cargo = tomllib.loads((ROOT / "Cargo.toml").read_text(encoding="utf-8"))
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert "version" not in project and project["dynamic"] == ["version"]  # maturin takes Cargo's
    version = cargo["workspace"]["package"]["version"]
    assert microvis_rs.__version__ == version == importlib.metadata.version("microvis-rs")


def test_exceptions_have_the_documented_bases():
    assert issubclass(microvis_rs.FeatureNotFound, RuntimeError)
    assert issubclass(microvis_rs.SafetyError, RuntimeError)


def test_console_script_prints_the_version():
    out = subprocess.run(
        [sys.executable, "-m", "microvis_rs.cli", "info"], capture_output=True, text=True, check=True
    )
    assert "microvis_rs 0.1.0" in out.stdout


def test_cli_without_a_command_prints_help_and_fails():
    out = subprocess.run([sys.executable, "-m", "microvis_rs.cli"], capture_output=True, text=True)
    assert out.returncode == 2
    assert "usage: microvis" in out.stdout


def _recipes(makefile: str) -> dict[str, list[str]]:
    recipes: dict[str, list[str]] = {}
    target = None
    for line in makefile.splitlines():
        if line.startswith("\t") and target:
            recipes[target].append(line.strip())
        elif line and not line.startswith(("#", ".", " ")) and line.endswith(":"):
            target = line[:-1]
            recipes[target] = []
    return recipes


def test_the_makefile_runs_what_ci_runs():
    recipes = _recipes((ROOT / "Makefile").read_text(encoding="utf-8"))
    assert sorted(recipes) == ["bench", "ci", "develop", "fmt", "lint", "test"]
    ci = {line.strip() for line in (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()}
    for target in ("lint", "test"):
        missing = [command for command in recipes[target] if command not in ci]
        assert recipes[target] and not missing, (target, missing)
    assert recipes["ci"] == ["bash .ci/run"]
