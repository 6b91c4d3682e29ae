"""The lab robot's actuators: a documented stub, because no protocol for them is available to genu.

On the real robot (paper sec. VII.A.1) the four prismatic actuators are Maxon 148867 DC motors behind
ESCON 50/5 servo controllers, commanded by analogue set-points from an Advantech PCI-1720 (12-bit, 4
channels) and read back through quadrature encoders on an Advantech PCI-1784 counter card, all driven by
the lab's ROS 2 nodes.  Neither card's register map, the ESCON's set-point scaling (current per volt,
hence N per volt through the 10 mm lead), nor the encoder counts per mm are given to this project, so
there is nothing honest to write against: ``LabActuators.enable`` refuses, naming what is missing, and the
control core cannot start a session on ``--driver lab`` until it is written.  The simulator
(``drivers.sim``) implements the same ``Actuators`` interface in full.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["ActuatorUnavailable", "LabActuators"]

Array = NDArray[np.float64]

MISSING = (
    "the lab actuators need the PCI-1720 / PCI-1784 register maps, the ESCON 50/5 set-point scaling and the "
    "encoder resolution, none of which genu has"
)


class ActuatorUnavailable(RuntimeError):
    """The actuator back end cannot move the robot (see the module docstring)."""


class LabActuators:
    """Stands in for the real drives: always braked, never enabled; every command is refused."""

    def read_positions(self) -> Array:
        return np.full(4, np.nan)

    def command_force(self, tau_n: Array) -> Array:
        return np.zeros(4)

    def command_position(self, q_m: Array) -> Array:
        return np.full(4, np.nan)

    def enable(self) -> None:
        raise ActuatorUnavailable(MISSING)

    def brake(self) -> None:
        """The real drives' brakes engage without power: nothing to do for a back end that never moved."""

    def fault(self) -> str | None:
        return f"actuators unavailable: {MISSING}"
