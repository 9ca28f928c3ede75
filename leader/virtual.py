"""The virtual leader process: publishes the feasible reference (eqs. 2-3) as vessel 0."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from common.config import Scenario
from common.messages import StateMessage
from common.simulation import LeaderStepper


@dataclass
class VirtualLeader:
    reference: LeaderStepper
    theta: float
    vessel: int = 0
    in_neighbours: tuple[int, ...] = ()

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> VirtualLeader:
        return cls(LeaderStepper(scenario), scenario.leader.theta0)

    def decide(self, step: int, inbox: Mapping[int, StateMessage], wall: float) -> StateMessage:
        return self.reference.message(step, self.theta, wall)

    def hold(self, step: int, wall: float) -> StateMessage:
        return self.decide(step, {}, wall)  # the reference needs no one

    def advance(self, msg: StateMessage) -> None:
        self.theta = self.reference.next_heading(msg.step, self.theta)
