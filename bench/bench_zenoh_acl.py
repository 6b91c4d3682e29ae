"""One-way latency of the core's state messages with the clinic's Zenoh authentication and access rules, side by
side with the same core without them, in the same run.

Two ``genu core`` processes (simulated robots, peers listening on loopback) run at once: one with
``--zenoh-users`` (credentials of controlcore.zenoh_access, rules on every message), one without. This process
subscribes to both, to the first as the viewer identity, and takes for each state message its receive time
(CLOCK_MONOTONIC) less the core's ``sent_ns`` at the put, the first WARMUP messages dropped.

    .venv/bin/python bench/bench_zenoh_acl.py [--n 1000]
"""

from __future__ import annotations

import argparse
import json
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controlcore.service import zenoh_config  # noqa: E402
from controlcore.zenoh_access import ensure_credentials  # noqa: E402

WARMUP = 20


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="state messages measured per core (100 per second)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="genu-bench-acl-"))
    creds = ensure_credentials(tmp / "zenoh")
    cases = {"with access control": ("acl", True), "without (peer)": ("open", False)}
    procs, sessions, samples = [], [], {}
    try:
        for name, (robot, protected) in cases.items():
            port = free_port()
            argv = [sys.executable, "-m", "genu_cli", "core", "--robot", robot, "--listen", f"tcp/127.0.0.1:{port}"]
            argv += ["--log-dir", str(tmp / "logs"), "--patient", "none"]
            if protected:
                argv += ["--zenoh-users", str(creds / "users")]
            procs.append(subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL))
            lat: list[int] = []
            samples[name] = lat
            cfg_creds = creds / "viewer" if protected else None
            deadline = time.monotonic() + 60
            while True:
                try:
                    z = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"], credentials=cfg_creds))
                    break
                except zenoh.ZError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
            sessions.append(z)
            lock = threading.Lock()

            def on_state(sample: zenoh.Sample, lat: list[int] = lat, lock: threading.Lock = lock) -> None:
                now = time.monotonic_ns()
                sent = json.loads(sample.payload.to_bytes())["sent_ns"]
                with lock:
                    lat.append(now - sent)

            z.declare_subscriber(f"genu/{robot}/state", on_state)
        deadline = time.monotonic() + args.n / 100 * 3 + 60
        while any(len(v) < args.n + WARMUP for v in samples.values()):
            if time.monotonic() > deadline:
                raise SystemExit(f"too few state messages: {[len(v) for v in samples.values()]}")
            time.sleep(0.1)
    finally:
        for z in sessions:
            z.close()
        for p in procs:
            p.terminate()
            p.wait(timeout=15)
    figures = {}
    for name, lat in samples.items():
        us = np.asarray(lat[WARMUP : WARMUP + args.n]) / 1e3
        figures[name] = (float(np.median(us)), float(np.percentile(us, 99)))
        print(f"state one-way latency, {name:20s}: median {figures[name][0]:7.0f} us  p99 {figures[name][1]:7.0f} us")
    (med, p99), (peer_med, peer_p99) = figures["with access control"], figures["without (peer)"]
    record(
        "bench_zenoh_acl",
        "state one-way latency with Zenoh auth + access control",
        "us",
        med,
        p99,
        goal="median within 20 % of the peer's",
        verdict="PASS" if med <= 1.2 * peer_med else "MISS",
        peer="the same core without auth or rules",
        peer_median=peer_med,
        peer_p99=peer_p99,
        note=f"{args.n} messages each at 100 Hz, both cores at once on loopback",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
