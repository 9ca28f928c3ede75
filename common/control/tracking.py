"""A real leader: vessel 0 as a vessel with its own plant, tracking the feasible reference of
eqs. 2-3 with the paper's follower law (docs/method.md, section 9).

The law is the follower's, with the reference as the sole in-neighbour. Follower i's errors
(eqs. 4-5) are, over its in-neighbours Omega_i with weights w_ij (sum 1) and slots l_ij,

    q~_i  = sum_j w_ij (q_i - q_j - l_ij),     q~_i' = R(theta_i) nu_i - sum_j w_ij q_j'
    z_i   = R(theta_i)^T (q~_i' + Lambda q~_i)                                       (5)

Give vessel 0 one in-neighbour r, the reference q_r(t) of eqs. 2-3, with w_0r = 1 and
l_0r = 0. The consensus error is then the tracking error, q~_0 = q_0 - q_r, and the weighted
sums Q' = sum_j w_ij q_j', Q'', Q''' that the feedback transformation (eqs. 10-12) and the
equivalent control (eq. 19) take are q_r', q_r'', q_r''', which eqs. 2-3 give exactly (no
network, no delay, no jerk filter: common.control.reference.leader_sample). Nothing else in
eqs. 8-21 refers to the graph: the reduced dynamics (9), the yaw surface z3 (13), the sliding
surface s = -omega z1 + psi + c z2 (15) and the surge law s' = -k1 sat(s) (19) are those of a
follower with that one neighbour. So is the paper's Lyapunov argument: with
V = (s^2 + z3^2) / 2, V' <= -(k1 - Delta_s) |s| - (k2 - Delta_w) |z3| under the robustness
condition (21); on s = z3 = 0, eq. 16 makes z2 -> 0, then z1 -> 0, so z -> 0 and
q~_0' = -Lambda q~_0: q_0 -> q_r. That is a trajectory-tracking sliding-mode law, the kind the
paper cites for a real leader (its ref. [22]), and it is feasible to track because the
reference itself satisfies the vessel's unactuated sway equation (eq. 3): an underactuated hull
cannot follow an arbitrary q_r(t), it can follow this one. Where the reference's turn rate is
below singularity_eps (a straight leg), the hybrid law (docs/method.md, 4.9 and 5.1) applies,
as for a follower behind a leader that goes straight.

In a current V the reference's heading is no longer feasible: the sway equation holds in the
velocity through the water. Flotilla's default law (heading_reference = "own", docs/method.md,
7.5) steers to the reference's heading plus the crab gamma that eq. 3 with the vessel's own
model asks for through the estimated current (C3), and the estimate reads the current from the
vessel's own sway (C1): the position tracks q_r, the heading tracks theta_r + gamma. The
reference publishes no crab (it is in still water by construction), so the leader's own crab
is what it hands on in its message's diagnostics, as a follower hands on its own.

So the leader is a Follower (common.control.follower) whose one in-edge, REFERENCE_EDGE, is fed
each step by the reference's sample of that step, computed locally: the same step, plant,
measurement, jerk filter, disturbance estimate and own-state guard as every follower. What it
publishes is what a follower publishes: its measured q, q', q'' and its filtered jerk, vessel
0's message with its diagnostics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from flotilla.common.control.follower import Follower
from flotilla.common.formation.graph import LEADER, Edge
from flotilla.common.wire.messages import StateMessage

# The reference's pseudo in-neighbour id, in the leader's own view alone (never on the wire):
# LEADER = 0 is the leader vessel itself, and no vessel id is negative.
REFERENCE = -1
REFERENCE_EDGE = Edge(LEADER, REFERENCE, 1.0, (0.0, 0.0, 0.0))  # w_0r = 1, l_0r = 0


class Reference(Protocol):
    """The feasible reference, stepped on its heading (common.simulation.vessels.LeaderStepper):
    its sample of step k as a message, and its heading at step k + 1."""

    def message(self, step: int, theta: float, wall: float = 0.0) -> StateMessage: ...

    def next_heading(self, step: int, theta: float) -> float: ...


@dataclass
class TrackingLeader:
    """Vessel 0 as a vessel: its Follower (its one in-edge REFERENCE_EDGE) and the reference's
    heading theta at its next step, started at theta0."""

    follower: Follower
    reference: Reference
    theta0: float
    theta: float = math.nan  # NaN: theta0

    def __post_init__(self) -> None:
        if math.isnan(self.theta):
            self.theta = self.theta0

    @property
    def vessel(self) -> int:
        return LEADER

    def reference_message(self, step: int) -> StateMessage:
        """The reference's sample of `step`, as the leader's pseudo in-neighbour sends it."""
        return self.reference.message(step, self.theta)._replace(vessel=REFERENCE)

    def message(self, step: int, wall: float = 0.0) -> StateMessage:
        """The leader's message of `step`: the follower law on the reference of that step. Its
        time is the step's: the reference is a function of it, computed here, never late."""
        t = step * self.follower.setup.dt
        self.follower.receive(self.reference_message(step), t)
        return self.follower.step(step, t, wall)

    def advance(self, msg: StateMessage) -> None:
        """The plant over the step of `msg`, and the reference's heading on to the next."""
        self.follower.advance(msg)
        self.theta = self.reference.next_heading(msg.step, self.theta)

    def late(self, last: StateMessage, step: int) -> list[StateMessage]:
        """Steps last.step + 1 .. step - 1, too late to compute: the plant moved on with last's
        command held (Follower.hold_over), and the reference on its own."""
        out = self.follower.hold_over(last, step)
        self._walk(last.step + 1, step)
        return out

    def down(self, last: StateMessage, step: int) -> list[StateMessage]:
        """Back at `step` after being down since `last`: the plant drifted with no thrust
        (Follower.resume), and the reference's heading is walked from its start (a restarted
        process has no memory of it; the vessel's own heading is not the reference's)."""
        out = self.follower.resume(last, step)
        self.theta = self.theta0
        self._walk(0, step)
        return out

    def _walk(self, k0: int, k1: int) -> None:
        """The reference's heading from step k0 on to step k1."""
        for k in range(k0, k1):
            self.theta = self.reference.next_heading(k, self.theta)
