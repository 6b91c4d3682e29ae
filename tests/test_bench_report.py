"""bench/report.py's table and plots from synthetic figures, and bench/_record.py (not the benchmarks)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def load(name: str):
    # bench/ is a folder of scripts, not a package; a prefixed name so as not to shadow anything in sys.modules
    spec = importlib.util.spec_from_file_location(f"genu_bench_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is made
    spec.loader.exec_module(module)
    return module


_record = load("_record")
report = load("report")


def test_record_writes_nothing_without_the_env_var(tmp_path, monkeypatch):
    monkeypatch.delenv("GENU_BENCH_JSON", raising=False)
    monkeypatch.chdir(tmp_path)
    _record.record("bench_x", "a figure", "us", 1.0, 2.0)
    assert list(tmp_path.iterdir()) == []


def test_record_appends_one_json_line(tmp_path, monkeypatch):
    path = tmp_path / "figures.jsonl"
    monkeypatch.setenv("GENU_BENCH_JSON", str(path))
    _record.record("bench_x", "a figure", "ms", np.float64(1.5), 2, goal="p99 <= 3 ms", verdict="PASS")
    lines = path.read_text().splitlines()
    assert len(lines) == 1
    assert json.loads(lines[0]) == {
        "bench": "bench_x",
        "figure": "a figure",
        "unit": "ms",
        "median": 1.5,
        "p99": 2.0,
        "goal": "p99 <= 3 ms",
        "verdict": "PASS",
        "peer": None,
        "peer_median": None,
        "peer_p99": None,
        "note": None,
    }


@pytest.fixture
def runs(tmp_path, monkeypatch) -> list:
    """Four runs as report.py sees them: records written by record(), then classified by their exit."""
    figures = {
        "bench_kinematics": [
            ("(a) evaluate_pose, one pose", "us", 15.37, 116.3, {"goal": "median <= 20 us", "verdict": "PASS"}),
            ("(c) all indices, T2 table", "ms", 26.6, 41.9, {"goal": "median <= 50 ms", "verdict": "PASS"}),
        ],
        "bench_loop": [
            (
                "loop jitter",
                "ms",
                0.04,
                0.079,
                {"peer": "empty loop", "peer_median": 0.02, "peer_p99": 0.033, "note": "max 0.565 ms"},
            ),
            (
                "missed ticks",
                "ticks",
                0,
                None,
                {"goal": "0", "verdict": "PASS", "peer": "empty loop", "peer_median": 0},
            ),
        ],
        "bench_backend": [("POST profiles", "ms", 350.0, 420.0, {"goal": "p99 <= 300 ms", "verdict": "MISS"})],
        "bench_sim": [("plant step (1 ms)", "us", 20.0, 5000.0, {})],  # recorded, then the run timed out
    }
    exits = {"bench_backend": (1, ""), "bench_sim": (None, "one\nlast words\n")}  # else (0, "")
    out = []
    for name, rows in figures.items():
        path = tmp_path / f"{name}.jsonl"
        monkeypatch.setenv("GENU_BENCH_JSON", str(path))
        for figure, unit, med, p99, kw in rows:
            _record.record(name, figure, unit, med, p99, **kw)
        run = report.Run(name, ["python", f"bench/{name}.py"], records=report.read_records(path))
        run.returncode, run.stderr = exits.get(name, (0, ""))
        report.classify(run, 300.0)
        out.append(run)
    out.append(report.not_run(report.Bench("bench_dmp"), "python3.11 is not on PATH"))
    return out


def test_the_table_has_a_row_per_figure_and_one_per_failure(runs):
    table = report.markdown_table([r for run in runs for r in report.rows_of(run)]).splitlines()
    assert table[0] == ("| benchmark | figure | median | p99 | unit | peer | peer median | peer p99 | goal | verdict |")
    assert table[2:] == [
        "| bench_kinematics | (a) evaluate_pose, one pose | 15.37 | 116.3 | us | – | – | – | median <= 20 us | PASS |",
        "| bench_kinematics | (c) all indices, T2 table | 26.6 | 41.9 | ms | – | – | – | median <= 50 ms | PASS |",
        "| bench_loop | loop jitter | 0.04 | 0.079 | ms | empty loop | 0.02 | 0.033 | – | – |",
        "| bench_loop | missed ticks | 0 | – | ticks | empty loop | 0 | – | 0 | PASS |",
        # exit 1 after a MISS, with nothing on stderr, is the missed goal, not a failure to run
        "| bench_backend | POST profiles | 350 | 420 | ms | – | – | – | p99 <= 300 ms | MISS |",
        "| bench_sim | plant step (1 ms) | 20 | 5000 | us | – | – | – | – | – |",
        "| bench_sim | timed out after 300 s: last words | – | – | – | – | – | – | – | FAILED |",
        "| bench_dmp | DMP.step, T1 | – | – | us | movement_primitives: not run: python3.11 is not on PATH "
        "| – | – | – | NOT RUN |",
    ]
    assert [run.failed for run in runs] == [False, False, False, True, True]


def test_a_run_that_records_nothing_says_so():
    run = report.Run("bench_x", ["python", "bench/bench_x.py"], returncode=0, stdout="figures, printed only\n")
    report.classify(run, 300.0)
    assert report.markdown_table(report.rows_of(run)).splitlines()[2] == (
        "| bench_x | ok; no figure recorded (see its output) | – | – | – | – | – | – | – | – |"
    )
    assert not run.failed


def test_a_crash_is_a_failure_with_its_exit_code_and_last_stderr_line():
    run = report.Run("bench_x", ["python", "bench/bench_x.py"], returncode=1, stderr="Traceback\nValueError: no\n")
    report.classify(run, 300.0)
    assert (run.failed, run.status) == (True, "exit 1: ValueError: no")


def test_the_report_links_a_png_per_benchmark_with_figures(runs, tmp_path):
    info = {k: "x" for k in ("CPU", "cores", "usable cores", "date")}
    path = report.write_report(tmp_path / "out", info, runs, quick=True)
    md = path.read_text()
    for name in ("bench_kinematics", "bench_loop", "bench_backend", "bench_sim"):
        png = tmp_path / "out" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"![{name}]({name}.png)" in md
    assert not (tmp_path / "out" / "bench_dmp.png").exists()  # no figure has a value
    assert "| usable cores | x |" in md
    assert "* loop jitter: max 0.565 ms" in md
    assert "<details><summary>stderr</summary>" in md
