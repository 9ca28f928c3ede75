"""The virtual leader process: publishes the feasible reference (eqs. 2-3) as vessel 0."""

from __future__ import annotations

from collections.abc import Set
from dataclasses import dataclass, replace

from flotilla.common.control.reference import PathLike
from flotilla.common.link.plausibility import Bounds
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.vessels import LeaderStepper
from flotilla.common.wire.messages import StateMessage


@dataclass
class VirtualLeader:
    reference: LeaderStepper
    theta: float
    vessel: int = 0
    in_neighbours: tuple[int, ...] = ()

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> VirtualLeader:
        return cls(LeaderStepper(scenario), scenario.leader.theta0)

    @property
    def heading(self) -> float:
        """The reference's heading at the next step."""
        return self.theta

    def follow(self, path: PathLike, bounds: Bounds) -> None:
        """From the next step on, the reference is `path`'s (the bounds are a real leader's)."""
        self.reference = replace(self.reference, path=path)

    def receive(self, msg: StateMessage, now: float, gap_s: float = 0.0) -> None:
        raise AssertionError("the leader listens to no one")

    def step(self, step: int, now: float, wall: float = 0.0,
             alive: Set[int] | None = None) -> StateMessage:
        return self.reference.message(step, self.theta, wall)

    def advance(self, msg: StateMessage) -> None:
        self.theta = self.reference.next_heading(msg.step, self.theta)

    def resume(self, last: StateMessage, step: int) -> list[StateMessage]:
        """The reference is a function of time: walk the heading on, and the steps between are
        the reference's own (a virtual leader has no plant to drift)."""
        self.theta = last.pose[2]
        self.advance(last)
        return self.hold_over(last, step)

    def hold_over(self, last: StateMessage, step: int) -> list[StateMessage]:
        """Steps the process was late for are the reference's own, as after a resume."""
        out = []
        for k in range(last.step + 1, step):
            m = self.step(k, k * self.reference.scenario.dt)
            out.append(m)
            self.advance(m)
        return out
