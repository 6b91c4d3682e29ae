"""A long session on the real-time clock with the backend's ingestion polling its log: the core's CPU and
missed ticks at 1, 10 and 30 minutes, beside an empty-loop baseline and the old whole-file read.

Run: .venv/bin/python bench/bench_long_session.py [--minutes 30] [--quick]

Starts ``genu core`` (simulated robot) as its own process, loads a static exercise long enough for the run
(T2's pose; the whole controller runs every tick) and, from this process, queries
``genu/bench/log/<session>?from=<stored>`` every 0.5 s as backend/ingest.py does.  At each checkpoint it
prints the core's CPU over the last interval (/proc/<pid>/stat), its missed ticks so far, the query's
round trip, and what the previous behaviour cost on the same file at that moment: ``read_log`` of the whole
log, which the core used to do on every query.  Goal (issue "Safe session path"): the core's CPU and missed
ticks flat over a 30-minute session.  Baseline: an empty Python loop on the same absolute deadlines.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from _record import record
from bench_loop import bare_loop

from controlcore.service import zenoh_config
from controlcore.sessionlog import read_log
from controlcore.tables import lab_table

POLL_S = 0.5  # backend/ingest.py's INTERVAL_S
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--quick", action="store_true", help="one minute")
    ap.add_argument("--baseline-s", type=float, default=60.0, help="length of the empty-loop baseline run")
    args = ap.parse_args()
    minutes = 1.0 if args.quick else args.minutes
    checkpoints = sorted({m for m in (1.0, 10.0, 30.0) if m < minutes} | {minutes})
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    logs = Path(tempfile.mkdtemp(prefix="genu-bench-"))
    genu = shutil.which("genu", path=str(Path(sys.executable).parent)) or "genu"
    pose = lab_table("T2")[0]
    core = subprocess.Popen(
        [genu, "core", "--robot", "bench", "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", str(logs)]
        + ["--patient", "none", "--start-pose", *map(str, pose)],
        stdout=subprocess.PIPE,
        text=True,
    )
    polls: list[tuple[float, float, int]] = []  # (session time [s], round trip [ms], rows)
    stop = threading.Event()
    rows_out: list[dict] = []
    try:
        z = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))

        def cmd(verb: str, payload: str | None = None, timeout: float = 5.0) -> dict:
            return json.loads(
                next(iter(z.get(f"genu/bench/cmd/{verb}", payload=payload, timeout=timeout))).ok.payload.to_bytes()
            )

        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            try:
                cmd("status", timeout=1.0)
                break
            except (StopIteration, AttributeError):
                time.sleep(0.1)
        profile = np.tile(pose, (int((minutes * 60 + 10) / 0.01), 1)).tolist()
        assert cmd("load", json.dumps({"session": "long", "profile": profile}), timeout=120)["ok"]
        assert cmd("start")["ok"]
        t_start = time.monotonic()

        def ingest() -> None:
            stored = 0
            while not stop.wait(POLL_S):
                t0 = time.perf_counter()
                reply = next(iter(z.get(f"genu/bench/log/long?from={stored}", timeout=10))).ok
                page = json.loads(reply.payload.to_bytes())
                rtt = (time.perf_counter() - t0) * 1e3
                if page.get("ok") and page["rows"]:
                    seqs = [int(ln.split(",", 1)[0]) for ln in page["rows"].split("\n")]
                    assert seqs == list(range(stored, stored + len(seqs))), "a tick served twice or skipped"
                    stored += len(seqs)
                polls.append((time.monotonic() - t_start, rtt, stored))

        poller = threading.Thread(target=ingest, daemon=True)
        poller.start()
        print(f"running {minutes:g} min, checkpoints {checkpoints} min ...", flush=True)
        last_t, last_cpu, last_missed = time.monotonic(), cpu_s(core.pid), 0
        for m in checkpoints:
            time.sleep(max(0.0, t_start + m * 60.0 - time.monotonic()))
            now, cpu = time.monotonic(), cpu_s(core.pid)
            status = cmd("status")
            t0 = time.perf_counter()
            old = read_log(logs / "long.csv")
            old_ms = (time.perf_counter() - t0) * 1e3
            recent = [p[1] for p in polls if p[0] >= now - t_start - 60.0]
            rows_out.append(
                {
                    "min": m,
                    "cpu_pct": 100.0 * (cpu - last_cpu) / (now - last_t),
                    "missed": status["loop"]["missed"],
                    "missed_since": status["loop"]["missed"] - last_missed,
                    "overruns": status["loop"]["overruns"],
                    "stored": polls[-1][2] if polls else 0,
                    "rtt_median_ms": float(np.median(recent)) if recent else float("nan"),
                    "rtt_max_ms": max(recent) if recent else float("nan"),
                    "old_read_ms": old_ms,
                    "old_rows": len(old.rows),
                }
            )
            last_t, last_cpu, last_missed = now, cpu, status["loop"]["missed"]
            print(f"  {m:g} min done", flush=True)
        stop.set()
        poller.join(timeout=15)
        z.close()
    finally:
        stop.set()
        core.terminate()
        try:
            core.wait(timeout=10)
        except subprocess.TimeoutExpired:
            core.kill()
            core.wait()
        shutil.rmtree(logs, ignore_errors=True)

    t0c = time.process_time()
    t0w = time.monotonic()
    base = bare_loop(args.baseline_s)
    base_cpu = 100.0 * (time.process_time() - t0c) / (time.monotonic() - t0w)
    base_missed = int((base // 10).sum())
    print(f"CPUs {os.cpu_count()}; a {minutes:g}-minute session at 100 Hz, its log polled every {POLL_S} s")
    print(
        f"  {'at':>8} | {'core CPU':>9} | {'missed (since last)':>19} | {'overruns':>8} | {'rows served':>11} | "
        f"{'query now (median/max)':>22} | {'old whole-file read':>19} | {'old read / poll':>15}"
    )
    for r in rows_out:
        print(
            f"  {r['min']:4g} min | {r['cpu_pct']:7.1f} % | {r['missed']:8d} ({r['missed_since']:8d}) | "
            f"{r['overruns']:8d} | "
            f"{r['stored']:11d} | {r['rtt_median_ms']:8.2f} / {r['rtt_max_ms']:8.2f} ms | "
            f"{r['old_read_ms']:13.0f} ms | {100 * r['old_read_ms'] / 1e3 / POLL_S:13.1f} %"
        )
    print(
        f"  baseline, an empty Python loop on the same deadlines for {args.baseline_s:.0f} s: CPU {base_cpu:.1f} %, "
        f"missed {base_missed}"
    )
    print("  (CPU and missed: over the interval since the previous checkpoint; the first includes the load, whose")
    print("  DMP fit runs on a Zenoh thread; old read / poll: the share of one CPU the previous whole-file read of")
    print("  every query would take)")
    first, last = rows_out[0], rows_out[-1]
    later = sum(r["missed_since"] for r in rows_out[1:])
    flat = last["cpu_pct"] <= first["cpu_pct"] * 1.25 + 1.0 and later <= base_missed
    print(f"  goal: CPU and missed ticks flat over the session {'PASS' if flat else 'MISS'}")
    baseline = f"empty Python loop on the same deadlines ({args.baseline_s:.0f} s)"
    for r in rows_out:
        record(
            "bench_long_session",
            f"core CPU at {r['min']:g} min",
            "%",
            r["cpu_pct"],
            goal="flat over the session",
            verdict="PASS" if flat else "MISS",
            peer=baseline,
            peer_median=base_cpu,
            note=f"missed {r['missed_since']} since the last checkpoint (baseline {base_missed}); "
            f"query median {r['rtt_median_ms']:.2f} ms; "
            f"old whole-file read {r['old_read_ms']:.0f} ms of {r['old_rows']} rows",
        )


if __name__ == "__main__":
    main()
