"""What a follower makes of its in-neighbours' messages: the layer between the network and the
controller. It applies each link's impairments, orders what arrives, tells fresh from stale and
lost neighbours, optionally predicts a neighbour forward by its message's age, and re-weights the
controller over the neighbours that remain.

Policy (docs/faults.md, "Neighbour policy"), with `quiet` the time since a neighbour's newest
message arrived and `age` how old that message is (own simulated time minus the message's):
- fresh (quiet <= stale_after_s): used as it is, or predicted forward by its age when
  `compensate` is on.
- stale (stale_after_s < quiet <= lost_after_s): predicted forward by its age (predict).
- lost (quiet > lost_after_s, never heard, or its liveliness token is gone): left out; the
  weights of the remaining neighbours are scaled to sum to 1 again.
- no neighbour left: the follower holds: no thrust, so it drifts to rest ("hold").
A lost neighbour whose messages come back is fresh again at once.
A neighbour that sends less often than it steps (a realtime sender on a thin link,
common.link.send_rate: `gap_s` longer between two messages than a step) is stale only `gap_s`
later than one that sends every step, and its messages are predicted forward by their age
whether `compensate` is on or not: the sender left them that old on purpose.
A message that arrives more than lost_after_s older than the quickest of its link ever did
(the samples a link held while it was cut, released when it is back) is dropped, "expired":
taken as fresh it would be predicted seconds forward, or used seconds old. A held burst is
followed by fresh messages; a link whose every message is expired for lost_after_s has a new
delay (a clock stepped on one end): its quickest is then the delay it has now.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping, Set
from dataclasses import dataclass, field

from flotilla.common.formation.graph import LEADER, Edge
from flotilla.common.kernel import kernel
from flotilla.common.link.impairments import LinkChannel
from flotilla.common.link.plausibility import Bounds, check
from flotilla.common.plant.model import Vec3
from flotilla.common.wire.messages import StateMessage

FRESH, STALE, LOST = "fresh", "stale", "lost"


@dataclass(frozen=True, slots=True)
class LinkPolicy:
    stale_after_s: float = 0.05
    lost_after_s: float = 0.5
    compensate: bool = False


def predict(m: StateMessage, h: float, exact_leader: bool = True) -> StateMessage:
    """The neighbour h seconds after its message: as of its message's t + h. A virtual
    leader's derivatives are its reference's, exact; a follower's, and a real leader's
    (exact_leader False: common.control.tracking), are its motion under the inputs of its step
    (predicted_motion)."""
    if h == 0.0:
        return m
    exact = exact_leader and m.vessel == LEADER
    q, qd, qdd, qddd = predicted_motion(m.pose, m.qd, m.qdd, m.qddd, h, exact)
    return m._replace(t=m.t + h, pose=q, qd=qd, qdd=qdd, qddd=qddd)


SMALL_TURN = 0.25  # |w h| below which the turn's integrals are summed as their series
SERIES_TERMS = 13  # of that series: the first left out is below 1e-16 of the sum there
# How long a follower's published jerk remembers the steps of its inputs: the time constant of
# the low-pass it is published through (ControllerParams.jerk_filter_s, the default).
JERK_MEMORY_S = 0.02


@kernel
def turn_integrals(w: float, h: float) -> tuple[float, float, float, float, float, float]:
    """I_n = int_0^h t^n e^{i w t} dt for n = 0, 1, 2, as (re I0, im I0, re I1, im I1, re I2,
    im I2). Where |w h| < SMALL_TURN, the series I_n = h^{n+1} sum_k (i w h)^k / (k! (n+k+1))
    (the closed forms cancel there); elsewhere I0 = (e^{iwh} - 1) / (i w) and
    I_n = (h^n e^{iwh} - n I_{n-1}) / (i w)."""
    wh = w * h
    if abs(wh) < SMALL_TURN:
        tr, ti = 1.0, 0.0  # (i w h)^k / k!
        s0r = s0i = s1r = s1i = s2r = s2i = 0.0
        for k in range(SERIES_TERMS):
            s0r += tr / (k + 1)
            s0i += ti / (k + 1)
            s1r += tr / (k + 2)
            s1i += ti / (k + 2)
            s2r += tr / (k + 3)
            s2i += ti / (k + 3)
            x = wh / (k + 1)
            tr, ti = -ti * x, tr * x
        h2 = h * h
        h3 = h2 * h
        return h * s0r, h * s0i, h2 * s1r, h2 * s1i, h3 * s2r, h3 * s2i
    c, sn = math.cos(wh), math.sin(wh)
    i0r, i0i = sn / w, (1.0 - c) / w
    mr, mi = h * c - i0r, h * sn - i0i  # (X + iY) / (i w) = (Y - iX) / w
    i1r, i1i = mi / w, -mr / w
    nr, ni = h * h * c - 2.0 * i1r, h * h * sn - 2.0 * i1i
    return i0r, i0i, i1r, i1i, ni / w, -nr / w


@kernel
def predicted_motion(
    q: Vec3, qd: Vec3, qdd: Vec3, qddd: Vec3, h: float, exact: bool
) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """q, q', q'' and q''' h seconds on, moving as a vessel does in a turn (docs/faults.md,
    "Delay compensation"). Its velocity turns at its yaw rate w = q'_3; what the turn does not
    explain of its acceleration, a_r = q''_{1,2} - i w q'_{1,2} (complex form), and of its jerk,
    j_r = q'''_{1,2} - (-w^2 q'_{1,2} + 2 i w a_r), are taken in the frame that turns with it:
    v(t) = e^{i w t} u(t), u' = a_r + j_r t (a constant turn rate, constant acceleration model,
    CTRA, with the jerk of its message):

        p(h) = p0 + I0 v0 + I1 a_r + I2 k j_r / 2,     I_n = int_0^h t^n e^{i w t} dt
        v(h) = e^{i w h} u,      u = v0 + a_r h + k j_r h^2 / 2
        a(h) = e^{i w h} (i w u + a_r + k j_r h)
        j(h) = e^{i w h} (-w^2 u + 2 i w (a_r + k j_r h) + g j_r)

    `exact` (the leader, whose derivatives are its reference's, eqs. 2-3): k = g = 1, and the
    heading and the yaw rate move with the yaw acceleration; exact on a circle, on a line at
    constant jerk, and in every derivative as h -> 0.

    A follower (k = 0, g = e^{-h / JERK_MEMORY_S}): its q'' is its acceleration under the
    inputs of one step, its q''' a filtered backward difference of q'', its yaw acceleration
    q''_3 its yaw input of the step. Held over h they hand its step-to-step input changes to
    the next vessel's law multiplied, the yaw rate's by about 1 + (k2/phi + lambda3) h (3 at
    100 ms). So its velocity turns at its yaw rate, which is held (the course of an
    underactuated hull turns with its heading: its sway is not driven); a_r is held in the
    turning frame; the heading moves by the yaw rate and the yaw acceleration (second order);
    j_r moves nothing and fades from the jerk handed to the law over the time constant of the
    jerk's filter, so that the prediction tends to the message in every derivative as
    h -> 0. Exact for a follower on a circle at constant speed and on a line at constant
    acceleration. q'''_3, which no law reads, is the message's.
    """
    vx, vy, w = qd
    ax, ay, dw = qdd
    rx, ry = ax + w * vy, ay - w * vx  # a_r = a - i w v0
    # j_r = q''' - (-w^2 v0 + 2 i w a_r): the jerk the turn does not explain
    sx = qddd[0] + w * w * vx + 2.0 * w * ry
    sy = qddd[1] + w * w * vy - 2.0 * w * rx
    i0r, i0i, i1r, i1i, i2r, i2i = turn_integrals(w, h)
    if exact:
        k, g, rate = 1.0, 1.0, w + h * dw
    else:
        k, g, rate = 0.0, math.exp(-h / JERK_MEMORY_S), w
    hk = 0.5 * k
    px = q[0] + i0r * vx - i0i * vy + i1r * rx - i1i * ry + hk * (i2r * sx - i2i * sy)
    py = q[1] + i0r * vy + i0i * vx + i1r * ry + i1i * rx + hk * (i2r * sy + i2i * sx)
    ux, uy = vx + rx * h + hk * sx * h * h, vy + ry * h + hk * sy * h * h
    cx, cy = rx + k * sx * h, ry + k * sy * h  # u' = a_r + k j_r h
    bx, by = -w * uy + cx, w * ux + cy  # i w u + u'
    jx = -w * w * ux - 2.0 * w * cy + g * sx  # -w^2 u + 2 i w u' + g j_r
    jy = -w * w * uy + 2.0 * w * cx + g * sy
    wh = w * h
    c, sn = math.cos(wh), math.sin(wh)
    return (
        (px, py, q[2] + h * w + 0.5 * h * h * dw),
        (c * ux - sn * uy, sn * ux + c * uy, rate),
        (c * bx - sn * by, sn * bx + c * by, dw),
        (c * jx - sn * jy, sn * jx + c * jy, qddd[2]),
    )


@dataclass
class _Link:
    channel: LinkChannel | None
    newest: StateMessage | None = None
    arrived: float = 0.0  # when the newest message arrived
    gap_s: float = 0.0  # how much longer than a step the sender waits between two messages
    quickest: float = math.inf  # the youngest age at arrival of any of its messages so far
    expired_since: float = math.nan  # arrival of the first of the expired messages in a row
    queue: list[tuple[float, int, StateMessage]] = field(default_factory=list)


@dataclass
class LinkCounters:
    received: int = 0
    lost: int = 0
    duplicated: int = 0
    out_of_order: int = 0  # arrived after a newer message of the same neighbour: dropped
    # messages dropped unread, by reason: common.link.plausibility.REASONS, and the runtime's own
    # (malformed, wrong_vessel, rate)
    rejected: dict[str, int] = field(default_factory=dict)

    def reject(self, reason: str, n: int = 1) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + n


class NeighbourView:
    """The in-neighbours of one follower as its controller sees them."""

    def __init__(
        self,
        edges: tuple[Edge, ...],
        channels: Mapping[int, LinkChannel] | None = None,
        policy: LinkPolicy | None = None,
        quantum: float = 0.0,
        bounds: Bounds | None = None,
        exact_leader: bool = True,
    ) -> None:
        """quantum: in lockstep, dt; delays are then rounded to whole steps (0: realtime).
        bounds: what a message may say (common.link.plausibility); None takes any parsed message.
        exact_leader: vessel 0 is the virtual leader, whose derivatives are exact (predict);
        False where it is a real one."""
        self.edges = edges
        self.exact_leader = exact_leader
        self.bounds = bounds
        self.strangers = 0  # messages of a vessel that is not an in-neighbour: dropped
        self.quantum = quantum
        self.policy = policy or LinkPolicy()
        channels = channels or {}
        self.links = {e.neighbour: _Link(channels.get(e.neighbour)) for e in edges}
        self.counters = {e.neighbour: LinkCounters() for e in edges}
        self.statuses: dict[int, str] = {}  # every neighbour's status at the last inputs()
        self._seq = 0
        # Only an impaired link queues deliveries; with none, release has nothing to do.
        self._queues = any(link.channel is not None for link in self.links.values())

    def receive(self, m: StateMessage, now: float, gap_s: float = 0.0) -> str | None:
        """A message of in-neighbour m.vessel reached this vessel's network stack at `now`;
        its sender waits `gap_s` longer than a step between two. Returns why it was rejected
        (counted on its link; nothing else changes), or None."""
        link = self.links.get(m.vessel)
        if link is None:
            self.strangers += 1
            return "stranger"
        c = self.counters[m.vessel]
        bounds = self.bounds
        if bounds is not None:
            reason = check(bounds, m, int(now / bounds.dt + 0.5))
            if reason is not None:
                c.reject(reason)
                return reason
        c.received += 1
        link.gap_s = gap_s
        if link.channel is None:  # a nominal link: delivered as it arrives (the common case)
            self._deliver(m.vessel, link, m, now)
            return None
        delays = link.channel.deliveries(m.t)
        if not delays:
            c.lost += 1
        c.duplicated += max(0, len(delays) - 1)
        for d in delays:
            if self.quantum > 0.0:
                d = round(d / self.quantum) * self.quantum
            self._seq += 1
            heapq.heappush(link.queue, (now + d, self._seq, m))
        return None

    def release(self, now: float) -> None:
        """Hand over every delivery due by `now`, in the order it arrives."""
        if not self._queues:
            return
        for j, link in self.links.items():
            q = link.queue
            while q and q[0][0] <= now + 1e-12:
                at, _, m = heapq.heappop(q)
                self._deliver(j, link, m, at)

    def _deliver(self, j: int, link: _Link, m: StateMessage, at: float) -> None:
        age = at - m.t
        link.quickest = min(link.quickest, age)
        if age > link.quickest + self.policy.lost_after_s + 1e-12:
            if math.isnan(link.expired_since):
                link.expired_since = at
            if at - link.expired_since <= self.policy.lost_after_s:
                self.counters[j].reject("expired")
                return
            link.quickest = age  # nothing younger for lost_after_s: the link's delay changed
        link.expired_since = math.nan
        if link.newest is not None and m.step <= link.newest.step:
            if m.step < link.newest.step:
                self.counters[j].out_of_order += 1
            return
        link.newest, link.arrived = m, at

    def newest_step(self, j: int) -> int:
        """The step of in-neighbour j's newest message delivered so far; -1: none yet."""
        m = self.links[j].newest
        return -1 if m is None else m.step

    def status(self, j: int, now: float, alive: Set[int] | None = None) -> str:
        return self._status(j, self.links[j], now, alive)

    def _status(self, j: int, link: _Link, now: float, alive: Set[int] | None) -> str:
        if link.newest is None or (alive is not None and j not in alive):
            return LOST
        quiet = now - link.arrived
        if quiet > self.policy.lost_after_s + 1e-12:
            return LOST
        stale_after = self.policy.stale_after_s + link.gap_s
        return STALE if quiet > stale_after + 1e-12 else FRESH

    def inputs(
        self, now: float, alive: Set[int] | None = None
    ) -> tuple[tuple[Edge, ...], dict[int, StateMessage], dict[int, str]]:
        """Edges (re-weighted over the neighbours not lost), their messages as the controller
        should use them, and every neighbour's status. `now` is the follower's own time."""
        compensate = self.policy.compensate
        statuses: dict[int, str] = {}
        self.statuses = statuses
        inbox: dict[int, StateMessage] = {}
        for j, link in self.links.items():  # in the order of the edges
            st = statuses[j] = self._status(j, link, now, alive)
            if st == LOST:
                continue
            m = link.newest
            assert m is not None
            ahead = st == STALE or compensate or link.gap_s > 0.0
            inbox[j] = predict(m, now - m.t, self.exact_leader) if ahead else m
        edges = self.edges
        if len(inbox) < len(edges):
            kept = [e for e in edges if e.neighbour in inbox]
            total = sum(e.weight for e in kept)
            edges = tuple(Edge(e.follower, e.neighbour, e.weight / total, e.offset) for e in kept)
        return edges, inbox, statuses
