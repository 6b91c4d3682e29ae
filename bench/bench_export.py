"""Session exports of a 10-minute session (60,000 ticks) end to end over HTTP, on SQLite and PostgreSQL.

Run from the repository root:  .venv/bin/python bench/bench_export.py [--runs 5] [--ticks 60000]
Builds the ticks from the lab's T1 table repeated (y_ref the table, y within 0.1 mm / 0.1 mrad of it, the
table's own Omega and det J_D, the evader active where Omega_min < 2 deg, a patient's smooth ~10 N push plus
noise), stores them as one finished session in a temporary SQLite database and, when the server at
``--pg`` answers, in a fresh PostgreSQL database it creates and drops; then for each database starts
``genu api`` (uvicorn) on a free port and times GET /sessions/{id}/export for every format (and the summary
and series routes) from the client with time.perf_counter: one untimed warm-up ("cold": the first request of
the process), then median and max of ``--runs``. The goal is max <= 2 s. As a peer, the same (N, 49) float
array written in-process with numpy.savetxt (no database, no HTTP).
"""

from __future__ import annotations

import argparse
import io
import math
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta

import httpx
import numpy as np
from _api import login, running_api
from _record import record

from backend import records
from controlcore.kinematics import evaluate_pose
from controlcore.tables import lab_table
from controlcore.wire import log_line, state_message

GOAL_S = 2.0
DT_S = 0.01
PG_ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
ROUTES = (
    ("export csv", "/export", {"format": "csv"}),
    ("export json", "/export", {"format": "json"}),
    ("export hdf5", "/export", {"format": "hdf5"}),
    ("export report", "/export", {"format": "report"}),
    ("summary", "/summary", {}),
    ("series 2000", "/series", {"points": 2000}),
)


def tick_lines(n: int) -> list[str]:
    """``n`` log lines of a session following T1 over and over (t_s from 1000 s in 0.01 s steps)."""
    table = lab_table("T1")
    poses = [evaluate_pose(y) for y in table]
    rng = np.random.default_rng(7)
    lines = []
    for i in range(n):
        k = i % len(table)
        y_ref, ind = table[k], poses[k]
        push = 10.0 * math.sin(2 * math.pi * 0.2 * i * DT_S)
        wrench = [push, 0.0, 0.5 * push, 0.0, 0.2 * push, 0.0] + rng.normal(0.0, 0.5, 6)
        msg = state_message(
            t_s=1000.0 + i * DT_S, seq=i, robot="genu1", session="bench", state="running", progress=i / n,
            phase=k / len(table), y_ref=y_ref, y=y_ref + rng.normal(0.0, 1e-4, 4), q_ref=ind.q,
            q=ind.q + rng.normal(0.0, 1e-5, 4), omega_deg=ind.omega_deg, omega_min_deg=ind.omega_min_deg,
            pair=ind.pair, det_jd=ind.det_jd, evader_active=ind.omega_min_deg < 2.0, sing_pin=False,
            wrench=wrench, f_eva=rng.normal(0.0, 0.1, 4), f_adm=rng.normal(0.0, 1.0, 4),
            tau=rng.normal(0.0, 20.0, 4), period_ms=10.0, jitter_ms=0.05, overruns=0, fault=None,
        )  # fmt: skip
        lines.append(log_line(msg, i))
    return lines


@contextmanager
def pg_database(admin_url: str) -> Iterator[str | None]:
    """A fresh database on the PostgreSQL server of ``admin_url`` (dropped afterwards), None if unreachable."""
    import psycopg

    plain = admin_url.replace("postgresql+psycopg://", "postgresql://", 1)
    try:
        admin = psycopg.connect(plain, autocommit=True, connect_timeout=5)
    except psycopg.OperationalError:
        yield None
        return
    name = f"genu_bench_{uuid.uuid4().hex}"
    with admin:
        admin.execute(f'CREATE DATABASE "{name}"')
        try:
            yield f"{admin_url.rsplit('/', 1)[0]}/{name}"
        finally:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@contextmanager
def api(database_url: str, tmp: str) -> Iterator[httpx.Client]:
    """``genu api`` over ``database_url``, as a logged-in therapist (exports take long: a 120 s timeout)."""
    with running_api(database_url, tmp) as (base, _pid), login(base, timeout_s=120.0) as client:
        yield client


def store_session(database_url: str, client: httpx.Client, lines: list[str]) -> int:
    """A patient, the T1 profile and a schedule through the API; the finished session and its ticks straight
    into the database (as ingestion leaves them)."""
    from sqlalchemy import insert

    from db.engine import make_engine, make_sessionmaker
    from db.models import Session, SessionTick

    patient = client.post(
        "/patients", json={"code": "BENCH-1", "name": "Bench", "date_of_birth": "1960-01-01", "side": "left"}
    ).json()
    table = "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in lab_table("T1"))
    profile = client.post("/profiles", data={"name": "T1"}, files={"position": ("t1.txt", table)}).json()
    start = datetime.now(UTC) + timedelta(days=1)
    sched = client.post(
        "/schedules",
        json={"patient_id": patient["id"], "profile_id": profile["id"], "robot": "genu1",
              "start": start.isoformat(), "params": {"gain_adm": [0.01] * 4, "speed_scale": 1.0}},
    ).json()  # fmt: skip
    engine = make_engine(database_url)
    try:
        with make_sessionmaker(engine)() as db:
            s = Session(
                schedule_id=sched["id"], robot="genu1", session_key="bench", state="finished", outcome="finished",
                started_at=start, ended_at=start + timedelta(seconds=len(lines) * DT_S), ticks_stored=len(lines),
            )  # fmt: skip
            db.add(s)
            db.flush()
            db.execute(insert(SessionTick), [{"session_id": s.id, "seq": i, "line": ln} for i, ln in enumerate(lines)])
            db.commit()
            return s.id
    finally:
        engine.dispose()


def timed(fn: Callable[[], int], runs: int) -> tuple[float, list[float], int]:
    """(cold [s], warm runs [s], size [bytes])."""
    t0 = time.perf_counter()
    size = fn()
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        warm.append(time.perf_counter() - t0)
    return cold, warm, size


timings: list[tuple[str, str, float, list[float], int]] = []  # (where, what, cold, warm, size), for record()


def row(where: str, what: str, cold: float, warm: list[float], size: int) -> tuple[str, bool]:
    if where != "peer":
        timings.append((where, what, cold, warm, size))
    med, worst = float(np.median(warm)), max(warm)
    ok = worst <= GOAL_S
    text = (
        f"{where:<11} {what:<30} {size / 1e6:8.1f} MB {cold:8.3f} {med:9.3f} {worst:8.3f}   <= {GOAL_S:g} s  "
        f"{'PASS' if ok else 'MISS'}"
    )
    return text, ok


def bench_database(kind: str, url: str, tmp: str, lines: list[str], runs: int) -> list[tuple[str, bool]]:
    out = []
    with api(url, tmp) as client:
        sid = store_session(url, client, lines)

        def get(path: str, params: dict) -> Callable[[], int]:
            def fn() -> int:
                r = client.get(f"/sessions/{sid}{path}", params=params)
                if r.status_code != 200:
                    raise SystemExit(f"{path} {params}: {r.status_code} {r.text[:200]}")
                return len(r.content)

            return fn

        for what, path, params in ROUTES:
            out.append(row(kind, f"GET {what}", *timed(get(path, params), runs)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--ticks", type=int, default=60_000)
    ap.add_argument("--pg", default=PG_ADMIN, help="PostgreSQL server (a database is created and dropped there)")
    args = ap.parse_args()
    lines = tick_lines(args.ticks)
    numeric = records.parse(0, None, lines).numeric

    def savetxt() -> int:
        buf = io.BytesIO()
        np.savetxt(buf, numeric, delimiter=",", fmt="%.9g")
        return buf.tell()

    results = []
    with tempfile.TemporaryDirectory() as tmp:
        results += bench_database("sqlite", f"sqlite:///{tmp}/bench.db", tmp, lines, args.runs)
        peer = timed(savetxt, args.runs)
        results.append(row("peer", f"numpy.savetxt {numeric.shape}", *peer))
        with pg_database(args.pg) as pg_url:
            if pg_url is None:
                results.append((f"postgresql  not reachable at {args.pg}: skipped", True))
            else:
                results += bench_database("postgresql", pg_url, tmp, lines, args.runs)
    print(f"genu exports: one session of {args.ticks} ticks ({args.ticks * DT_S:.0f} s), T1 repeated;")
    print(f"  over HTTP to genu api (uvicorn) on 127.0.0.1; cold = first request, then median and max of {args.runs}")
    print(f"{'database':<11} {'request':<30} {'size':>11} {'cold s':>8} {'median s':>9} {'max s':>8}   goal     result")
    for text, _ in results:
        print(text)
    peer_med, peer_max = float(np.median(peer[1])), max(peer[1])
    for where, what, _cold, warm, _size in timings:
        ok = max(warm) <= GOAL_S
        record(
            "bench_export",
            f"{what}, 60,000-tick session, {where}" if args.ticks == 60_000 else f"{what}, {args.ticks} ticks, {where}",
            "s",
            float(np.median(warm)),
            max(warm),
            goal=f"max <= {GOAL_S:g} s",
            verdict="PASS" if ok else "MISS",
            peer=f"numpy.savetxt of the same {numeric.shape} array",
            peer_median=peer_med,
            peer_p99=peer_max,
            note=f"p99 column: the max of {len(warm)} runs",
        )
    return 0 if all(ok for _, ok in results) else 1


if __name__ == "__main__":
    sys.exit(main())
