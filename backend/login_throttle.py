"""Password guessing, slowed down: failed logins counted per account and per client address, with the
``limits`` package (moving windows in memory; the API is one process).

After ``FAILURES`` failures within a window, further attempts from that client, or for that account, are
refused with 429 and ``Retry-After`` before any password is checked, until the window has room again.
The windows grow: 5 failures a minute, 10 in 10 minutes, 20 an hour, so a guesser who waits out each
refusal gets about 20 guesses an hour per account and per address. Only failures count (a clinic's
workstations log in many times a day); a successful login clears its account's count, not its client's.
"""

from __future__ import annotations

import math
import time

from limits import RateLimitItem, RateLimitItemPerHour, RateLimitItemPerMinute
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter

WINDOWS: tuple[RateLimitItem, ...] = (
    RateLimitItemPerMinute(5),
    RateLimitItemPerMinute(10, 10),
    RateLimitItemPerHour(20),
)
"""Failures allowed per window, for one account and for one client address each."""


class LoginThrottle:
    def __init__(self) -> None:
        self._limiter = MovingWindowRateLimiter(MemoryStorage())

    @staticmethod
    def _keys(name: str, client: str) -> tuple[tuple[str, str], ...]:
        return (("account", name.casefold()), ("client", client))

    def retry_after_s(self, name: str, client: str) -> int | None:
        """Seconds until an attempt for ``name`` from ``client`` may be made, None when it may now."""
        wait = 0.0
        for key in self._keys(name, client):
            for window in WINDOWS:
                if not self._limiter.test(window, *key):
                    reset_at = self._limiter.get_window_stats(window, *key).reset_time
                    wait = max(wait, reset_at - time.time())
        return max(1, math.ceil(wait)) if wait > 0 else None

    def failed(self, name: str, client: str) -> None:
        for key in self._keys(name, client):
            for window in WINDOWS:
                self._limiter.hit(window, *key)

    def succeeded(self, name: str) -> None:
        for window in WINDOWS:
            self._limiter.clear(window, "account", name.casefold())
