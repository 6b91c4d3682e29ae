"""A core SIGKILLed mid-session: the backend marks the session ``interrupted`` within 2 s of the core's liveliness
token vanishing (before, it stayed "running" as long as the core was down), the live page says so, and once the
core is back the record keeps every tick the core had flushed and closes incomplete, saying why. Real Chromium
on the dashboard of a real ``genu api`` whose ``genu core`` (simulated robot) is a subprocess."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright import sync_api

from controlcore.sessionlog import read_log
from tests.backend.test_interrupted import LOST_WITHIN_S, wait_for
from tests.backend.test_session_faults import Clinic, running_clinic
from tests.backend.test_sessions import T1
from tests.web.conftest import CHROMIUM_ARGS

expect = sync_api.expect
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


@pytest.fixture
def clinic(tmp_path: Path) -> Iterator[Clinic]:
    yield from running_clinic(tmp_path, tmp_path / "core-logs")


def test_a_killed_core_s_session_is_interrupted_within_2_s_on_the_live_page_and_keeps_its_flushed_ticks(
    clinic, chromium
):
    s = clinic.start_session(T1[:3000])
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
        try:
            tab = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
            errors: list[str] = []
            tab.on("pageerror", lambda exc: errors.append(str(exc)))
            tab.goto(f"{clinic.backend.url}/#/login")
            tab.fill("#login-username", "thera")
            tab.fill("#login-password", "secret-pass-word")
            tab.press("#login-password", "Enter")
            expect(tab).not_to_have_url(re.compile(r"#/login$"))
            tab.goto(f"{clinic.backend.url}/#/live/{s['id']}")
            expect(tab.locator("#core-state")).to_have_text("running", timeout=15_000)
            expect(tab.locator("#live-rate")).not_to_contain_text("waiting")
            time.sleep(1.5)  # some of the log flushed (every second)
            t_kill = time.monotonic()
            clinic.core.kill()
            gone = wait_for(clinic, s["id"], lambda x: x["outcome"] is not None, timeout=10.0)
            lost_after = time.monotonic() - t_kill
            print(f"interrupted {lost_after * 1e3:.0f} ms after the SIGKILL")
            assert lost_after < LOST_WITHIN_S
            assert gone["outcome"] == gone["state"] == "interrupted" and gone["record_complete"] is None, gone
            assert gone["record_note"].startswith("interrupted: the core of robot 'clinicbot' was lost at ")
            assert "the rest of its log is stored when it answers again" in gone["record_note"]
            # silent for 2 s, the page asks for its session
            expect(tab.locator("#core-state")).to_have_text("interrupted: the core is lost", timeout=10_000)
            expect(tab.locator("#fault-text")).to_contain_text("the core of robot 'clinicbot' was lost at")
            expect(tab.locator("#ended-outcome")).to_contain_text("Outcome: interrupted (interrupted: the core")
            ARTIFACTS.mkdir(exist_ok=True)
            tab.screenshot(path=ARTIFACTS / "live-interrupted.png")
            assert not errors, errors
        finally:
            browser.close()
    clinic.core.start()  # the same robot comes back, idle: the log on its disk has no end line
    done = wait_for(clinic, s["id"], lambda x: x["record_complete"] is not None, timeout=30.0, poll_s=0.2)
    log = read_log(clinic.core.log_dir / f"{s['session_key']}.csv")
    assert not log.complete and done["ticks_stored"] == len(log.rows) >= 100
    assert done["outcome"] == "interrupted" and done["record_complete"] is False
    assert "no longer on this session" in done["record_note"] and "without its end line" in done["record_note"]
    page = clinic.client.get(f"/sessions/{s['id']}/ticks", params={"limit": 10_000}).json()
    assert [int(r[0]) for r in page["rows"]] == list(range(len(log.rows)))
    # the restarted core is idle and takes a new session
    again = clinic.start_session(T1[:150])
    assert clinic.wait_ended(again["id"], timeout=30.0)["outcome"] == "finished"
