"""The live page says so when its session's core is lost: real Chromium on the dashboard of a real ``genu api``,
whose ``genu core`` (simulated robot) is SIGKILLed mid-session."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright import sync_api

from tests.backend.test_session_faults import Clinic, running_clinic
from tests.backend.test_sessions import T1
from tests.web.conftest import CHROMIUM_ARGS

expect = sync_api.expect
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


@pytest.fixture
def clinic(tmp_path: Path) -> Iterator[Clinic]:
    yield from running_clinic(tmp_path, tmp_path / "core-logs")


def test_the_live_page_shows_a_lost_core_s_session_interrupted(clinic, chromium):
    s = clinic.start_session(T1[:3000])
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
        try:
            tab = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
            errors: list[str] = []
            tab.on("pageerror", lambda exc: errors.append(str(exc)))
            tab.goto(f"{clinic.backend.url}/#/login")
            tab.fill("#login-username", "thera")
            tab.fill("#login-password", "secret-pass")
            tab.press("#login-password", "Enter")
            expect(tab).not_to_have_url(re.compile(r"#/login$"))
            tab.goto(f"{clinic.backend.url}/#/live/{s['id']}")
            expect(tab.locator("#core-state")).to_have_text("running", timeout=15_000)
            expect(tab.locator("#live-rate")).not_to_contain_text("waiting")
            clinic.core.kill()
            # silent for 2 s, then the page asks for the session the backend has marked interrupted
            expect(tab.locator("#core-state")).to_have_text("interrupted: the core is lost", timeout=10_000)
            expect(tab.locator("#fault-text")).to_contain_text("the core of robot 'clinicbot' was lost at")
            expect(tab.locator("#ended-outcome")).to_contain_text("Outcome: interrupted (interrupted: the core")
            ARTIFACTS.mkdir(exist_ok=True)
            tab.screenshot(path=ARTIFACTS / "live-interrupted.png")
            assert not errors, errors
        finally:
            browser.close()
