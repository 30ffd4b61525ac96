"""The package's layers import one way: every import of every module, lazy ones included, points to
its own layer or one of those it may use (the allowed graph below), never up."""

import ast
from pathlib import Path

import microvis_rs
import pytest

PACKAGE = Path(microvis_rs.__file__).resolve().parent

#: Each module's layer: a subpackage by its name, a top-level module by its own.
LAYERS = {
    "microvis_rs._native": "core",
    "microvis_rs.errors": "core",
    "microvis_rs.clock": "core",
    "microvis_rs.paper": "core",
    "microvis_rs.vocabulary": "core",
    "microvis_rs.io": "io",
    "microvis_rs.simulation": "simulation",
    "microvis_rs.calibration": "calibration",
    "microvis_rs.servo": "servo",
    "microvis_rs": "package",  # the package's __init__: the native names, and the sim:// backends
    "microvis_rs.experiments": "experiments",
    "microvis_rs.cli": "cli",
}
#: The layers each layer may import (its own included).
ALLOWED = {
    "core": {"core"},
    "io": {"core", "io"},
    "simulation": {"core", "io", "simulation"},  # the sim:// backends implement io's interfaces
    "calibration": {"core", "io", "calibration"},
    "servo": {"core", "io", "calibration", "servo"},
    "package": {"core", "io", "simulation", "package"},
    "experiments": {"core", "io", "simulation", "calibration", "servo", "package", "experiments"},
    "cli": {"core", "io", "simulation", "calibration", "servo", "package", "experiments", "cli"},
}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    relative = Path(*name.split(".")).relative_to("microvis_rs")
    base = PACKAGE / relative
    return base.with_suffix(".py").exists() or (base / "__init__.py").exists() or name.endswith("._native")


def layer_of(module: str) -> str:
    name = module
    while name not in LAYERS:
        if "." not in name:
            raise AssertionError(f"{module}: no layer; add it to LAYERS in {__file__}")
        name = name.rpartition(".")[0]
    if name == "microvis_rs" and module != "microvis_rs":
        raise AssertionError(f"{module}: no layer; add it to LAYERS in {__file__}")
    return LAYERS[name]


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, module) of every import of the package in ``source``, wherever it stands."""
    found = []
    here = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "microvis_rs"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(here[: len(here) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base.split(".")[0] != "microvis_rs":
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.append((node.lineno, sub if is_module(sub) else base))
    return found


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    layer = layer_of(module)
    return [
        f"{module}:{line} imports {target} ({layer} -> {layer_of(target)})"
        for line, target in imported_modules(source, module, is_package)
        if layer_of(target) not in ALLOWED[layer]
    ]


def test_no_import_runs_up_the_layers():
    paths = sorted(PACKAGE.rglob("*.py"))
    assert len(paths) > 50
    edges, problems = 0, []
    for path in paths:
        module = module_name(path)
        source = path.read_text(encoding="utf-8")
        edges += len(imported_modules(source, module, path.name == "__init__.py"))
        problems += violations(source, module, path.name == "__init__.py")
    assert edges > 200
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    ("module", "source", "target"),
    [
        ("microvis_rs.io.camera", "def f():\n    from ..simulation import pose_channel\n", "simulation"),
        ("microvis_rs.io.hexapod", "from microvis_rs.servo import rig\n", "servo"),
        ("microvis_rs.simulation.scene", "from ..experiments import report\n", "experiments"),
        ("microvis_rs.servo.loop", "from .. import __version__\n", "package"),
        ("microvis_rs.vocabulary", "from .io import camera\n", "io"),
    ],
)
def test_an_import_up_the_layers_is_found(module, source, target):
    (problem,) = violations(source, module)
    assert problem.endswith(f"-> {target})"), problem


def test_every_module_has_a_layer():
    with pytest.raises(AssertionError, match=r"microvis_rs\.newmodule: no layer"):
        layer_of("microvis_rs.newmodule")


def test_no_module_imports_a_private_name_of_another():
    """A name shared between modules is public (``_native`` is the extension module itself)."""
    private = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                names = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                private += [f"{module_name(path)}:{node.lineno} imports {n}" for n in names if n != "_native"]
    assert not private, "\n".join(private)
