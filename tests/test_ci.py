"""CI runs what the README tells a developer to run: the same command, static checks before the tests."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    return re.findall(r"```sh\n(.*?)\n```", (ROOT / "README.md").read_text(), flags=re.DOTALL)


def test_ci_runs_the_readmes_test_command_verbatim():
    test_command = _readme_commands()[1]
    ci = [ln for ln in (ROOT / ".ci" / "run").read_text().splitlines() if ln and not ln.startswith("#")]
    assert ci[-1] == test_command
    steps = test_command.split(" && ")
    checks = [".venv/bin/ruff check .", ".venv/bin/ruff format --check .", ".venv/bin/mypy"]
    # after the install (a fresh clone has no .venv before it) and before pytest
    assert steps[-4:] == [*checks, ".venv/bin/python -m pytest"]
    assert steps[:3] == _readme_commands()[0].split(" && ")[:3]
