"""The reference simulation: the whole fleet in one process, through the same step functions
the vessel processes use (common.vessel). Every distributed run is compared against it.

Within a step, vessels are evaluated in topological order and each uses its in-neighbours'
messages of that same step; then every plant is integrated over the step.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass

from common.config import Scenario
from common.messages import StateMessage
from common.neighbours import NeighbourView
from common.plausibility import Bounds, bounds_of
from common.reference import advance_heading, leader_sample
from common.vessel import Follower, FollowerSetup, leader_message, start_memory


def follower_setup(scenario: Scenario, vessel: int) -> FollowerSetup:
    return FollowerSetup(
        vessel,
        scenario.model,
        scenario.gains,
        scenario.formation.in_edges[vessel],
        scenario.dt,
        scenario.followers[vessel].disturbance,
        None if scenario.schedule.static else scenario.schedule,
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


def make_follower(
    scenario: Scenario, vessel: int, lockstep: bool = True, bounds: Bounds | None = None
) -> Follower:
    """Follower `vessel` at its initial state, with the scenario's links into it (in lockstep,
    delays count in whole steps; in realtime, in seconds on the wall clock), checking every
    message against `bounds` (by default the scenario's, common.plausibility)."""
    view = NeighbourView(scenario.formation.in_edges[vessel], scenario.channels(vessel),
                         scenario.network.policy, quantum=scenario.dt if lockstep else 0.0,
                         bounds=bounds or bounds_of(scenario))
    return Follower(follower_setup(scenario, vessel),
                    start_memory(scenario.followers[vessel].initial), view)


def simulate(scenario: Scenario) -> list[StateMessage]:
    """Every vessel's message at every step k = 0 .. steps, in step then topological order.

    Keeping them all, this pauses the garbage collector (see _collector_paused); a consumer of
    simulate_steps keeps only what it needs and leaves the collector alone."""
    with _collector_paused():
        return [m for sent in simulate_steps(scenario) for m in sent.values()]


def simulate_steps(scenario: Scenario) -> Iterator[Mapping[int, StateMessage]]:
    """Each step's messages, vessel -> message in topological order, as the step is taken:
    a consumer keeps what it needs, never the whole run's messages.

    A vessel process's faults (kill, freeze) need processes: here only the network's
    impairments and cuts apply.
    """
    leader = LeaderStepper(scenario)
    bounds = bounds_of(scenario)  # once: it samples the leader's path
    followers = {v: make_follower(scenario, v, bounds=bounds) for v in scenario.formation.followers}
    theta = scenario.leader.theta0
    steps, dt = scenario.steps, scenario.dt
    for k in range(steps + 1):
        now = k * dt
        sent = {0: leader.message(k, theta)}
        for v, f in followers.items():
            for j in f.in_neighbours:
                f.receive(sent[j], now)
            sent[v] = f.step(k, now)
        yield sent
        if k == steps:
            break
        theta = leader.next_heading(k, theta)
        for v, f in followers.items():
            f.advance(sent[v])


@contextmanager
def _collector_paused() -> Iterator[None]:
    """The cyclic garbage collector off meanwhile (and back as it was after).

    Every row kept is a NamedTuple, which the collector tracks for ever (it lets go only of
    plain tuples of atoms), so its full passes walk all the rows so far, again and again: a
    fifth of the time of a 100-follower run. A step makes no reference cycles: there is nothing
    for it to find, and reference counting frees every temporary as before.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
