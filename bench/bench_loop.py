"""The control core's loop period and jitter with publishing and logging on, and the publish -> receive
latency of its state stream to a second process.

Run: .venv/bin/python bench/bench_loop.py [--minutes 10]

Starts ``genu core`` (simulated robot) as its own process on a loopback Zenoh port, loads a static
exercise long enough for the run (T2's pose, the controller running: indices, evader, admittance,
PD+G, the plant at 2 ms steps) and subscribes from this process.  Goals (issue "Control-core service"): p99 jitter
<= 1 ms and 0 missed ticks over 10 minutes.  Jitter = tick start - its absolute deadline.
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

from controlcore.service import zenoh_config
from controlcore.tables import lab_table


def bare_loop(seconds: float) -> np.ndarray:
    """The floor of this machine: an empty Python loop on the same absolute deadlines [ms late]."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except (AttributeError, OSError):
        pass
    period = 10_000_000
    deadline = time.monotonic_ns() + period
    late = []
    for _ in range(int(seconds * 100)):
        while (remaining := deadline - time.monotonic_ns()) > 0:
            time.sleep(remaining / 1e9)
        late.append(time.monotonic_ns() - deadline)
        deadline += period
    return np.array(late) / 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--baseline-s", type=float, default=60.0, help="length of the empty-loop baseline run")
    args = ap.parse_args()
    seconds = args.minutes * 60.0
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    logs = Path(tempfile.mkdtemp(prefix="genu-bench-"))
    genu = shutil.which("genu", path=str(Path(sys.executable).parent)) or "genu"
    pose = lab_table("T2")[0]
    core = subprocess.Popen(
        [
            genu,
            "core",
            "--robot",
            "bench",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--log-dir",
            str(logs),
            "--patient",
            "none",
            "--start-pose",
            *map(str, pose),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    samples: list[tuple[int, float, float, int, int]] = []
    lock = threading.Lock()

    def on_state(sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        m = json.loads(sample.payload.to_bytes())
        with lock:
            samples.append((m["seq"], m["jitter_ms"], m["period_ms"], now - m["sent_ns"], m["overruns"]))

    try:
        z = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        z.declare_subscriber("genu/bench/state", on_state)
        deadline = time.monotonic() + 15
        while not samples and time.monotonic() < deadline:
            time.sleep(0.05)
        rows = int((seconds + 5.0) / 0.01)
        profile = np.tile(pose, (rows, 1)).tolist()
        reply = next(
            iter(z.get("genu/bench/cmd/load", payload=json.dumps({"session": "bench", "profile": profile}), timeout=60))
        )
        assert json.loads(reply.ok.payload.to_bytes())["ok"], reply.ok.payload.to_string()
        next(iter(z.get("genu/bench/cmd/start", timeout=5)))
        with lock:
            samples.clear()
        print(f"running {seconds:.0f} s ...", flush=True)
        time.sleep(seconds)
        with lock:
            data = np.array(samples, dtype=float)
        status = json.loads(next(iter(z.get("genu/bench/cmd/status", timeout=5))).ok.payload.to_bytes())
        z.close()
    finally:
        core.terminate()
        try:
            core.wait(timeout=10)
        except subprocess.TimeoutExpired:
            # seen on a loaded machine: the figures are measured by now, so end the core rather than the bench
            core.kill()
            core.wait()
            print("genu core did not stop within 10 s of SIGTERM: killed", file=sys.stderr, flush=True)
        shutil.rmtree(logs, ignore_errors=True)
    seq, jitter, period, latency = data[:, 0], data[:, 1], data[:, 2], data[:, 3] / 1e6
    expected = int(seq[-1] - seq[0]) + 1
    received = len(seq)
    loop = status["loop"]
    p = np.percentile
    print(f"CPUs {os.cpu_count()}; {seconds:.0f} s at 100 Hz with publishing and the session log on")
    print(f"  ticks {expected} (seq {int(seq[0])}..{int(seq[-1])}); received by the subscriber {received}")
    print(
        f"  loop: missed {loop['missed']}, overruns {loop['overruns']}, dropped telemetry {loop['dropped_telemetry']}"
    )
    print(f"  period   median {np.median(period):.3f} ms  p1 {p(period, 1):.3f}  p99 {p(period, 99):.3f}")
    print(f"  jitter   median {np.median(jitter):.3f} ms  p99 {p(jitter, 99):.3f} ms  max {jitter.max():.3f} ms")
    print(
        f"  goals: p99 jitter <= 1 ms {'PASS' if p(jitter, 99) <= 1.0 else 'MISS'}; "
        f"0 missed ticks {'PASS' if loop['missed'] == 0 else 'MISS'}"
    )
    print(f"  publish -> receive (second process)  median {np.median(latency):.3f} ms  p99 {p(latency, 99):.3f} ms")
    base = bare_loop(args.baseline_s)
    base_missed = int((base // 10).sum())
    print(
        f"baseline, an empty Python loop on the same deadlines for {args.baseline_s:.0f} s: jitter median "
        f"{np.median(base):.3f} ms, p99 {p(base, 99):.3f} ms, max {base.max():.3f} ms, "
        f"missed {base_missed}"
    )
    baseline = f"empty Python loop on the same deadlines ({args.baseline_s:.0f} s)"
    record(
        "bench_loop",
        "loop jitter (tick start - deadline)",
        "ms",
        np.median(jitter),
        p(jitter, 99),
        goal="p99 <= 1 ms",
        verdict="PASS" if p(jitter, 99) <= 1.0 else "MISS",
        peer=baseline,
        peer_median=np.median(base),
        peer_p99=p(base, 99),
        note=f"{seconds:.0f} s; max {jitter.max():.3f} ms, baseline max {base.max():.3f} ms",
    )
    record(
        "bench_loop",
        "missed ticks",
        "ticks",
        loop["missed"],
        goal="0 missed ticks",
        verdict="PASS" if loop["missed"] == 0 else "MISS",
        peer=baseline,
        peer_median=base_missed,
        note=f"over {seconds:.0f} s (the baseline over {args.baseline_s:.0f} s); overruns {loop['overruns']}, "
        f"dropped telemetry {loop['dropped_telemetry']}",
    )
    record("bench_loop", "loop period", "ms", np.median(period), p(period, 99), note=f"p1 {p(period, 1):.3f} ms")
    record(
        "bench_loop",
        "publish -> receive (second process)",
        "ms",
        np.median(latency),
        p(latency, 99),
        note=f"received by the subscriber {received} of {expected} ticks",
    )


if __name__ == "__main__":
    main()
