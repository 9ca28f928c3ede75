"""The compiled engine: the kernel (common.kernel) compiled by numba, and the fleet's step loop
around it, for `simulate` and the batch engine.

The loop is simulation.fleet's, over arrays: each step, the virtual leader's message (computed
ahead, common.simulation.plan, as it depends on nothing the followers do), then every follower
in topological order (neighbour_input, decide, measure: the kernel functions a vessel process
runs interpreted), then every plant. A follower takes each in-neighbour's message of the same
step, or over an impaired link the one the link has delivered by then (plan.LinkTables: the
reference's neighbour view, ahead), predicted forward where it is stale, and holds where it
has heard no one. What the loop does not model it refuses before it starts
(plan.unsupported) or, where only the run can tell, stops and says at which step: a state or a
message outside the plausibility bounds (the shell then runs the reference instead).

numba compiles once per kernel source. It caches where the shell names a directory
(NUMBA_CACHE_DIR; launch.cli), in a directory of its own per kernel_hash(): numba's own cache
key is the loop's file alone, not the functions it calls, and would keep a stale kernel.
"""

from __future__ import annotations

import hashlib
import marshal
import math
from collections import namedtuple
from collections.abc import Callable
from dataclasses import fields
from functools import cache, lru_cache
from typing import Any

import numpy as np

from flotilla.common.control.controller import ControllerParams, JerkFilter, OwnHeading
from flotilla.common.control.disturbance_estimate import DisturbanceEstimate
from flotilla.common.control.follower import FollowerMemory, decide, measure, neighbour_input
from flotilla.common.kernel import KERNEL
from flotilla.common.link.neighbours import FRESH, LOST, STALE, predicted_motion
from flotilla.common.link.plausibility import (
    NO_REASON,
    Bounds,
    message_reason,
    state_reason,
)
from flotilla.common.plant.hull import Hull, SeaAt, hull_derivative_in, hull_rk4_stages
from flotilla.common.plant.model import VesselParams, VesselState, derivative, rk4_stages
from flotilla.common.safety.filter import safety_filter
from flotilla.common.safety.sensing import (
    OBSTACLE,
    Contact,
    in_range,
    obstacle_contact,
    vessel_contact,
)
from flotilla.common.wire.messages import LAWS

# the columns of a follower's memory row (FollowerMemory, flattened): state, prev_psi, the
# jerk filter's last q'' and jerk, the estimate's current, surge and yaw, the own heading
MEMORY_COLUMNS = 19
# a message row: pose, nu, qd, qdd, qddd (15), the diagnostics' floats (15), the law code
MESSAGE_COLUMNS = 31
DIAGNOSTICS_AT = 15
LAW_AT = 30
SAFETY_AT = DIAGNOSTICS_AT + 11  # the diagnostics' safety fields: the filter's changes, status,
# contact
LEADER_CODE = -1.0  # the law column of a message without diagnostics (record.NO_LAW)
SLIDING_CODE, HYBRID_CODE, HOLD_CODE = (float(LAWS.index(w)) for w in ("sliding", "hybrid", "hold"))
# a link's status in plan.LinkTables (common.link.neighbours)
STATUS_CODE = {FRESH: 0, STALE: 1, LOST: 2}
FRESH_CODE, STALE_CODE, LOST_CODE = STATUS_CODE[FRESH], STATUS_CODE[STALE], STATUS_CODE[LOST]


# ControllerParams and Bounds as numba compiles them: NamedTuples of the dataclasses' fields,
# defined here by name so that numba's cache finds the same types in every process
GainsRecord = namedtuple("GainsRecord", [f.name for f in fields(ControllerParams)])  # type: ignore[misc]
BoundsRecord = namedtuple("BoundsRecord", [f.name for f in fields(Bounds)])  # type: ignore[misc]
HullRecord = namedtuple("HullRecord", [f.name for f in fields(Hull)])  # type: ignore[misc]
# what the loop needs of [sensing]: whether the filter is on, the steps between two sensing
# instants, the range (m), the timeout (s), the latency (s)
SensingRecord = namedtuple("SensingRecord", ["on", "period", "range_m", "timeout", "latency"])
# a contact as a row: Contact's fields in its order (bools and the ident as floats); in the
# loop's store a flag before them (held: 1), in its ring of samples a code (SAMPLE_*)
CONTACT_COLUMNS = 11
SAMPLE_LOST, SAMPLE_GONE, SAMPLE_TAKEN = 0.0, 1.0, 2.0


def gains_record(gains: ControllerParams) -> Any:
    """`gains` as the compiled kernel takes them; numbers as floats, so that every vessel's
    have the same types."""
    return GainsRecord(*(_plain(getattr(gains, f.name)) for f in fields(ControllerParams)))


def bounds_record(bounds: Bounds) -> Any:
    return BoundsRecord(*(_plain(getattr(bounds, f.name)) for f in fields(Bounds)))


def hull_record(hull: Hull) -> Any:
    return HullRecord(*(_plain(getattr(hull, f.name)) for f in fields(Hull)))


def _plain(v: Any) -> Any:
    if isinstance(v, bool | str):
        return v
    if isinstance(v, int | float):
        return float(v)
    if isinstance(v, tuple):
        return tuple(_plain(x) for x in v)
    return v


def kernel_hash() -> str:
    """A hash of what the compiled code is made from: every kernel function's and this
    module's loop's code objects, and the module constants they read (numba bakes those into
    the code). The code as it was loaded, not the files as they are now: a process that
    imported the kernel before its files were edited must not file its code under the new
    files' hash."""
    h = hashlib.sha256()
    for f in [*KERNEL, *LOOP]:
        code = f.__code__  # type: ignore[attr-defined]
        h.update(marshal.dumps(code))
        for name in code.co_names:
            value = f.__globals__.get(name)  # type: ignore[attr-defined]
            if isinstance(value, bool | int | float | str | tuple):
                h.update(f"{name}={value!r}".encode())
    return h.hexdigest()[:16]


def fleet_steps(
    k0: int,
    k1: int,
    dt: float,
    leader: np.ndarray,
    models: np.ndarray,
    gains: tuple[Any, ...],
    gains_of: np.ndarray,
    hulls: tuple[Any, ...],
    windages: tuple[Any, ...],
    hull_of: np.ndarray,
    thrust: np.ndarray,
    bounds: Any,
    edge_start: np.ndarray,
    edge_neighbour: np.ndarray,
    edge_weight: np.ndarray,
    slots: np.ndarray,
    slot_heading: np.ndarray,
    sea: np.ndarray,
    memory: np.ndarray,
    edge_link: np.ndarray,
    link_newest: np.ndarray,
    link_status: np.ndarray,
    compensate: bool,
    history: np.ndarray,
    safety: Any,
    sensing: Any,
    idents: np.ndarray,
    contact_order: np.ndarray,
    obstacles: np.ndarray,
    noise: np.ndarray,
    samples: np.ndarray,
    contacts: np.ndarray,
    due: np.ndarray,
    out: np.ndarray,
) -> int:
    """Steps k0 .. k1 - 1 of the fleet, writing each vessel's message row into out[k - k0]
    (column 0 the leader, column 1 + i follower i in topological order) and carrying every
    follower's memory row in `memory`; the plants are advanced after each step but the last
    of the run (k1 - 1 == steps: the caller's to say by k1). Returns -1, or the first step at
    which a follower's state or a message left the plausibility bounds (the loop stops there).

    leader: (steps + 1, 15) its message rows; models: (n, 6) each follower's eq. 1 model (the
    controller's); gains: the fleet's distinct gains (a tuple: its length, 1 in most fleets, is
    part of the compiled type, a fleet's size is not), gains_of (n,) each follower's index into
    them; hulls, windages: the distinct hulls of the plants that are not eq. 1 itself, hull_of
    (n,) each follower's index into them (-1: its plant is eq. 1 with its model), thrust (n, 2)
    the force and moment per unit of tau1 and tau2; slots: (steps + 1, E, 8) each edge's slot
    and its three rates (common.formation.changes), slot_heading (E,) its heading offset; sea:
    (steps + 1, n, 3, SEA_COLUMNS) each plant's sea (hull.SeaAt) at t, t + dt/2, t + dt;
    edge_link, link_newest, link_status, compensate: the links as plan.LinkTables holds them,
    and history (depth, 1 + n, MESSAGE_COLUMNS) the message rows of the last depth steps, in
    row k % depth (what a delayed link delivers late); safety: the filter's FilterParams,
    sensing: a SensingRecord, and the contacts as plan.SensingTables holds them (idents (C,)
    each contact column's ident: 0 the leader, 1 + i follower i, then the obstacles;
    contact_order their columns by ident; obstacles (m, 3); noise (instants, n, C, 5) each
    sample's loss and noise, or none where the sensor is exact; samples, contacts, due: the
    sensor's state, moved on).
    """
    n = models.shape[0]
    steps = leader.shape[0] - 1
    for k in range(k0, k1):
        t = k * dt
        row = out[k - k0]
        row[0, :15] = leader[k]
        row[0, DIAGNOSTICS_AT:LAW_AT] = np.nan
        row[0, LAW_AT] = LEADER_CODE
        if sensing.on:
            if k % sensing.period == 0:
                _sense(k, dt, sensing, idents, obstacles, noise, leader[k], memory, samples)
            _take_due(k, dt, sensing, samples, contacts, due)
        for i in range(n):
            mem = _memory(memory[i])
            if state_reason(bounds, mem.state) != NO_REASON:
                return k
            model = VesselParams(models[i, 0], models[i, 1], models[i, 2], models[i, 3],
                                 models[i, 4], models[i, 5])
            g = gains[gains_of[i]]
            e0, e1 = edge_start[i], edge_start[i + 1]
            heard, total = 0, 0.0  # the in-neighbours not lost, and their weights' sum
            for e in range(e0, e1):
                m = row[edge_neighbour[e]]
                if message_reason(bounds, k, t, (m[0], m[1], m[2]), (m[3], m[4], m[5]),
                                  (m[6], m[7], m[8]), (m[9], m[10], m[11]),
                                  (m[12], m[13], m[14])) != NO_REASON:
                    return k
                if edge_link[e] < 0 or link_status[edge_link[e], k] != LOST_CODE:
                    heard += 1
                    total += edge_weight[e]
            neighbours = []
            for e in range(e0, e1):
                link = edge_link[e]
                sent, status = k, FRESH_CODE  # a nominal link: the message of this very step
                if link >= 0:
                    sent, status = link_newest[link, k], link_status[link, k]
                    if status == LOST_CODE:
                        continue
                m = row[edge_neighbour[e]] if sent == k else history[
                    sent % history.shape[0], edge_neighbour[e]]
                pose = (m[0], m[1], m[2])
                qd, qdd, qddd = (m[6], m[7], m[8]), (m[9], m[10], m[11]), (m[12], m[13], m[14])
                m_t = sent * dt
                if status == STALE_CODE or compensate:  # as of now (neighbours.predict)
                    h = t - m_t
                    if h != 0.0:
                        # column 0 is the leader (plan.FleetPlan.vessels), whose derivatives
                        # are exact
                        pose, qd, qdd, qddd = predicted_motion(pose, qd, qdd, qddd, h,
                                                               edge_neighbour[e] == 0)
                        m_t = m_t + h
                crab = (0.0, 0.0, 0.0)
                if m[LAW_AT] != LEADER_CODE:
                    crab = (m[DIAGNOSTICS_AT + 8], m[DIAGNOSTICS_AT + 9], m[DIAGNOSTICS_AT + 10])
                weight = edge_weight[e] if heard == e1 - e0 else edge_weight[e] / total
                sl = slots[k, e]
                slot = ((sl[0], sl[1]), (sl[2], sl[3]), (sl[4], sl[5]), (sl[6], sl[7]))
                neighbours.append(neighbour_input(
                    weight, mem.state, pose, qd, qdd, qddd, t - m_t, crab, slot,
                    slot_heading[e],
                ))
            s = mem.state
            estimate = (mem.estimate.current[0], mem.estimate.current[1])  # what the controls used
            sensed = _sensed(contacts[i], contact_order, t, sensing)
            if heard > 0:
                out_i = decide(model, g, mem, neighbours, dt)
                tau1, tau2, psi = out_i.tau1, out_i.tau2, out_i.psi
                law = HYBRID_CODE if out_i.law == "hybrid" else SLIDING_CODE
                surfaces = (out_i.z1, out_i.z2, out_i.z3, out_i.s)
                crabs = out_i.heading.crab
                mem = FollowerMemory(mem.state, mem.prev_psi, mem.jerk, mem.estimate,
                                     out_i.heading.own)
            else:  # no neighbour heard: no thrust, the vessel drifts (follower.follower_hold)
                tau1, tau2, psi, law = 0.0, 0.0, math.nan, HOLD_CODE
                surfaces = (0.0, 0.0, 0.0, 0.0)
                crabs = (0.0, 0.0, 0.0)
            safe = safety_filter(model, safety, g.tau1_max, g.tau2_max, s, sensed, t, tau1, tau2)
            changes = (safe.tau1 - tau1, safe.tau2 - tau2, float(safe.status),
                       float(safe.binding))
            tau1, tau2 = safe.tau1, safe.tau2
            if hull_of[i] < 0:
                d = derivative(model, s, tau1, tau2, _sea(sea[k, i, 0]).delta)
            else:
                d = hull_derivative_in(hulls[hull_of[i]], windages[hull_of[i]], s,
                                       tau1 * thrust[i, 0], tau2 * thrust[i, 1],
                                       _sea(sea[k, i, 0]))
            qd, qdd, mem = measure(model, g, mem, tau1, tau2, d, dt, psi)
            r = row[1 + i]
            r[0], r[1], r[2], r[3], r[4], r[5] = s
            r[6], r[7], r[8] = qd
            r[9], r[10], r[11] = qdd
            r[12], r[13], r[14] = mem.jerk.jerk
            r[15], r[16] = tau1, tau2
            r[17], r[18], r[19], r[20] = surfaces
            r[21], r[22] = estimate
            r[23], r[24], r[25] = crabs
            r[26], r[27], r[28], r[29] = changes
            r[LAW_AT] = law
            _store(memory[i], mem)
        if history.shape[0] > 1:
            history[k % history.shape[0]] = row
        if k < steps:
            for i in range(n):
                mem = _memory(memory[i])
                model = VesselParams(models[i, 0], models[i, 1], models[i, 2], models[i, 3],
                                     models[i, 4], models[i, 5])
                r = row[1 + i]
                sk = sea[k, i]
                if hull_of[i] < 0:
                    s = rk4_stages(model, mem.state, r[15], r[16], dt, _sea(sk[0]).delta,
                                   _sea(sk[1]).delta, _sea(sk[2]).delta)
                else:
                    s = hull_rk4_stages(hulls[hull_of[i]], windages[hull_of[i]], mem.state,
                                        r[15] * thrust[i, 0], r[16] * thrust[i, 1], dt,
                                        _sea(sk[0]), _sea(sk[1]), _sea(sk[2]))
                memory[i, 0:6] = s
    return -1


def _sense(k: int, dt: float, sensing: Any, idents: np.ndarray, obstacles: np.ndarray,
           noise: np.ndarray, leader: np.ndarray, memory: np.ndarray, samples: np.ndarray
           ) -> None:
    """Sensing instant k (fleet.sense_each_other): every follower's sample of every contact,
    into the ring of samples at row (k // period) % depth."""
    n = memory.shape[0]
    instant = k // sensing.period
    ring = samples[instant % samples.shape[0]]
    t = k * dt
    for i in range(n):
        own = VesselState(memory[i, 0], memory[i, 1], memory[i, 2], memory[i, 3], memory[i, 4],
                          memory[i, 5])
        for c in range(idents.shape[0]):
            ring[i, c, 0] = SAMPLE_LOST
            # column 0 is the virtual leader, sensed by no one (fleet.py): a real leader,
            # which the followers sense, runs interpreted (plan.unsupported)
            if c == 0 or c == 1 + i:
                continue
            ident = idents[c]
            src = leader if c == 0 else memory[min(c, n) - 1]
            other = VesselState(src[0], src[1], src[2], src[3], src[4], src[5])
            x, y, radius = other.x, other.y, 0.0
            if c > n:
                o = obstacles[c - 1 - n]
                x, y, radius = o[0], o[1], o[2]
            if not in_range(own, x, y, radius, sensing.range_m):
                ring[i, c, 0] = SAMPLE_GONE
                continue
            nz = (0.0, 0.0, 0.0, 0.0)
            if noise.shape[0] > 0:
                z = noise[instant, i, c]
                if z[0] != 0.0:
                    continue
                nz = (z[1], z[2], z[3], z[4])
            if c <= n:
                contact = vessel_contact(ident, ident != 0, other, t, nz)
            else:
                contact = obstacle_contact(OBSTACLE - ident, x, y, radius, t, nz)
            ring[i, c, 0] = SAMPLE_TAKEN
            _contact_row(ring[i, c, 1:], contact)


def _take_due(k: int, dt: float, sensing: Any, samples: np.ndarray, contacts: np.ndarray,
              due: np.ndarray) -> None:
    """The samples known by step k (their instant plus the latency): into each follower's
    store, in the order they were taken (follower.Follower.sensed)."""
    now = k * dt
    last = k // sensing.period
    while due[0] <= last and (due[0] * sensing.period) * dt + sensing.latency <= now + 1e-9 * dt:
        ring = samples[due[0] % samples.shape[0]]
        for i in range(ring.shape[0]):
            for c in range(ring.shape[1]):
                code = ring[i, c, 0]
                if code == SAMPLE_TAKEN:
                    contacts[i, c, 0] = 1.0
                    contacts[i, c, 1:] = ring[i, c, 1:]
                elif code == SAMPLE_GONE:
                    contacts[i, c, 0] = 0.0
        due[0] += 1


def _sensed(store: np.ndarray, order: np.ndarray, now: float, sensing: Any) -> list[Contact]:
    """A follower's contacts at `now`: those held and sensed within the timeout, by ident."""
    out = [_contact(store[0, 1:])]
    out.pop()  # typed, empty
    if sensing.on:
        for c in order:
            if store[c, 0] != 0.0 and not now - store[c, CONTACT_COLUMNS] > sensing.timeout:
                out.append(_contact(store[c, 1:]))
    return out


def _contact_row(row: np.ndarray, c: Contact) -> None:
    row[0], row[1], row[2] = c.ident, 1.0 if c.vessel else 0.0, 1.0 if c.yields else 0.0
    row[3], row[4], row[5], row[6] = c.x, c.y, c.vx, c.vy
    row[7], row[8], row[9], row[10] = c.theta, c.omega, c.radius, c.t


def _contact(r: np.ndarray) -> Contact:
    return Contact(int(r[0]), r[1] != 0.0, r[2] != 0.0, r[3], r[4], r[5], r[6], r[7], r[8], r[9],
                   r[10])


SEA_COLUMNS = 11  # a SeaAt flattened: current, its rate, wind, with_wind, rho_air, delta


def _sea(a: np.ndarray) -> SeaAt:
    return SeaAt((a[0], a[1]), (a[2], a[3]), (a[4], a[5]), a[6] != 0.0, a[7],
                 (a[8], a[9], a[10]))


def sea_row(sea: SeaAt) -> tuple[float, ...]:
    """A SeaAt as SEA_COLUMNS floats (plan's arrays; _sea reads them back)."""
    return (*sea.current, *sea.current_rate, *sea.wind, float(sea.with_wind), sea.rho_air,
            *sea.delta)


def _memory(m: np.ndarray) -> FollowerMemory:
    return FollowerMemory(
        VesselState(m[0], m[1], m[2], m[3], m[4], m[5]),
        m[6],
        JerkFilter((m[7], m[8], m[9]), (m[10], m[11], m[12])),
        DisturbanceEstimate((m[13], m[14]), m[15], m[16]),
        OwnHeading(m[17], m[18]),
    )


def _store(row: np.ndarray, mem: FollowerMemory) -> None:
    s = mem.state
    row[0], row[1], row[2], row[3], row[4], row[5] = s
    row[6] = mem.prev_psi
    row[7], row[8], row[9] = mem.jerk.last_qdd
    row[10], row[11], row[12] = mem.jerk.jerk
    row[13], row[14] = mem.estimate.current
    row[15], row[16] = mem.estimate.surge, mem.estimate.yaw
    row[17], row[18] = mem.own_heading


# the loop and its helpers, compiled with the kernel
LOOP = (fleet_steps, _sea, _memory, _store, _sense, _take_due, _sensed, _contact_row, _contact)


def run_fleet_steps(*args: Any) -> int:
    """fleet_steps(*args) compiled, called without numba's dispatch where it can be: typing
    the call's tuples of records (gains, hulls, windages, bounds) is a millisecond a call, a
    tenth of a paper draw's, and a batch's draws pass the same records again and again."""
    steps = compiled_fleet_steps()
    signature = tuple(
        _tuple_type(tuple(map(type, a)), a) if isinstance(a, tuple) else steps.typeof_pyval(a)
        for a in args
    )
    compiled = steps.overloads.get(signature)
    if compiled is None:  # the first call of these types: numba compiles or loads them
        return int(steps(*args))
    return int(compiled.entry_point(*args))


@lru_cache(maxsize=1024)
def _tuple_type(classes: tuple[type, ...], t: tuple[Any, ...]) -> Any:
    """The numba type of a tuple of records, by its value and its items' classes (tuples
    compare equal whatever their class): equal ones have the same type."""
    return compiled_fleet_steps().typeof_pyval(t)


@cache
def compiled_fleet_steps() -> Any:
    """fleet_steps compiled (a numba dispatcher): once a process, from numba's cache where it
    holds this kernel."""
    import numba
    from numba.extending import overload, register_jitable

    base = str(getattr(numba.config, "CACHE_DIR", "") or "").rstrip("/")
    if base:  # the kernel's own directory: numba's key would not see a kernel function change
        setattr(numba.config, "CACHE_DIR", f"{base}/{kernel_hash()}")  # noqa: B010
    overload(math.remainder)(_remainder)
    for f in KERNEL:
        register_jitable(f)
    for f in LOOP[1:]:
        register_jitable(f)
    return numba.njit(cache=bool(base))(fleet_steps)


def _remainder(x: float, y: float) -> Callable[[float, float], float]:
    """math.remainder for numba, which has none: CPython's own algorithm (m_remainder), on
    fmod, so that the compiled kernel wraps angles to the bit as the interpreted one does."""

    def impl(x: float, y: float) -> float:
        absx, absy = abs(x), abs(y)
        m = np.fmod(absx, absy)
        c = absy - m
        if m < c:
            r = m
        elif m > c:
            r = -c
        else:
            r = m - 2.0 * np.fmod(0.5 * (absx - m), absy)
        return math.copysign(1.0, x) * r

    return impl

