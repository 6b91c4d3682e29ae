"""Read latency of ``genu api`` under 50 concurrent clients, on a seeded SQLite and PostgreSQL database.

Run from the repository root:  .venv/bin/python bench/bench_api_read.py [--clients 50] [--seconds 20] [--procs 1]

For each database (SQLite in a temp folder; PostgreSQL in a fresh database on $GENU_TEST_PG_ADMIN_URL,
default postgresql://postgres@127.0.0.1:5432/test, dropped afterwards, skipped when unreachable): make a
therapist with ``genu admin create-user``, start ``genu api`` (the venv's console script, one uvicorn
process, its Zenoh pointed at an unused port), seed it through the API with 200 patients, 20 profiles (the
lab's T1, 4755 rows) and 200 schedules, then read it on loopback, in turn, through

    GET /patients?q=..  /patients/{id}  /profiles  /profiles/{id}  /schedules  /sessions  /auth/me

The load comes from ``--procs`` separate processes (one by default), each an asyncio loop of raw HTTP/1.1
keep-alive connections, one connection and one login per client: a request is one write, its answer is
read by its status line and Content-Length only, so the clients neither queue on this process's GIL nor
take much of the server's CPU. Before a run each client reads every endpoint once, unmeasured (so the
server's threads, pooled connections and caches are made: its steady state is measured, not its first
second). Each request is timed from the client (time.perf_counter_ns, from the write to the last byte of
the body). A non-200 answer aborts the run, and so does a wrong body: one round
of every endpoint in eight per client is parsed and checked (the ids asked for, the search matching, the
seeded counts).

Three measurements per database:

1. server CPU time per request, each endpoint alone, one client in sequence (from /proc: the server's
   process, not PostgreSQL's);
2. saturation, the goal's reading: N clients, each sending its next request as soon as its last one is
   answered. By Little's law the mean latency is then N / throughput, and throughput is bounded by the
   server's CPU time per request (one core: the GIL), so p99 <= 50 ms needs over N / 50 ms requests/s;
   the figures are printed;
3. N clinic users polling a page: each waits a random 0.1 to 1 s between requests, and as long before
   its first (printed beside, not the goal's reading).

Prints, per endpoint and overall: requests, median, p99 and requests/s, against the goal p99 <= 50 ms
(PASS/MISS per line; the overall line of the saturation run decides the exit status).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import queue
import random
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from itertools import chain
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from _api import login, running_api, token
from _record import record

from controlcore.tables import lab_table

GOAL_MS = 50.0
THINK_S = (0.1, 1.0)
"""Think time of the clinic-user run: uniform in this range [s]."""
CHECK_EVERY = 8
"""One round of every endpoint in this many per client is parsed and checked."""
CPU_PHASE_S = 1.5
"""How long each endpoint is read alone, in sequence, for its server CPU time per request [s]."""
PG_ADMIN_URL = os.environ.get("GENU_TEST_PG_ADMIN_URL", "postgresql://postgres@127.0.0.1:5432/test")
N_PATIENTS, N_PROFILES, N_SCHEDULES = 200, 20, 200
SCHEDULES_PAGE = 100  # the API's default limit
SURNAMES = ("Souza", "Lima", "Costa", "Pereira", "Almeida", "Ferreira", "Rocha", "Dias", "Nunes", "Ramos")
ENDPOINTS = (
    "GET /patients?q=",
    "GET /patients/{id}",
    "GET /profiles",
    "GET /profiles/{id}",
    "GET /schedules",
    "GET /sessions",
    "GET /auth/me",
)


class BenchFailure(Exception):
    """A non-200 answer, a wrong body or a broken connection: the run is void."""


@contextmanager
def sqlite_url() -> Iterator[str]:
    with tempfile.TemporaryDirectory() as tmp:
        yield f"sqlite:///{tmp}/bench.db"


@contextmanager
def postgresql_url() -> Iterator[str | None]:
    """A fresh database, dropped afterwards; None when the server is not reachable."""
    import psycopg

    try:
        admin = psycopg.connect(PG_ADMIN_URL, autocommit=True, connect_timeout=5)
    except psycopg.OperationalError:
        yield None
        return
    name = f"genu_bench_{uuid.uuid4().hex}"
    with admin:
        admin.execute(f'CREATE DATABASE "{name}"')
        try:
            base = PG_ADMIN_URL.rsplit("/", 1)[0].replace("postgresql://", "postgresql+psycopg://", 1)
            yield f"{base}/{name}"
        finally:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def cpu_s(pid: int) -> float | None:
    """User + system CPU time of process ``pid`` so far [s], from /proc (None where there is none)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _ok(r: httpx.Response) -> dict:
    if r.status_code not in (200, 201):
        raise SystemExit(f"{r.request.method} {r.request.url.path}: {r.status_code} {r.text[:300]}")
    return r.json()


def seed(base: str) -> tuple[list[int], list[int]]:
    """Patients, profiles and schedules through the API (8 writers); returns the patient and profile ids."""
    rows = lab_table("T1")
    t1 = "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in rows).encode()
    with login(base) as c, ThreadPoolExecutor(8) as pool:
        patients = list(
            pool.map(
                lambda i: _ok(
                    c.post(
                        "/patients",
                        json={
                            "code": f"P-{i:04d}",
                            "name": f"Ana {SURNAMES[i % len(SURNAMES)]} {i}",
                            "date_of_birth": f"{1940 + i % 50}-0{1 + i % 9}-1{i % 9}",
                            "side": ("left", "right", "both")[i % 3],
                        },
                    )
                )["id"],
                range(N_PATIENTS),
            )
        )
        profiles = list(
            pool.map(
                lambda i: _ok(c.post("/profiles", data={"name": f"T1-{i % 5}"}, files={"position": ("t1.txt", t1)}))[
                    "id"
                ],
                range(N_PROFILES),
            )
        )
        day = datetime.now(UTC).replace(microsecond=0) + timedelta(days=1)

        def book(i: int) -> None:
            _ok(
                c.post(
                    "/schedules",
                    json={
                        "patient_id": patients[i % N_PATIENTS],
                        "profile_id": profiles[i % N_PROFILES],
                        "robot": f"genu{i % 4}",
                        "start": (day + timedelta(hours=i // 4)).isoformat(),
                        "params": {"gain_adm": [0.004, 0.002, 0.04, 0.04], "speed_scale": 1.0},
                    },
                )
            )

        list(pool.map(book, range(N_SCHEDULES)))
    return patients, profiles


# ------------------------------------------------------------------------------------------ the clients

Check = Callable[[Any], bool]


def pick(name: str, rng: random.Random, patients: list[int], profiles: list[int]) -> tuple[str, Check]:
    """A path under /api/v1 for endpoint ``name``, and what its JSON body must satisfy."""
    if name == "GET /patients?q=":
        q = rng.choice(SURNAMES)[: rng.randint(2, 5)].lower()
        return (
            f"/patients?q={q}",
            lambda b: b["count"] >= 1 and all(q in p["code"].lower() or q in p["name"].lower() for p in b["data"]),
        )
    if name == "GET /patients/{id}":
        pid = rng.choice(patients)
        return f"/patients/{pid}", lambda b: b["id"] == pid and b["code"].startswith("P-")
    if name == "GET /profiles":
        return "/profiles", lambda b: b["count"] == N_PROFILES and {p["id"] for p in b["data"]} == set(profiles)
    if name == "GET /profiles/{id}":
        pid = rng.choice(profiles)
        return f"/profiles/{pid}", lambda b: b["id"] == pid and b["feasibility"]["ok"] in (True, False)
    if name == "GET /schedules":
        return "/schedules", lambda b: b["count"] == N_SCHEDULES and len(b["data"]) == SCHEDULES_PAGE
    if name == "GET /sessions":
        return "/sessions", lambda b: b == {"data": [], "count": 0}
    if name == "GET /auth/me":
        return "/auth/me", lambda b: b["name"] == "bench" and b["role"] == "therapist"
    raise ValueError(name)


class Connection:
    """One keep-alive HTTP/1.1 connection with its own bearer token; GETs one at a time."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, port: int, tok: str) -> None:
        self._reader, self._writer = reader, writer
        self._head = f"Host: 127.0.0.1:{port}\r\nAuthorization: Bearer {tok}\r\n\r\n".encode()

    @classmethod
    async def open(cls, port: int, tok: str) -> Connection:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        return cls(reader, writer, port, tok)

    async def get(self, path: str) -> tuple[int, bytes]:
        """The status and body of ``GET /api/v1{path}``."""
        self._writer.write(b"GET /api/v1" + path.encode() + b" HTTP/1.1\r\n" + self._head)
        try:
            head = await self._reader.readuntil(b"\r\n\r\n")
            lower = head.lower()
            at = lower.find(b"\r\ncontent-length:")
            if at < 0:
                raise BenchFailure(f"GET {path}: no Content-Length in {head[:300]!r}")
            length = int(lower[at + 17 : lower.index(b"\r\n", at + 2)])
            body = await self._reader.readexactly(length)
        except (asyncio.IncompleteReadError, ConnectionError) as exc:
            raise BenchFailure(f"GET {path}: connection lost ({exc!r})") from None
        return int(head[9:12]), body

    def close(self) -> None:
        self._writer.close()


async def _client(
    k: int, conn: Connection, patients: list[int], profiles: list[int], deadline: float, think: bool
) -> list[list[float]]:
    """Client ``k`` until ``deadline`` (time.monotonic): per endpoint, the latency of each request [ms]."""
    rng = random.Random(k)
    times: list[list[float]] = [[] for _ in ENDPOINTS]
    n = 0
    if think:  # users arrive spread over a think time, not all in the same millisecond
        await asyncio.sleep(rng.uniform(0.0, THINK_S[1]))
    while time.monotonic() < deadline:
        e = (k + n) % len(ENDPOINTS)  # clients start on different endpoints: all of them are read all the time
        path, check = pick(ENDPOINTS[e], rng, patients, profiles)
        t0 = time.perf_counter_ns()
        status, body = await conn.get(path)
        times[e].append((time.perf_counter_ns() - t0) / 1e6)
        if status != 200:
            raise BenchFailure(f"{ENDPOINTS[e]} ({path}): {status} {body[:200]!r}")
        if n // len(ENDPOINTS) % CHECK_EVERY == 0 and not check(json.loads(body)):
            raise BenchFailure(f"{ENDPOINTS[e]} ({path}): unexpected body {body[:300]!r}")
        n += 1
        if think:
            await asyncio.sleep(rng.uniform(*THINK_S))
    return times


async def _warm(conn: Connection, patients: list[int], profiles: list[int]) -> None:
    """Every endpoint once, unmeasured and checked: the run then sees the server in its steady state (its
    worker threads, pooled connections, compiled statements and caches made), not its first seconds."""
    rng = random.Random()
    for name in ENDPOINTS:
        path, check = pick(name, rng, patients, profiles)
        status, body = await conn.get(path)
        if status != 200 or not check(json.loads(body)):
            raise BenchFailure(f"{name} ({path}): {status} {body[:300]!r}")


async def _generate(
    port: int, tokens: list[str], first: int, patients: list[int], profiles: list[int], seconds: float,
    think: bool, start: Any, out: Any,
) -> None:  # fmt: skip
    conns = [await Connection.open(port, t) for t in tokens]
    await asyncio.gather(*(_warm(c, patients, profiles) for c in conns))
    out.put(("ready", None))
    await asyncio.get_running_loop().run_in_executor(None, start.wait)
    deadline = time.monotonic() + seconds
    try:
        per_client = await asyncio.gather(
            *(_client(first + i, c, patients, profiles, deadline, think) for i, c in enumerate(conns))
        )
    finally:
        for c in conns:
            c.close()
    out.put(("done", [list(chain.from_iterable(t[e] for t in per_client)) for e in range(len(ENDPOINTS))]))


def generate(*args: Any) -> None:
    """A load process (``_generate``): reports ("ready", None), then ("done", latencies per endpoint) or
    ("failed", reason) on ``out``."""
    out = args[-1]
    try:
        asyncio.run(_generate(*args))
    except BenchFailure as exc:
        out.put(("failed", str(exc)))
    except Exception as exc:
        out.put(("failed", repr(exc)))


def _collect(out: Any, workers: list[Any]) -> list[tuple[str, Any]]:
    """One message from each load process; a process that died without one (killed, or its interpreter
    failed to start) ends the run."""
    messages: list[tuple[str, Any]] = []
    while len(messages) < len(workers):
        try:
            messages.append(out.get(timeout=1.0))
        except queue.Empty:
            if sum(w.exitcode is not None for w in workers) > len(messages):  # one may be on its way still
                try:
                    messages.append(out.get(timeout=5.0))
                except queue.Empty:
                    raise SystemExit("a load process ended without reporting (see its error above)") from None
    return messages


def load(
    port: int, pid: int, tokens: list[str], patients: list[int], profiles: list[int], seconds: float,
    think: bool, procs: int,
) -> dict:  # fmt: skip
    """One client per token, spread over ``procs`` processes, for ``seconds``; also the server's (``pid``)
    CPU time over the run."""
    ctx = mp.get_context("spawn")  # a fresh interpreter: nothing of this one's state or threads
    out, start = ctx.Queue(), ctx.Event()
    shares = [(i, tokens[i::procs]) for i in range(procs)]
    workers = [
        ctx.Process(target=generate, args=(port, share, first, patients, profiles, seconds, think, start, out))
        for first, share in shares
    ]
    for w in workers:
        w.start()
    try:
        messages = _collect(out, workers)
        if failed := [m for kind, m in messages if kind == "failed"]:
            raise SystemExit(f"a load process failed to start: {failed[0]}")
        cpu0, t0 = cpu_s(pid), time.perf_counter()
        start.set()
        time.sleep(seconds)
        cpu1, elapsed = cpu_s(pid), time.perf_counter() - t0
        messages = _collect(out, workers)
    finally:
        for w in workers:
            w.join(timeout=30)
    if failed := [m for kind, m in messages if kind == "failed"]:
        raise SystemExit(f"a read failed: {failed[0]}")
    times = {e: list(chain.from_iterable(m[i] for _, m in messages)) for i, e in enumerate(ENDPOINTS)}
    return {"times": times, "elapsed_s": elapsed, "server_cpu_s": None if cpu0 is None else cpu1 - cpu0}


async def _sequential_cpu(port: int, pid: int, tok: str, patients: list[int], profiles: list[int]) -> dict:
    conn = await Connection.open(port, tok)
    rng = random.Random(0)
    per_request: dict[str, float | None] = {}
    try:
        for name in ENDPOINTS:
            await conn.get(pick(name, rng, patients, profiles)[0])  # a warm connection and cache
            n, cpu0 = 0, cpu_s(pid)
            deadline = time.monotonic() + CPU_PHASE_S
            while time.monotonic() < deadline:
                path, check = pick(name, rng, patients, profiles)
                status, body = await conn.get(path)
                if status != 200 or not check(json.loads(body)):
                    raise BenchFailure(f"{name} ({path}): {status} {body[:300]!r}")
                n += 1
            cpu1 = cpu_s(pid)
            per_request[name] = None if cpu0 is None else (cpu1 - cpu0) / n * 1e3
    finally:
        conn.close()
    return per_request


def sequential_cpu(port: int, pid: int, tok: str, patients: list[int], profiles: list[int]) -> dict:
    """Server CPU time per request [ms] of each endpoint alone, one client in sequence."""
    try:
        return asyncio.run(_sequential_cpu(port, pid, tok, patients, profiles))
    except BenchFailure as exc:
        raise SystemExit(f"a read failed: {exc}") from None


# ------------------------------------------------------------------------------------------- reporting


def report_cpu(db: str, per_request: dict) -> None:
    print(f"  server CPU per request, each endpoint alone in sequence (load average {os.getloadavg()[0]:.1f}):")
    for name, ms in per_request.items():
        if ms is not None:
            print(f"    {name:<22}{ms:>6.2f} ms")
            record("bench_api_read", f"server CPU per request, {name} alone, {db}", "ms", ms)


def report(db: str, model: str, result: dict, n_clients: int, goal_reading: bool) -> bool:
    elapsed = result["elapsed_s"]
    rows = [(e, np.array(v)) for e, v in result["times"].items()]
    rows.append(("overall", np.concatenate([v for _, v in rows])))
    cpu, n = result["server_cpu_s"], len(rows[-1][1])
    throughput = n / elapsed
    cpu_note = "" if cpu is None else f", server CPU {cpu / n * 1e3:.2f} ms per request ({cpu / elapsed:.2f} CPUs)"
    label = "the goal's reading" if goal_reading else "not the goal's reading"
    print(f"  {model} ({label}): {n_clients} clients for {elapsed:.1f} s{cpu_note}, "
          f"load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    if goal_reading:
        mean = float(np.mean(rows[-1][1]))
        need = n_clients / GOAL_MS * 1e3
        print(f"    Little's law: {n_clients} clients / {throughput:.0f} req/s = {n_clients / throughput * 1e3:.1f} ms "
              f"mean (measured {mean:.1f} ms); a mean under {GOAL_MS:.0f} ms needs over {need:.0f} req/s, "
              f"under {GOAL_MS / n_clients:.2f} ms of one core per request")  # fmt: skip
    print(f"    {'endpoint':<22}{'requests':>9}{'median ms':>11}{'p99 ms':>9}{'req/s':>9}")
    verdicts = {}
    for name, t in rows:
        med, p99 = float(np.median(t)), float(np.percentile(t, 99))
        verdict = verdicts[name] = "PASS" if p99 <= GOAL_MS else "MISS"
        print(f"    {name:<22}{len(t):>9}{med:>11.1f}{p99:>9.1f}{len(t) / elapsed:>9.0f}  {verdict}")
        record(
            "bench_api_read",
            f"{name}, {n_clients} clients {model}, {db}",
            "ms",
            med,
            p99,
            goal=f"p99 <= {GOAL_MS:.0f} ms" + ("" if goal_reading else " (not the goal's reading)"),
            verdict=verdict,
            note=f"{len(t)} requests in {elapsed:.1f} s ({len(t) / elapsed:.0f} req/s)"
            + (cpu_note if name == "overall" else ""),
        )
    return verdicts["overall"] == "PASS"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=20.0, help="of each of the two runs")
    ap.add_argument("--procs", type=int, default=1, help="load processes the clients are spread over")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
    ok = True
    for db, url_of in (("SQLite", sqlite_url), ("PostgreSQL", postgresql_url)):
        with url_of() as url:
            if url is None:
                print(f"{db}: not reachable at {PG_ADMIN_URL}, skipped")
                continue
            with running_api(url) as (base, pid):
                port = int(base.rsplit(":", 1)[1])
                t0 = time.perf_counter()
                patients, profiles = seed(base)
                print(f"{db}: seeded {len(patients)} patients, {len(profiles)} profiles, {N_SCHEDULES} schedules "
                      f"in {time.perf_counter() - t0:.1f} s")  # fmt: skip
                tokens = [token(base) for _ in range(args.clients)]  # logins first: argon2 is not what is measured
                report_cpu(db, sequential_cpu(port, pid, tokens[0], patients, profiles))
                for model, think in (("saturating", False), ("with 0.1-1 s think time", True)):
                    result = load(port, pid, tokens, patients, profiles, args.seconds, think, args.procs)
                    ok = report(db, model, result, args.clients, goal_reading=not think) and ok
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
