"""The clinic service probed as an attacker on the clinic's network would, against ``genu api`` as a real
process (its memory read from /proc/<pid>/status): request bodies, plot sizes, unknown robots, password
guessing, revoked tokens, weak passwords, security headers and the last admin. The live stream's revocation
is in test_live.py (it needs a core), the file modes in test_file_modes.py, the compose file in
test_deploy.py."""

from __future__ import annotations

import re
import select
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.backend.conftest import create_account
from tests.backend.test_cli_backend import GENU, environ
from tests.test_service import free_port

MB = 1024 * 1024
ADMIN_PASSWORD = "root-password"
PASSWORD = "secret-pass-word"
VIEWER_URL = "http://127.0.0.1:18081"


def rss_bytes(pid: int) -> int:
    """The process's resident set (VmRSS), in bytes."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


class PeakRss:
    """The largest VmRSS of ``pid`` seen while the block runs (sampled every 5 ms), minus the one before."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.before = self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        while not self._stop.wait(0.005):
            self.peak = max(self.peak, rss_bytes(self.pid))

    def __enter__(self) -> PeakRss:
        self.before = self.peak = rss_bytes(self.pid)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, rss_bytes(self.pid))

    @property
    def growth(self) -> int:
        return self.peak - self.before


class Api:
    """``genu api`` on a fresh SQLite database, no core; an admin ``root`` and a therapist and viewer."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.database_url = f"sqlite:///{tmp / 'genu.db'}"
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = environ(tmp, self.database_url) | {
            "GENU_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}",
            "GENU_ROBOTS": "genu1,genu2",
            "GENU_VIEWER_URL": VIEWER_URL,
        }
        self.proc = subprocess.Popen(
            [GENU, "api", "--port", str(self.port)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        self.clients: list[httpx.Client] = []
        try:
            deadline = time.monotonic() + 30.0
            while True:
                assert self.proc.poll() is None, "genu api exited"
                try:
                    if httpx.get(f"{self.url}/healthz", timeout=2.0).status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                assert time.monotonic() < deadline, "genu api did not start"
                time.sleep(0.1)
            create_account(self.database_url, "root", "admin", ADMIN_PASSWORD)
            self.admin = self.client("root", ADMIN_PASSWORD)
            self.therapist = self.account("therapist")
            self.viewer = self.account("viewer")
        except BaseException:
            self.close()
            raise

    def login(self, name: str, password: str) -> httpx.Response:
        return httpx.post(f"{self.url}/api/v1/auth/login", data={"username": name, "password": password})

    def client(self, name: str, password: str) -> httpx.Client:
        r = self.login(name, password)
        assert r.status_code == 200, r.text
        token = r.json()["access_token"]
        c = httpx.Client(base_url=f"{self.url}/api/v1", headers={"Authorization": f"Bearer {token}"}, timeout=60)
        self.clients.append(c)
        return c

    _n = 0

    def account(self, role: str, password: str = PASSWORD) -> httpx.Client:
        Api._n += 1
        name = f"{role}{Api._n}"
        r = self.admin.post("/users", json={"name": name, "role": role, "password": password})
        assert r.status_code == 201, r.text
        return self.client(name, password)

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    a = Api(tmp_path_factory.mktemp("harden"))
    try:
        yield a
    finally:
        a.close()


# ---------------------------------------------------------------- request bodies


def send_large_body(port: int, path: str, size: int, token: str | None, chunked: bool) -> tuple[int, int]:
    """POST ``size`` bytes of a JSON array to ``path`` as fast as the server takes them, until it answers
    or closes; returns (HTTP status, bytes of body the server accepted before that)."""
    head = [f"POST {path} HTTP/1.1", f"Host: 127.0.0.1:{port}", "Content-Type: application/json"]
    head.append("Transfer-Encoding: chunked" if chunked else f"Content-Length: {size}")
    if token:
        head.append(f"Authorization: Bearer {token}")
    chunk = b"[" + b"1," * (32 * 1024) + b"1]"  # one JSON array per chunk: the body is not valid JSON, no matter
    sent = 0
    with socket.create_connection(("127.0.0.1", port), timeout=10.0) as s:
        s.sendall(("\r\n".join(head) + "\r\n\r\n").encode())
        s.setblocking(False)
        pending = b""
        while sent < size:
            readable, writable, _ = select.select([s], [s], [], 10.0)
            if readable:
                break
            if writable:
                if not pending:
                    pending = (b"%x\r\n%s\r\n" % (len(chunk), chunk)) if chunked else chunk
                try:
                    n = s.send(pending)
                except (BrokenPipeError, ConnectionResetError):
                    break
                pending = pending[n:]
                sent += n
        s.setblocking(True)
        reply = b""
        try:
            while b"\r\n" not in reply:
                data = s.recv(4096)
                if not data:
                    break
                reply += data
        except ConnectionResetError:
            pass
    status = int(reply.split(b" ", 2)[1]) if reply.startswith(b"HTTP/1.1 ") else 0
    return status, sent


@pytest.mark.parametrize("chunked", [False, True], ids=["content-length", "chunked"])
def test_a_200_mb_body_is_refused_before_it_is_read(api, chunked):
    token = api.therapist.headers["Authorization"].removeprefix("Bearer ")
    results: dict[str, tuple[int, int]] = {}

    def probe(key: str, tok: str | None) -> None:
        results[key] = send_large_body(api.port, "/api/v1/patients", 200 * MB, tok, chunked)

    with PeakRss(api.proc.pid) as rss:
        probe("no token", None)
        probe("token", token)
        two = [threading.Thread(target=probe, args=(f"parallel {i}", None if i else token)) for i in range(2)]
        for t in two:
            t.start()
        for t in two:
            t.join()
    print(f"\nbody cap ({'chunked' if chunked else 'content-length'}): RSS +{rss.growth / MB:.1f} MB;", results)
    assert results["no token"][0] == 401 and results["parallel 1"][0] == 401
    assert results["token"][0] == 413 and results["parallel 0"][0] == 413
    # what the server took in before it answered: the 1 MB cap and the sockets' buffers, not 200 MB
    assert all(sent < 16 * MB for _, sent in results.values()), results
    assert rss.growth < 50 * MB, rss.growth
    # the API still answers, and an ordinary body still goes through
    r = api.therapist.post(
        "/patients", json={"code": f"P-cap-{chunked}", "name": "Ana", "date_of_birth": "1961-04-30", "side": "left"}
    )
    assert r.status_code == 201, r.text


def test_a_json_body_over_1_mb_is_413_and_an_upload_keeps_its_8_mb_per_file(api):
    big = {"code": "P-big", "name": "Ana", "date_of_birth": "1961-04-30", "side": "left", "notes": "x" * (MB + 10)}
    r = api.therapist.post("/patients", json=big)
    assert r.status_code == 413, r.text
    r = httpx.post(f"{api.url}/api/v1/patients", json=big)  # no token: the 401 comes first
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", r.text
    r = api.therapist.post("/profiles", data={"name": "big"}, files={"position": ("p", b"0" * (9 * MB))})
    assert r.status_code == 413 and "position: larger than 8 MB" in r.text, r.text


# ---------------------------------------------------------------- plot size


def store_long_profile(database_url: str, rows: int, spike_row: int, spike_m: float) -> tuple[int, float]:
    """A profile of ``rows`` rows stored directly (its table is larger than an upload may be): the lab's T1
    resampled, with a one-row spike of ``spike_m`` on xm at ``spike_row`` (0-based); its id and the spike's xm."""
    from backend import feasibility as feas
    from controlcore.tables import lab_table
    from db.engine import make_engine, make_sessionmaker
    from db.models import Profile

    t1 = lab_table("T1")
    s = np.linspace(0.0, len(t1) - 1, rows)
    y = np.column_stack([np.interp(s, np.arange(len(t1)), t1[:, j]) for j in range(4)])
    y[spike_row, 0] += spike_m
    engine = make_engine(database_url)
    try:
        with make_sessionmaker(engine)() as db:
            p = Profile(
                name=f"long-{rows}",
                version=1,
                rows=rows,
                dt_s=0.01,
                position=feas.to_bytes(y),
                force=feas.to_bytes(np.zeros_like(y)),
                feasibility=feas.feasibility(y, 0.01),
            )
            db.add(p)
            db.commit()
            return p.id, float(y[spike_row, 0])
    finally:
        engine.dispose()


def test_a_290000_row_plot_is_cut_to_2000_points_a_series_with_its_spike(api):
    rows, spike_row, spike = 290_000, 123_457, 0.005
    pid, spiked = store_long_profile(api.database_url, rows, spike_row, spike)
    replies: list[httpx.Response] = []

    def fetch() -> None:
        with httpx.Client(headers=api.viewer.headers, timeout=120) as c:
            replies.append(c.get(f"{api.url}/api/v1/profiles/{pid}/plot"))

    with PeakRss(api.proc.pid) as rss:
        threads = [threading.Thread(target=fetch) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    sizes = [len(r.content) for r in replies]
    print(f"\nplot of {rows} rows, 8 at once: RSS +{rss.growth / MB:.1f} MB, replies {max(sizes) / MB:.3f} MB each")
    assert [r.status_code for r in replies] == [200] * 8, replies[0].text
    assert max(sizes) <= MB
    d = replies[0].json()
    series = [d["t"], d["xm"], d["zm"], d["theta"], d["psi"], d["omega_min_deg"], d["det_jd"], *d["force"].values()]
    assert all(len(x) == len(d["t"]) <= 2000 for x in series)
    assert d["t"][0] == 0.0 and d["t"][-1] == pytest.approx((rows - 1) * 0.01)
    assert np.all(np.diff(d["t"]) >= 0)
    # the one-row spike is kept at its full height, near its time
    xm, t = np.array(d["xm"]), np.array(d["t"])
    (at,) = np.flatnonzero(xm == spiked)
    assert abs(t[at] - spike_row * 0.01) <= rows * 0.01 / 1000
    near = xm[np.abs(t - t[at]) < 20.0]
    assert spiked > np.sort(near)[-2] + 0.8 * spike  # stands out from its neighbours
    assert rss.growth < 150 * MB, rss.growth


def test_a_short_profile_plot_keeps_every_row(api):
    pid, _ = store_long_profile(api.database_url, 1500, 700, 0.0)
    d = api.viewer.get(f"/profiles/{pid}/plot").json()
    assert len(d["t"]) == len(d["xm"]) == 1500 and d["t"][1] == pytest.approx(0.01)


# ---------------------------------------------------------------- security headers


def test_the_dashboard_and_the_api_send_the_security_headers(api):
    for r in (
        httpx.get(f"{api.url}/"),
        httpx.get(f"{api.url}/static/js/app.js"),
        api.viewer.get("/auth/me"),
        httpx.get(f"{api.url}/api/v1/patients"),  # a 401 too
    ):
        h = r.headers
        assert h["x-content-type-options"] == "nosniff" and h["x-frame-options"] == "DENY", r.url
        assert h["referrer-policy"] == "no-referrer", r.url
        csp = dict(d.strip().split(" ", 1) for d in h["content-security-policy"].split(";"))
        assert csp["script-src"] == "'self'" and csp["style-src"] == "'self'" and csp["default-src"] == "'self'"
        assert csp["frame-src"] == VIEWER_URL and csp["frame-ancestors"] == "'none'", csp
    index = httpx.get(f"{api.url}/").text
    # no inline script: every <script> has a src, and no element has an on* handler
    assert "<script" in index and all("src=" in tag for tag in index.split("<script")[1:])
    assert re.search(r"<[^>]*\son[a-z]+\s*=", index) is None and "style=" not in index


# ---------------------------------------------------------------- unknown robots


def test_unknown_robots_are_404_and_leave_nothing_behind(api):
    c = api.viewer
    for _ in range(50):  # warm up: the first requests allocate what every later one reuses
        c.get("/robots/warm-up/state")
    rng = np.random.default_rng(7)
    n = 2000
    with PeakRss(api.proc.pid) as rss:
        codes = {c.get(f"/robots/r{rng.integers(1 << 62):x}/state").status_code for _ in range(n)}
    after = rss_bytes(api.proc.pid) - rss.before
    print(f"\n{n} unknown robots: RSS {after / MB:+.1f} MB after, peak {rss.growth / MB:+.1f} MB")
    assert codes == {404}
    # the same number of subscriptions had cost 15 kB each (+30 MB): here a few MB of allocator noise at most
    assert after < 8 * MB, after
    assert c.get("/robots/nope/status").status_code == 404 and c.get("/robots/nope/live").status_code == 404
    assert "not one of the clinic's robots" in c.get("/robots/nope/state").json()["detail"]
    # the clinic's own robots are still served (no core here: 503 naming it)
    assert c.get("/robots/genu2/state").status_code == 503
    assert httpx.get(f"{api.url}/api/v1/robots/nope/live").status_code == 401  # no token: no answer about names


# ---------------------------------------------------------------- password guessing


def from_address(api: Api, address: str) -> httpx.Client:
    """A client whose connections come from ``address`` (another host of the clinic's network)."""
    return httpx.Client(base_url=api.url, transport=httpx.HTTPTransport(local_address=address), timeout=30)


def test_password_guessing_is_throttled_per_account_and_per_client_and_audited(api):
    name = "guessed"
    api.admin.post("/users", json={"name": name, "role": "viewer", "password": PASSWORD}).raise_for_status()
    with from_address(api, "127.0.0.2") as attacker:
        codes, retry_after = [], []
        t0 = time.monotonic()  # before the first failure: the minute's window opens after it
        for i in range(200):
            r = attacker.post("/api/v1/auth/login", data={"username": name, "password": f"guess-{i}"})
            codes.append(r.status_code)
            if r.status_code == 429:
                retry_after.append((int(r.headers["retry-after"]), time.monotonic() - t0))
        waits = [w for w, _ in retry_after]
        print(f"\n200 guesses: {codes.count(401)} x 401, {codes.count(429)} x 429, Retry-After {max(waits)} s")
        assert codes[:5] == [401] * 5 and codes[5:] == [429] * 195
        # until the first failure is a minute old, however long the guesses took (a loaded machine)
        assert all(60 - elapsed - 1 <= w <= 60 for w, elapsed in retry_after), retry_after
        # the right password too waits for the window: the guesser learns nothing from trying it
        assert attacker.post("/api/v1/auth/login", data={"username": name, "password": PASSWORD}).status_code == 429
        # per client: another account from the same address is refused as well
        r = attacker.post("/api/v1/auth/login", data={"username": "root", "password": ADMIN_PASSWORD})
        assert r.status_code == 429 and "try again in" in r.json()["detail"]
    # per account: the account is refused from another address too, while others log in as usual
    with from_address(api, "127.0.0.3") as other:
        assert other.post("/api/v1/auth/login", data={"username": name, "password": PASSWORD}).status_code == 429
        assert (
            other.post("/api/v1/auth/login", data={"username": "root", "password": ADMIN_PASSWORD}).status_code == 200
        )
    audit = api.admin.get("/audit", params={"entity": "user", "limit": 500}).json()["data"]
    failed = [e for e in audit if e["action"] == "login_failed" and e["actor"] == name]
    assert len(failed) == 202, len(failed)
    reasons = [e["after"]["reason"] for e in reversed(failed)]
    assert reasons[:5] == ["credentials"] * 5 and set(reasons[5:]) == {"throttled"}
    assert {e["after"]["client"] for e in failed} == {"127.0.0.2", "127.0.0.3"}


def test_the_back_off_grows_with_the_failures(api):
    from backend.login_throttle import WINDOWS, LoginThrottle

    t = LoginThrottle()
    waits = []
    for _ in range(20):
        t.failed("ana", "10.0.0.9")
        waits.append(t.retry_after_s("ana", "10.0.0.9"))
    assert [str(w) for w in WINDOWS] == ["5 per 1 minute", "10 per 10 minute", "20 per 1 hour"]
    assert waits[3] is None and 55 <= waits[4] <= 60  # the 5th failure: a minute
    assert 590 <= waits[9] <= 600 and 3590 <= waits[19] <= 3600  # the 10th: 10 minutes; the 20th: an hour
    t.succeeded("ana")
    assert t.retry_after_s("ana", "10.0.0.10") is None and t.retry_after_s("bob", "10.0.0.9") is not None


# ---------------------------------------------------------------- tokens after an account change


def test_a_new_password_or_role_ends_the_accounts_other_tokens_at_once(api):
    name = "changed"
    r = api.admin.post("/users", json={"name": name, "role": "therapist", "password": PASSWORD})
    uid = r.json()["id"]
    first, second = api.client(name, PASSWORD), api.client(name, PASSWORD)
    assert first.get("/auth/me").status_code == 200 and second.get("/auth/me").status_code == 200  # both cached
    new_password = "another-pass-word"
    assert api.admin.patch(f"/users/{uid}", json={"password": new_password}).status_code == 200
    assert first.get("/auth/me").status_code == 401 and second.get("/auth/me").status_code == 401
    third = api.client(name, new_password)
    assert third.get("/auth/me").json()["role"] == "therapist"
    assert api.admin.patch(f"/users/{uid}", json={"role": "viewer"}).status_code == 200
    assert third.get("/auth/me").status_code == 401
    # an unchanged role (or the active flag set to true) ends nothing
    fourth = api.client(name, new_password)
    assert api.admin.patch(f"/users/{uid}", json={"role": "viewer", "active": True}).status_code == 200
    assert fourth.get("/auth/me").json()["role"] == "viewer"


def test_an_admin_changing_its_own_password_keeps_the_token_it_used(api):
    admin2 = api.account("admin")
    me = admin2.get("/auth/me").json()
    other = api.client(me["name"], PASSWORD)
    assert admin2.patch(f"/users/{me['id']}", json={"password": "a-new-admin-pass"}).status_code == 200
    assert admin2.get("/auth/me").status_code == 200 and other.get("/auth/me").status_code == 401


# ---------------------------------------------------------------- the last admin


def test_the_last_active_admin_cannot_be_demoted_or_deactivated(database_url):
    from tests.backend.conftest import LiveServer

    url = database_url  # on SQLite and PostgreSQL (where the other admins' rows are locked FOR UPDATE)
    with LiveServer(url) as server:
        create_account(url, "only", "admin", ADMIN_PASSWORD)
        r = httpx.post(f"{server.url}/api/v1/auth/login", data={"username": "only", "password": ADMIN_PASSWORD})
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        with httpx.Client(base_url=f"{server.url}/api/v1", headers=h) as admin:
            uid = admin.get("/auth/me").json()["id"]
            for change, field in (({"role": "viewer"}, "role"), ({"active": False}, "active")):
                r = admin.patch(f"/users/{uid}", json=change)
                assert r.status_code == 409 and r.json()["detail"].startswith(f"{field}: the last active admin"), r.text
            assert admin.get("/auth/me").json()["role"] == "admin"
            # with a second active admin, the first may step down
            r = admin.post("/users", json={"name": "second", "role": "admin", "password": PASSWORD})
            assert r.status_code == 201, r.text
            assert admin.patch(f"/users/{uid}", json={"role": "viewer"}).status_code == 200


# ---------------------------------------------------------------- password policy


@pytest.mark.parametrize(
    ("password", "rule"),
    [
        ("12345678", "at least 12 characters"),
        (" " * 8, "at least 12 characters"),
        ("\x00" * 8, "must not contain control characters"),
        ("\x00" * 12, "must not contain control characters"),
        ("tab\tin-the-middle", "must not contain control characters"),
        (" " * 12, "must mix two kinds of character"),
        ("123456789012", "must mix two kinds of character"),
        ("qwertyuiopasdf", "must mix two kinds of character"),
        ("1qaz2wsx3edc", "is too common"),
        ("Password1234!", "is too common"),
    ],
)
def test_a_weak_password_is_refused_naming_the_rule(api, password, rule):
    r = api.admin.post("/users", json={"name": "weak", "role": "viewer", "password": password})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("password: "), r.text
    assert rule in r.json()["detail"][0]["msg"], r.text
    uid = api.viewer.get("/auth/me").json()["id"]
    r = api.admin.patch(f"/users/{uid}", json={"password": password})
    assert r.status_code == 422 and rule in r.text, r.text


def test_a_good_password_is_accepted(api):
    r = api.admin.post("/users", json={"name": "strong", "role": "viewer", "password": "knee-bends-at-9"})
    assert r.status_code == 201, r.text


def test_the_running_apis_database_file_is_600(api):
    assert (api.tmp / "genu.db").stat().st_mode & 0o777 == 0o600
