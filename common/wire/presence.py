"""The presence message a vessel publishes at every sensing instant, and its msgpack wire form.

What a radar or an AIS receiver of another vessel would take of it (common.safety.sensing):
who it is, the sensing instant (its step and time), its pose and its body velocity at the start
of that step. Nothing of its controller, nothing an observer needs: it goes to every vessel of
the fleet, so it is kept small (about 70 bytes).

    [SCHEMA_VERSION, vessel, step, t, [x, y, theta], [vx, vy, omega]]

Decoding is strict, as for the state message (common.wire.messages): any deviation raises
MessageError naming the first field at fault. Whether the values are plausible is the
receiver's to check (agents.presence).

In lockstep a follower that waits at an instant for presences it has seen the others reach,
and so must have lost, asks for them again (agents.lockstep):

    [SCHEMA_VERSION, vessel, step, [missing vessel, ...]]
"""

from __future__ import annotations

from typing import NamedTuple

import msgpack

from flotilla.common.plant.model import Vec3
from flotilla.common.wire.messages import (
    SCHEMA_VERSION,
    MessageError,
    _float,
    _int,
    _vec3,
    versioned,
)

FIELDS = 6
ASK_FIELDS = 4
MAX_ASKED = 100_000  # vessels one ask may name (a fleet has fewer)


class Presence(NamedTuple):
    vessel: int
    step: int  # the sensing instant
    t: float  # step * dt
    pose: Vec3  # x, y, theta at the start of the step
    nu: Vec3  # vx, vy, omega (body frame) likewise


def encode_presence(p: Presence) -> bytes:
    return msgpack.packb(
        [SCHEMA_VERSION, p.vessel, p.step, p.t, p.pose, p.nu], use_bin_type=True
    )


def decode_presence(data: bytes) -> Presence:
    """Parse and validate a presence message; any deviation raises MessageError."""
    raw = versioned(data, FIELDS, "a presence message")
    return Presence(
        _int(raw[1], "vessel"),
        _int(raw[2], "step"),
        _float(raw[3], "t"),
        _vec3(raw[4], "pose"),
        _vec3(raw[5], "nu"),
    )


class PresenceAsk(NamedTuple):
    """Follower `vessel` waits at sensing instant `step` for the presences of `missing`."""

    vessel: int
    step: int
    missing: tuple[int, ...]


def encode_ask(a: PresenceAsk) -> bytes:
    return msgpack.packb([SCHEMA_VERSION, a.vessel, a.step, list(a.missing)])


def decode_ask(data: bytes) -> PresenceAsk:
    """Parse and validate an ask; any deviation raises MessageError."""
    raw = versioned(data, ASK_FIELDS, "a presence ask")
    missing = raw[3]
    if type(missing) is not tuple or len(missing) > MAX_ASKED:
        raise MessageError(f"missing: expected a list of at most {MAX_ASKED} vessels")
    return PresenceAsk(_int(raw[1], "vessel"), _int(raw[2], "step"),
                       tuple(_int(v, "missing") for v in missing))
