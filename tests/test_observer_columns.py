"""The observer's reading of telemetry (observer/telemetry_columns.py, telemetry_record.py)
against the reference: decode_batch and RecordBuilder, payload by payload. Whatever a payload
is, both must take it or refuse it alike, and give the same record."""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Sequence
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flotilla.common.results.record import Links, RecordBuilder, RunRecord, message_columns
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire.messages import (
    SCHEMA_VERSION,
    Diagnostics,
    MessageError,
    RuntimeInfo,
    StateMessage,
    decode_batch,
    encode,
    encode_batch,
)
from flotilla.observer.telemetry_columns import FAST_BOUND, TelemetryColumns
from flotilla.observer.telemetry_record import TelemetryRecords

VESSELS = (0, 1, 2, 3, 4)
LINKS = ((1, 0), (2, 1), (3, 0), (4, 2), (4, 3))
IN = {f: tuple(j for i, j in LINKS if i == f) for f in VESSELS}


def message(vessel: int, step: int, law: str = "sliding", misses: int = 0,
            send_hz: float | None = None) -> StateMessage:
    """A message as a realtime vessel sends it, its values drawn from its vessel and step (its
    send rate by default too: the step rate, cut at some steps)."""
    x = vessel + step * 1e-3
    diag = None if vessel == 0 else Diagnostics(
        0.1 * x, -0.2, 0.01 * x, 0.02, -0.03, 0.04 * x, law, 0.05, -0.06, 0.07, 0.08, -0.09
    )
    ages = tuple((j, 0.01 + 1e-4 * (step % 7) + 1e-5 * j) for j in IN.get(vessel, (0,)))
    return StateMessage(
        vessel, step, step * 0.01, 1.7e9 + step * 0.01, (x, -x, 0.1 * x), (0.5, 0.0, 0.01 * x),
        (0.1, 0.2, 0.3), (0.0, 0.1, 0.0), (0.0, 0.0, 0.01), diag,
        RuntimeInfo(misses, ages,
                    (100.0 if step % 5 else 70.0 - vessel) if send_hz is None else send_hz),
    )


def batch(msgs: Sequence[StateMessage]) -> bytes:
    return encode_batch([encode(m) for m in msgs])


def raw_batch(raws: Sequence[object]) -> bytes:
    """A batch of messages given as their msgpack values (to write what encode() would not)."""
    return encode_batch([msgpack.packb(r, use_bin_type=True) for r in raws])


def raw(m: StateMessage) -> list[Any]:
    """A message as the values encode() writes, to be changed before packing."""
    out: list[Any] = msgpack.unpackb(encode(m))
    return out


def reference(payloads: Sequence[bytes]) -> tuple[RunRecord, int]:
    """The record and the count of refused payloads, as decode_batch and RecordBuilder make
    them (an integer too large for a column refuses its payload too)."""
    builder, links = RecordBuilder(VESSELS, LINKS), Links(LINKS)
    bad = 0
    for p in payloads:
        try:
            builder.add_columns(message_columns(decode_batch(p), links))
        except (MessageError, OverflowError):
            bad += 1
    return builder.take(), bad


def observed(payloads: Sequence[bytes]) -> tuple[RunRecord, int]:
    decoder = TelemetryColumns(LINKS)
    for p in payloads:
        decoder.add(p)
    return TelemetryRecords(VESSELS, LINKS).record(decoder.take()), decoder.bad


def assert_same(payloads: Sequence[bytes]) -> RunRecord:
    (want, want_bad), (got, got_bad) = reference(payloads), observed(payloads)
    assert got_bad == want_bad
    assert np.array_equal(got.steps, want.steps)
    assert np.array_equal(got.present, want.present)
    pairs = [
        (got.track.t, want.track.t), (got.track.pose, want.track.pose), (got.nu, want.nu),
        (got.diagnostics, want.diagnostics), (got.law, want.law),
    ]
    if len(want):
        assert got.runtime is not None and want.runtime is not None
        pairs += [
            (got.runtime.deadline_misses, want.runtime.deadline_misses),
            (got.runtime.link_age_s, want.runtime.link_age_s),
            (got.runtime.send_hz, want.runtime.send_hz),
        ]
    for a, b in pairs:
        assert a.shape == b.shape and a.dtype == b.dtype
        assert np.array_equal(a, b, equal_nan=True)
    return got


def test_a_simulated_run_reads_as_the_reference_reads_it(
    paper: Scenario, paper_rows: list[StateMessage]
) -> None:
    """The paper's run as realtime vessels send it: each vessel's messages in batches of any
    size, some vessels behind others, read a block at a time."""
    rng = random.Random(3)
    streams: dict[int, list[StateMessage]] = {}
    for m in paper_rows[: 600 * len(VESSELS)]:
        ages = tuple((j, 0.01 + rng.random() * 0.002) for j in IN[m.vessel])
        hz = rng.choice((100.0, 100.0, 70.0, 49.0, 4.0))
        streams.setdefault(m.vessel, []).append(
            m._replace(runtime=RuntimeInfo(m.step // 97, ages, hz))
        )
    payloads = []
    for ms in streams.values():
        behind, i = rng.random() * 50, 0
        while i < len(ms):
            n = rng.randint(1, 17)
            payloads.append((ms[i].step + behind, batch(ms[i : i + n])))
            i += n
    payloads.sort(key=lambda p: p[0])
    for start in range(0, len(payloads), 40):
        record = assert_same([p for _, p in payloads[start : start + 40]])
        assert len(record) > 0


def _replaced(m: StateMessage, at: int, value: object) -> list[object]:
    r = raw(m)
    r[at] = value
    return r


def _diag_law(m: StateMessage, law: object) -> list[object]:
    r = raw(m)
    diag = list(r[10])
    diag[6] = law
    r[10] = diag
    return r


def _runtime(m: StateMessage, runtime: object) -> list[object]:
    r = raw(m)
    r[11] = runtime
    return r


def _send_hz(m: StateMessage, value: object) -> list[object]:
    r = raw(m)
    r[11] = [*r[11][:2], value]
    return r


def _float32_t(m: StateMessage) -> bytes:
    """The message with its time written as a float32 (valid msgpack: a float all the same)."""
    b = encode(m)
    at = b.index(b"\xcb" + struct.pack(">d", m.t))
    return encode_batch([b[:at] + b"\xca" + struct.pack(">f", m.t) + b[at + 9 :]])


M = message(2, 300)
DEVIATIONS = {
    "garbage": b"not msgpack at all \xc1",
    "empty batch": encode_batch([]),
    "one message, no batch": encode(M),
    "truncated": batch([M, message(2, 301)])[:-5],
    "a byte past the end": batch([M]) + b"\x00",
    "a map": msgpack.packb({"a": 1}),
    "an integer where a float goes": raw_batch([_replaced(M, 3, 3)]),
    "a bool where a float goes": raw_batch([_replaced(M, 3, True)]),
    "NaN": batch([M._replace(pose=(math.nan, 0.0, 0.0))]),
    "infinity in a derivative": batch([M._replace(qdd=(0.0, math.inf, 0.0))]),
    "past the fast bound, still finite": batch([M._replace(nu=(FAST_BOUND * 10, 0.0, 0.0))]),
    "values whose sum overflows": batch([M._replace(pose=(1e308, 1e308, 0.0))]),
    "an unknown law": raw_batch([_diag_law(M, "drifting")]),
    "a law that is no string": raw_batch([_diag_law(M, 7)]),
    "a law that is a list": raw_batch([_diag_law(M, [1, 2])]),
    "schema version 3": raw_batch([_replaced(M, 0, 3)]),
    "schema version 2.0": raw_batch([_replaced(M, 0, float(SCHEMA_VERSION))]),
    "a negative step": raw_batch([_replaced(M, 2, -1)]),
    "a step past int64": raw_batch([_replaced(M, 2, 1 << 63)]),
    "a step as a float": raw_batch([_replaced(M, 2, 300.0)]),
    "a vessel as a string": raw_batch([_replaced(M, 1, "2")]),
    "a float32": _float32_t(M),
    "no runtime figures": batch([M._replace(runtime=None)]),
    "runtime figures on some only": batch([M, message(2, 301)._replace(runtime=None)]),
    "the leader": batch([message(0, k) for k in range(5)]),
    "a vessel outside the fleet": batch([message(9, 300)]),
    "a link age of no link": batch([M._replace(runtime=RuntimeInfo(1, ((4, 0.01),)))]),
    "sixteen link ages": batch([M._replace(runtime=RuntimeInfo(1, ((1, 0.01),) * 16))]),
    "the law changes": batch([message(2, k, law) for k, law in
                              enumerate(["sliding", "hybrid", "late", "down", "hold", "sliding"])]),
    "the step's width changes": batch([message(3, k) for k in range(120, 136)]),
    "... and again": batch([message(3, k) for k in range(250, 260)]),
    "... and past 65535": batch([message(3, k) for k in range(65530, 65540)]),
    "deadline misses past 127": batch([message(1, 400, misses=m) for m in (126, 127, 128, 300)]),
    "the send rate changes": batch([message(2, k, send_hz=hz)
                                    for k, hz in enumerate([100.0, 70.0, 49.0, 4.0, 0.0])]),
    "a send rate of -0.0": batch([message(2, 300, send_hz=-0.0)]),
    "a negative send rate": batch([message(2, 300, send_hz=-1.0)]),
    "a negative send rate, in bulk": batch([message(2, 300), message(2, 301, send_hz=-1e-300)]),
    "a NaN send rate": batch([message(2, 300, send_hz=math.nan)]),
    "an infinite send rate": batch([message(2, 300, send_hz=math.inf)]),
    "a send rate past the fast bound": batch([message(2, 300, send_hz=FAST_BOUND * 2)]),
    "a send rate as an integer": raw_batch([_send_hz(M, 100)]),
    "a send rate as a string": raw_batch([_send_hz(M, "100")]),
    "a send rate of nil": raw_batch([_send_hz(M, None)]),
    "runtime figures without a send rate": raw_batch([_runtime(M, raw(M)[11][:2])]),
    "runtime figures of four": raw_batch([_runtime(M, [*raw(M)[11], 1.0])]),
}

# refused by both ways: a send rate that is not a finite non-negative number
BAD_SEND_RATES = ("a negative send rate", "a negative send rate, in bulk", "a NaN send rate",
                  "an infinite send rate", "a send rate as a string", "a send rate of nil",
                  "runtime figures without a send rate", "runtime figures of four")


@pytest.mark.parametrize("name", list(DEVIATIONS))
def test_a_payload_that_deviates_is_taken_or_refused_as_the_reference_does(name: str) -> None:
    good = [batch([message(v, 299)]) for v in VESSELS]
    assert_same([*good, DEVIATIONS[name], batch([message(4, 302)])])


@pytest.mark.parametrize("name", BAD_SEND_RATES)
def test_a_bad_send_rate_is_refused_by_both(name: str) -> None:
    with pytest.raises(MessageError, match="runtime"):
        decode_batch(DEVIATIONS[name])
    good = batch([message(4, 302)])
    assert reference([good, DEVIATIONS[name]])[1] == 1
    record = assert_same([good, DEVIATIONS[name]])
    assert record.runtime is not None and record.runtime.send_hz[0, 4] == 100.0


def test_the_send_rates_are_each_messages() -> None:
    """Read in bulk, by the reference, and NaN where a message has no runtime figures."""
    fast = batch([message(v, 300, send_hz=10.0 * v + 0.5) for v in (1, 2, 3)])
    slow = raw_batch([_send_hz(message(4, 300), 7)])  # an integer: read by the reference
    bare = batch([message(0, 300)._replace(runtime=None)])
    record = assert_same([fast, slow, bare])
    assert record.runtime is not None
    assert np.array_equal(record.runtime.send_hz, [[np.nan, 10.5, 20.5, 30.5, 7.0]],
                          equal_nan=True)


def test_the_last_given_of_a_vessel_and_step_is_kept_whichever_way_it_was_read() -> None:
    """A message given twice is kept once, the last given: the order holds between payloads
    read here and those the reference reads (an integer where a float goes)."""
    first = message(1, 50)
    other = first._replace(pose=(9.0, 9.0, 0.0), runtime=RuntimeInfo(7, ((0, 0.5),)))
    slow = raw_batch([_replaced(other, 3, 0)])  # t an integer: read by the reference
    for payloads in ([batch([first]), slow], [slow, batch([first])],
                     [batch([first]), batch([other])]):
        record = assert_same(payloads)
        kept = (first if payloads[-1] == batch([first]) else other).pose
        assert tuple(record.track.pose[0, 1]) == kept


PAYLOADS = [
    batch([message(2, k) for k in range(300, 310)]),
    batch([message(0, k) for k in range(126, 130)]),
    batch([message(4, k, law) for k, law in enumerate(["hybrid", "sliding", "hold"])]),
]


@settings(max_examples=400, deadline=None)
@given(
    which=st.integers(0, len(PAYLOADS) - 1),
    at=st.floats(0.0, 1.0, exclude_max=True),
    byte=st.integers(0, 255),
)
def test_a_payload_with_any_byte_changed_is_read_as_the_reference_reads_it(
    which: int, at: float, byte: int
) -> None:
    payload = bytearray(PAYLOADS[which])
    payload[int(at * len(payload))] = byte
    assert_same([bytes(payload), batch([message(3, 400)])])


# what a byte of msgpack may say: fixints, nil, bools, floats, unsigned and signed integers,
# strings, arrays, maps
MARKERS = (0x00, 0x02, 0x7F, 0x80, 0x90, 0x92, 0x93, 0x9C, 0xA4, 0xA7, 0xC0, 0xC3, 0xCA, 0xCB,
           0xCC, 0xCD, 0xCE, 0xCF, 0xD0, 0xD3, 0xDC, 0xE0, 0xFF)


# a float's low mantissa bytes are its value alone: neither reader checks them (finiteness and
# FAST_BOUND are the exponent's, in the first two bytes), so a few values say what all would
LOW_MANTISSA_MARKERS = (0x00, 0xCB, 0xFF)


def low_mantissa_bytes(payload: bytes) -> set[int]:
    """The offsets of the low six bytes of every float64 of ``payload`` (msgpack as a Flotilla
    sender writes it: maps, arrays, integers, floats, strings, nil), found by walking it."""
    found: set[int] = set()

    def walk(i: int) -> int:
        b = payload[i]
        if b <= 0x7F or b >= 0xE0 or b in (0xC0, 0xC2, 0xC3):  # fixints, nil, bools
            return i + 1
        if b == 0xCB:
            found.update(range(i + 3, i + 9))
            return i + 9
        if b in (0xCC, 0xCD, 0xCE, 0xCF, 0xD0, 0xD1, 0xD2, 0xD3, 0xCA):
            return i + 1 + {0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8, 0xD0: 1, 0xD1: 2, 0xD2: 4,
                            0xD3: 8, 0xCA: 4}[b]
        if 0xA0 <= b <= 0xBF:
            return i + 1 + (b & 0x1F)
        if b == 0xD9:
            return i + 2 + payload[i + 1]
        if 0x90 <= b <= 0x9F or b == 0xDC:
            n, i = (b & 0x0F, i + 1) if b != 0xDC else (int.from_bytes(payload[i + 1:i + 3]), i + 3)
            for _ in range(n):
                i = walk(i)
            return i
        if 0x80 <= b <= 0x8F:
            i += 1
            for _ in range(2 * (b & 0x0F)):
                i = walk(i)
            return i
        raise AssertionError(f"byte {i}: marker {b:#x} not walked")

    assert walk(0) == len(payload)
    return found


def test_the_low_mantissa_bytes_are_those_of_the_floats() -> None:
    payload = batch([message(1, 5, "hybrid"), message(1, 6, "hybrid")])
    low = low_mantissa_bytes(payload)
    assert len(low) == 6 * payload.count(b"\xcb") > 0  # no other byte of it is 0xCB
    for at in low:  # a value byte, not a marker: a change there changes a float, no structure
        changed = bytearray(payload)
        changed[at] ^= 0xFF
        assert (msgpack.unpackb(bytes(changed), strict_map_key=False) != msgpack.unpackb(payload,
                strict_map_key=False))


# a link age's neighbour made a huge integer: the reference's columns cast it, and say so
@pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")
def test_every_byte_of_a_payload_changed_to_any_marker_is_read_as_the_reference_reads_it() -> None:
    """Each byte of a batch of two messages alike (a follower's, with its law and a link age),
    in turn, made each of MARKERS: the second message is only ever read in bulk. The low six
    bytes of each float (408 of the 661) are made each of LOW_MANTISSA_MARKERS only: 7 043
    payloads, not 15 203."""
    payload = batch([message(1, 5, "hybrid"), message(1, 6, "hybrid")])
    low = low_mantissa_bytes(payload)
    for at in range(len(payload)):
        for byte in LOW_MANTISSA_MARKERS if at in low else MARKERS:
            changed = bytearray(payload)
            changed[at] = byte
            assert_same([bytes(changed)])
