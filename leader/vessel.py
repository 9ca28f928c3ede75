"""The real leader process ([leader] kind = "vessel"): vessel 0 as a vessel, its own plant in
the sea, tracking the feasible reference (eqs. 2-3) with the follower law
(common.control.tracking), and publishing its actual state as vessel 0's message and, where
the vessels sense each other, its presence (agents.presence)."""

from __future__ import annotations

from collections.abc import Set
from dataclasses import dataclass, replace

from flotilla.common.control.follower import Follower
from flotilla.common.control.reference import PathLike
from flotilla.common.control.tracking import TrackingLeader
from flotilla.common.link.plausibility import Bounds
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.vessels import make_leader
from flotilla.common.wire.messages import StateMessage


@dataclass
class VesselLeader:
    leader: TrackingLeader
    vessel: int = 0
    in_neighbours: tuple[int, ...] = ()  # its reference is computed on board, not heard

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> VesselLeader:
        return cls(make_leader(scenario))

    @property
    def follower(self) -> Follower:
        """Its hull, whose presence the followers sense (agents.presence); its filter is off."""
        return self.leader.follower

    @property
    def heading(self) -> float:
        """The reference's heading at the next step (not the vessel's own)."""
        return self.leader.theta

    def follow(self, path: PathLike, bounds: Bounds) -> None:
        """From the next step on, the reference is `path`'s, and the vessel's own view checks
        the reference's samples against `bounds` (they move with the path)."""
        self.leader.reference = replace(self.leader.reference, path=path)  # type: ignore[type-var]
        self.leader.follower.view.bounds = bounds

    def receive(self, msg: StateMessage, now: float, gap_s: float = 0.0) -> None:
        raise AssertionError("the leader listens to no one")

    def step(self, step: int, now: float, wall: float = 0.0,
             alive: Set[int] | None = None) -> StateMessage:
        """Step `step` on the reference of that step, whatever `now` is on the clock: the
        reference is a function of the step, and the leader computes it itself, never late."""
        return self.leader.message(step, wall)

    def advance(self, msg: StateMessage) -> None:
        self.leader.advance(msg)

    def resume(self, last: StateMessage, step: int) -> list[StateMessage]:
        """After being down since `last`: the plant drifted with no thrust until `step` (a
        follower's resume); the reference is where the run's time has taken it."""
        return self.leader.down(last, step)

    def hold_over(self, last: StateMessage, step: int) -> list[StateMessage]:
        """Steps the process was late for: the plant moved on with last's command held."""
        return self.leader.late(last, step)
