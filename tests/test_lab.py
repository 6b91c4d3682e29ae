"""The lab driver set against simulated Motive and Net F/T peers on loopback, under the control core."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh

from controlcore.service import CoreService, ServiceConfig, zenoh_config
from drivers.lab import LabConfig, LabRobot
from drivers.natnet import Y_UP_TO_F, NatNetConfig
from drivers.netft import NetFTConfig
from tests.natnet_server import Body, SimNatNetServer, mocap_pose_from_platform
from tests.rdt_peer import RDTPeer
from tests.test_service import free_port

T2 = (0.0488, 0.7291, 0.0726, -0.024)
WRENCH = (1.5, -2.0, 10.0, 0.1, -0.2, 0.3)


@pytest.fixture
def lab():
    with SimNatNetServer(version=(4, 1)) as mocap:
        peer = RDTPeer(wrench=WRENCH).start()
        cfg = LabConfig(
            natnet=NatNetConfig(
                server_address="127.0.0.1",
                local_address="127.0.0.1",
                command_port=mocap.command_address[1],
                data_port=0,
                use_multicast=False,
                rigid_body_id=1,
                keepalive_period_s=0.1,
                connect_retry_s=0.1,
            ),
            netft=NetFTConfig("127.0.0.1", port=peer.port),
        )
        robot = LabRobot(cfg).connect()
        pos, quat = mocap_pose_from_platform(T2, Y_UP_TO_F)
        mocap.stream(lambda k, t: [Body(1, pos, quat, params=1)], rate_hz=120.0, duration_s=30.0)
        try:
            yield robot, mocap, peer
        finally:
            mocap.stop_stream()
            robot.close()
            peer.close()


def wait(pred, timeout=5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return False


def test_lab_robot_reads_the_pose_and_the_wrench(lab):
    robot, _, _ = lab
    assert wait(lambda: robot.read_pose().valid and np.isfinite(robot.read_wrench().wrench).all())
    assert np.allclose(robot.read_pose().y, T2, atol=1e-5)  # float32 on the wire
    assert np.allclose(robot.read_wrench().wrench, WRENCH, atol=1e-5)
    assert time.monotonic() - robot.read_pose().t_s < 0.1


def test_the_core_runs_on_the_lab_driver_but_refuses_to_start_without_actuators(lab):
    robot, _, _ = lab
    assert wait(lambda: robot.read_pose().valid)
    port = free_port()
    service = CoreService(robot, ServiceConfig(robot="lab1"), zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    service.start()
    z = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        states = []
        z.declare_subscriber("genu/lab1/state", lambda s: states.append(json.loads(s.payload.to_bytes())))
        assert wait(lambda: len(states) > 5)
        assert np.allclose(states[-1]["y"], T2, atol=1e-5)  # the measured pose is published
        assert states[-1]["omega_min_deg"] == pytest.approx(3.915, abs=0.01)
        profile = np.tile(T2, (50, 1)).tolist()
        r = json.loads(
            next(
                iter(
                    z.get(
                        "genu/lab1/cmd/load", payload=json.dumps({"session": "lab-s", "profile": profile}), timeout=10
                    )
                )
            ).ok.payload.to_bytes()
        )
        assert r["ok"], r
        r = json.loads(next(iter(z.get("genu/lab1/cmd/start", timeout=5))).ok.payload.to_bytes())
        assert r["ok"] is False and "actuators cannot be enabled" in r["reason"] and "PCI-1720" in r["reason"]
        assert r["state"] == "loaded"
    finally:
        z.close()
        service.close()
