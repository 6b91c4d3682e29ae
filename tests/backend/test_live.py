"""The dashboard's live feed and rehearsals, over real HTTP against ``genu api`` and a real core on Zenoh:
the SSE state stream (rate, content, auth), the latest state, the installation config, and rehearsals on
the simulated robot (queued, progress, result, bad input)."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Iterator

import httpx
import pytest

from tests.backend.conftest import fresh_database
from tests.backend.test_sessions import ROBOT, T1, Stack

VIEWER_URL = "http://127.0.0.1:18080"


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    # SQLite only: these endpoints read the database for the token and one duration, which
    # test_sessions.py and test_api.py already cover on both databases
    tmp = tmp_path_factory.mktemp("live")
    for url in fresh_database("sqlite", tmp):
        s = Stack(tmp, url, {"GENU_VIEWER_URL": VIEWER_URL, "GENU_ROBOTS": f"{ROBOT},spare2"})
        try:
            yield s
        finally:
            s.close()


def read_events(client: httpx.Client, robot: str, seconds: float) -> tuple[list[dict], int]:
    """The state messages of ``seconds`` of the live stream, and the number of keepalive comments."""
    messages: list[dict] = []
    keepalives = 0
    deadline = time.monotonic() + seconds
    with client.stream("GET", f"/robots/{robot}/live", timeout=10.0) as r:
        assert r.status_code == 200, r.read()
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line.startswith("data: "):
                messages.append(json.loads(line[6:]))
            elif line.startswith(": keepalive"):
                keepalives += 1
            if time.monotonic() > deadline:
                break
    return messages, keepalives


def test_config_names_the_viewer_the_robots_and_the_evader_limits(stack):
    r = stack.therapist.get("/config")
    assert r.status_code == 200, r.text
    assert r.json() == {
        "viewer_url": VIEWER_URL,
        "robots": [ROBOT, "spare2"],
        "omega_lim_deg": 2.0,
        "det_jd_lim": 0.015,
    }
    assert httpx.get(f"{stack.backend.url}/api/v1/config").status_code == 401


def test_the_live_stream_carries_the_cores_state_at_about_25_per_second(stack):
    messages, _ = read_events(stack.therapist, ROBOT, 2.0)
    rate = len(messages) / 2.0
    assert 18.0 <= rate <= 27.0, rate
    seqs = [m["seq"] for m in messages]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert all(m["robot"] == ROBOT and m["v"] == 1 for m in messages)
    # the core ticks at 100 Hz: consecutive samples are about 4 ticks apart
    assert 2.0 <= (seqs[-1] - seqs[0]) / (len(seqs) - 1) <= 6.0
    m = messages[-1]
    assert len(m["y"]) == 4 and len(m["omega_deg"]) == 6 and m["omega_min_deg"] == pytest.approx(min(m["omega_deg"]))
    assert m["state"] in ("idle", "finished", "stopped", "loaded") and m["time_left_s"] is None


def test_the_live_stream_refuses_a_missing_or_bad_token(stack):
    url = f"{stack.backend.url}/api/v1/robots/{ROBOT}/live"
    assert httpx.get(url, timeout=5.0).status_code == 401
    r = httpx.get(url, headers={"Authorization": "Bearer nope"}, timeout=5.0)
    assert r.status_code == 401 and "token" in r.json()["detail"]
    assert stack.therapist.get("/robots/bad%2Fid/live").status_code in (404, 422)


def test_a_silent_robot_gets_keepalives_and_its_state_is_503(stack):
    messages, keepalives = read_events(stack.therapist, "spare2", 2.5)
    assert messages == [] and keepalives >= 1
    r = stack.therapist.get("/robots/spare2/state")
    assert r.status_code == 503 and "spare2" in r.json()["detail"]
    assert stack.therapist.get("/robots/spare2/status").status_code == 503


def test_the_latest_state_and_the_status_of_a_live_robot(stack):
    read_events(stack.therapist, ROBOT, 0.3)
    r = stack.therapist.get(f"/robots/{ROBOT}/state")
    assert r.status_code == 200, r.text
    assert r.json()["robot"] == ROBOT
    periods = []
    for _ in range(7):  # the last tick's period: one late tick makes the next one early (absolute deadlines)
        st = stack.therapist.get(f"/robots/{ROBOT}/status").json()
        assert st["ok"] is True
        periods.append(st["loop"]["period_ms"])
        time.sleep(0.03)
    assert statistics.median(periods) == pytest.approx(10.0, abs=1.0), periods


def test_during_a_session_the_stream_has_its_progress_and_time_left(stack):
    sched = stack.schedule(T1[0:400])
    r = stack.therapist.post("/sessions", json={"schedule_id": sched["id"]})
    assert r.status_code == 201, r.text
    s = r.json()
    messages, _ = read_events(stack.therapist, ROBOT, 1.5)
    running = [m for m in messages if m["session"] == s["session_key"] and m["state"] == "running"]
    assert len(running) >= 20
    first, last = running[0], running[-1]
    assert 0.0 <= first["progress"] < last["progress"] <= 1.0
    # 400 rows at 10 ms: 4 s in all
    assert last["time_left_s"] == pytest.approx(sched["duration_s"] * (1.0 - last["progress"]), abs=1e-6)
    assert 0.0 < last["time_left_s"] < first["time_left_s"] <= 4.0
    stack.wait_session(s["id"], lambda x: x["outcome"] is not None)


def wait_rehearsal(client: httpx.Client, rid: int, timeout: float = 60.0) -> tuple[dict, list[float]]:
    seen = []
    deadline = time.monotonic() + timeout
    while True:
        r = client.get(f"/rehearsals/{rid}").json()
        seen.append(r["progress"])
        if r["status"] in ("done", "failed"):
            return r, seen
        assert time.monotonic() < deadline, r
        time.sleep(0.05)


def test_a_rehearsal_runs_the_profile_on_the_simulated_robot_and_reports(stack):
    from tests.backend.test_sessions import lab_text

    r = stack.therapist.post("/profiles", data={"name": "T1-rehearse"}, files={"position": ("t1.txt", lab_text(T1))})
    assert r.status_code == 201, r.text
    profile = r.json()
    r = stack.therapist.post(f"/profiles/{profile['id']}/rehearsals", json={"patient": "leg", "evader": True})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["status"] in ("queued", "running") and job["result"] is None
    done, seen = wait_rehearsal(stack.admin, job["id"])  # any role reads it
    assert done["status"] == "done", done
    assert any(0.0 < p < 1.0 for p in seen) and done["progress"] == 1.0
    res = done["result"]
    # the paper's T1 with the evader: stable, the evader engages, Omega_min stays above 1 deg
    assert res["diverged"] is False and res["ticks"] == len(T1)
    assert res["evader_active_s"] is not None and res["omega_min_deg_min"] > 1.0
    assert res["limbs"] == [3, 4] and res["directions"] == [1, -1]
    n = len(done["series"]["t_s"])
    assert 1000 <= n <= 1500 and all(len(v) == n for v in done["series"].values())


def test_a_rehearsal_without_the_evader_shows_the_singularity(stack):
    from tests.backend.test_sessions import lab_text

    r = stack.therapist.post("/profiles", data={"name": "T1-off"}, files={"position": ("t1.txt", lab_text(T1))})
    pid = r.json()["id"]
    r = stack.therapist.post(f"/profiles/{pid}/rehearsals", json={"patient": "none", "evader": False, "seed": 3})
    assert r.status_code == 202, r.text
    done, _ = wait_rehearsal(stack.therapist, r.json()["id"])
    assert done["status"] == "done" and done["seed"] == 3 and done["evader"] is False
    assert done["result"]["omega_min_deg_min"] < 0.5  # it crosses the singular stretch


def test_rehearsal_bad_input_and_roles(stack, tmp_path):
    from tests.backend.test_sessions import lab_text

    pid = stack.therapist.post(
        "/profiles", data={"name": "T1-bad"}, files={"position": ("t1.txt", lab_text(T1[:200]))}
    ).json()["id"]
    r = stack.therapist.post(f"/profiles/{pid}/rehearsals", json={"patient": "push:knee=3@1-2"})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("patient:")
    r = stack.therapist.post(f"/profiles/{pid}/rehearsals", json={"seed": -1})
    assert r.status_code == 422 and r.json()["detail"][0]["msg"].startswith("seed:")
    r = stack.therapist.post("/profiles/999999/rehearsals", json={})
    assert r.status_code == 404 and "999999" in r.json()["detail"]
    r = stack.therapist.get("/rehearsals/999999")
    assert r.status_code == 404 and "999999" in r.json()["detail"]
    r = stack.admin.post(f"/profiles/{pid}/rehearsals", json={})
    assert r.status_code == 403


@pytest.mark.parametrize("revoke", ["logout", "password change"])
def test_the_live_stream_ends_within_1_s_of_its_tokens_revocation(stack, revoke):
    viewer = f"live-{revoke.split()[0]}"
    r = stack.admin.post("/users", json={"name": viewer, "role": "viewer", "password": "secret-pass-word"})
    assert r.status_code == 201, r.text
    c = stack.client(viewer, "secret-pass-word")
    before = after = 0
    revoked_at = ended_at = None
    with c.stream("GET", f"/robots/{ROBOT}/live", timeout=10.0) as s:
        assert s.status_code == 200
        for line in s.iter_lines():
            if not line.startswith("data: "):
                continue
            if revoked_at is None:
                before += 1
                if before == 10:
                    if revoke == "logout":
                        with httpx.Client(base_url=c.base_url, headers=c.headers) as other:
                            assert other.post("/auth/logout").status_code == 204
                    else:
                        body = {"password": "another-pass-word"}
                        assert stack.admin.patch(f"/users/{r.json()['id']}", json=body).status_code == 200
                    revoked_at = time.monotonic()
            else:
                after += 1
                assert time.monotonic() - revoked_at < 3.0, "the stream outlived its token"
        ended_at = time.monotonic()
    print(f"\nlive stream after {revoke}: {after} messages, closed {ended_at - revoked_at:.2f} s after")
    assert revoked_at is not None and ended_at - revoked_at < 1.0
    assert after <= 30  # 25 a second: at most about a second's worth
    c.close()
