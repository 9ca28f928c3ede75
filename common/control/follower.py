"""One vessel's step, shared by the reference simulation and the vessel processes.

A step k of follower i: read the relative pose of each in-neighbour (the sensor), run the
controller on the in-neighbours' step-k messages, measure its own acceleration under the new
inputs, publish; then integrate the plant over [t_k, t_k + dt] with the inputs held.

The step's arithmetic is kernel (common.kernel): neighbour_input, decide and measure, which
the compiled engine runs as they are; the rest moves messages in and out of them.
"""

from __future__ import annotations

import math
from bisect import insort
from collections.abc import Mapping, Set
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import NamedTuple

from flotilla.common.control.controller import (
    JERK_FILTER_START,
    NO_OWN_HEADING,
    ControllerParams,
    ControlOutput,
    JerkFilter,
    NeighbourInput,
    OwnHeading,
    Vec2,
    control,
    update_jerk,
)
from flotilla.common.control.disturbance_estimate import (
    NO_ESTIMATE,
    DisturbanceEstimate,
    update_estimate,
)
from flotilla.common.formation.changes import FormationSchedule
from flotilla.common.formation.graph import LEADER, Edge
from flotilla.common.kernel import kernel
from flotilla.common.link.neighbours import NeighbourView
from flotilla.common.plant.model import Vec3, VesselParams, VesselState, motion_of
from flotilla.common.plant.plant import Derivative, Plant
from flotilla.common.safety.filter import FilterOutput, FilterParams, safety_filter
from flotilla.common.safety.sensing import (
    OBSTACLE,
    Contact,
    Obstacle,
    SensingConfig,
    in_range,
    obstacle_contact,
    sample_noise,
    vessel_contact,
)
from flotilla.common.wire.messages import Diagnostics, StateMessage

NO_FILTER = FilterParams()


@dataclass(frozen=True, slots=True)
class FollowerSetup:
    vessel: int
    model: VesselParams  # the controller's: its nominal eq. 1 parameters
    gains: ControllerParams
    edges: tuple[Edge, ...]
    dt: float
    plant: Plant  # the world's: what the vessel really is, in the water it is in
    schedule: FormationSchedule | None = None  # None: the edges' offsets hold for the whole run
    safety: FilterParams = NO_FILTER  # off unless the scenario's [safety] says so
    sensing: SensingConfig = field(default_factory=SensingConfig)
    obstacles: tuple[Obstacle, ...] = ()


class FollowerMemory(NamedTuple):
    """All a follower carries from one step to the next (its durable state)."""

    state: VesselState
    prev_psi: float  # NaN: none
    jerk: JerkFilter
    estimate: DisturbanceEstimate = NO_ESTIMATE  # of the current and matched disturbances
    own_heading: OwnHeading = NO_OWN_HEADING  # the memory of heading_reference = "own"


def start_memory(initial: VesselState) -> FollowerMemory:
    return FollowerMemory(initial, math.nan, JERK_FILTER_START, NO_ESTIMATE, NO_OWN_HEADING)


@kernel
def relative_pose(own: VesselState, other: Vec3) -> Vec3:
    """q_i - q_j as a relative-position sensor on vessel i would measure it."""
    return (own.x - other[0], own.y - other[1], own.theta - other[2])


@kernel
def neighbour_input(
    weight: float,
    own: VesselState,
    pose: Vec3,
    qd: Vec3,
    qdd: Vec3,
    qddd: Vec3,
    age: float,
    crab: Vec3,
    slot: tuple[Vec2, Vec2, Vec2, Vec2],
    slot_heading: float,
) -> NeighbourInput:
    """What the controller takes of in-neighbour j's message: the relative pose the sensor
    measures, and j's motion plus its slot's (the slot l_ij(t) and its first three rates,
    zero where the slot holds; common.formation.changes)."""
    (l1, l2), (v1, v2), (a1, a2), (j1, j2) = slot
    return NeighbourInput(
        weight,
        (l1, l2, slot_heading),
        relative_pose(own, pose),
        (qd[0] + v1, qd[1] + v2, qd[2]),
        (qdd[0] + a1, qdd[1] + a2, qdd[2]),
        (qddd[0] + j1, qddd[1] + j2, qddd[2]),
        age,
        crab,
    )


@kernel
def decide(
    model: VesselParams,
    gains: ControllerParams,
    mem: FollowerMemory,
    neighbours: list[NeighbourInput],
    dt: float,
) -> ControlOutput:
    """The controller (common.control.controller) on the vessel's own state and memory."""
    _, _, theta, vx, vy, w = mem.state
    return control(model, gains, theta, (vx, vy, w), neighbours, dt, mem.prev_psi,
                   mem.estimate, mem.own_heading)


@kernel
def measure(
    model: VesselParams,
    gains: ControllerParams,
    mem: FollowerMemory,
    tau1: float,
    tau2: float,
    d: Derivative,
    dt: float,
    psi: float,
) -> tuple[Vec3, Vec3, FollowerMemory]:
    """q' and q'' (what the navigation sensors measure, from the plant's derivative `d` under
    the step's inputs), and the memory after the step: the jerk filter and the estimate moved
    on, psi kept for the paper's equivalent control."""
    s = mem.state
    qd, qdd = motion_of(s, d)
    jerk = update_jerk(mem.jerk, qdd, dt, gains.jerk_filter_s)
    _, _, theta, vx, vy, w = s
    estimate = update_estimate(model, mem.estimate, theta, (vx, vy, w), (tau1, tau2),
                               (d[3], d[4], d[5]), dt, gains.estimate_time_constant_s,
                               gains.estimate_current)
    return qd, qdd, FollowerMemory(s, psi, jerk, estimate, mem.own_heading)


STILL_SLOT = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))


def follower_decide(
    setup: FollowerSetup,
    mem: FollowerMemory,
    step: int,
    inbox: Mapping[int, StateMessage],
    wall: float = 0.0,
    edges: tuple[Edge, ...] | None = None,
    contacts: list[Contact] | None = None,
) -> tuple[StateMessage, FollowerMemory]:
    """Controls for step `step` from the in-neighbours' messages in `inbox` (over `edges`, by
    default all of the follower's, with their weights), through the safety filter on the
    vessel's `contacts` (common.safety.filter)."""
    s = mem.state
    neighbours = []
    schedule = setup.schedule
    t = step * setup.dt
    for e in setup.edges if edges is None else edges:
        m = inbox[e.neighbour]
        d = m.diagnostics
        crab = (0.0, 0.0, 0.0) if d is None else (d.crab, d.crab_rate, d.crab_accel)
        if schedule is None:
            slot, slot_heading = ((e.offset[0], e.offset[1]), *STILL_SLOT[1:]), e.offset[2]
        else:  # a moving slot: q_j + l_ij(t) (common.formation.changes)
            slot, slot_heading = schedule.offset(setup.vessel, e.neighbour, t), 0.0
        neighbours.append(neighbour_input(
            e.weight, s, m.pose, m.qd, m.qdd, m.qddd, t - m.t, crab, slot, slot_heading
        ))
    tau1, tau2, z1, z2, z3, sv, law, psi, heading = decide(
        setup.model, setup.gains, mem, neighbours, setup.dt
    )
    safe = keep_clear(setup, mem, t, tau1, tau2, contacts)
    current = mem.estimate.current
    diag = Diagnostics(safe.tau1, safe.tau2, z1, z2, z3, sv, law, *current, *heading.crab,
                       *_filtered(safe, tau1, tau2))
    return _measured(setup, mem._replace(own_heading=heading.own), step, wall, diag, psi)


def keep_clear(setup: FollowerSetup, mem: FollowerMemory, t: float, tau1: float, tau2: float,
               contacts: list[Contact] | None) -> FilterOutput:
    """The inputs (tau1, tau2) through the vessel's safety filter on its contacts."""
    g = setup.gains
    return safety_filter(setup.model, setup.safety, g.tau1_max, g.tau2_max, mem.state,
                         contacts or [], t, tau1, tau2)


def _filtered(safe: FilterOutput, tau1: float, tau2: float) -> tuple[float, float, float, float]:
    """Diagnostics' safety fields: the filter's change to each input, its status, its contact."""
    return (safe.tau1 - tau1, safe.tau2 - tau2, float(safe.status), float(safe.binding))


def _measured(
    setup: FollowerSetup,
    mem: FollowerMemory,
    step: int,
    wall: float,
    diag: Diagnostics,
    psi: float,
) -> tuple[StateMessage, FollowerMemory]:
    """The step's message: the vessel's own acceleration under the step's inputs (what an IMU
    would measure, disturbance included), its jerk estimate, and from that acceleration the
    step's reading of the current (common.control.disturbance_estimate)."""
    t = step * setup.dt
    d = setup.plant.derivative(mem.state, diag.tau1, diag.tau2, t)
    qd, qdd, mem = measure(setup.model, setup.gains, mem, diag.tau1, diag.tau2, d, setup.dt, psi)
    x, y, theta, vx, vy, w = mem.state
    msg = StateMessage(
        setup.vessel, step, t, wall, (x, y, theta), (vx, vy, w), qd, qdd, mem.jerk.jerk, diag
    )
    return msg, mem


def follower_hold(
    setup: FollowerSetup, mem: FollowerMemory, step: int, wall: float = 0.0,
    contacts: list[Contact] | None = None,
) -> tuple[StateMessage, FollowerMemory]:
    """A step with no usable neighbour data: no thrust, the vessel drifts (law "hold"), but
    for what its safety filter asks to keep clear of its contacts."""
    safe = keep_clear(setup, mem, step * setup.dt, 0.0, 0.0, contacts)
    current = mem.estimate.current
    diag = Diagnostics(safe.tau1, safe.tau2, 0.0, 0.0, 0.0, 0.0, "hold", *current, 0.0, 0.0,
                       0.0, *_filtered(safe, 0.0, 0.0))
    return _measured(setup, mem, step, wall, diag, math.nan)


def follower_late(
    setup: FollowerSetup, mem: FollowerMemory, step: int, held: Diagnostics
) -> tuple[StateMessage, FollowerMemory]:
    """A step the vessel's computer was too late to compute: the plant moves on under the
    command it holds (the last one it computed), law "late"; a vessel holding with no thrust
    (law "hold") goes on holding."""
    law = "hold" if held.law == "hold" else "late"
    return _measured(setup, mem, step, 0.0, held._replace(law=law), mem.prev_psi)


def follower_advance(
    setup: FollowerSetup, mem: FollowerMemory, msg: StateMessage
) -> FollowerMemory:
    """Integrate the plant over [t_k, t_k + dt] with the step's inputs held."""
    d = msg.diagnostics
    assert d is not None
    state = setup.plant.step(mem.state, d.tau1, d.tau2, msg.t, setup.dt)
    return mem._replace(state=state)


@dataclass
class Follower:
    """A follower as every run mode drives it: messages in, one step out, the plant advanced.

    Between the network and the controller sits its NeighbourView (impairments, staleness,
    prediction, re-weighting): the reference simulation and the vessel process share all of it.
    """

    setup: FollowerSetup
    mem: FollowerMemory
    view: NeighbourView
    # why the follower stopped (its own state went bad), or None; once set, it holds for good
    fault: str | None = field(default=None, init=False)
    _good: FollowerMemory | None = field(default=None, init=False, repr=False)
    # what its sensor holds of the vessels and obstacles around it, by ident (common.safety),
    # and the samples not yet known to it (sensing latency): (known from, ident, sample or
    # None where the contact left the range), in the order they were taken
    contacts: dict[int, Contact] = field(default_factory=dict, init=False)
    pending: list[tuple[float, int, Contact | None]] = field(default_factory=list, init=False)

    @property
    def vessel(self) -> int:
        return self.setup.vessel

    @cached_property
    def in_neighbours(self) -> tuple[int, ...]:
        return tuple(e.neighbour for e in self.setup.edges)

    def reschedule(self, schedule: FormationSchedule | None) -> None:
        """From the next step on, the slots of `schedule` (an operator's formation change,
        agents.mission_follow); None: the edges' offsets."""
        self.setup = replace(self.setup, schedule=schedule)

    def receive(self, msg: StateMessage, now: float, gap_s: float = 0.0) -> str | None:
        """Why the view rejected `msg` (common.link.plausibility), or None; its sender waits
        `gap_s` longer than a step between two messages."""
        return self.view.receive(msg, now, gap_s)

    def senses_at(self, step: int) -> bool:
        """Whether `step` is a sensing instant ([sensing] rate_hz), where the filter is on."""
        s = self.setup
        return s.safety.on and step % s.sensing.period_steps(s.dt) == 0

    def sense_vessel(self, vessel: int, state: VesselState, step: int) -> None:
        """Vessel `vessel`, in state `state` at sensing instant `step` (its presence), as this
        vessel's sensor takes it: in range, with the sample's noise, or lost (the contact then
        keeps its last sample); out of range, the contact is gone. Vessel 0 is sensed only
        where it is a real leader (a virtual one is a reference, not a hull: this view's
        exact_leader), and it does not yield: its filter is off (docs/safety.md)."""
        cfg = self.setup.sensing
        if vessel == self.vessel or (vessel == LEADER and self.view.exact_leader):
            return
        t = step * self.setup.dt
        if not in_range(self.mem.state, state.x, state.y, 0.0, cfg.range_m):
            self._take(t, vessel, None)
            return
        noise = sample_noise(cfg, self.vessel, vessel, step)
        if noise is not None:
            self._take(t, vessel, vessel_contact(vessel, vessel != LEADER, state, t, noise))

    def sense_obstacles(self, step: int) -> None:
        """The charted obstacles at sensing instant `step`, as sense_vessel takes a vessel."""
        cfg = self.setup.sensing
        t = step * self.setup.dt
        for k, o in enumerate(self.setup.obstacles):
            ident = OBSTACLE - k
            if not in_range(self.mem.state, o.x, o.y, o.radius_m, cfg.range_m):
                self._take(t, ident, None)
                continue
            noise = sample_noise(cfg, self.vessel, ident, step)
            if noise is not None:
                self._take(t, ident, obstacle_contact(k, o.x, o.y, o.radius_m, t, noise))

    def _take(self, t: float, ident: int, contact: Contact | None) -> None:
        """A sample taken at t: known at once, or after the sensor's latency."""
        latency = self.setup.sensing.latency_ms / 1000.0
        if latency > 0.0:  # in the order they become known (in realtime they arrive unordered)
            insort(self.pending, (t + latency, ident, contact), key=lambda p: p[0])
        elif contact is None:
            self.contacts.pop(ident, None)
        else:
            self.contacts[ident] = contact

    def sensed(self, now: float) -> list[Contact] | None:
        """The contacts the filter takes at `now`: those sensed within timeout_s, by ident."""
        if not self.setup.safety.on:
            return None
        while self.pending and self.pending[0][0] <= now + 1e-9 * self.setup.dt:
            _, ident, contact = self.pending.pop(0)
            if contact is None:
                self.contacts.pop(ident, None)
            else:
                self.contacts[ident] = contact
        timeout = self.setup.sensing.timeout_s
        for ident in [i for i, c in self.contacts.items() if now - c.t > timeout]:
            del self.contacts[ident]
        return [self.contacts[i] for i in sorted(self.contacts)]

    def step(
        self, step: int, now: float, wall: float = 0.0, alive: Set[int] | None = None
    ) -> StateMessage:
        """The follower's message of `step`; `now` is its own time on the clock it runs by."""
        if self.fault is None:
            self._check_own_state(step)
        if self.fault is not None:
            msg, _ = follower_hold(self.setup, self.mem, step, wall)
            return msg
        self.view.release(now)
        edges, inbox, _ = self.view.inputs(now, alive)
        contacts = self.sensed(now)
        if inbox:
            msg, self.mem = follower_decide(self.setup, self.mem, step, inbox, wall, edges,
                                            contacts)
        else:
            msg, self.mem = follower_hold(self.setup, self.mem, step, wall, contacts)
        return msg

    def _check_own_state(self, step: int) -> None:
        """Stop for good if the vessel's own state is no longer a state it could be in: it
        would steer by it and publish it to its followers. The memory stays at the last good
        state (the one before the integration that went bad, or the faulty one if even that
        is finite but absurd), and every later step holds it, no thrust (law "hold")."""
        s = self.mem.state
        bounds = self.view.bounds
        problem: str | None
        if bounds is not None:  # its comparisons are false for NaN, and inf is out of bounds
            problem = bounds.state_problem(s)
        elif not math.isfinite(sum(s)):  # a sum of finite values is finite unless it overflows
            problem = "not finite"
        else:
            return
        if problem is None:
            self._good = self.mem
            return
        self.fault = (f"own state {problem} at step {step} "
                      f"({', '.join(f'{v:.6g}' for v in s)}): holding, no thrust")
        if self._good is not None:
            self.mem = self._good
        elif not all(math.isfinite(v) for v in s):
            # never a good state (the scenario's initial state is checked: only a hand-made
            # memory gets here): at rest at the origin is at least finite
            self.mem = start_memory(VesselState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))

    def advance(self, msg: StateMessage) -> None:
        if self.fault is not None:
            return  # stopped: the plant's model is no longer trusted, nothing is integrated
        self.mem = follower_advance(self.setup, self.mem, msg)

    def hold_over(self, last: StateMessage, step: int) -> list[StateMessage]:
        """The steps after `last` up to `step`, which the process was too late to compute (the
        plant is at the first of them): its plant moved on with last's command held."""
        held = last.diagnostics
        assert held is not None
        out = []
        for k in range(last.step + 1, step):
            msg, self.mem = follower_late(self.setup, self.mem, k, held)
            out.append(msg)
            self.mem = follower_advance(self.setup, self.mem, msg)
        return out

    def resume(self, last: StateMessage, step: int) -> list[StateMessage]:
        """Carry on from the last recorded message after being down until `step`: the plant
        drifted with no thrust meanwhile. Returns the reconstructed messages of the steps
        between (law "down"), so that a record shows the drift."""
        self.mem = start_memory(VesselState(*last.pose, *last.nu))
        self.mem = follower_advance(self.setup, self.mem, last)
        out = []
        for k in range(last.step + 1, step):
            msg, self.mem = follower_hold(self.setup, self.mem, k)
            msg = msg._replace(
                diagnostics=msg.diagnostics._replace(law="down")  # type: ignore[union-attr]
            )
            out.append(msg)
            self.mem = follower_advance(self.setup, self.mem, msg)
        return out
