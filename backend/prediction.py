"""What the robot will do with a profile that has singular stretches: at upload, the profile is rehearsed on
the simulated robot (the relaxed leg, evader on, seed 0) in the background, through the app's rehearsal
queue, and the run's figures are stored in its report as ``feasibility["predicted"]``:
``{"status": "pending" | "done" | "failed", omega_min_deg_min, delta_q_max_m, evader_active_s,
evader_active_total_s, diverged, diverged_reason}`` (the figures once done, ``error`` once failed).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from backend.profile_cache import ProfileCache
from backend.rehearsal import Busy, Rehearsals
from db.models import Profile

log = logging.getLogger("genu.prediction")

PATIENT = "leg"
KEYS = ("omega_min_deg_min", "delta_q_max_m", "evader_active_s", "evader_active_total_s", "diverged", "diverged_reason")
POLL_S = 0.5
GIVE_UP_S = 900.0  # a queue that long is a stuck one: the report says so rather than "pending" for ever


def predicted(job: dict[str, Any]) -> dict[str, Any]:
    """The stored prediction of a finished rehearsal (``Rehearsal.public()``)."""
    if job["status"] != "done":
        return {"status": "failed", "error": job.get("error") or "the rehearsal did not finish"}
    result = job["result"] or {}
    return {"status": "done", **{k: result.get(k) for k in KEYS}}


def store(sessionmaker: Any, cache: ProfileCache, profile_id: int, prediction: dict[str, Any]) -> None:
    with sessionmaker() as db:
        p = db.get(Profile, profile_id)
        if p is None:
            return
        p.feasibility = {**p.feasibility, "predicted": prediction}
        db.commit()
    cache.forget(profile_id)


def start(
    rehearsals: Rehearsals,
    sessionmaker: Any,
    cache: ProfileCache,
    profile_id: int,
    position: np.ndarray,
    force: np.ndarray | None,
    dt_s: float,
) -> None:
    """Queue the rehearsal and store its figures when it ends, on a thread of its own (never raises)."""

    def follow() -> None:
        try:
            try:
                job = rehearsals.submit(profile_id, position, force, dt_s, PATIENT, True, 0)
            except Busy as exc:
                store(sessionmaker, cache, profile_id, {"status": "failed", "error": f"not rehearsed: {exc}"})
                return
            deadline = time.monotonic() + GIVE_UP_S
            while True:
                found = rehearsals.get(job.id)
                state = found.public() if found is not None else {"status": "failed", "error": "rehearsal expired"}
                if state["status"] in ("done", "failed"):
                    break
                if time.monotonic() > deadline:
                    state = {"status": "failed", "error": f"the rehearsal did not end within {GIVE_UP_S:.0f} s"}
                    break
                time.sleep(POLL_S)
            store(sessionmaker, cache, profile_id, predicted(state))
        except Exception:  # the app is shutting down (closed pool or database): the report stays pending
            log.warning("prediction of profile %s not stored", profile_id, exc_info=True)

    threading.Thread(target=follow, name=f"genu-predict-{profile_id}", daemon=True).start()
