"""The leader's mission under an operator's commands, and apply(): the one way they change it.

A Mission is the scenario's path plus segments (t_e, course, warp): from t_e on, until the next
segment, the leader is at course.at(phi(t)) with phi the warp (common.mission.warp; the chain
rule there). Each segment is planned from the one before at its t_e, matching its course and
warp there, so the reference is C4 across every t_e: a speed change, a hold or a resume ramps
the warp alone, waypoints and a goto re-route the course (common.mission.course), a hold that
finds the course turning straightens it first and stops on the straight. A Mission is frozen
and apply() returns a new one: the old is untouched, and a refusal changes nothing.

What each command means (the mission's mode: cruise, hold, goto, abort):
- Waypoints: re-route from here through the points (append: after the remaining waypoints of
  the current mission); at their speed, else the mission's. While holding, the course changes
  and the leader stays at rest until resumed.
- Speed V: the same course at V from now (while holding: the speed a resume returns to).
- GoTo(x, y): re-route to the point and stop there, holding (mode goto); a resume after it has
  arrived is refused (there is nothing left to resume: send waypoints), a hold before stops
  short, and a resume then goes on to the point.
- Hold: a smooth stop along the course, straightened first where it turns (so the final
  approach is straight, the heading's limit at rest is its direction, warp.py).
- Resume: from a hold, back to the mission speed along the course that was held.
- Formation: a FormationChange at t_e + lead, after any change still under way
  (formation_change): a path is not changed.
- Abort: a hold that ends the mission: every later command is refused. It is accepted
  whenever the mission is not aborted already (and it comes in order), with no walk: the run
  ends at its effective step (replay.abort_step; live, the leader and every follower end their
  loops there, holding with no thrust), so the stop it plans is never flown, and refusing the
  operator's stop for the feasibility of a path no vessel will follow would leave the fleet
  running. Its plan is the one a hold makes (scale 1; the mission ended as it is where even
  that cannot be planned), rebuilt the same on replay.

Feasibility (feasible()): before a plan is accepted the leader's heading is walked over it
(eq. 2, as parse.py's _check_reference does for a scenario) for every vessel model of the
fleet, from the heading at t_e, until the plan has settled: no ReferenceError, and the input
the reference itself asks of eq. 1 (body rates from eqs. 2-3, not a steady-turn estimate)
within each vessel's allowance (allowance()): REFERENCE_ACTUATOR_SHARE of its tau1_max and
tau2_max, or the |tau1|, |tau2| the mission in force already asks of it at t_e, whichever is
higher. Why the second: a plan is C4 with the mission at t_e (position and derivatives 1..4,
and the heading is the same), so the input eq. 1 needs there (body rates from v and a, the
yaw acceleration from the jerk) is what the fleet is already giving; no plan can ask less at
its own first sample, and a share the fleet is already beyond would refuse every re-plan at
t_e, a hold included (the paper's circle, R = 0.7 m at 1.25 rad/s, asks |tau2| = 1.0008 of a
share of 1). The allowance never compounds: by induction over the accepted commands, no
mission ever asks more than the share or what the scenario's own path asked before its first
re-plan, and where the fleet is within the share at t_e (every command accepted before this
rule: a plan over the share fails at its first sample) it is the share itself, so those
decisions and plans are unchanged.

A hold that finds the course turning straightens it first (course.straighten), over
fleet.shortest_s to a first-order end (scale 1 of HOLD_SCALES: the plan a hold has always
had). On a tight turn that first-order end is off by O(turn^2) (the paper's circle turns
1.25 rad in 2 s) and the transition runs up to 16 % fast with its curvature rising again
midway: |tau2| = 1.01 at 0.36 s, 1.57 at 1.56 s. Where the walk refuses it the hold tries the
integrated end (the curvature falling as a quintic smoothstep, its chord integrated) over
each longer multiple of shortest_s, the first that is feasible, recorded with the command as
a re-route's radius scale is (Accepted.radius_scale, state.rebuild): on the paper's circle the
first, 3 s, whose curvature falls monotonically at speed within 0.5 % of U, and the hold asks
at most the 1.0008 of t_e. A speed change from a steady turn at the allowance stays refused:
slowing turns the sideslip inward first (eq. 2: e' ~ tan(e) U' / (U k), k = m11/m22 - 1 < 0),
a yaw acceleration 0.1 s in before the turn rate falls with the speed (|tau2| = 1.0097 at
0.10 s into the paper's 2 s ramp to 0.7 m/s, 1.0015 over 4 s, 1.00088 over 8 s: it falls as
about T^-4 but never to nothing); a higher speed asks more for good.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field, replace
from typing import Literal

from flotilla.common.control.reference import (
    REFERENCE_ACTUATOR_SHARE,
    Path,
    PathDerivatives,
    ReferenceError,
    Vec2,
    Vec4,
    WaypointError,
    WaypointPath,
    advance_heading,
    leader_sample,
    steady_turn,
)
from flotilla.common.formation.changes import FormationChange, FormationSchedule
from flotilla.common.formation.graph import LEADER
from flotilla.common.mission.commands import (
    Abort,
    Command,
    Formation,
    GoTo,
    Hold,
    Resume,
    Speed,
    Waypoints,
)
from flotilla.common.mission.course import (
    Course,
    RouteError,
    course_speed,
    remaining_waypoints,
    reroute,
    straight_until,
    straighten,
)
from flotilla.common.mission.warp import Warp, ramp_duration, stop_distance
from flotilla.common.plant.model import VesselParams

Mode = Literal["cruise", "hold", "goto", "abort"]
TURN_PEAK = 2.5
"""A re-route's turns peak at up to about 2.2 / R (reference.WaypointPath): the default radius
is TURN_PEAK over the largest curvature a steady turn may take."""


@dataclass(frozen=True, slots=True)
class VesselLimits:
    """A vessel model of the fleet (eq. 1) and its actuator limits."""

    params: VesselParams
    tau1_max: float
    tau2_max: float
    name: str = "the leader"


@dataclass(frozen=True, slots=True)
class Fleet:
    """What a plan is checked against. vessels[0] is the reference's model (the leader's
    heading walks with it); slots: the followers' initial slots; changes: the scenario's own
    formation changes; shortest_s: the shortest ramp or transition; turn_radius: re-routes'
    turns (None: TURN_PEAK over the largest feasible curvature); horizon_s: how far past a
    plan's settling the walk looks, at most."""

    dt: float
    vessels: tuple[VesselLimits, ...]
    slots: tuple[tuple[int, Vec2], ...]
    changes: tuple[FormationChange, ...] = ()
    share: float = REFERENCE_ACTUATOR_SHARE
    shortest_s: float = 2.0
    turn_radius: float | None = None
    slot_separation_m: float = 1.0
    horizon_s: float = 600.0


@dataclass(frozen=True, slots=True)
class Segment:
    start: float
    course: Course
    warp: Warp


@dataclass(frozen=True, slots=True)
class Mission:
    """The leader's reference path under the accepted commands (a reference.PathLike)."""

    fleet: Fleet
    base: Path
    segments: tuple[Segment, ...] = ()
    cruise: float = 1.0
    """The warp rate the mission travels at (speed / course_speed)."""
    mode: Mode = "cruise"
    resume_to: Mode = "cruise"
    goal: Vec2 | None = None
    """A goto's point."""
    formation: tuple[FormationChange, ...] = ()
    radius_scale: float = field(default=1.0, repr=False, compare=False)
    """While planning: the multiple of the default turn radius tried, or of a hold's
    straightening (HOLD_SCALES): apply's search."""
    speed: float = field(init=False)
    """The course's nominal speed (m/s at warp rate 1)."""
    _starts: tuple[float, ...] = field(init=False, repr=False, compare=False)

    rests = True
    """It may come to rest: below REST_SPEED reference.py holds the heading."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", course_speed(self.base))
        object.__setattr__(self, "_starts", tuple(s.start for s in self.segments))

    def segment_at(self, t: float) -> Segment:
        i = bisect_right(self._starts, t) - 1
        return self.segments[i] if i >= 0 else Segment(-math.inf, self.base, Warp())

    def at(self, t: float) -> PathDerivatives:
        i = bisect_right(self._starts, t) - 1
        if i < 0:
            return self.base.at(t)
        seg = self.segments[i]
        phi, r, r1, r2, r3 = seg.warp.rates(t)
        c = seg.course.at(phi)
        if r == 0.0 and r1 == 0.0 and r2 == 0.0 and r3 == 0.0:
            zero = (0.0, 0.0)
            return PathDerivatives(c.p, zero, zero, zero, zero)
        (c1x, c1y), (c2x, c2y), (c3x, c3y), (c4x, c4y) = c.v, c.a, c.j, c.s
        rr = r * r
        k2 = 3 * r1 * r1 + 4 * r * r2
        return PathDerivatives(
            c.p,
            (c1x * r, c1y * r),
            (c2x * rr + c1x * r1, c2y * rr + c1y * r1),
            (c3x * rr * r + 3 * c2x * r * r1 + c1x * r2,
             c3y * rr * r + 3 * c2y * r * r1 + c1y * r2),
            (c4x * rr * rr + 6 * c3x * rr * r1 + c2x * k2 + c1x * r3,
             c4y * rr * rr + 6 * c3y * rr * r1 + c2y * k2 + c1y * r3),
        )

    def velocity_acceleration(self, t: float) -> Vec4:
        """[x', y', x'', y''] alone: what eq. 2 needs, several times a step."""
        i = bisect_right(self._starts, t) - 1
        if i < 0:
            return self.base.velocity_acceleration(t)
        seg = self.segments[i]
        phi, r, r1, _, _ = seg.warp.rates(t)
        vx, vy, ax, ay = seg.course.velocity_acceleration(phi)
        rr = r * r
        return (vx * r, vy * r, ax * rr + vx * r1, ay * rr + vy * r1)

    def formation_schedule(self) -> FormationSchedule:
        """The fleet's slots over the run: the scenario's changes and the commanded ones."""
        initial = {LEADER: (0.0, 0.0), **dict(self.fleet.slots)}
        changes = tuple(sorted((*self.fleet.changes, *self.formation), key=lambda c: c.at_s))
        return FormationSchedule(initial, changes)


def start(fleet: Fleet, path: Path) -> Mission:
    """The mission before any command: the scenario's path."""
    return Mission(fleet, path)


@dataclass(frozen=True, slots=True)
class Accepted:
    mission: Mission
    step: int
    """The step the command takes effect."""
    radius_scale: float = 1.0
    """The multiple of the default turn radius the plan took (RADIUS_SCALES), or of a hold's
    straightening (HOLD_SCALES): recorded with the command, so that a rebuild makes the same
    plan without searching again."""


@dataclass(frozen=True, slots=True)
class Refused:
    reason: str


class _Refusal(Exception):
    pass


def apply(mission: Mission, command: Command, step: int, lead_s: float = 0.0,
          heading: float | None = None, replay: float | None = None) -> Accepted | Refused:
    """The mission with `command`, received for `step`: accepted with the step it takes effect
    (path commands: `step`; a formation change: no sooner than lead_s later, and after any
    change under way), or refused with the reason in one line, `mission` unchanged either way.

    heading: the leader's heading at that step, where the feasibility walk starts (None: the
    direction of its velocity, or of its course at rest). replay: the radius_scale a command
    was accepted with, to rebuild its plan as it was (state.rebuild), with no feasibility
    walk; never for new commands. An abort is accepted unless the mission is aborted already
    (or the command comes out of order), with no walk (the module docstring)."""
    fleet = mission.fleet
    try:
        if mission.mode == "abort":
            raise _Refusal("the mission was aborted: nothing more can change it")
        if isinstance(command, Formation):
            change, effective = formation_change(mission, command, step, lead_s)
            return Accepted(replace(mission, formation=(*mission.formation, change)), effective)
        t = step * fleet.dt
        if mission.segments and t < mission.segments[-1].start:
            raise _Refusal(f"the mission was re-planned at t = {mission.segments[-1].start:g} "
                           f"s, after this command's t = {t:g} s: commands take effect in order")
        if isinstance(command, Abort):
            return Accepted(_abort(mission, t), step)
        problem = ""
        for scale in _scales(mission, command, t) if replay is None else (replay,):
            planned = _plan(replace(mission, radius_scale=scale), command, t)
            found = None
            if replay is None:
                found = feasible(_probe(planned, command, t), t, heading, before=mission)
            if found is None:
                return Accepted(replace(planned, radius_scale=1.0), step, scale)
            problem = found
        raise _Refusal(problem)
    except (_Refusal, RouteError) as exc:
        return Refused(str(exc))


def _probe(planned: Mission, command: Command, t: float) -> Mission:
    """What the walk judges: the plan, or where it changes a held mission's course or speed
    (waypoints or a speed while holding), the plan resumed at once, which is what a resume
    will later do from the same rest."""
    if planned.mode == "hold" and isinstance(command, Waypoints | Speed):
        return _plan(planned, Resume(), t)
    return planned


RADIUS_SCALES = tuple(1.5**n for n in range(7))
"""A re-route's turns on the default radius, and where the walk refuses them, on these
multiples of it, the first that is feasible (deterministic: the same search every time)."""

HOLD_SCALES = tuple(1.5**n for n in range(5))
"""A hold's straightening (course.straighten): over fleet.shortest_s to the first-order end
(scale 1, the plan a hold has always had), and where the walk refuses it, over these
multiples of shortest_s to the integrated end, the first that is feasible (the module
docstring; recorded as a re-route's radius scale is)."""


def _abort(m: Mission, t: float) -> Mission:
    """The mission aborted at t: the stop a hold would plan (scale 1), never flown (the run
    ends at t: replay.abort_step), so never walked; where even that cannot be planned, the
    mission as it is, ended."""
    try:
        return replace(_plan(replace(m, radius_scale=1.0), Abort(), t), radius_scale=1.0)
    except _Refusal:
        return replace(m, mode="abort")


def _scales(m: Mission, command: Command, t: float) -> tuple[float, ...]:
    """The scales a command's plan may try: several radii for a re-route on the default
    radius, several straightenings for a hold that finds its course turning."""
    if isinstance(command, Hold):
        seg = m.segment_at(t)
        moving = m.mode != "hold" and not _at_rest(seg, t)
        return HOLD_SCALES if moving and _straightens(m, seg, t) else (1.0,)
    own = m.fleet.turn_radius is not None
    if isinstance(command, Waypoints) and command.turn_radius is None and not own:
        return RADIUS_SCALES
    goto = isinstance(command, GoTo) or (m.mode in ("goto", "hold") and m.goal is not None)
    return RADIUS_SCALES if goto and not own else (1.0,)


def _plan(m: Mission, command: Command, t: float) -> Mission:
    seg = m.segment_at(t)
    if isinstance(command, Speed):
        return _speed(m, seg, t, command.speed / m.speed)
    if isinstance(command, Hold | Abort):
        if m.mode == "hold" or _at_rest(seg, t):
            if isinstance(command, Hold):
                raise _Refusal("the leader is already holding")
            return replace(m, mode="abort")
        held = _stop(m, seg, t)
        mode: Mode = "abort" if isinstance(command, Abort) else "hold"
        return replace(held, mode=mode, resume_to="goto" if m.mode == "goto" else "cruise")
    if isinstance(command, Resume):
        if m.mode != "hold":
            arrived = m.mode == "goto" and _at_rest(seg, t)
            raise _Refusal("the goto has reached its point: nothing to resume; send waypoints"
                           if arrived else "the leader is not holding: nothing to resume")
        if m.resume_to == "goto":
            assert m.goal is not None
            return _goto(m, seg, t, m.goal)
        warp = seg.warp.cut(t).then(t, m.cruise, _ramp(m, 0.0, m.cruise))
        return _with(m, t, seg.course, warp, mode="cruise")
    if isinstance(command, Waypoints):
        return _waypoints(m, seg, t, command)
    if isinstance(command, GoTo):
        return _goto(m, seg, t, (command.x, command.y))
    raise AssertionError(f"not a path command: {command!r}")


def _with(m: Mission, t: float, course: Course, warp: Warp, **changes: object) -> Mission:
    """m with the segment (t, course, warp) in place of everything planned from t on."""
    kept = tuple(s for s in m.segments if s.start < t)
    return replace(m, segments=(*kept, Segment(t, course, warp)), **changes)  # type: ignore[arg-type]


def _at_rest(seg: Segment, t: float) -> bool:
    return seg.warp.final_rate == 0.0 and t >= seg.warp.settled


def _steady(warp: Warp, t: float, rate: float) -> bool:
    _, r, r1, r2, r3 = warp.rates(t)
    return r == rate and r1 == 0.0 and r2 == 0.0 and r3 == 0.0 and warp.settled <= t


def surge_room(fleet: Fleet, speed: float) -> float:
    """What the share of the surge limit leaves for acceleration at `speed`, the least over
    the fleet: share * tau1_max - (d11/m11) speed (eq. 1's surge on a straight course)."""
    return min(fleet.share * v.tau1_max - v.params.d11 / v.params.m11 * speed
               for v in fleet.vessels)


def _ramp(m: Mission, r0: float, r1: float) -> float:
    """The duration of a ramp from rate r0 to r1 (warp.ramp_duration)."""
    top = m.speed * max(r0, r1)
    room = surge_room(m.fleet, top)
    if room <= 0.0:
        v = m.fleet.vessels[0]
        raise _Refusal(f"{top:g} m/s is too fast: on a straight course it takes tau1 = "
                       f"{v.params.d11 / v.params.m11 * top:.3g}, more than "
                       f"{m.fleet.share:.0%} of tau1_max = {v.tau1_max:g}")
    return ramp_duration(m.speed * (r1 - r0), top, room, m.fleet.shortest_s)


def _speed(m: Mission, seg: Segment, t: float, rate: float) -> Mission:
    _ramp(m, rate, rate)  # the speed itself must be one the fleet can make
    if m.mode == "hold":
        return replace(m, cruise=rate)
    if m.mode == "goto":
        assert m.goal is not None
        return _goto(replace(m, cruise=rate), seg, t, m.goal)
    r_now = seg.warp.rates(t)[1]
    warp = seg.warp.cut(t).then(t, rate, _ramp(m, r_now, rate))
    return _with(m, t, seg.course, warp, cruise=rate)


def _straightens(m: Mission, seg: Segment, t: float) -> bool:
    """Whether a stop from t meets a turn before it would end (with a tenth to spare), so
    that _stop straightens the course first."""
    warp = seg.warp.cut(t)
    phi, r_now = warp.rates(t)[:2]
    duration = _ramp(m, r_now, 0.0)
    needed = phi + 1.1 * stop_distance(max(r_now, warp.final_rate), duration)
    return straight_until(seg.course, phi) < needed


def _stop(m: Mission, seg: Segment, t: float) -> Mission:
    """To rest from t, on a straight course (straightened first where it turns: over
    radius_scale times fleet.shortest_s, to the integrated end where that is not 1,
    HOLD_SCALES)."""
    warp = seg.warp.cut(t)
    phi, r_now = warp.rates(t)[:2]
    if not _straightens(m, seg, t):
        return _with(m, t, seg.course, warp.then(t, 0.0, _ramp(m, r_now, 0.0)))
    scale = m.radius_scale
    course = straighten(seg.course, phi, m.speed, scale * m.fleet.shortest_s,
                        integrated=scale != 1.0)
    begin = warp.when(course.knots[-1], t)
    return _with(m, t, course, warp.then(begin, 0.0, _ramp(m, warp.rates(begin)[1], 0.0)))


def _goto(m: Mission, seg: Segment, t: float, goal: Vec2) -> Mission:
    """From t, re-routed to `goal` at the mission's speed, and to rest there: the stop (a
    smoothstep ramp to rate 0, warp.stop_distance) begins so that it ends on the point, on
    the straight into it."""
    course = reroute(seg.course, seg.warp.rates(t)[0], m.speed, _radius(m, m.cruise),
                     m.fleet.shortest_s, (goal,), None)
    goal_tau = course.knots[-1] + math.dist(course.tail.waypoints[0], goal) / m.speed
    warp = seg.warp.cut(t)
    if not _steady(warp, t, m.cruise):
        warp = warp.then(t, m.cruise, _ramp(m, warp.rates(t)[1], m.cruise))
    duration = _ramp(m, m.cruise, 0.0)
    begin_phi = goal_tau - stop_distance(m.cruise, duration)
    straight_from = course.knots[-1]
    cruising_from = warp.rates(max(t, warp.settled))[0]
    if begin_phi < max(straight_from, cruising_from):
        room = (goal_tau - max(straight_from, cruising_from)) * m.speed
        need = stop_distance(m.cruise, duration) * m.speed
        raise _Refusal(f"the point is too close to stop at: {max(room, 0.0):.3g} m of straight "
                       f"course are left before it, stopping from {m.cruise * m.speed:g} m/s "
                       f"takes {need:.3g} m")
    begin = warp.when(begin_phi, t)
    return _with(m, t, course, warp.then(begin, 0.0, duration), mode="goto", goal=goal)


def _waypoints(m: Mission, seg: Segment, t: float, c: Waypoints) -> Mission:
    rate = m.cruise if c.speed is None else c.speed / m.speed
    _ramp(m, rate, rate)
    phi = seg.warp.rates(t)[0]
    points = c.points
    if c.append:
        points = (*remaining_waypoints(seg.course, phi), *points)
    radius = c.turn_radius if c.turn_radius is not None else _radius(m, rate)
    try:
        course = _reroute(m, seg.course, phi, radius, points, c.turn_radius)
    except WaypointError as exc:
        raise _Refusal(f"{exc.field}: {exc.problem}") from None
    if m.mode == "hold":
        return _with(m, t, course, seg.warp, cruise=rate, resume_to="cruise", goal=None)
    warp = seg.warp.cut(t)
    if not _steady(warp, t, rate):
        warp = warp.then(t, rate, _ramp(m, warp.rates(t)[1], rate))
    return _with(m, t, course, warp, cruise=rate, mode="cruise", goal=None)


def _reroute(m: Mission, course: Course, phi: float, radius: float,
             points: tuple[Vec2, ...], given: float | None) -> Course:
    """reroute(), its tail turning on the given radius, else on `radius` where that fits and
    on the largest that fits where it does not (the walk then judges it)."""
    if given is not None:
        return reroute(course, phi, m.speed, radius, m.fleet.shortest_s, points, given)
    try:
        return reroute(course, phi, m.speed, radius, m.fleet.shortest_s, points, radius)
    except WaypointError as exc:
        if exc.field != "turn_radius":
            raise
        return reroute(course, phi, m.speed, radius, m.fleet.shortest_s, points, None)


def largest_curvature(fleet: Fleet, speed: float) -> float:
    """The largest curvature a steady turn at `speed` may take within the share of every
    vessel's limits (reference.steady_turn: tau2 grows as the curvature, tau1 as its square)."""
    out = math.inf
    for v in fleet.vessels:
        straight, unit = steady_turn(v.params, speed, 0.0), steady_turn(v.params, speed, 1.0)
        room = fleet.share * v.tau1_max - straight.tau1
        if unit.tau2 != 0.0:
            out = min(out, fleet.share * v.tau2_max / abs(unit.tau2))
        grow = unit.tau1 - straight.tau1
        if grow > 0.0:
            out = min(out, math.sqrt(max(room, 0.0) / grow))
    return out


def _radius(m: Mission, rate: float) -> float:
    if m.fleet.turn_radius is not None:
        return m.fleet.turn_radius
    kappa = largest_curvature(m.fleet, m.speed * max(rate, 1e-9))
    if kappa <= 0.0:
        raise _Refusal("no turn is feasible at this speed")
    return m.radius_scale * TURN_PEAK / kappa


# --- formation changes --------------------------------------------------------------------


def formation_change(m: Mission, c: Formation, step: int, lead_s: float
                     ) -> tuple[FormationChange, int]:
    """The schedule entry of an accepted formation command, and the step it takes effect: no
    sooner than lead_s after `step` (what the network needs for every follower to have it),
    after the end of any change still under way. Refused: a vessel not in the fleet, or slots
    closer than the fleet's separation (to each other, or to the leader at the origin)."""
    fleet = m.fleet
    dt = fleet.dt
    slots = dict(fleet.slots)
    for vessel, _ in c.slots:
        if vessel not in slots:
            raise _Refusal(f"slots.{vessel}: no follower {vessel} in the fleet")
    schedule = m.formation_schedule()
    effective = step + math.ceil(lead_s / dt - 1e-9)
    for change in schedule.changes:
        if change.until_s > effective * dt:
            effective = max(effective, math.ceil(change.until_s / dt - 1e-9))
    final = {v: schedule.slot(v, math.inf)[0] for v in slots}
    final.update(dict(c.slots))
    final[LEADER] = (0.0, 0.0)
    for vessel, xy in c.slots:
        for other, oxy in final.items():
            gap = math.dist(xy, oxy)
            if other != vessel and gap < fleet.slot_separation_m:
                who = "the leader" if other == LEADER else f"vessel {other}"
                raise _Refusal(f"slots.{vessel}: ({xy[0]:g}, {xy[1]:g}) is {gap:.3g} m from "
                               f"{who}'s slot: slots must be at least "
                               f"{fleet.slot_separation_m:g} m apart")
    return FormationChange(effective * dt, c.duration_s, dict(c.slots), "command"), effective


# --- feasibility --------------------------------------------------------------------------


def settles(m: Mission, t: float) -> float:
    """When the plan from t has settled: its last ramp is over and its course is on its last
    straight (a re-route's tail past its last waypoint), or t for a course that never does."""
    seg = m.segment_at(t)
    end = max(t, seg.warp.settled)
    tail = getattr(seg.course, "tail", None)
    if isinstance(tail, WaypointPath):
        phi = seg.course.knots[-1] + tail.end_time  # type: ignore[union-attr]
        rate = seg.warp.final_rate
        if rate > 0.0:
            end = max(end, seg.warp.when(phi, t))
    return end


def feasible(m: Mission, t: float, heading: float | None = None,
             before: Mission | None = None) -> str | None:
    """None if the plan from t is one every vessel of the fleet can follow, else why not.
    before: the mission in force at t, whose input there each vessel may keep asking
    (allowance(); None: the share alone)."""
    fleet = m.fleet
    end = settles(m, t) + 10.0
    if m.fleet.horizon_s < end - t:
        end = t + fleet.horizon_s
    steps = math.ceil((end - t) / fleet.dt)
    for n, v in enumerate(fleet.vessels):
        theta = heading if n == 0 and heading is not None else settled_heading(m, v.params, t)
        limits = allowance(before, v, fleet, t, theta)
        problem = _walk(m, v, fleet, t, theta, steps, limits)
        if problem is not None:
            return problem
    return None


def allowance(before: Mission | None, v: VesselLimits, fleet: Fleet, t: float,
              theta: float) -> Vec2:
    """The most |tau1|, |tau2| a plan from t may ask of vessel v: the share of its limits, or
    what the mission in force already asks of it at t from heading theta, whichever is
    higher (the module docstring)."""
    limit1, limit2 = fleet.share * v.tau1_max, fleet.share * v.tau2_max
    if before is None:
        return limit1, limit2
    try:
        tau1, tau2 = reference_input(v.params, before, theta, t)
    except ReferenceError:
        return limit1, limit2
    return max(limit1, abs(tau1)), max(limit2, abs(tau2))


SETTLE_S = 5.0
"""How long settled_heading walks the heading in before t."""


def settled_heading(m: Mission, params: VesselParams, t: float) -> float:
    """A vessel's heading at t on the mission: eq. 2 walked for SETTLE_S from the direction of
    the path's velocity then (of its course, at rest). With m22 > m11 the heading's drift
    from its feasible value decays at |d22 / (m22 k)| (warp.py): 34 1/s for the paper's
    vessel, so a few seconds forget the start."""
    t0 = t - SETTLE_S
    seg = m.segment_at(t0)
    v = m.at(t0).v
    if v == (0.0, 0.0):
        v = seg.course.at(seg.warp.rates(t0)[0]).v
    theta = math.atan2(v[1], v[0])
    steps = round(SETTLE_S / m.fleet.dt)
    for k in range(steps):
        theta = advance_heading(params, m, theta, t0 + k * m.fleet.dt, m.fleet.dt)
    return theta


def _walk(m: Mission, v: VesselLimits, fleet: Fleet, t0: float, theta: float,
          steps: int, limits: Vec2 | None = None) -> str | None:
    p = v.params
    limit1, limit2 = limits or (fleet.share * v.tau1_max, fleet.share * v.tau2_max)
    for k in range(steps + 1):
        t = t0 + k * fleet.dt
        try:
            tau1, tau2 = reference_input(p, m, theta, t)
            theta = advance_heading(p, m, theta, t, fleet.dt)
        except ReferenceError as exc:
            return f"at t = {t:.2f} s the plan stops {v.name} where eq. 2 is singular: {exc}"
        for name, tau, limit, most in (("tau1", tau1, limit1, v.tau1_max),
                                       ("tau2", tau2, limit2, v.tau2_max)):
            if abs(tau) > limit * (1.0 + 1e-9):
                share = fleet.share * most
                what = (f"{fleet.share:.0%} of {name}_max = {most:g}" if limit <= share else
                        f"the {limit:.4g} it asks at t = {t0:.2f} s ({fleet.share:.0%} of "
                        f"{name}_max = {most:g} is {share:.3g})")
                return (f"at t = {t:.2f} s the plan asks {v.name} for |{name}| = {abs(tau):.3g}, "
                        f"more than {what}: a larger turn_radius or a lower speed")
    return None


def reference_input(p: VesselParams, path: Mission, theta: float, t: float) -> Vec2:
    """tau1, tau2 that eq. 1 needs to move as the reference does at t: its body velocity and
    turn rate (eqs. 2-3, reference.leader_sample), their rates from the path's acceleration
    projected on the body axes, into the surge and yaw rows of eq. 1 (Fossen 2011, ch. 7)."""
    sample = leader_sample(p, path, theta, t)
    vx, vy, w = sample.state.vx, sample.state.vy, sample.state.omega
    dw = sample.qdd[2]
    xa, ya = sample.qdd[0], sample.qdd[1]
    c, s = math.cos(theta), math.sin(theta)
    dvx = w * vy + c * xa + s * ya
    tau1 = dvx - (p.m22 / p.m11) * vy * w + (p.d11 / p.m11) * vx
    tau2 = dw - ((p.m11 - p.m22) / p.m33) * vx * vy + (p.d33 / p.m33) * w
    return tau1, tau2


