"""The state message every vessel publishes each step, and its msgpack wire form.

One message per vessel per step carries everything a neighbour needs for eq. 5-21 (pose for the
relative-pose sensor, body velocity, inertial q', q'', q''') plus what an observer records (the
controller's diagnostics). The same tuple is a row of trajectory.csv.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import msgpack

from flotilla.common.plant.model import Vec3

SCHEMA_VERSION = 4  # 2: diagnostics carry the current estimate and the crab; 3: the safety filter;
# 4: the runtime figures carry the vessel's send rate (an adaptive rate: common.link.send_rate)
# sliding, hybrid: the controller's laws; hold: no live neighbour, no thrust; down: the process was
# down (killed, or frozen beyond the lost threshold), its plant drifted with no thrust; late: the
# process was late for this step, its plant moved on with the previous step's command held
LAWS = ("sliding", "hybrid", "hold", "down", "late")


class MessageError(ValueError):
    """A message that does not follow the schema; receivers drop and count it."""


class Diagnostics(NamedTuple):
    """The controller's inputs and surfaces, its law, and what it estimated of the sea: the
    current (map frame, m/s) and the crab it holds for it (rad), with its rate and
    acceleration: its feasible heading in the estimated current less in still water. Its
    followers take its heading less its crab as the still-water heading they add their own
    crab to (docs/method.md, 7.5). Then what the safety filter (common.safety.filter) did: its
    change to each input (tau1, tau2 are what was applied), its status (0 passed on, 1 active,
    2 fallback) and the contact its tightest constraint was for (0: none; an obstacle < 0),
    as floats like the rest."""

    tau1: float
    tau2: float
    z1: float
    z2: float
    z3: float
    s: float
    law: str
    current_x: float = 0.0
    current_y: float = 0.0
    crab: float = 0.0
    crab_rate: float = 0.0
    crab_accel: float = 0.0
    safety_tau1: float = 0.0
    safety_tau2: float = 0.0
    safety_status: float = 0.0
    safety_contact: float = 0.0


DIAGNOSTICS_FIELDS = len(Diagnostics._fields)


class RuntimeInfo(NamedTuple):
    """Realtime figures of the sending vessel: its deadline misses so far, the age (s) of the
    message of each in-neighbour it used for this step, and the rate (Hz) it sends its state
    at as of this step (common.link.send_rate; 0: not given)."""

    deadline_misses: int
    link_ages: tuple[tuple[int, float], ...]
    send_hz: float = 0.0


class StateMessage(NamedTuple):
    vessel: int
    step: int
    t: float
    sent_wall: float
    pose: Vec3
    nu: Vec3
    qd: Vec3
    qdd: Vec3
    qddd: Vec3
    diagnostics: Diagnostics | None
    runtime: RuntimeInfo | None = None


def encode(msg: StateMessage) -> bytes:
    d = msg.diagnostics
    return msgpack.packb(
        [
            SCHEMA_VERSION,
            msg.vessel,
            msg.step,
            msg.t,
            msg.sent_wall,
            msg.pose,
            msg.nu,
            msg.qd,
            msg.qdd,
            msg.qddd,
            None if d is None else [
                d.tau1, d.tau2, d.z1, d.z2, d.z3, d.s, d.law, d.current_x, d.current_y, d.crab,
                d.crab_rate, d.crab_accel, d.safety_tau1, d.safety_tau2, d.safety_status,
                d.safety_contact,
            ],
            None
            if msg.runtime is None
            else [
                msg.runtime.deadline_misses,
                [list(a) for a in msg.runtime.link_ages],
                float(msg.runtime.send_hz),
            ],
        ],
        use_bin_type=True,
    )


def encode_batch(encoded: Sequence[bytes]) -> bytes:
    """Several encoded messages as one payload: a msgpack array of them, built without
    re-encoding (a batch of one is what a realtime vessel publishes each step)."""
    n = len(encoded)
    if n < 16:
        head = bytes((0x90 | n,))
    elif n < 1 << 16:
        head = b"\xdc" + n.to_bytes(2, "big")
    else:
        head = b"\xdd" + n.to_bytes(4, "big")
    return head + b"".join(encoded)


def decode_batch(data: bytes) -> list[StateMessage]:
    """The messages of a payload made by encode_batch; any deviation raises MessageError."""
    raw = _unpack(data)
    if type(raw) is not tuple or not raw or not all(type(m) is tuple for m in raw):
        raise MessageError("not a batch of state messages")
    return [_message(m) for m in raw]


def _unpack(data: bytes, lists: bool = False) -> Any:
    # arrays as tuples: a message's vectors are then already what StateMessage holds; as lists
    # for plain data read as JSON's (common.mission.wire: a command is read as a file's is)
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=lists)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise MessageError(f"not msgpack: {exc}") from exc


def versioned(data: bytes, fields: int, what: str, lists: bool = False) -> Any:
    """The payload's array of `fields` fields, of this schema version, or MessageError; with
    `lists`, its arrays are lists (else tuples)."""
    raw: Any = _unpack(data, lists)
    if type(raw) is not (list if lists else tuple) or len(raw) != fields:
        raise MessageError(f"not {what} (expected an array of {fields} fields)")
    if type(raw[0]) is not int or raw[0] != SCHEMA_VERSION:
        raise MessageError(f"schema version {raw[0]!r}, expected {SCHEMA_VERSION}")
    return raw


def decode(data: bytes) -> StateMessage:
    """Parse and validate a message; any deviation from the schema raises MessageError."""
    return _message(_unpack(data))


def _message(raw: Any) -> StateMessage:
    return _well_formed(raw) or _checked(raw)


def _is_vec3(v: Any) -> bool:
    return (
        type(v) is tuple and len(v) == 3
        and type(v[0]) is float and type(v[1]) is float and type(v[2]) is float
    )


def _well_formed(raw: Any) -> StateMessage | None:
    """The message if it is exactly what a Flotilla sender writes, else None (then _checked
    says what is wrong). This runs for every message received: it checks types with `is` and
    finiteness with one sum (a sum of finite doubles is finite unless it overflows, which only
    absurd values do, and those are rejected anyway)."""
    if type(raw) is not tuple or len(raw) != 12:
        return None
    version, vessel, step, t, sent, pose, nu, qd, qdd, qddd, diag, runtime = raw
    if not (
        version == SCHEMA_VERSION
        and type(vessel) is int and vessel >= 0
        and type(step) is int and step >= 0
        and type(t) is float and type(sent) is float
        and _is_vec3(pose) and _is_vec3(nu) and _is_vec3(qd) and _is_vec3(qdd) and _is_vec3(qddd)
    ):
        return None
    total = t + sent + sum(pose) + sum(nu) + sum(qd) + sum(qdd) + sum(qddd)
    if diag is not None:
        if not (type(diag) is tuple and len(diag) == DIAGNOSTICS_FIELDS and diag[6] in LAWS
                and all(type(v) is float for v in diag[:6])
                and all(type(v) is float for v in diag[7:])):
            return None
        total += sum(diag[:6]) + sum(diag[7:])
        diag = Diagnostics(*diag)
    if runtime is not None:
        if not (type(runtime) is tuple and len(runtime) == 3 and type(runtime[0]) is int
                and runtime[0] >= 0 and type(runtime[1]) is tuple
                and all(type(a) is tuple and len(a) == 2 and type(a[0]) is int and a[0] >= 0
                        and type(a[1]) is float for a in runtime[1])
                and type(runtime[2]) is float and runtime[2] >= 0.0):  # NaN is not >= 0
            return None
        total += sum(a[1] for a in runtime[1]) + runtime[2]
        runtime = RuntimeInfo(runtime[0], runtime[1], runtime[2])
    if not math.isfinite(total):
        return None
    return StateMessage(vessel, step, t, sent, pose, nu, qd, qdd, qddd, diag, runtime)


def _checked(raw: Any) -> StateMessage:
    """Field by field, naming the first deviation from the schema (MessageError)."""
    if not isinstance(raw, tuple) or len(raw) != 12:
        raise MessageError("not a state message (expected an array of 12 fields)")
    if raw[0] != SCHEMA_VERSION:
        raise MessageError(f"schema version {raw[0]!r}, expected {SCHEMA_VERSION}")
    vessel, step = _int(raw[1], "vessel"), _int(raw[2], "step")
    diag = raw[10]
    if diag is not None:
        if not isinstance(diag, tuple) or len(diag) != DIAGNOSTICS_FIELDS:
            raise MessageError(f"diagnostics: expected {DIAGNOSTICS_FIELDS} fields")
        if diag[6] not in LAWS:
            raise MessageError(f"diagnostics.law: unknown law {diag[6]!r}")
        floats = [_float(v, "diagnostics") for i, v in enumerate(diag) if i != 6]
        diag = Diagnostics._make([*floats[:6], diag[6], *floats[6:]])
    runtime = raw[11]
    if runtime is not None:
        if not isinstance(runtime, tuple) or len(runtime) != 3 or not isinstance(runtime[1], tuple):
            raise MessageError(
                "runtime: expected [deadline_misses, [[vessel, age], ...], send_hz]"
            )
        misses = _int(runtime[0], "runtime.deadline_misses")
        ages = []
        for a in runtime[1]:
            if not isinstance(a, tuple) or len(a) != 2:
                raise MessageError("runtime: expected [vessel, age] pairs")
            ages.append((_int(a[0], "runtime.vessel"), _float(a[1], "runtime.age")))
        send_hz = _float(runtime[2], "runtime.send_hz")
        if send_hz < 0.0:
            raise MessageError(f"runtime.send_hz: expected a non-negative rate, got {send_hz!r}")
        runtime = RuntimeInfo(misses, tuple(ages), send_hz)
    msg = StateMessage(
        vessel,
        step,
        _float(raw[3], "t"),
        _float(raw[4], "sent_wall"),
        _vec3(raw[5], "pose"),
        _vec3(raw[6], "nu"),
        _vec3(raw[7], "qd"),
        _vec3(raw[8], "qdd"),
        _vec3(raw[9], "qddd"),
        diag,
        runtime,
    )
    if not math.isfinite(sum(x for v in msg[4:9] for x in v)):
        raise MessageError("the message's values overflow: not a plausible state")
    return msg


def _int(v: Any, name: str) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < 0:
        raise MessageError(f"{name}: expected a non-negative integer, got {v!r}")
    return v


def _float(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise MessageError(f"{name}: expected a finite number, got {v!r}")
    return float(v)


def _vec3(v: Any, name: str) -> Vec3:
    if not isinstance(v, tuple) or len(v) != 3:
        raise MessageError(f"{name}: expected 3 numbers")
    return (_float(v[0], name), _float(v[1], name), _float(v[2], name))


class Progress(NamedTuple):
    """A vessel's progress report: the last step it consumed (-1: subscribed and ready, waiting
    for its first inputs) and its deadline misses so far (realtime)."""

    step: int
    deadline_misses: int = 0


def encode_progress(p: Progress) -> bytes:
    return msgpack.packb([SCHEMA_VERSION, p.step, p.deadline_misses])


def decode_progress(data: bytes) -> Progress:
    raw = _unpack(data)
    if not isinstance(raw, tuple) or len(raw) != 3 or raw[0] != SCHEMA_VERSION:
        raise MessageError("not a progress message")
    step, misses = raw[1], raw[2]
    if isinstance(step, bool) or not isinstance(step, int) or step < -1:
        raise MessageError(f"progress: expected a step >= -1, got {step!r}")
    return Progress(step, _int(misses, "progress.deadline_misses"))


def encode_float(value: float) -> bytes:
    """A single number (the realtime start time)."""
    return msgpack.packb([SCHEMA_VERSION, float(value)])


def decode_float(data: bytes) -> float:
    raw = _unpack(data)
    if not isinstance(raw, tuple) or len(raw) != 2 or raw[0] != SCHEMA_VERSION:
        raise MessageError("not a single-number message")
    return _float(raw[1], "value")
