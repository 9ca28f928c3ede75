"""The reference simulation: the whole fleet in one process, through the same step functions
the vessel processes use (common.vessel). Every distributed run is compared against it.

Within a step, vessels are evaluated in topological order and each uses its in-neighbours'
messages of that same step; then every plant is integrated over the step.
"""

from __future__ import annotations

from dataclasses import dataclass

from common.config import Scenario
from common.messages import StateMessage
from common.reference import advance_heading, leader_sample
from common.vessel import (
    FollowerMemory,
    FollowerSetup,
    follower_advance,
    follower_decide,
    leader_message,
    start_memory,
)


def follower_setup(scenario: Scenario, vessel: int) -> FollowerSetup:
    return FollowerSetup(
        vessel,
        scenario.model,
        scenario.gains,
        scenario.formation.in_edges[vessel],
        scenario.dt,
        scenario.followers[vessel].disturbance,
    )


@dataclass(frozen=True, slots=True)
class LeaderStepper:
    """The virtual leader: its reference sample at step k and its heading for step k + 1."""

    scenario: Scenario

    def message(self, step: int, theta: float, wall: float = 0.0) -> StateMessage:
        sc = self.scenario
        return leader_message(
            leader_sample(sc.model, sc.leader.path, theta, step * sc.dt), step, wall
        )

    def next_heading(self, step: int, theta: float) -> float:
        sc = self.scenario
        return advance_heading(sc.model, sc.leader.path, theta, step * sc.dt, sc.dt)


def simulate(scenario: Scenario) -> list[StateMessage]:
    """Every vessel's message at every step k = 0 .. steps, in step then topological order."""
    leader = LeaderStepper(scenario)
    setups = {v: follower_setup(scenario, v) for v in scenario.formation.followers}
    mems: dict[int, FollowerMemory] = {
        v: start_memory(scenario.followers[v].initial) for v in setups
    }
    theta = scenario.leader.theta0
    rows: list[StateMessage] = []
    for k in range(scenario.steps + 1):
        inbox = {0: leader.message(k, theta)}
        rows.append(inbox[0])
        for v, setup in setups.items():
            msg, mems[v] = follower_decide(setup, mems[v], k, inbox)
            inbox[v] = msg
            rows.append(msg)
        if k == scenario.steps:
            break
        theta = leader.next_heading(k, theta)
        for v, setup in setups.items():
            mems[v] = follower_advance(setup, mems[v], inbox[v])
    return rows
