"""The hardware interfaces a controller sees: pose, wrench, encoders and actuators.

They belong to the control core; drivers (simulated or real) implement them, and a controller never
knows which one it talks to.  Every sample carries the time it was taken [s] on the driver's clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["Actuators", "PoseSample", "PoseSource", "WrenchSample", "WrenchSource"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PoseSample:
    """A measured platform pose y = (xm, zm, theta, psi) [m, m, rad, rad] (motion capture)."""

    t_s: float
    y: Array
    valid: bool = True


@dataclass(frozen=True)
class WrenchSample:
    """A 6-axis reading (Fx, Fy, Fz [N], Mx, My, Mz [N·m]) in the platform frame {M}, about Om."""

    t_s: float
    wrench: Array


@runtime_checkable
class PoseSource(Protocol):
    def read_pose(self) -> PoseSample:
        """The latest pose sample; never blocks."""
        ...


@runtime_checkable
class WrenchSource(Protocol):
    def read_wrench(self) -> WrenchSample:
        """The latest wrench sample; never blocks."""
        ...

    def tare(self) -> None:
        """Take the current reading as the zero (bias) of the sensor."""
        ...


@runtime_checkable
class Actuators(Protocol):
    def read_positions(self) -> Array:
        """Encoder lengths q = (q13, q23, q33, q42) [m]."""
        ...

    def command_force(self, tau_n: Array) -> Array:
        """Command actuator forces [N]; returns the forces actually applied (after saturation)."""
        ...

    def command_position(self, q_m: Array) -> Array:
        """Position mode: the drives servo the lengths to q_m [m]; returns the target actually used."""
        ...

    def enable(self) -> None: ...

    def brake(self) -> None:
        """Engage the holding brakes: zero velocity from now on, commands ignored until enable()."""
        ...

    def fault(self) -> str | None:
        """A fault read back from the drives (text naming the actuator), or None."""
        ...


@runtime_checkable
class Robot(PoseSource, WrenchSource, Actuators, Protocol):
    """A whole robot: the three interfaces from one driver set."""
