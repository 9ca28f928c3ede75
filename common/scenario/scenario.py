"""Scenario: every value a run needs, parsed strictly from a TOML document's data.

Parsing is pure (the caller reads the file). Every error names the key path at fault, e.g.
`follower[2].weights`, so a user can find it in the file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from flotilla.common.control.controller import ControllerParams
from flotilla.common.control.reference import PathLike
from flotilla.common.formation.changes import FormationChange, FormationSchedule
from flotilla.common.formation.graph import LEADER, Formation
from flotilla.common.link.impairments import NOMINAL, Jitter, LinkChannel, LinkImpairment
from flotilla.common.link.neighbours import LinkPolicy
from flotilla.common.plant.current import Current
from flotilla.common.plant.disturbance import (
    Disturbance,
)
from flotilla.common.plant.hull import Hull, nominal
from flotilla.common.plant.model import Vec3, VesselParams, VesselState
from flotilla.common.plant.vessel_types import PAPER
from flotilla.common.safety.filter import FilterParams
from flotilla.common.safety.sensing import Obstacle, SensingConfig
from flotilla.common.scenario.sea import PlantConfig, Sea, model_vessel

LEADER_KINDS = ("virtual", "vessel")


@dataclass(frozen=True, slots=True)
class LeaderVessel:
    """[leader] kind = "vessel": the leader as a vessel of type `hull`, in the scenario's sea
    under `disturbance`, tracking the reference of eqs. 2-3 (common.control.tracking).
    initial: its state at t = 0; None: on the reference, moving as it does."""

    hull: Hull
    disturbance: Disturbance
    initial: VesselState | None = None


@dataclass(frozen=True, slots=True)
class LeaderConfig:
    """path: the scenario file's Path, or, in a commanded run, the Mission its commands made
    of it (common.mission.replay.commanded): every engine samples it alike."""

    path: PathLike
    theta0: float
    vessel: LeaderVessel | None = None  # None: the virtual leader, the reference itself

    @property
    def kind(self) -> str:
        return LEADER_KINDS[self.vessel is not None]


def reference_model(model: VesselParams, leader: LeaderConfig) -> VesselParams:
    """Scenario.reference_model, of [model] and [leader] (the parser's checks need it before
    the Scenario is made)."""
    return model if leader.vessel is None else nominal(leader.vessel.hull)


@dataclass(frozen=True, slots=True)
class FollowerConfig:
    vessel: int
    initial: VesselState
    disturbance: Disturbance
    hull: Hull = PAPER  # the vessel's type (common.scenario.sea)


def afloat(
    leader: LeaderConfig, followers: Mapping[int, FollowerConfig]
) -> Mapping[int, FollowerConfig | LeaderVessel]:
    """Every vessel with a hull in the sea, by id: the followers, and a real leader (vessel 0)
    with them; what the sea's checks take (common.scenario.sea.check_types, check_speeds)."""
    if leader.vessel is None:
        return followers
    return {LEADER: leader.vessel, **followers}


@dataclass(frozen=True, slots=True)
class MetricsConfig:
    tolerance_m: float = 0.1
    final_window_s: float = 5.0


# The paper's model vessels (m11 = 1.6 kg) are 1-2 kg model ships some 0.3-0.4 m long: a
# circle of radius 0.2 m holds such a hull.
HULL_RADIUS_M = 0.2
SAFETY_MARGIN_M = 0.1  # the default safety distance: two hulls and this margin between them


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """How close two vessels may come (common.results.proximity): each hull a circle of
    hull_radius_m about the vessel's position; closer than safety_distance_m (centre to centre) is a
    violation. The default safety distance is two hull radii plus SAFETY_MARGIN_M: 0.5 m.

    What keeps them apart: each follower's safety filter (common.safety.filter; on unless
    [safety] filter = false), on what it senses ([sensing]) of the other vessels and of the
    charted obstacles ([[obstacle]])."""

    hull_radius_m: float = HULL_RADIUS_M
    safety_distance_m: float = 2 * HULL_RADIUS_M + SAFETY_MARGIN_M
    filter: FilterParams = field(default_factory=lambda: FilterParams(on=True))
    sensing: SensingConfig = field(default_factory=SensingConfig)
    obstacles: tuple[Obstacle, ...] = ()


FAULT_KINDS = ("kill", "freeze", "cut")


@dataclass(frozen=True, slots=True)
class Fault:
    """A scripted vessel fault at simulated time at_s, for duration_s (inf: for good).

    kill: SIGKILL the process, restart it after duration_s; freeze: SIGSTOP, SIGCONT after;
    cut: the vessel's links, in and out, lose every message meanwhile.
    """

    vessel: int
    kind: str
    at_s: float
    duration_s: float = math.inf

    @property
    def until_s(self) -> float:
        return self.at_s + self.duration_s


@dataclass(frozen=True, slots=True)
class NetworkConfig:
    """Impairments per link (neighbour -> follower) and the followers' neighbour policy."""

    default: LinkImpairment = NOMINAL
    links: Mapping[tuple[int, int], LinkImpairment] = field(default_factory=dict)
    seed: int = 0
    policy: LinkPolicy = field(default_factory=LinkPolicy)
    # realtime processes: the most one vessel's state stream may take on one link, kbit/s on
    # the air (common.link.send_rate); None: as much as the step rate
    max_kbit_s: float | None = None

    def impairments(
        self, follower: int, neighbour: int, faults: tuple[Fault, ...] = ()
    ) -> tuple[LinkImpairment, ...]:
        own = self.links.get((follower, neighbour), self.default)
        cuts = tuple(
            LinkImpairment(loss=1.0, from_s=f.at_s, until_s=f.until_s)
            for f in faults
            if f.kind == "cut" and f.vessel in (follower, neighbour)
        )
        return (own, *cuts)


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str
    dt: float
    duration: float
    model: VesselParams
    gains: ControllerParams
    leader: LeaderConfig
    formation: Formation
    followers: Mapping[int, FollowerConfig]
    metrics: MetricsConfig
    network: NetworkConfig = field(default_factory=NetworkConfig)
    faults: tuple[Fault, ...] = ()
    formation_changes: tuple[FormationChange, ...] = ()
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    sea: Sea = field(default_factory=Sea)
    type_gains: Mapping[str, ControllerParams] = field(default_factory=dict)  # [controller.TYPE]

    def gains_of(self, vessel: int) -> ControllerParams:
        """The gains of vessel `vessel` (a follower, or a real leader): its type's own, else
        the fleet's."""
        return self.type_gains.get(self.hull_of(vessel).name, self.gains)

    def hull_of(self, vessel: int) -> Hull:
        """The type of vessel `vessel`: a follower, or the leader where it is a vessel."""
        lead = self.leader.vessel
        if vessel == LEADER and lead is not None:
            return lead.hull
        return self.followers[vessel].hull

    def limits_of(self, vessel: int) -> tuple[VesselParams, float, float]:
        """Vessel `vessel`'s controller model (its type's nominal eq. 1) and its actuator
        limits tau1_max, tau2_max (per unit of m11, m33): the [model] vessel's are its gains'
        ([controller], or its type's own table), another type's its thrust and yaw moment over
        its inertia."""
        hull = self.hull_of(vessel)
        model = nominal(hull)
        if hull == self.model_vessel:
            g = self.gains_of(vessel)
            return model, g.tau1_max, g.tau2_max
        return model, hull.surge_force_max_n / model.m11, hull.yaw_moment_max_nm / model.m33

    @property
    def afloat(self) -> Mapping[int, FollowerConfig | LeaderVessel]:
        """Every vessel with a hull (module function afloat)."""
        return afloat(self.leader, self.followers)

    @property
    def reference_model(self) -> VesselParams:
        """The eq. 1 parameters the reference's heading (eqs. 2-3) is integrated with: a real
        leader's own type's, so that the reference is feasible for the vessel that tracks it;
        else [model]'s."""
        return reference_model(self.model, self.leader)

    @property
    def model_vessel(self) -> Hull:
        """The [model] vessel as a type: what a follower without a `type` is."""
        g = self.gains
        return model_vessel(self.model, g.tau1_max, g.tau2_max)

    @property
    def schedule(self) -> FormationSchedule:
        """The slots over the run: the followers' own, changed by [[formation_change]]."""
        return FormationSchedule(self.formation.slots, self.formation_changes)

    def channels(self, follower: int) -> dict[int, LinkChannel]:
        """The impaired links into `follower`, by neighbour (nominal links are left out)."""
        out = {}
        for e in self.formation.in_edges[follower]:
            imps = self.network.impairments(follower, e.neighbour, self.faults)
            if any(not i.is_nominal for i in imps):
                out[e.neighbour] = LinkChannel(imps, self.network.seed, follower, e.neighbour)
        return out

    @property
    def steps(self) -> int:
        """Number of integration steps; a run records steps + 1 samples, t = 0 .. duration."""
        return round(self.duration / self.dt)


def with_network(
    scenario: Scenario,
    delay_ms: float | None = None,
    jitter_ms: float | None = None,
    loss: float | None = None,
    compensate: bool | None = None,
    seed: int | None = None,
) -> Scenario:
    """The scenario with every link's impairment (and the policy) changed, e.g. for a sweep."""
    net = scenario.network

    def change(imp: LinkImpairment) -> LinkImpairment:
        return replace(
            imp,
            delay_ms=imp.delay_ms if delay_ms is None else delay_ms,
            jitter=imp.jitter if jitter_ms is None else Jitter(
                "uniform" if jitter_ms > 0 else "none", jitter_ms),
            loss=imp.loss if loss is None else loss,
        )

    policy = net.policy if compensate is None else replace(net.policy, compensate=compensate)
    return replace(scenario, network=NetworkConfig(
        change(net.default), {k: change(v) for k, v in net.links.items()},
        net.seed if seed is None else seed, policy, net.max_kbit_s,
    ))


def with_initial_poses(scenario: Scenario, poses: Mapping[int, Vec3]) -> Scenario:
    """The same scenario with other initial poses (at rest), e.g. for a Monte-Carlo draw."""
    followers = {
        v: replace(f, initial=VesselState(*poses[v], 0.0, 0.0, 0.0))
        for v, f in scenario.followers.items()
    }
    return replace(scenario, followers=followers)


def with_current(scenario: Scenario, current: Current) -> Scenario:
    """The same scenario in another current (e.g. `--current`, a sweep, a Monte-Carlo draw)."""
    return replace(scenario, sea=replace(scenario.sea, current=current))


def with_plant(scenario: Scenario, plant: PlantConfig) -> Scenario:
    """The same scenario with another [plant] (e.g. a Monte-Carlo draw of the model error)."""
    return replace(scenario, sea=replace(scenario.sea, plant=plant))
