"""Rehearsals: a profile run on the simulated robot with a simulated patient before a real session.

The same combined controller as the core, faster than real time on a worker thread (one at a time:
the simulation is CPU-bound; at most MAX_QUEUED wait). Jobs live in memory: a rehearsal is a preview,
not a record, and the newest KEEP are kept.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controlcore.controller import Controller, ControllerConfig
from controlcore.experiment import metrics, run
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec

MAX_QUEUED = 4
KEEP = 50
SERIES_POINTS = 1500


class Busy(Exception):
    """Too many rehearsals waiting (HTTP 429)."""


@dataclass
class Rehearsal:
    id: int
    profile_id: int
    patient: str
    evader: bool
    seed: int
    status: str = "queued"  # queued, running, done, failed
    progress: float = 0.0
    error: str | None = None
    result: dict[str, Any] | None = None
    series: dict[str, list] | None = None
    place: int | None = None  # 1-based place in the queue while queued (set by Rehearsals.get)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def public(self) -> dict[str, Any]:
        with self._lock:
            return {
                "id": self.id,
                "profile_id": self.profile_id,
                "patient": self.patient,
                "evader": self.evader,
                "seed": self.seed,
                "status": self.status,
                "progress": self.progress,
                "error": self.error,
                "result": self.result,
                "series": self.series,
                "place": self.place if self.status == "queued" else None,
            }


def _clean(v: Any) -> Any:
    """JSON-safe: numpy scalars to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class Rehearsals:
    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="genu-rehearsal")
        self._jobs: OrderedDict[int, Rehearsal] = OrderedDict()
        self._ids = itertools.count(1)
        self._lock = threading.Lock()

    def submit(
        self,
        profile_id: int,
        position: np.ndarray,
        force: np.ndarray | None,
        dt_s: float,
        patient: str,
        evader: bool,
        seed: int,
    ) -> Rehearsal:
        """Queue a run; ``patient`` is a PatientSpec.parse text (ValueError if it does not parse)."""
        spec = PatientSpec.parse(patient)
        with self._lock:
            waiting = sum(1 for j in self._jobs.values() if j.status in ("queued", "running"))
            if waiting > MAX_QUEUED:
                raise Busy(f"{waiting} rehearsals are already waiting: try again when one has finished")
            job = Rehearsal(next(self._ids), profile_id, patient, evader, seed)
            self._jobs[job.id] = job
            while len(self._jobs) > KEEP:
                self._jobs.popitem(last=False)
        self._pool.submit(self._run, job, spec, position, force, dt_s)
        return job

    def get(self, job_id: int) -> Rehearsal | None:
        with self._lock:
            job = self._jobs.get(job_id)
            if job is not None and job.status == "queued":
                # jobs run in id order, one at a time: the place counts the ones still ahead of it, plus one
                job.place = 1 + sum(1 for j in self._jobs.values() if j.id < job.id and j.status == "queued")
            return job

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    @staticmethod
    def _run(job: Rehearsal, spec: PatientSpec, position: np.ndarray, force: np.ndarray | None, dt_s: float) -> None:
        with job._lock:
            job.status = "running"
        try:
            config = ControllerConfig.build(dt_s=dt_s, evader_enabled=job.evader, sing_pin_enabled=job.evader)
            controller = Controller(position, force, config)
            robot = SimRobot(position[0], spec, seed=job.seed)

            def on_tick(k: int, n: int) -> None:
                if k % 50 == 0:
                    job.progress = k / n

            trace = run(robot, robot.advance, controller, position, on_tick=on_tick)
            result = _clean(metrics(trace, dt_s))
            step = max(1, math.ceil(len(trace.data) / SERIES_POINTS))
            rows = slice(None, None, step)
            series = _clean(
                {
                    "t_s": trace.column("t_s")[rows].tolist(),
                    "omega_min_deg": trace.column("omega_min_deg")[rows].tolist(),
                    "det_jd": trace.column("det_jd")[rows].tolist(),
                    "evader_active": trace.column("evader_active")[rows].tolist(),
                }
            )
            with job._lock:
                job.result, job.series, job.progress, job.status = result, series, 1.0, "done"
        except Exception as exc:  # a profile the controller refuses, a diverging fit: the therapist reads why
            with job._lock:
                job.status, job.error = "failed", str(exc)
