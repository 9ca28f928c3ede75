"""A scenario's vessels as the step objects every run mode drives: the virtual leader's
stepper, or the real leader (common.control.tracking) at its start, and each follower at its
initial state, with its links and its plausibility bounds.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from flotilla.common.control.follower import NO_FILTER, Follower, FollowerSetup, start_memory
from flotilla.common.control.leader import leader_message
from flotilla.common.control.reference import PathLike, advance_heading, leader_sample
from flotilla.common.control.tracking import REFERENCE_EDGE, TrackingLeader
from flotilla.common.formation.changes import FormationSchedule
from flotilla.common.formation.graph import LEADER, Edge
from flotilla.common.link.neighbours import NeighbourView
from flotilla.common.link.plausibility import Bounds
from flotilla.common.plant.disturbance import Disturbance
from flotilla.common.plant.environment import Environment
from flotilla.common.plant.model import VesselState
from flotilla.common.plant.plant import plant_for
from flotilla.common.safety.filter import FilterParams
from flotilla.common.scenario.message_bounds import bounds_of
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.scenario.sea import plant_hull
from flotilla.common.wire.messages import StateMessage


def follower_setup(scenario: Scenario, vessel: int) -> FollowerSetup:
    """Follower `vessel`'s controller (its type's nominal model and limits) and its plant (what
    the vessel really is, common.scenario.sea, in the scenario's sea)."""
    f = scenario.followers[vessel]
    schedule = None if scenario.schedule.static else scenario.schedule
    return _vessel_setup(scenario, vessel, f.disturbance, scenario.formation.in_edges[vessel],
                         schedule, scenario.safety.filter)


def leader_setup(scenario: Scenario) -> FollowerSetup:
    """A real leader's ([leader] kind = "vessel"), as a follower's: its type, its plant in the
    sea, its one in-edge the reference (common.control.tracking). Its safety filter is off:
    it senses no one, and yields to no one (every follower senses it and keeps clear of it,
    common.simulation.fleet.sense_each_other): the reference its followers track stays the
    reference (docs/method.md, section 9)."""
    lead = scenario.leader.vessel
    assert lead is not None, "a virtual leader has no plant"
    return _vessel_setup(scenario, LEADER, lead.disturbance, (REFERENCE_EDGE,), None, NO_FILTER)


def _vessel_setup(
    scenario: Scenario,
    vessel: int,
    disturbance: Disturbance,
    edges: tuple[Edge, ...],
    schedule: FormationSchedule | None,
    safety: FilterParams,
) -> FollowerSetup:
    """Vessel `vessel`'s controller and plant (its type, scenario.hull_of), over `edges`."""
    hull = scenario.hull_of(vessel)
    sea = scenario.sea
    model, tau1_max, tau2_max = scenario.limits_of(vessel)
    gains = replace(scenario.gains_of(vessel), tau1_max=tau1_max, tau2_max=tau2_max)
    wind = None if sea.wind is None else sea.wind.for_vessel(vessel)
    environment = Environment(sea.current, wind, disturbance)
    return FollowerSetup(
        vessel,
        model,
        gains,
        edges,
        scenario.dt,
        plant_for(plant_hull(hull, sea.plant, vessel), model, environment),
        schedule,
        safety,
        scenario.safety.sensing,
        scenario.safety.obstacles,
    )


@dataclass(frozen=True, slots=True)
class LeaderStepper:
    """The virtual leader: its reference sample at step k and its heading for step k + 1, on
    `path` (None: the scenario's leader path; a live leader's Mission under the operator's
    commands, leader.mission_control, is swapped in with dataclasses.replace)."""

    scenario: Scenario
    path: PathLike | None = None

    @property
    def reference_path(self) -> PathLike:
        return self.scenario.leader.path if self.path is None else self.path

    def message(self, step: int, theta: float, wall: float = 0.0) -> StateMessage:
        sc = self.scenario
        return leader_message(
            leader_sample(sc.reference_model, self.reference_path, theta, step * sc.dt), step,
            wall,
        )

    def next_heading(self, step: int, theta: float) -> float:
        sc = self.scenario
        return advance_heading(sc.reference_model, self.reference_path, theta, step * sc.dt,
                               sc.dt)


def make_follower(
    scenario: Scenario, vessel: int, lockstep: bool = True, bounds: Bounds | None = None
) -> Follower:
    """Follower `vessel` at its initial state, with the scenario's links into it (in lockstep,
    delays count in whole steps; in realtime, in seconds on the wall clock), checking every
    message against `bounds` (by default the scenario's, common.link.plausibility)."""
    view = NeighbourView(scenario.formation.in_edges[vessel], scenario.channels(vessel),
                         scenario.network.policy, quantum=scenario.dt if lockstep else 0.0,
                         bounds=bounds or bounds_of(scenario),
                         exact_leader=scenario.leader.vessel is None)
    return Follower(follower_setup(scenario, vessel),
                    start_memory(scenario.followers[vessel].initial), view)


def make_leader(scenario: Scenario, bounds: Bounds | None = None) -> TrackingLeader:
    """A real leader at its start (leader_start), tracking the reference from its theta0; its
    own state checked against `bounds` (by default the scenario's) as a follower's is."""
    view = NeighbourView((REFERENCE_EDGE,), bounds=bounds or bounds_of(scenario))
    follower = Follower(leader_setup(scenario), start_memory(leader_start(scenario)), view)
    return TrackingLeader(follower, LeaderStepper(scenario), scenario.leader.theta0)


def leader_start(scenario: Scenario) -> VesselState:
    """A real leader's state at t = 0: its [leader] pose and velocity, else its reference's."""
    lead = scenario.leader.vessel
    assert lead is not None, "a virtual leader has no plant"
    if lead.initial is not None:
        return lead.initial
    m = LeaderStepper(scenario).message(0, scenario.leader.theta0)
    return VesselState(*m.pose, *m.nu)
