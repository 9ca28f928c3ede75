"""A vessel's own record of its run: every message it published, appended as it goes.

`DIR/vessels/<id>.msgs` is a msgpack stream of the wire-encoded messages, flushed every
FLUSH_EVERY messages and at exit, so a run's trajectory is complete whatever a live observer saw;
`DIR/vessels/<id>.json` holds the process's figures (link ages, deadline misses, ...).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from flotilla.agents import atomic_file
from flotilla.common.wire.messages import MessageError, StateMessage, decode

FLUSH_EVERY = 100


def log_path(out: Path, vessel: int) -> Path:
    return out / "vessels" / f"{vessel}.msgs"


def stats_path(out: Path, vessel: int) -> Path:
    return out / "vessels" / f"{vessel}.json"


class VesselLog:
    """Appends, and writes out every flush_every messages: a killed vessel loses at most the
    last flush_every - 1 steps it had taken (realtime flushes every 10 steps, 0.1 s: a write
    per step was a system call per step in every vessel process)."""

    def __init__(self, out: Path, vessel: int, flush_every: int = FLUSH_EVERY) -> None:
        path = log_path(out, vessel)
        path.parent.mkdir(parents=True, exist_ok=True)
        _drop_partial_record(path)
        self.f = path.open("ab")
        self.unflushed = 0
        self.flush_every = flush_every

    def append(self, encoded: bytes) -> None:
        self.f.write(msgpack.packb(encoded, use_bin_type=True))
        self.unflushed += 1
        if self.unflushed >= self.flush_every:
            self.f.flush()
            self.unflushed = 0

    def close(self) -> None:
        self.f.close()


def _drop_partial_record(path: Path) -> None:
    """A process killed mid-write leaves a cut record at the end: cut it off before appending."""
    if not path.exists():
        return
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(path.read_bytes())
    whole = 0
    for _ in unpacker:
        whole = unpacker.tell()
    if whole != path.stat().st_size:
        with path.open("r+b") as f:
            f.truncate(whole)


def read_log(out: Path, vessel: int) -> list[StateMessage]:
    """The messages of a vessel's log; a record cut short by a crash ends the list, a record
    that is not a message is left out (read_log_checked counts them)."""
    return read_log_checked(out, vessel).messages


# why a log record was left out (a vessel's log is a file anyone may have edited or cut)
NOT_A_MESSAGE = "not a message"  # msgpack, but not a message of the schema
UNREADABLE = "unreadable bytes"  # not msgpack from here on: the rest of the log is lost
CUT_SHORT = "cut short"  # the last record is incomplete (a process killed mid-write)


@dataclass
class LogRead:
    messages: list[StateMessage]
    bad: Counter[str] = field(default_factory=Counter)  # records left out, per reason


def read_log_checked(out: Path, vessel: int) -> LogRead:
    """The messages of a vessel's log and, per reason, how many records were left out."""
    read = LogRead([])
    for part in read_log_blocks(out, vessel):
        read.messages += part.messages
        read.bad.update(part.bad)
    return read


READ_BLOCK = 10_000  # messages decoded at a time: some 14 MB of message objects


def read_log_blocks(out: Path, vessel: int, block: int = READ_BLOCK) -> Iterator[LogRead]:
    """The vessel's log as read_log_checked reads it, `block` messages at a time, each with the
    records left out since the one before: a long log is never held whole, as bytes or as
    messages (msgpack refuses to be fed more than 100 MiB at once: an hour of realtime)."""
    try:
        f = log_path(out, vessel).open("rb")
    except FileNotFoundError:
        return
    with f:
        unpacker = msgpack.Unpacker(f, raw=False)
        read, whole = LogRead([]), 0
        while True:
            try:
                item = unpacker.unpack()
            except msgpack.OutOfData:
                if whole != f.tell():
                    read.bad[CUT_SHORT] += 1
                break
            except (ValueError, msgpack.UnpackException):  # FormatError, StackError, ExtraData
                # a msgpack stream cannot be re-synchronised after a bad byte
                read.bad[UNREADABLE] += 1
                break
            whole = unpacker.tell()
            try:
                read.messages.append(decode(item))
            except (MessageError, ValueError, TypeError, OverflowError):
                read.bad[NOT_A_MESSAGE] += 1
            if len(read.messages) >= block:
                yield read
                read = LogRead([])
        if read.messages or read.bad:
            yield read


def write_stats(out: Path, vessel: int, stats: dict[str, Any]) -> None:
    path = stats_path(out, vessel)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_file.write_text(path, json.dumps(stats, indent=2) + "\n")


def read_stats(out: Path, vessel: int) -> dict[str, Any] | None:
    """The vessel's figures; None if there are none, or they are not a JSON object (a file
    cut or edited by hand)."""
    try:
        doc = json.loads(stats_path(out, vessel).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None
