"""web.scene and web.viewer: the drawing geometry against the IK, the limb colours, a scene that does not
grow, the live feed over a real Zenoh publisher on loopback, ``serve``, and one real browser (Chromium)."""

from __future__ import annotations

import gc
import math
import socket
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import zenoh
from numpy.testing import assert_allclose
from viser.transforms import SO3

from controlcore import kinematics as kin
from controlcore import wire
from controlcore.dynamics import rotation
from controlcore.service import zenoh_config
from tests.test_service import free_port
from tests.web.conftest import CHROMIUM_ARGS
from web import scene
from web.viewer import DRAW_PERIOD_S, WRENCH_SCALE_M_PER_N, Viewer, serve

ROBOT = "viewbot"
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
POSES = {
    "T1 start": kin.LAB_START_POSE,
    "T1 end": (0.0166, 0.7076, 0.150447, 0.316777),
    "T2": (0.0488, 0.7291, 0.0726, -0.024),
}


def message(y, seq: int = 0, *, y_ref="same", wrench=(10.0, 0.0, 30.0, 0.0, 0.0, 0.0), progress=0.42) -> dict:
    """A state message of the core at pose y, as the wire carries it (encoded, then decoded)."""
    ind = kin.evaluate_pose(y)
    msg = wire.state_message(
        t_s=seq * 0.01,
        seq=seq,
        robot=ROBOT,
        session="S-042",
        state="running",
        progress=progress,
        phase=1.0,
        y_ref=y if y_ref == "same" else y_ref,
        y=y,
        q_ref=ind.q,
        q=ind.q,
        omega_deg=ind.omega_deg,
        omega_min_deg=ind.omega_min_deg,
        pair=ind.pair,
        det_jd=ind.det_jd,
        evader_active=False,
        sing_pin=False,
        wrench=wrench,
        f_eva=[0.0] * 4,
        f_adm=[0.0] * 4,
        tau=[0.0] * 4,
        period_ms=10.0,
        jitter_ms=0.05,
        overruns=0,
        fault=None,
    )
    return wire.decode(wire.encode(msg))


def sweep(n: int) -> list[tuple[float, ...]]:
    """n poses from the T1 start spinning psi by 0.1 rad: Omega_min changes at every one."""
    y0 = np.array(kin.LAB_START_POSE)
    return [tuple(y0 + (0.0, 0.0, 0.0, 0.1 * k / n)) for k in range(n)]


@pytest.fixture
def viewer():
    v = Viewer("127.0.0.1", 0, robot=ROBOT)
    yield v
    v.close()


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout_s} s")
        time.sleep(0.01)


# ------------------------------------------------------------------------------- pure geometry


@pytest.mark.parametrize("name", POSES)
def test_drawing_joints_limbs_and_platform_pose(name):
    y = POSES[name]
    d = scene.robot_drawing(y)
    assert_allclose(np.linalg.norm(d.limbs[:, 1] - d.limbs[:, 0], axis=-1), kin.inverse_kinematics(y), atol=1e-12)
    assert_allclose(d.base, kin.PAPER_GEOMETRY.base_points, atol=0)
    assert_allclose(d.position, [y[0], 0.0, y[1]], atol=0)
    rot = SO3(d.wxyz).as_matrix()
    assert_allclose(rot, rotation(y[2], y[3]), atol=1e-12)
    local = np.hstack((kin.PAPER_GEOMETRY.platform_points, np.zeros((3, 1))))
    assert_allclose(d.platform[:3], d.position + local @ rot.T, atol=1e-12)
    # a unit cylinder along local +z, placed by segment_transforms, spans each limb exactly
    centre, wxyz, length = scene.segment_transforms(d.limbs)
    axis = np.stack([SO3(q).as_matrix()[:, 2] for q in wxyz])
    assert_allclose(centre - axis * length[:, None] / 2, d.base, atol=1e-12)
    assert_allclose(centre + axis * length[:, None] / 2, d.platform, atol=1e-12)


def test_segment_transforms_degenerate_directions():
    segs = np.array([[[0, 0, 0], [0, 0, 2]], [[0, 0, 1], [0, 0, 0]], [[1, 1, 1], [1, 1, 1]]], dtype=float)
    centre, wxyz, length = scene.segment_transforms(segs)
    assert_allclose(length, [2.0, 1.0, 0.0])
    assert_allclose(wxyz, [[1, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0]], atol=1e-12)
    assert_allclose(SO3(wxyz[1]).as_matrix()[:, 2], [0, 0, -1], atol=1e-12)
    assert_allclose(centre, [[0, 0, 1], [0, 0, 0.5], [1, 1, 1]])


def test_robot_drawing_refuses_a_non_pose():
    with pytest.raises(ValueError, match="4 finite numbers"):
        scene.robot_drawing((0.0, math.nan, 0.0, 0.0))


def test_cylinder_mesh_is_closed_and_faces_outwards():
    v, f = scene.cylinder_mesh(12)
    # the caps have their own rim vertices (sharp shading): join vertices by position to check for holes
    _, same = np.unique(np.round(v, 12), axis=0, return_inverse=True)
    g = same.ravel()[f]
    edges = np.sort(np.concatenate((g[:, [0, 1]], g[:, [1, 2]], g[:, [2, 0]])), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # every edge between exactly two faces: closed
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    normal = np.cross(b - a, c - a)
    assert np.all(np.einsum("ij,ij->i", normal, (a + b + c) / 3) > 0)  # convex about the origin
    assert np.abs(v[:, :2]).max() == pytest.approx(1.0) and np.abs(v[:, 2]).max() == 0.5


@pytest.mark.parametrize("subdivisions", [0, 1, 2])
def test_icosphere_mesh_is_a_closed_unit_sphere_facing_outwards(subdivisions):
    v, f = scene.icosphere_mesh(subdivisions)
    assert f.shape == (20 * 4**subdivisions, 3) and len(v) == 10 * 4**subdivisions + 2  # Euler: V - E + F = 2
    edges = np.sort(np.concatenate((f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]])), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    assert np.all(np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3) > 0)
    assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)


# ------------------------------------------------------------------------------- limb colours


@pytest.mark.parametrize(
    ("omega", "det", "expected"),
    [
        (10.0, 0.05, 0.0),  # both indices at twice their threshold or more: green
        (4.0, 0.03, 0.0),
        (3.0, 0.05, 0.5),  # Omega_min half-way between 2 and 4 deg: amber
        (3.5, 0.05, 0.25),
        (2.0, 0.05, 1.0),  # at Omega_lim: red
        (0.5, 0.05, 1.0),
        (10.0, 0.0225, 0.5),  # |det J_D| half-way between 0.015 and 0.03
        (10.0, -0.0225, 0.5),  # the sign of det J_D does not matter
        (3.0, 0.015, 1.0),  # the worse index decides
        (None, 0.01, 1.0),  # one index unknown: the other decides
    ],
)
def test_limb_severity_known_values(omega, det, expected):
    s = scene.limb_severity(omega, det, (3, 4))
    assert_allclose(s, [0.0, 0.0, expected, expected], atol=1e-12)


def test_limb_colors_grade_green_amber_red():
    assert scene.limb_colors(10.0, 0.05, (3, 4)) == [scene.GREEN] * 4
    assert scene.limb_colors(3.0, 0.05, (1, 2)) == [scene.AMBER, scene.AMBER, scene.GREEN, scene.GREEN]
    assert scene.limb_colors(1.0, 0.05, (2, 4)) == [scene.GREEN, scene.RED, scene.GREEN, scene.RED]
    assert scene.limb_colors(None, None, (1, 1)) == [scene.GREY] * 4  # no indices on the wire
    assert scene.limb_colors(math.nan, math.nan, (1, 2)) == [scene.GREY] * 4
    mid = scene.severity_color(0.25)
    assert mid == tuple(round((g + a) / 2) for g, a in zip(scene.GREEN, scene.AMBER, strict=True))
    # the T1 end pose of the lab (Omega_min 0.136 deg, limbs 3-4; det 0.0136) is red on limbs 3 and 4
    e = kin.evaluate_pose(POSES["T1 end"])
    assert scene.limb_colors(e.omega_min_deg, e.det_jd, (e.pair[0] + 1, e.pair[1] + 1))[2:] == [scene.RED] * 2
    with pytest.raises(ValueError, match="limb numbers 1-4"):
        scene.limb_severity(1.0, 0.01, (0, 1))


# ------------------------------------------------------------------------------- the viewer, no network


def test_update_draws_pose_ghost_wrench_and_panel(viewer):
    y, y_ref = POSES["T1 start"], POSES["T2"]
    assert viewer.panel.content == f"**{ROBOT}**: waiting for `genu/{ROBOT}/state`"
    assert not viewer.measured.root.visible
    viewer.update(message(y, y_ref=None))
    assert viewer.measured.root.visible and not viewer.ghost.root.visible
    d = scene.robot_drawing(y)
    assert_allclose(viewer.measured.platform.position, d.position, atol=1e-12)
    assert_allclose(viewer.measured.platform.wxyz, d.wxyz, atol=1e-12)
    assert_allclose(viewer.measured.limbs.batched_positions, d.limbs.mean(axis=1), atol=1e-6)  # float32 on the wire
    assert_allclose(viewer.measured.limbs.batched_scales[:, 2], kin.inverse_kinematics(y), atol=1e-6)
    e = kin.evaluate_pose(y)
    assert [tuple(c) for c in viewer.measured.limbs.batched_colors] == scene.limb_colors(
        e.omega_min_deg, e.det_jd, (3, 4)
    )
    # the wrench is in {M}: the arrow is drawn in the platform frame, 5 mm per N
    assert viewer.wrench.visible
    assert_allclose(viewer.wrench.points[0, 1], WRENCH_SCALE_M_PER_N * np.array([10.0, 0.0, 30.0]), atol=1e-6)
    text = viewer.panel.content
    for part in ("running", "S-042", f"{e.omega_min_deg:.2f}°", "limbs 3–4", f"{e.det_jd:.4f}", "42 %"):
        assert part in text

    viewer.update(message(y, y_ref=y_ref, wrench=(0.3, 0.0, 0.2, 0.0, 0.0, 0.0)))
    assert viewer.ghost.root.visible
    assert_allclose(viewer.ghost.platform.position, [y_ref[0], 0.0, y_ref[1]], atol=1e-12)
    assert not viewer.wrench.visible  # below 1 N
    viewer.update(message(y, y_ref=None))
    assert not viewer.ghost.root.visible


def test_update_hides_a_lost_pose_and_refuses_malformed_messages(viewer):
    viewer.update(message(POSES["T2"]))
    lost = message(POSES["T2"])
    lost["y"] = [None, 0.7, 0.0, 0.0]  # a NaN coordinate travels as null
    lost["omega_min_deg"] = lost["det_jd"] = None
    viewer.update(lost)
    assert not viewer.measured.root.visible and "Ω_min | — " in viewer.panel.content
    bad = message(POSES["T2"])
    bad["y"] = [0.0, 0.7, 0.0]
    with pytest.raises(ValueError, match="'y' must be 4 numbers"):
        viewer.update(bad)
    assert viewer.applied == 2


def test_updates_change_properties_only(viewer):
    msgs = [message(y, k) for k, y in enumerate(sweep(100))]  # every update changes every drawn property
    for m in msgs:
        viewer.update(m)
    nodes = sorted(viewer.server.scene._handle_from_node_name)
    buffer = viewer.server._websock_server._broadcast_buffer
    buffered = len(buffer.message_from_id)
    t0 = time.perf_counter()
    for k in range(1000):
        viewer.update(msgs[k % len(msgs)])
    elapsed = time.perf_counter() - t0
    assert sorted(viewer.server.scene._handle_from_node_name) == nodes
    assert len(buffer.message_from_id) == buffered  # one message per node and property, replaced in place
    assert viewer.applied == 1100
    assert elapsed / 1000 < DRAW_PERIOD_S / 3, f"{elapsed / 1000 * 1e3:.2f} ms per update"


def test_memory_stays_flat_with_clients_reading_and_stalled(viewer):
    """2,000 updates with two websocket clients on the view: one reads all it is sent, one never reads (a
    frozen tab).  One hour of the view is 108,000 updates with a real browser: bench/bench_viewer_memory.py.

    The updates are paced (1 ms apart) and counted after a pause: viser's event loop wakes once per
    update through ``call_soon_threadsafe``, and an unpaced loop starves it, which piles up handles
    for a while (a sawtooth, not a leak) and would hide or fake one."""
    import viser
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    url, protocol = f"ws://127.0.0.1:{viewer.port}", [f"viser-v{viser.__version__}"]
    reader = connect(url, subprotocols=protocol, max_size=None)
    # it never reads, so its close handshake cannot complete: do not wait the default 10 s for it
    stalled = connect(url, subprotocols=protocol, max_size=None, close_timeout=0.5)
    received = []

    def read() -> None:
        try:
            while True:
                received.append(len(reader.recv()))
        except ConnectionClosed:
            pass

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    try:
        server = viewer.server._websock_server
        # websocket-level clients: viser's get_clients() waits for a browser's first camera message
        wait_for(lambda: len(server._client_state_from_id) == 2, 10.0, "two clients not connected")
        msgs = [message(y, k) for k, y in enumerate(sweep(100))]

        def run(n: int) -> int:
            for k in range(n):
                viewer.update(msgs[k % len(msgs)])
                time.sleep(0.001)
            time.sleep(0.5)
            gc.collect()
            return len(gc.get_objects())

        before = run(500)
        broadcast = len(server._broadcast_buffer.message_from_id)
        got = len(received)
        after = run(2000)
        print(f"{after - before:+d} Python objects, {len(received) - got} windows received")
        # a leak of one object per update would be 2,000; the suite's other threads may add a few hundred
        assert after - before < 500, f"{after - before} more Python objects after 2,000 updates"
        assert len(server._broadcast_buffer.message_from_id) == broadcast
        for state in server._client_state_from_id.values():
            assert len(state.message_buffer.message_from_id) <= broadcast
        assert len(received) - got >= 100, "the reading client was not kept up to date"
    finally:
        reader.close()
        stalled.close()
        thread.join(timeout=5.0)


# ------------------------------------------------------------------------------- live feed and serve


def test_live_feed_over_zenoh_is_throttled_and_shows_the_last_message(viewer):
    port = free_port()
    publisher_session = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    try:
        pub = publisher_session.declare_publisher(
            wire.keys(ROBOT)["state"],
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
            express=True,
        )
        viewer.connect(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        poses = sweep(200)
        payloads = [wire.encode(message(y, k)) for k, y in enumerate(poses)]
        wait_for(lambda: pub.put(payloads[0]) or viewer.received > 0, 5.0, "the viewer received nothing")
        start, rates = time.monotonic(), []
        for k, payload in enumerate(payloads):  # 100 Hz on absolute deadlines, like the core
            time.sleep(max(0.0, start + 0.01 * k - time.monotonic()))
            pub.put(payload)
            if k >= 150 and k % 10 == 0:
                rates.append(viewer.update_rate_hz)
        last = message(poses[-1], len(poses) - 1)
        wait_for(lambda: (viewer.last_applied or {}).get("seq") == last["seq"], 1.0, "the last message not drawn")
    finally:
        publisher_session.close()
    print(f"update rate {min(rates):.1f}-{max(rates):.1f} Hz, {viewer.received} received, {viewer.applied} drawn")
    assert min(rates) >= 20.0 and max(rates) <= 1.0 / DRAW_PERIOD_S + 2.0
    assert viewer.received >= 190 and viewer.applied <= viewer.received / 2
    assert viewer.rejected == viewer.invalid == 0
    assert viewer.last_applied["omega_min_deg"] == last["omega_min_deg"]
    assert f"{last['omega_min_deg']:.2f}°" in viewer.panel.content
    # the publisher is gone: after STALE_S the panel says so, and keeps the last values
    wait_for(lambda: "no state for more than 1 s" in viewer.panel.content, 2.0, "the stale stream not shown")
    assert f"{last['omega_min_deg']:.2f}°" in viewer.panel.content


def test_serve_prints_the_url_serves_the_page_and_stops(capsys):
    stop, result = threading.Event(), []
    cfg = zenoh_config(listen=[f"tcp/127.0.0.1:{free_port()}"])
    thread = threading.Thread(target=lambda: result.append(serve(ROBOT, "127.0.0.1", 0, cfg, stop)))
    thread.start()
    try:
        lines: list[str] = []
        wait_for(
            lambda: lines.extend(capsys.readouterr().out.splitlines()) or any("genu viewer:" in s for s in lines),
            10.0,
            "no ready line",
        )
        (line,) = [s for s in lines if s.startswith("genu viewer:")]
        url, robot = line.removeprefix("genu viewer: ").split(" robot ")
        assert robot == ROBOT and url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url + "/", timeout=5) as page:
            assert page.status == 200 and b"<html" in page.read().lower()
    finally:
        stop.set()
        thread.join(timeout=10)
    assert result == [0]
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        assert serve(ROBOT, "127.0.0.1", busy, cfg) == 2
    err = capsys.readouterr().err
    assert err == f"genu viewer: port {busy} on 127.0.0.1 is in use (by another viewer or program).\n"
    assert serve("bad/id", "127.0.0.1", 0, cfg) == 2
    assert "genu viewer: robot id 'bad/id'" in capsys.readouterr().err
    no_router = zenoh_config(mode="client", connect=[f"tcp/127.0.0.1:{free_port()}"])
    assert serve(ROBOT, "127.0.0.1", 0, no_router) == 2
    err = capsys.readouterr().err
    assert err.startswith("genu viewer: cannot open the Zenoh session: Unable to connect") and err.endswith(".\n")


# ------------------------------------------------------------------------------- a real browser


def test_browser_shows_the_robot(viewer, chromium):
    from playwright import sync_api

    y = POSES["T1 start"]
    viewer.update(message(y, y_ref=(y[0] + 0.02, y[1] + 0.04, y[2] - 0.06, y[3] + 0.2)))
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"http://127.0.0.1:{viewer.port}/")
            # generous timeouts: a software renderer on a busy machine; an idle one takes a few seconds
            page.wait_for_function(
                "() => [...document.querySelectorAll('canvas')].some((c) => c.width > 0 && c.height > 0)",
                timeout=60_000,
            )
            wait_for(lambda: len(viewer.server.get_clients()) >= 1, 30.0, "no viser client connected")
            (client,) = viewer.server.get_clients().values()
            # the client reports its camera; it takes the side view set by the server
            start = viewer.server.initial_camera
            wait_for(lambda: np.allclose(client.camera.position, start.position, atol=1e-6), 30.0, "camera not set")
            assert_allclose(client.camera.look_at, start.look_at, atol=1e-6)
            robot = {"/base/plate", "/robot/limbs", "/robot/platform/plate", "/robot/platform/force", "/ghost/limbs"}
            leg = {"/robot/platform/foot", "/robot/platform/shank"}  # the patient's, on the platform
            assert robot | leg <= set(viewer.server.scene._handle_from_node_name)
            readout = page.get_by_text("limbs 3–4")
            readout.wait_for(state="attached", timeout=30_000)
            assert not readout.is_visible()  # folded: the robot is not covered; one click opens it
            page.get_by_text("Readout").click()
            readout.wait_for(timeout=30_000)
            # viser's "software WebGL" notice (no GPU here) is dismissed by the viewer
            page.get_by_text("Software WebGL rendering detected").wait_for(state="hidden", timeout=15_000)
            page.wait_for_timeout(500)
            shot = ARTIFACTS / "viewer.png"
            page.screenshot(path=str(shot), timeout=60_000)
        finally:
            browser.close()
    import matplotlib.image

    rgb = (matplotlib.image.imread(shot)[..., :3] * 255).astype(int)
    greenish = (rgb[..., 1] > rgb[..., 0] + 30) & (rgb[..., 1] > rgb[..., 2] + 30)
    assert greenish.sum() > 1500, "the green limbs are not on the screenshot"


def test_the_patients_foot_rests_on_the_platform_under_the_shank():
    foot, shank, (r, _, length) = scene.leg_drawing()
    assert foot[2] - scene.FOOT_SIZE_M[2] / 2 == pytest.approx(0.0)  # the sole on the platform's plane
    assert shank[2] - length / 2 == pytest.approx(scene.ANKLE_HEIGHT_M)  # the shank starts at the ankle
    assert scene.ANKLE_HEIGHT_M > scene.FOOT_SIZE_M[2] / 2  # ... above the foot's middle
    assert 0.3 < length < 0.5 and 0.03 < r < 0.06  # an adult's shank, metres
