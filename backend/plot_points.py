"""Plot series cut to what a screen can show: at most ``MAX_POINTS`` points per series, extremes kept.

A 290,000-row profile's plot was 22 MB of JSON (and eight of them at once took the API from 669 MB to
3,973 MB), for plots about a thousand pixels wide. The rows are cut into buckets of equal length; each
bucket gives two points per series, its smallest and its largest value in the order they occur, so a
one-row spike (or a dip of Omega_min) still shows at its full height. The series share one time axis:
a bucket's two points stand at the times of its first and its last row (a point is off its true time by
less than one bucket, 1/1000 of the profile's duration at most).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")

MAX_POINTS = 2000
"""Points per series at most (two per bucket)."""
CHUNK_ROWS = 8192
"""Rows whose singularity indices are computed at once: their kinematics' arrays take about 15 kB a row,
so a 290,000-row table taken whole needed 490 MB per request."""


def in_chunks(fn: Callable[[np.ndarray], tuple[np.ndarray, ...]], y: np.ndarray) -> tuple[np.ndarray, ...]:
    """``fn(y)`` for a row-wise ``fn``, computed ``CHUNK_ROWS`` rows at a time."""
    parts = [fn(y[i : i + CHUNK_ROWS]) for i in range(0, len(y), CHUNK_ROWS)]
    return tuple(np.concatenate(cols) for cols in zip(*parts, strict=True))


def bucket_length(rows: int, max_points: int = MAX_POINTS) -> int:
    """Rows per bucket: 1 (no cut) when ``rows`` fit in ``max_points``."""
    return 1 if rows <= max_points else math.ceil(rows / (max_points // 2))


def times(rows: int, dt_s: float, k: int) -> np.ndarray:
    """The time axis [s] for buckets of ``k`` rows: each bucket's first and last row."""
    if k == 1:
        return np.arange(rows) * dt_s
    first = np.arange(0, rows, k)
    last = np.minimum(first + k, rows) - 1
    return np.column_stack((first, last)).ravel() * dt_s


def extremes(x: np.ndarray, k: int, magnitude: bool = False) -> np.ndarray:
    """``x`` cut to buckets of ``k`` rows: per bucket its min and max, in the order they occur; with
    ``magnitude``, the values of smallest and largest ``|x|`` (for det J_D, whose sign may flip inside a
    bucket as it passes through zero, the singularity the plot must show)."""
    if k == 1:
        return x
    buckets = math.ceil(len(x) / k)
    padded = np.concatenate((x, np.full(buckets * k - len(x), x[-1])))  # the last value: no new extreme
    b = padded.reshape(buckets, k)
    key = np.abs(b) if magnitude else b
    i_min, i_max = key.argmin(axis=1), key.argmax(axis=1)
    rows = np.arange(buckets)
    lo, hi = b[rows, i_min], b[rows, i_max]
    min_first = i_min <= i_max
    return np.column_stack((np.where(min_first, lo, hi), np.where(min_first, hi, lo))).ravel()


class PlotCache(Generic[T]):
    """profile id -> its plot (``ProfilePlot``, about 0.2 MB at most), the ``MAX_ENTRIES`` latest used. A
    stored profile never changes (``backend.profile_cache``), so nothing expires. The plot of a long profile
    costs seconds of CPU and some 50 MB while it is made; readers of the same profile wait for the one
    making it (one lock per id) rather than making it again each."""

    MAX_ENTRIES = 64

    def __init__(self) -> None:
        self._entries: OrderedDict[int, T] = OrderedDict()
        self._lock = threading.Lock()
        self._making: dict[int, threading.Lock] = {}

    def get_or_make(self, profile_id: int, make: Callable[[], T]) -> T:
        with self._lock:
            if profile_id in self._entries:
                self._entries.move_to_end(profile_id)
                return self._entries[profile_id]
            making = self._making.setdefault(profile_id, threading.Lock())
        with making:
            with self._lock:
                if profile_id in self._entries:
                    return self._entries[profile_id]
            try:
                plot = make()
            finally:
                with self._lock:
                    self._making.pop(profile_id, None)
            with self._lock:
                self._entries[profile_id] = plot
                while len(self._entries) > self.MAX_ENTRIES:
                    self._entries.popitem(last=False)
            return plot
