"""Feasible leader reference (eqs. 2, 3).

A path gives the leader's position [x0(t), y0(t)] and its time derivatives; the heading follows
by integrating the sway constraint of eq. 1 (eq. 2 with eq. 3 substituted), solved for theta0':

    theta0' = [sin(th) x0'' - cos(th) y0'' - (d22/m22) vy0] / [(m11/m22 - 1) vx0]

The heading's second and third derivatives are that expression differentiated analytically, so
the leader publishes exact q0, q0', q0'' and q0'''.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from common.model import Vec3, VesselParams, VesselState

Vec2 = tuple[float, float]
Vec4 = tuple[float, float, float, float]
MIN_FORWARD_SPEED = 1e-3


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


Path = CirclePath | LinePath | LemniscatePath


class HeadingRates(NamedTuple):
    """theta0', theta0'', theta0''' and the body velocity [vx0, vy0] at one instant."""

    w: float
    dw: float
    ddw: float
    vx: float
    vy: float


def heading_rates(params: VesselParams, theta: float, d: PathDerivatives) -> HeadingRates:
    """theta0' from eq. 2-3 and its two time derivatives, differentiated analytically."""
    ka = params.m11 / params.m22 - 1.0
    kb = params.d22 / params.m22
    c, s = math.cos(theta), math.sin(theta)
    _, (xd, yd), (xa, ya), (xj, yj), (xs, ys) = d
    vx = c * xd + s * yd
    vy = -s * xd + c * yd
    if vx < MIN_FORWARD_SPEED:
        raise ReferenceError(
            f"the leader's forward speed vx0 = {vx:.3g} m/s is not positive: eq. 2 is singular"
        )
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


def leader_sample(params: VesselParams, path: Path, theta: float, t: float) -> LeaderSample:
    d = path.at(t)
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
    params: VesselParams, path: Path, theta: float, t: float, dt: float, substeps: int = 2
) -> float:
    """Integrate eq. 2 for theta0 from t to t + dt with RK4 substeps."""
    k = _constants(params)
    h = dt / substeps
    d0 = path.velocity_acceleration(t)
    for n in range(substeps):
        tn = t + n * h
        dm = path.velocity_acceleration(tn + 0.5 * h)
        d1 = path.velocity_acceleration(tn + h)
        k1 = _heading_rate(k, theta, d0)
        k2 = _heading_rate(k, theta + 0.5 * h * k1, dm)
        k3 = _heading_rate(k, theta + 0.5 * h * k2, dm)
        k4 = _heading_rate(k, theta + h * k3, d1)
        theta += h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        d0 = d1
    return theta


def initial_heading(path: Path) -> float:
    """The heading along the path's initial velocity (the default theta0(0))."""
    v = path.at(0.0).v
    return math.atan2(v[1], v[0])
