"""Feasible leader reference (eqs. 2, 3).

A path gives the leader's position [x0(t), y0(t)] and its time derivatives; the heading follows
by integrating the sway constraint of eq. 1 (eq. 2 with eq. 3 substituted), solved for theta0':

    theta0' = [sin(th) x0'' - cos(th) y0'' - (d22/m22) vy0] / [(m11/m22 - 1) vx0]

The heading's second and third derivatives are that expression differentiated analytically, so
the leader publishes exact q0, q0', q0'' and q0'''.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from flotilla.common.kernel import kernel
from flotilla.common.plant.model import Vec3, VesselParams, VesselState

Vec2 = tuple[float, float]
Vec4 = tuple[float, float, float, float]
MIN_FORWARD_SPEED = 1e-3
REST_SPEED = 10 * MIN_FORWARD_SPEED
"""m/s: below it, a path that comes to rest (one whose `rests` is True, common.mission) holds
the leader's heading (theta0' = theta0'' = theta0''' = 0). Eq. 2 is 0/0 at rest; on the straight
approach such a path makes, its limit is theta0' = 0 (common/mission/warp.py derives it)."""


class ReferenceError(ValueError):
    """A reference the leader cannot follow (it stops or reverses, so eq. 2 is singular)."""


class PathDerivatives(NamedTuple):
    """Position and its first four time derivatives, each [x, y]."""

    p: Vec2
    v: Vec2
    a: Vec2
    j: Vec2
    s: Vec2


@dataclass(frozen=True, slots=True)
class CirclePath:
    """x = cx + r sin(w t), y = cy - r cos(w t): starts at (cx, cy - r) heading along +x."""

    center: Vec2
    radius: float
    rate: float

    def at(self, t: float) -> PathDerivatives:
        r, w = self.radius, self.rate
        sn, c = math.sin(w * t), math.cos(w * t)
        rw, rw2, rw3, rw4 = r * w, r * w * w, r * w**3, r * w**4
        return PathDerivatives(
            (self.center[0] + r * sn, self.center[1] - r * c),
            (rw * c, rw * sn),
            (-rw2 * sn, rw2 * c),
            (-rw3 * c, -rw3 * sn),
            (rw4 * sn, -rw4 * c),
        )

    def velocity_acceleration(self, t: float) -> Vec4:
        """[x', y', x'', y''] alone: what eq. 2 needs, several times a step."""
        r, w = self.radius, self.rate
        sn, c = math.sin(w * t), math.cos(w * t)
        rw, rw2 = r * w, r * w * w
        return (rw * c, rw * sn, -rw2 * sn, rw2 * c)


@dataclass(frozen=True, slots=True)
class LinePath:
    """A straight line at constant speed: the singular case omega = 0 of the surge law."""

    start: Vec2
    heading: float
    speed: float

    def at(self, t: float) -> PathDerivatives:
        ux, uy = math.cos(self.heading), math.sin(self.heading)
        d = self.speed * t
        zero = (0.0, 0.0)
        return PathDerivatives(
            (self.start[0] + d * ux, self.start[1] + d * uy),
            (self.speed * ux, self.speed * uy),
            zero,
            zero,
            zero,
        )

    def velocity_acceleration(self, t: float) -> Vec4:
        """[x', y', x'', y''] alone: what eq. 2 needs, several times a step."""
        return (self.speed * math.cos(self.heading), self.speed * math.sin(self.heading), 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class LemniscatePath:
    """Lemniscate of Gerono: x = cx + a sin(w t), y = cy + (b/2) sin(2 w t)."""

    center: Vec2
    half_width: float
    half_height: float
    rate: float

    def at(self, t: float) -> PathDerivatives:
        a, b, w = self.half_width, self.half_height, self.rate
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        return PathDerivatives(
            (self.center[0] + a * s1, self.center[1] + 0.5 * b * s2),
            (a * w * c1, b * w * c2),
            (-a * w**2 * s1, -2 * b * w**2 * s2),
            (-a * w**3 * c1, -4 * b * w**3 * c2),
            (a * w**4 * s1, 8 * b * w**4 * s2),
        )

    def velocity_acceleration(self, t: float) -> Vec4:
        """[x', y', x'', y''] alone: what eq. 2 needs, several times a step."""
        a, b, w = self.half_width, self.half_height, self.rate
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        return (a * w * c1, b * w * c2, -a * w**2 * s1, -2 * b * w**2 * s2)


class WaypointError(ValueError):
    """A waypoint mission that cannot be built; `field` is the [leader] key at fault."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"{field}: {problem}")
        self.field = field
        self.problem = problem


_ANGLE_EPS = 1e-9  # rad: a heading change below this is no corner (collinear waypoints)
_FIT_RTOL = 1e-9  # relative slack in "a fillet fits its leg" and "a leg is used up"


@dataclass(frozen=True, slots=True)
class WaypointPath:
    """Straight legs between waypoints, filleted turns of radius R, travelled at `speed`.

    Geometry. At each interior waypoint the heading changes by Delta; its turn replaces the
    corner by a fillet whose tangent points lie R tan(|Delta|/2) before and after it, and takes
    its arc length R |Delta| over the speed. The legs between turns are straight at exactly
    `speed`. Two turns with no leg left between them (a lawnmower's U-turn with R = half the
    leg spacing) are one turn segment. The default R is the largest that fits: each corner's
    tangent length at most half of an adjacent interior leg, the whole of a first or last leg,
    so that neighbouring turns never overlap.

    Time. t = 0 at waypoint 0 moving at `speed` toward waypoint 1. Breakpoints sit at the ends
    of every leg and turn, each with its position, velocity (speed along the leg there) and
    zero acceleration, jerk and snap; `scipy.interpolate.BPoly.from_derivatives` joins them by
    one polynomial of degree 9 per segment (5 + 5 conditions). Why this shape:
    - the followers need the leader's q0, q0', q0'', q0''' and heading_rates needs the path's
      four time derivatives: every breakpoint matching derivatives 0..4 on both sides makes the
      path C4, so the snap (and with it the leader's published theta0''') is continuous, and
      nothing jumps where a turn begins or ends;
    - a leg's conditions (two points on a line, velocity along it, nothing else) are met by the
      straight line at constant speed, which is the unique degree-9 polynomial meeting them: the
      legs are exactly straight, with zero acceleration (not rounding noise) on them;
    - a turn's shape follows from its end conditions alone. It starts and ends with zero
      curvature, so it turns harder in its middle than the fillet: its peak curvature is about
      1.4/R (a 90 degree corner) to 1.8/R (a merged U-turn), up to 2.2/R for a slight kink,
      and its speed rises up to 1.2 (90 degrees) to 1.6 times (U-turn) `speed` in the middle
      (towards 180 degrees it also dips, by up to about 3 %, at the turn's shoulders).
      Feasibility (`turn_demand`) is judged on that actual path, not on the nominal 1/R.
    Before t = 0 and after the last waypoint the path goes on straight along the first and
    last leg, evaluated analytically rather than by extrapolating a polynomial.

    Evaluation. Building the polynomials imports scipy (0.75 s), so it is put off until the
    path is first evaluated (after t = 0): a follower process, which parses the scenario but
    never evaluates the reference, starts without it. A BPoly's scalar call costs some 4.5 us
    per derivative (23 us for the five of `at`); `at` and `velocity_acceleration` instead find
    the segment with bisect and run Horner's rule on the turn segment's power-basis
    coefficients (converted once from the Bernstein basis, derivatives included), and evaluate
    a leg as its line: 2.7 and 1.1 us on a turn, 0.6 and 0.2 us on a leg
    (benchmarks/bench_reference.py).
    """

    waypoints: tuple[Vec2, ...]
    speed: float
    turn_radius: float | None = None
    radius: float = field(init=False)
    """The turn radius used: turn_radius, or the largest that fits (inf with no corner)."""
    knots: tuple[float, ...] = field(init=False, repr=False)
    """Breakpoint times, from 0 to the last waypoint."""
    kinds: tuple[str, ...] = field(init=False, repr=False)
    """Per segment between knots, "leg" or "turn"."""
    _points: tuple[Vec2, ...] = field(init=False, repr=False, compare=False)
    _dirs: tuple[Vec2, ...] = field(init=False, repr=False, compare=False)
    _cache: list[DerivativePolynomials] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        wps = tuple((float(x), float(y)) for x, y in self.waypoints)
        radius, knots, points, dirs, kinds = _plan_waypoints(wps, self.speed, self.turn_radius)
        for name, value in (
            ("waypoints", wps), ("radius", radius), ("knots", knots), ("kinds", kinds),
            ("_points", points), ("_dirs", dirs), ("_cache", []),
        ):
            object.__setattr__(self, name, value)

    def __reduce__(self) -> tuple[type[WaypointPath], tuple[object, ...]]:
        """Pickled as its definition: rebuilt (and its polynomials put off) where unpickled."""
        return (WaypointPath, (self.waypoints, self.speed, self.turn_radius))

    @property
    def end_time(self) -> float:
        """When the leader passes the last waypoint."""
        return self.knots[-1]

    def turn_spans(self) -> tuple[tuple[float, float], ...]:
        """[t0, t1] of every turn segment."""
        k = self.knots
        return tuple((k[i], k[i + 1]) for i, kind in enumerate(self.kinds) if kind == "turn")

    def bpolys(self) -> tuple[Any, ...]:
        """The scipy BPoly of the position and its derivative BPolys, orders 0..4 ([x, y])."""
        return self._polynomials().bpolys

    def at(self, t: float) -> PathDerivatives:
        k = self.knots
        if t <= 0.0 or t >= k[-1]:
            return self._straight(t)
        i = bisect_right(k, t) - 1
        if self.kinds[i] == "leg":
            (px, py), (ux, uy) = self._points[i], self._dirs[i]
            d = self.speed * (t - k[i])
            u = self.speed
            zero = (0.0, 0.0)
            return PathDerivatives((px + d * ux, py + d * uy), (u * ux, u * uy), zero, zero, zero)
        p, v, a, j, s = self._polynomials().coefficients[i]
        tau = t - k[i]
        return PathDerivatives(
            horner(p, tau), horner(v, tau), horner(a, tau), horner(j, tau), horner(s, tau)
        )

    def velocity_acceleration(self, t: float) -> Vec4:
        """[x', y', x'', y''] alone: what eq. 2 needs, several times a step."""
        k = self.knots
        if t <= 0.0 or t >= k[-1]:
            u, (ux, uy) = self.speed, self._dirs[-1 if t > 0.0 else 0]
            return (u * ux, u * uy, 0.0, 0.0)
        i = bisect_right(k, t) - 1
        if self.kinds[i] == "leg":
            u, (ux, uy) = self.speed, self._dirs[i]
            return (u * ux, u * uy, 0.0, 0.0)
        c = self._polynomials().coefficients[i]
        tau = t - k[i]
        vx, vy = horner(c[1], tau)
        ax, ay = horner(c[2], tau)
        return (vx, vy, ax, ay)

    def _straight(self, t: float) -> PathDerivatives:
        """Before t = 0 along the first leg, after the last waypoint along the last."""
        if t > 0.0:
            t0, (px, py), (ux, uy) = self.knots[-1], self._points[-1], self._dirs[-1]
        else:
            t0, (px, py), (ux, uy) = 0.0, self._points[0], self._dirs[0]
        d, u = self.speed * (t - t0), self.speed
        zero = (0.0, 0.0)
        return PathDerivatives((px + d * ux, py + d * uy), (u * ux, u * uy), zero, zero, zero)

    def _polynomials(self) -> DerivativePolynomials:
        if not self._cache:
            self._cache.append(_build_polynomials(self.knots, self._points, self._dirs,
                                                  self.speed))
        return self._cache[0]


class DerivativePolynomials(NamedTuple):
    bpolys: tuple[Any, ...]
    """BPoly of the position and of its derivatives 1..4."""
    coefficients: tuple[tuple[tuple[Vec2, ...], ...], ...]
    """Per segment, per derivative order 0..4, the power-basis coefficients in t - knot as
    [x, y] pairs, highest degree first (for Horner's rule)."""


def horner(c: tuple[Vec2, ...], tau: float) -> Vec2:
    """[x, y] of a polynomial in tau, both axes in one loop (a third faster than two)."""
    rx = ry = 0.0
    for kx, ky in c:
        rx = rx * tau + kx
        ry = ry * tau + ky
    return (rx, ry)


def _build_polynomials(
    knots: tuple[float, ...], points: tuple[Vec2, ...], dirs: tuple[Vec2, ...], speed: float
) -> DerivativePolynomials:
    zero = (0.0, 0.0)
    yi = [
        [p, (speed * u[0], speed * u[1]), zero, zero, zero]
        for p, u in zip(points, dirs, strict=True)
    ]
    return derivative_polynomials(knots, yi)


def derivative_polynomials(
    knots: tuple[float, ...], conditions: list[list[Vec2]]
) -> DerivativePolynomials:
    """The C4 piecewise polynomial through `knots` matching, at each, the [x, y] position and
    derivatives 1..4 in `conditions` (degree 9 per segment: 5 + 5 conditions), as BPolys and
    as power-basis coefficients for horner()."""
    from scipy.interpolate import BPoly, PPoly

    position = BPoly.from_derivatives(list(knots), conditions)
    bpolys = (position, *(position.derivative(n) for n in range(1, 5)))
    # c[power, segment, axis], highest power first, in t - knots[segment]
    power = [PPoly.from_bernstein_basis(b).c for b in bpolys]
    coefficients = tuple(
        tuple(tuple((kx, ky) for kx, ky in c[:, i, :].tolist()) for c in power)
        for i in range(len(knots) - 1)
    )
    return DerivativePolynomials(bpolys, coefficients)


def _plan_waypoints(
    wps: tuple[Vec2, ...], speed: float, turn_radius: float | None
) -> tuple[
    float, tuple[float, ...], tuple[Vec2, ...], tuple[Vec2, ...], tuple[str, ...]
]:
    """The turn radius and the breakpoints (time, position, unit direction) and segment kinds.

    Pure geometry, no scipy: every process that parses a scenario validates it."""
    n = len(wps)
    if n < 2:
        raise WaypointError("waypoints", f"a path needs at least two waypoints, got {n}")
    for i, (x, y) in enumerate(wps):
        if not (math.isfinite(x) and math.isfinite(y)):
            raise WaypointError("waypoints", f"waypoint {i} ({x}, {y}) is not finite")
    if not (math.isfinite(speed) and speed > 0.0):
        raise WaypointError("speed", f"must be a positive finite speed, got {speed}")
    scale = max(max(abs(x), abs(y)) for x, y in wps)
    lengths: list[float] = []
    dirs: list[Vec2] = []
    for i in range(n - 1):
        dx, dy = wps[i + 1][0] - wps[i][0], wps[i + 1][1] - wps[i][1]
        ell = math.hypot(dx, dy)
        if ell <= 1e-9 * max(1.0, scale):
            raise WaypointError(
                "waypoints",
                f"waypoints {i} and {i + 1} are the same point {_pt(wps[i])}: a leg needs a "
                "length",
            )
        lengths.append(ell)
        dirs.append((dx / ell, dy / ell))
    # signed heading change at every interior waypoint k = 1 .. n-2 (index k - 1 here)
    deltas: list[float] = []
    for k in range(1, n - 1):
        (ax, ay), (bx, by) = dirs[k - 1], dirs[k]
        delta = math.atan2(ax * by - ay * bx, ax * bx + ay * by)
        if math.pi - abs(delta) <= _ANGLE_EPS:
            raise WaypointError(
                "waypoints",
                f"at waypoint {k} {_pt(wps[k])} the path turns straight back (a U-turn of "
                "180 degrees): there is nowhere to turn; add a waypoint beside the leg to turn "
                "through",
            )
        deltas.append(0.0 if abs(delta) < _ANGLE_EPS else delta)

    def allowance(leg: int) -> tuple[float, str]:
        """How much of a leg one corner's turn may use: all of a first or last leg, half of an
        interior one (whose other end turns too)."""
        if leg == 0 or leg == n - 2:
            return lengths[leg], "all"
        return 0.5 * lengths[leg], "half"

    largest = math.inf  # the largest radius that fits, and where it binds
    for k in range(1, n - 1):
        half_tan = math.tan(0.5 * abs(deltas[k - 1]))
        if half_tan == 0.0:
            continue
        for leg in (k - 1, k):
            largest = min(largest, allowance(leg)[0] / half_tan)
    radius = largest if turn_radius is None else float(turn_radius)
    if turn_radius is not None and not (math.isfinite(radius) and radius > 0.0):
        raise WaypointError("turn_radius", f"must be a positive finite radius, got {radius}")
    tangents = [0.0] * n
    for k in range(1, n - 1):
        if deltas[k - 1] == 0.0:
            continue
        tangents[k] = radius * math.tan(0.5 * abs(deltas[k - 1]))
        for leg in (k - 1, k):
            allow, share = allowance(leg)
            if tangents[k] > allow * (1.0 + _FIT_RTOL):
                raise WaypointError(
                    "turn_radius",
                    f"{radius:g} m does not fit at waypoint {k} {_pt(wps[k])}: its turn begins "
                    f"and ends {tangents[k]:.3g} m from the corner, more than {allow:.3g} m "
                    f"({share} of leg {leg}, waypoint {leg} to {leg + 1}, {lengths[leg]:.3g} m "
                    f"long); the largest radius that fits is {largest:.3g} m",
                )
    times = [0.0]
    points = [wps[0]]
    tdirs = [dirs[0]]
    kinds: list[str] = []
    t = 0.0
    after_turn = False  # the last breakpoint ends a turn
    for leg in range(n - 1):
        straight = lengths[leg] - tangents[leg] - tangents[leg + 1]
        (ux, uy) = dirs[leg]
        used_up = straight <= _FIT_RTOL * lengths[leg]
        if not used_up:
            t += straight / speed
            end = wps[leg + 1]
            tn = tangents[leg + 1]
            times.append(t)
            points.append((end[0] - tn * ux, end[1] - tn * uy))
            tdirs.append(dirs[leg])
            kinds.append("leg")
            after_turn = False
        k = leg + 1
        if k > n - 2 or deltas[k - 1] == 0.0:
            continue
        if used_up and after_turn:  # no leg since the last turn: one turn segment
            times.pop()
            points.pop()
            tdirs.pop()
            kinds.pop()
        t += radius * abs(deltas[k - 1]) / speed
        (vx, vy), corner = dirs[k], wps[k]
        times.append(t)
        points.append((corner[0] + tangents[k] * vx, corner[1] + tangents[k] * vy))
        tdirs.append(dirs[k])
        kinds.append("turn")
        after_turn = True
    if points[-1] != wps[-1]:
        points[-1] = wps[-1]  # the last breakpoint is the last waypoint (to the rounding)
    return radius, tuple(times), tuple(points), tuple(tdirs), tuple(kinds)


def _pt(p: Vec2) -> str:
    return f"({p[0]:g}, {p[1]:g})"


Path = CirclePath | LinePath | LemniscatePath | WaypointPath


class PathLike(Protocol):
    """What the leader's reference evaluates: a scenario's Path, or a mission re-planned by
    commands (common.mission.Mission, which also says `rests`: it may come to rest)."""

    def at(self, t: float) -> PathDerivatives: ...

    def velocity_acceleration(self, t: float) -> Vec4: ...


REFERENCE_ACTUATOR_SHARE = 0.5
"""The share of the actuator limits tau1_max, tau2_max that a reference's steady turn may take;
the rest is left to the controller, to correct errors with."""


class SteadyTurn(NamedTuple):
    """A vessel in a steady turn (eq. 1 at rest in its body velocity): rates and inputs."""

    omega: float
    vy: float
    tau1: float
    tau2: float


def steady_turn(params: VesselParams, speed: float, curvature: float) -> SteadyTurn:
    """The steady turn at forward speed vx = speed on a path of the given curvature.

    omega = U kappa; the sway equation at rest gives vy = -(m11/d22) vx omega; surge and yaw
    at rest give the inputs that hold it:
        tau1 = (d11/m11) vx - (m22/m11) vy omega,  tau2 = (d33/m33) omega - ((m11-m22)/m33) vx vy
    (vx ~ U: the drift angle vy/vx is small at the speeds and curvatures that are feasible).
    """
    m11, m22, m33, d11, d22, d33 = params
    w = speed * curvature
    vx = speed
    vy = -(m11 / d22) * vx * w
    tau1 = (d11 / m11) * vx - (m22 / m11) * vy * w
    tau2 = (d33 / m33) * w - ((m11 - m22) / m33) * vx * vy
    return SteadyTurn(w, vy, tau1, tau2)


class TurnDemand(NamedTuple):
    """What a waypoint path asks of the vessel at its tightest, against a share of the limits.

    curvature: the path's peak curvature (1/m), sampled along every turn; speed: the path's
    speed there. tau1, tau2: the largest |tau1|, |tau2| of the steady turn anywhere along the
    path (at each sample's own curvature and speed; tau1 at least the straight legs' surge).
    straight_tau1: tau1 on a straight leg, which no radius changes.
    smallest_radius: the radius at which the largest demand just meets the limits, the turns
    scaled with it (a turn's shape scales with R at a fixed speed, so curvature goes as 1/R);
    rough where a smaller radius splits a merged turn. 0 where nothing binds, inf where the
    speed alone is too much.
    """

    curvature: float
    speed: float
    tau1: float
    tau2: float
    tau1_limit: float
    tau2_limit: float
    straight_tau1: float
    smallest_radius: float

    @property
    def feasible(self) -> bool:
        return self.tau1 <= self.tau1_limit and self.tau2 <= self.tau2_limit


def turn_demand(
    params: VesselParams,
    path: WaypointPath,
    tau1_max: float,
    tau2_max: float,
    share: float = REFERENCE_ACTUATOR_SHARE,
    samples_per_turn: int = 512,
) -> TurnDemand:
    """The steady-turn demand of a waypoint path, sampled densely along its turns."""
    import numpy as np

    limit1, limit2 = share * tau1_max, share * tau2_max
    straight = steady_turn(params, path.speed, 0.0).tau1
    peak_k, peak_u, tau1, tau2 = 0.0, path.speed, straight, 0.0
    scale = math.inf  # by how much the curvature could grow everywhere and still fit
    if straight > limit1:
        scale = 0.0
    spans = path.turn_spans()
    bpolys = path.bpolys() if spans else ()
    for t0, t1 in spans:
        t = np.linspace(t0, t1, samples_per_turn)
        v, a = bpolys[1](t), bpolys[2](t)
        u = np.hypot(v[:, 0], v[:, 1])
        kappa = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / u**3
        for uk, kk in zip(u.tolist(), kappa.tolist(), strict=True):
            turn = steady_turn(params, uk, kk)
            if kk > peak_k:
                peak_k, peak_u = kk, uk
            tau1, tau2 = max(tau1, abs(turn.tau1)), max(tau2, abs(turn.tau2))
            if kk == 0.0:
                continue
            # at curvature s kk: tau1 = tau1(0) + (tau1(kk) - tau1(0)) s^2, tau2 = tau2(kk) s
            rest = steady_turn(params, uk, 0.0).tau1
            room = limit1 - rest
            grow = abs(turn.tau1) - rest
            if room <= 0.0:
                scale = 0.0
            elif grow > 0.0:
                scale = min(scale, math.sqrt(room / grow))
            if turn.tau2 != 0.0:
                scale = min(scale, limit2 / abs(turn.tau2))
    smallest = path.radius / scale if scale > 0.0 else math.inf
    if not math.isfinite(path.radius):
        smallest = 0.0 if scale > 0.0 else math.inf
    return TurnDemand(peak_k, peak_u, tau1, tau2, limit1, limit2, straight, smallest)


class HeadingRates(NamedTuple):
    """theta0', theta0'', theta0''' and the body velocity [vx0, vy0] at one instant."""

    w: float
    dw: float
    ddw: float
    vx: float
    vy: float


def heading_rates(params: VesselParams, theta: float, d: PathDerivatives) -> HeadingRates:
    """theta0' from eq. 2-3 and its two time derivatives; ReferenceError where the path makes
    the vessel stop or reverse (vx0 below MIN_FORWARD_SPEED), where eq. 2 is singular."""
    rates = sway_heading_rates(params, theta, d)
    if rates.vx < MIN_FORWARD_SPEED:
        raise ReferenceError(
            f"the leader's forward speed vx0 = {rates.vx:.3g} m/s is not positive: "
            "eq. 2 is singular"
        )
    return rates


@kernel
def sway_heading_rates(params: VesselParams, theta: float, d: PathDerivatives) -> HeadingRates:
    """theta0' from eq. 2-3 and its two time derivatives, differentiated analytically, for a
    path the vessel makes way along (vx0 > 0: the caller's to check)."""
    ka = params.m11 / params.m22 - 1.0
    kb = params.d22 / params.m22
    c, s = math.cos(theta), math.sin(theta)
    _, (xd, yd), (xa, ya), (xj, yj), (xs, ys) = d
    vx = c * xd + s * yd
    vy = -s * xd + c * yd
    # Projections of the path's acceleration and jerk on the body axes.
    big_a = c * xa + s * ya
    big_b = -s * xa + c * ya
    aj = c * xj + s * yj
    bj = -s * xj + c * yj
    bs = -s * xs + c * ys
    num = -big_b - kb * vy
    den = ka * vx
    w = num / den
    dvx = w * vy + big_a
    dvy = -w * vx + big_b
    d_a = w * big_b + aj
    d_b = -w * big_a + bj
    d_num = -d_b - kb * dvy
    d_den = ka * dvx
    dw = (d_num - w * d_den) / den
    ddvx = dw * vy + w * dvy + d_a
    ddvy = -dw * vx - w * dvx + d_b
    d_bj = -w * aj + bs
    dd_b = -dw * big_a - w * d_a + d_bj
    dd_num = -dd_b - kb * ddvy
    dd_den = ka * ddvx
    ddw = (dd_num - dw * d_den - w * dd_den - dw * d_den) / den
    return HeadingRates(w, dw, ddw, vx, vy)


class LeaderSample(NamedTuple):
    """The leader's state at one step: q0 and its first three derivatives, inertial frame."""

    t: float
    state: VesselState
    q: Vec3
    qd: Vec3
    qdd: Vec3
    qddd: Vec3


def leader_sample(params: VesselParams, path: PathLike, theta: float, t: float) -> LeaderSample:
    d = path.at(t)
    if _resting(path, d.v):
        w = dw = ddw = 0.0
        vx, vy = _body(theta, d.v)
    else:
        w, dw, ddw, vx, vy = heading_rates(params, theta, d)
    (x, y), (xd, yd), (xa, ya), (xj, yj), _ = d
    return LeaderSample(
        t,
        VesselState(x, y, theta, vx, vy, w),
        (x, y, theta),
        (xd, yd, w),
        (xa, ya, dw),
        (xj, yj, ddw),
    )


def heading_rate(params: VesselParams, theta: float, v: Vec2, a: Vec2) -> float:
    """theta0' of eq. 2-3 alone: the right-hand side integrated for the heading."""
    return _heading_rate(_constants(params), theta, (v[0], v[1], a[0], a[1]))


def _constants(params: VesselParams) -> Vec2:
    """m11/m22 - 1 and d22/m22, the model's part of eq. 2-3."""
    return params.m11 / params.m22 - 1.0, params.d22 / params.m22


def _resting(path: PathLike, v: Vec2) -> bool:
    """Whether the heading is held at this velocity: a path that rests, below REST_SPEED."""
    return bool(getattr(path, "rests", False)) and v[0] * v[0] + v[1] * v[1] < REST_SPEED**2


def _body(theta: float, v: Vec2) -> Vec2:
    """[vx, vy]: an inertial velocity in the body frame at heading theta."""
    c, s = math.cos(theta), math.sin(theta)
    return c * v[0] + s * v[1], -s * v[0] + c * v[1]


def _resting_rate(k: Vec2, theta: float, va: Vec4) -> float:
    """theta0' of a path that may rest: held (0) below REST_SPEED, else eq. 2-3."""
    if va[0] * va[0] + va[1] * va[1] < REST_SPEED**2:
        return 0.0
    return _heading_rate(k, theta, va)


def _heading_rate(k: Vec2, theta: float, va: Vec4) -> float:
    xd, yd, xa, ya = va
    c, s = math.cos(theta), math.sin(theta)
    vx = c * xd + s * yd
    vy = -s * xd + c * yd
    if vx < MIN_FORWARD_SPEED:
        raise ReferenceError(
            f"the leader's forward speed vx0 = {vx:.3g} m/s is not positive: eq. 2 is singular"
        )
    num = s * xa - c * ya - k[1] * vy
    return num / (k[0] * vx)


def advance_heading(
    params: VesselParams, path: PathLike, theta: float, t: float, dt: float, substeps: int = 2
) -> float:
    """Integrate eq. 2 for theta0 from t to t + dt with RK4 substeps."""
    k = _constants(params)
    rate = _resting_rate if getattr(path, "rests", False) else _heading_rate
    h = dt / substeps
    d0 = path.velocity_acceleration(t)
    for n in range(substeps):
        tn = t + n * h
        dm = path.velocity_acceleration(tn + 0.5 * h)
        d1 = path.velocity_acceleration(tn + h)
        k1 = rate(k, theta, d0)
        k2 = rate(k, theta + 0.5 * h * k1, dm)
        k3 = rate(k, theta + 0.5 * h * k2, dm)
        k4 = rate(k, theta + h * k3, d1)
        theta += h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        d0 = d1
    return theta


def initial_heading(path: PathLike) -> float:
    """The heading along the path's initial velocity (the default theta0(0))."""
    v = path.at(0.0).v
    return math.atan2(v[1], v[0])
