"""Shared pytest fixtures: where the shared project folder (spec, lab data) lives."""

from __future__ import annotations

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
