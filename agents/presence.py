"""Presence in a vessel process: at every sensing instant each follower, and a real leader,
tells the followers where it is (common.wire.presence), and each follower hands what it hears
of the others to its sensor
(common.control.follower.Follower.sense_vessel), as the reference simulation's
sense_each_other does (common.simulation.fleet). This is the channel both clocks share: the
publisher, the checks a received presence goes through and their counts. When to wait for
what is each clock's business (agents.lockstep, agents.realtime).

- A follower's presence of instant k is its plant state at the start of step k, before it
  computes the step. At each of its instants it also senses the charted obstacles, locally.
- The virtual leader is a reference, not a hull (common.safety.sensing): no one senses it, so it
  has no presence and hears none. A real leader is a hull: it publishes its presence at the
  sensing instants, its state at the start of the step as a follower's, and every follower
  senses it; it hears none (its filter is off: it yields to no one, docs/method.md section 9).
- A received presence is sensed only if it came on its own vessel's key, parses, and could be
  true: a sensing instant of the run, its time its step's, its pose and velocity within the
  scenario's bounds (common.link.plausibility: a presence is checked as a state message that
  says no more than it does), its step no further ahead than the clock allows ("future").
  Every rejection is counted by vessel and reason, as a state link's are.
- No presence traffic at all where the filter is off: no channel is made then.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import zenoh

from flotilla.agents import transport
from flotilla.common.control.follower import Follower
from flotilla.common.formation.graph import LEADER
from flotilla.common.link.plausibility import Bounds
from flotilla.common.plant.model import VesselState
from flotilla.common.wire import keys
from flotilla.common.wire.messages import MessageError, StateMessage
from flotilla.common.wire.presence import Presence, decode_presence, encode_presence

ZERO = (0.0, 0.0, 0.0)
SAID_MAX = 3  # rejections told on stderr, at most (every one is counted)


def presence_problem(
    bounds: Bounds | None, period: int, p: Presence, own_step: int, ahead: int
) -> str | None:
    """Why a presence received at the receiver's step `own_step` must not be sensed, or None:
    not a sensing instant ("step"), the bounds' reasons, or a step more than `ahead` beyond
    the receiver's own ("future")."""
    if p.step % period != 0:
        return "step"
    if bounds is not None:
        reason = bounds.problem(
            StateMessage(p.vessel, p.step, p.t, 0.0, p.pose, p.nu, ZERO, ZERO, ZERO, None)
        )
        if reason is not None:
            return reason
    if p.step > own_step + ahead:
        return "future"
    return None


def presence_channel(
    session: zenoh.Session,
    fleet: str,
    dt: float,
    period: int,
    vessels: Sequence[int],
    stepper: object,
) -> PresenceChannel | None:
    """A vessel's channel where the vessels sense each other (`period` > 0 steps between two
    sensing instants): a follower's, or a real leader's (its hull, `stepper.follower`); None
    for the virtual leader, and where the filter is off."""
    hull = stepper if isinstance(stepper, Follower) else getattr(stepper, "follower", None)
    if period <= 0 or not isinstance(hull, Follower):
        return None
    return PresenceChannel(session, fleet, dt, period, vessels, hull)


class PresenceChannel:
    """One vessel's presence: what it publishes of itself, what it takes of the others (a
    follower: a real leader takes none)."""

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        dt: float,
        period: int,
        vessels: Sequence[int],
        follower: Follower,
    ) -> None:
        """`vessels`: the whole fleet in the formation's order; `period`: steps between two
        sensing instants; `follower`: the vessel (a real leader's Follower, its hull)."""
        self.vessel, self.dt, self.period = follower.vessel, dt, period
        self.follower = follower
        self.bounds: Bounds | None = follower.view.bounds
        leads = self.vessel == LEADER
        # whose presence this vessel senses: every other follower, and a real leader (a
        # follower's view knows whether vessel 0 is virtual: exact_leader); a leader, none
        real_leader = not follower.view.exact_leader
        self.heard = () if leads else tuple(
            v for v in vessels if v != self.vessel and (v != LEADER or real_leader)
        )
        # who senses this vessel's presence, and may ask it for one again (agents.lockstep)
        self.hearers = tuple(v for v in vessels if v not in (LEADER, self.vessel))
        self.pub = transport.declare_presence_publisher(
            session, keys.presence_key(fleet, self.vessel)
        )
        self.last: VesselState | None = None  # the state of the last presence published
        self.sent = 0
        self.resent = 0  # asked for again (agents.lockstep)
        self.received: dict[int, int] = {}
        self.rejected: dict[int, dict[str, int]] = {}

    # -- instants ----------------------------------------------------------------------------

    def senses(self, step: int) -> bool:
        """Whether this vessel senses the others at `step` (a sensing instant; never for a
        real leader, whose filter is off)."""
        return self.follower.senses_at(step)

    def instant(self, step: int) -> bool:
        """Whether `step` is a sensing instant, where this vessel publishes its presence."""
        return step % self.period == 0

    def last_instant(self, steps: int) -> int:
        """The run's last sensing instant (steps 0 .. steps)."""
        return steps - steps % self.period

    # -- publishing --------------------------------------------------------------------------

    def before_step(self, step: int) -> bytes | None:
        """At a sensing instant, before the vessel computes the step: publish its state, sense
        the charted obstacles (a follower). The payload sent, or None."""
        if not self.instant(step):
            return None
        if self.senses(step):
            self.follower.sense_obstacles(step)
        s = self._own_state()
        data = encode_presence(Presence(self.vessel, step, step * self.dt, (s.x, s.y, s.theta),
                                        (s.vx, s.vy, s.omega)))
        self.pub.put(data)
        self.last = s
        self.sent += 1
        return data

    def _own_state(self) -> VesselState:
        """The follower's state; one no vessel could be in (its plant went bad: it stops at
        this step and holds its last good state, common.control.follower) is not published,
        which every receiver would reject and a lockstep one wait for: the last one is."""
        s = self.follower.mem.state
        bad = self.bounds is not None and self.bounds.state_problem(s) is not None
        return self.last if bad and self.last is not None else s

    def resend(self, data: bytes) -> None:
        self.pub.put(data)
        self.resent += 1

    # -- receiving ---------------------------------------------------------------------------

    def take(self, vessel: int, payload: bytes, own_step: int, ahead: int) -> Presence | None:
        """The presence in a payload that arrived on vessel `vessel`'s key, if it is to be
        sensed; else None, the rejection counted."""
        try:
            p = decode_presence(payload)
        except MessageError as exc:
            self.reject(vessel, "malformed", str(exc))
            return None
        if p.vessel != vessel:
            self.reject(vessel, "wrong_vessel", f"vessel {p.vessel}'s presence on {vessel}'s key")
            return None
        self.received[vessel] = self.received.get(vessel, 0) + 1
        reason = presence_problem(self.bounds, self.period, p, own_step, ahead)
        if reason is not None:
            self.reject(vessel, reason, f"step {p.step}, pose {p.pose}, nu {p.nu}")
            return None
        return p

    def sense(self, p: Presence) -> None:
        """The follower's sensor takes `p` (its range, noise and dropout: common.safety)."""
        self.follower.sense_vessel(p.vessel, VesselState(*p.pose, *p.nu), p.step)

    def reject(self, vessel: int, reason: str, detail: str = "") -> None:
        counts = self.rejected.setdefault(vessel, {})
        counts[reason] = counts.get(reason, 0) + 1
        if self.bad <= SAID_MAX:
            print(f"vessel {self.vessel}: dropped a presence of vessel {vessel} ({reason})"
                  + (f": {detail}" if detail else ""), file=sys.stderr)

    @property
    def bad(self) -> int:
        return sum(n for c in self.rejected.values() for n in c.values())

    def stats(self) -> dict[str, Any]:
        return {
            "period_steps": self.period,
            "sent": self.sent,
            "resent": self.resent,
            "received": {str(v): n for v, n in sorted(self.received.items())},
            "rejected": {str(v): dict(c) for v, c in sorted(self.rejected.items())},
        }
