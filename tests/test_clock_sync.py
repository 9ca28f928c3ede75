"""The clock exchange between a realtime vessel and the coordinator (common.network.clock,
common.wire.clock), its summary (launch.results.clocks), and the fleet's time base on one host.

The estimator is checked against clocks simulated here (a known offset and drift, one-way delays
drawn at random, each way its own) and against an independent fit of the same exchanges
(numpy.polyfit); the bounds that keep a forged reply from moving a vessel's time base far, as
properties. The network lab's runs with skewed clocks are tests/test_hosts.py's.
"""

from __future__ import annotations

import json
import math
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flotilla.common.network import clock
from flotilla.common.network.clock import (
    MAX_CORRECTION_S,
    MAX_SLEW,
    Estimate,
    Exchange,
    TimeBase,
    estimate,
    exchange_problem,
    good_exchanges,
    smallest_correction,
    tolerance_s,
    warning,
)
from flotilla.common.wire.clock import (
    ClockReply,
    ClockReport,
    ClockRequest,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
)
from flotilla.common.wire.messages import SCHEMA_VERSION, MessageError
from flotilla.launch.results.clocks import clock_lines, clock_summary, usable_clock
from tests.cli_helpers import flotilla, variant


def simulated(offset: float, drift: float, n: int, every: float, rng: random.Random,
              base_delay: float = 0.3e-3, queue: float = 2e-3, t0: float = 1000.0,
              ) -> list[Exchange]:
    """n exchanges every `every` s of the vessel's true time from t0: the coordinator's clock is
    the vessel's plus offset + drift * (t - t0); each way a base delay plus an exponential
    queueing delay of mean `queue`, drawn apart; the coordinator holds each request up to 1 ms."""
    def server(t: float) -> float:
        return t + offset + drift * (t - t0)

    out = []
    for i in range(n):
        t1 = t0 + i * every
        there = base_delay + rng.expovariate(1.0 / queue)
        hold = rng.uniform(0.0, 1e-3)
        back = base_delay + rng.expovariate(1.0 / queue)
        t2 = server(t1 + there)
        t3 = server(t1 + there + hold)
        out.append(Exchange(t1, t2, t3, t1 + there + hold + back))
    return out


def test_an_exchange_s_offset_and_round_trip_by_hand() -> None:
    # the coordinator 100 ms ahead; 2 ms there, 5 ms held, 4 ms back
    e = Exchange(t1=10.0, t2=10.102, t3=10.107, t4=10.011)
    assert e.offset == pytest.approx(0.099)  # ((0.102) + (0.096)) / 2: off by half of 2 - 4
    assert e.round_trip == pytest.approx(0.006)
    assert e.at == pytest.approx(10.0055)
    assert exchange_problem(e) is None


@given(offset=st.floats(-5.0, 5.0), there=st.floats(0.0, 0.4), back=st.floats(0.0, 0.4),
       hold=st.floats(0.0, 0.1))
def test_the_true_offset_is_within_half_the_round_trip(offset: float, there: float, back: float,
                                                       hold: float) -> None:
    """NTP's bound, whatever the asymmetry: |measured - true| <= round trip / 2."""
    t1 = 100.0
    e = Exchange(t1, t1 + there + offset, t1 + there + hold + offset, t1 + there + hold + back)
    assert abs(e.offset - offset) <= e.round_trip / 2.0 + 1e-9
    assert e.round_trip == pytest.approx(there + back, abs=1e-9)


@pytest.mark.parametrize(("offset", "drift"), [(0.005, 0.0), (0.05, 0.0), (-0.5, 0.0),
                                               (0.02, 1e-3), (-0.03, -2e-4)])
def test_the_estimate_finds_a_simulated_offset_and_drift(offset: float, drift: float) -> None:
    rng = random.Random(7)
    # 10 before the start at 20 Hz, then one a second for 30 s (agents.clock_sync's pace)
    ex = simulated(offset, drift, 10, 0.05, rng) + simulated(
        offset + drift * 0.5, drift, 30, 1.0, rng, t0=1000.5)
    est = estimate(ex)
    assert est is not None
    truth = offset + drift * (est.at - 1000.0)
    assert abs(est.offset - truth) <= est.uncertainty  # within the bound it claims
    assert abs(est.offset - truth) < 0.3e-3  # and much closer: the good exchanges agree
    assert est.drift == pytest.approx(drift, abs=20e-6)
    assert est.exchanges == clock.KEEP and est.used >= 3


def test_the_estimate_is_the_least_squares_line_through_the_good_exchanges() -> None:
    """Against numpy.polyfit of the same exchanges, chosen by the min-delay filter computed
    here again from its definition."""
    rng = random.Random(3)
    ex = simulated(0.2, 5e-4, 40, 0.5, rng, queue=0.6e-3)
    recent = ex[-clock.KEEP:]
    best = min(e.round_trip for e in recent)
    limit = best + max(clock.DELAY_MARGIN_S, clock.DELAY_MARGIN * best)
    good = [e for e in recent if e.round_trip <= limit]
    assert good == good_exchanges(recent) and 3 <= len(good) < len(recent)
    ts = np.array([e.at for e in good])
    slope, intercept = np.polyfit(ts - ts.mean(), [e.offset for e in good], 1)
    est = estimate(ex)
    assert est is not None
    assert est.drift == pytest.approx(slope, rel=1e-9)
    assert est.offset == pytest.approx(intercept + slope * (ts.max() - ts.mean()), abs=1e-12)
    assert est.uncertainty == pytest.approx(best / 2.0)


def test_over_a_short_span_no_drift_is_fitted() -> None:
    ex = simulated(0.05, 1e-3, 10, 0.05, random.Random(1))
    est = estimate(ex)
    assert est is not None and est.drift == 0.0
    assert est.offset == pytest.approx(0.05, abs=1e-3)
    assert estimate([]) is None


def test_a_queue_one_way_is_filtered_out() -> None:
    """Exchanges whose request waited (here 40 ms, every other one) err by half the wait; the
    min-delay filter leaves them out."""
    rng = random.Random(5)
    ex = simulated(0.01, 0.0, 20, 0.05, rng, queue=1e-4)
    slow = [Exchange(e.t1, e.t2 + 0.04, e.t3 + 0.04, e.t4 + 0.04) if i % 2 else e
            for i, e in enumerate(ex)]
    est = estimate(slow)
    assert est is not None and est.used <= 10
    assert est.offset == pytest.approx(0.01, abs=0.5e-3)


@pytest.mark.parametrize(("e", "why"), [
    (Exchange(1.0, 2.0, 2.0, math.nan), "finite"),
    (Exchange(1.0, 2.0, 2.0, 0.5), "before its request"),
    (Exchange(1.0, 2.0, 1.9, 1.1), "before its request"),
    (Exchange(1.0, 2.0, 2.5, 1.1), "round trip"),  # held longer than the round trip
    (Exchange(1.0, 2.0, 2.0, 3.5), "round trip"),  # 2.5 s
])
def test_an_exchange_that_cannot_have_taken_place(e: Exchange, why: str) -> None:
    problem = exchange_problem(e)
    assert problem is not None and why in problem


def test_the_smallest_correction() -> None:
    assert smallest_correction(0.004, 0.005) == 0.0  # 0 is within the bound: no correction
    assert smallest_correction(-0.004, 0.005) == 0.0
    assert smallest_correction(0.05, 0.001) == pytest.approx(0.049)
    assert smallest_correction(-0.05, 0.001) == pytest.approx(-0.049)
    assert smallest_correction(7.0, 0.001) == MAX_CORRECTION_S
    assert smallest_correction(-7.0, 0.001) == -MAX_CORRECTION_S


@given(true=st.floats(-2.0, 2.0), err=st.floats(-1.0, 1.0), u=st.floats(0.0, 1.0))
def test_a_correction_never_leaves_a_clock_further_off_than_none(true: float, err: float,
                                                                 u: float) -> None:
    """Whatever the asymmetry (the measurement within its bound u of the truth), the
    correction leaves a vessel no further from the coordinator than it was, and stays within
    MAX_CORRECTION_S."""
    measured = true + max(-u, min(u, err))
    c = smallest_correction(measured, u)
    assert abs(c) <= MAX_CORRECTION_S
    assert abs(true - c) <= abs(true) + 1e-12


def _est(offset: float, at: float = 0.0, u: float = 1e-4, drift: float = 0.0) -> Estimate:
    return Estimate(offset, u, drift, at, 10, 5)


def test_the_time_base_jumps_once_then_slews() -> None:
    tb = TimeBase()
    assert tb.update(0.0, None) == 0.0  # no estimate: the vessel's own clock
    assert tb.update(1.0, _est(0.05)) == pytest.approx(0.0499)  # the first, whole
    # a later estimate 100 ms further: approached at MAX_SLEW
    assert tb.update(2.0, _est(0.15)) == pytest.approx(0.0499 + MAX_SLEW)
    assert tb.update(2.01, _est(0.15)) == pytest.approx(0.0499 + MAX_SLEW * 1.01)
    assert tb.lowest == pytest.approx(0.0499) and tb.highest == pytest.approx(tb.correction)
    off = TimeBase(correct=False)
    assert off.update(1.0, _est(0.3)) == 0.0


def test_a_first_estimate_after_the_first_step_is_slewed_in() -> None:
    """A vessel that waited for an estimate in vain steps on its own clock: one that comes
    later moves its running schedule at MAX_SLEW, not in a jump of up to MAX_CORRECTION_S."""
    tb = TimeBase()
    assert tb.update(10.0, None, stepping=True) == 0.0
    assert tb.update(12.0, _est(0.3), stepping=True) == pytest.approx(2.0 * MAX_SLEW)
    assert tb.update(13.0, _est(0.3), stepping=True) == pytest.approx(3.0 * MAX_SLEW)


@given(st.lists(st.tuples(st.floats(0.0, 5.0), st.floats(-1e6, 1e6)), min_size=1, max_size=30))
def test_forged_estimates_move_the_time_base_within_its_bounds(
    forged: list[tuple[float, float]]
) -> None:
    """Whatever the replies say (each estimate forged), the correction stays within
    MAX_CORRECTION_S, and after the first it moves at most MAX_SLEW per second."""
    tb = TimeBase()
    own = 100.0
    previous = None
    for gap, offset in forged:
        own += gap
        c = tb.update(own, _est(offset, at=own))
        assert abs(c) <= MAX_CORRECTION_S + 1e-12
        if previous is not None:
            assert abs(c - previous) <= MAX_SLEW * gap + 1e-12
        previous = c


# -- the wire --------------------------------------------------------------------------------


def test_requests_and_replies_round_trip() -> None:
    r = ClockRequest(2**63 - 1, 1.5e9, ClockReport(-0.5, 2e-4, 1e-5, -0.4998, 31))
    assert decode_request(encode_request(r)) == r
    assert decode_request(encode_request(r._replace(report=None))).report is None
    reply = ClockReply(12, 1.5e9, 1.5e9 + 1e-4)
    assert decode_reply(encode_reply(reply)) == reply


@pytest.mark.parametrize("raw", [
    [SCHEMA_VERSION, -1, 1.0, 2.0],  # negative nonce
    [SCHEMA_VERSION, 2**63 + 5, 1.0, 2.0],  # beyond 63 bits
    [SCHEMA_VERSION, True, 1.0, 2.0],
    [SCHEMA_VERSION, 1, 2.0, 1.0],  # sent before it arrived
    [SCHEMA_VERSION, 1, float("nan"), 1.0],
    [SCHEMA_VERSION, 1, 1.0, float("inf")],
    [SCHEMA_VERSION, 1, 1.0],
    [SCHEMA_VERSION + 1, 1, 1.0, 2.0],
    "not a reply",
])
def test_a_malformed_reply_is_refused(raw: object) -> None:
    import msgpack

    with pytest.raises(MessageError):
        decode_reply(msgpack.packb(raw))


@pytest.mark.parametrize("report", [
    [1e7, 0.0, 0.0, 0.0, 1],  # an offset of 115 days
    [0.0, -1.0, 0.0, 0.0, 1],  # a negative uncertainty
    [0.0, 0.0, 2.0, 0.0, 1],  # a drift of 200 %
    [0.0, 0.0, 0.0, 0.0, -1],
    [0.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, float("nan"), 1],
])
def test_a_malformed_request_is_refused(report: list[float]) -> None:
    import msgpack

    with pytest.raises(MessageError):
        decode_request(msgpack.packb([SCHEMA_VERSION, 1, 1.0, report]))


# -- the warnings and the summary -----------------------------------------------------------


def _report(offset: float, u: float = 2e-4, correction: float | None = None) -> ClockReport:
    c = smallest_correction(offset, u) if correction is None else correction
    return ClockReport(offset, u, 0.0, c, 20)


def test_what_calls_for_a_warning() -> None:
    dt = 0.01
    assert tolerance_s(dt) == pytest.approx(0.025)
    assert warning(3, _report(0.005), dt) is None
    assert warning(3, _report(-0.02), dt) is None
    w = warning(3, _report(0.05), dt)
    assert w is not None and "vessel 3's clock is 50.0 ms behind" in w and "25 ms" in w
    assert "corrected to 0.2 ms" in w
    w = warning(2, _report(-0.5), dt)
    assert w is not None and "500.0 ms ahead of" in w and "corrected" in w
    w = warning(1, _report(0.8), dt)
    assert w is not None and "300 ms remain" in w and "reject" in w
    assert warning(4, _report(0.001, u=0.04), dt) is None  # nothing says it is off
    w = warning(4, _report(0.05, u=0.05), dt)  # a 100 ms link one way: 50 +- 50 ms
    assert w is not None and "known too loosely" in w and "100 ms" in w
    assert "corrected by what is certain only, 0.0 ms" in w
    w = warning(4, _report(0.05, correction=0.0), dt)
    assert w is not None and "uncorrected" in w


def _stats(offsets: dict[int, float | None]) -> dict[int, dict[str, object]]:
    out: dict[int, dict[str, object]] = {}
    for v, off in offsets.items():
        c = 0.0 if off is None else smallest_correction(off / 1e3, 2e-4) * 1e3
        out[v] = {"clock_sync": {
            "corrected": True, "exchanges": 0 if off is None else 25, "bad_replies": 0,
            "offset_ms": off, "uncertainty_ms": None if off is None else 0.2,
            "drift_ppm": None if off is None else 1.0, "correction_ms": c,
            "correction_min_ms": c, "correction_max_ms": c, "first_reply_s": 0.05,
        }}
    return out


def test_the_summary_of_clocks_within_the_tolerance() -> None:
    doc = {"clocks": clock_summary(_stats({0: 0.01, 1: 5.0, 2: -3.0}), 0.01)}
    c = doc["clocks"]
    assert c["warnings"] == [] and c["largest_offset_ms"] == 5.0
    assert c["largest_residual_ms"] == pytest.approx(0.2)
    assert clock_lines(doc) == [
        "clocks: every vessel's within 5.0 ms of the coordinator's (the schedule tolerates "
        "25 ms)"]


def test_the_summary_warns_of_each_clock_beyond_it() -> None:
    stats = _stats({0: 0.01, 1: 500.0, 2: None})
    stats[3] = {"clock_sync": {"corrected": "yes"}}
    doc = {"clocks": clock_summary(stats, 0.01)}
    lines = clock_lines(doc)
    assert lines[0].startswith("clocks (the coordinator's minus each vessel's")
    assert "  vessel 1: +500.0 ms +- 0.2 ms, drift +1 ppm, corrected by +499.8 ms (25 " \
           "exchanges)" in lines
    assert "  vessel 2: no reply from the coordinator" in lines
    warnings = [x for x in lines if x.startswith("warning: ")]
    assert len(warnings) == 3, lines
    assert any("vessel 3's clock figures are unusable" in w for w in warnings)
    assert any("vessel 2 heard no coordinator" in w for w in warnings)
    assert any("vessel 1's clock is 500.0 ms behind" in w for w in warnings)
    assert "3" not in doc["clocks"]["vessels"]


@pytest.mark.parametrize("bad", [
    None, [], {"corrected": 1, "exchanges": 1, "bad_replies": 0},
    {"corrected": True, "exchanges": -1, "bad_replies": 0},
    {"corrected": True, "exchanges": 1, "bad_replies": 0, "offset_ms": float("inf")},
    {"corrected": True, "exchanges": 1, "bad_replies": 0, "offset_ms": "5"},
    {"corrected": True, "exchanges": 1, "bad_replies": 0, "drift_ppm": 1e12},
    {"corrected": True, "exchanges": 1, "bad_replies": 0, "offset_ms": 3.0,
     "uncertainty_ms": 0.1, "drift_ppm": None, "correction_ms": 0.0},
])
def test_unusable_clock_figures(bad: object) -> None:
    assert not usable_clock(bad)


@pytest.mark.slow
@pytest.mark.serial
def test_a_realtime_fleet_on_one_host_measures_its_clocks(tmp_path: Path) -> None:
    """On one machine every vessel's clock is the coordinator's: each measures an offset within
    its uncertainty of 0, corrects nothing, and the summary says so."""
    scenario = variant(tmp_path, "paper", duration=2.0)
    r = flotilla("run", str(scenario), "--clock", "realtime", "--out", str(tmp_path / "run"),
                 "--viewer", "none", "--no-recording", "--quiet", timeout=120)
    assert r.returncode in (0, 1), r.stderr
    assert "clocks: every vessel's within" in r.stdout, r.stdout
    clocks = json.loads((tmp_path / "run" / "metrics.json").read_text())["clocks"]
    assert set(clocks["vessels"]) == {"0", "1", "2", "3", "4"} and clocks["warnings"] == []
    for c in clocks["vessels"].values():
        assert c["exchanges"] >= 5 and c["bad_replies"] == 0, c
        assert abs(c["offset_ms"]) <= c["uncertainty_ms"] + 0.5, c
        assert c["correction_ms"] == 0.0 and c["uncertainty_ms"] < 5.0, c


class _Pub:
    def __init__(self, sent: list[tuple[str, bytes]], key: str) -> None:
        self.sent, self.key = sent, key

    def put(self, payload: bytes) -> None:
        self.sent.append((self.key, payload))


class _Session:
    """What the clock server asks of a Zenoh session: publishers, and one subscription whose
    callback the test calls as Zenoh's thread would."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []
        self.on_sample: Any = None

    def declare_publisher(self, key: str, **_: object) -> _Pub:
        return _Pub(self.sent, key)

    def declare_subscriber(self, key: str, callback: Any) -> None:
        self.on_sample = callback


def test_a_vessel_that_floods_its_clock_key_crowds_no_other_out() -> None:
    """The server queues one request a vessel at most (an honest vessel awaits its reply before
    it asks again): 1000 of vessel 3's, sent before the server's thread takes any, leave room
    for vessel 1's, which is answered; a key of no vessel of the fleet is dropped."""
    from flotilla.launch.fleet.clock_server import ClockServer

    session = _Session()
    server = ClockServer(session, "f", [0, 1, 3], 0.01)  # type: ignore[arg-type]
    server._queue.put_nowait(None)  # stop its thread first: the queue is then read here
    server._thread.join(1.0)
    server._queued.clear()
    request = encode_request(ClockRequest(7, 1.0, None))
    for _ in range(1000):
        server._on_request("flotilla/f/3/clock", request)
    server._on_request("flotilla/f/1/clock", request)
    server._on_request("flotilla/f/9/clock", request)
    queued = []
    while not server._queue.empty():
        item = server._queue.get_nowait()
        assert item is not None
        queued.append(item[1])
    assert queued == ["flotilla/f/3/clock", "flotilla/f/1/clock"]
    assert server.bad == 999 + 1
