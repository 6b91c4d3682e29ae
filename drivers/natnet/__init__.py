"""OptiTrack NatNet motion capture behind the control core's ``PoseSource`` (shared/spec/protocols.md §1).

Three layers, from the wire up:

* **Parser** (pure functions, no sockets): ``parse_message`` checks the 4-byte header, ``parse_server_info``
  reads SERVERINFO (the stream version), ``parse_frame`` reads FRAMEOFDATA for stream versions 3.0, 3.1, 4.0
  and 4.1+ (the ``[+sz]`` byte counts and the asset section from 4.1 on), skipping marker sets, legacy
  markers, skeletons, assets, labeled markers, force plates and devices to reach the suffix, and
  ``parse_modeldef`` reads the rigid-body names of MODELDEF.  Anything malformed, truncated or oversized
  raises ``NatNetError`` (a ``ValueError``), never ``IndexError`` or ``struct.error``.
* **Pose conversion** (``MocapTransform``): the tracked rigid body's pose in the motion-capture world {W}
  to the platform pose y = (xm, zm, theta, psi) [m, m, rad, rad] of shared/spec/kinematics.md §2.
* **Client** (``NatNetClient``, configured by ``NatNetConfig``): a background receiver thread on UDP
  (multicast, or unicast with NAT_CONNECT and periodic NAT_KEEPALIVE) keeps the latest sample of one rigid
  body; ``read_pose()`` never blocks.

Frames.  With p_W a position streamed by Motive [scene units] and s = ``units_to_m`` [m per unit]:

    p_F = R_FW (s p_W) + t_FW          R_FB = R_FW R_WB(q)          R_FM = R_FB R_MB^T
    Om_F = p_F + R_FM d_M              y = (Om_F[0], Om_F[2], atan2(R13, R33), atan2(R21, R22)) of R_FM

R_WB(q) is the streamed quaternion (x, y, z, w on the wire), R_MB the rigid body's orientation in {M}
(columns: the body axes in {M} coordinates) and d_M the vector from the rigid body's pivot to Om in {M} [m].
Om_F[1] should be ~0 (the central limb moves in y = 0) and R_FM should belong to the family
Ry(theta) Rz(psi); both residuals are reported as diagnostics, never folded into y.

Default world mapping (a decision, see ``NatNetConfig``): Motive streams Y-up by default, so the default
R_FW is the +90 deg rotation about x, (x, y, z)_W -> (x, -z, y)_F: x is kept, the world's up axis y_W becomes
z_F (z points from the fixed platform to the mobile one) and the frame stays right-handed.  It fixes only
the up axis: the yaw about z_F and the translation t_FW depend on where the ground plane was set and must
be measured on the installed robot (calibrate them, or stream Z-up and set R_FW accordingly).
The lab's own node (kinematics.md [S1], ``PRModel::OptiTrack::PosOriPM``) avoids that calibration by
building {F} and {M} from three labeled markers on each platform every frame; this driver tracks one rigid
body and takes R_FW, t_FW from its configuration instead.

The parser lives in ``_wire``, the pose conversion in ``_pose`` and the configuration and client in
``_client``; the public names are re-exported here.
"""

from drivers.natnet._client import (
    IDENTITY3,
    Y_UP_TO_F,
    NatNetClient,
    NatNetConfig,
    NatNetStats,
    PoseDiagnostics,
)
from drivers.natnet._pose import (
    MocapTransform,
    PlatformPose,
    platform_rotation,
    quaternion_to_matrix,
)
from drivers.natnet._wire import (
    MAX_PACKET_SIZE,
    NAT_CONNECT,
    NAT_DISCONNECT,
    NAT_FRAMEOFDATA,
    NAT_KEEPALIVE,
    NAT_MODELDEF,
    NAT_REQUEST_MODELDEF,
    NAT_SERVERINFO,
    Frame,
    ModelDef,
    NatNetConfigError,
    NatNetError,
    NatNetSocketError,
    RigidBody,
    ServerInfo,
    connect_payload,
    pack_message,
    parse_frame,
    parse_message,
    parse_modeldef,
    parse_server_info,
)

__all__ = [
    "IDENTITY3",
    "MAX_PACKET_SIZE",
    "NAT_CONNECT",
    "NAT_DISCONNECT",
    "NAT_FRAMEOFDATA",
    "NAT_KEEPALIVE",
    "NAT_MODELDEF",
    "NAT_REQUEST_MODELDEF",
    "NAT_SERVERINFO",
    "Y_UP_TO_F",
    "Frame",
    "MocapTransform",
    "ModelDef",
    "NatNetClient",
    "NatNetConfig",
    "NatNetConfigError",
    "NatNetError",
    "NatNetSocketError",
    "NatNetStats",
    "PlatformPose",
    "PoseDiagnostics",
    "RigidBody",
    "ServerInfo",
    "connect_payload",
    "pack_message",
    "parse_frame",
    "parse_message",
    "parse_modeldef",
    "parse_server_info",
    "platform_rotation",
    "quaternion_to_matrix",
]

# Public names outside ``__all__`` (as before the split), still importable from here:
from drivers.natnet._pose import Array as Array
from drivers.natnet._wire import CONNECT_SDK_VERSION as CONNECT_SDK_VERSION
from drivers.natnet._wire import NAT_MESSAGESTRING as NAT_MESSAGESTRING
from drivers.natnet._wire import NAT_REQUEST as NAT_REQUEST
from drivers.natnet._wire import NAT_REQUEST_FRAMEOFDATA as NAT_REQUEST_FRAMEOFDATA
from drivers.natnet._wire import NAT_RESPONSE as NAT_RESPONSE
from drivers.natnet._wire import NAT_UNRECOGNIZED_REQUEST as NAT_UNRECOGNIZED_REQUEST
from drivers.natnet._wire import SERVERINFO_SIZE_V2 as SERVERINFO_SIZE_V2
from drivers.natnet._wire import SERVERINFO_SIZE_V3 as SERVERINFO_SIZE_V3
from drivers.natnet._wire import Version as Version
