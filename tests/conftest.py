"""Shared pytest fixtures: where the shared project folder (spec, lab data) lives."""

from __future__ import annotations

import inspect
import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The shared folder: ``../shared`` beside the repository root, or ``$GENU_SHARED``."""
    env = os.environ.get("GENU_SHARED")
    path = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared"
    if not path.is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"shared folder not found at {path}: CI must run beside shared/ (or set GENU_SHARED)")
        pytest.skip(f"shared folder not found at {path} (set GENU_SHARED)")
    return path


@pytest.fixture(scope="session")
def lab_dir(shared_dir: Path) -> Path:
    """The laboratory's reference tables (see shared/data/lab/README.md)."""
    return shared_dir / "data" / "lab"


# Test tiers (pyproject's markers). Each test gets exactly one of unit / integration / browser, and postgres
# as well when it runs against the PostgreSQL server, from what it touches, so a new test is tiered without
# anyone remembering to: browser = drives Chromium (tests/web); integration = a real database, process, socket
# or Zenoh session (tests/backend, or a module that imports one of those); unit = everything else.
_REAL_IO_MODULES = frozenset({"zenoh", "subprocess", "socket", "uvicorn", "httpx", "multiprocessing", "psycopg"})
_REAL_IO_HELPERS = frozenset({"tests.netsim", "tests.natnet_server", "tests.rdt_peer"})


def _touches_real_io(module: object) -> bool:
    """Whether a test module imported (a name from) a module that does real I/O."""
    for value in vars(module).values():
        name = value.__name__ if inspect.ismodule(value) else getattr(value, "__module__", None)
        if isinstance(name, str) and (name.split(".")[0] in _REAL_IO_MODULES or name in _REAL_IO_HELPERS):
            return True
    return False


@pytest.hookimpl(tryfirst=True)  # before -m deselects by marker
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    root = Path(__file__).resolve().parent
    real_io: dict[str, bool] = {}
    for item in items:
        rel = Path(str(item.path)).resolve().relative_to(root).parts
        if rel[0] == "web":
            tier = "browser"
        elif rel[0] == "backend":
            tier = "integration"
        else:
            key = str(item.path)
            if key not in real_io:
                real_io[key] = _touches_real_io(item.module) if isinstance(item, pytest.Function) else False
            tier = "integration" if real_io[key] else "unit"
        item.add_marker(getattr(pytest.mark, tier))
        callspec = getattr(item, "callspec", None)
        if callspec is not None and any(isinstance(v, str) and v == "postgresql" for v in callspec.params.values()):
            item.add_marker(pytest.mark.postgres)
