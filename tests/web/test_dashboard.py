"""The clinician dashboard in real Chromium (Debian's /usr/bin/chromium driven by Playwright) against
``genu core`` (the simulated robot) and ``genu api`` started as subprocesses on free loopback ports with a
fresh SQLite database. The tests run in order on one stack and one logged-in page, each building on the
records the previous ones made (patient, profile, schedule, session). Screenshots at 1366x768 go to
tests/artifacts/dashboard-*.png."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright import sync_api

from tests.backend.test_cli_backend import GENU, environ, genu
from tests.test_service import free_port
from tests.web.conftest import CHROMIUM_ARGS

expect = sync_api.expect

VIEWPORT = {"width": 1366, "height": 768}
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
ROBOT = "dashbot"
USER, PASSWORD = "thera", "thera-password"
START_TIMEOUT_S = 60.0
# frames a page paints per second over 2 s (bench/bench_viewer_memory.py measures the standalone view so)
PAINT_RATE_JS = """() => new Promise((done) => {
  let n = 0; const t0 = performance.now();
  const frame = (t) => { n += 1; if (t - t0 < 2000) requestAnimationFrame(frame); else done(n / ((t - t0) / 1000)); };
  requestAnimationFrame(frame);
})"""
T1_TABLE = "ref_cart_TRR15_CF1_VS1.txt"


class Stack:
    """``genu core`` (robot ROBOT, simulated) and ``genu api`` on free loopback ports. Their output goes
    to files in ``tmp`` (a pipe nobody reads would fill up with the API's access log and block it)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        core_port, viewer_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{free_port()}"
        self.viewer_url = f"http://127.0.0.1:{viewer_port}"
        self.env = environ(tmp, f"sqlite:///{tmp / 'genu.db'}") | {
            "GENU_ZENOH_CONNECT": f"tcp/127.0.0.1:{core_port}",
            "GENU_ROBOT": ROBOT,
            "GENU_VIEWER_URL": self.viewer_url,
        }
        self.procs: list[subprocess.Popen] = []
        self.records: dict[str, int] = {}
        res = genu(
            "admin", "create-user", USER, "--role", "therapist", "--password-stdin", env=self.env, stdin=PASSWORD
        )
        assert res.returncode == 0, res.stderr
        self._spawn(
            "core", "core", "--robot", ROBOT, "--listen", f"tcp/127.0.0.1:{core_port}", "--log-dir", str(tmp / "logs")
        )
        self._spawn("api", "api", "--port", self.url.rsplit(":", 1)[1])
        self._spawn(
            "viewer", "viewer", "--robot", ROBOT, "--port", str(viewer_port), "--connect", f"tcp/127.0.0.1:{core_port}"
        )
        self._wait_ready()
        r = httpx.post(f"{self.url}/api/v1/auth/login", data={"username": USER, "password": PASSWORD})
        assert r.status_code == 200, r.text
        self.api = httpx.Client(
            base_url=f"{self.url}/api/v1", headers={"Authorization": f"Bearer {r.json()['access_token']}"}, timeout=30
        )

    def _spawn(self, name: str, *args: str) -> None:
        with open(self.tmp / f"{name}.log", "wb") as log:
            self.procs.append(
                subprocess.Popen([GENU, *args], env=self.env, stdin=subprocess.DEVNULL, stdout=log, stderr=log)
            )

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            for p in self.procs:
                assert p.poll() is None, f"{p.args[1]} exited: {self.log(p.args[1])}"
            try:
                r = httpx.get(f"{self.url}/healthz", timeout=2.0)
                if r.status_code == 200 and r.json()["core"] == "up":
                    if httpx.get(self.viewer_url, timeout=2.0).status_code == 200:
                        return
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, f"the stack did not come up: {self.log('api')}"
            time.sleep(0.2)

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")[-2000:]

    def close(self) -> None:
        """SIGINT to the API first (it stops ingesting), then the core; each one waited for."""
        if hasattr(self, "api"):
            self.api.close()
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                p.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()

    def session_when_ended(self, session_id: int, timeout_s: float = 60.0) -> dict:
        """GET /sessions/{id} once the backend has stored its outcome (the core's log ingested)."""
        deadline = time.monotonic() + timeout_s
        while True:
            s = self.api.get(f"/sessions/{session_id}").json()
            if s["outcome"] is not None:
                return s
            assert time.monotonic() < deadline, f"session {session_id} has no outcome: {s}"
            time.sleep(0.3)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("dashboard"))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def browser(chromium: Path) -> Iterator:
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


class Page:
    """One browser tab at 1366x768 and the JavaScript errors (and CSP violations) it raised."""

    def __init__(self, browser, stack: Stack) -> None:
        self.context = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
        self.tab = self.context.new_page()
        self.errors: list[str] = []
        self.tab.on("pageerror", lambda exc: self.errors.append(str(exc)))
        # a CSP violation is no exception, only a console message: the page must cause none
        self.tab.on("console", lambda m: "Content Security Policy" in m.text and self.errors.append(m.text))
        self.stack = stack

    def go(self, route: str) -> None:
        self.tab.goto(f"{self.stack.url}/#{route}")

    def login(self) -> None:
        self.go("/login")
        self.tab.fill("#login-username", USER)
        self.tab.fill("#login-password", PASSWORD)
        self.tab.press("#login-password", "Enter")
        expect(self.tab.locator("#top")).to_be_visible()
        expect(self.tab).not_to_have_url(re.compile(r"#/login$"))

    def shot(self, name: str) -> None:
        """Check the page fits the screen's width and raised no error, then save its screenshot."""
        assert not self.errors, self.errors
        width = self.tab.evaluate("document.documentElement.scrollWidth")
        assert width <= VIEWPORT["width"], f"{name}: the page is {width} px wide"
        self.tab.mouse.move(VIEWPORT["width"] - 2, VIEWPORT["height"] - 2)
        ARTIFACTS.mkdir(exist_ok=True)
        self.tab.screenshot(path=ARTIFACTS / f"dashboard-{name}.png")

    def banner(self, kind: str, *fragments: str) -> str:
        b = self.tab.locator("#banner")
        expect(b).to_have_class(kind)
        for f in fragments:
            expect(b).to_contain_text(f)
        return b.inner_text()

    def state(self) -> str:
        """The core's state as the live page shows it (the text before CSS upper-cases it)."""
        return self.tab.locator("#core-state").text_content() or ""


@pytest.fixture(scope="module")
def page(browser, stack: Stack) -> Iterator[Page]:
    p = Page(browser, stack)
    try:
        yield p
    finally:
        p.context.close()


def local_minutes_ahead(tab, minutes: int) -> str:
    """A datetime-local value `minutes` ahead of now, in the browser's time zone."""
    return tab.evaluate(
        """(m) => {
            const d = new Date(Date.now() + m * 60000);
            const p = (n) => String(n).padStart(2, "0");
            const day = `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())}`;
            return `${day}T${p(d.getHours())}:${p(d.getMinutes())}`;
        }""",
        minutes,
    )


def test_login_refuses_a_wrong_password_then_opens_the_patients(page: Page) -> None:
    tab = page.tab
    tab.goto(page.stack.url + "/")
    expect(tab).to_have_url(re.compile(r"#/login$"))
    expect(tab.locator("#top")).to_be_hidden()
    page.shot("login")
    tab.fill("#login-username", USER)
    tab.fill("#login-password", "not-the-password")
    tab.click("#login-submit")
    page.banner("error", "incorrect")
    page.login()
    expect(tab).to_have_url(re.compile(r"#/patients$"))
    expect(tab.locator("#patient-search")).to_be_focused()
    expect(tab.locator("#who")).to_contain_text(USER)
    estop = tab.locator("#estop")
    expect(estop).to_be_visible()
    expect(estop).to_have_attribute("aria-keyshortcuts", "Escape")
    assert "Escape" in (estop.get_attribute("title") or "")


def test_create_search_and_archive_patients(page: Page) -> None:
    tab = page.tab
    for code, name, dob, side in (
        ("P-001", "Ana Souza", "1961-04-30", "left"),
        ("P-ARCH", "Old Record", "1950-01-02", "both"),
    ):
        tab.fill("#p-code", code)
        tab.fill("#p-name", name)
        tab.fill("#p-dob", dob)
        tab.select_option("#p-side", side)
        tab.click("#p-submit")
        page.banner("ok", code, "created")
        expect(tab.locator("#patient-list")).to_contain_text(code)
    tab.fill("#patient-search", "ARCH")
    expect(tab.locator("#patient-list tbody tr")).to_have_count(1)
    tab.click("[data-testid=archive]")
    tab.click("[data-testid=archive-confirm]")
    page.banner("ok", "P-ARCH archived")
    expect(tab.locator("#patient-list")).not_to_contain_text("P-ARCH")
    tab.fill("#patient-search", "")
    row = tab.locator("#patient-list tbody tr", has_text="P-001")
    expect(row).to_have_count(1)
    page.stack.records["patient"] = int(row.get_attribute("data-patient-id") or 0)
    page.shot("patients")


def test_a_refused_upload_shows_the_servers_reason(page: Page, lab_dir: Path, tmp_path: Path) -> None:
    rows = (lab_dir / T1_TABLE).read_text().splitlines()[:20]
    rows[11] = "0.038310 0.640040 abc 0.063530"
    broken = tmp_path / "broken.txt"
    broken.write_text("\n".join(rows) + "\n")
    tab = page.tab
    page.go("/profiles")
    tab.fill("#profile-name", "broken")
    tab.set_input_files("#profile-position", broken)
    tab.click("#profile-submit")
    page.banner("error", "refused", "position", "row 12")
    expect(tab).to_have_url(re.compile(r"#/profiles$"))


def test_the_t1_preview_shades_its_singular_stretch(page: Page, lab_dir: Path) -> None:
    tab = page.tab
    page.go("/profiles")
    tab.fill("#profile-name", "T1")
    tab.set_input_files("#profile-position", lab_dir / T1_TABLE)
    tab.click("#profile-submit")  # checked and previewed, not stored yet
    expect(tab.locator("#preview-note")).to_contain_text("Not saved yet", timeout=30_000)
    expect(tab.locator("#feasibility")).to_have_attribute("data-verdict", "evasion")
    tab.click("#profile-save")
    expect(tab).to_have_url(re.compile(r"#/profiles/\d+$"), timeout=30_000)
    page.stack.records["profile"] = int(tab.url.rsplit("/", 1)[1])
    tab.wait_for_function("() => Number(document.querySelector('#plot-omega')?.dataset.shadedRanges) >= 1")
    # within every limit: its singular stretch is one the evader steers through, given in seconds and rows
    page.banner("ok", "singularity evader will steer through 1 singular stretch")
    expect(tab.locator("#feasibility")).to_have_attribute("data-verdict", "evasion")
    expect(tab.locator("#stretches li")).to_have_text(re.compile(r"^\d+\.\d–\d+\.\d s \(rows \d+–\d+\)$"))
    for plot in ("#plot-xm", "#plot-zm", "#plot-theta", "#plot-psi", "#plot-force", "#plot-det"):
        expect(tab.locator(plot)).to_be_visible()
    page.shot("profile-preview")


def test_a_rehearsal_shows_progress_then_its_result(page: Page) -> None:
    tab = page.tab
    page.go(f"/rehearse/{page.stack.records['profile']}")
    tab.check("#r-patient-leg")
    tab.click("#r-submit")
    expect(tab.locator("#r-numbers")).to_be_visible(timeout=120_000)
    assert tab.locator("#r-progress").evaluate("p => p.value") == 1
    expect(tab.locator("#r-numbers")).to_contain_text("Min Ω_min")
    for plot in ("#r-plot-omega", "#r-plot-det", "#r-plot-evader"):
        expect(tab.locator(plot)).to_be_visible()
    page.shot("rehearse")


def test_plan_a_session_by_keyboard_and_see_a_conflict(page: Page) -> None:
    tab = page.tab
    stack = page.stack
    page.go("/schedule")
    calendar = tab.locator("#calendar")
    expect(calendar).to_have_attribute("data-week", re.compile(r"^\d{4}-\d\d-\d\d$"))
    this_week = calendar.get_attribute("data-week")
    # Next week has no booking: its grid starts at 07:00 and every slot lies ahead.
    tab.click("#week-next")
    expect(calendar).not_to_have_attribute("data-week", this_week or "")
    tab.focus("#calendar .cal-slot[tabindex='0']")
    tab.keyboard.press("ArrowRight")
    tab.keyboard.press("ArrowDown")
    tab.keyboard.press("Enter")
    picked = tab.input_value("#s-start")
    assert picked.endswith("T08:00"), picked
    assert tab.evaluate("(v) => new Date(v).getDay()", picked) == 2  # Tuesday
    tab.click("#week-today")
    expect(calendar).to_have_attribute("data-week", this_week or "")

    tab.select_option("#s-patient", str(stack.records["patient"]))
    tab.select_option("#s-profile", str(stack.records["profile"]))
    tab.select_option("#s-robot", ROBOT)
    tab.fill("#s-start", local_minutes_ahead(tab, 2))
    for dof, value in zip(("xm", "zm", "theta", "psi"), ("0.004", "0.002", "0.04", "0.04"), strict=True):
        expect(tab.locator(f"#s-gain-{dof}")).to_have_value(value)
    tab.click("#s-submit")
    planned = page.banner("ok", "Planned schedule")
    stack.records["schedule"] = int(re.search(r"schedule (\d+)", planned).group(1))
    block = tab.locator(f"[data-testid=schedule-block][data-schedule-id='{stack.records['schedule']}']")
    expect(block).to_be_visible()
    tab.click("#s-submit")
    page.banner("error", f"booked by schedule {stack.records['schedule']}")
    page.shot("schedule")


def test_start_the_session_and_follow_it_live(page: Page) -> None:
    tab = page.tab
    stack = page.stack
    block = tab.locator(f"[data-testid=schedule-block][data-schedule-id='{stack.records['schedule']}']")
    block.locator("[data-testid=start-session]").click()
    tab.click("#start-confirm")
    expect(tab).to_have_url(re.compile(r"#/live/\d+$"), timeout=30_000)
    stack.records["session"] = int(tab.url.rsplit("/", 1)[1])
    tab.wait_for_function("() => document.querySelector('#core-state')?.textContent === 'running'", timeout=20_000)
    tab.wait_for_function("() => document.querySelector('#progress').value > 0")
    expect(tab.locator("#time-left")).to_contain_text("left")
    first = tab.locator("#omega-min-value").text_content()
    assert re.fullmatch(r"\d+\.\d\d", first or ""), first
    tab.wait_for_function(
        "(v) => document.querySelector('#omega-min-value').textContent !== v", arg=first, timeout=40_000
    )
    expect(tab.locator("#det-jd-value")).to_have_text(re.compile(r"^\d\.\d{4}$"))
    expect(tab.locator("#evader-light")).to_have_attribute("data-on", re.compile("true|false"))
    expect(tab.locator("#singpin-light")).to_have_attribute("data-on", re.compile("true|false"))
    # the real 3D view (genu viewer on the same core) is embedded and drawing while the plots run
    frame = tab.locator("#viewer-frame")
    expect(frame).to_be_visible()
    assert frame.get_attribute("src", timeout=5_000).startswith(stack.viewer_url)
    view = tab.frame_locator("#viewer-frame")
    expect(view.locator("canvas").first).to_be_attached(timeout=60_000)
    # connected (its panel's label shows), the readout folded away: the robot is not covered
    expect(view.get_by_text(f"genu · {ROBOT}").first).to_be_visible(timeout=60_000)
    # the page asks for a process of its own (Origin-Agent-Cluster): the view is an out-of-process frame
    targets = page.context.browser.new_browser_cdp_session().send("Target.getTargets")["targetInfos"]
    assert any(t["type"] == "iframe" and t["url"].startswith(stack.viewer_url) for t in targets), targets
    embed = frame.element_handle().content_frame()
    rates = {}
    for shown in (True, False):
        if not shown:
            tab.click("#viewer-toggle")
            expect(frame).to_be_hidden()
            expect(tab.locator("#viewer-toggle")).to_have_text("Show 3D view")
            time.sleep(2.5)  # two windows of the rate meter
        else:
            embed.evaluate(PAINT_RATE_JS)  # warm-up: the software renderer's first frames compile its shaders
            view_fps = embed.evaluate(PAINT_RATE_JS)
            time.sleep(0.5)
        rate = tab.locator("#live-rate")
        rates[shown] = float(rate.get_attribute("data-fps") or 0), float(rate.get_attribute("data-mps") or 0)
        if shown:
            page.shot("live")
    print(f"live page: plots {rates[True][0]} fps, stream {rates[True][1]} msg/s, view {view_fps:.1f} frames/s shown")
    print(f"live page: plots {rates[False][0]} fps, stream {rates[False][1]} msg/s with it hidden")
    # the plots' goal holds with the view shown too: it draws in software here (headless, --disable-gpu) but in
    # a process of its own, at half resolution
    for shown, (fps, mps) in rates.items():
        assert fps >= 10 and mps >= 10, (shown, rates)
    tab.click("#viewer-toggle")
    expect(frame).to_be_visible()

    tab.click("#btn-pause")
    tab.wait_for_function("() => document.querySelector('#core-state').textContent === 'paused'")
    expect(tab.locator("#btn-resume")).to_be_enabled()
    tab.click("#btn-resume")
    tab.wait_for_function("() => document.querySelector('#core-state').textContent === 'running'")


def test_escape_e_stops_the_running_session(page: Page) -> None:
    tab = page.tab
    stack = page.stack
    assert page.state() == "running"
    tab.keyboard.press("Escape")
    tab.wait_for_function("() => ['stopped', 'faulted'].includes(document.querySelector('#core-state').textContent)")
    page.banner("warn", "E-STOP sent", ROBOT)
    expect(tab.locator("#ended")).to_be_visible()
    for b in ("#btn-pause", "#btn-resume", "#btn-stop"):
        expect(tab.locator(b)).to_be_disabled()
    s = stack.session_when_ended(stack.records["session"])
    assert s["outcome"] in ("stopped", "faulted"), s
    expect(tab.locator("#ended-outcome")).to_contain_text(s["outcome"], timeout=20_000)
    page.shot("live-estopped")


def test_the_e_stop_button_sends_nothing_when_no_session_runs(page: Page) -> None:
    page.go("/patients")
    page.tab.click("#estop")
    page.banner("warn", "no session is running")


def test_history_summary_plots_and_exports(page: Page, tmp_path: Path) -> None:
    tab = page.tab
    sid = page.stack.records["session"]
    page.go(f"/sessions/{sid}")
    expect(tab.locator("#session-summary")).to_contain_text("Duration", timeout=20_000)
    expect(tab.locator("#h-plot-omega")).to_be_visible()
    expect(tab.locator("#rom-table")).to_contain_text("θ [deg]")
    page.shot("history")
    for fmt, ext, magic in (
        ("csv", "csv", b""),
        ("json", "json", b"{"),
        ("hdf5", "h5", b"\x89HDF"),
        ("report", "html", b""),
    ):
        with tab.expect_download() as info:
            tab.click(f"#export-{fmt}")
        download = info.value
        assert download.suggested_filename == f"genu-session-{sid}.{ext}"
        saved = tmp_path / download.suggested_filename
        download.save_as(saved)
        data = saved.read_bytes()
        assert data.startswith(magic) and len(data) > 100, (fmt, data[:40])
        page.banner("ok", f"Saved genu-session-{sid}.{ext}")
    assert json.loads((tmp_path / f"genu-session-{sid}.json").read_text())


def test_the_patient_page_lists_the_session_in_its_trends(page: Page) -> None:
    tab = page.tab
    page.go(f"/patients/{page.stack.records['patient']}")
    sid = page.stack.records["session"]
    expect(tab.locator("#trends-table")).to_contain_text(f"#{sid}", timeout=20_000)
    expect(tab.locator("a.chip", has_text=f"#{sid}")).to_be_visible()
    page.shot("patient")


def test_the_plot_module_redraws_four_plots_of_600_points_at_20_hz(page: Page) -> None:
    ms = page.tab.evaluate(
        """async () => {
            const { Plot } = await import("/static/js/plot.js");
            const box = document.createElement("div");
            document.body.append(box);
            const plots = [];
            const x = Float64Array.from({ length: 600 }, (_, i) => i / 20);
            for (let k = 0; k < 4; k++) {
                const c = document.createElement("canvas");
                c.style.cssText = "width: 430px; height: 250px; display: block";
                box.append(c);
                const p = new Plot(c, { title: "t", series: [{ label: "a" }, { label: "b" }],
                                        limits: [{ value: 0.5, label: "lim" }], shadeLabel: "s" });
                p.set(0, x, x.map((v) => Math.sin(v + k)));
                p.set(1, x, x.map((v) => Math.cos(v * 2)));
                p.shade([[3, 6], [12, 14]]);
                plots.push(p);
            }
            const n = 100;
            const t0 = performance.now();
            for (let i = 0; i < n; i++) for (const p of plots) p.draw();
            const per = (performance.now() - t0) / n;
            for (const p of plots) p.destroy();
            box.remove();
            return per;
        }"""
    )
    print(f"plot module: {ms:.2f} ms per redraw of 4 plots x 2 series x 600 points")
    assert ms < 25.0  # half the 50 ms a 20 Hz redraw may take


def test_a_server_without_a_viewer_says_so_on_the_live_page(browser, stack: Stack) -> None:
    other = Page(browser, stack)
    try:

        def without_viewer(route) -> None:
            route.fulfill(json=route.fetch().json() | {"viewer_url": None})

        other.tab.route("**/api/v1/config", without_viewer)
        other.login()
        other.go(f"/live/{stack.records['session']}")
        expect(other.tab.get_by_text("3D view not configured on this server")).to_be_visible()
        expect(other.tab.locator("#viewer-frame")).to_be_hidden()
        expect(other.tab.locator("#viewer-toggle")).to_have_count(0)
        assert not other.errors, other.errors
    finally:
        other.context.close()


def test_an_expired_token_returns_to_the_login(page: Page) -> None:
    tab = page.tab
    page.go("/patients")
    tab.evaluate("sessionStorage.setItem('genu.token', 'not-a-token')")
    page.go(f"/patients/{page.stack.records['patient']}")
    expect(tab).to_have_url(re.compile(r"#/login$"))
    page.banner("error", "log in again")
    page.login()
    expect(tab).to_have_url(re.compile(rf"#/patients/{page.stack.records['patient']}$"))
