"""The clock exchange between a realtime vessel and the coordinating launcher, and its msgpack
wire form (common/network/clock.py says what the four timestamps make).

A vessel's request, on flotilla/<fleet>/<id>/clock, with what it makes of its clock so far
(None before its first reply):

    [SCHEMA_VERSION, nonce, t1, [offset, uncertainty, drift, correction, exchanges] | None]

The coordinator's reply, on flotilla/<fleet>/<id>/clock_reply:

    [SCHEMA_VERSION, nonce, t2, t3]

The nonce is the vessel's, fresh for every request (63 random bits): a reply counts only for a
request still awaited, once. Decoding is strict, as for the state message: any deviation raises
MessageError naming the first field at fault.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import msgpack

from flotilla.common.wire.messages import SCHEMA_VERSION, MessageError, _float, _int, versioned

MAX_NONCE = 2**63 - 1
MAX_CLOCK_VALUE_S = 1e6  # an offset, an uncertainty or a correction beyond this is garbage
MAX_DRIFT = 1.0  # s per s: a clock that runs twice as fast or stands still is not one
MAX_EXCHANGES = 2**31


class ClockReport(NamedTuple):
    """What a vessel tells the coordinator of its clock with each request: its estimate (the
    coordinator's clock minus its own, s; its uncertainty, s; its drift, s per s), the
    correction it steps with now (s) and its exchanges so far."""

    offset: float
    uncertainty: float
    drift: float
    correction: float
    exchanges: int


class ClockRequest(NamedTuple):
    nonce: int
    t1: float  # the vessel's clock as it sent the request
    report: ClockReport | None


class ClockReply(NamedTuple):
    nonce: int
    t2: float  # the coordinator's clock as the request reached it
    t3: float  # ... and as it sent the reply


def encode_request(r: ClockRequest) -> bytes:
    rep = r.report
    return msgpack.packb([
        SCHEMA_VERSION, r.nonce, float(r.t1),
        None if rep is None else [float(rep.offset), float(rep.uncertainty), float(rep.drift),
                                  float(rep.correction), int(rep.exchanges)],
    ])


def encode_reply(r: ClockReply) -> bytes:
    return msgpack.packb([SCHEMA_VERSION, r.nonce, float(r.t2), float(r.t3)])


def _nonce(v: Any) -> int:
    n = _int(v, "nonce")
    if n > MAX_NONCE:
        raise MessageError(f"nonce: beyond {MAX_NONCE}")
    return n


def _bounded(v: Any, name: str, bound: float, low: float | None = None) -> float:
    x = _float(v, name)
    if not (-bound if low is None else low) <= x <= bound:
        raise MessageError(f"{name}: {x!r} is not within "
                           f"[{-bound if low is None else low:g}, {bound:g}]")
    return x


def decode_request(data: bytes) -> ClockRequest:
    """Parse and validate a vessel's clock request; any deviation raises MessageError."""
    raw = versioned(data, 4, "a clock request")
    rep = raw[3]
    report = None
    if rep is not None:
        if type(rep) is not tuple or len(rep) != 5:
            raise MessageError("report: expected [offset, uncertainty, drift, correction, "
                               "exchanges]")
        report = ClockReport(
            _bounded(rep[0], "report.offset", MAX_CLOCK_VALUE_S),
            _bounded(rep[1], "report.uncertainty", MAX_CLOCK_VALUE_S, 0.0),
            _bounded(rep[2], "report.drift", MAX_DRIFT),
            _bounded(rep[3], "report.correction", MAX_CLOCK_VALUE_S),
            _int(rep[4], "report.exchanges"),
        )
        if report.exchanges > MAX_EXCHANGES:
            raise MessageError(f"report.exchanges: beyond {MAX_EXCHANGES}")
    return ClockRequest(_nonce(raw[1]), _float(raw[2], "t1"), report)


def decode_reply(data: bytes) -> ClockReply:
    """Parse and validate the coordinator's reply; any deviation raises MessageError (whether
    it makes an exchange that could have taken place is common.network.clock's to say)."""
    raw = versioned(data, 4, "a clock reply")
    reply = ClockReply(_nonce(raw[1]), _float(raw[2], "t2"), _float(raw[3], "t3"))
    if not (math.isfinite(reply.t3 - reply.t2) and reply.t3 >= reply.t2):
        raise MessageError("t3: the reply left before the request arrived")
    return reply
