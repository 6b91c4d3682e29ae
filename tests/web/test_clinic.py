"""The clinical workflow in real Chromium, walked as a therapist would, on one stack (``genu core`` simulated,
``genu api``, ``genu viewer``; tests/web/test_dashboard.py's Stack) shared by the module. Records are made
through the API where the item under test is not the making of them. Screenshots go to
tests/artifacts/clinic-*.png."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest
from playwright import sync_api

from tests.backend.test_cli_backend import genu
from tests.web.conftest import CHROMIUM_ARGS
from tests.web.test_dashboard import ARTIFACTS, ROBOT, T1_TABLE, VIEWPORT, Page, Stack, local_minutes_ahead

expect = sync_api.expect

ADMIN, ADMIN_PASSWORD = "boss", "boss-password"
RUN_ROWS = 3000  # a 30 s run: long enough to walk a page or two while it moves, stopped early in every test
SETUP_MIN = 5


class Clinic:
    """The stack plus the records the tests share, and bookings placed one after the other on ROBOT."""

    def __init__(self, stack: Stack, lab_dir: Path) -> None:
        self.stack = stack
        res = genu(
            "admin", "create-user", ADMIN, "--role", "admin", "--password-stdin", env=stack.env, stdin=ADMIN_PASSWORD
        )
        assert res.returncode == 0, res.stderr
        r = httpx.post(f"{stack.url}/api/v1/auth/login", data={"username": ADMIN, "password": ADMIN_PASSWORD})
        self.admin = httpx.Client(
            base_url=f"{stack.url}/api/v1", headers={"Authorization": f"Bearer {r.json()['access_token']}"}, timeout=30
        )
        api = stack.api
        r = api.post(
            "/patients", json={"code": "C-01", "name": "Clara Ortiz", "date_of_birth": "1970-03-04", "side": "left"}
        )
        assert r.status_code == 201, r.text
        self.patient = r.json()["id"]
        rows = (lab_dir / T1_TABLE).read_text().splitlines()[:RUN_ROWS]
        r = api.post(
            "/profiles",
            data={"name": "T1-short", "patient_id": str(self.patient)},
            files={"position": ("t1.txt", "\n".join(rows) + "\n")},
        )
        assert r.status_code == 201, r.text
        self.profile = r.json()["id"]
        self.next_start = datetime.now(UTC) + timedelta(minutes=2)

    def book(self) -> dict:
        """A booking starting soon (its start window is open: it may start up to 60 min before)."""
        r = self.stack.api.post(
            "/schedules",
            json={
                "patient_id": self.patient,
                "profile_id": self.profile,
                "robot": ROBOT,
                "start": self.next_start.isoformat(),
                "params": {"gain_adm": [0.004, 0.002, 0.04, 0.04], "speed_scale": 1.0},
            },
        )
        assert r.status_code == 201, r.text
        s = r.json()
        self.next_start = datetime.fromisoformat(s["end"]).replace(tzinfo=UTC) + timedelta(minutes=SETUP_MIN, seconds=5)
        return s

    def run(self) -> int:
        """Book and start a session; returns its id once the core runs it."""
        r = self.stack.api.post("/sessions", json={"schedule_id": self.book()["id"]})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        deadline = time.monotonic() + 20
        while self.stack.api.get("/robots/moving").json()["data"] == []:
            assert time.monotonic() < deadline, "the robot does not show as moving"
            time.sleep(0.1)
        return sid

    def audit_of(self, session_id: int) -> list[dict]:
        r = self.admin.get("/audit", params={"entity": "session", "entity_id": session_id})
        assert r.status_code == 200, r.text
        return r.json()["data"]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("clinic"))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def clinic(stack: Stack, lab_dir: Path) -> Iterator[Clinic]:
    c = Clinic(stack, lab_dir)
    yield c
    c.admin.close()


@pytest.fixture(scope="module")
def browser(chromium: Path) -> Iterator:
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def tab(browser, stack: Stack) -> Iterator[Page]:
    """A fresh tab (a context of its own: no token) for each test."""
    p = Page(browser, stack)
    try:
        yield p
    finally:
        p.context.close()


def shot(p: Page, name: str) -> None:
    assert not p.errors, p.errors
    width = p.tab.evaluate("document.documentElement.scrollWidth")
    assert width <= VIEWPORT["width"], f"{name}: the page is {width} px wide"
    ARTIFACTS.mkdir(exist_ok=True)
    p.tab.screenshot(path=ARTIFACTS / f"clinic-{name}.png")


def ended(clinic: Clinic, sid: int) -> dict:
    s = clinic.stack.session_when_ended(sid)
    assert s["outcome"] in ("stopped", "faulted"), s
    return s


# ---------------------------------------------------------------- safety on screen
def test_a_fresh_tab_shows_a_stop_that_works_without_a_login(clinic: Clinic, tab: Page) -> None:
    sid = clinic.run()
    tab.go("/login")
    panel = tab.tab.locator("#stop-panel")
    expect(panel).to_be_visible(timeout=5_000)
    expect(panel.locator(f".stop-row[data-robot='{ROBOT}']")).to_contain_text("running")
    text = panel.inner_text()
    assert "Clara" not in text and "C-01" not in text and "T1-short" not in text, text  # no patient data
    shot(tab, "login-stop")
    tab.tab.click(f"#public-stop-{ROBOT}")
    tab.banner("warn", "STOP sent", ROBOT)
    ended(clinic, sid)
    expect(panel).to_be_hidden(timeout=5_000)
    stops = [a for a in clinic.audit_of(sid) if a["action"] == "estop"]
    assert stops and stops[0]["actor"] == "public stop 127.0.0.1", stops
    assert stops[0]["user_id"] is None and stops[0]["after"]["client"] == "127.0.0.1", stops


def test_a_running_session_shows_a_bar_and_logging_out_asks_first(clinic: Clinic, tab: Page) -> None:
    tab.login()
    sid = clinic.run()
    tab.go("/patients")
    bar = tab.tab.locator("#running-bar")
    expect(bar).to_contain_text(f"Session running on {ROBOT}", timeout=5_000)
    expect(bar.locator("a")).to_have_attribute("href", f"#/live/{sid}")
    shot(tab, "running-bar")
    tab.tab.click("#logout")
    dialog = tab.tab.locator("#logout-dialog")
    expect(dialog).to_be_visible()
    expect(dialog).to_contain_text(ROBOT)
    tab.tab.click("#logout-cancel")
    expect(dialog).to_have_count(0)
    expect(tab.tab).to_have_url(re.compile(r"#/patients$"))
    tab.tab.click("#logout")
    tab.tab.click("#logout-confirm")
    expect(tab.tab).to_have_url(re.compile(r"#/login$"))
    # logged out, the robot still moves: the login page has its STOP, and Escape presses it
    expect(tab.tab.locator("#stop-panel")).to_be_visible(timeout=5_000)
    tab.tab.keyboard.press("Escape")
    tab.banner("warn", "STOP sent", ROBOT)
    ended(clinic, sid)


def test_an_expired_token_during_a_run_lands_on_a_login_page_with_the_stop(clinic: Clinic, tab: Page) -> None:
    tab.login()
    sid = clinic.run()
    tab.go("/patients")
    tab.tab.evaluate("sessionStorage.setItem('genu.token', 'expired-token')")
    tab.go(f"/patients/{clinic.patient}")
    expect(tab.tab).to_have_url(re.compile(r"#/login$"))
    expect(tab.tab.locator(f"#public-stop-{ROBOT}")).to_be_visible(timeout=5_000)
    tab.tab.click(f"#public-stop-{ROBOT}")
    tab.banner("warn", "STOP sent")
    ended(clinic, sid)


def test_escape_closes_the_start_dialog_when_nothing_moves(clinic: Clinic, tab: Page) -> None:
    s = clinic.book()
    tab.login()
    tab.go("/schedule")
    block = tab.tab.locator(f"[data-testid=schedule-block][data-schedule-id='{s['id']}']")
    block.locator("[data-testid=start-session]").click()
    dialog = tab.tab.locator("#start-dialog")
    expect(dialog).to_be_visible()
    tab.tab.keyboard.press("Escape")
    expect(dialog).to_have_count(0)
    expect(tab.tab.locator("#banner")).not_to_contain_text("E-STOP")
    assert clinic.stack.api.get("/sessions", params={"schedule_id": s["id"]}).json()["count"] == 0
    assert clinic.stack.api.delete(f"/schedules/{s['id']}").status_code == 200  # its slot free for later tests


def test_escape_in_the_app_stops_a_session_this_tab_did_not_start(clinic: Clinic, tab: Page) -> None:
    tab.login()
    sid = clinic.run()
    tab.go("/profiles")
    expect(tab.tab.locator("#running-bar")).to_be_visible(timeout=5_000)
    tab.tab.keyboard.press("Escape")
    tab.banner("warn", "E-STOP sent", ROBOT)
    ended(clinic, sid)


def test_a_queued_rehearsal_shows_its_place_then_its_result(clinic: Clinic, tab: Page) -> None:
    api = clinic.stack.api
    ahead = [
        api.post(f"/profiles/{clinic.profile}/rehearsals", json={"patient": "leg", "seed": k}).json()["id"]
        for k in range(4)  # the queue's most: the tab's run waits behind them
    ]
    tab.login()
    tab.go(f"/rehearse/{clinic.profile}")
    tab.tab.click("#r-submit")
    status = tab.tab.locator("#r-status")
    expect(status).to_have_attribute("data-status", "queued")
    expect(status).to_contain_text(re.compile(r"Queued: place [1-4] in line"))
    expect(tab.tab.locator("#r-numbers")).to_have_count(0)
    shot(tab, "rehearsal-queued")
    expect(status).to_have_attribute("data-status", "done", timeout=120_000)
    expect(tab.tab.locator("#r-numbers")).to_contain_text("Min Ω_min")
    assert re.search(r"\d+\.\d\d deg", tab.tab.locator("#r-numbers").inner_text())
    for rid in ahead:
        assert api.get(f"/rehearsals/{rid}").json()["status"] == "done"


# ---------------------------------------------------------------- bookings that live and end
def show_week_of(p: Page, iso: str) -> None:
    """Page the calendar to the week holding the time ``iso`` (the screen's time zone)."""
    cal = p.tab.locator("#calendar")
    expect(cal).to_have_attribute("data-week", re.compile(r"\d"))
    monday = p.tab.evaluate(
        """(iso) => { const d = new Date(iso); const m = new Date(d.getFullYear(), d.getMonth(), d.getDate());
            m.setDate(m.getDate() - ((m.getDay() + 6) % 7)); const z = (n) => String(n).padStart(2, "0");
            return `${m.getFullYear()}-${z(m.getMonth() + 1)}-${z(m.getDate())}`; }""",
        iso,
    )
    if cal.get_attribute("data-week") != monday:
        p.tab.click("#week-next")
    expect(cal).to_have_attribute("data-week", monday)


def block_of(p: Page, schedule_id: int):
    return p.tab.locator(f"[data-testid=schedule-block][data-schedule-id='{schedule_id}']")


def test_plan_move_and_cancel_a_booking_in_the_calendar(clinic: Clinic, tab: Page) -> None:
    api = clinic.stack.api
    r = api.post(
        "/patients", json={"code": "C-02", "name": "Other One", "date_of_birth": "1980-01-01", "side": "right"}
    )
    other = r.json()["id"]
    rows = "0.048800 0.729100 0.072600 -0.024000\n" * 200
    theirs = api.post("/profiles", data={"name": "theirs", "patient_id": str(other)}, files={"position": ("p", rows)})
    template = api.post("/profiles", data={"name": "lab-template"}, files={"position": ("p", rows)})
    tab.login()
    tab.go("/schedule")
    tab.tab.select_option("#s-patient", str(clinic.patient))
    offered = tab.tab.locator("#s-profile option").all_inner_texts()
    assert any(o.startswith("T1-short") for o in offered), offered
    assert any(o.startswith("lab-template") and "template" in o for o in offered), offered
    assert not any(o.startswith("theirs") for o in offered), offered  # another patient's profile
    assert theirs.status_code == template.status_code == 201
    tab.tab.select_option("#s-profile", str(clinic.profile))
    tab.tab.fill("#s-start", local_minutes_ahead(tab.tab, 120))
    tab.tab.click("#s-submit")
    sid = int(re.search(r"schedule (\d+)", tab.banner("ok", "Planned schedule")).group(1))
    booked = api.get(f"/schedules/{sid}").json()
    block = block_of(tab, sid)
    expect(block).to_have_attribute("data-state", "scheduled")
    start_btn = block.locator("[data-testid=start-session]")
    expect(start_btn).to_be_disabled()  # two hours ahead: the start window opens 60 min before
    expect(start_btn).to_contain_text("Start from")
    block.locator("[data-testid=change-booking]").click()
    tab.tab.fill("#move-start", local_minutes_ahead(tab.tab, 180))
    tab.tab.click("#move-confirm")
    tab.banner("ok", "Booking moved")
    moved = api.get(f"/schedules/{sid}").json()
    shift = datetime.fromisoformat(moved["start"]) - datetime.fromisoformat(booked["start"])
    assert abs(shift - timedelta(hours=1)) <= timedelta(minutes=1), (booked["start"], moved["start"])
    show_week_of(tab, moved["start"])
    block_of(tab, sid).locator("[data-testid=change-booking]").click()
    tab.tab.click("#cancel-booking")
    expect(tab.tab.locator("#cancel-booking")).to_have_text("Yes, cancel it")
    shot(tab, "booking-change")
    tab.tab.click("#cancel-booking")
    tab.banner("ok", "cancelled")
    expect(block_of(tab, sid)).to_have_attribute("data-state", "cancelled")
    assert api.get(f"/schedules/{sid}").json()["state"] == "cancelled"


def test_one_booking_one_run_and_a_repeat_in_one_click(clinic: Clinic, tab: Page) -> None:
    api = clinic.stack.api
    sid = clinic.run()
    assert api.post(f"/sessions/{sid}/estop").status_code == 200
    ended(clinic, sid)
    first = api.get(f"/sessions/{sid}").json()["schedule_id"]
    again = api.post("/sessions", json={"schedule_id": first})
    assert again.status_code == 409 and "one booking is one run" in again.json()["detail"], again.text
    tab.login()
    tab.go("/schedule")
    show_week_of(tab, api.get(f"/schedules/{first}").json()["start"])
    block = block_of(tab, first)
    expect(block).to_have_attribute("data-state", "interrupted")
    expect(block).to_contain_text("interrupted")
    expect(block.locator("[data-testid=start-session]")).to_have_count(0)
    expect(block.locator("a.block-link")).to_have_attribute("href", f"#/sessions/{sid}")
    block.locator("[data-testid=book-again]").click()
    tab.banner("ok", "Booked again")
    repeat = [s for s in api.get("/schedules").json()["data"] if s["state"] == "scheduled"]
    assert len(repeat) == 1 and repeat[0]["profile_id"] == clinic.profile, repeat
    new = block_of(tab, repeat[0]["id"])
    shot(tab, "booking-again")
    new.locator("[data-testid=start-session]").click()  # the run that ended early freed its slot: startable now
    tab.tab.click("#start-confirm")
    expect(tab.tab).to_have_url(re.compile(r"#/live/\d+$"), timeout=30_000)
    run2 = int(tab.tab.url.rsplit("/", 1)[1])
    tab.tab.wait_for_function("() => document.querySelector('#core-state')?.textContent === 'running'", timeout=20_000)
    tab.tab.keyboard.press("Escape")
    ended(clinic, run2)
    assert api.get(f"/schedules/{repeat[0]['id']}").json()["state"] == "interrupted"


# ---------------------------------------------------------------- patients
def test_edit_a_patient_and_find_them_without_accents(clinic: Clinic, tab: Page) -> None:
    api = clinic.stack.api
    r = api.post(
        "/patients", json={"code": "C-03", "name": "Søren Ñúñez-O'Brien", "date_of_birth": "1955-06-07", "side": "left"}
    )
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    tab.login()
    rows = tab.tab.locator("#patient-list tbody tr")
    for q in ("nunez", "ñúñez", "ÑÚÑEZ"):
        tab.tab.fill("#patient-search", q)
        expect(rows).to_have_count(1)
        expect(rows.first).to_contain_text("Søren Ñúñez-O'Brien")
    shot(tab, "patients-accent-search")
    tab.go(f"/patients/{pid}")
    tab.tab.click("#patient-edit summary")
    tab.tab.fill("#pe-name", "Søren Ñúñez-O'Brien Jr")
    tab.tab.select_option("#pe-side", "both")
    tab.tab.fill("#pe-notes", "left ACL, week 3")
    tab.tab.click("#pe-save")
    tab.banner("ok", "C-03 saved")
    expect(tab.tab.locator("#patient-title")).to_have_text("C-03 · Søren Ñúñez-O'Brien Jr")
    after = api.get(f"/patients/{pid}").json()
    assert (after["name"], after["side"], after["notes"]) == ("Søren Ñúñez-O'Brien Jr", "both", "left ACL, week 3")
    shot(tab, "patient-edit")


def test_a_long_unbroken_name_wraps_or_is_cut_with_a_title(clinic: Clinic, tab: Page) -> None:
    long_name = "W" * 128  # the longest name a patient may have, with nowhere to break
    r = clinic.stack.api.post(
        "/patients", json={"code": "C-LONG", "name": long_name, "date_of_birth": "1990-01-01", "side": "right"}
    )
    assert r.status_code == 201, r.text
    tab.login()
    for route, select in (("/profiles", None), ("/schedule", "#s-patient"), ("/patients", None)):
        tab.go(route)
        expect(tab.tab.locator("main")).to_contain_text(re.compile(r"\w"))
        tab.tab.wait_for_load_state("networkidle")
        if select:
            cut = tab.tab.locator(f"{select} option", has_text="C-LONG")
            assert (cut.get_attribute("title") or "").endswith(long_name)
            assert cut.inner_text().endswith("…")
            assert tab.tab.locator(select).evaluate("e => e.getBoundingClientRect().width") < 700
        shot(tab, f"long-name{route.replace('/', '-')}")
    cell = tab.tab.locator("#patient-list tbody tr", has_text="C-LONG").locator("td span[title]")
    assert cell.get_attribute("title") == long_name and cell.inner_text().endswith("…")
    tab.go(f"/patients/{r.json()['id']}")
    expect(tab.tab.locator("#patient-title")).to_contain_text("C-LONG")
    shot(tab, "long-name-patient")


# ---------------------------------------------------------------- profiles
def test_the_demo_t1_is_judged_by_what_the_robot_does_and_a_profile_can_be_retired(
    clinic: Clinic, tab: Page, lab_dir: Path
) -> None:
    tab.login()
    tab.go("/profiles")
    tab.tab.fill("#profile-name", "T1-demo")
    tab.tab.set_input_files("#profile-position", lab_dir / T1_TABLE)
    tab.tab.click("#profile-submit")
    # the check and its plots first, nothing stored; Discard goes back, then Save stores it
    expect(tab.tab.locator("#preview-note")).to_contain_text("Not saved yet", timeout=30_000)
    expect(tab.tab.locator("#feasibility")).to_have_attribute("data-verdict", "evasion")
    tab.tab.wait_for_function("() => Number(document.querySelector('#plot-omega')?.dataset.shadedRanges) >= 1")
    shot(tab, "profile-check")
    assert clinic.stack.api.get("/profiles", params={"name": "T1-demo"}).json()["count"] == 0
    tab.tab.click("#profile-discard")
    expect(tab.tab.locator("#profile-list")).to_be_visible()
    tab.tab.fill("#profile-name", "T1-demo")
    tab.tab.set_input_files("#profile-position", lab_dir / T1_TABLE)
    tab.tab.click("#profile-submit")
    tab.tab.click("#profile-save")
    expect(tab.tab).to_have_url(re.compile(r"#/profiles/\d+$"), timeout=30_000)
    pid = int(tab.tab.url.rsplit("/", 1)[1])
    report = tab.tab.locator("#feasibility")
    expect(report).to_have_attribute("data-verdict", "evasion")
    expect(report).to_contain_text("Evader will steer")
    expect(report).not_to_contain_text("Not feasible")
    expect(tab.tab.locator("#stretches li")).to_have_text("14.4–36.1 s (rows 1441–3615)")
    tab.tab.wait_for_function("() => Number(document.querySelector('#plot-omega')?.dataset.shadedRanges) >= 1")
    # rehearsed in the background on the simulated robot: the prediction shows once it is stored
    deadline = time.monotonic() + 120
    while clinic.stack.api.get(f"/profiles/{pid}").json()["feasibility"]["predicted"]["status"] == "pending":
        assert time.monotonic() < deadline
        time.sleep(0.3)
    tab.tab.reload()
    expect(tab.tab.locator("#predicted")).to_contain_text(re.compile(r"at least \d+\.\d deg.*stable"))
    shot(tab, "profile-verdict")
    tab.go("/profiles")
    row = tab.tab.locator(f"#profile-list tr[data-profile-id='{pid}']")
    expect(row.locator("[data-verdict]")).to_have_text("evader")
    row.locator("[data-testid=retire]").click()
    row.locator("[data-testid=retire]").click()
    tab.banner("ok", "T1-demo v1 retired")
    expect(row).to_have_count(0)
    tab.go("/profiles")
    expect(tab.tab.locator("#profile-list")).to_contain_text("T1-short")
    expect(tab.tab.locator(f"#profile-list tr[data-profile-id='{pid}']")).to_have_count(0)
    tab.go("/schedule")
    tab.tab.select_option("#s-patient", str(clinic.patient))
    assert not any("T1-demo" in o for o in tab.tab.locator("#s-profile option").all_inner_texts())
    assert clinic.stack.api.get(f"/profiles/{pid}").json()["retired_at"] is not None


# ---------------------------------------------------------------- the therapist's words and units
def test_the_therapists_words_units_and_local_times(clinic: Clinic, tab: Page) -> None:
    tab.login()
    sid = clinic.run()
    tab.go(f"/live/{sid}")
    margin = tab.tab.locator(".readout", has_text="Singularity margin")
    expect(margin).to_have_attribute("title", re.compile("Ω_min"))
    expect(tab.tab.locator("#singpin-light")).to_contain_text("Singularity hold")
    expect(tab.tab.locator("#singpin-light")).to_have_attribute("title", re.compile("sing_pin"))
    loop = tab.tab.locator("#loop-value")
    expect(loop).to_be_hidden()  # loop diagnostics are for lab engineers, behind a details panel
    tab.tab.click("#engineer-details summary")
    expect(loop).to_contain_text("overruns", timeout=10_000)
    shot(tab, "live-words")
    tab.tab.keyboard.press("Escape")
    ended(clinic, sid)
    tab.go(f"/sessions/{sid}")
    started = tab.tab.locator("#session-meta dt", has_text="Started").locator("xpath=following-sibling::dd[1]")
    expect(started).to_have_text(re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d \S+$"))
    expect(tab.tab.locator("#session-meta")).not_to_contain_text("gain_adm")
    tab.go("/schedule")
    legend = tab.tab.locator("#schedule-form legend")
    expect(legend).to_have_text("Admittance (how much the robot yields)")
    expect(legend).to_have_attribute("title", re.compile("gain_adm"))
    expect(tab.tab.locator("label[for=s-gain-xm]")).to_contain_text("Anterior-posterior (xm)")
    tab.go(f"/patients/{clinic.patient}")
    row = tab.tab.locator(f"#trends-table tr[data-session-id='{sid}']")
    expect(row).to_have_class("incomplete", timeout=20_000)
    expect(row).to_contain_text("(ended early)")
    tab.tab.check("#trends-complete-only")
    expect(tab.tab.locator("#trends-content")).to_contain_text("ran to its end")
    shot(tab, "trends-incomplete")
    csv = clinic.stack.api.get(f"/sessions/{sid}/export", params={"format": "csv"}).text.splitlines()
    assert csv[0].startswith("t_from_start_s,time_utc,seq,t_s,") and csv[1].startswith("0.000,")


# ---------------------------------------------------------------- the 3D view
def test_the_embedded_3d_view_shows_the_robot_unobstructed(clinic: Clinic, tab: Page) -> None:
    tab.login()
    sid = clinic.run()
    tab.go(f"/live/{sid}")
    view = tab.tab.frame_locator("#viewer-frame")
    expect(view.locator("canvas").first).to_be_visible(timeout=60_000)
    expect(view.get_by_text(f"genu · {ROBOT}").first).to_be_visible(timeout=30_000)  # connected: its panel label
    # the panel is collapsed (its readout hidden) and the software-rendering notice dismissed
    expect(view.get_by_text(re.compile(r"\(limbs \d–\d\)")).first).to_be_hidden(timeout=10_000)
    expect(view.get_by_text("Software WebGL rendering detected")).to_be_hidden(timeout=15_000)
    shot(tab, "live-3d-embed")
    assert clinic.stack.api.post(f"/sessions/{sid}/estop").status_code == 200
    ended(clinic, sid)


def test_the_public_stop_is_rate_limited_per_address(clinic: Clinic) -> None:
    url = f"{clinic.stack.url}/api/v1/robots"
    assert httpx.post(f"{url}/not-a-robot/estop-public").status_code == 404
    codes = [httpx.post(f"{url}/{ROBOT}/estop-public").status_code for _ in range(8)]
    assert codes.count(429) >= 1 and codes[0] in (200, 429), codes
    assert 200 not in codes[codes.index(429) :], codes
    r = httpx.post(f"{url}/{ROBOT}/estop-public")
    assert r.status_code == 429 and int(r.headers["Retry-After"]) >= 1, r.text
    assert "too many stops" in r.json()["detail"]
    assert httpx.get(f"{url}/moving").json() == {"data": []}
