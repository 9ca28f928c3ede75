"""Impairments and the neighbour policy, as pure functions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flotilla.common.control.reference import LemniscatePath
from flotilla.common.formation.graph import LEADER, Edge
from flotilla.common.link.impairments import Burst, Jitter, LinkChannel, LinkImpairment
from flotilla.common.link.neighbours import (
    FRESH,
    JERK_MEMORY_S,
    LOST,
    SMALL_TURN,
    STALE,
    LinkPolicy,
    NeighbourView,
    predict,
)
from flotilla.common.wire.messages import StateMessage


def deliveries(imp: LinkImpairment, n: int = 20000, seed: int = 1) -> list[list[float]]:
    ch = LinkChannel((imp,), seed, 2, 1)
    return [ch.deliveries(k * 0.01) for k in range(n)]


def test_same_seed_same_faults_other_seed_other_faults() -> None:
    imp = LinkImpairment(delay_ms=20, jitter=Jitter("normal", 5), loss=0.2, duplicate=0.1,
                         reorder=0.1, reorder_ms=30, burst=Burst(0.05, 0.3))
    assert deliveries(imp, 500, 7) == deliveries(imp, 500, 7)
    assert deliveries(imp, 500, 7) != deliveries(imp, 500, 8)
    other_link = LinkChannel((imp,), 7, 3, 1)
    assert [other_link.deliveries(k * 0.01) for k in range(500)] != deliveries(imp, 500, 7)


def test_random_loss_rate() -> None:
    lost = sum(not d for d in deliveries(LinkImpairment(loss=0.3)))
    assert lost / 20000 == pytest.approx(0.3, abs=0.015)


def test_gilbert_elliott_bursts() -> None:
    d = deliveries(LinkImpairment(burst=Burst(p_enter=0.02, p_exit=0.25)))
    runs, run = [], 0
    for x in d:
        if not x:
            run += 1
        elif run:
            runs.append(run)
            run = 0
    # stationary loss share p_enter / (p_enter + p_exit); mean burst length 1 / p_exit
    assert sum(runs) / len(d) == pytest.approx(0.02 / 0.27, abs=0.01)
    assert sum(runs) / len(runs) == pytest.approx(4.0, rel=0.15)


@pytest.mark.parametrize("kind", ["uniform", "normal", "exponential"])
def test_delay_and_jitter(kind: str) -> None:
    d = [x[0] for x in deliveries(LinkImpairment(delay_ms=50, jitter=Jitter(kind, 10)), 5000)]
    assert min(d) >= 0.050
    mean_extra = sum(d) / len(d) - 0.050
    expected = {"uniform": 0.005, "normal": 0.010 * math.sqrt(2 / math.pi), "exponential": 0.010}
    assert mean_extra == pytest.approx(expected[kind], rel=0.1)


def test_duplication_and_windows() -> None:
    d = deliveries(LinkImpairment(duplicate=0.25))
    assert sum(len(x) == 2 for x in d) / len(d) == pytest.approx(0.25, abs=0.015)
    cut = LinkChannel((LinkImpairment(loss=1.0, from_s=1.0, until_s=2.0),), 0, 2, 1)
    assert [bool(cut.deliveries(t)) for t in (0.99, 1.0, 1.5, 1.99, 2.0)] == [
        True, False, False, False, True]


def msg(step: int, t: float, x: float = 0.0) -> StateMessage:
    z = (0.0, 0.0, 0.0)
    return StateMessage(1, step, t, 0.0, (x, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 2.0, 0.0),
                        (0.0, 0.0, 6.0), z, None)


EDGES = (Edge(2, 1, 0.5, (1.0, 0.0, 0.0)), Edge(2, 3, 0.5, (-1.0, 0.0, 0.0)))


def test_statuses_reweighting_and_hold() -> None:
    view = NeighbourView(EDGES, policy=LinkPolicy(stale_after_s=0.05, lost_after_s=0.5))
    edges, inbox, st = view.inputs(0.0)
    assert (edges, inbox, st) == ((), {}, {1: LOST, 3: LOST})  # never heard: hold
    view.receive(msg(0, 0.0), 0.0)
    view.receive(msg(0, 0.0)._replace(vessel=3), 0.0)
    view.release(0.0)
    assert view.inputs(0.0)[2] == {1: FRESH, 3: FRESH}
    assert view.inputs(0.0)[0] == EDGES  # all there: the weights as configured
    view.receive(msg(10, 0.1), 0.1)  # vessel 3 goes quiet
    view.release(0.3)
    assert view.status(3, 0.3) == STALE
    edges, inbox, st = view.inputs(0.6)
    assert st == {1: STALE, 3: LOST}
    assert [(e.neighbour, e.weight) for e in edges] == [(1, 1.0)]  # re-weighted to sum 1
    # a stale neighbour is extrapolated by its age
    assert inbox[1].pose[0] == pytest.approx(predict(msg(10, 0.1), 0.5).pose[0])
    # the liveliness token going away makes a neighbour lost at once
    assert view.inputs(0.1, alive={3})[2][1] == LOST


def test_out_of_order_messages_are_dropped() -> None:
    view = NeighbourView(EDGES[:1])
    view.receive(msg(5, 0.05), 0.05)
    view.receive(msg(4, 0.04), 0.06)  # overtaken
    view.release(0.1)
    assert view.links[1].newest.step == 5
    assert view.counters[1].out_of_order == 1


def test_lockstep_delays_count_in_whole_steps() -> None:
    ch = {1: LinkChannel((LinkImpairment(delay_ms=43),), 0, 2, 1)}
    view = NeighbourView(EDGES[:1], ch, quantum=0.01)
    view.receive(msg(0, 0.0), 0.0)
    view.release(0.039)
    assert view.links[1].newest is None
    view.release(0.04)
    assert view.links[1].newest is not None  # 43 ms -> 4 steps


def test_prediction_is_exact_on_a_line_at_constant_acceleration() -> None:
    # x(t) = t + t^2, no turn: the model's jerk is zero
    p = predict(msg(0, 0.0)._replace(qd=(1.0, 0.0, 0.0), qdd=(2.0, 0.0, 0.0),
                                     qddd=(6.0, 0.0, 0.0)), 0.3)
    assert p.pose[0] == pytest.approx(0.3 + 0.09)
    assert p.qd[0] == pytest.approx(1.0 + 2 * 0.3)
    assert p.qdd[0] == pytest.approx(2.0)
    # a follower's published jerk (noise, as a vessel sends it) moves nothing, and fades from
    # the law's jerk over JERK_MEMORY_S: e^{-15} of it is left at 0.3 s
    assert p.qddd[:2] == pytest.approx((6.0 * math.exp(-0.3 / JERK_MEMORY_S), 0.0), abs=1e-15)
    assert p.t == pytest.approx(0.3)


def test_the_leader_s_prediction_is_exact_on_a_line_at_constant_jerk() -> None:
    # x(t) = t + t^2 + t^3: the leader's derivatives are its reference's, its jerk taken too
    m = msg(0, 0.0)._replace(vessel=LEADER, qd=(1.0, 0.0, 0.0), qdd=(2.0, 0.0, 0.0),
                             qddd=(6.0, 0.0, 0.0))
    p = predict(m, 0.3)
    assert p.pose[0] == pytest.approx(0.3 + 0.09 + 0.027, abs=1e-15)
    assert p.qd[0] == pytest.approx(1.0 + 0.6 + 0.27, abs=1e-15)
    assert p.qdd[0] == pytest.approx(2.0 + 1.8, abs=1e-15)
    assert p.qddd[:2] == pytest.approx((6.0, 0.0), abs=1e-15)


@pytest.mark.parametrize("vessel", [LEADER, 1])
@pytest.mark.parametrize("h", [0.01, 0.1, 0.5, 2.0])
@pytest.mark.parametrize("rate", [1.25, -0.4, 1e-5])
def test_prediction_is_exact_on_a_circle(h: float, rate: float, vessel: int) -> None:
    """A vessel on a circle of radius r about (cx, cy) at turn rate w, heading along it:
    p(t) = c + r (sin(w t + phi), -cos(w t + phi)), computed here from the circle, not from the
    model; the series branch (|w h| < SMALL_TURN) included. The leader's model and a
    follower's (which holds its turn rate, and takes its jerk from the turn) agree here."""
    r, cx, cy, phi = 0.7, 0.2, 1.0, 0.3
    speed = r * rate

    def at(t: float) -> tuple[tuple[float, ...], ...]:
        a = rate * t + phi
        pose = (cx + r * math.sin(a), cy - r * math.cos(a), a)
        vel = (speed * math.cos(a), speed * math.sin(a), rate)
        acc = (-speed * rate * math.sin(a), speed * rate * math.cos(a), 0.0)
        jerk = (-speed * rate**2 * math.cos(a), -speed * rate**2 * math.sin(a), 0.0)
        return pose, vel, acc, jerk

    pose, vel, acc, jerk = at(0.0)
    p = predict(msg(0, 0.0)._replace(vessel=vessel, pose=pose, qd=vel, qdd=acc, qddd=jerk), h)
    want = at(h)
    for got, exact in zip((p.pose, p.qd, p.qdd, p.qddd), want, strict=True):
        assert got == pytest.approx(exact, abs=1e-12)


def test_the_leader_s_prediction_is_third_order_on_a_lemniscate() -> None:
    """The leader's reference on large_fleet's lemniscate (its path, not its heading): 100 ms
    on, the leader's model is off by what the path's fourth derivative does, a follower's
    (which takes no jerk from a message) by what its third does."""
    path = LemniscatePath((0.0, 0.0), 6.0, 4.0, 0.2)
    h = 0.1
    for t in np.linspace(0.0, 31.4, 60):
        now, then = path.at(t), path.at(t + h)
        course_rate = (now.v[0] * now.a[1] - now.v[1] * now.a[0]) / math.hypot(*now.v) ** 2
        m = msg(0, t)._replace(pose=(*now.p, 0.0), qd=(*now.v, course_rate),
                               qdd=(*now.a, 0.0), qddd=(*now.j, 0.0))
        lead, follower = predict(m._replace(vessel=LEADER), h), predict(m, h)
        assert math.dist(lead.pose[:2], then.p) < 1e-6
        assert math.dist(lead.qd[:2], then.v) < 5e-5
        assert math.dist(lead.qdd[:2], then.a) < 1e-3  # 0.74 mm/s^2 at most
        assert math.dist(lead.qddd[:2], then.j) < 0.02
        assert math.dist(follower.qdd[:2], then.a) < 0.02  # 15.7 mm/s^2: the turn explains
        assert math.dist(follower.qddd[:2], then.j) < 0.2  # most of it, not all


def test_prediction_tends_to_the_message_as_its_age_does() -> None:
    """Every derivative, the law's jerk included, tends to the message's as h -> 0: a message
    predicted by one step less than its age is almost the message, for the leader as for a
    follower (whose jerk beyond the turn's fades over JERK_MEMORY_S, not at once)."""
    m = msg(0, 0.0)._replace(pose=(0.4, -0.2, 0.3), qd=(0.8, 0.3, 0.4),
                             qdd=(0.2, -0.5, 0.7), qddd=(1.5, 2.5, -0.9))
    for vessel in (LEADER, 1):
        p = predict(m._replace(vessel=vessel), 1e-10)
        for got, sent in zip((p.pose, p.qd, p.qdd, p.qddd), (m.pose, m.qd, m.qdd, m.qddd),
                             strict=True):
            assert got == pytest.approx(sent, abs=1e-7), vessel


def test_a_follower_s_yaw_rate_is_held_the_leader_s_is_not() -> None:
    """A follower's yaw acceleration is its yaw input of one step: the heading takes it (to
    second order in h) and it is passed on to the law, but the yaw rate, the rate its velocity
    is turned at, is held. The leader's yaw rate moves with its yaw acceleration."""
    m = msg(0, 0.0)._replace(pose=(0.0, 0.0, 0.3), qd=(0.8, 0.3, 0.4), qdd=(0.2, -0.5, 0.7))
    h = 0.1
    follower, lead = predict(m, h), predict(m._replace(vessel=LEADER), h)
    assert follower.qd[2] == 0.4 and lead.qd[2] == pytest.approx(0.4 + h * 0.7)
    for p in (follower, lead):
        assert p.pose[2] == pytest.approx(0.3 + h * 0.4 + 0.5 * h * h * 0.7)
        assert p.qdd[2] == 0.7


@pytest.mark.parametrize("vessel", [LEADER, 1])
def test_the_turn_s_series_meets_its_closed_form(vessel: int) -> None:
    """Either side of |w h| = SMALL_TURN the two ways of taking the turn's integrals agree, to
    what the closed form's cancellation leaves there."""
    h = 0.5
    base = msg(0, 0.0)._replace(vessel=vessel, qd=(0.8, 0.1, 0.0), qdd=(0.3, -0.2, 0.05),
                                qddd=(0.4, 0.7, 0.0))
    w = SMALL_TURN / h
    below = predict(base._replace(qd=(0.8, 0.1, w * (1 - 1e-13))), h)
    above = predict(base._replace(qd=(0.8, 0.1, w * (1 + 1e-13))), h)
    for a, b in zip((below.pose, below.qd, below.qdd, below.qddd),
                    (above.pose, above.qd, above.qdd, above.qddd), strict=True):
        assert a == pytest.approx(b, abs=1e-12)


def test_counters_of_a_lossy_duplicating_link() -> None:
    ch = {1: LinkChannel((LinkImpairment(loss=0.2, duplicate=0.2),), 3, 2, 1)}
    view = NeighbourView(EDGES[:1], ch)
    for k in range(2000):
        view.receive(msg(k, k * 0.01), k * 0.01)
    c = view.counters[1]
    assert c.received == 2000
    assert c.lost / 2000 == pytest.approx(0.2, abs=0.03)
    assert c.duplicated / 2000 == pytest.approx(0.16, abs=0.03)


def test_what_a_cut_held_back_is_expired_not_taken_as_fresh() -> None:
    """After a cut, a link releases the samples it held (QUIC's send buffer did: up to 4.4 s
    old). Older than the quickest of the link by more than lost_after_s, they are dropped and
    counted; the link's own delay (here 0.3 s, steady) is not."""
    view = NeighbourView(EDGES[:1], policy=LinkPolicy(stale_after_s=0.05, lost_after_s=0.5))
    for k in range(10):
        view.receive(msg(k, k * 0.01), k * 0.01 + 0.3)
    assert view.newest_step(1) == 9 and "expired" not in view.counters[1].rejected
    for k in range(10, 20):  # held through a cut, released 4 s later
        view.receive(msg(k, k * 0.01), 4.4)
    assert view.counters[1].rejected == {"expired": 10}
    assert view.newest_step(1) == 9
    view.receive(msg(440, 4.4), 4.4 + 0.3)  # what was sent after the cut is taken
    assert view.newest_step(1) == 440 and view.status(1, 4.7) == FRESH


def test_a_link_whose_delay_changed_for_good_is_taken_again() -> None:
    """The sender's clock stepped 0.8 s back: every message now arrives 0.8 s older than the
    quickest ever. For lost_after_s they are expired (a held burst looks the same at first);
    after that the link's delay is the one it has now, and its messages are taken again."""
    view = NeighbourView(EDGES[:1], policy=LinkPolicy(stale_after_s=0.05, lost_after_s=0.5))
    for k in range(10):
        view.receive(msg(k, k * 0.01), k * 0.01 + 0.002)
    taken_from = None
    for k in range(10, 200):
        view.receive(msg(k, k * 0.01 - 0.8), k * 0.01 + 0.002)
        if taken_from is None and view.newest_step(1) == k:
            taken_from = k
    assert taken_from is not None and 0.5 <= (taken_from - 10) * 0.01 <= 0.52, taken_from
    assert view.newest_step(1) == 199 and view.status(1, 1.992) == FRESH
