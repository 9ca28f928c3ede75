"""The state message as a realtime vessel sends it to its out-neighbours: a fixed layout of
what a neighbour's law needs (eq. 5-21), at the precision that need has.

A follower's law reads of each in-neighbour j its pose q_j (the relative-pose sensor), q_j',
q_j'' and q_j''' and, in a current, j's crab with its rate and acceleration (docs/method.md,
7.5); the receiver's checks read the step and the sender's wall clock. The full message
(common.wire.messages: body velocity, the controller's diagnostics, the runtime's figures) is
what the vessel logs and the observers get; at a few hundred bytes and 100 Hz it is more per
link than a telemetry radio carries for a whole fleet (docs/messages.md measures both).

Layout, little-endian, COMPACT_BYTES in all:

    B  version          H  period (steps between two messages the sender sends now)
    B  law              I  seq (messages sent so far, this one excluded)
    H  vessel           d  sent_wall (s, the sender's clock)
    I  step             15 f  pose, q', q'', q''', crab (crab, rate, acceleration)

Single precision holds a position of 10 km to 1 mm and a speed to 1e-7 of itself, well inside
what the relative-pose sensor and the sea make of them; the wall clock stays a double (an
epoch time in single precision is off by minutes). The body velocity is not sent: the receiver
takes the one over ground, R(theta)^T q'_{1,2} (Fossen 2021, eq. 2.18 for 3-DOF), which is the
vessel's own in still water. Lockstep keeps the full message: its runs equal the reference to
the last bit.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

from flotilla.common.wire.messages import LAWS, Diagnostics, MessageError, StateMessage

COMPACT_VERSION = 1
_LAYOUT = struct.Struct("<BBHIHId15f")
COMPACT_BYTES = _LAYOUT.size
MAX_PERIOD = 0xFFFF
MAX_SEQ = 0xFFFFFFFF


class Received(NamedTuple):
    """A compact message as the receiver reads it: the state, and how the sender sends."""

    message: StateMessage
    period: int
    seq: int


def encode_compact(msg: StateMessage, period: int, seq: int) -> bytes:
    """The message's compact form; `period` and `seq` as the sender's rate sets them."""
    d = msg.diagnostics
    law = 0 if d is None else LAWS.index(d.law)
    crab = (0.0, 0.0, 0.0) if d is None else (d.crab, d.crab_rate, d.crab_accel)
    return _LAYOUT.pack(
        COMPACT_VERSION, law, msg.vessel, msg.step, period, seq & MAX_SEQ, msg.sent_wall,
        *msg.pose, *msg.qd, *msg.qdd, *msg.qddd, *crab,
    )


def decode_compact(data: bytes, dt: float) -> Received:
    """The message in `data` (its time is its step's, step * dt); any deviation from the layout,
    a value that is not finite, or a period of 0 raises MessageError."""
    if len(data) != COMPACT_BYTES:
        raise MessageError(f"a compact state message has {COMPACT_BYTES} bytes, not {len(data)}")
    version, law, vessel, step, period, seq, sent, *f = _LAYOUT.unpack(data)
    if version != COMPACT_VERSION:
        raise MessageError(f"compact version {version}, expected {COMPACT_VERSION}")
    if law >= len(LAWS):
        raise MessageError(f"law code {law}: there are {len(LAWS)} laws")
    if period == 0:
        raise MessageError("period 0: a sender sends at most once a step")
    if not all(map(math.isfinite, (sent, *f))):  # a sum would raise on +inf and -inf
        raise MessageError("a value that is not a finite number")
    pose, qd = (f[0], f[1], f[2]), (f[3], f[4], f[5])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    nu = (c * qd[0] + s * qd[1], -s * qd[0] + c * qd[1], qd[2])
    diag = Diagnostics(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, LAWS[law], crab=f[12], crab_rate=f[13],
                       crab_accel=f[14])
    msg = StateMessage(vessel, step, step * dt, sent, pose, nu, qd, (f[6], f[7], f[8]),
                       (f[9], f[10], f[11]), diag)
    return Received(msg, period, seq)
