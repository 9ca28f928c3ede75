import math

import msgpack
import numpy as np
import pytest

from flotilla.common.results.metrics import EdgeSeries, edge_metrics, settle_time
from flotilla.common.wire.messages import (
    SCHEMA_VERSION,
    Diagnostics,
    MessageError,
    RuntimeInfo,
    StateMessage,
    decode,
    decode_batch,
    encode,
    encode_batch,
)

MSG = StateMessage(
    3,
    42,
    0.42,
    1700000000.5,
    (1.0, 2.0, 0.5),
    (0.1, 0.0, 0.2),
    (0.1, 0.2, 0.3),
    (0.0, 0.1, 0.0),
    (0.0, 0.0, 0.01),
    Diagnostics(0.5, -0.1, 0.01, 0.02, 0.0, 0.03, "sliding", 0.05, -0.02, 0.1, 0.3, -0.4),
)


def test_round_trip_is_exact() -> None:
    assert decode(encode(MSG)) == MSG
    timed = MSG._replace(runtime=RuntimeInfo(2, ((1, 0.0101), (2, 0.0099)), 61.25))
    assert decode(encode(timed)) == timed
    got = decode(encode(timed)).runtime
    assert got is not None and got.send_hz == 61.25
    leader = MSG._replace(vessel=0, diagnostics=None)
    assert decode(encode(leader)) == leader


def test_the_send_rate_is_the_runtime_figures_third() -> None:
    """[deadline_misses, [[vessel, age], ...], send_hz]; given as two, it is 0 (not given)."""
    untimed = MSG._replace(runtime=RuntimeInfo(2, ((1, 0.01),)))
    assert untimed.runtime is not None and untimed.runtime.send_hz == 0.0
    assert msgpack.unpackb(encode(untimed))[11] == [2, [[1, 0.01]], 0.0]
    assert decode(encode(untimed)) == untimed
    # an integer rate is a number all the same (written by another sender): read as a float
    raw = msgpack.unpackb(encode(untimed))
    raw[11][2] = 100
    got = decode(msgpack.packb(raw)).runtime
    assert got is not None and got.send_hz == 100.0 and type(got.send_hz) is float


def _runtime_raw(runtime: object) -> bytes:
    raw = msgpack.unpackb(encode(MSG._replace(runtime=RuntimeInfo(2, ((1, 0.01),), 50.0))))
    raw[11] = runtime
    return msgpack.packb(raw)


@pytest.mark.parametrize(
    ("runtime", "match"),
    [
        ([2, [[1, 0.01]]], r"runtime: expected \[deadline_misses, .*send_hz\]"),  # schema 3's
        ([2, [[1, 0.01]], 50.0, 1.0], r"runtime: expected \[deadline_misses"),
        ([2, [[1, 0.01]], -1.0], "runtime.send_hz: expected a non-negative rate"),
        ([2, [[1, 0.01]], -1], "runtime.send_hz: expected a non-negative rate"),
        ([2, [[1, 0.01]], math.nan], "runtime.send_hz: expected a finite number"),
        ([2, [[1, 0.01]], math.inf], "runtime.send_hz: expected a finite number"),
        ([2, [[1, 0.01]], "50"], "runtime.send_hz: expected a finite number"),
        ([2, [[1, 0.01]], True], "runtime.send_hz: expected a finite number"),
        ([2, [[1, 0.01]], None], "runtime.send_hz: expected a finite number"),
        ([-2, [[1, 0.01]], 50.0], "runtime.deadline_misses"),
    ],
)
def test_bad_runtime_figures_are_rejected(runtime: object, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode(_runtime_raw(runtime))


@pytest.mark.parametrize("n", [1, 15, 16, 65535, 65536])
def test_a_batch_round_trips_at_every_msgpack_array_size(n: int) -> None:
    msgs = [MSG._replace(step=k) for k in range(n)]
    assert decode_batch(encode_batch([encode(m) for m in msgs])) == msgs


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        (encode_batch([]), "not a batch"),
        (encode(MSG), "not a batch"),  # one message is not a batch of one
        (encode_batch([encode(MSG), b"\xc0"]), "not a batch"),
        (encode_batch([encode(MSG._replace(nu=(0.0, math.inf, 0.0)))]), "nu: expected a finite"),
    ],
)
def test_bad_batches_are_rejected(payload: bytes, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode_batch(payload)


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        (b"\xc1garbage", "not msgpack"),
        (msgpack.packb({"a": 1}), "expected an array"),
        (msgpack.packb([99, *msgpack.unpackb(encode(MSG))[1:]]), "schema version 99"),
        (msgpack.packb([SCHEMA_VERSION, -1, *msgpack.unpackb(encode(MSG))[2:]]), "vessel"),
        (msgpack.packb([1, *msgpack.unpackb(encode(MSG))[1:]]), "schema version 1, expected"),
        (encode(MSG._replace(pose=(math.nan, 0.0, 0.0))), "pose: expected a finite number"),
        (encode(MSG._replace(diagnostics=MSG.diagnostics._replace(law="warp"))), "unknown law"),
    ],
)
def test_bad_messages_are_rejected(payload: bytes, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode(payload)


def test_settle_time_is_the_last_entry_below_tolerance() -> None:
    t = np.arange(6.0)
    assert settle_time(t, np.array([1.0, 0.05, 0.2, 0.05, 0.01, 0.0]), 0.1) == 3.0
    assert settle_time(t, np.array([0.0] * 6), 0.1) == 0.0
    assert settle_time(t, np.array([0.0] * 5 + [0.2]), 0.1) is None
    assert settle_time(t, np.array([0.0, np.nan, 0, 0, 0, 0]), 0.1) == 2.0


def test_final_error_is_the_maximum_over_the_window() -> None:
    t = np.arange(0.0, 10.01, 1.0)
    err = np.array([5, 4, 3, 2, 1, 0.5, 0.09, 0.08, 0.03, 0.02, 0.01])
    m = edge_metrics(EdgeSeries("1<-0", t, err, np.zeros_like(t)), 0.1, 5.0)
    assert (m.settle_time_s, m.final_error_m, m.max_error_m) == (6.0, 0.5, 5.0)
