"""genu control core: the paper's control laws and the robot's kinematics, free of I/O.

Notation (shared/spec/kinematics.md): pose y = (xm, zm, theta, psi) [m, m, rad, rad], actuated lengths
q = (q13, q23, q33, q42) [m], J_D = dq/dy (J_I = I), Omega_ij in degrees folded into [0, 90], limbs 1-4 in
user-facing output (0-3 in arrays).  Generalized forces W = (f_x, f_z, m . e_y, m . n) [N, N, N·m, N·m].

The laws (kinematics, dmp, force_profile, admittance, evader, pdg) compose into controller.Controller; the
process that runs it on a robot is controlcore.service (Zenoh, imported on its own).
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
