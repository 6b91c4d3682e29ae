"""genu control core: the paper's control laws and the robot's kinematics, free of I/O.

Notation (shared/spec/kinematics.md): pose y = (xm, zm, theta, psi) [m, m, rad, rad], actuated lengths
q = (q13, q23, q33, q42) [m], J_D = dq/dy (J_I = I), Omega_ij in degrees folded into [0, 90].
"""
