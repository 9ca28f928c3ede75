"""A Scenario parsed strictly from a TOML document's data (pure: the caller reads the file).

Every number is checked against its range (common/scenario/bounds.py), the graph against
the rules of common/formation/graph.py, and the leader's reference against what the vessel
can follow; the first problem raises ScenarioError naming its key path.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

from flotilla.common.control.controller import ControllerParams
from flotilla.common.control.reference import (
    REFERENCE_ACTUATOR_SHARE,
    CirclePath,
    LemniscatePath,
    LinePath,
    Path,
    ReferenceError,
    WaypointError,
    WaypointPath,
    advance_heading,
    heading_rates,
    initial_heading,
    turn_demand,
)
from flotilla.common.formation.changes import FormationChange, first_overlap
from flotilla.common.formation.graph import LEADER, Formation, GraphError, build_formation
from flotilla.common.link.impairments import NOMINAL, Burst, Jitter, LinkImpairment
from flotilla.common.link.neighbours import LinkPolicy
from flotilla.common.link.send_rate import budget_problem
from flotilla.common.plant.disturbance import (
    ConstantDisturbance,
    Disturbance,
    NoDisturbance,
    RandomDisturbance,
    SinusoidalDisturbance,
)
from flotilla.common.plant.hull import Hull, nominal
from flotilla.common.plant.model import VesselParams, VesselState
from flotilla.common.scenario.bounds import (
    COUPLING,
    FIELDS,
    MAX_FOLLOWERS,
    MAX_NAME,
    MAX_STEPS,
    MAX_VESSEL_STEPS,
    SPEED_M_S,
    STIFFNESS,
    TURN_RATE_RAD_S,
)
from flotilla.common.scenario.safety import check_starts, parse_safety
from flotilla.common.scenario.scenario import (
    FAULT_KINDS,
    LEADER_KINDS,
    Fault,
    FollowerConfig,
    LeaderConfig,
    LeaderVessel,
    MetricsConfig,
    NetworkConfig,
    Scenario,
    afloat,
    reference_model,
)
from flotilla.common.scenario.sea import (
    Sea,
    check_speeds,
    check_types,
    follower_type,
    model_vessel,
    parse_current,
    parse_plant,
    parse_vessel_types,
    parse_wind,
)
from flotilla.common.scenario.table import (
    ScenarioError,
    Table,
    boolean,
    check_count,
    kind_of,
    number_in,
    vec3,
)
from flotilla.common.wire import keys


def plain_name(text: str) -> str:
    """A plain name made of `text` (a file's name, as the default scenario name): every other
    character becomes '_'."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", text)[:MAX_NAME] or "scenario"


def _plain_name(t: Table, default: str) -> str:
    """The scenario's name: it names the run's directory (runs/NAME) and the default fleet in
    the Zenoh keys, so it must be a plain name (no path, no key separator)."""
    name = t.string("name", default)
    shown = repr(name) if len(name) <= 80 else f"{name[:80]!r}..."
    try:
        keys.check_fleet(name)
    except ValueError:
        raise ScenarioError(
            "name", f"{shown} is not a plain name: use letters, digits, '-' and '_' only"
        ) from None
    if len(name) > MAX_NAME:
        raise ScenarioError("name", f"{shown} is longer than {MAX_NAME} characters")
    return name


def parse_scenario(
    data: Mapping[str, Any], default_name: str = "scenario", check_reference: bool = True
) -> Scenario:
    """Build a Scenario from a parsed TOML document; raise ScenarioError on the first problem.

    check_reference walks the leader's reference over the whole run (eq. 2 must stay regular);
    a follower process, which never evaluates the reference, may skip it.
    """
    top = Table(data, "")
    name = _plain_name(top, plain_name(default_name))
    description = top.string("description", "")
    dt = top.number("dt")
    duration = top.number("duration")
    if duration < dt:
        raise ScenarioError("duration", f"{duration} s is shorter than one step dt = {dt} s")
    if duration / dt > MAX_STEPS:
        raise ScenarioError(
            "dt", f"{dt} s makes {duration / dt:.3g} steps of the {duration} s run: at most "
            f"{MAX_STEPS:,} steps (a longer step, or a shorter run)",
        )
    if abs(duration / dt - round(duration / dt)) > 1e-6:
        raise ScenarioError("duration", f"{duration} s is not a whole number of steps dt = {dt}")

    model = _parse_model(top.table("model", optional=True), dt)
    controller = top.table("controller", optional=True)
    gains = _parse_gains(controller, model, dt)
    metrics = _parse_metrics(top.table("metrics", optional=True), duration)
    safety = parse_safety(top.table("safety", optional=True), top.table("sensing", optional=True),
                          top.raw("obstacle", []))
    fleet_disturbance = top.raw("disturbance", {})
    _parse_disturbance(Table(fleet_disturbance, "disturbance"), LEADER)
    types = parse_vessel_types(top.raw("vessel_types", {}))
    type_gains = _parse_type_gains(controller, gains, types, dt)
    try:
        default_type = model_vessel(model, gains.tau1_max, gains.tau2_max)
    except ValueError as exc:  # the [model] vessel with these limits is no vessel (hull.py)
        raise ScenarioError(
            "controller", f"tau1_max = {gains.tau1_max:g}, tau2_max = {gains.tau2_max:g} make "
            f"[model] a vessel that cannot be: {exc}"
        ) from None
    leader = _parse_leader(top.table("leader"), types, default_type, fleet_disturbance)
    sea = Sea(
        parse_current(top.table("current", optional=True)),
        parse_wind(top.table("wind", optional=True)),
        parse_plant(top.table("plant", optional=True)),
    )

    raw_network = top.raw("network", {})
    raw_faults = top.raw("fault", [])
    raw_changes = top.raw("formation_change", [])
    raw_followers = top.raw("follower")
    if not isinstance(raw_followers, list) or not raw_followers:
        raise ScenarioError("follower", "expected one or more [[follower]] tables")
    if len(raw_followers) > MAX_FOLLOWERS:
        raise ScenarioError(
            "follower", f"{len(raw_followers):,} followers: a fleet has at most {MAX_FOLLOWERS:,}"
        )
    samples = (len(raw_followers) + 1) * (round(duration / dt) + 1)
    if samples > MAX_VESSEL_STEPS:
        raise ScenarioError(
            "duration",
            f"{len(raw_followers) + 1} vessels for {round(duration / dt) + 1:,} samples each are "
            f"{samples:,} vessel-steps, more than the {MAX_VESSEL_STEPS:,} a run's results may "
            "hold: fewer steps (a longer dt, or a shorter run) or fewer vessels",
        )
    slots: dict[int, tuple[float, float]] = {LEADER: (0.0, 0.0)}
    neighbours: dict[int, dict[int, float]] = {}
    followers: dict[int, FollowerConfig] = {}
    for n, raw in enumerate(raw_followers):
        f = Table(raw, f"follower[{n}]")
        vid = f.integer("id")
        if vid in slots:
            raise ScenarioError(f.key("id"), f"vessel {vid} is defined twice")
        slot = f.vector("slot", 2)
        slots[vid] = (slot[0], slot[1])
        pose = f.vector("pose", 3)
        vel = f.vector("velocity", 3, [0.0, 0.0, 0.0])
        nbrs = f.raw("neighbours")
        if (
            not isinstance(nbrs, list)
            or not nbrs
            or not all(isinstance(j, int) and not isinstance(j, bool) for j in nbrs)
        ):
            raise ScenarioError(f.key("neighbours"), "expected a non-empty array of vessel ids")
        if len(set(nbrs)) != len(nbrs):
            raise ScenarioError(f.key("neighbours"), f"repeats a vessel: {nbrs}")
        weights = f.vector("weights", len(nbrs), [1.0 / len(nbrs)] * len(nbrs))
        neighbours[vid] = dict(zip(nbrs, weights, strict=True))
        dist = _own_disturbance(f, fleet_disturbance, vid)
        hull = follower_type(f, types, default_type)
        f.done()
        followers[vid] = FollowerConfig(vid, VesselState(*pose, *vel), dist, hull)
    top.done()

    try:
        formation = build_formation(slots, neighbours)
    except GraphError as exc:
        raise ScenarioError("follower", str(exc)) from exc
    network = _parse_network(Table(raw_network, "network"), formation)
    faults = _parse_faults(raw_faults, formation)
    changes = _parse_formation_changes(raw_changes, formation)
    vessels = afloat(leader, followers)  # a real leader is in the sea as the followers are
    check_types(vessels, sea, dt)
    check_starts(safety, followers)
    if check_reference:
        check_speeds(vessels, sea, duration, leader.path)
        _check_waypoints(model, gains, leader)
        _check_reference(reference_model(model, leader), leader, dt, duration)
        for v, cfg in vessels.items():
            if cfg.hull != default_type:
                _check_type_waypoints(v, cfg.hull, leader)
    return Scenario(
        name, description, dt, duration, model, gains, leader, formation, followers, metrics,
        network, faults, changes, safety, sea, type_gains,
    )


def _parse_model(t: Table, dt: float) -> VesselParams:
    d = VesselParams()
    out = VesselParams(*(t.number(k, getattr(d, k)) for k in VesselParams._fields))
    for m, damping in (("m11", "d11"), ("m22", "d22"), ("m33", "d33")):
        rate = getattr(out, damping) / getattr(out, m)
        if dt * rate > STIFFNESS:
            raise ScenarioError(
                t.key(damping),
                f"{damping} / {m} = {rate:.3g} 1/s is too stiff for dt = {dt:g} s: dt * "
                f"{damping} / {m} must be at most {STIFFNESS:g} (a shorter dt, or a heavier or "
                "less damped vessel)",
            )
    m11, m22, m33 = out.m11, out.m22, out.m33
    for name, coupling in (
        ("m22 / m11", m22 / m11),
        ("m11 / m22", m11 / m22),
        ("|m11 - m22| / m33", abs(m11 - m22) / m33),
    ):
        if coupling > COUPLING:
            raise ScenarioError(
                t.path,
                f"{name} = {coupling:.3g}: eq. 1's couplings must be at most {COUPLING:g} (a "
                "vessel so unlike a hull diverges)",
            )
    t.done()
    return out


def _parse_gains(
    t: Table, model: VesselParams, dt: float, d: ControllerParams | None = None
) -> ControllerParams:
    """[controller]; or, with the fleet's gains `d`, a [controller.TYPE] table of a type's own."""
    d = d or ControllerParams()
    g = ControllerParams(
        lambdas=vec3(t.vector("lambda", 3, list(d.lambdas))),
        k1=t.number("k1", d.k1),
        k2=t.number("k2", d.k2),
        c=t.number("c", d.c),
        equivalent_control=t.string(  # type: ignore[arg-type]
            "equivalent_control", d.equivalent_control, ("exact", "paper")
        ),
        boundary_layer=t.number("boundary_layer", d.boundary_layer),
        singularity_eps=t.number("singularity_eps", d.singularity_eps),
        tau1_max=t.number("tau1_max", d.tau1_max),
        tau2_max=t.number("tau2_max", d.tau2_max),
        jerk_filter_s=t.number("jerk_filter_s", d.jerk_filter_s),
        kappa=t.number("kappa", d.kappa),
        law_switch=t.string(  # type: ignore[arg-type]
            "law_switch", d.law_switch, ("own", "reference")
        ),
        wrap_heading=boolean(t, "wrap_heading", d.wrap_heading),
        switch_blend=t.number("switch_blend", d.switch_blend),
        heading_reference=t.string(  # type: ignore[arg-type]
            "heading_reference", d.heading_reference, ("neighbours", "own")
        ),
        estimate_time_constant_s=t.number(
            "estimate_time_constant_s", d.estimate_time_constant_s
        ),
        min_water_speed=t.number("min_water_speed", d.min_water_speed),
        estimate_current=boolean(t, "estimate_current", d.estimate_current),
    )
    for name, limit, inertia, most, unit in (
        ("tau1_max", g.tau1_max, model.m11, SPEED_M_S, "m/s"),
        ("tau2_max", g.tau2_max, model.m33, TURN_RATE_RAD_S, "rad/s"),
    ):
        if dt * limit / inertia > most:
            raise ScenarioError(
                t.key(name),
                f"{limit:g}: one step of full thrust would change the vessel's speed by "
                f"{dt * limit / inertia:.3g} {unit}, more than {most:g} {unit} (dt = {dt:g} s): "
                "the controller would overshoot without end",
            )
    for name in ("tau1_max", "tau2_max"):
        if t.has(name) and t.path != "controller":
            raise ScenarioError(t.key(name), "a vessel type's limits are its hull's (its "
                                "surge_force_max_n and yaw_moment_max_nm)")
    if t.path == "controller":
        t.seen.update(k for k, v in t.data.items() if isinstance(v, Mapping))
    t.done()
    return g


def _parse_type_gains(
    t: Table, gains: ControllerParams, types: Mapping[str, Hull], dt: float
) -> dict[str, ControllerParams]:
    """The [controller.TYPE] sub-tables: a type's own gains over the fleet's."""
    out = {}
    for name, sub in t.data.items():
        if not isinstance(sub, Mapping):
            continue
        if name not in types:
            raise ScenarioError(t.key(name), f"unknown vessel type {name!r} (or key): the "
                                f"types are {', '.join(sorted(types))}")
        out[name] = _parse_gains(Table(sub, t.key(name)), nominal(types[name]), dt, gains)
    return out


def _parse_metrics(t: Table, duration: float) -> MetricsConfig:
    """The default final window is the last 5 s, or the whole of a shorter run."""
    d = MetricsConfig()
    m = MetricsConfig(
        t.number("tolerance_m", d.tolerance_m),
        t.number("final_window_s", min(d.final_window_s, duration)),
    )
    if m.final_window_s > duration:
        raise ScenarioError(
            t.key("final_window_s"),
            f"{m.final_window_s:g} s is longer than the run (duration = {duration:g} s)",
        )
    t.done()
    return m


PATH_KINDS = ("circle", "line", "lemniscate", "waypoints")


def _parse_leader(
    t: Table, types: Mapping[str, Hull], default_type: Hull, fleet_disturbance: Any
) -> LeaderConfig:
    """[leader]: its path, and, for kind = "vessel", the vessel that tracks it."""
    kind = t.string("kind", "virtual", LEADER_KINDS)
    path, theta0 = _parse_path(t)
    vessel = None
    if kind == "vessel":
        vessel = _parse_leader_vessel(t, types, default_type, fleet_disturbance)
    else:
        for k in LEADER_VESSEL_KEYS:
            if t.has(k):
                raise ScenarioError(t.key(k), 'only a real leader has one: the virtual leader is '
                                    'a reference, not a vessel (set kind = "vessel")')
    t.done()
    return LeaderConfig(path, theta0, vessel)


LEADER_VESSEL_KEYS = ("type", "pose", "velocity", "disturbance")  # kind = "vessel" only


def _parse_leader_vessel(
    t: Table, types: Mapping[str, Hull], default_type: Hull, fleet_disturbance: Any
) -> LeaderVessel:
    """A real leader's type, its start and its disturbance, read as a follower's are."""
    hull = follower_type(t, types, default_type)
    dist = _own_disturbance(t, fleet_disturbance, LEADER)
    initial = None
    if t.has("pose"):
        initial = VesselState(*t.vector("pose", 3), *t.vector("velocity", 3, [0.0, 0.0, 0.0]))
    elif t.has("velocity"):
        raise ScenarioError(t.key("velocity"), "set with leader.pose (without either, the "
                            "leader starts on its reference, moving as it does)")
    return LeaderVessel(hull, dist, initial)


def _parse_path(t: Table) -> tuple[Path, float]:
    kind = t.string("path", choices=PATH_KINDS)
    path: Path
    if kind == "waypoints":
        path = _parse_waypoints(t)
    elif kind == "circle":
        c = t.vector("center", 2)
        path = CirclePath(
            (c[0], c[1]), t.number("radius"), t.number("rate")
        )
    elif kind == "line":
        s = t.vector("start", 2)
        path = LinePath((s[0], s[1]), t.number("heading", 0.0), t.number("speed"))
    else:
        c = t.vector("center", 2)
        path = LemniscatePath(
            (c[0], c[1]),
            t.number("half_width"),
            t.number("half_height"),
            t.number("rate"),
        )
    return path, t.number("theta0", initial_heading(path))


def _parse_waypoints(t: Table) -> WaypointPath:
    """A waypoint mission: its geometry is checked here, in every process that parses it (it
    is pure Python); what it asks of the vessel, under check_reference (_check_waypoints)."""
    raw = t.raw("waypoints")
    key = t.key("waypoints")
    if not isinstance(raw, list):
        raise ScenarioError(key, f"expected an array of [x, y] points, got {kind_of(raw)}")
    check_count(raw, key)
    points = []
    for i, p in enumerate(raw):
        if not isinstance(p, list) or len(p) != 2:
            raise ScenarioError(f"{key}[{i}]", f"expected [x, y], got {kind_of(p)}")
        x, y = (number_in(v, f"{key}[{i}]", FIELDS["waypoints"]) for v in p)
        points.append((x, y))
    speed = t.number("speed")
    radius = t.number("turn_radius") if t.has("turn_radius") else None
    try:
        return WaypointPath(tuple(points), speed, radius)
    except WaypointError as exc:
        raise ScenarioError(t.key(exc.field), exc.problem) from None


DISTURBANCE_KINDS = ("none", "constant", "sinusoidal", "random")


def _own_disturbance(t: Table, fleet: Any, vessel: int) -> Disturbance:
    """A vessel's own [...disturbance] table where it has one, else the fleet's."""
    if t.has("disturbance"):
        return _parse_disturbance(t.table("disturbance"), vessel)
    return _parse_disturbance(Table(fleet, "disturbance"), vessel)


def _parse_disturbance(t: Table, vessel: int) -> Disturbance:
    kind = t.string("kind", "none", DISTURBANCE_KINDS)
    out: Disturbance
    if kind == "none":
        out = NoDisturbance()
    elif kind == "constant":
        out = ConstantDisturbance(vec3(t.vector("value", 3)))
    elif kind == "sinusoidal":
        out = SinusoidalDisturbance(
            vec3(t.vector("amplitude", 3)),
            t.number("frequency_hz"),
            vec3(t.vector("phase", 3, [0.0, 0.0, 0.0])),
        )
    else:
        out = RandomDisturbance.seeded(
            vec3(t.vector("bound", 3)), t.integer("seed", 0), vessel
        )
    t.done()
    return out


IMPAIRMENT_KEYS = ("delay_ms", "jitter", "jitter_ms", "loss", "burst", "duplicate", "reorder",
                   "reorder_ms")


def _parse_impairment(t: Table, base: LinkImpairment = NOMINAL) -> LinkImpairment:
    jitter = Jitter(
        t.string("jitter", base.jitter.kind, ("none", "uniform", "normal", "exponential")),  # type: ignore[arg-type]
        t.number("jitter_ms", base.jitter.ms),
    )
    if jitter.kind != "none" and jitter.ms == 0.0:
        raise ScenarioError(t.key("jitter_ms"), f"jitter {jitter.kind!r} needs jitter_ms > 0")
    burst = base.burst
    if t.has("burst"):
        b = t.table("burst")
        burst = Burst(
            b.number("p_enter"), b.number("p_exit"),
            b.number("loss_bad", 1.0), b.number("loss_good", 0.0),
        )
        b.done()
    return LinkImpairment(
        delay_ms=t.number("delay_ms", base.delay_ms),
        jitter=jitter,
        loss=t.number("loss", base.loss),
        burst=burst,
        duplicate=t.number("duplicate", base.duplicate),
        reorder=t.number("reorder", base.reorder),
        reorder_ms=t.number("reorder_ms", base.reorder_ms),
        from_s=t.number("from_s", base.from_s),
        until_s=t.number("until_s", base.until_s),
    )


def _parse_network(t: Table, formation: Formation) -> NetworkConfig:
    default = _parse_impairment(t)
    d = LinkPolicy()
    policy = LinkPolicy(
        t.number("stale_after_s", d.stale_after_s),
        t.number("lost_after_s", d.lost_after_s),
        boolean(t, "compensate", d.compensate),
    )
    if policy.lost_after_s < policy.stale_after_s:
        raise ScenarioError(t.key("lost_after_s"), "must not be below stale_after_s")
    max_kbit_s = t.number("max_kbit_s", None) if t.has("max_kbit_s") else None
    if max_kbit_s is not None:
        problem = budget_problem(max_kbit_s, policy.lost_after_s)
        if problem is not None:
            raise ScenarioError(t.key("max_kbit_s"), problem)
    seed = t.integer("seed", 0)
    links: dict[tuple[int, int], LinkImpairment] = {}
    raw_links = t.raw("link", [])
    if not isinstance(raw_links, list):
        raise ScenarioError(t.key("link"), "expected [[network.link]] tables")
    edges = {(e.follower, e.neighbour) for e in formation.edges}
    for n, raw in enumerate(raw_links):
        lt = Table(raw, f"network.link[{n}]")
        key = (lt.integer("follower"), lt.integer("neighbour"))
        if key not in edges:
            raise ScenarioError(lt.key("follower"),
                                f"there is no edge {key[0]}<-{key[1]} in the graph")
        links[key] = _parse_impairment(lt, default)
        lt.done()
    t.done()
    return NetworkConfig(default, links, seed, policy, max_kbit_s)


def _parse_faults(raw: Any, formation: Formation) -> tuple[Fault, ...]:
    if not isinstance(raw, list):
        raise ScenarioError("fault", "expected [[fault]] tables")
    check_count(raw, "fault")
    out = []
    for n, item in enumerate(raw):
        t = Table(item, f"fault[{n}]")
        vessel = t.integer("vessel")
        if vessel not in formation.vessels:
            raise ScenarioError(t.key("vessel"), f"no vessel {vessel} in the fleet")
        out.append(Fault(vessel, t.string("kind", choices=FAULT_KINDS),
                         t.number("at_s"),
                         t.number("duration_s", math.inf)))
        t.done()
    return tuple(out)


def _parse_formation_changes(raw: Any, formation: Formation) -> tuple[FormationChange, ...]:
    """[[formation_change]] tables: at_s, duration_s, slots = { <follower id> = [x, y] }."""
    if not isinstance(raw, list):
        raise ScenarioError("formation_change", "expected [[formation_change]] tables")
    check_count(raw, "formation_change")
    parsed: list[tuple[int, FormationChange]] = []
    for n, item in enumerate(raw):
        t = Table(item, f"formation_change[{n}]")
        at = t.number("at_s")
        duration = t.number("duration_s", field="change_duration_s")
        name = t.string("name", "")
        st = t.table("slots")
        if not st.data:
            raise ScenarioError(st.path, "expected at least one follower's new slot")
        slots: dict[int, tuple[float, float]] = {}
        for key in list(st.data):
            try:
                vid = int(key)
            except ValueError:
                raise ScenarioError(st.key(key), "expected a follower id as the key") from None
            if vid == LEADER:
                raise ScenarioError(st.key(key), "the leader's slot is the origin: it cannot move")
            if vid not in formation.followers:
                raise ScenarioError(st.key(key), f"no follower {vid} in the fleet")
            xy = st.vector(key, 2, field="slot")
            slots[vid] = (xy[0], xy[1])
        st.done()
        t.done()
        parsed.append((n, FormationChange(at, duration, slots, name)))
    parsed.sort(key=lambda p: p[1].at_s)
    changes = tuple(c for _, c in parsed)
    late = first_overlap(changes)
    if late is not None:
        a, b = changes[late - 1], changes[late]
        raise ScenarioError(
            f"formation_change[{parsed[late][0]}].at_s",
            f"starts at {b.at_s} s, before the change from {a.at_s} s ends ({a.until_s} s): "
            "formation changes must not overlap",
        )
    return changes


def _check_waypoints(model: VesselParams, gains: ControllerParams, leader: LeaderConfig) -> None:
    """A waypoint path's tightest turn, held steadily, must leave the controller at least half
    of each actuator limit (REFERENCE_ACTUATOR_SHARE of tau1_max, tau2_max)."""
    path = leader.path
    if not isinstance(path, WaypointPath):
        return
    d = turn_demand(model, path, gains.tau1_max, gains.tau2_max)
    share = f"{REFERENCE_ACTUATOR_SHARE:.0%}"
    if d.straight_tau1 > d.tau1_limit:
        raise ScenarioError(
            "leader.speed",
            f"{path.speed:g} m/s is too fast: on a straight leg it takes tau1 = "
            f"{d.straight_tau1:.3g}, more than {share} of controller.tau1_max = "
            f"{gains.tau1_max:g}, the share a reference may take",
        )
    if not d.feasible:
        which = "" if path.turn_radius is not None else " (the default: the largest that fits)"
        raise ScenarioError(
            "leader.turn_radius",
            f"{path.radius:.3g} m{which} is too tight at {path.speed:g} m/s: the turns reach a "
            f"curvature of {d.curvature:.3g} 1/m, where a steady turn takes |tau1| = "
            f"{d.tau1:.3g} and |tau2| = {d.tau2:.3g}, against {d.tau1_limit:g} and "
            f"{d.tau2_limit:g} ({share} of controller.tau1_max and tau2_max, what a reference "
            f"may take; the rest is left to the controller); the smallest feasible radius at "
            f"this speed is roughly {d.smallest_radius:.2g} m (spread the waypoints, or slow "
            f"down)",
        )


def _check_type_waypoints(vessel: int, hull: Hull, leader: LeaderConfig) -> None:
    """A waypoint path's tightest turn, held steadily by a vessel of `hull` on its own limits
    (the least agile type in the fleet decides)."""
    path = leader.path
    if not isinstance(path, WaypointPath):
        return
    model = nominal(hull)
    limits = (hull.surge_force_max_n / model.m11, hull.yaw_moment_max_nm / model.m33)
    d = turn_demand(model, path, *limits)
    share = f"{REFERENCE_ACTUATOR_SHARE:.0%}"
    if not d.feasible:
        raise ScenarioError(
            "leader.turn_radius",
            f"{path.radius:.3g} m at {path.speed:g} m/s is too tight for vessel {vessel} "
            f"({hull.name}): a steady turn at the path's curvature {d.curvature:.3g} 1/m takes "
            f"{d.tau1 * model.m11:.3g} N and {d.tau2 * model.m33:.3g} N m, more than {share} "
            f"of its limits {hull.surge_force_max_n:g} N and {hull.yaw_moment_max_nm:g} N m "
            f"(roughly {d.smallest_radius:.2g} m would do; or slow down)",
        )


def _check_reference(model: VesselParams, leader: LeaderConfig, dt: float, duration: float) -> None:
    """Walk the leader's heading over the run: a reference that stops the leader is rejected."""
    theta = leader.theta0
    for k in range(round(duration / dt) + 1):
        t = k * dt
        try:
            heading_rates(model, theta, leader.path.at(t))
            theta = advance_heading(model, leader.path, theta, t, dt)
        except ReferenceError as exc:
            raise ScenarioError("leader", f"at t = {t:.2f} s, {exc}") from exc
