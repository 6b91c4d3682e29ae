"""The dashboard's e-stop under load: reply latency and how soon the core has stopped, side by side for no load,
30 concurrent report exports and 50 live streams, in one run.

Run from the repository root:  .venv/bin/python bench/bench_estop.py [--trials 20] [--ticks 12000]
A real ``genu core`` (simulated robot) and a real ``genu api`` (uvicorn, SQLite) as subprocesses on loopback.
Each trial starts a session (POST /sessions: T1's first 6 s), lets it run 0.3 s, then POSTs its e-stop:

* reply: from sending the request to its 200 (the core has replied, and the command is recorded);
* core stopped: from sending the request to the first state message the core published in state
  ``stopped`` (its ``sent_ns``, CLOCK_MONOTONIC as the bench's own clock), received over Zenoh here. The core
  brakes on its control thread before it replies, and its telemetry thread publishes that tick's state after
  it: this figure bounds the brake from above, and may exceed the reply by up to a period.

The load runs in another process (so the bench's own GIL does not time it): 30 clients each asking for the
HTML report of a finished session of ``--ticks`` ticks, again as soon as one arrives; 50 clients each
holding the dashboard's live stream (SSE, 25 Hz) open and reading it; or, beyond the issue's three, one
client keeping the API's rehearsal worker busy (a T1 rehearsal, queue full). Goal (the safe-session issue): reply
p99 <= 100 ms with the core already stopped; at most 250 ms on this 2-core machine.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import numpy as np
from _api import free_port, login, running_api, token
from _record import record
from bench_export import store_session, tick_lines

from controlcore.tables import lab_table

ROBOT = "benchbot"
GOAL_P99_S = 0.100
MACHINE_P99_S = 0.250
LOADS = (("none", 0), ("report exports", 30), ("live streams", 50), ("rehearsal", 1))


# ---------------------------------------------------------------- the load (a child process)
async def _exports(base: str, tok: str, session_id: int, n: int, stop_at: float) -> int:
    done = 0
    headers = {"Authorization": f"Bearer {tok}"}
    async with httpx.AsyncClient(base_url=f"{base}/api/v1", headers=headers, timeout=300.0) as c:

        async def one() -> None:
            nonlocal done
            while time.monotonic() < stop_at:
                r = await c.get(f"/sessions/{session_id}/export", params={"format": "report"})
                r.raise_for_status()
                done += 1

        await asyncio.gather(*(one() for _ in range(n)))
    return done


async def _streams(base: str, tok: str, n: int, stop_at: float) -> int:
    events = 0
    headers = {"Authorization": f"Bearer {tok}"}
    limits = httpx.Limits(max_connections=n + 5)
    async with httpx.AsyncClient(base_url=f"{base}/api/v1", headers=headers, timeout=30.0, limits=limits) as c:

        async def one() -> None:
            nonlocal events
            async with c.stream("GET", f"/robots/{ROBOT}/live") as r:
                r.raise_for_status()
                async for line in r.aiter_lines():
                    events += line.startswith("data:")
                    if time.monotonic() > stop_at:
                        return

        await asyncio.gather(*(one() for _ in range(n)))
    return events


async def _rehearsals(base: str, tok: str, profile_id: int, stop_at: float) -> int:
    """Keeps the API's rehearsal worker busy (its queue full): counts the rehearsals accepted."""
    accepted = 0
    headers = {"Authorization": f"Bearer {tok}"}
    async with httpx.AsyncClient(base_url=f"{base}/api/v1", headers=headers, timeout=30.0) as c:
        while time.monotonic() < stop_at:
            r = await c.post(f"/profiles/{profile_id}/rehearsals", json={"patient": "leg"})
            if r.status_code == 202:
                accepted += 1
            elif r.status_code == 429:
                await asyncio.sleep(0.5)
            else:
                r.raise_for_status()
    return accepted


def load_main(args: argparse.Namespace) -> int:
    stop_at = time.monotonic() + args.seconds
    if args.load == "report exports":
        n = asyncio.run(_exports(args.base, args.token, args.session, args.n, stop_at))
    elif args.load == "rehearsal":
        n = asyncio.run(_rehearsals(args.base, args.token, args.session, stop_at))
    else:
        n = asyncio.run(_streams(args.base, args.token, args.n, stop_at))
    print(n, flush=True)
    return 0


# ---------------------------------------------------------------- the trials
class StateWatch:
    """Every state message of the robot's core: (sent_ns, state), received over Zenoh."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from controlcore.service import zenoh_config

        self._z = zenoh.open(zenoh_config(connect=[endpoint]))
        self._seen: list[tuple[int, str]] = []
        self._lock = threading.Lock()
        self._sub = self._z.declare_subscriber(f"genu/{ROBOT}/state", self._on)

    def _on(self, sample) -> None:
        msg = json.loads(sample.payload.to_bytes())
        with self._lock:
            self._seen.append((msg["sent_ns"], msg["state"]))
            del self._seen[:-500]

    def stopped_after(self, t0_ns: int, timeout_s: float = 5.0) -> int | None:
        """sent_ns of the first 'stopped' state message published after t0_ns (waited for)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                found = [ns for ns, st in self._seen if ns > t0_ns and st == "stopped"]
            if found:
                return found[0]
            time.sleep(0.005)
        return None

    def close(self) -> None:
        self._z.close()


def schedules(client: httpx.Client, count: int) -> list[int]:
    patient = client.post(
        "/patients", json={"code": "ESTOP-1", "name": "Bench", "date_of_birth": "1960-01-01", "side": "left"}
    ).json()
    table = "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in lab_table("T1")[:600])
    profile = client.post("/profiles", data={"name": "T1-6s"}, files={"position": ("t1.txt", table)}).json()
    out = []
    for k in range(count):
        body = {
            "patient_id": patient["id"], "profile_id": profile["id"], "robot": ROBOT,
            "start": (datetime.now(UTC) + timedelta(days=30 + k)).isoformat(),
            "params": {"gain_adm": [0.01] * 4, "speed_scale": 1.0},
        }  # fmt: skip
        r = client.post("/schedules", json=body)
        r.raise_for_status()
        out.append(r.json()["id"])
    return out


def trial(client: httpx.Client, watch: StateWatch, schedule_id: int) -> tuple[float, float]:
    r = client.post("/sessions", json={"schedule_id": schedule_id})
    if r.status_code != 201:
        raise SystemExit(f"POST /sessions: {r.status_code} {r.text[:300]}")
    sid = r.json()["id"]
    time.sleep(0.3)
    t0 = time.monotonic_ns()
    r = client.post(f"/sessions/{sid}/estop")
    t_reply = time.monotonic_ns()
    if r.status_code != 200 or r.json()["reply"]["state"] != "stopped":
        raise SystemExit(f"e-stop: {r.status_code} {r.text[:300]}")
    stopped = watch.stopped_after(t0)
    if stopped is None:
        raise SystemExit("the core published no 'stopped' state within 5 s of the e-stop")
    return (t_reply - t0) / 1e9, (stopped - t0) / 1e9


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--ticks", type=int, default=12_000, help="ticks of the session whose report is exported")
    ap.add_argument("--load", help=argparse.SUPPRESS)
    ap.add_argument("--base", help=argparse.SUPPRESS)
    ap.add_argument("--token", help=argparse.SUPPRESS)
    ap.add_argument("--session", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.load:
        return load_main(args)

    genu = str(Path(sys.executable).with_name("genu"))
    load_before = os.getloadavg()[0]
    results: list[tuple[str, int, list[float], list[float], int]] = []
    with tempfile.TemporaryDirectory() as tmp:
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        core = subprocess.Popen(
            [genu, "core", "--robot", ROBOT, "--listen", endpoint, "--log-dir", f"{tmp}/logs"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        watch = None
        try:
            assert core.stdout is not None
            if not core.stdout.readline().startswith("genu core: robot"):
                raise SystemExit("genu core did not start")
            url = f"sqlite:///{tmp}/bench.db"
            with running_api(url, tmp, core=(ROBOT, endpoint)) as (base, _pid), login(base) as client:
                recorded = store_session(url, client, tick_lines(args.ticks))
                t1 = client.get("/profiles", params={"name": "T1"}).json()["data"][0]["id"]
                ids = iter(schedules(client, args.trials * len(LOADS) + 1))
                watch = StateWatch(endpoint)
                trial(client, watch, next(ids))  # warm-up: the API's first session, the core's first load
                tok = token(base)
                for name, n in LOADS:
                    child = None
                    if n:
                        child = subprocess.Popen(
                            [sys.executable, __file__, "--load", name, "--base", base, "--token", tok,
                             "--session", str(t1 if name == "rehearsal" else recorded), "--n", str(n),
                             "--seconds", str(3.0 + 2.0 * args.trials)],
                            stdout=subprocess.PIPE, text=True,
                        )  # fmt: skip
                        time.sleep(3.0)  # every client connected and the queue of exports full
                    replies, stops = [], []
                    for _ in range(args.trials):
                        reply_s, stopped_s = trial(client, watch, next(ids))
                        replies.append(reply_s)
                        stops.append(stopped_s)
                    done = 0
                    if child is not None:
                        out, _ = child.communicate(timeout=600)
                        done = int(out.strip() or 0)
                    results.append((name, n, replies, stops, done))
        finally:
            if watch is not None:
                watch.close()
            core.terminate()
            core.wait(timeout=15)

    def ms(v: float) -> str:
        return f"{v * 1e3:8.1f}"

    print(f"genu e-stop: {args.trials} trials per load; genu core (sim) + genu api (uvicorn, SQLite) on loopback;")
    print(f"  reports of a {args.ticks}-tick session; goal reply p99 <= {GOAL_P99_S * 1e3:g} ms "
          f"({MACHINE_P99_S * 1e3:g} ms at most here), the core stopped before the reply; machine load "
          f"{load_before:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")  # fmt: skip
    print(f"{'load':<22} {'done':>7} {'reply med':>9} {'p99':>8} {'stopped med':>11} {'p99':>8}   result  (ms)")
    base_reply = statistics.median(results[0][2])
    base_p99 = float(np.percentile(results[0][2], 99))
    ok_all = True
    for name, n, replies, stops, done in results:
        p99 = float(np.percentile(replies, 99))
        ok = p99 <= MACHINE_P99_S  # every reply said "stopped": the core answers once it has braked
        ok_all &= ok
        verdict = ("PASS" if p99 <= GOAL_P99_S else "PASS (machine)") if ok else "MISS"
        label = f"{n} {name}" if n else "no load"
        unit = {"report exports": "exports", "live streams": "events", "rehearsal": "rehearsals"}.get(name, "")
        print(
            f"{label:<22} {done:>7} {ms(statistics.median(replies))} {ms(p99)} {ms(statistics.median(stops)):>11} "
            f"{ms(float(np.percentile(stops, 99)))}   {verdict}" + (f"  [{done} {unit} served meanwhile]" if n else "")
        )
        record(
            "bench_estop", f"e-stop reply, {label}", "ms", statistics.median(replies) * 1e3, p99 * 1e3,
            goal=f"p99 <= {GOAL_P99_S * 1e3:g} ms ({MACHINE_P99_S * 1e3:g} ms on this machine)",
            verdict="PASS" if ok else "MISS", peer="no load, same run", peer_median=base_reply * 1e3,
            peer_p99=base_p99 * 1e3,
            note=f"core stopped median {statistics.median(stops) * 1e3:.1f} ms, "
            f"p99 {float(np.percentile(stops, 99)) * 1e3:.1f} ms; {done} {unit or 'requests'} served meanwhile",
        )  # fmt: skip
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
