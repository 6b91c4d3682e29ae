"""Browser tests need Debian's Chromium (driven by Playwright's driver, never a downloaded browser).

A fresh machine does not have it: the first browser test installs it through apt (as root, the CI
machine's user). Where that is impossible the browser tests are skipped, but fail under ``CI``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _apt_install() -> str:
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = ["apt-get", "install", "-y", "-q", "--no-install-recommends", "chromium"]
    res = subprocess.run(install, env=env, capture_output=True, text=True, timeout=900)
    if res.returncode != 0:  # stale package lists on a fresh machine
        subprocess.run(["apt-get", "update", "-q"], env=env, capture_output=True, text=True, timeout=900)
        res = subprocess.run(install, env=env, capture_output=True, text=True, timeout=900)
    return (res.stderr or res.stdout).strip().splitlines()[-1] if res.returncode else ""


@pytest.fixture(scope="session")
def chromium() -> Path:
    """The path of Chromium, installed on first use."""
    why = ""
    if not CHROMIUM.exists():
        if os.geteuid() == 0 and shutil.which("apt-get"):
            why = _apt_install()
        else:
            why = "not root or no apt-get"
    if CHROMIUM.exists():
        return CHROMIUM
    message = f"no Chromium at {CHROMIUM} and it could not be installed: {why}"
    if os.environ.get("CI"):
        pytest.fail(message)
    pytest.skip(message)
