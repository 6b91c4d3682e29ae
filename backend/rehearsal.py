"""Rehearsals: a profile run on the simulated robot with a simulated patient before a real session.

The same combined controller as the core, faster than real time, one at a time (the simulation is CPU-bound;
at most MAX_QUEUED wait), in a worker process of its own at nice +REHEARSAL_NICE: in the API's process its
seconds of Python would hold the GIL from the event loop and every thread (an e-stop's reply took 165 ms
instead of 25 with one rehearsal running). A thread here hands each job to that process and follows its
progress through a shared value. Jobs live in memory: a rehearsal is a preview, not a record, and the newest
KEEP are kept.
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
import os
import threading
import time
from collections import OrderedDict
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.render_pool import stop_workers
from controlcore.controller import Controller, ControllerConfig
from controlcore.experiment import metrics, run
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec

MAX_QUEUED = 4
KEEP = 50
SERIES_POINTS = 1500
REHEARSAL_NICE = 10
PROGRESS_POLL_S = 0.1

_progress: Any = None  # in the worker process: the shared progress of its job (0-1)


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


def _start_worker(progress: Any) -> None:
    global _progress
    os.nice(REHEARSAL_NICE)
    _progress = progress
    parent = os.getppid()

    def exit_with_parent() -> None:  # an API killed by SIGKILL cannot stop its worker
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=exit_with_parent, name="genu-rehearsal-parent", daemon=True).start()


def _simulate(
    spec: PatientSpec, position: np.ndarray, force: np.ndarray | None, dt_s: float, evader: bool, seed: int
) -> tuple[dict[str, Any], dict[str, list]]:
    """In the worker process: the run's metrics and its decimated series, JSON-safe."""
    config = ControllerConfig.build(dt_s=dt_s, evader_enabled=evader, sing_pin_enabled=evader)
    controller = Controller(position, force, config)
    robot = SimRobot(position[0], spec, seed=seed)

    def on_tick(k: int, n: int) -> None:
        if k % 50 == 0:
            _progress.value = k / n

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
    return result, series


class Rehearsals:
    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="genu-rehearsal")
        ctx = multiprocessing.get_context("spawn")  # not fork: the API process runs Zenoh's and uvicorn's threads
        self._progress = ctx.Value("d", 0.0, lock=False)
        self._worker = ProcessPoolExecutor(1, mp_context=ctx, initializer=_start_worker, initargs=(self._progress,))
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
            return self._jobs.get(job_id)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        stop_workers(self._worker)

    def _run(
        self, job: Rehearsal, spec: PatientSpec, position: np.ndarray, force: np.ndarray | None, dt_s: float
    ) -> None:
        with job._lock:
            job.status = "running"
        self._progress.value = 0.0
        try:
            done = self._worker.submit(_simulate, spec, position, force, dt_s, job.evader, job.seed)
            while True:
                try:
                    result, series = done.result(timeout=PROGRESS_POLL_S)
                    break
                except TimeoutError:
                    job.progress = self._progress.value
            with job._lock:
                job.result, job.series, job.progress, job.status = result, series, 1.0, "done"
        except Exception as exc:  # a profile the controller refuses, a diverging fit: the therapist reads why
            with job._lock:
                job.status, job.error = "failed", str(exc)
