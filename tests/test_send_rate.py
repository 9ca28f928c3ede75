"""The send rate (common/link/send_rate.py), the step sets its records use
(common/results/steps.py) and what a merge makes of them (common/results/link_traffic.py)."""

from __future__ import annotations

import itertools
import random

import pytest

from flotilla.common.link.send_rate import (
    DECREASE,
    INCREASE_HZ,
    QUEUE_FULL_S,
    REPORT_EVERY_S,
    SILENT_S,
    Hearing,
    LinkReport,
    SendRate,
    budget_problem,
    decode_report,
    encode_report,
    floor_kbit_s,
    on_air_bytes,
    rate_bounds,
)
from flotilla.common.network.clock import MAX_SLEW
from flotilla.common.results.link_traffic import link_traffic, longest_silence
from flotilla.common.results.steps import StepSet

DT = 0.01


def _hear(h: Hearing, seqs: list[int], delays: list[float], t0: float = 100.0) -> None:
    for k, (seq, d) in enumerate(zip(seqs, delays, strict=True)):
        sent = t0 + k * DT
        h.heard(seq, sent, sent + d, 82)


def test_a_report_counts_what_was_sent_by_the_sequence_numbers() -> None:
    h = Hearing()
    assert h.report(0.0) is None  # nothing heard yet: nothing to say
    _hear(h, [0, 1, 3, 4, 7], [0.002] * 5)  # 2, 5 and 6 lost
    r = h.report(101.0)
    assert r is not None and (r.received, r.sent, r.bytes) == (5, 8, 5 * 82)
    assert r.loss == pytest.approx(3 / 8)
    _hear(h, [8, 9], [0.002] * 2)
    r = h.report(101.25)
    assert r is not None and (r.received, r.sent) == (2, 2) and r.loss == 0.0


def test_the_queue_is_the_delay_beyond_the_quickest_whatever_the_clocks_offset() -> None:
    """A receiver whose clock is 3 s ahead sees every delay 3 s long: the queue is what the
    messages waited beyond the quickest, the median of the period's."""
    h = Hearing()
    offset = 3.0
    _hear(h, list(range(10)), [offset + 0.002] * 10)
    r = h.report(101.0)
    assert r is not None and r.queue_s == pytest.approx(0.0, abs=1e-9)
    waits = [0.04] * 9 + [0.0]  # a filling queue
    _hear(h, list(range(10, 20)), [offset + 0.002 + w for w in waits], t0=101.0)
    r = h.report(101.25)
    assert r is not None and r.queue_s == pytest.approx(0.04, abs=1e-6)
    # one receiver step late (one long delay) is not a queue
    _hear(h, list(range(20, 30)), [offset + 0.002] * 9 + [offset + 0.2], t0=102.0)
    r = h.report(102.25)
    assert r is not None and r.queue_s < 0.001


def test_clocks_slewed_apart_as_fast_as_clock_sync_may_are_no_queue() -> None:
    """Both ends' clock sync slewing against each other at MAX_SLEW (a correction learnt after
    the start) make every delay grow 10 ms a second: the quickest forgets faster, and the
    reports never say the link is full."""
    h = Hearing()
    t, seq = 100.0, 0
    for _ in range(120):  # 30 s of report periods
        _hear(h, list(range(seq, seq + 25)),
              [0.002 + 2 * MAX_SLEW * (t + k * DT - 100.0) for k in range(25)], t0=t)
        seq, t = seq + 25, t + REPORT_EVERY_S
        r = h.report(t)
        assert r is not None and r.queue_s < QUEUE_FULL_S, (t, r)


def test_a_report_goes_over_the_wire_and_garbage_is_refused() -> None:
    r = LinkReport(20, 25, 0.0125, 1640)
    got = decode_report(encode_report(r))
    assert (got.received, got.sent, got.bytes) == (20, 25, 1640)
    assert got.queue_s == pytest.approx(0.0125)
    with pytest.raises(ValueError, match="has 17 bytes"):
        decode_report(b"\x01" * 16)
    with pytest.raises(ValueError, match="version"):
        decode_report(b"\x02" + encode_report(r)[1:])
    with pytest.raises(ValueError, match="not a delay"):
        decode_report(encode_report(r._replace(queue_s=-1.0)))


def _rate(receivers: tuple[int, ...] = (1, 3), budget: float | None = None) -> SendRate:
    return SendRate(DT, receivers, *rate_bounds(DT, 0.5, budget))


QUIET = LinkReport(25, 25, 0.001, 2050)
FULL = LinkReport(20, 25, 0.08, 1640)
LOSSY = LinkReport(13, 25, 0.001, 1066)  # half lost, no queue: a fade
NOTHING = LinkReport(0, 0, 0.0, 0)  # nothing arrived in the period


def _reports(rate: SendRate, t: float, n: int, **by_receiver: LinkReport) -> list[float]:
    """n report periods from t; each receiver (r1, r3, ...) reports what is given, QUIET by
    default; the rate after each."""
    out = []
    for _ in range(n):
        t += REPORT_EVERY_S
        for r in rate.heard_at:
            rate.hear(r, by_receiver.get(f"r{r}", QUIET), t)
        out.append(rate.update(t))
    return out


def test_it_starts_slow_and_reaches_the_step_rate_in_two_seconds() -> None:
    rate = _rate()
    assert rate.rate == rate.min_hz == 8.0 and rate.period == 13  # 12.5 steps: at most 8 Hz
    rates = _reports(rate, 0.0, 8)
    assert rates[:3] == pytest.approx([12.0, 18.0, 27.0])  # by half of itself a period
    assert rates[-1] == 100.0 and rate.period == 1


def test_a_full_link_cuts_the_rate_and_a_clear_one_brings_it_back() -> None:
    rate, t = _rate(), 0.0
    _reports(rate, t, 8)
    t += 8 * REPORT_EVERY_S
    cuts = _reports(rate, t, 16, r3=FULL)  # four seconds of a full link to vessel 3
    t += 16 * REPORT_EVERY_S
    # cut to DECREASE, and to DRAIN of what 3 was delivered (20 in 0.25 s: 80 Hz), at most
    # every other report (the last cut's queue drains), down to the floor
    assert cuts[0] == pytest.approx(min(100.0 * DECREASE, 0.85 * 80.0))
    assert cuts[1] == cuts[0]
    assert all(b <= a for a, b in itertools.pairwise(cuts))
    assert cuts[-1] == 8.0
    # clear again: back up slowly near the rate the link last filled at, then by INCREASE_HZ a
    # period, to the top
    peak = rate.peak  # the rate at the last cut
    back = _reports(rate, t, 70)
    assert back[-1] == 100.0
    for a, b in itertools.pairwise([8.0, *back]):
        if b < 100.0:
            near = 0.9 * peak < a + INCREASE_HZ <= peak / 0.9
            assert b - a == pytest.approx(INCREASE_HZ / 4 if near else INCREASE_HZ), (a, peak)


def test_a_period_in_which_nothing_arrived_is_a_full_link() -> None:
    rate = _rate()
    _reports(rate, 0.0, 8)
    assert _reports(rate, 2.0, 1, r1=NOTHING)[0] == 8.0  # delivered nothing: to the floor


def test_loss_alone_does_not_lower_the_rate() -> None:
    rate = _rate()
    assert _reports(rate, 0.0, 12, r1=LOSSY, r3=LOSSY)[-1] == 100.0


def test_the_rate_grows_only_on_every_receiver_s_report() -> None:
    """No report from receiver 3 yet (its session still coming up), or one lost: the rate stays
    where it is; once both report, it grows."""
    rate, t = _rate(), 0.0
    rate.update(t)  # the start: no one has had time to report
    for _ in range(3):
        t += REPORT_EVERY_S
        rate.hear(1, QUIET, t)
        assert rate.update(t) == 8.0
    assert _reports(rate, t, 1)[0] == pytest.approx(12.0)
    t += REPORT_EVERY_S
    t += REPORT_EVERY_S
    rate.hear(3, QUIET, t)  # 1's report lost this period
    assert rate.update(t) == pytest.approx(12.0)


def test_a_silent_receiver_is_a_full_link() -> None:
    rate, t = _rate(), 0.0
    _reports(rate, t, 8)
    t += 8 * REPORT_EVERY_S
    before = rate.rate
    heard = t
    while t - heard <= SILENT_S:
        t += REPORT_EVERY_S
        rate.hear(1, QUIET, t)
        after = rate.update(t)
    assert before == 100.0 and after == pytest.approx(before * DECREASE)  # 3 fell silent


def test_a_receiver_whose_process_ended_does_not_hold_the_others_back() -> None:
    """Receiver 3's token went away (killed, or done): its silence is no link's, and 1, which
    reports a quiet link, gets the rate climb as if 3 had never been a receiver."""
    alone, with_gone = SendRate(DT, (1,), 8.0, 100.0), SendRate(DT, (1, 3), 8.0, 100.0)
    alone.update(0.0)
    with_gone.update(0.0, alive={1})
    t = 0.0
    while t < 4 * SILENT_S:
        t += REPORT_EVERY_S
        for rate in (alone, with_gone):
            rate.hear(1, QUIET, t)
        assert with_gone.update(t, alive={1}) == alone.update(t)
    assert with_gone.rate == 100.0


def test_reports_of_a_vessel_that_is_no_receiver_change_nothing() -> None:
    rate, t = _rate(receivers=(1,)), 0.0
    _reports(rate, t, 8)
    for _ in range(8):
        t += REPORT_EVERY_S
        rate.hear(1, QUIET, t)
        rate.hear(2, FULL, t)  # vessel 2 does not hear this one
        assert rate.update(t) == 100.0


def test_the_steps_sent_follow_the_rate_exactly() -> None:
    for hz in (100.0, 50.0, 33.0, 8.0):
        rate = _rate()
        rate.rate = hz
        sent = sum(rate.due() for _ in range(1000))
        assert abs(sent - hz * 1000 * DT) <= 1, hz


def test_the_budget_caps_the_rate_and_the_floor_holds_the_receivers() -> None:
    floor, cap = rate_bounds(DT, 0.5, 32.0)
    assert floor == 8.0  # four messages per lost_after_s: never taken for lost
    assert cap == pytest.approx(32_000 / 8 / on_air_bytes())  # 32 kbit/s of 162-byte datagrams
    assert rate_bounds(DT, 0.5, None) == (8.0, 100.0)
    assert floor_kbit_s(0.5) == pytest.approx(8 * on_air_bytes() * 8 / 1000)
    assert budget_problem(floor_kbit_s(0.5) + 0.01, 0.5) is None
    problem = budget_problem(5.0, 0.5)
    assert problem is not None and "below the 10.4 kbit/s" in problem
    assert _reports(_rate(budget=32.0), 0.0, 30)[-1] == pytest.approx(cap)


def test_a_step_set_is_a_set() -> None:
    rng = random.Random(7)
    for _ in range(50):
        steps = [rng.randrange(0, 60) for _ in range(rng.randrange(0, 80))]
        s = StepSet()
        for k in steps:
            s.add(k)
        want = sorted(set(steps))
        assert list(s) == want and len(s) == len(want)
        assert all((k in s) == (k in want) for k in range(-1, 62))
        ranges = s.ranges()
        assert all(a <= b for a, b in ranges)
        assert all(b + 1 < a for (_, b), (a, _) in itertools.pairwise(ranges))
        assert list(StepSet(ranges)) == want
        other = {rng.randrange(0, 60) for _ in range(30)}
        o = StepSet()
        for k in other:
            o.add(k)
        assert list(s.minus(o)) == sorted(set(steps) - other)
        # ranges added whole, overlapping and touching, are the same set as their steps
        spans = [(a, a + rng.randrange(-1, 8)) for a in (rng.randrange(0, 60) for _ in range(9))]
        r = StepSet()
        for a, b in spans:
            r.add_range(a, b)
        want = sorted({k for a, b in spans for k in range(a, b + 1)})
        assert list(r) == want and len(r) == len(want)
        assert all(b + 1 < a for (_, b), (a, _) in itertools.pairwise(r.ranges()))


def test_a_link_s_traffic_names_what_never_arrived() -> None:
    """1 000 steps at 0.01 s; the sender sent every other step and the last, the receiver
    missed steps 100-140 of those."""
    sent_steps = StepSet()
    for k in [*range(0, 1000, 2), 999]:
        sent_steps.add(k)
    heard = StepSet()
    for k in sent_steps:
        if not 100 <= k <= 140:
            heard.add(k)
    sent = {"steps": sent_steps.ranges(), "bytes": 82 * 500, "rates": [[0.0, 100.0], [1.0, 50.0]]}
    got = link_traffic(sent, {"heard_steps": heard.ranges(), "heard_bytes": 82 * len(heard)},
                       DT, 1000 * DT)
    assert got["sent"] == 500  # to step 998: the run's last (999) is no one's to wait for
    assert got["missing"] == 21 and got["missing_steps"][:2] == [[100, 100], [102, 102]]
    assert got["longest_silence_s"] == pytest.approx(0.44)  # from step 98 to step 142
    assert got["min_rate_hz"] == 50.0
    assert got["rate_hz"] == pytest.approx(500 / 9.99, abs=0.01)
    assert got["on_air_kbit_s"] == pytest.approx(500 * on_air_bytes() * 8e-3 / 9.99, abs=0.01)
    assert longest_silence(StepSet(), 1000, DT) == pytest.approx(10.01)  # nothing: the run
    every = StepSet([[0, 998]])
    assert longest_silence(every, 999, DT) == pytest.approx(DT)  # everything: one step
    # a stats file's ranges beyond the run (or forged) are cut to it, at a range's cost
    huge = link_traffic({"steps": [[0, 1 << 40]]}, {"heard_steps": [[-5, 1 << 40]]}, DT,
                        1000 * DT)
    assert (huge["sent"], huge["heard"], huge["missing"]) == (999, 999, 0)


def test_a_slow_sender_is_fresh_for_its_period_and_predicted_by_its_age() -> None:
    """A neighbour that sends every 5th step (40 ms longer than a step between two messages)
    is fresh 40 ms longer than one that sends every step, and its message is predicted forward
    by its age though compensation is off: the sender left it that old."""
    from flotilla.common.formation.graph import Edge
    from flotilla.common.link.neighbours import FRESH, STALE, LinkPolicy, NeighbourView, predict
    from flotilla.common.wire.messages import StateMessage

    m = StateMessage(1, 0, 0.0, 0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 0.0, 0.1),
                     (0.0, 0.1, 0.0), (0.0, 0.0, 0.0), None)
    edges = (Edge(2, 1, 1.0, (1.0, 0.0, 0.0)),)
    every, slow = (NeighbourView(edges, policy=LinkPolicy(0.05, 0.5)) for _ in range(2))
    every.receive(m, 0.0)
    slow.receive(m, 0.0, gap_s=4 * DT)
    assert every.status(1, 0.06) == STALE and slow.status(1, 0.06) == FRESH
    assert slow.status(1, 0.095) == STALE
    assert every.inputs(0.03)[1][1] == m  # fresh, compensation off: as it is
    assert slow.inputs(0.03)[1][1] == predict(m, 0.03)
