"""The lab's robot behind the control core's ``Robot`` interface: OptiTrack NatNet for the pose, the
Net F/T (Schunk NetBox) RDT stream for the wrench, and the actuator back end, which is a documented
stub (drivers/actuators.py): the core runs, publishes the measured pose and wrench, accepts ``load``,
and refuses ``start`` with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controlcore.interfaces import PoseSample, WrenchSample
from drivers.actuators import LabActuators
from drivers.natnet import NatNetClient, NatNetConfig
from drivers.netft import NetFTClient, NetFTConfig

__all__ = ["LabConfig", "LabRobot", "lab_robot"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LabConfig:
    natnet: NatNetConfig
    netft: NetFTConfig


class LabRobot:
    """Motion capture, force sensor and actuators of the real robot, connected as one driver set."""

    def __init__(self, config: LabConfig) -> None:
        self.config = config
        self.mocap = NatNetClient(config.natnet)
        self.ft = NetFTClient(config.netft)
        self.actuators = LabActuators()

    def connect(self) -> LabRobot:
        self.mocap.connect()
        try:
            self.ft.connect()
        except Exception:
            self.mocap.close()
            raise
        return self

    def close(self) -> None:
        self.ft.close()
        self.mocap.close()

    def __enter__(self) -> LabRobot:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def read_pose(self) -> PoseSample:
        return self.mocap.read_pose()

    def read_wrench(self) -> WrenchSample:
        return self.ft.read_wrench()

    def tare(self) -> None:
        self.ft.tare()

    def read_positions(self) -> Array:
        return self.actuators.read_positions()

    def command_force(self, tau_n: Array) -> Array:
        return self.actuators.command_force(tau_n)

    def command_position(self, q_m: Array) -> Array:
        return self.actuators.command_position(q_m)

    def enable(self) -> None:
        self.actuators.enable()

    def brake(self) -> None:
        self.actuators.brake()

    def fault(self) -> str | None:
        return self.ft.fault() or self.actuators.fault()


def lab_robot(mocap_server: str, rigid_body_id: int, ft_address: str, **natnet: Any) -> LabRobot:
    """A connected lab robot; configuration errors raise ValueError naming the field."""
    config = LabConfig(
        natnet=NatNetConfig(server_address=mocap_server, rigid_body_id=rigid_body_id, **natnet),
        netft=NetFTConfig(address=ft_address),
    )
    return LabRobot(config).connect()
