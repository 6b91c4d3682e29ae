"""The 6-axis force/torque sensor over ATI Net F/T RDT (the robot's Schunk FTN-Delta on a NetBox).

Wire protocol (shared/spec/protocols.md sec. 2): UDP, port 49152, everything big-endian.

* Request, 8 bytes: ``u16 0x1234, u16 command, u32 sample_count`` (0 = until stopped); see ``RDTCommand``.
* Record, 36 bytes: ``u32 rdt_sequence, u32 ft_sequence, u32 status, i32 Fx Fy Fz Tx Ty Tz`` [counts];
  a datagram holds N records (N = 1 in real-time mode, the "RDT buffer size" in buffered mode).
* F [N] = counts / cpf and T [N·m] = counts / cpt.  The real cpf and cpt come from the box:
  ``http://<box>/netftapi2.xml``, tags ``cfgcpf`` and ``cfgcpt`` (units ``scfgfu``/``scfgtu`` must be N
  and N·m).  The defaults of 1e6 are what fakes and the ROS driver use; set the device's values in
  ``NetFTConfig``.
* rdt_sequence restarts at 1 for each request; a record whose sequence difference (mod 2**32) to the
  last accepted one is < 1 is dropped, gaps count as losses.  Status 0 is OK; non-zero is latched.

Layers, from pure to live:

1. ``build_request``, ``parse_records``, ``pack_records``, ``counts_to_wrench``: bytes <-> values.
2. ``SequenceTracker`` and ``RDTStream``: ordering, loss counting and the status latch, no I/O, no clock.
3. ``mounting_matrix`` and ``sensor_to_platform_wrench``: the sensor frame {S} -> the platform frame {M}
   with moments about Om (kinematics.md sec. 2.2 and 6).
4. ``NetFTConfig`` and ``NetFTClient``: one connected UDP socket and one receiver thread; the client
   implements ``controlcore.interfaces.WrenchSource``.

Stream restarts.  Every start request restarts rdt_sequence at 1, and the client sends one at connect,
whenever no record was accepted for ``resend_timeout_s`` (UDP may lose the request), and after a bias.
Records of the superseded stream can still be in flight, so after a restart the tracker accepts, as the
first record of the new stream, only a sequence in ``1..restart_window`` that does not continue the old
stream within ``STRAGGLER_WINDOW`` records; everything else counts as ``stale``.  Jumps larger than
``max_gap`` (a garbage datagram that happens to be 36 bytes long) are stale too; a genuinely lost stream
is recovered by the resend, which restarts it.

Tare decision.  ``tare()`` does both, in this order, on the receiver thread: (1) it processes the
datagrams already queued, (2) clears the host offset, sends the device bias 0x0042 and then a new start
request, so that every record of the new stream was sampled after the box handled the bias (the
newest command wins: a box that stops streaming on a bias is restarted too), and (3) with ``host_zero``
(default on) takes the mean of the first ``tare_samples`` records of the new stream as a host-side
offset.  The device bias keeps the counts small; the host zero makes the result right even if the bias
datagram was lost (UDP gives no acknowledgement) and removes the bias sample's noise.  While a tare runs,
no new sample is published: ``read_wrench`` returns the last pre-tare sample with its old ``t_s``, so a
staleness watchdog sees the pause.  ``tare()`` blocks (about ``tare_samples`` / rate, 0.1 s at 1 kHz)
unless called with ``wait=False``; call it at rest, before a session, not inside the control tick.

Threading.  The receiver thread owns the socket reads and all stream state.  ``read_wrench`` reads one
reference to an immutable sample: it takes no lock and never blocks.  Samples are latest-value: only
the newest accepted record of each datagram, and of the datagrams waiting at once (a flood), is
converted.

The pure layers (1 to 3) live in ``_wire``, the configuration and client (4) in ``_client``; the public
names are re-exported here.
"""

from drivers.netft._client import NetFTClient, NetFTConfig, NetFTStats
from drivers.netft._wire import (
    DEFAULT_COUNTS_PER_UNIT,
    RDT_HEADER,
    RDT_PORT,
    RECORD_SIZE,
    REQUEST_SIZE,
    SEQUENCE_MODULUS,
    NetFTError,
    NetFTTimeoutError,
    RDTCommand,
    RDTError,
    RDTRecord,
    RDTStream,
    SequenceTracker,
    build_request,
    counts_to_wrench,
    mounting_matrix,
    pack_records,
    parse_records,
    sensor_to_platform_wrench,
)

__all__ = [
    "DEFAULT_COUNTS_PER_UNIT",
    "RDT_HEADER",
    "RDT_PORT",
    "RECORD_SIZE",
    "REQUEST_SIZE",
    "SEQUENCE_MODULUS",
    "NetFTClient",
    "NetFTConfig",
    "NetFTError",
    "NetFTStats",
    "NetFTTimeoutError",
    "RDTCommand",
    "RDTError",
    "RDTRecord",
    "RDTStream",
    "SequenceTracker",
    "build_request",
    "counts_to_wrench",
    "mounting_matrix",
    "pack_records",
    "parse_records",
    "sensor_to_platform_wrench",
]

# Public names outside ``__all__`` (as before the split), still importable from here:
from drivers.netft._wire import STRAGGLER_WINDOW as STRAGGLER_WINDOW
from drivers.netft._wire import Array as Array
