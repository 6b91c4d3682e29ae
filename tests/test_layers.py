"""Dependency direction between the layers (DEVELOPERS.md, style anchors): checked on the import graph."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> the top-level packages it must never import
FORBIDDEN = {
    "controlcore": {"backend", "db", "web", "drivers"},
    "drivers": {"backend", "db", "web"},
    "db": {"controlcore", "drivers", "backend", "web"},
    # the API runs rehearsals in a worker process (drivers.sim.rehearse), never a simulation of its own;
    # it serves the dashboard (web.dashboard), which knows nothing of it
    "backend": {"drivers"},
    "web": {"backend"},
}
# the API never imports the simulation runner either (it would run rehearsals in its own process)
FORBIDDEN_MODULES = {"backend": {"controlcore.experiment", "controlcore.loop", "controlcore.demo"}}
LAW_MODULES = (
    "kinematics",
    "dynamics",
    "dmp",
    "force_profile",
    "admittance",
    "evader",
    "pdg",
    "controller",
    "profiles",
)
IO_MODULES = {
    "os",
    "pathlib",
    "json",
    "gzip",
    "socket",
    "zenoh",
    "time",
    "threading",
    "logging",
    "asyncio",
    "subprocess",
}


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_respect_the_layers(package):
    for path in (ROOT / package).rglob("*.py"):
        bad = {n for n in imports(path) if n.split(".")[0] in FORBIDDEN[package]}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("package", sorted(FORBIDDEN_MODULES))
def test_package_imports_no_runner(package):
    for path in (ROOT / package).rglob("*.py"):
        bad = imports(path) & FORBIDDEN_MODULES[package]
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_law_modules_import_only_law_modules():
    """A law module that imports another controlcore module (say, the loop) would carry its I/O in."""
    for module in LAW_MODULES:
        inner = {n for n in imports(ROOT / "controlcore" / f"{module}.py") if n.startswith("controlcore.")}
        allowed = {f"controlcore.{m}" for m in LAW_MODULES} | {"controlcore.linalg4", "controlcore._kernels"}
        assert inner <= allowed, f"controlcore/{module}.py imports {sorted(inner - allowed)}"


@pytest.mark.parametrize("module", LAW_MODULES)
def test_law_modules_do_no_io(module):
    used = {n.split(".")[0] for n in imports(ROOT / "controlcore" / f"{module}.py")}
    assert not used & IO_MODULES, f"controlcore/{module}.py imports {sorted(used & IO_MODULES)}"
