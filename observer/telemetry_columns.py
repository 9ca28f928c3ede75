"""Telemetry payloads straight into columns: the observer's decoder.

A payload is a msgpack batch of state messages (common.wire.messages). The reference decoder,
decode_batch, makes a StateMessage of each message, checked field by field, and RecordBuilder
reads them back into columns: at a hundred vessels that was more than half of the observer's
CPU, most of it making and freeing Python objects.

Here the bytes are read as they are. A Flotilla sender writes every message of a given shape
(which integers take how many bytes, whether it has diagnostics, the length of its law, how many
link ages) as the same bytes at the same places: only the values differ. So add() reads the
shape of a payload's first message (a few bytes, _shape), and, when the payload's length says
every message has that shape, files the messages under it untouched. take() then reads each
shape's messages as one (messages x bytes) matrix with numpy: checks every byte that the shape
fixes (markers, lengths, the schema version), and takes the floats, integers and laws from their
columns. Whatever is not exactly a Flotilla sender's writing -- another shape than its length
says, a float that is not finite or beyond FAST_BOUND, an integer past int64, garbage -- goes to
decode_batch, whole payload by whole payload, which raises MessageError (counted in `bad`) or
gives the messages. Both ways accept the same payloads with the same values
(tests/test_observer_columns.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache, cached_property

import numpy as np

from flotilla.common.results.record import DIAGNOSTICS, Columns, Links, message_columns
from flotilla.common.wire.messages import (
    DIAGNOSTICS_FIELDS,
    LAWS,
    SCHEMA_VERSION,
    MessageError,
    decode_batch,
)

# a float read here is below this in magnitude (about 1.3e300): a message has under 50, so their
# sum (which the reference checks for overflow) is finite. Checked on the float's exponent bits.
FAST_BOUND = 2.0**997
_EXPONENT = np.uint64(0x7FF0000000000000)
_FAST_EXPONENT = np.uint64((1023 + 997) << 52)
_INT64 = (1 << 63) - 1
_UINT = {0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8}  # msgpack's unsigned integers: marker -> bytes
_FLOAT64, _NIL = 0xCB, 0xC0
_ND = len(DIAGNOSTICS)  # the floats of a message's diagnostics (its law aside)
_ND_AFTER_LAW = _ND - 6
# the diagnostics' array header: 16 fields or more take an array16 (a fixarray holds 15)
_DIAGNOSTICS_HEAD = (bytes((0x90 | DIAGNOSTICS_FIELDS,)) if DIAGNOSTICS_FIELDS < 16
                     else b"\xdc" + DIAGNOSTICS_FIELDS.to_bytes(2, "big"))
# the columns of a message, its runtime figures aside
_FIELDS = ("step", "vessel", "t", "pose", "nu", "diagnostics", "law")

# A message's shape: the width of each integer (0: a positive fixint, else its bytes after the
# marker), the length of its law (None: no diagnostics), and its runtime figures (None: none;
# else the width of its deadline misses and of each link age's neighbour; its send rate, a
# float, comes last and is the same in every shape).
Shape = tuple[int, int, int | None, tuple[int, tuple[int, ...]] | None]


@dataclass(frozen=True, eq=False)
class Telemetry:
    """Messages as columns, in the order given (runtime figures aside), and their runtime
    figures: each message's deadline misses and send rate, and the link ages they give, one
    entry an age (a matrix of messages by links would grow as the square of the fleet)."""

    columns: Columns  # deadline_misses, link_age_s and send_hz None
    deadline_misses: np.ndarray  # (n,) int64, -1 where none
    age_message: np.ndarray  # (k,) the row of the message that gives it
    age_link: np.ndarray  # (k,) the link's index
    age_s: np.ndarray  # (k,)
    send_hz: np.ndarray  # (n,) NaN where none


class TelemetryColumns:
    """Payloads in (add); every message since the last take() out (take), in the order given,
    with its runtime figures for `links`."""

    def __init__(self, links: Sequence[tuple[int, int]]) -> None:
        self.links = Links(links)
        self.bad = 0  # payloads that broke the schema
        self._clear()

    def _clear(self) -> None:
        self._payloads: list[bytes] = []
        self._first: list[int] = []  # each payload's first row
        self._runs: dict[Shape, _Run] = {}
        self._decoded: list[tuple[int, Columns]] = []  # by the reference: (first row, columns)
        self._rows = 0

    def __len__(self) -> int:
        """Payloads added since the last take()."""
        return len(self._payloads)

    def add(self, data: bytes) -> None:
        index, first = len(self._payloads), self._rows
        self._payloads.append(data)
        self._first.append(first)
        split = _split(data)
        if split is None:
            cols = self._reference(data)
            if cols is not None:
                self._decoded.append((first, cols))
                self._rows += len(cols.step)
            return
        for shape, start, n, length in split:
            run = self._runs.get(shape)
            if run is None:
                run = self._runs[shape] = _Run(shape)
            run.bytes.append(data[start : start + n * length])
            run.spans.append((index, self._rows, n))
            self._rows += n

    def take(self) -> Telemetry:
        """Every message added since the last take()."""
        payloads, first, runs, decoded, n = (
            self._payloads, self._first, self._runs, self._decoded, self._rows
        )
        self._clear()
        out = _Filling.empty(n)
        failed: set[int] = set()
        for run in runs.values():
            payload, rows = run.rows()
            ok = _read(run, out, rows, self.links)
            if not ok.all():
                failed.update(np.unique(payload[~ok]).tolist())
        valid = np.ones(n, dtype=bool)
        for i in sorted(failed):  # read again by the reference, into the payload's rows
            end = first[i + 1] if i + 1 < len(first) else n
            valid[first[i] : end] = False
            out.drop_ages(first[i], end)
            cols = self._reference(payloads[i])
            if cols is not None:
                assert len(cols.step) == end - first[i]  # the batch's own count of messages
                decoded.append((first[i], cols))
        for at, cols in decoded:
            out.put(at, cols)
            valid[at : at + len(cols.step)] = True
        return out.telemetry(valid)

    def _reference(self, data: bytes) -> Columns | None:
        try:
            return message_columns(decode_batch(data), self.links)
        except MessageError:
            pass
        except OverflowError:  # an integer past int64: valid msgpack, but no column holds it
            pass
        self.bad += 1
        return None


@dataclass(eq=False)
class _Filling:
    """Telemetry being filled in, row by row."""

    columns: Columns
    deadline_misses: np.ndarray
    send_hz: np.ndarray
    ages: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # (message, link, age) arrays

    @classmethod
    def empty(cls, n: int) -> _Filling:
        cols = Columns(
            np.zeros(n, dtype=np.int64),
            np.zeros(n, dtype=np.int64),
            np.zeros(n),
            np.zeros((n, 3)),
            np.zeros((n, 3)),
            np.full((n, _ND), np.nan),
            np.full(n, -1, dtype=np.int8),
        )
        return cls(cols, np.full(n, -1, dtype=np.int64), np.full(n, np.nan), [])

    def put(self, at: int, cols: Columns) -> None:
        """The reference's columns of a payload, at its rows."""
        rows = slice(at, at + len(cols.step))
        for name in _FIELDS:
            getattr(self.columns, name)[rows] = getattr(cols, name)
        assert (cols.deadline_misses is not None and cols.link_age_s is not None
                and cols.send_hz is not None)
        self.deadline_misses[rows] = cols.deadline_misses
        self.send_hz[rows] = cols.send_hz
        r, k = np.nonzero(~np.isnan(cols.link_age_s))
        self.ages.append((r + at, k, cols.link_age_s[r, k]))

    def drop_ages(self, start: int, end: int) -> None:
        """Forget the ages read for rows start .. end - 1."""
        self.ages = [
            (m[keep], k[keep], a[keep])
            for m, k, a in self.ages
            for keep in [(m < start) | (m >= end)]
        ]

    def telemetry(self, valid: np.ndarray) -> Telemetry:
        """The filled rows, less those not `valid` (payloads the reference refused)."""
        if self.ages:
            message, link, age = (np.concatenate(x) for x in zip(*self.ages, strict=True))
        else:
            message, link, age = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        cols, misses, send_hz = self.columns, self.deadline_misses, self.send_hz
        if not valid.all():
            kept = valid[message]
            message, link, age = (np.cumsum(valid) - 1)[message[kept]], link[kept], age[kept]
            cols = Columns(*(getattr(cols, f)[valid] for f in _FIELDS))
            misses, send_hz = misses[valid], send_hz[valid]
        return Telemetry(cols, misses, message, link, age, send_hz)


@dataclass(eq=False)
class _Run:
    """Messages of one shape, as given: their bytes, and for each piece of them the payload it
    is from, its first row and its number of messages."""

    shape: Shape
    bytes: list[bytes] = field(default_factory=list)
    spans: list[tuple[int, int, int]] = field(default_factory=list)

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The payload and the row of each message."""
        payload, first, n = np.array(self.spans, dtype=np.int64).T
        offset = np.repeat(first - (np.cumsum(n) - n), n)
        return np.repeat(payload, n), offset + np.arange(int(n.sum()))


# --- reading a payload's shapes -----------------------------------------------------------


def _split(data: bytes) -> list[tuple[Shape, int, int, int]] | None:
    """The payload's messages as runs (shape, offset, messages, bytes each), if they read as
    Flotilla's shapes; None if they do not (then it is up to the reference)."""
    try:
        n, at = _array_header(data, 0)
        if n == 0:
            return None
        shape, length = _shape(data, at)
        if len(data) - at == n * length:  # every message alike (what take() verifies)
            return [(shape, at, n, length)]
        runs = []
        for _ in range(n):  # the law, or an integer's width, changed within the payload
            shape, length = _shape(data, at)
            runs.append((shape, at, 1, length))
            at += length
        return runs if at == len(data) else None
    except (IndexError, ValueError):
        return None


def _array_header(data: bytes, at: int) -> tuple[int, int]:
    b = data[at]
    if 0x90 <= b <= 0x9F:
        return b & 0x0F, at + 1
    if b == 0xDC:
        return int.from_bytes(data[at + 1 : at + 3], "big"), at + 3
    if b == 0xDD:
        return int.from_bytes(data[at + 1 : at + 5], "big"), at + 5
    raise ValueError("not an array")


def _uint(data: bytes, at: int) -> tuple[int, int]:
    """(width, the offset after it) of an unsigned integer at `at`."""
    b = data[at]
    if b < 0x80:
        return 0, at + 1
    if b not in _UINT:
        raise ValueError("not an unsigned integer")
    return _UINT[b], at + 1 + _UINT[b]


# the bytes of t, sent_wall and the five vectors: 2 floats, 5 arrays of 3
_STATE_BYTES = 2 * 9 + 5 * (1 + 3 * 9)


def _shape(data: bytes, at: int) -> tuple[Shape, int]:
    """The shape of the message at `at` and its length in bytes, read from the few bytes that
    vary between shapes (the rest is take()'s to verify)."""
    if data[at] != 0x9C:
        raise ValueError("not a state message")
    vessel, p = _uint(data, at + 2)
    step, p = _uint(data, p)
    p += _STATE_BYTES
    law: int | None = None
    head = len(_DIAGNOSTICS_HEAD)
    if data[p:p + head] == _DIAGNOSTICS_HEAD:
        marker = data[p + head + 6 * 9]
        if marker & 0xE0 != 0xA0:
            raise ValueError("not a law")
        law = marker & 0x1F
        p += head + 6 * 9 + 1 + law + _ND_AFTER_LAW * 9
    elif data[p] == _NIL:
        p += 1
    else:
        raise ValueError("not diagnostics")
    runtime = None
    if data[p] == 0x93:
        misses, p = _uint(data, p + 1)
        if data[p] & 0xF0 != 0x90:  # a fixarray: under 16 link ages
            raise ValueError("not link ages")
        k, p = data[p] & 0x0F, p + 1
        widths = []
        for _ in range(k):
            if data[p] != 0x92:
                raise ValueError("not a link age")
            w, p = _uint(data, p + 1)
            widths.append(w)
            p += 9
        p += 9  # the send rate
        runtime = (misses, tuple(widths))
    elif data[p] == _NIL:
        p += 1
    else:
        raise ValueError("not runtime figures")
    return (vessel, step, law, runtime), p - at


# --- reading one shape's messages ---------------------------------------------------------


@dataclass
class _Layout:
    """Where a shape's bytes are: those it fixes (and their values), the positive fixints,
    the floats (in message order), the integers (offset, width) and the law."""

    length: int = 0
    fixed: list[int] = field(default_factory=list)
    values: list[int] = field(default_factory=list)
    fixints: list[int] = field(default_factory=list)
    floats: list[int] = field(default_factory=list)
    ints: list[tuple[int, int]] = field(default_factory=list)  # vessel, step, misses, links
    law: tuple[int, int] | None = None

    @cached_property
    def checks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The bytes to check (offsets), the bits of each that count, and what they must be:
        the bytes the shape fixes, whole; the top bit of a positive fixint, clear."""
        at = np.array(self.fixed + self.fixints, dtype=np.int64)
        mask = np.array([0xFF] * len(self.fixed) + [0x80] * len(self.fixints), dtype=np.uint8)
        want = np.array(self.values + [0] * len(self.fixints), dtype=np.uint8)
        return at, mask, want

    @cached_property
    def float_runs(self) -> list[tuple[int, int]]:
        """The floats as runs of adjacent ones (9 bytes apart): (offset, count)."""
        runs: list[tuple[int, int]] = []
        for at in self.floats:
            if runs and runs[-1][0] + 9 * runs[-1][1] == at:
                runs[-1] = (runs[-1][0], runs[-1][1] + 1)
            else:
                runs.append((at, 1))
        return runs

    def byte(self, value: int) -> None:
        self.fixed.append(self.length)
        self.values.append(value)
        self.length += 1

    def uint(self, width: int) -> None:
        if width == 0:
            self.fixints.append(self.length)
        else:
            self.byte({1: 0xCC, 2: 0xCD, 4: 0xCE, 8: 0xCF}[width])
        self.ints.append((self.length, width))
        self.length += width if width else 1

    def float(self, count: int = 1) -> None:
        for _ in range(count):
            self.byte(_FLOAT64)
            self.floats.append(self.length)
            self.length += 8


@cache
def _layout(shape: Shape) -> _Layout:
    """The bytes of a message of `shape`, as encode() writes them."""
    vessel, step, law, runtime = shape
    out = _Layout()
    out.byte(0x9C)
    out.byte(SCHEMA_VERSION)
    out.uint(vessel)
    out.uint(step)
    out.float(2)
    for _ in range(5):
        out.byte(0x93)
        out.float(3)
    if law is None:
        out.byte(_NIL)
    else:
        for b in _DIAGNOSTICS_HEAD:
            out.byte(b)
        out.float(6)
        out.byte(0xA0 | law)
        out.law = (out.length, law)
        out.length += law
        out.float(_ND_AFTER_LAW)
    if runtime is None:
        out.byte(_NIL)
    else:
        misses, widths = runtime
        out.byte(0x93)
        out.uint(misses)
        out.byte(0x90 | len(widths))
        for w in widths:
            out.byte(0x92)
            out.uint(w)
            out.float()
        out.float()  # the send rate
    return out


def _read(run: _Run, fill: _Filling, rows: np.ndarray, links: Links) -> np.ndarray:
    """Fill the run's `rows` with its messages; which of them read as a Flotilla sender's
    (the others' rows hold garbage)."""
    out = fill.columns
    lay = _layout(run.shape)
    buf = b"".join(run.bytes)
    n = len(buf) // lay.length

    def column(at: int, dtype: str, count: int = 1, stride: int = 0) -> np.ndarray:
        """The values at byte `at` of every message (`count` of them, `stride` apart)."""
        return np.ndarray((n, count), dtype, buf, at, (lay.length, stride))

    checked, mask, want = lay.checks
    ok = (column(0, "u1", lay.length, 1)[:, checked] & mask == want).all(axis=1)
    floats = np.concatenate(
        [column(at, ">f8", c, 9) for at, c in lay.float_runs], axis=1, dtype=np.float64
    )
    ok &= ((floats.view(np.uint64) & _EXPONENT) < _FAST_EXPONENT).all(axis=1)
    ints = np.concatenate(
        [column(at, f">u{w}" if w else "u1") for at, w in lay.ints], axis=1, dtype=np.uint64
    )
    if any(w == 8 for _, w in lay.ints):
        ok &= (ints <= _INT64).all(axis=1)
    ints = ints.astype(np.int64)
    out.vessel[rows], out.step[rows] = ints[:, 0], ints[:, 1]
    out.t[rows] = floats[:, 0]
    out.pose[rows], out.nu[rows] = floats[:, 2:5], floats[:, 5:8]
    if lay.law is not None:
        at, length = lay.law
        code = _law_codes(column(at, f"S{length}")[:, 0], length)
        ok &= code >= 0
        out.law[rows] = code
        out.diagnostics[rows] = floats[:, 17:17 + _ND]
    if run.shape[3] is not None:
        fill.deadline_misses[rows] = ints[:, 2]
        send_hz = floats[:, -1]  # the message's last float
        ok &= send_hz >= 0.0  # -0.0 too, as the reference has it
        fill.send_hz[rows] = send_hz
        k = len(run.shape[3][1])
        if k:
            neighbour, age = ints[:, 3:], floats[:, -1 - k : -1]
            link = links.find(np.repeat(ints[:, 0], k), neighbour.ravel()).reshape(-1, k)
            r, j = np.nonzero(link >= 0)
            fill.ages.append((rows[r], link[r, j], age[r, j]))
    return ok


def _law_codes(text: np.ndarray, length: int) -> np.ndarray:
    """Each law (bytes of `length`) as its index in LAWS; -1 for none."""
    code = np.full(len(text), -1, dtype=np.int8)
    for i, law in enumerate(LAWS):
        if len(law) == length:
            code[text == law.encode()] = i
    return code
