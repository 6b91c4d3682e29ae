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
}
LAW_MODULES = ("kinematics", "dynamics", "pdg", "profiles")
IO_MODULES = {"socket", "zenoh", "logging", "time", "threading", "asyncio", "subprocess"}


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


@pytest.mark.parametrize("module", LAW_MODULES)
def test_law_modules_do_no_io(module):
    used = {n.split(".")[0] for n in imports(ROOT / "controlcore" / f"{module}.py")}
    assert not used & IO_MODULES, f"controlcore/{module}.py imports {sorted(used & IO_MODULES)}"
