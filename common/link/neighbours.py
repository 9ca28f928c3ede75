"""What a follower makes of its in-neighbours' messages: the layer between the network and the
controller. It applies each link's impairments, orders what arrives, tells fresh from stale and
lost neighbours, optionally predicts a neighbour forward by its message's age, and re-weights the
controller over the neighbours that remain.

Policy (docs/faults.md, "Neighbour policy"), with `quiet` the time since a neighbour's newest
message arrived and `age` how old that message is (own simulated time minus the message's):
- fresh (quiet <= stale_after_s): used as it is, or predicted forward by its age when
  `compensate` is on.
- stale (stale_after_s < quiet <= lost_after_s): extrapolated forward by its age from its
  velocity, acceleration and jerk.
- lost (quiet > lost_after_s, never heard, or its liveliness token is gone): left out; the
  weights of the remaining neighbours are scaled to sum to 1 again.
- no neighbour left: the follower holds: no thrust, so it drifts to rest ("hold").
A lost neighbour whose messages come back is fresh again at once.
"""

from __future__ import annotations

import heapq
from collections.abc import Mapping, Set
from dataclasses import dataclass, field

from flotilla.common.formation.graph import Edge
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


def predict(m: StateMessage, h: float) -> StateMessage:
    """The neighbour h seconds after its message: as of its message's t + h."""
    if h == 0.0:
        return m
    q, qd, qdd = predicted_motion(m.pose, m.qd, m.qdd, m.qddd, h)
    return m._replace(t=m.t + h, pose=q, qd=qd, qdd=qdd)


@kernel
def predicted_motion(
    q: Vec3, qd: Vec3, qdd: Vec3, qddd: Vec3, h: float
) -> tuple[Vec3, Vec3, Vec3]:
    """q, q' and q'' h seconds on, by the cubic Taylor expansion of q that the message's rates
    give (its jerk held)."""
    h2, h3 = h * h / 2.0, h * h * h / 6.0
    return (
        (q[0] + h * qd[0] + h2 * qdd[0] + h3 * qddd[0],
         q[1] + h * qd[1] + h2 * qdd[1] + h3 * qddd[1],
         q[2] + h * qd[2] + h2 * qdd[2] + h3 * qddd[2]),
        (qd[0] + h * qdd[0] + h2 * qddd[0],
         qd[1] + h * qdd[1] + h2 * qddd[1],
         qd[2] + h * qdd[2] + h2 * qddd[2]),
        (qdd[0] + h * qddd[0], qdd[1] + h * qddd[1], qdd[2] + h * qddd[2]),
    )


@dataclass
class _Link:
    channel: LinkChannel | None
    newest: StateMessage | None = None
    arrived: float = 0.0  # when the newest message arrived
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
    ) -> None:
        """quantum: in lockstep, dt; delays are then rounded to whole steps (0: realtime).
        bounds: what a message may say (common.link.plausibility); None takes any parsed message."""
        self.edges = edges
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

    def receive(self, m: StateMessage, now: float) -> str | None:
        """A message of in-neighbour m.vessel reached this vessel's network stack at `now`.
        Returns why it was rejected (counted on its link; nothing else changes), or None."""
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
        return STALE if quiet > self.policy.stale_after_s + 1e-12 else FRESH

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
            inbox[j] = predict(m, now - m.t) if (st == STALE or compensate) else m
        edges = self.edges
        if len(inbox) < len(edges):
            kept = [e for e in edges if e.neighbour in inbox]
            total = sum(e.weight for e in kept)
            edges = tuple(Edge(e.follower, e.neighbour, e.weight / total, e.offset) for e in kept)
        return edges, inbox, statuses
