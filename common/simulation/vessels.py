"""A scenario's vessels as the step objects every run mode drives: the virtual leader's
stepper and each follower at its initial state, with its links and its plausibility bounds.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from flotilla.common.control.follower import Follower, FollowerSetup, start_memory
from flotilla.common.control.leader import leader_message
from flotilla.common.control.reference import advance_heading, leader_sample
from flotilla.common.link.neighbours import NeighbourView
from flotilla.common.link.plausibility import Bounds
from flotilla.common.plant.environment import Environment
from flotilla.common.plant.hull import nominal
from flotilla.common.plant.plant import plant_for
from flotilla.common.scenario.message_bounds import bounds_of
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.scenario.sea import plant_hull
from flotilla.common.wire.messages import StateMessage


def follower_setup(scenario: Scenario, vessel: int) -> FollowerSetup:
    """Follower `vessel`'s controller (its type's nominal model and limits) and its plant (what
    the vessel really is, common.scenario.sea, in the scenario's sea)."""
    f = scenario.followers[vessel]
    sea = scenario.sea
    model = nominal(f.hull)
    gains = scenario.gains_of(vessel)
    if f.hull != scenario.model_vessel:  # [controller]'s limits are the [model] vessel's
        gains = replace(gains, tau1_max=f.hull.surge_force_max_n / model.m11,
                        tau2_max=f.hull.yaw_moment_max_nm / model.m33)
    wind = None if sea.wind is None else sea.wind.for_vessel(vessel)
    environment = Environment(sea.current, wind, f.disturbance)
    return FollowerSetup(
        vessel,
        model,
        gains,
        scenario.formation.in_edges[vessel],
        scenario.dt,
        plant_for(plant_hull(f.hull, sea.plant, vessel), model, environment),
        None if scenario.schedule.static else scenario.schedule,
        scenario.safety.filter,
        scenario.safety.sensing,
        scenario.safety.obstacles,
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
    message against `bounds` (by default the scenario's, common.link.plausibility)."""
    view = NeighbourView(scenario.formation.in_edges[vessel], scenario.channels(vessel),
                         scenario.network.policy, quantum=scenario.dt if lockstep else 0.0,
                         bounds=bounds or bounds_of(scenario))
    return Follower(follower_setup(scenario, vessel),
                    start_memory(scenario.followers[vessel].initial), view)
