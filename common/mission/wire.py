"""The operator channel's messages and their msgpack wire form (the keys: common/wire/keys.py).

The operator's request, a query on flotilla/<fleet>/mission/command, its payload:

    [SCHEMA_VERSION, request_id, operator, command]

command is commands.encode()'s map, read back by commands.decode() as a commands file's is;
request_id is the operator's, fresh for every command (a retry of one keeps it: the leader
answers it again, and does not apply it twice); operator is who sent it, as it says (for the
log: the certificate, not this name, is what access control trusts). The leader's answer, the
query's reply:

    [SCHEMA_VERSION, request_id, step, at_s, None]     accepted, taking effect at step (at_s)
    [SCHEMA_VERSION, request_id, None, None, reason]   refused, and why, in one line

An accepted command, put on flotilla/<fleet>/mission/accepted for every follower:

    [SCHEMA_VERSION, index, record]

record is the commands.jsonl line's object (commands.record_data), index its place in the
mission's state (state.MissionState.records): a follower that sees an index beyond the records
it holds has missed one, and asks the state queryable for them all.

This module sits in common/mission, not beside the other wire forms in common/wire: it reads
and writes the command types, and common/wire is below common/mission in the house's layers.
Decoding is strict, as for the state message: any deviation raises MessageError, naming the
field at fault (a bad command, its key path: `command.speed: 0 is out of range ...`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgpack

from flotilla.common.mission.commands import (
    Command,
    CommandError,
    Record,
    decode,
    encode,
    record_data,
    record_of,
)
from flotilla.common.wire.messages import SCHEMA_VERSION, MessageError, _int, versioned

MAX_REQUEST_ID = 2**63 - 1
MAX_NAME = 64  # an operator's name
MAX_REASON = 1000  # a refusal's reason: one line, not a document


@dataclass(frozen=True, slots=True)
class Request:
    request_id: int
    operator: str
    command: Command


@dataclass(frozen=True, slots=True)
class Answer:
    """The leader's answer to one request: accepted (step, at_s: when it takes effect) or
    refused (reason)."""

    request_id: int
    step: int | None = None
    at_s: float | None = None
    reason: str | None = None

    @property
    def accepted(self) -> bool:
        return self.reason is None


def accepted(request_id: int, record: Record) -> Answer:
    return Answer(request_id, record.step, record.at_s)


def refused(request_id: int, reason: str) -> Answer:
    """A refusal, its reason cut to one line of at most MAX_REASON characters."""
    line = " ".join(reason.split()) or "refused"
    return Answer(request_id, reason=line[:MAX_REASON])


@dataclass(frozen=True, slots=True)
class Announcement:
    index: int
    record: Record


def encode_request(r: Request) -> bytes:
    return msgpack.packb([SCHEMA_VERSION, r.request_id, r.operator, encode(r.command)])


def encode_answer(a: Answer) -> bytes:
    at = None if a.at_s is None else float(a.at_s)
    return msgpack.packb([SCHEMA_VERSION, a.request_id, a.step, at, a.reason])


def encode_announcement(a: Announcement) -> bytes:
    return msgpack.packb([SCHEMA_VERSION, a.index, record_data(a.record)])


def _request_id(v: Any) -> int:
    n = _int(v, "request_id")
    if n > MAX_REQUEST_ID:
        raise MessageError(f"request_id: beyond {MAX_REQUEST_ID}")
    return n


def _text(v: Any, name: str, most: int) -> str:
    if type(v) is not str or not v.strip() or len(v) > most or not v.isprintable():
        raise MessageError(f"{name}: expected one line of printable text (1 to {most} "
                           f"characters), got {v!r:.80}")
    return v


def decode_request(data: bytes) -> Request:
    """Parse and validate an operator's request; any deviation raises MessageError."""
    raw = versioned(data, 4, "a command request", lists=True)
    request_id = _request_id(raw[1])
    operator = _text(raw[2], "operator", MAX_NAME)
    try:
        command = decode(raw[3], "command")
    except CommandError as exc:
        raise MessageError(str(exc)) from None
    return Request(request_id, operator, command)


def decode_answer(data: bytes) -> Answer:
    """Parse and validate the leader's answer; any deviation raises MessageError."""
    raw = versioned(data, 5, "an answer")
    request_id, step, at, reason = _request_id(raw[1]), raw[2], raw[3], raw[4]
    if reason is None:
        step = _int(step, "step")
        if isinstance(at, bool) or not isinstance(at, int | float) or not math.isfinite(at):
            raise MessageError(f"at_s: expected a time in s, got {at!r}")
        return Answer(request_id, step, float(at))
    if step is not None or at is not None:
        raise MessageError("a refusal has no step and no at_s")
    return Answer(request_id, reason=_text(reason, "reason", MAX_REASON))


def decode_announcement(data: bytes) -> Announcement:
    """Parse and validate an accepted command's announcement; any deviation raises
    MessageError."""
    raw = versioned(data, 3, "an accepted command", lists=True)
    index = _int(raw[1], "index")
    try:
        record = record_of(raw[2], "record")
    except CommandError as exc:
        raise MessageError(str(exc)) from None
    return Announcement(index, record)
