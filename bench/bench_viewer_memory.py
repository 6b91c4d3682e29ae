"""The live 3D view's memory over a long session, with a real browser on it.

Run: .venv/bin/python bench/bench_viewer_memory.py [--minutes 60] [--sample-s 60]

A second process publishes the core's state messages on ``genu/<robot>/state`` at 100 Hz on absolute
deadlines (the lab's T1 exercise, cycled, with the evader flag, the force and the ghost changing, so
every node and property the view owns keeps being written).  This process runs ``web.viewer.Viewer``
on it and opens the view in headless Chromium (Playwright's driver, Debian's browser), which draws it
with software WebGL.  Every ``--sample-s`` it records the viewer's resident memory, its Python object
count and viser's message buffers, the page's JavaScript heap (after a forced garbage collection, via
the DevTools protocol) and its DOM node count, and all Chromium processes' resident memory.

Goal (issue "Clinician dashboard + live 3D view"): no growing memory over a one-hour session.  A figure
passes when the straight line fitted to its samples after the first quarter of the run (warm-up: caches,
JIT, the first GC cycles) grows less than its bound over one hour: 5 MiB for the resident memories and
the JS heap, 2,000 Python objects (the view draws 108,000 updates an hour: one leaked object per update
would be 50 times that), and 0 buffered messages.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _record import record

ROBOT = "membench"
BOUND_PER_H = {"viewer_rss_mib": 5.0, "objects": 2000.0, "buffered": 0.5, "js_heap_mib": 5.0, "chromium_rss_mib": 5.0}
# frames the page paints per second over 2 s: with software WebGL a frame costs what drawing the scene costs
FRAME_RATE_JS = """() => new Promise((done) => {
  let n = 0; const t0 = performance.now();
  const frame = (t) => { n += 1; if (t - t0 < 2000) requestAnimationFrame(frame); else done(n / ((t - t0) / 1000)); };
  requestAnimationFrame(frame);
})"""
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def publish(port: int) -> None:
    """The core's side: state messages at 100 Hz on absolute deadlines until killed."""
    import zenoh

    from controlcore import kinematics as kin
    from controlcore import wire
    from controlcore.service import zenoh_config
    from controlcore.tables import lab_table

    table = lab_table("T1")
    ind = [kin.evaluate_pose(y) for y in table[::10]]
    z = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    pub = z.declare_publisher(wire.keys(ROBOT)["state"], congestion_control=zenoh.CongestionControl.DROP, express=True)
    start, k = time.monotonic(), 0
    while True:
        i = (k // 10) % len(ind)
        y, pose = table[10 * i], ind[i]
        f = 30.0 * math.sin(k / 300.0)  # below WRENCH_MIN_N near the zero crossings: the arrow hides and shows
        msg = wire.state_message(
            t_s=k * 0.01, seq=k, robot=ROBOT, session="bench", state="running", progress=i / len(ind), phase=1.0,
            y_ref=None if (k // 500) % 4 == 3 else y + 0.002, y=y, q_ref=pose.q, q=pose.q,
            omega_deg=pose.omega_deg, omega_min_deg=pose.omega_min_deg, pair=pose.pair, det_jd=pose.det_jd,
            evader_active=pose.omega_min_deg < 2.0, sing_pin=False, wrench=[f, 0.0, 2.0 * f, 0.0, 0.0, 0.0],
            f_eva=[0.0] * 4, f_adm=[0.0] * 4, tau=[0.0] * 4, period_ms=10.0, jitter_ms=0.05, overruns=0, fault=None,
        )  # fmt: skip
        pub.put(wire.encode(msg))
        k += 1
        time.sleep(max(0.0, start + 0.01 * k - time.monotonic()))


def rss_mib(pid: int | str = "self") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return 0.0


def chromium_rss_mib() -> float:
    """Resident memory of every Chromium process on the machine [MiB] (shared pages counted in each)."""
    total = 0.0
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if (d / "comm").read_text().strip() in ("chromium", "chrome"):
                    total += rss_mib(d.name)
            except OSError:
                continue
    return total


def growth_per_h(t_s: np.ndarray, v: np.ndarray) -> float:
    """Slope of the least-squares line through the samples after the first quarter of the run, per hour."""
    keep = t_s >= t_s[-1] / 4.0
    if keep.sum() < 2:
        return float("nan")
    return float(np.polyfit(t_s[keep], v[keep], 1)[0] * 3600.0)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--sample-s", type=float, default=60.0)
    ap.add_argument("--publish", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publish:
        publish(args.publish)
        return 0
    from playwright import sync_api

    from controlcore.service import zenoh_config
    from web.viewer import Viewer

    port = free_port()
    viewer = Viewer("127.0.0.1", 0, robot=ROBOT)
    viewer.connect(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    publisher = subprocess.Popen([sys.executable, __file__, "--publish", str(port)])
    rows: list[dict] = []
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"http://127.0.0.1:{viewer.port}/")
            page.wait_for_function("() => document.querySelector('canvas') !== null", timeout=120_000)
            cdp = page.context.new_cdp_session(page)
            cdp.send("Performance.enable")
            start = time.monotonic()
            end = start + args.minutes * 60.0
            print(f"viewer on :{viewer.port}, browser connected; sampling every {args.sample_s:.0f} s", flush=True)
            print(" t [min]  applied  view Hz  page fps  viewer RSS  objects  buffered  JS heap  DOM nodes  Chromium")
            while True:
                cdp.send("HeapProfiler.collectGarbage")
                metrics = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
                fps = page.evaluate(FRAME_RATE_JS)
                gc.collect()
                server = viewer.server._websock_server
                buffered = sum(len(c.message_buffer.message_from_id) for c in server._client_state_from_id.values())
                row = {
                    "t_s": time.monotonic() - start,
                    "applied": viewer.applied,
                    "rate_hz": viewer.update_rate_hz,
                    "viewer_rss_mib": rss_mib(),
                    "objects": len(gc.get_objects()),
                    "broadcast": len(server._broadcast_buffer.message_from_id),
                    "buffered": buffered,
                    "js_heap_mib": metrics["JSHeapUsedSize"] / 2**20,
                    "dom_nodes": metrics["Nodes"],
                    "browser_fps": fps,
                    "chromium_rss_mib": chromium_rss_mib(),
                }
                rows.append(row)
                print(
                    f"{row['t_s'] / 60:8.1f} {row['applied']:8d} {row['rate_hz']:8.1f} {fps:9.1f}"
                    f" {row['viewer_rss_mib']:8.1f} MiB"
                    f" {row['objects']:8d} {row['buffered']:6d}/{row['broadcast']} {row['js_heap_mib']:6.1f} MiB"
                    f" {row['dom_nodes']:9.0f} {row['chromium_rss_mib']:9.1f} MiB",
                    flush=True,
                )
                if time.monotonic() + args.sample_s > end + 1.0:
                    break
                page.wait_for_timeout(args.sample_s * 1000.0)
            browser.close()
    finally:
        publisher.kill()
        publisher.wait()
        viewer.close()
    t = np.array([r["t_s"] for r in rows])
    minutes = t[-1] / 60.0
    drawn = rows[-1]["applied"]
    print(f"CPUs {os.cpu_count()}; {minutes:.1f} min, {drawn} updates drawn; growth per hour after warm-up:")
    failed = 0
    for key, bound in BOUND_PER_H.items():
        v = np.array([r[key] for r in rows], dtype=float)
        slope = growth_per_h(t, v)
        ok = math.isfinite(slope) and slope < bound
        failed += not ok
        # too few samples after the warm-up to fit a line: no verdict, and not a pass
        verdict = "PASS" if ok else "MISS" if math.isfinite(slope) else "n/a (too few samples: lower --sample-s)"
        unit = "MiB" if key.endswith("mib") else ""
        print(
            f"  {key:17s} first {v[0]:10.1f} last {v[-1]:10.1f}  {slope:+10.2f} {unit}/h (bound {bound:g})  {verdict}"
        )
        record(
            "bench_viewer_memory", f"{key} growth per hour ({minutes:.0f} min run)", unit or "count", slope,
            goal=f"< {bound:g} {unit}/h".replace("  ", " "), verdict=verdict,
            note=f"first {v[0]:.1f}, last {v[-1]:.1f}",
        )  # fmt: skip
    fps = np.array([r["browser_fps"] for r in rows[1:]])
    print(f"  the page painted a median {np.median(fps):.1f} frames/s (min {fps.min():.1f})")
    record(
        "bench_viewer_memory", "3D view page frames painted (software WebGL)", "frames/s", float(np.median(fps)),
        note=f"min {fps.min():.1f}",
    )  # fmt: skip
    rate = np.array([r["rate_hz"] for r in rows[1:]])
    drawn = rows[-1]["applied"] - rows[0]["applied"]
    # a view that drew nothing would pass every memory bound: it must have drawn >= 20 updates a second on
    # average (a sample of the rate may dip when the machine is shared: it is printed, not judged)
    live = drawn >= 20.0 * (t[-1] - t[0]) and np.median(rate) >= 20.0
    failed += not live
    print(
        f"  view update rate median {np.median(rate):.1f} Hz, min {rate.min():.1f} Hz, {drawn} drawn"
        f"  {'PASS' if live else 'MISS'} (>= 20 Hz)"
    )
    record(
        "bench_viewer_memory", "3D view update rate with a browser on it", "Hz", float(np.median(rate)),
        goal=">= 20 Hz", verdict="PASS" if live else "MISS", note=f"min {rate.min():.1f} Hz",
    )  # fmt: skip
    out = os.environ.get("GENU_VIEWER_MEMORY_JSON")
    if out:
        Path(out).write_text(json.dumps(rows, indent=1))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
