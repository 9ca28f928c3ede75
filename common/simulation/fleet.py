"""The reference simulation: the whole fleet in one process, through the same step functions
the vessel processes use (common.control.follower). Every distributed run is compared against it.
It runs them compiled (common.simulation.compiled) wherever that engine models the scenario,
interpreted elsewhere; the numbers are the same.

Within a step, vessels are evaluated in topological order and each uses its in-neighbours'
messages of that same step; then every plant is integrated over the step.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Literal, Protocol

from flotilla.common.control.follower import Follower
from flotilla.common.control.tracking import TrackingLeader
from flotilla.common.formation.graph import LEADER
from flotilla.common.link.plausibility import Bounds
from flotilla.common.results.record import BLOCK_MESSAGES, RunRecord, record_blocks
from flotilla.common.scenario.message_bounds import bounds_of
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.plan import (
    compiled_blocks,
    messages_of,
    record_of_rows,
    unsupported,
)
from flotilla.common.simulation.vessels import LeaderStepper, make_follower, make_leader
from flotilla.common.wire.messages import StateMessage

Engine = Literal["compiled", "scalar"]


def simulate(scenario: Scenario, engine: Engine = "compiled") -> list[StateMessage]:
    """Every vessel's message at every step k = 0 .. steps, in step then topological order.

    Keeping them all, this pauses the garbage collector (see _collector_paused); a consumer of
    simulate_steps keeps only what it needs and leaves the collector alone."""
    with _collector_paused():
        return [m for sent in simulate_steps(scenario, engine) for m in sent.values()]


def simulate_steps(
    scenario: Scenario, engine: Engine = "compiled"
) -> Iterator[Mapping[int, StateMessage]]:
    """Each step's messages, vessel -> message in topological order, as the step is taken:
    a consumer keeps what it needs, never the whole run's messages.

    engine "compiled" runs the kernel compiled (common.simulation.compiled) where it models
    the scenario, "scalar" interpreted, one vessel step at a time: the same numbers.
    A vessel process's faults (kill, freeze) need processes: here only the network's
    impairments and cuts apply.
    """
    if engine == "scalar" or unsupported(scenario) is not None:
        yield from reference_steps(scenario)
        return
    done = 0
    for plan, k0, rows in compiled_blocks(scenario, _block_steps(scenario)):
        yield from messages_of(plan, k0, rows)
        done = k0 + len(rows)
    yield from _reference_from(scenario, done)


def simulate_records(scenario: Scenario, engine: Engine = "compiled") -> Iterator[RunRecord]:
    """The run as records (results.record) of consecutive whole steps, BLOCK_MESSAGES
    messages or so each: simulate_steps' messages, without making them where it is compiled."""
    vessels = scenario.formation.vessels
    block = _block_steps(scenario)
    if engine == "scalar" or unsupported(scenario) is not None:
        yield from record_blocks(reference_steps(scenario), vessels, block * len(vessels))
        return
    done = 0
    for plan, k0, rows in compiled_blocks(scenario, block):
        if len(rows):
            yield record_of_rows(plan, k0, rows)
        done = k0 + len(rows)
    yield from record_blocks(_reference_from(scenario, done), vessels, block * len(vessels))


def _block_steps(scenario: Scenario) -> int:
    return max(1, BLOCK_MESSAGES // len(scenario.formation.vessels))


def _reference_from(scenario: Scenario, step: int) -> Iterator[Mapping[int, StateMessage]]:
    """The reference's steps from `step` on (none if the compiled run went to the end): where
    a compiled run stopped, at a state or a message outside the plausibility bounds, which
    the reference's neighbour views handle as they come."""
    if step > scenario.steps:
        return
    for k, sent in enumerate(reference_steps(scenario)):
        if k >= step:
            yield sent


def reference_steps(scenario: Scenario) -> Iterator[Mapping[int, StateMessage]]:
    """simulate_steps, interpreted: the Follower objects a vessel process runs, one vessel
    step at a time, with their neighbour views."""
    bounds = bounds_of(scenario)  # once: it samples the leader's path
    leader = _leader(scenario, bounds)
    followers = {v: make_follower(scenario, v, bounds=bounds) for v in scenario.formation.followers}
    steps, dt = scenario.steps, scenario.dt
    for k in range(steps + 1):
        now = k * dt
        sense_each_other(followers, k, _hull(leader))
        sent = {LEADER: leader.message(k)}
        for v, f in followers.items():
            for j in f.in_neighbours:
                f.receive(sent[j], now)
            sent[v] = f.step(k, now)
        yield sent
        if k == steps:
            break
        leader.advance(sent[LEADER])
        for v, f in followers.items():
            f.advance(sent[v])


class _Leader(Protocol):
    """Vessel 0 as reference_steps drives it: its message of a step, and on to the next."""

    def message(self, step: int) -> StateMessage: ...

    def advance(self, msg: StateMessage) -> None: ...


@dataclass
class _VirtualLeader:
    """The virtual leader: the reference itself, stepped on its heading."""

    reference: LeaderStepper
    theta: float

    def message(self, step: int) -> StateMessage:
        return self.reference.message(step, self.theta)

    def advance(self, msg: StateMessage) -> None:
        self.theta = self.reference.next_heading(msg.step, self.theta)


def _leader(scenario: Scenario, bounds: Bounds) -> _Leader:
    """The scenario's leader: virtual, or a vessel tracking the reference ([leader] kind)."""
    if scenario.leader.vessel is None:
        return _VirtualLeader(LeaderStepper(scenario), scenario.leader.theta0)
    return make_leader(scenario, bounds)


def _hull(leader: _Leader) -> Follower | None:
    """A real leader's hull (its Follower), which the followers sense; None: virtual."""
    return leader.follower if isinstance(leader, TrackingLeader) else None


def sense_each_other(
    followers: Mapping[int, Follower], step: int, leader: Follower | None = None
) -> None:
    """At a sensing instant, every follower senses every other vessel (its state at `step`,
    before the step: what its presence says), a real leader's hull (`leader`) first, and the
    charted obstacles (common.safety.sensing). A virtual leader (None) is a reference, not a
    hull: no one senses it. A real leader senses no one: its filter is off (docs/method.md,
    section 9)."""
    hulls = dict(followers) if leader is None else {LEADER: leader, **followers}
    for f in followers.values():
        if f.senses_at(step):
            for j, other in hulls.items():
                f.sense_vessel(j, other.mem.state, step)
            f.sense_obstacles(step)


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
