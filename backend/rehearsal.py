"""Rehearsals: a profile run on the simulated robot with a simulated patient before a real session.

Each rehearsal runs in a process of its own (``python -m drivers.sim.rehearse``: the core's control loop on
the simulated clock, with the core's watchdogs), never in the API process: the API imports no driver and
spends no CPU or GIL on a simulation while a real session may need an e-stop.  The process is started on
submit (it checks the job and answers at once, so a bad patient text is a 422), then waits for its turn:
one runs at a time (the simulation is CPU-bound), at most MAX_QUEUED wait.  Jobs live in memory: a
rehearsal is a preview, not a record, and the newest KEEP are kept.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

MAX_QUEUED = 4
KEEP = 50
WORKER = "drivers.sim.rehearse"  # run by module name in its own process: never imported here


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
    place: int | None = None  # 1-based place in the queue while queued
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
                "place": self.place,
            }


def _table(a: np.ndarray | None) -> list | None:
    return None if a is None else np.asarray(a, dtype=float).tolist()


class Rehearsals:
    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="genu-rehearsal")
        self._jobs: OrderedDict[int, Rehearsal] = OrderedDict()
        self._queue: list[Rehearsal] = []
        self._procs: dict[int, subprocess.Popen] = {}
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._closed = False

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
        """Queue a run; ValueError (naming the field) if the worker refuses the job, e.g. a patient text
        that does not parse."""
        with self._lock:
            waiting = len(self._queue) + sum(1 for j in self._jobs.values() if j.status == "running")
            if waiting > MAX_QUEUED:
                raise Busy(f"{waiting} rehearsals are already waiting: try again when one has finished")
        job_spec = {
            "position": _table(position),
            "force": _table(force),
            "dt_s": dt_s,
            "patient": patient,
            "evader": evader,
            "seed": seed,
        }
        if self._closed:
            raise Busy("the clinic service is shutting down: no new rehearsal")
        proc = subprocess.Popen(
            [sys.executable, "-m", WORKER],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,  # its stderr is the API's: a worker's crash lands in the API's log
        )
        try:
            assert proc.stdin is not None and proc.stdout is not None
            proc.stdin.write(json.dumps(job_spec) + "\n")
            proc.stdin.flush()
            answer = _line(proc)
        except BaseException:
            _end(proc)
            raise
        if answer is None or "accepted" not in answer:
            _end(proc)
            if answer is not None and "refused" in answer:
                raise ValueError(answer["refused"])
            raise RuntimeError(f"the rehearsal worker did not start (exit code {proc.returncode})")
        with self._lock:
            if self._closed:  # closed while the worker started: it must not outlive the service
                _end(proc)
                raise Busy("the clinic service is shutting down: no new rehearsal")
            job = Rehearsal(next(self._ids), profile_id, patient, evader, seed)
            self._jobs[job.id] = job
            self._procs[job.id] = proc
            self._queue.append(job)
            self._renumber()
            while len(self._jobs) > KEEP:
                self._jobs.popitem(last=False)
        self._pool.submit(self._run, job, proc)
        return job

    def get(self, job_id: int) -> Rehearsal | None:
        with self._lock:
            return self._jobs.get(job_id)

    def close(self) -> None:
        """Drop the queue and end every worker process (a rehearsal is only a preview)."""
        with self._lock:
            self._closed = True
            queued = [self._procs[j.id] for j in self._queue if j.id in self._procs]
            running = [p for p in self._procs.values() if p not in queued]
        for proc in running:
            proc.kill()  # its thread sees the end of its output and reaps it
        self._pool.shutdown(wait=False, cancel_futures=True)
        for proc in queued:
            _end(proc)

    def _renumber(self) -> None:
        for place, queued in enumerate(self._queue, start=1):
            with queued._lock:
                queued.place = place

    def _run(self, job: Rehearsal, proc: subprocess.Popen) -> None:
        with self._lock:
            self._queue.remove(job)
            self._renumber()
            closed = self._closed
        with job._lock:
            job.status, job.place = "running", None
        outcome: dict[str, Any] | None = None
        try:
            if not closed:
                assert proc.stdin is not None
                proc.stdin.write("go\n")
                proc.stdin.flush()
                while (msg := _line(proc)) is not None:
                    if "progress" in msg:
                        job.progress = float(msg["progress"])
                    else:
                        outcome = msg
                        break
        except (OSError, ValueError):  # the process is gone (killed on close): the outcome below says so
            pass
        finally:
            _end(proc)
            with self._lock:
                self._procs.pop(job.id, None)
        with job._lock:
            if outcome is not None and "result" in outcome:
                job.result, job.series, job.progress, job.status = outcome["result"], outcome["series"], 1.0, "done"
            elif outcome is not None and "error" in outcome:
                job.status, job.error = "failed", str(outcome["error"])
            else:
                job.status = "failed"
                job.error = f"the rehearsal process ended without a result (exit code {proc.returncode})"


def _end(proc: subprocess.Popen) -> None:
    """Kill the worker (a no-op once it has exited), reap it and close its pipes."""
    proc.kill()
    proc.wait()
    for pipe in (proc.stdin, proc.stdout):
        if pipe is not None:
            try:
                pipe.close()
            except OSError:  # a write still buffered to a process that is gone
                pass


def _line(proc: subprocess.Popen) -> dict[str, Any] | None:
    assert proc.stdout is not None
    text = proc.stdout.readline()
    if not text:
        return None
    try:
        msg = json.loads(text)
    except ValueError:
        return None
    return msg if isinstance(msg, dict) else None
