"""A rehearsal: an exercise run on the simulated robot with a simulated patient, in a process of its own.

The run is the core's control loop (controlcore.loop, through controlcore.experiment.run) on the simulated
clock, with the core's watchdogs: a fault that would stop the core stops the rehearsal at the same tick,
with the same sentence.  The clinic's API starts one process per rehearsal (``python -m drivers.sim.rehearse``)
and speaks JSON lines with it, so the API process imports no driver and spends no CPU on a simulation:

* stdin, first line: the job, ``{"position": [[xm, zm, theta, psi], ...], "force": [[...], ...] | null,
  "dt_s": 0.01, "patient": "leg", "evader": true, "seed": 0}``;
* stdout, first line: ``{"accepted": true}`` or ``{"refused": "<why>", "field": "<name>"}`` (then it exits);
* stdin, second line: ``go`` when the rehearsal's turn has come (the API runs one at a time);
* stdout: ``{"progress": 0.42}`` lines, then ``{"result": {...}, "series": {...}}`` or ``{"error": "..."}``.

The process lowers its own priority (nice 10): a rehearsal never competes with a core or the API.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from controlcore.controller import Controller, ControllerConfig
from controlcore.experiment import metrics, run
from controlcore.loop import Record
from drivers.sim.driver import SimRobot
from drivers.sim.patient import PatientSpec

__all__ = ["SERIES_POINTS", "Job", "JobError", "main", "rehearse"]

Array = NDArray[np.float64]

SERIES_POINTS = 1500
NICE = 10
PROGRESS_EVERY = 50  # ticks


class JobError(ValueError):
    def __init__(self, field: str, why: str) -> None:
        super().__init__(why)
        self.field = field


@dataclass(frozen=True)
class Job:
    position: Array
    force: Array | None
    dt_s: float
    patient: PatientSpec
    evader: bool
    seed: int

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> Job:
        """JobError naming the field that is wrong."""
        try:
            patient = PatientSpec.parse(str(obj.get("patient", "leg")))
        except ValueError as exc:
            raise JobError("patient", str(exc)) from None
        position = np.asarray(obj.get("position"), dtype=float)
        if position.ndim != 2 or position.shape[1] != 4:
            raise JobError("position", "a table of rows of 4 numbers (xm, zm, theta, psi)")
        force = None if obj.get("force") is None else np.asarray(obj["force"], dtype=float)
        dt_s = float(obj.get("dt_s", 0.01))
        return cls(position, force, dt_s, patient, bool(obj.get("evader", True)), int(obj.get("seed", 0)))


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


def rehearse(
    job: Job,
    on_progress: Callable[[float], None] | None = None,
    on_record: Callable[[Record], None] | None = None,
    robot: SimRobot | None = None,
) -> dict[str, Any]:
    """Run the job; ``{"result": metrics, "series": decimated indices}``, JSON-safe.  ``robot`` replaces the
    job's simulated robot (a test injecting a sensor fault); ``on_record`` sees the loop's records."""
    config = ControllerConfig.build(dt_s=job.dt_s, evader_enabled=job.evader, sing_pin_enabled=job.evader)
    controller = Controller(job.position, job.force, config)
    sim = robot or SimRobot(job.position[0], job.patient, seed=job.seed)

    def on_tick(k: int, n: int) -> None:
        if on_progress is not None and k % PROGRESS_EVERY == 0:
            on_progress(k / n)

    trace = run(sim, controller, lambda: sim.time_s, sim.advance, on_tick=on_tick, on_record=on_record)
    result = metrics(trace, job.dt_s)
    step = max(1, math.ceil(len(trace.data) / SERIES_POINTS))
    rows = slice(None, None, step)
    series = {name: trace.column(name)[rows].tolist() for name in ("t_s", "omega_min_deg", "det_jd", "evader_active")}
    return _clean({"result": result, "series": series})


def _say(out: TextIO, obj: dict[str, Any]) -> None:
    out.write(json.dumps(obj, allow_nan=False) + "\n")
    out.flush()


def main(stdin: TextIO = sys.stdin, stdout: TextIO = sys.stdout) -> int:
    try:
        os.nice(NICE)
    except OSError:
        pass
    try:
        job = Job.from_json(json.loads(stdin.readline()))
    except JobError as exc:
        _say(stdout, {"refused": str(exc), "field": exc.field})
        return 2
    except (ValueError, TypeError) as exc:  # json.JSONDecodeError is a ValueError
        _say(stdout, {"refused": f"the job is not a rehearsal: {exc}", "field": "job"})
        return 2
    _say(stdout, {"accepted": True})
    if stdin.readline().strip() != "go":
        return 0  # the API dropped the job (shut down) before its turn
    try:
        _say(stdout, rehearse(job, lambda p: _say(stdout, {"progress": p})))
    except Exception as exc:  # a profile the controller refuses, a diverging fit: the therapist reads why
        _say(stdout, {"error": str(exc)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
