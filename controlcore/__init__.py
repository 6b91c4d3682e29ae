"""genu control core: the paper's control laws, the robot's kinematics, and the loop that runs them.

Notation (shared/spec/kinematics.md): pose y = (xm, zm, theta, psi) [m, m, rad, rad], actuated lengths
q = (q13, q23, q33, q42) [m], J_D = dq/dy (J_I = I), Omega_ij in degrees folded into [0, 90], limbs 1-4 in
user-facing output (0-3 in arrays).  Generalized forces W = (f_x, f_z, m . e_y, m . n) [N, N, N·m, N·m].

What it holds, by layer:

* the laws, free of I/O: kinematics, dynamics, dmp, force_profile, admittance, evader, pdg and profiles
  (parsing and checking exercise tables), composed into controller.Controller (one tick: ``update``);
* the hardware interfaces a controller sees (interfaces) and the watchdogs (safety);
* the loop (loop.Loop: sensors -> watchdogs -> controller -> actuators -> typed records, on a real-time
  or a simulated clock), which every runner uses: the core process (service: the loop behind Zenoh,
  with the session log of sessionlog and the schema of wire), the simulated runs (experiment, with trace
  and figures; demo; tracking);
* tables from files (tables) and the lab's shipped data.

Only the law names are imported here; the loop and the service are imported on their own (service
imports Zenoh).
"""

from controlcore.controller import Controller, ControllerConfig, Measurement, TickOutput
from controlcore.dmp import DMP, design_msd
from controlcore.kinematics import (
    PAPER_GEOMETRY,
    FKError,
    Geometry,
    evaluate_pose,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    omega_angles,
)

__all__ = [
    "DMP",
    "PAPER_GEOMETRY",
    "Controller",
    "ControllerConfig",
    "FKError",
    "Geometry",
    "Measurement",
    "TickOutput",
    "design_msd",
    "evaluate_pose",
    "forward_kinematics",
    "inverse_kinematics",
    "jacobian",
    "omega_angles",
]
