"""Read latency of ``genu api`` under 50 concurrent clients, on a seeded SQLite and PostgreSQL database.

Run from the repository root:  .venv/bin/python bench/bench_api_read.py [--clients 50] [--seconds 20]

For each database (SQLite in a temp folder; PostgreSQL in a fresh database on $GENU_TEST_PG_ADMIN_URL,
default postgresql://postgres@127.0.0.1:5432/test, dropped afterwards, skipped when unreachable): make a
therapist with ``genu admin create-user``, start ``genu api`` (the venv's console script, one uvicorn
process, its Zenoh pointed at an unused port), seed it through the API with 200 patients, 20 profiles (the
lab's T1, 4755 rows) and 200 schedules, then run N client threads on loopback, each with its own
httpx.Client (keep-alive) and its own login, for a fixed time. Each request is timed from the client
(time.perf_counter_ns, send to body read) on one of the main reads, in turn:

    GET /patients?q=..  /patients/{id}  /profiles  /profiles/{id}  /schedules  /sessions  /auth/me

Each client sends its next request as soon as its last one is answered (no think time), so the run loads
the server to saturation: by Little's law the mean latency is then clients / throughput, which the server's
CPU time per request bounds; that figure (from /proc) is printed too.

Prints, per endpoint and overall: requests, median, p99 and requests/s, against the goal p99 <= 50 ms
(PASS/MISS per line; the overall line decides the exit status). A non-200 answer aborts the run.
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import numpy as np
from _api import login, running_api
from _record import record

from controlcore.profiles import lab_table

GOAL_MS = 50.0
PG_ADMIN_URL = os.environ.get("GENU_TEST_PG_ADMIN_URL", "postgresql://postgres@127.0.0.1:5432/test")
N_PATIENTS, N_PROFILES, N_SCHEDULES = 200, 20, 200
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


def load(base: str, pid: int, patients: list[int], profiles: list[int], n_clients: int, seconds: float) -> dict:
    """n_clients threads, each on its own client and token, cycling through ENDPOINTS until the deadline;
    also the server's CPU time over the run (``pid``)."""
    clients = [login(base) for _ in range(n_clients)]  # logins first: argon2 is not what is measured
    times: dict[str, list[float]] = {e: [] for e in ENDPOINTS}
    lock = threading.Lock()
    start = threading.Barrier(n_clients + 1)
    stop = threading.Event()
    failures: list[str] = []

    def worker(k: int, c: httpx.Client) -> None:
        rng = random.Random(k)
        mine: dict[str, list[float]] = {e: [] for e in ENDPOINTS}
        paths = {
            "GET /patients?q=": lambda: ("/patients", {"q": rng.choice(SURNAMES)[: rng.randint(2, 5)].lower()}),
            "GET /patients/{id}": lambda: (f"/patients/{rng.choice(patients)}", None),
            "GET /profiles": lambda: ("/profiles", None),
            "GET /profiles/{id}": lambda: (f"/profiles/{rng.choice(profiles)}", None),
            "GET /schedules": lambda: ("/schedules", None),
            "GET /sessions": lambda: ("/sessions", None),
            "GET /auth/me": lambda: ("/auth/me", None),
        }
        i = k  # clients start on different endpoints, so every endpoint is under load all the time
        start.wait()
        while not stop.is_set():
            name = ENDPOINTS[i % len(ENDPOINTS)]
            i += 1
            path, params = paths[name]()
            t0 = time.perf_counter_ns()
            r = c.get(path, params=params)
            dt_ms = (time.perf_counter_ns() - t0) / 1e6
            if r.status_code != 200:
                failures.append(f"{name}: {r.status_code} {r.text[:200]}")
                stop.set()
            mine[name].append(dt_ms)
        with lock:
            for e, v in mine.items():
                times[e].extend(v)

    threads = [threading.Thread(target=worker, args=(k, c)) for k, c in enumerate(clients)]
    for t in threads:
        t.start()
    start.wait()
    t0, cpu0 = time.perf_counter(), cpu_s(pid)
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join()
    elapsed, cpu1 = time.perf_counter() - t0, cpu_s(pid)
    for c in clients:
        c.close()
    if failures:
        raise SystemExit(f"a read failed: {failures[0]}")
    return {"times": times, "elapsed_s": elapsed, "server_cpu_s": None if cpu0 is None else cpu1 - cpu0}


def report(db: str, result: dict, n_clients: int) -> bool:
    elapsed = result["elapsed_s"]
    rows = [(e, np.array(v)) for e, v in result["times"].items()]
    rows.append(("overall", np.concatenate([v for _, v in rows])))
    cpu, n = result["server_cpu_s"], len(rows[-1][1])
    cpu_note = "" if cpu is None else f", server CPU {cpu / n * 1e3:.2f} ms per request ({cpu / elapsed:.2f} CPUs)"
    print(f"genu api on {db}: {n_clients} clients for {elapsed:.1f} s{cpu_note}, goal p99 <= {GOAL_MS:.0f} ms")
    print(f"  {'endpoint':<22}{'requests':>9}{'median ms':>11}{'p99 ms':>9}{'req/s':>9}")
    verdicts = {}
    for name, t in rows:
        med, p99 = float(np.median(t)), float(np.percentile(t, 99))
        verdict = verdicts[name] = "PASS" if p99 <= GOAL_MS else "MISS"
        print(f"  {name:<22}{len(t):>9}{med:>11.1f}{p99:>9.1f}{len(t) / elapsed:>9.0f}  {verdict}")
        record(
            "bench_api_read",
            f"{name}, {n_clients} clients, {db}",
            "ms",
            med,
            p99,
            goal=f"p99 <= {GOAL_MS:.0f} ms",
            verdict=verdict,
            note=f"{len(t)} requests in {elapsed:.1f} s ({len(t) / elapsed:.0f} req/s)"
            + (cpu_note if name == "overall" else ""),
        )
    return verdicts["overall"] == "PASS"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
    ok = True
    for db, url_of in (("SQLite", sqlite_url), ("PostgreSQL", postgresql_url)):
        with url_of() as url:
            if url is None:
                print(f"{db}: not reachable at {PG_ADMIN_URL}, skipped")
                continue
            with running_api(url) as (base, pid):
                t0 = time.perf_counter()
                patients, profiles = seed(base)
                print(f"{db}: seeded {len(patients)} patients, {len(profiles)} profiles, {N_SCHEDULES} schedules "
                      f"in {time.perf_counter() - t0:.1f} s")  # fmt: skip
                result = load(base, pid, patients, profiles, args.clients, args.seconds)
                ok = report(db, result, args.clients) and ok
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
