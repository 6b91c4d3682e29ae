"""A session whose core is lost becomes ``interrupted`` within 2 s of the core's liveliness token vanishing, and
its stored outcome ends up matching the core's log (real ``genu core`` and ``genu api`` subprocesses).

Here only the link is lost (a TCP proxy between the API and the core, cut): interrupted within 2 s; the core
goes on and finishes the exercise on its own; once the link is back the ingestion stores the whole log and the
outcome becomes the log's, ``finished``, with a complete record. The core SIGKILLed mid-session (interrupted
within 2 s, on the live page too, then its log stored to the last flushed tick once it restarts) is
tests/web/test_live_interrupted.py.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

from controlcore.sessionlog import read_log
from tests.backend.conftest import fresh_database
from tests.backend.test_session_faults import Clinic, CoreProcess, CuttableProxy
from tests.backend.test_sessions import T1

LOST_WITHIN_S = 2.0


def wait_for(clinic: Clinic, sid: int, done, timeout: float, poll_s: float = 0.05) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        s = clinic.client.get(f"/sessions/{sid}").json()
        if done(s):
            return s
        assert time.monotonic() < deadline, repr(s)
        time.sleep(poll_s)


def test_a_lost_link_interrupts_the_session_and_the_core_s_log_settles_its_outcome(tmp_path):
    core = CoreProcess(tmp_path / "core-logs")
    core.start()
    proxy = CuttableProxy(("127.0.0.1", core.port))
    gen = fresh_database("sqlite", tmp_path)
    url = next(gen)
    clinic = None
    try:
        # the API sees the core only through the proxy (a client: the core cannot connect back around it)
        clinic = Clinic(
            tmp_path, url, SimpleNamespace(port=proxy.port, stop=lambda: None), {"GENU_ZENOH_MODE": "client"}
        )
        s = clinic.start_session(T1[:500])  # 5 s
        time.sleep(1.5)
        t_cut = time.monotonic()
        proxy.down()
        gone = wait_for(clinic, s["id"], lambda x: x["outcome"] is not None, timeout=10.0)
        lost_after = time.monotonic() - t_cut
        print(f"interrupted {lost_after * 1e3:.0f} ms after the link was cut")
        assert lost_after < LOST_WITHIN_S
        assert gone["outcome"] == "interrupted" and gone["record_complete"] is None, gone
        time.sleep(max(0.0, 5.0 - (time.monotonic() - t_cut)))  # the core finishes the exercise meanwhile
        proxy.up()
        done = wait_for(clinic, s["id"], lambda x: x["record_complete"] is not None, timeout=30.0, poll_s=0.2)
        log = read_log(core.log_dir / f"{s['session_key']}.csv")
        assert log.complete and done["ticks_stored"] == len(log.rows) >= 490
        assert (done["outcome"], done["state"], done["record_complete"]) == ("finished", "finished", True), done
        assert done["record_note"] is None
    finally:
        if clinic is not None:
            clinic.close()
        core.stop()
        proxy.close()
        for _ in gen:
            pass
