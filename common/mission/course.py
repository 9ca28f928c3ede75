"""A mission's course: the geometry the leader travels, as a path in course time.

A scenario's path is the first course (its own time is course time). A command that changes
the geometry (waypoints, goto, the straightening before a hold) re-routes it from the course
time tau0 where the leader is: a transition, one C4 piecewise polynomial of degree 9 per
segment (reference.derivative_polynomials, as a waypoint mission's turns are) whose first knot
matches the old course's position and derivatives 1..4 at tau0 and whose last matches the tail
(a WaypointPath) at its start; the tail follows. Course time runs at the mission's nominal
speed U (course_speed): the warp (common.mission.warp) makes the actual speed.

Re-routing to a point w (the first new waypoint). The leader turns towards it on a circle of
radius R, on the side where w lies, and leaves the circle on the tangent through w (the
"turn, then straight" of a Dubins path): the transition's knots lie on that arc, every quarter
turn, with the exact derivatives of uniform motion on the circle (so the polynomial follows
it), and it ends on the tangent, straight (acceleration, jerk and snap zero) at speed U. From
a straight course with w dead ahead the transition is exactly the straight line. Its turn
peaks at a curvature above 1/R, as a waypoint mission's fillets do; plan.feasible judges the
actual path.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

from flotilla.common.control.reference import (
    CirclePath,
    LemniscatePath,
    LinePath,
    Path,
    PathDerivatives,
    Vec2,
    Vec4,
    WaypointPath,
    derivative_polynomials,
    horner,
)

_QUARTER = 0.5 * math.pi


@dataclass(frozen=True, slots=True)
class Rerouted:
    """A course from `knots[0]` on: the transition through `knots`, then `tail` (its time 0 at
    knots[-1]). coefficients: per segment, derivatives 0..4 for horner()."""

    knots: tuple[float, ...]
    coefficients: tuple[tuple[tuple[Vec2, ...], ...], ...]
    tail: WaypointPath

    def at(self, tau: float) -> PathDerivatives:
        k = self.knots
        if tau >= k[-1]:
            return self.tail.at(tau - k[-1])
        i = max(0, bisect_right(k, tau) - 1)
        c = self.coefficients[i]
        s = tau - k[i]
        return PathDerivatives(horner(c[0], s), horner(c[1], s), horner(c[2], s),
                               horner(c[3], s), horner(c[4], s))

    def velocity_acceleration(self, tau: float) -> Vec4:
        k = self.knots
        if tau >= k[-1]:
            return self.tail.velocity_acceleration(tau - k[-1])
        i = max(0, bisect_right(k, tau) - 1)
        c = self.coefficients[i]
        s = tau - k[i]
        (vx, vy), (ax, ay) = horner(c[1], s), horner(c[2], s)
        return (vx, vy, ax, ay)


Course = Path | Rerouted


def course_speed(path: Path) -> float:
    """The nominal speed of a scenario's path (m/s at warp rate 1): a waypoint mission's and a
    line's `speed`, a circle's r |w|, a lemniscate's where it crosses its centre (its fastest,
    w sqrt(a^2 + b^2))."""
    if isinstance(path, WaypointPath | LinePath):
        return path.speed
    if isinstance(path, CirclePath):
        return path.radius * abs(path.rate)
    return abs(path.rate) * math.hypot(path.half_width, path.half_height)


def straight_until(course: Course, tau: float) -> float:
    """The course time up to which the course is straight from tau (tau itself where it
    turns there, inf where it never turns again)."""
    if isinstance(course, LinePath):
        return math.inf
    if isinstance(course, CirclePath | LemniscatePath):
        return tau
    if isinstance(course, Rerouted):
        t1 = course.knots[-1]
        return tau if tau < t1 else t1 + straight_until(course.tail, tau - t1)
    if tau >= course.end_time:
        return math.inf
    k = course.knots
    i = max(0, bisect_right(k, tau) - 1)
    if tau >= 0.0 and course.kinds[i] == "turn":
        return tau
    for n in range(max(i, 0), len(course.kinds)):
        if course.kinds[n] == "turn":
            return k[n]
    return math.inf


def tail_of(course: Course, tau: float) -> tuple[WaypointPath, float] | None:
    """The waypoint mission the course follows at tau and the time along it, if any."""
    if isinstance(course, WaypointPath):
        return course, tau
    if isinstance(course, Rerouted) and tau >= course.knots[0]:
        return course.tail, tau - course.knots[-1]
    return None


def remaining_waypoints(course: Course, tau: float) -> tuple[Vec2, ...]:
    """The waypoints of the course's mission still ahead at tau: those whose turn has not
    reached its middle (the last one until the leader passes it); none for a circle, line or
    lemniscate."""
    found = tail_of(course, tau)
    if found is None:
        return ()
    path, t = found
    return tuple(w for w, when in zip(path.waypoints, waypoint_times(path), strict=True)
                 if t < when)


def waypoint_times(path: WaypointPath) -> tuple[float, ...]:
    """When the leader is abreast of each waypoint: 0 for the first, the middle of the turn
    for a corner (half its arc R |Delta| before the turn's end at speed), the end for the
    last. Pure geometry, as WaypointPath's own plan: legs straight at speed, turns R |Delta|
    long."""
    wps, u, r = path.waypoints, path.speed, path.radius
    out = [0.0]
    t = 0.0
    for k in range(1, len(wps) - 1):
        (ax, ay), (bx, by), (cx, cy) = wps[k - 1], wps[k], wps[k + 1]
        d1, d2 = (bx - ax, by - ay), (cx - bx, cy - by)
        delta = abs(math.atan2(d1[0] * d2[1] - d1[1] * d2[0], d1[0] * d2[0] + d1[1] * d2[1]))
        tangent = r * math.tan(0.5 * delta) if delta > 0.0 else 0.0
        t += (math.hypot(*d1) - tangent) / u + (r * delta / (2 * u) if delta > 0.0 else 0.0)
        out.append(t)
        t += (r * delta / (2 * u) if delta > 0.0 else 0.0) - tangent / u
    out.append(path.end_time)
    return tuple(out)


class RouteError(ValueError):
    """A re-route that cannot be built (the point is inside the turning circle, too close)."""


def reroute(course: Course, tau0: float, speed: float, radius: float, shortest: float,
            points: tuple[Vec2, ...], tail_radius: float | None) -> Rerouted:
    """From the course at tau0, turn on a circle of `radius` towards points[0] and go on
    through `points` (a WaypointPath at `speed` with `tail_radius`, None: the largest that
    fits); the transition lasts at least `shortest` (course) seconds."""
    d = course.at(tau0)
    p, u = d.p, _unit(d.v)
    goal = points[0]
    side = 1.0 if _cross(u, (goal[0] - p[0], goal[1] - p[1])) >= 0.0 else -1.0
    normal = (-u[1] * side, u[0] * side)  # towards the centre
    centre = (p[0] + radius * normal[0], p[1] + radius * normal[1])
    q = (goal[0] - centre[0], goal[1] - centre[1])
    dist = math.hypot(*q)
    if dist <= radius * (1.0 + 1e-9):
        raise RouteError(f"{_pt(goal)} is inside the leader's turning circle of radius "
                         f"{radius:.3g} m around {_pt(centre)}: put it farther away")
    a0 = math.atan2(p[1] - centre[1], p[0] - centre[0])
    a1 = math.atan2(q[1], q[0]) - side * math.acos(radius / dist)
    swept = (side * (a1 - a0)) % (2.0 * math.pi)
    if swept > 2.0 * math.pi - 1e-9:
        swept = 0.0
    arcs = math.ceil(swept / _QUARTER - 1e-9)
    w = side * speed / radius
    knots = [tau0]
    conditions = [list(d[:5])]
    for n in range(1, arcs):
        knots.append(tau0 + n * _QUARTER * radius / speed)
        conditions.append(_on_circle(centre, radius, a0 + side * n * _QUARTER, w))
    end_angle = a0 + side * swept
    leave = (centre[0] + radius * math.cos(end_angle), centre[1] + radius * math.sin(end_angle))
    heading = (-math.sin(end_angle) * side, math.cos(end_angle) * side)
    t_arc = swept * radius / speed
    extra = max(0.0, shortest - t_arc)
    start = (leave[0] + speed * extra * heading[0], leave[1] + speed * extra * heading[1])
    ahead = (goal[0] - start[0]) * heading[0] + (goal[1] - start[1]) * heading[1]
    if ahead <= 1e-6 * max(1.0, radius):
        raise RouteError(f"{_pt(goal)} is too close: the turn towards it ends "
                         f"{math.hypot(goal[0] - p[0], goal[1] - p[1]):.3g} m from here, "
                         "past it; put it farther away")
    knots.append(tau0 + t_arc + extra)
    zero = (0.0, 0.0)
    conditions.append([start, (speed * heading[0], speed * heading[1]), zero, zero, zero])
    tail = WaypointPath((start, *points), speed, tail_radius)
    return Rerouted(tuple(knots), derivative_polynomials(tuple(knots), conditions).coefficients,
                    tail)


def straighten(course: Course, tau0: float, speed: float, duration: float,
               integrated: bool = False) -> Rerouted:
    """From the course at tau0, unwind its turn over `duration` (course s) onto a straight
    line: curvature kappa falling to 0 turns it by kappa U T / 2, and the chord of such a turn
    points about kappa U T / 3 off the start, U T long (a clothoid's, to first order).

    integrated: the transition ends where the unwinding actually ends: the curve of length
    L = U T whose curvature falls as kappa (1 - S(s / L)), S the quintic smoothstep (its
    slope and second derivative are zero at both ends, as the C4 conditions there require
    of the curvature), so its heading is kappa L I(s / L), I(x) = x - 5/2 x^4 + 3 x^5 - x^6
    (I(1) = 1/2, the same final heading), and its chord L times the mean of (cos, sin) of it
    (Simpson's rule, _UNWIND_INTERVALS). The first-order chord is off by O(turn^2): on the
    paper's circle (a turn of 1.25 rad over 2 s) the polynomial then runs 16 % fast midway
    and its curvature rises again, where through the integrated end its speed stays within
    0.2 % of U and its curvature falls monotonically. Without it, the transition plans have
    always had (plan._stop's first try)."""
    d = course.at(tau0)
    p, u = d.p, _unit(d.v)
    ds = math.hypot(*d.v)
    kappa = _cross(d.v, d.a) / ds**3
    turn = kappa * speed * duration
    heading = _rotate(u, 0.5 * turn)
    length = speed * duration
    if integrated:
        cx, cy = _unwound_chord(turn)
        start = (p[0] + length * (u[0] * cx - u[1] * cy), p[1] + length * (u[1] * cx + u[0] * cy))
    else:
        chord = _rotate(u, turn / 3.0)
        start = (p[0] + length * chord[0], p[1] + length * chord[1])
    zero = (0.0, 0.0)
    knots = (tau0, tau0 + duration)
    conditions = [list(d[:5]),
                  [start, (speed * heading[0], speed * heading[1]), zero, zero, zero]]
    tail = WaypointPath((start, (start[0] + length * heading[0],
                                 start[1] + length * heading[1])), speed)
    return Rerouted(knots, derivative_polynomials(knots, conditions).coefficients, tail)


_UNWIND_INTERVALS = 512
"""Simpson's rule's intervals for the unwound chord: its integrand is entire, the error falls
as the fourth power of the interval (below 1e-10 of the chord for turns up to 2 pi; the
transition matches whatever end it is given, so this is how closely it follows the unwinding,
never a jump)."""


def _unwound_chord(turn: float) -> Vec2:
    """The mean of (cos, sin) of the heading turn I(x) (x in [0, 1], I of straighten): the
    unwound curve's chord over its length, in the frame of its initial direction."""
    n = _UNWIND_INTERVALS
    cx = cy = 0.0
    for k in range(n + 1):
        x = k / n
        x4 = x * x * x * x
        angle = turn * (x - 2.5 * x4 + 3.0 * x4 * x - x4 * x * x)
        w = 1.0 if k in (0, n) else (4.0 if k % 2 else 2.0)
        cx += w * math.cos(angle)
        cy += w * math.sin(angle)
    return cx / (3.0 * n), cy / (3.0 * n)


def _on_circle(centre: Vec2, radius: float, angle: float, w: float) -> list[Vec2]:
    """Position and derivatives 1..4 of uniform motion at angular rate w on a circle: the
    n-th derivative is R w^n along the angle + n pi/2."""
    out = [(centre[0] + radius * math.cos(angle), centre[1] + radius * math.sin(angle))]
    for n in range(1, 5):
        m = radius * w**n
        out.append((m * math.cos(angle + n * _QUARTER), m * math.sin(angle + n * _QUARTER)))
    return out


def _unit(v: Vec2) -> Vec2:
    n = math.hypot(*v)
    return (v[0] / n, v[1] / n)


def _cross(a: Vec2, b: Vec2) -> float:
    return a[0] * b[1] - a[1] * b[0]


def _rotate(u: Vec2, angle: float) -> Vec2:
    c, s = math.cos(angle), math.sin(angle)
    return (c * u[0] - s * u[1], s * u[0] + c * u[1])


def _pt(p: Vec2) -> str:
    return f"({p[0]:g}, {p[1]:g})"
