"""The live 3D view of one robot: a viser scene fed, read-only, by the core's state stream.

``genu/<robot>/state`` arrives at the core's tick rate (100 Hz).  A Zenoh callback decodes each message
and keeps only the latest; a drawing thread applies that latest one at most every ``DRAW_PERIOD_S``
(30 Hz), so a browser never receives more than it can paint and a slow client never slows the feed.
``Viewer.update`` only changes properties of scene nodes made once at start: the scene and viser's
message buffer (which keeps one message per node and property) stay the same size however long a
session runs.

What is drawn, in {F} (m, +z up; geometry from ``web.scene``):

* the fixed platform (triangle A0 B0 C0, joints A0 B0 C0 D0 numbered by limb) and the mobile one
  (triangle A1 B1 C1, its frame at Om), the four limbs as cylinders coloured by ``web.scene.limb_colors``;
* the reference pose y_ref as a translucent ghost, hidden while the message's y_ref is null;
* the measured force at Om as an arrow, ``WRENCH_SCALE_M_PER_N`` m per N (the wire's wrench is in the
  platform frame {M}, which is why the arrow is a child of the platform frame), hidden below
  ``WRENCH_MIN_N``;
* a panel with state, session, progress, Omega_min and its pair, det J_D, the evader flag and the view's
  measured update rate, and a warning when no state has arrived for ``STALE_S``.

The view never commands the core (it declares no publisher and sends no query).
"""

from __future__ import annotations

import collections
import math
import signal
import sys
import threading
import time

import numpy as np
import viser
import zenoh
from viser._messages import RemoveNotificationMessage

from controlcore import wire
from controlcore.kinematics import PAPER_GEOMETRY, Geometry
from web.scene import (
    FOOT_SIZE_M,
    GREY,
    cylinder_mesh,
    icosphere_mesh,
    leg_drawing,
    limb_colors,
    robot_drawing,
    segment_transforms,
)

__all__ = ["DRAW_PERIOD_S", "WRENCH_MIN_N", "WRENCH_SCALE_M_PER_N", "Viewer", "panel_markdown", "serve"]

DRAW_PERIOD_S = 1.0 / 30.0  # shortest interval between two applied messages [s]
RATE_WINDOW_S = 1.0  # the measured update rate counts the updates of this last window [s]
RATE_SAMPLES = 64  # ... at most this many (2 s at 30 Hz): bounded memory whatever the update rate
STALE_S = 1.0  # the panel says the stream is stale after this long without a message [s]
WRENCH_SCALE_M_PER_N = 0.005  # arrow length per newton of force: 50 N draws 0.25 m [m/N]
WRENCH_MIN_N = 1.0  # below this force the arrow is hidden (sensor noise and bias are ~0.1-2 N) [N]
GHOST_OPACITY = 0.25
LIMB_RADII_M = (0.012, 0.012, 0.012, 0.02)  # UPS limbs 1-3, the central RPU limb 4
JOINT_RADIUS_M = 0.02

_PLATE_BASE = (110, 110, 120)
_PLATE_MOBILE = (70, 130, 200)
_GHOST = (70, 110, 255)
_FORCE = (200, 60, 200)
_JOINT = (60, 60, 60)
_SKIN = (224, 172, 140)
SOFTWARE_GL_NOTICE = "webgl-software-rendering"
"""The id of viser's notice that the browser renders in software: dismissed, it covered the robot."""
NOTICE_DISMISS_S = (1.0, 3.0, 8.0)  # after a client connects: the notice comes once its page has mounted


def _pose_or_none(msg: dict, key: str) -> np.ndarray | None:
    """A 4-number field of the message; None when it is null or not all finite (NaN travels as null)."""
    value = msg.get(key)
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != 4:
        raise ValueError(f"state message field {key!r} must be 4 numbers or null")
    if any(v is None for v in value):
        return None
    pose = np.array(value, dtype=float)
    return pose if np.all(np.isfinite(pose)) else None


def _fmt(value: float | None, spec: str, unit: str = "") -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:{spec}}{unit}"


def panel_markdown(msg: dict | None, robot: str, rate_hz: float = 0.0, stale: bool = False) -> str:
    """The panel's text for one state message (None: nothing received yet).

    ``rate_hz``: the view's measured update rate [Hz]; ``stale``: no message for ``STALE_S`` or more.
    """
    if msg is None:
        return f"**{robot}**: waiting for `genu/{robot}/state`"
    pair = msg.get("pair") or ["?", "?"]
    progress = msg.get("progress")
    lines = [
        f"**{robot}** · state **{msg.get('state', '?')}** · session `{msg.get('session') or '—'}`",
        "",
        "| index | value |",
        "|---|---|",
        f"| Ω_min | {_fmt(msg.get('omega_min_deg'), '.2f', '°')} (limbs {pair[0]}–{pair[1]}) |",
        f"| det J_D | {_fmt(msg.get('det_jd'), '.4f')} |",
        f"| progress | {_fmt(None if progress is None else 100.0 * progress, '.0f', ' %')} |",
        f"| evader | {'**active**' if msg.get('evader_active') else 'idle'} |",
        f"| view | {rate_hz:.0f} Hz |",
    ]
    if stale:
        lines += ["", f"**no state for more than {STALE_S:.0f} s**: the core may be down"]
    return "\n".join(lines)


def _add_joints(scene: viser.SceneApi, name: str, points: np.ndarray) -> None:
    """Spheres at ``points`` (N, 3) as one batched mesh: one draw call for all of them, where a software
    renderer spent about a quarter of a frame on seven separate spheres."""
    vertices, faces = icosphere_mesh()
    scene.add_batched_meshes_simple(
        name,
        vertices,
        faces,
        batched_wxyzs=np.tile((1.0, 0.0, 0.0, 0.0), (len(points), 1)),
        batched_positions=points,
        batched_scales=np.full(len(points), JOINT_RADIUS_M),
        batched_colors=_JOINT,
        lod="off",
    )


class _RobotNodes:
    """One drawing of the robot (the measured one or the ghost): the four limbs as one batched mesh of
    cylinders (one scene node, so a pose costs a handful of property writes) and the platform frame."""

    def __init__(self, scene: viser.SceneApi, root: str, geom: Geometry, opacity: float | None) -> None:
        local = np.zeros((3, 3))
        local[:, :2] = geom.platform_points
        ghost = opacity is not None
        self._radii = np.array(LIMB_RADII_M)
        vertices, faces = cylinder_mesh()
        self.root = scene.add_frame(root, show_axes=False)
        self.limbs = scene.add_batched_meshes_simple(
            f"{root}/limbs",
            vertices,
            faces,
            batched_wxyzs=np.tile((1.0, 0.0, 0.0, 0.0), (4, 1)),
            batched_positions=np.zeros((4, 3)),
            batched_scales=np.ones((4, 3)),
            batched_colors=np.array([_GHOST if ghost else GREY] * 4),
            lod="off",
            opacity=opacity,
        )
        self.platform = scene.add_frame(f"{root}/platform", show_axes=not ghost, axes_length=0.1, axes_radius=0.005)
        scene.add_mesh_simple(
            f"{root}/platform/plate",
            vertices=local,
            faces=np.array([[0, 1, 2]]),
            color=_GHOST if ghost else _PLATE_MOBILE,
            opacity=opacity,  # the measured plate opaque: a transparent mesh is sorted and blended each frame
            side="double",
        )
        if not ghost:
            _add_joints(scene, f"{root}/platform/joints", local)

    def place(self, y: np.ndarray, geom: Geometry) -> None:
        drawing = robot_drawing(y, geom)
        centres, wxyzs, lengths = segment_transforms(drawing.limbs)
        self.limbs.batched_positions = centres.astype(np.float32)  # the batched mesh's message is float32
        self.limbs.batched_wxyzs = wxyzs.astype(np.float32)
        self.limbs.batched_scales = np.stack((self._radii, self._radii, lengths), axis=-1)
        self.platform.position = drawing.position
        self.platform.wxyz = drawing.wxyz


class Viewer:
    """A viser server showing one robot; ``update`` applies one state message, ``connect`` feeds it live.

    ``host``, ``port``: where the page is served (port 0: any free port, see ``port``); ``robot``: the id
    whose ``genu/<robot>/state`` ``connect`` subscribes to, also the panel's title.  Counters:
    ``received`` messages decoded from the stream, ``rejected`` payloads that were not state messages,
    ``invalid`` decoded messages ``update`` refused, ``applied`` updates drawn; ``update_rate_hz`` is
    the measured drawing rate.
    """

    def __init__(
        self, host: str = "127.0.0.1", port: int = 8080, *, robot: str = "genu1", geom: Geometry = PAPER_GEOMETRY
    ) -> None:
        self.robot = robot
        self.geom = geom
        self.received = 0
        self.rejected = 0
        self.invalid = 0
        self.applied = 0
        self.last_applied: dict | None = None
        self._applied_at: collections.deque[float] = collections.deque(maxlen=RATE_SAMPLES)
        self._lock = threading.Lock()
        self._latest: dict | None = None
        self._latest_at = 0.0
        self._fresh = threading.Event()
        self._stop = threading.Event()
        self._stale = False
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None

        self.server = viser.ViserServer(host=host, port=port, label=f"genu · {robot}", verbose=False)
        # no share button: sharing opens a tunnel through viser's public relay, off-site
        self.server.gui.configure_theme(show_logo=False, show_share_button=False)
        self.server.gui.main_panel.dock_right()
        self.server.on_client_connect(self._dismiss_notices)
        # from the side: the camera on -y faces the tibiofemoral plane xz, turned 15 deg so the central limb 4
        # is not hidden behind limb 3, and 25 deg above the mid-height of the robot so the platform shows
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = (-0.5, -1.9, 1.25), (0.0, 0.0, 0.36), (0.0, 0.0, 1.0)
        cam.fov = math.radians(45.0)
        self._build_scene()
        # folded: the robot fills the view, embedded in the live page (which shows the same numbers) as on
        # its own; a click on the folder opens the readout
        with self.server.gui.add_folder("Readout", expand_by_default=False):
            self.panel = self.server.gui.add_markdown(panel_markdown(None, robot))

    def _dismiss_notices(self, client: viser.ClientHandle) -> None:
        """Hide viser's software-rendering notice on ``client`` (the live page reports its frame rate)."""

        def dismiss() -> None:
            for delay in NOTICE_DISMISS_S:
                if self._stop.wait(delay):
                    return
                try:
                    client._websock_connection.queue_message(RemoveNotificationMessage(SOFTWARE_GL_NOTICE))
                except Exception:  # the client has gone
                    return

        threading.Thread(target=dismiss, name="genu-viewer-notice", daemon=True).start()

    @property
    def port(self) -> int:
        """The TCP port the page is served on."""
        return self.server.get_port()

    def _build_scene(self) -> None:
        scene, geom = self.server.scene, self.geom
        base = geom.base_points
        # viser's default image-based lighting prefilters an HDR map in the browser: tens of seconds on a
        # software renderer (a clinic PC without a GPU, a VM), so plain lights instead. Its default lights go
        # too: their key light casts shadows through three cascades, three extra passes a frame that made a
        # software-rendered frame about 3 times dearer. No light here casts shadows, so nothing does.
        scene.configure_environment_map(None)
        scene.configure_default_lights(enabled=False)
        scene.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255), ground_color=(90, 90, 100))
        scene.add_light_directional("/lights/key", intensity=2.0, position=(-1.0, -2.0, 3.0))
        scene.add_grid("/floor", width=1.4, height=1.4, cell_size=0.1, section_size=0.5, position=(0.0, 0.0, -0.004))
        scene.add_mesh_simple(
            "/base/plate", vertices=base[:3], faces=np.array([[0, 1, 2]]), color=_PLATE_BASE, side="double"
        )
        _add_joints(scene, "/base/joints", base)
        for i, p in enumerate(base):
            # limb numbers at the fixed joints: they never move, and the panel names the pair by them
            scene.add_label(f"/base/number_{i + 1}", str(i + 1), anchor="bottom-left", position=p + (0.02, 0.0, 0.02))
        self.ghost = _RobotNodes(scene, "/ghost", geom, GHOST_OPACITY)
        self.ghost.root.visible = False
        self.measured = _RobotNodes(scene, "/robot", geom, None)
        self.measured.root.visible = False
        # the patient's foot on the mobile platform and the shank above it move with the platform
        foot, shank, shank_scale = leg_drawing()
        scene.add_box("/robot/platform/foot", dimensions=FOOT_SIZE_M, color=_SKIN, position=foot)
        v, f = cylinder_mesh()
        scene.add_mesh_simple("/robot/platform/shank", vertices=v * shank_scale, faces=f, color=_SKIN, position=shank)
        self.wrench = scene.add_arrows(
            "/robot/platform/force",
            points=np.zeros((1, 2, 3)),
            colors=_FORCE,
            shaft_radius=0.006,
            head_radius=0.016,
            head_length=0.04,
            visible=False,
        )

    # ------------------------------------------------------------------ drawing
    def update(self, msg: dict) -> None:
        """Apply one state message (``controlcore.wire.StateMessage``, decoded JSON) to the scene and the panel.

        Raises ValueError for a message whose y, y_ref or wrench have the wrong shape; the scene is
        then left as it was.
        """
        y = _pose_or_none(msg, "y")
        y_ref = _pose_or_none(msg, "y_ref")
        wrench = msg.get("wrench")
        if wrench is not None and (not isinstance(wrench, list) or len(wrench) != 6):
            raise ValueError("state message field 'wrench' must be 6 numbers (N, N·m) or null")
        force = None if wrench is None or None in wrench[:3] else np.array(wrench[:3], dtype=float)
        colors = np.array(limb_colors(msg.get("omega_min_deg"), msg.get("det_jd"), msg.get("pair") or []), np.uint8)
        now = time.monotonic()
        with self._lock, self.server.atomic():
            self.measured.root.visible = y is not None
            if y is not None:
                self.measured.place(y, self.geom)
                self.measured.limbs.batched_colors = colors
            self.ghost.root.visible = y_ref is not None
            if y_ref is not None:
                self.ghost.place(y_ref, self.geom)
            shown = force is not None and float(np.linalg.norm(force)) >= WRENCH_MIN_N
            self.wrench.visible = shown
            if force is not None and shown:
                self.wrench.points = np.array([[[0.0, 0.0, 0.0], WRENCH_SCALE_M_PER_N * force]])
            self.applied += 1
            self.last_applied = msg
            self._applied_at.append(now)
            self._stale = False
            self.panel.content = panel_markdown(msg, self.robot, self._rate(now))

    def _rate(self, now: float) -> float:
        times = self._applied_at
        while times and times[0] < now - RATE_WINDOW_S:
            times.popleft()
        return 0.0 if len(times) < 2 else (len(times) - 1) / (times[-1] - times[0])

    @property
    def update_rate_hz(self) -> float:
        """Updates applied per second over the last ``RATE_WINDOW_S`` or ``RATE_SAMPLES`` updates, whichever
        is shorter (0 when fewer than two) [Hz]."""
        with self._lock:
            return self._rate(time.monotonic())

    # ------------------------------------------------------------------ live feed
    def connect(self, zenoh_conf: zenoh.Config) -> None:
        """Open a Zenoh session, subscribe to ``genu/<robot>/state`` and start the drawing thread."""
        key = wire.keys(self.robot)["state"]
        self._session = zenoh.open(zenoh_conf)
        self._session.declare_subscriber(key, self._on_sample)
        self._thread = threading.Thread(target=self._draw_loop, name="genu-viewer-draw", daemon=True)
        self._thread.start()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes())
        except wire.WireError:
            self.rejected += 1
            return
        self._latest, self._latest_at = msg, time.monotonic()
        self.received += 1
        self._fresh.set()

    def _draw_loop(self) -> None:
        due = 0.0
        while not self._stop.is_set():
            if not self._fresh.wait(STALE_S / 4):
                self._mark_stale()
                continue
            if self._stop.wait(max(0.0, due - time.monotonic())):
                break
            started = time.monotonic()
            self._fresh.clear()
            msg = self._latest
            if msg is None:  # _fresh is set by a message (or by close, which set _stop first)
                continue
            try:
                self.update(msg)
            except (ValueError, TypeError):  # a malformed message must not end the view
                self.invalid += 1
            due = started + DRAW_PERIOD_S

    def _mark_stale(self) -> None:
        quiet = time.monotonic() - self._latest_at
        if self._latest is None or self._stale or quiet < STALE_S:
            return
        with self._lock:
            self._stale = True
            self.panel.content = panel_markdown(self.last_applied, self.robot, 0.0, stale=True)

    def close(self) -> None:
        """Stop the drawing thread, the Zenoh session and the web server (in that order: no write after stop)."""
        self._stop.set()
        self._fresh.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._session is not None:
            self._session.close()
            self._session = None
        self.server.stop()

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(robot: str, host: str, port: int, zenoh_conf: zenoh.Config, stop: threading.Event | None = None) -> int:
    """Serve the live view of ``robot`` on http://host:port until ``stop`` is set, Ctrl-C or SIGTERM.

    Prints ``genu viewer: http://HOST:PORT robot ROBOT`` once the page is served and the stream
    subscribed (port 0: any free one, and PORT is the one bound).  Returns 0 on a normal stop, 2 with
    one sentence on stderr when it cannot start, among others when ``port`` is taken.
    """
    try:
        wire.keys(robot)
    except wire.WireError as exc:
        sys.stderr.write(f"genu viewer: {exc}.\n")
        return 2
    stop = stop or threading.Event()
    viewer = Viewer(host, port, robot=robot)
    if port and viewer.port != port:
        # viser moves on to the next free port; the dashboard embeds the view at the configured one
        viewer.close()
        sys.stderr.write(f"genu viewer: port {port} on {host} is in use (by another viewer or program).\n")
        return 2
    try:
        viewer.connect(zenoh_conf)
    except zenoh.ZError as exc:
        viewer.close()
        reason = str(exc).split("  at ")[0].rstrip("!. ")  # zenoh appends its Rust source location
        sys.stderr.write(f"genu viewer: cannot open the Zenoh session: {reason}.\n")
        return 2
    # SIGTERM (a service manager's stop) ends the view like Ctrl-C. Both are installed after the Zenoh
    # session opened: its runtime takes SIGINT over, and Python's KeyboardInterrupt never comes.
    in_main = threading.current_thread() is threading.main_thread()
    previous = {}
    if in_main:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    print(f"genu viewer: http://{host}:{viewer.port} robot {robot}", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        viewer.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
    return 0
