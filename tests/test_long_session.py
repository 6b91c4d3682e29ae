"""Long sessions: the core's log queries cost the page and what was appended since the last one, not the
session's length (controlcore.sessionlog.LogReader behind CoreService.log_page), and a 30-minute session's
log is served whole, every tick once, through the backend's ``?from=<row>`` contract."""

from __future__ import annotations

import time

import pytest
import zenoh

from controlcore import wire
from controlcore.service import LOG_PAGE_ROWS, CoreService, ServiceConfig
from controlcore.sessionlog import LogReader, SessionLog, read_log
from drivers.sim.driver import SimRobot
from tests.test_wire import Y, state

TICKS_PER_MIN = 6000
POLL_ROWS = 50  # the backend ingests every 0.5 s: 50 new ticks per query


def _core(tmp_path) -> CoreService:
    return CoreService(SimRobot(Y), ServiceConfig(robot="longbot", log_dir=tmp_path), zenoh.Config())


def test_pages_are_the_rows_read_log_parses_while_the_log_grows(tmp_path):
    log = SessionLog(tmp_path, "s-grow", "r1", 0.01, 0.0)
    reader = LogReader(tmp_path / "s-grow.csv")
    line = wire.log_line(state(), 0).split(",", 1)[1]
    for k in range(700):
        log.append(f"{k},{line}")
    log._f.flush()
    with open(tmp_path / "s-grow.csv", "a", encoding="utf-8") as f:  # a line cut short by a crash
        f.write("700,1.0,runn")
    page = reader.page(0, 1000)
    assert page.rows == 700 and not page.complete and page.meta["session"] == "s-grow"
    assert page.columns == list(wire.LOG_COLUMNS)
    assert [ln.split(",") for ln in page.lines] == read_log(tmp_path / "s-grow.csv").rows
    assert reader.page(300, 5).lines == page.lines[300:305]
    assert reader.page(700, 5).lines == []
    log.abandon()


def test_a_30_minute_session_is_served_at_a_flat_cost_every_tick_once(tmp_path):
    core = _core(tmp_path)
    log = SessionLog(tmp_path, "s-long", "longbot", 0.01, 0.0)
    rest = wire.log_line(state(), 0).split(",", 1)[1]
    written = stored = 0

    def write(rows: int) -> None:
        nonlocal written
        for _ in range(rows):
            log.append(f"{written},{rest}")
            written += 1
            log.flush_due(written * 0.01)
        log._f.flush()

    cost: dict[int, tuple[int, float]] = {}
    for minute in (1, 10, 30):
        write(minute * TICKS_PER_MIN - 10 * POLL_ROWS - written)
        stored = core.log_page("s-long", str(stored))["next"] or written  # the ingest catches up ...
        while stored < written:
            stored = core.log_page("s-long", str(stored))["next"] or written
        reader = core._readers["s-long"]
        before, wall = reader.bytes_read, 0.0
        for _ in range(10):  # ... then polls every 0.5 s of the session, as the log grows
            write(POLL_ROWS)
            t0 = time.perf_counter()
            page = core.log_page("s-long", str(stored))
            wall += time.perf_counter() - t0
            assert page["ok"] and page["start"] == stored and page["next"] is None
            stored += len(page["rows"].split("\n"))
            assert stored == written
        cost[minute] = (reader.bytes_read - before, wall / 10)
    log.close("finished")
    line_bytes = len(rest) + 8
    for minute, (read, wall) in cost.items():
        print(f"log query at {minute:2d} min: {read / 10 / 1e3:.1f} kB read, {wall * 1e3:.3f} ms per query")
    # the bytes a query reads do not grow with the log: its new rows, scanned and then served (the lines
    # grow by their seq's digits only)
    for read, _ in cost.values():
        assert read == pytest.approx(10 * 2 * POLL_ROWS * line_bytes, rel=0.02)
    assert cost[30][1] < 0.01  # and its time (a whole-file read of the 30 minutes is seconds)
    # the whole log through the ?from= contract, as the backend ingests it: every tick once, then complete
    seqs: list[int] = []
    start, page = 0, None
    while True:
        page = core.log_page("s-long", str(start))
        assert page["ok"]
        seqs += [int(ln.split(",", 1)[0]) for ln in page["rows"].split("\n")] if page["rows"] else []
        if page["next"] is None:
            break
        assert page["next"] == start + LOG_PAGE_ROWS
        start = page["next"]
    assert seqs == list(range(30 * TICKS_PER_MIN)) and page["complete"]


def test_a_log_query_names_what_is_wrong(tmp_path):
    core = _core(tmp_path)
    assert core.log_page("nobody", "0")["reason"] == "no log for session nobody"
    (tmp_path / "junk.csv").write_text("not a log\n")
    assert core.log_page("junk", "0")["reason"] == "junk.csv is not a genu session log v1"
    SessionLog(tmp_path, "s1", "r1", 0.01, 0.0).close("finished")
    assert core.log_page("s1", "-3")["reason"] == "from must be a row number >= 0"
    done = core.log_page("s1", "0")
    assert done["ok"] and done["rows"] == "" and done["next"] is None and done["complete"]
