"""Every benchmark in one run, side by side with its named peer: DIR/report.md and one plot per benchmark.

Run from the repository root (``genu bench [--out bench/report] [--quick]`` calls this):

    .venv/bin/python bench/report.py --out DIR [--quick]

Each bench/bench_*.py runs as its own process, one after the other (so that they do not time each other's
load), with this interpreter, except bench_dmp, which needs movement_primitives and so runs with
.venv-bench/bin/python; that environment is created here with the four commands of bench/requirements.txt
when it cannot import movement_primitives.  Every benchmark appends its figures as JSON lines to the file
named by $GENU_BENCH_JSON (bench/_record.py).  The full run uses each benchmark's defaults except
bench_loop's 10 minutes and bench_viewer_memory's hour; --quick shortens the long ones (minutes in all, not the
issue's figures).

report.md holds the machine, one table of every figure (median, p99, the peer's, the goal and the verdict),
the plots and each benchmark's captured output.  Exit status 1 when a benchmark could not run (crashed,
timed out, its environment could not be made), not for a missed goal.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

REPO = Path(__file__).resolve().parents[1]
BENCH_DIR = REPO / "bench"
BENCH_VENV = REPO / ".venv-bench"
RECORD_ENV = "GENU_BENCH_JSON"  # as in bench/_record.py
SETUP_TIMEOUT_S = 1800.0  # one pip install of the whole lock on a slow, busy machine


@dataclass(frozen=True)
class Bench:
    name: str  # the script bench/<name>.py
    args: tuple[str, ...] = ()
    quick_args: tuple[str, ...] = ()
    timeout_s: float = 900.0
    quick_timeout_s: float = 300.0
    bench_venv: bool = False  # runs with .venv-bench's interpreter
    optional: bool = False  # run only when the script exists


LOOP_MINUTES = 10.0  # the figure: 0 missed ticks and p99 jitter over 10 minutes
BENCHES = (
    Bench("bench_kinematics"),
    Bench("bench_sim"),
    Bench("bench_controller"),
    Bench("bench_dmp", bench_venv=True),
    Bench("bench_backend", quick_args=("--uploads", "5")),
    # written beside this one; --quick keeps the figures' conditions (a 60,000-tick session, 50 clients) and
    # shortens only the timing: fewer runs, fewer seconds
    Bench("bench_export", quick_args=("--runs", "2"), quick_timeout_s=450.0, optional=True),  # 290 s seen
    Bench("bench_api_read", quick_args=("--seconds", "5"), optional=True),
    Bench("bench_zenoh_acl", quick_args=("--n", "300")),
    Bench("bench_estop", quick_args=("--trials", "5")),  # about 6 minutes with its 20 trials per load
    # the hour of the 3D view with a browser on it; --quick only shows the figures are there
    Bench(
        "bench_viewer_memory",
        args=("--minutes", "60"),
        quick_args=("--minutes", "2", "--sample-s", "20"),
        timeout_s=3600 + 600,
        quick_timeout_s=400.0,
    ),
    Bench(
        "bench_loop",
        args=("--minutes", f"{LOOP_MINUTES:g}"),
        quick_args=("--minutes", "0.5", "--baseline-s", "10"),
        timeout_s=LOOP_MINUTES * 60 + 60 + 300,  # the run, its 60 s default baseline, start-up and margin
    ),
    # a clinic session's 30 minutes with its log polled as the backend does; --quick: one minute
    Bench(
        "bench_long_session",
        args=("--minutes", "30"),
        quick_args=("--quick", "--baseline-s", "10"),
        timeout_s=30 * 60 + 60 + 300,
        quick_timeout_s=300.0,
    ),
)


@dataclass
class Run:
    name: str
    command: list[str]
    returncode: int | None = None  # None: it did not run to an end (timed out, or never started)
    wall_s: float = 0.0
    stdout: str = ""
    stderr: str = ""
    records: list[dict] = field(default_factory=list)
    status: str = "ok"
    failed: bool = False
    log: str = ""  # output of the environment's set-up, when there was one


# ---------------------------------------------------------------------------------------------- running


def last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def read_records(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(ln) for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]


def classify(run: Run, timeout_s: float) -> None:
    """Set the run's status, and whether it failed to run (as against a missed goal)."""
    last = last_line(run.stderr)
    run.failed = True
    if run.returncode is None:
        run.status = f"timed out after {timeout_s:.0f} s"
    elif run.returncode == 0:
        run.status, run.failed, last = "ok", False, ""
    elif run.returncode == 1 and not last and any(r.get("verdict") == "MISS" for r in run.records):
        # bench_backend exits 1 on its missed goal, silently: a MISS in the table, not a failure to run
        run.status, run.failed = "exit 1 after a missed goal", False
    elif run.returncode < 0:
        run.status = f"killed by signal {-run.returncode}"
    else:
        run.status = f"exit {run.returncode}"
    if last:
        run.status += f": {last}"
    elif run.failed:
        run.status += ", nothing on stderr"


def stop_group(proc: subprocess.Popen) -> tuple[str, str]:
    """End a timed-out benchmark and whatever it started (its own session): SIGINT first so that its
    clean-up runs (bench_loop stops its ``genu core``), SIGKILL if any of it is still there after 15 s."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.communicate(timeout=15.0)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate()


def run_bench(bench: Bench, python: str, quick: bool, tmp: Path) -> Run:
    script = BENCH_DIR / f"{bench.name}.py"
    args = bench.quick_args if quick else bench.args
    timeout_s = bench.quick_timeout_s if quick else bench.timeout_s
    run = Run(bench.name, [python, str(script), *args])
    json_path = tmp / f"{bench.name}.jsonl"
    env = os.environ | {RECORD_ENV: str(json_path), "PYTHONUNBUFFERED": "1"}
    t0 = time.monotonic()
    proc = subprocess.Popen(
        run.command,
        cwd=REPO,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        encoding="utf-8",
        errors="replace",
        start_new_session=True,  # its own process group, so that a timeout ends what it started too
    )
    try:
        run.stdout, run.stderr = proc.communicate(timeout=timeout_s)
        run.returncode = proc.returncode
    except subprocess.TimeoutExpired:
        run.stdout, run.stderr = stop_group(proc)
    run.wall_s = time.monotonic() - t0
    run.records = read_records(json_path)
    classify(run, timeout_s)
    return run


def bench_python() -> tuple[str | None, str, str]:
    """(.venv-bench's interpreter or None, why not, the set-up's log): the environment is made as
    bench/requirements.txt says when it cannot import movement_primitives (the steps are idempotent, so a
    half-made one is completed)."""
    python = BENCH_VENV / "bin" / "python"
    probe = [str(python), "-c", "import movement_primitives.dmp"]
    if python.is_file() and subprocess.run(probe, cwd=REPO, capture_output=True).returncode == 0:
        return str(python), "", ""
    steps: list[list[str]] = []
    if not python.is_file():
        base = shutil.which("python3.11")
        if base is None:
            return None, "python3.11 is not on PATH, so .venv-bench cannot be made", ""
        steps.append([base, "-m", "venv", str(BENCH_VENV)])
    pip = str(BENCH_VENV / "bin" / "pip")
    steps += [
        [pip, "install", "-r", "requirements.lock"],
        [pip, "install", "--no-deps", "-e", "."],
        [pip, "install", "-r", "bench/requirements.txt"],
    ]
    log: list[str] = []
    print(f"making {display(str(BENCH_VENV))} for bench_dmp's peer ...", flush=True)
    t0 = time.monotonic()
    for cmd in steps:
        shown = " ".join(display(c) for c in cmd)
        try:
            res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=SETUP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            return None, f"`{shown}` timed out after {SETUP_TIMEOUT_S:.0f} s", "\n".join(log)
        # the tails only: pip's full output of the lock is thousands of lines
        log.append(f"$ {shown}  (exit {res.returncode})\n{res.stdout[-2000:]}{res.stderr[-2000:]}")
        if res.returncode != 0:
            return None, f"`{shown}` exit {res.returncode}: {last_line(res.stderr)}", "\n".join(log)
    log.append(f"set-up took {time.monotonic() - t0:.0f} s")
    if subprocess.run(probe, cwd=REPO, capture_output=True).returncode != 0:
        return None, "movement_primitives is still not importable in .venv-bench after its set-up", "\n".join(log)
    return str(python), "", "\n".join(log)


def not_run(bench: Bench, why: str, log: str = "") -> Run:
    run = Run(bench.name, [], status=f"not run: {why}", failed=True, log=log)
    if bench.name == "bench_dmp":  # the peer is the point of this one: name it in its row
        run.records = [
            {
                "bench": bench.name,
                "figure": "DMP.step, T1",
                "unit": "us",
                "peer": f"movement_primitives: not run: {why}",
                "verdict": "NOT RUN",
            }
        ]
    return run


# ---------------------------------------------------------------------------------------------- machine


def cpu_model() -> str:
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def ram_gib() -> str:
    try:
        for ln in Path("/proc/meminfo").read_text().splitlines():
            if ln.startswith("MemTotal:"):
                return f"{int(ln.split()[1]) / 2**20:.1f} GiB"
    except OSError:
        pass
    return "?"


def load_avg() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def machine() -> dict[str, str]:
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "CPU": cpu_model(),
        "cores": str(os.cpu_count()),
        "usable cores": str(usable),
        "RAM": ram_gib(),
        "kernel": f"{platform.system()} {platform.release()} {platform.machine()}",
        "python": f"{platform.python_version()} ({display(sys.executable)})",
        "numpy": np.__version__,
        "date": datetime.now().astimezone().isoformat(timespec="seconds"),
        "load average at start (1, 5, 15 min)": load_avg(),
    }


def display(path: str) -> str:
    """A path as the report shows it: relative to the repository when inside it."""
    try:
        return str(Path(path).relative_to(REPO))
    except ValueError:
        return path


# ---------------------------------------------------------------------------------------------- writing

COLUMNS = ("benchmark", "figure", "median", "p99", "unit", "peer", "peer median", "peer p99", "goal", "verdict")


def fmt(v: float | None) -> str:
    if v is None:
        return "–"
    if float(v).is_integer() and abs(v) < 1e6:
        return str(int(v))
    return f"{v:.4g}"


def cell(text: str | None) -> str:
    return "–" if text is None or text == "" else str(text).replace("|", "\\|").replace("\n", " ")


def rows_of(run: Run) -> list[dict]:
    """The run's records, then a row saying why it failed to run when it did, or that it recorded nothing."""
    rows = list(run.records)
    if run.failed and not any(r.get("verdict") == "NOT RUN" for r in rows):
        rows.append({"bench": run.name, "figure": run.status, "verdict": "FAILED"})
    elif not rows:  # it ran but calls no record(): its figures are only in its output below
        rows.append({"bench": run.name, "figure": f"{run.status}; no figure recorded (see its output)"})
    return rows


def markdown_table(records: list[dict]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join(["---"] * len(COLUMNS)) + "|"]
    for r in records:
        values = (
            cell(r.get("bench")),
            cell(r.get("figure")),
            fmt(r.get("median")),
            fmt(r.get("p99")),
            cell(r.get("unit")),
            cell(r.get("peer")),
            fmt(r.get("peer_median")),
            fmt(r.get("peer_p99")),
            cell(r.get("goal")),
            cell(r.get("verdict")),
        )
        lines.append("| " + " | ".join(values) + " |")
    return "\n".join(lines)


SERIES = (  # key, legend, colour: ours dark/light blue, the peer's dark/light orange
    ("median", "median (or the single value)", "#1f4e96"),
    ("p99", "p99", "#8fb3e8"),
    ("peer_median", "peer median (or value)", "#c0550f"),
    ("peer_p99", "peer p99", "#f2b27e"),
)


def plot_bench(name: str, records: list[dict], path: Path, machine_line: str) -> bool:
    """Horizontal bars of median and p99 per figure (the peer's beside them), one panel per unit; log scale
    in a panel whose values span more than 30x.  False (nothing written) when no record has a value."""

    def present(r: dict) -> list[tuple[str, str, str]]:
        return [s for s in SERIES if r.get(s[0]) is not None]

    records = [r for r in records if present(r)]
    if not records:
        return False
    units: dict[str, list[dict]] = {}
    for r in records:
        units.setdefault(r.get("unit") or "", []).append(r)

    # a panel's height by its bars, so that bars are alike in every panel and every plot
    heights = [0.5 + 0.3 * sum(max(len(present(r)), 2) for r in rs) for rs in units.values()]
    fig = Figure(figsize=(11, 1.4 + sum(heights)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(units), 1, squeeze=False, height_ratios=heights)[:, 0]
    fig.suptitle(f"{name}: median and p99\n{machine_line}", fontsize=10)
    legend: dict[str, object] = {}
    for ax, (unit, rs) in zip(axes, units.items(), strict=True):
        values = [r[k] for r in rs for k, _, _ in present(r)]
        positive = [v for v in values if v > 0]
        log = bool(positive) and len(positive) == len(values) and max(positive) / min(positive) > 30
        floor = min(positive) / 2 if log else 0.0  # where bars start on a log axis: the shortest one shows too
        slot = min(0.8 / max(len(present(r)) for r in rs), 0.4)
        for j, r in enumerate(rs):
            bars = present(r)
            for i, (key, label, colour) in enumerate(bars):  # centred on the figure's tick
                y, x = j + (i - (len(bars) - 1) / 2) * slot, r[key]
                legend.setdefault(label, ax.barh(y, x - floor, height=slot * 0.9, left=floor, color=colour))
                ax.annotate(fmt(x), (max(x, floor), y), xytext=(3, 0), textcoords="offset points", va="center", size=7)
        if log:
            ax.set_xscale("log")
            ax.set_xlim(floor, max(positive) * 3)  # room for the value beside the longest bar
        else:
            lo, hi = min(min(values), 0) * 1.15, max(max(values), 0) * 1.15
            ax.set_xlim(lo, hi if hi > lo else 1)  # all zero: still an axis for the "0" labels
        labels = []
        for r in rs:
            verdict = [r[k] for k in ("verdict", "goal") if r.get(k)]
            labels.append(textwrap.fill(r["figure"], 48) + (f"\n[{': '.join(verdict)}]" if verdict else ""))
        ax.set_yticks(range(len(rs)), labels, fontsize=8)
        ax.set_ylim(len(rs) - 0.5, -0.5)  # one band per figure, the first on top as in the table
        ax.set_xlabel(unit + (" (log scale)" if log else ""), fontsize=8)
        ax.tick_params(axis="x", labelsize=8)
        ax.grid(axis="x", alpha=0.3)
        if log:
            ax.grid(axis="x", alpha=0.1, which="minor")
    peers = sorted({r["peer"] for r in records if r.get("peer")})
    labels = [label for _, label, _ in SERIES if label in legend]
    fig.legend(
        [legend[label] for label in labels],
        labels,
        loc="outside lower center",
        ncols=len(legend),
        fontsize=8,
        title="peer: " + "; ".join(peers) if peers else None,
        title_fontsize=7,
    )
    fig.savefig(path, dpi=110)
    return True


def write_report(out: Path, info: dict[str, str], runs: list[Run], quick: bool) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    machine_line = f"{info['CPU']}, {info['usable cores']}/{info['cores']} cores, {info['date']}"
    plots = []
    for run in runs:
        png = out / f"{run.name}.png"
        if plot_bench(run.name, rows_of(run), png, machine_line):
            plots.append(run.name)
        else:  # a previous run's plot would pass for this one's
            png.unlink(missing_ok=True)
    kind = "quick run (--quick: short runs, not the issue's figures)" if quick else "full run"
    md = [
        "# genu benchmarks",
        "",
        f"{kind}; {sum(r.wall_s for r in runs):.0f} s of benchmarks.",
        "",
        "## Machine",
        "",
        "| | |",
        "|---|---|",
        *(f"| {k} | {cell(v)} |" for k, v in info.items()),
        "",
        "## Figures",
        "",
        "Median and p99 of each figure, or its single value in the median column (a count, a speed, a ratio);"
        " peer: what the same run compared it with, in the same unit; goal and verdict as the benchmark"
        " states them.",
        "",
        markdown_table([r for run in runs for r in rows_of(run)]),
        "",
        "## Plots",
        "",
        *(f"![{name}]({name}.png)\n" for name in plots),
        "## Runs",
        "",
    ]
    for run in runs:
        md += [f"### {run.name}", ""]
        if run.command:
            md += [f"`{' '.join(display(c) for c in run.command)}`: {run.status}, {run.wall_s:.1f} s", ""]
        else:
            md += [run.status, ""]
        md += [f"* {r['figure']}: {r['note']}" for r in run.records if r.get("note")]
        md += [""]
        for title, text in (("set-up of its environment", run.log), ("stdout", run.stdout), ("stderr", run.stderr)):
            if text.strip():
                md += [
                    f"<details><summary>{title}</summary>",
                    "",
                    "```text",
                    text.rstrip(),
                    "```",
                    "",
                    "</details>",
                    "",
                ]
    path = out / "report.md"
    path.write_text("\n".join(md), encoding="utf-8")
    return path


# ---------------------------------------------------------------------------------------------- main


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=BENCH_DIR / "report", help="folder of report.md and the plots")
    ap.add_argument("--quick", action="store_true", help="short runs of the long benchmarks")
    args = ap.parse_args()
    info = machine()
    runs: list[Run] = []
    with tempfile.TemporaryDirectory(prefix="genu-bench-") as tmp:
        for bench in BENCHES:
            if bench.optional and not (BENCH_DIR / f"{bench.name}.py").is_file():
                continue
            python, log = sys.executable, ""
            if bench.bench_venv:
                python, why, log = bench_python()
                if python is None:
                    runs.append(not_run(bench, why, log))
                    print(f"{bench.name}: {runs[-1].status}", flush=True)
                    continue
            print(f"{bench.name} ...", end=" ", flush=True)
            run = run_bench(bench, python, args.quick, Path(tmp))
            run.log = log
            runs.append(run)
            print(f"{run.status} ({run.wall_s:.1f} s)", flush=True)
    info["load average at end (1, 5, 15 min)"] = load_avg()
    path = write_report(args.out.resolve(), info, runs, args.quick)
    print(path)
    return 1 if any(run.failed for run in runs) else 0


if __name__ == "__main__":
    sys.exit(main())
