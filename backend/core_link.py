"""The backend's only link to the live control core: one Zenoh session per app, queries of
``genu/<robot>/cmd/<verb>`` and ``genu/<robot>/log/<session>`` (schema in ``controlcore.wire``).

The session is opened in the app's lifespan (``CoreLink.open``, retried until it succeeds) and closed at
shutdown; once open, Zenoh itself reconnects to a restarted router or core. ``live(robot)`` subscribes
(once per robot, shared by every browser) to ``genu/<robot>/state`` and keeps only the latest message:
the dashboard samples it at its own rate. A query nobody answers (no core for the robot, or no route to
it) raises ``CoreUnreachable``; a reply that is not a schema-1 message raises ``wire.WireError``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections.abc import Callable

import zenoh

from backend.config import Settings
from controlcore import wire, zenoh_access

log = logging.getLogger("genu.core_link")

COMMAND_TIMEOUT_S = 5.0  # load checks the profile and fits the DMP before it replies
STATUS_TIMEOUT_S = 0.5  # /healthz
OPEN_RETRY_S = 2.0
LOG_TIMEOUT_S = 5.0
ALIVE_KEYS = "genu/*/alive"  # every core's liveliness token (controlcore.wire.keys)


class CoreUnreachable(Exception):
    """No reply from the robot's core."""

    def __init__(self, robot: str, what: str = "") -> None:
        self.robot = robot
        super().__init__(f"control core of robot {robot!r} is unreachable{what}")


def zenoh_config(settings: Settings) -> zenoh.Config:
    """Connect to the core(s); with credentials, as the backend identity, and (a peer) listening nowhere."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(settings.zenoh_mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("connect/endpoints", json.dumps(settings.zenoh_endpoints))
    if settings.zenoh_credentials is not None:
        if settings.zenoh_mode == "peer":
            cfg.insert_json5("listen/endpoints", "[]")
        zenoh_access.authenticate(cfg, settings.zenoh_credentials)
    return cfg


class LiveState:
    """The latest state message of one robot, written from Zenoh's callback thread.

    ``latest()`` returns (payload, count, age_s): the raw message, how many have arrived, and the time
    since the last one in s (inf before the first)."""

    def __init__(self) -> None:
        self._payload: bytes | None = None
        self._count = 0
        self._at = -math.inf
        # for the dashboard's streams (api.routes.robots.live): the latest message as an SSE event, encoded
        # once for every browser showing it, and each session's planned duration
        self.event: tuple[int, str] | None = None
        self.durations: dict[str, float | None] = {}

    def receive(self, sample: zenoh.Sample) -> None:
        self._payload = sample.payload.to_bytes()
        self._at = time.monotonic()
        self._count += 1

    def latest(self) -> tuple[bytes | None, int, float]:
        return self._payload, self._count, time.monotonic() - self._at


class CoreLink:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self._z: zenoh.Session | None = None
        self._alive_sub: zenoh.Subscriber | None = None
        self._lost_handlers: list[Callable[[str], None]] = []
        self._live: dict[str, tuple[LiveState, zenoh.Subscriber]] = {}
        self._live_lock = threading.Lock()
        self._closed = threading.Event()

    def open(self) -> None:
        """Open the Zenoh session; when that fails (client mode before the router is up), keep retrying
        every OPEN_RETRY_S on a background thread: the API serves the database meanwhile."""
        if not self._try_open(first=True):
            threading.Thread(target=self._retry_open, name="genu-zenoh-open", daemon=True).start()

    def _try_open(self, first: bool = False) -> bool:
        try:
            z = zenoh.open(zenoh_config(self.settings))
        except Exception as exc:  # zenoh raises its own error types
            if first:
                log.warning("cannot open the Zenoh session (%s): retrying every %.0f s", exc, OPEN_RETRY_S)
            return False
        with self._live_lock:
            if self._closed.is_set():
                z.close()
                return True
            self._z = z
        # a core's token vanishes when its process ends (the link drops at once: 20 ms after a SIGKILL on
        # loopback) or, if its host or the network goes silent, when the Zenoh lease runs out. With history:
        # a client is told of a token declared before it subscribed only so, and then of its end too.
        self._alive_sub = z.liveliness().declare_subscriber(ALIVE_KEYS, self._on_alive, history=True)
        for robot in self.settings.robot_ids:  # so the first page load already has a state to show
            self.live(robot)
        return True

    def on_core_lost(self, handler: Callable[[str], None]) -> None:
        """Call ``handler(robot)`` (on a Zenoh thread: it must not block) when a core's liveliness token vanishes."""
        self._lost_handlers.append(handler)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            robot = str(sample.key_expr).split("/")[1]
            log.warning("the core of robot %r is gone (its liveliness token vanished)", robot)
            for handler in self._lost_handlers:
                handler(robot)

    def _retry_open(self) -> None:
        while not self._closed.wait(OPEN_RETRY_S):
            if self._try_open():
                log.warning("Zenoh session open")
                return

    def close(self) -> None:
        self._closed.set()
        with self._live_lock:
            for _, sub in self._live.values():
                sub.undeclare()
            self._live.clear()
            if self._alive_sub is not None:
                self._alive_sub.undeclare()
                self._alive_sub = None
        if self._z is not None:
            self._z.close()
            self._z = None

    def live(self, robot: str) -> LiveState:
        """The robot's live state, subscribing on first use (raises CoreUnreachable without a session)."""
        if self._z is None:
            raise CoreUnreachable(robot, " (no Zenoh session)")
        with self._live_lock:
            if robot not in self._live:
                state = LiveState()
                sub = self._z.declare_subscriber(wire.keys(robot)["state"], state.receive)
                self._live[robot] = (state, sub)
            return self._live[robot][0]

    def _get(self, robot: str, selector: str, payload: bytes | None, timeout: float) -> dict:
        if self._z is None:
            raise CoreUnreachable(robot, " (no Zenoh session)")
        replies = self._z.get(selector, payload=payload, timeout=timeout)
        for r in replies:
            if r.ok is not None:
                return wire.decode(r.ok.payload.to_bytes())
        raise CoreUnreachable(robot)

    def command(self, robot: str, verb: str, payload: dict | None = None, timeout: float = COMMAND_TIMEOUT_S) -> dict:
        """Send ``verb`` (one of wire.COMMANDS) and return the core's reply ``{"v", "ok", "reason", "state", ...}``."""
        if verb not in wire.COMMANDS:
            raise ValueError(f"unknown command {verb!r}")
        body = None if payload is None else wire.encode({"v": wire.SCHEMA_VERSION, **payload})
        return self._get(robot, f"{wire.keys(robot)['cmd']}/{verb}", body, timeout)

    async def command_async(
        self, robot: str, verb: str, payload: dict | None = None, timeout: float = COMMAND_TIMEOUT_S
    ) -> dict:
        """``command`` without a thread: the query goes out on Zenoh's real-time priority, express (not batched
        behind the state stream), and its reply, delivered by Zenoh's own callback thread, resolves a future of
        the running event loop. Nothing of the API's thread pools is used, so a saturated pool cannot delay it."""
        if verb not in wire.COMMANDS:
            raise ValueError(f"unknown command {verb!r}")
        z = self._z
        if z is None:
            raise CoreUnreachable(robot, " (no Zenoh session)")
        loop = asyncio.get_running_loop()
        answer: asyncio.Future[bytes | None] = loop.create_future()

        def settle(value: bytes | None) -> None:
            if not answer.done():
                answer.set_result(value)

        def from_zenoh(value: bytes | None) -> None:
            try:
                loop.call_soon_threadsafe(settle, value)
            except RuntimeError:  # the loop has closed (the API is shutting down): nobody waits any more
                pass

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                from_zenoh(reply.ok.payload.to_bytes())

        def on_end() -> None:  # every reply in, or the timeout: a query nobody answered settles with None
            from_zenoh(None)

        body = None if payload is None else wire.encode({"v": wire.SCHEMA_VERSION, **payload})
        z.get(
            f"{wire.keys(robot)['cmd']}/{verb}",
            zenoh.handlers.Callback(on_reply, on_end),
            payload=body,
            timeout=timeout,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        raw = await answer
        if raw is None:
            raise CoreUnreachable(robot)
        return wire.decode(raw)

    def fetch_log_page(self, robot: str, session_key: str, start: int, timeout: float = LOG_TIMEOUT_S) -> dict:
        """One page of the session log from tick ``start``: ``{ok, columns, rows, start, next, complete, meta}``."""
        return self._get(robot, f"{wire.keys(robot)['log']}/{session_key}?from={int(start)}", None, timeout)

    def core_status(self) -> str:
        """ "up" when the default robot's core answers ``status`` within STATUS_TIMEOUT_S, else "down"."""
        try:
            self.command(self.settings.robot, "status", timeout=STATUS_TIMEOUT_S)
        except (CoreUnreachable, wire.WireError):
            return "down"
        return "up"
