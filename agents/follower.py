"""A follower vessel process: its own plant and its own controller, over Zenoh."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from common.config import Scenario
from common.messages import StateMessage
from common.simulation import follower_setup
from common.vessel import (
    FollowerMemory,
    FollowerSetup,
    follower_advance,
    follower_decide,
    follower_hold,
    start_memory,
)


@dataclass
class FollowerStepper:
    setup: FollowerSetup
    mem: FollowerMemory

    @classmethod
    def from_scenario(cls, scenario: Scenario, vessel: int) -> FollowerStepper:
        return cls(
            follower_setup(scenario, vessel), start_memory(scenario.followers[vessel].initial)
        )

    @property
    def vessel(self) -> int:
        return self.setup.vessel

    @property
    def in_neighbours(self) -> tuple[int, ...]:
        return tuple(e.neighbour for e in self.setup.edges)

    def decide(self, step: int, inbox: Mapping[int, StateMessage], wall: float) -> StateMessage:
        msg, self.mem = follower_decide(self.setup, self.mem, step, inbox, wall)
        return msg

    def hold(self, step: int, wall: float) -> StateMessage:
        msg, self.mem = follower_hold(self.setup, self.mem, step, wall)
        return msg

    def advance(self, msg: StateMessage) -> None:
        self.mem = follower_advance(self.setup, self.mem, msg)
