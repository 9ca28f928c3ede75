"""A scenario as the compiled engine's arrays (common.simulation.compiled), and its run's rows as
the messages simulation.fleet yields.

Everything that depends on time alone is computed here, ahead, by the same code the reference
runs: the virtual leader's messages, the slots of a formation change, each plant's disturbance
at the three times an RK4 step evaluates it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from flotilla.common.formation.graph import LEADER, Edge
from flotilla.common.link.neighbours import LOST, NeighbourView
from flotilla.common.plant.disturbance import ConstantDisturbance, NoDisturbance
from flotilla.common.plant.hull import SeaAt
from flotilla.common.plant.plant import Eq1Plant, HullPlant
from flotilla.common.plant.wind import Windage
from flotilla.common.results.record import RunRecord, Track
from flotilla.common.safety.sensing import OBSTACLE, sample_noise
from flotilla.common.scenario.message_bounds import bounds_of
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.compiled import (
    CONTACT_COLUMNS,
    DIAGNOSTICS_AT,
    LAW_AT,
    MEMORY_COLUMNS,
    MESSAGE_COLUMNS,
    SEA_COLUMNS,
    STATUS_CODE,
    SensingRecord,
    bounds_record,
    gains_record,
    hull_record,
    sea_row,
)
from flotilla.common.simulation.vessels import LeaderStepper, follower_setup
from flotilla.common.wire.messages import LAWS, Diagnostics, StateMessage


def unsupported(scenario: Scenario) -> str | None:
    """Why the compiled engine cannot run `scenario` (the reference then does), or None.

    A real leader is a vessel of its own, which its column 0 (the virtual leader's messages,
    computed ahead) cannot be: the interpreted steps run it (docs/performance.md)."""
    if scenario.leader.vessel is not None:
        return "a real leader vessel"
    for v in scenario.formation.followers:
        if not isinstance(follower_setup(scenario, v).plant, Eq1Plant | HullPlant):
            return "a plant of its own kind"
    return None


@dataclass(frozen=True)
class FleetPlan:
    """The arrays of common.simulation.compiled.fleet_steps for one run."""

    vessels: tuple[int, ...]  # column c: vessel vessels[c] (0, the leader, first)
    dt: float
    leader: np.ndarray
    models: np.ndarray
    gains: tuple[Any, ...]  # the distinct gains, and each follower's index into them
    gains_of: np.ndarray
    hulls: tuple[Any, ...]  # the distinct hull plants, their windages, each follower's index
    windages: tuple[Any, ...]
    hull_of: np.ndarray
    thrust: np.ndarray
    bounds: Any
    edge_start: np.ndarray
    edge_neighbour: np.ndarray
    edge_weight: np.ndarray
    slots: np.ndarray
    slot_heading: np.ndarray
    sea: np.ndarray
    memory: np.ndarray  # each follower's memory at the start
    links: LinkTables
    sensing: SensingTables


def fleet_plan(scenario: Scenario, like: tuple[Scenario, FleetPlan] | None = None) -> FleetPlan:
    """`scenario`'s arrays. `like`, an earlier scenario and its plan, lends what `scenario`
    shares with it: all but the starts where it differs from it in its followers' starts alone
    (a Monte Carlo draw of poses), else the leader's messages and the slots where it has the
    very same leader and formation (any draw made from one scenario): those are most of a
    plan's time."""
    sc = scenario
    if like is not None and starts_alone_differ(sc, like[0]):
        return replace(like[1], bounds=bounds_record(bounds_of(sc)), memory=start_memory(sc),
                       links=replace(like[1].links, history=np.zeros_like(like[1].links.history)),
                       sensing=like[1].sensing.restarted())
    followers = sc.formation.followers
    vessels = (0, *followers)
    column = {v: c for c, v in enumerate(vessels)}
    steps, dt = sc.steps, sc.dt
    setups = [follower_setup(sc, v) for v in followers]
    edges = [e for s in setups for e in s.edges]
    edge_start = np.cumsum([0, *(len(s.edges) for s in setups)]).astype(np.int64)
    old, old_plan = like if like is not None else (None, None)
    same_leader = old is not None and old.leader is sc.leader and (
        old.model, old.dt, old.steps) == (sc.model, dt, steps)
    same_slots = old is not None and old.formation is sc.formation and (
        old.formation_changes is sc.formation_changes and old.steps == steps)
    if same_slots and old_plan is not None:
        slots, slot_heading = old_plan.slots, old_plan.slot_heading
    else:
        slots, slot_heading = _slots(sc, edges)
    distinct = list(dict.fromkeys(gains_record(s.gains) for s in setups))
    plants = [s.plant for s in setups]
    hulls = list(dict.fromkeys(hull_record(p.hull) for p in plants if isinstance(p, HullPlant)))
    hull_index = {h: i for i, h in enumerate(hulls)}
    # none: one that no follower uses, as the compiled loop's types need one
    hull_types = hulls or [hull_record(sc.model_vessel)]
    return FleetPlan(
        vessels,
        dt,
        old_plan.leader if same_leader and old_plan is not None else _leader_rows(sc),
        np.array([tuple(s.model) for s in setups], dtype=float).reshape(-1, 6),
        tuple(distinct),
        np.array([distinct.index(gains_record(s.gains)) for s in setups], dtype=np.int64),
        tuple(hull_types),
        tuple(_windage(h) for h in hull_types),
        np.array([hull_index[hull_record(p.hull)] if isinstance(p, HullPlant) else -1
                  for p in plants], dtype=np.int64),
        np.array([(p.force_per_tau1, p.moment_per_tau2) if isinstance(p, HullPlant) else (1, 1)
                  for p in plants], dtype=float).reshape(-1, 2),
        bounds_record(bounds_of(sc)),
        edge_start,
        np.array([column[e.neighbour] for e in edges], dtype=np.int64),
        np.array([e.weight for e in edges], dtype=float),
        slots,
        slot_heading,
        _seas(sc, plants),
        start_memory(sc),
        link_tables(sc, len(vessels)),
        sensing_tables(sc),
    )


@dataclass(frozen=True)
class SensingTables:
    """What the followers sense (common.safety.sensing) as the compiled loop reads it, and the
    sensor's state it moves on (compiled.fleet_steps)."""

    safety: Any  # the filter's FilterParams
    record: Any  # compiled.SensingRecord
    idents: np.ndarray  # (C,) each contact column's ident: the leader, the followers, obstacles
    order: np.ndarray  # (C,) the columns by ident (the order Follower.sensed gives)
    obstacles: np.ndarray  # (m, 3) x, y, radius
    noise: np.ndarray  # (instants, n, C, 5): lost (1) or not, then dx, dy, dvx, dvy; or empty
    samples: np.ndarray  # (depth, n, C, 1 + CONTACT_COLUMNS) the samples not yet known
    contacts: np.ndarray  # (n, C, 1 + CONTACT_COLUMNS) the contacts held
    due: np.ndarray  # (1,) the next sensing instant whose samples become known

    def restarted(self) -> SensingTables:
        """The same, its sensor as at the start of a run."""
        return replace(self, samples=np.zeros_like(self.samples),
                       contacts=np.zeros_like(self.contacts), due=np.zeros(1, dtype=np.int64))


def sensing_tables(sc: Scenario) -> SensingTables:
    """[safety], [sensing] and [[obstacle]] as arrays; the noise of every sample drawn ahead
    by the same function the interpreted sensor calls (sensing.sample_noise)."""
    safety = sc.safety
    cfg = safety.sensing
    followers = sc.formation.followers
    n, m = len(followers), len(safety.obstacles)
    idents = np.array([LEADER, *followers, *(OBSTACLE - k for k in range(m))], dtype=np.int64)
    period = cfg.period_steps(sc.dt)
    noise = np.zeros((0, n, len(idents), 5))
    if safety.filter.on and cfg.noisy:
        noise = np.zeros((sc.steps // period + 1, n, len(idents), 5))
        for instant in range(noise.shape[0]):
            for i, v in enumerate(followers):
                for c, ident in enumerate(idents.tolist()):
                    z = sample_noise(cfg, v, ident, instant * period)
                    noise[instant, i, c] = (1.0, 0.0, 0.0, 0.0, 0.0) if z is None else (0.0, *z)
    depth = math.ceil(cfg.latency_ms / 1000.0 / (period * sc.dt)) + 2
    return SensingTables(
        safety.filter,
        SensingRecord(bool(safety.filter.on), period, float(cfg.range_m), float(cfg.timeout_s),
                      cfg.latency_ms / 1000.0),
        idents,
        np.argsort(idents, kind="stable"),
        np.array([(o.x, o.y, o.radius_m) for o in safety.obstacles], dtype=float).reshape(-1, 3),
        noise,
        np.zeros((depth, n, len(idents), 1 + CONTACT_COLUMNS)),
        np.zeros((n, len(idents), 1 + CONTACT_COLUMNS)),
        np.zeros(1, dtype=np.int64),
    )


@dataclass(frozen=True)
class LinkTables:
    """The followers' links as the compiled loop reads them (compiled.fleet_steps)."""

    edge_link: np.ndarray  # (E,) each edge's row below; -1: its follower's links are nominal
    newest: np.ndarray  # (L, steps + 1) the step of the link's newest delivered message, or -1
    status: np.ndarray  # (L, steps + 1) its status then (compiled.STATUS_CODE)
    compensate: bool  # the neighbour policy's: predict every message forward by its age
    history: np.ndarray  # (depth, vessels, MESSAGE_COLUMNS) the messages of the last steps


def link_tables(sc: Scenario, columns: int) -> LinkTables:
    """What each follower's links do, at every step, ahead of the run: which message of each
    in-neighbour it holds as its newest and whether that neighbour is fresh, stale or lost.

    It is the reference's own NeighbourView that says so, fed the run's send times: what an
    impaired link does to a message (lost, delayed, duplicated, reordered) depends on when it
    was sent alone, never on what it says. A follower whose links are all nominal has no rows:
    it takes its in-neighbours' messages of the same step, as they are sent."""
    steps, dt = sc.steps, sc.dt
    edge_link: list[int] = []
    newest: list[list[int]] = []
    status: list[list[int]] = []
    depth = 1  # the history kept: the current step, and as many before as a link reaches back
    for v in sc.formation.followers:
        in_edges = sc.formation.in_edges[v]
        channels = sc.channels(v)
        if not channels:
            edge_link += [-1] * len(in_edges)
            continue
        view = NeighbourView(in_edges, channels, sc.network.policy, quantum=dt)
        rows = range(len(newest), len(newest) + len(in_edges))
        edge_link += rows
        newest += [[] for _ in in_edges]
        status += [[] for _ in in_edges]
        for k in range(steps + 1):
            now = k * dt
            for e in in_edges:
                view.receive(_sent(e.neighbour, k, now), now)
            view.release(now)
            for r, e in zip(rows, in_edges, strict=True):
                code = STATUS_CODE[view.status(e.neighbour, now)]
                step = view.newest_step(e.neighbour)
                newest[r].append(step)
                status[r].append(code)
                if code != STATUS_CODE[LOST]:
                    depth = max(depth, k - step + 1)
    return LinkTables(
        np.array(edge_link, dtype=np.int64),
        np.array(newest, dtype=np.int64).reshape(-1, steps + 1),
        np.array(status, dtype=np.int64).reshape(-1, steps + 1),
        sc.network.policy.compensate,
        np.zeros((depth, columns, MESSAGE_COLUMNS)),
    )


def _sent(vessel: int, step: int, t: float) -> StateMessage:
    """A message as a link sees it: who sent it, and when."""
    zero = (0.0, 0.0, 0.0)
    return StateMessage(vessel, step, t, 0.0, zero, zero, zero, zero, zero, None)


def start_memory(sc: Scenario) -> np.ndarray:
    """Every follower's memory row at the start (follower.start_memory, flattened)."""
    followers = sc.formation.followers
    memory = np.zeros((len(followers), MEMORY_COLUMNS))
    for i, v in enumerate(followers):
        memory[i, :6] = sc.followers[v].initial
        memory[i, 6:10] = math.nan  # prev_psi, the jerk filter's last q''
        memory[i, 17:19] = math.nan  # the own heading, not started
    return memory


def starts_alone_differ(sc: Scenario, other: Scenario) -> bool:
    """Whether `sc` is `other` but for its followers' initial states: every other part the
    very same object (dataclasses.replace keeps them so)."""
    for f in fields(sc):
        a, b = getattr(sc, f.name), getattr(other, f.name)
        if f.name != "followers" and a is not b:
            return False
    if sc.followers.keys() != other.followers.keys():
        return False
    return all(
        a.vessel == b.vessel and a.disturbance is b.disturbance and a.hull is b.hull
        for a, b in ((sc.followers[v], other.followers[v]) for v in sc.followers)
    )


def _slots(sc: Scenario, edges: list[Edge]) -> tuple[np.ndarray, np.ndarray]:
    """Each edge's slot l_ij and its three rates at every step, and its heading offset."""
    steps, dt = sc.steps, sc.dt
    slots = np.zeros((steps + 1, len(edges), 8))
    slot_heading = np.zeros(len(edges))
    schedule = None if sc.schedule.static else sc.schedule
    for n, e in enumerate(edges):
        if schedule is None:
            slots[:, n, 0:2] = e.offset[0], e.offset[1]
            slot_heading[n] = e.offset[2]
        else:
            for k in range(steps + 1):
                slots[k, n] = np.ravel(schedule.offset(e.follower, e.neighbour, k * dt))
    return slots, slot_heading


def _leader_rows(sc: Scenario) -> np.ndarray:
    """The virtual leader's message of every step (pose, nu, qd, qdd, qddd)."""
    leader = LeaderStepper(sc)
    theta = sc.leader.theta0
    rows = np.zeros((sc.steps + 1, 15))
    for k in range(sc.steps + 1):
        m = leader.message(k, theta)
        rows[k] = (*m.pose, *m.nu, *m.qd, *m.qdd, *m.qddd)
        if k < sc.steps:
            theta = leader.next_heading(k, theta)
    return rows


def _windage(h: Any) -> Windage:
    return Windage(h.frontal_area_m2, h.lateral_area_m2, h.length_m, h.wind_cx, h.wind_cy,
                   h.wind_cn)


def _seas(sc: Scenario, plants: list[Any]) -> np.ndarray:
    """Each plant's sea (hull.SeaAt) at t, t + dt/2 and t + dt of every step, at the times the
    reference's RK4 step takes it (t = k dt); evaluated once where it does not change."""
    out = np.zeros((sc.steps + 1, len(plants), 3, SEA_COLUMNS))
    dt = sc.dt
    for i, p in enumerate(plants):
        if isinstance(p, Eq1Plant):
            at = _eq1_sea(p)
            if isinstance(p.disturbance, NoDisturbance | ConstantDisturbance):
                out[:, i] = sea_row(at(0.0))
                continue
        else:
            env = p.environment
            at = env.sea_at
            if (env.current.variation is None and env.wind is None
                    and isinstance(env.disturbance, NoDisturbance | ConstantDisturbance)):
                out[:, i] = sea_row(at(0.0))
                continue
        for k in range(sc.steps + 1):
            t = k * dt
            out[k, i] = sea_row(at(t)), sea_row(at(t + 0.5 * dt)), sea_row(at(t + dt))
    return out


def _eq1_sea(p: Eq1Plant) -> Callable[[float], SeaAt]:
    """Eq. 1's sea: its disturbance alone."""
    return lambda t: SeaAt((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), False, 0.0, p.disturbance(t))


def compiled_blocks(
    scenario: Scenario, block_steps: int
) -> Iterator[tuple[FleetPlan, int, np.ndarray]]:
    """The run's message rows, compiled, `block_steps` steps at a time: (plan, k0, rows) with
    rows[r] step k0 + r. Stops early, after the last whole step, where the run left the
    plausibility bounds (the reference then takes over: simulation.fleet)."""
    plan = fleet_plan(scenario)
    total = scenario.steps + 1
    for k0 in range(0, total, block_steps):
        k1 = min(total, k0 + block_steps)
        rows = np.zeros((k1 - k0, len(plan.vessels), MESSAGE_COLUMNS))
        stop = run_plan(plan, k0, k1, rows)
        if stop >= 0:
            yield plan, k0, rows[: stop - k0]
            return
        yield plan, k0, rows


def run_plan(plan: FleetPlan, k0: int, k1: int, rows: np.ndarray) -> int:
    """Steps k0 .. k1 - 1 of `plan`, compiled, into `rows` (its memory moved on): -1, or the
    step at which the run left the plausibility bounds."""
    from flotilla.common.simulation.compiled import run_fleet_steps

    return run_fleet_steps(
        k0, k1, plan.dt, plan.leader, plan.models, plan.gains, plan.gains_of, plan.hulls,
        plan.windages, plan.hull_of, plan.thrust, plan.bounds, plan.edge_start,
        plan.edge_neighbour, plan.edge_weight, plan.slots, plan.slot_heading, plan.sea,
        plan.memory, plan.links.edge_link, plan.links.newest, plan.links.status,
        plan.links.compensate, plan.links.history, plan.sensing.safety, plan.sensing.record,
        plan.sensing.idents, plan.sensing.order, plan.sensing.obstacles, plan.sensing.noise,
        plan.sensing.samples, plan.sensing.contacts, plan.sensing.due, rows,
    )


def messages_of(plan: FleetPlan, k0: int, rows: np.ndarray) -> Iterator[Mapping[int, StateMessage]]:
    """Each step's messages, as simulation.simulate_steps yields them, from rows of steps k0,
    k0 + 1, ..."""
    dt = plan.dt
    for r, row in enumerate(rows.tolist()):
        k = k0 + r
        t = k * dt
        sent = {}
        for c, v in enumerate(plan.vessels):
            m = row[c]
            diag = None
            if c > 0:
                d = m[DIAGNOSTICS_AT:LAW_AT]
                diag = Diagnostics(d[0], d[1], d[2], d[3], d[4], d[5], LAWS[int(m[LAW_AT])],
                                   *d[6:])
            sent[v] = StateMessage(v, k, t, 0.0, (m[0], m[1], m[2]), (m[3], m[4], m[5]),
                                   (m[6], m[7], m[8]), (m[9], m[10], m[11]),
                                   (m[12], m[13], m[14]), diag)
        yield sent


def record_of_rows(plan: FleetPlan, k0: int, rows: np.ndarray) -> RunRecord:
    """The rows of steps k0, k0 + 1, ... as a record (results.record), its columns in vessel
    order."""
    rows = rows[:, np.argsort(plan.vessels)]
    law = rows[:, :, LAW_AT].astype(np.int8)
    return RunRecord(
        track_of_rows(plan, k0, rows, ordered=True), rows[:, :, 3:6],
        rows[:, :, DIAGNOSTICS_AT:LAW_AT], law,
    )


def track_of_rows(plan: FleetPlan, k0: int, rows: np.ndarray, ordered: bool = False) -> Track:
    """Where every vessel was at steps k0, k0 + 1, ... (rows already in vessel order if
    `ordered`)."""
    pose = rows[:, :, 0:3] if ordered else rows[:, np.argsort(plan.vessels), 0:3]
    n, nv = rows.shape[0], rows.shape[1]
    steps = np.arange(k0, k0 + n, dtype=np.int64)
    t = np.repeat((steps * plan.dt)[:, None], nv, axis=1)
    return Track(tuple(sorted(plan.vessels)), steps, np.ones((n, nv), dtype=bool), t, pose)
