"""The compact state message (common/wire/compact.py): what a neighbour's law reads survives
the single-precision layout, the body velocity it leaves out is the one over ground, and
anything else is refused."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from flotilla.common.wire.compact import (
    COMPACT_BYTES,
    decode_compact,
    encode_compact,
)
from flotilla.common.wire.messages import (
    Diagnostics,
    MessageError,
    StateMessage,
    encode,
    encode_batch,
)

DT = 0.01
MSG = StateMessage(
    3, 4242, 42.42, 1_766_400_000.123456, (812.25, -97.5, 7.1), (1.2, -0.05, 0.12),
    (0.8, 0.9, 0.12), (0.01, -0.02, 0.003), (0.001, 0.0, -0.0004),
    Diagnostics(0.5, -0.1, 0.01, 0.02, 0.0, 0.03, "hybrid", 0.05, -0.02, 0.1, 0.3, -0.4),
)


def test_it_is_tens_of_bytes_against_hundreds() -> None:
    assert COMPACT_BYTES == len(encode_compact(MSG, 1, 0)) == 82
    assert len(encode_batch([encode(MSG)])) > 2.5 * COMPACT_BYTES


def test_what_the_law_reads_survives_to_single_precision() -> None:
    got, period, seq = decode_compact(encode_compact(MSG, 5, 77), DT)
    assert (period, seq) == (5, 77)
    assert (got.vessel, got.step) == (MSG.vessel, MSG.step)
    assert got.t == MSG.step * DT
    assert got.sent_wall == MSG.sent_wall  # a double: an epoch time in floats is off by minutes
    for name in ("pose", "qd", "qdd", "qddd"):
        want = np.array(getattr(MSG, name))
        assert np.allclose(getattr(got, name), want, rtol=2**-23, atol=0.0), name
    d = got.diagnostics
    assert d is not None and d.law == "hybrid"
    assert np.allclose((d.crab, d.crab_rate, d.crab_accel), (0.1, 0.3, -0.4), rtol=2**-23)
    # a position 10 km out still holds to a millimetre
    far = decode_compact(encode_compact(MSG._replace(pose=(10_000.0004, -9_999.9996, 0.0)), 1,
                                        0), DT).message
    assert abs(far.pose[0] - 10_000.0004) < 1e-3 and abs(far.pose[1] + 9_999.9996) < 1e-3


def test_the_body_velocity_is_the_one_over_ground() -> None:
    """nu = R(theta)^T q' (Fossen 2021, eq. 2.18), computed here with a rotation matrix."""
    got = decode_compact(encode_compact(MSG, 1, 0), DT).message
    theta = np.float32(MSG.pose[2])
    c, s = math.cos(theta), math.sin(theta)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    qd = np.array(MSG.qd, dtype=np.float32).astype(float)
    assert np.allclose(got.nu, rotation.T @ qd, atol=1e-12)


def test_a_leader_without_diagnostics_goes_as_sliding_with_no_crab() -> None:
    got = decode_compact(encode_compact(MSG._replace(vessel=0, diagnostics=None), 1, 0), DT)
    d = got.message.diagnostics
    assert d is not None and (d.law, d.crab, d.crab_rate, d.crab_accel) == ("sliding", 0, 0, 0)


def _with(byte_at: int, fmt: str, value: object) -> bytes:
    data = bytearray(encode_compact(MSG, 1, 0))
    struct.pack_into(fmt, data, byte_at, value)
    return bytes(data)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (encode_compact(MSG, 1, 0)[:-1], "has 82 bytes, not 81"),
        (encode_compact(MSG, 1, 0) + b"\0", "has 82 bytes, not 83"),
        (encode_batch([encode(MSG)]), "has 82 bytes"),
        (_with(0, "<B", 2), "compact version 2"),
        (_with(1, "<B", 9), "law code 9"),
        (_with(8, "<H", 0), "period 0"),
        (_with(14, "<d", math.inf), "not a finite number"),
        (_with(22, "<f", math.nan), "not a finite number"),
        (_with(22 + 4 * 14, "<f", -math.inf), "not a finite number"),
        (_with(22, "<f", math.inf)[:26] + struct.pack("<f", -math.inf)
         + _with(22, "<f", math.inf)[30:], "not a finite number"),  # +inf and -inf at once
    ],
)
def test_anything_else_is_refused_by_name(data: bytes, message: str) -> None:
    with pytest.raises(MessageError, match=message):
        decode_compact(data, DT)
