"""Control barrier functions of an underactuated vessel's look-ahead point.

A vessel's position has relative degree two in the surge input tau1 and three in the yaw input
tau2 (eq. 1: the yaw moment reaches the position only through the heading), and no input at
all reaches it sideways: a barrier on the position alone can only brake. The point
b = [b_x, b_y] in the body frame, ahead of the vessel (b_x = lookahead > 0), has relative degree
two in both (Wang, Ames and Egerstedt 2017 use the same point for unicycles):

    q   = p + R(theta) b                                                       (S1)
    q'  = R(theta) w,                 w = [vx - omega b_y, vy + omega b_x]
    q'' = R(theta) (a + B tau),       a = [fx - fw b_y - omega (vy + omega b_x),
                                           fy + fw b_x + omega (vx - omega b_y)],
                                      B = [[1, -b_y], [0, b_x]],               (S2)

with fx, fy, fw eq. 1's drift terms (its right-hand side without the inputs). det B = b_x, so
q'' takes any value: the point is fully actuated.

For a contact's point q_j (a vessel's own look-ahead point, or an obstacle's centre) and the
clearance D_q it needs, h = |q - q_j|^2 - D_q^2 has relative degree two, and the exponential
(high-order) barrier condition with one rate gamma, critically damped,

    h'' + 2 gamma h' + gamma^2 h >= 0,                                         (S3)

keeps h >= 0 from any start with h >= 0 and h' + gamma h >= 0 (Nguyen and Sreenath 2016;
Xiao and Belta 2019). With dq = q - q_j, h' = 2 dq . dq' and h'' = 2 |dq'|^2 + 2 dq . (q'' - q_j'').
A vessel does not know its contact's acceleration: it takes the share rho of the condition, the
contact the rest (Wang et al. 2017): rho = 1/2 for a vessel that runs the same filter, 1 for an
obstacle. Its own share is linear in its inputs (S2):

    -n^T R(theta) B tau <= rho ((|dq'|^2 - d'^2) / d + 2 gamma h' + gamma^2 h) + n^T R(theta) a (S4)

The point's clearance bounds the vessels': |p - p_j| >= |q - q_j| - |R b - R_j b|, and
|R b - R_j b| = |b| sqrt(2 (1 - cos(theta - theta_j))). Between vessels D_q is the safety
distance plus a smooth bound of that, of the heading difference:

    D_q = D + sqrt(eps^2 + 2 |b|^2 (1 - cos(theta - theta_j)))                      (S7)

D + eps for two vessels on one heading, D + 2 |b| (nearly) head on. D_q then moves with the
headings: h' and h'' take its slope and curvature times the heading difference's rates, and
the yaw input enters (S4) through omega' = fw + tau2 as well (the contact's turn rate is
taken as held). For an obstacle D_q is its radius plus the safety distance less a hull radius
plus |b|.

With b_y < 0 the point sits to starboard of the bow. Two vessels meeting head on then see
each other's points offset to port of their bows, so (S4) asks each for a turn to starboard:
they pass port to port, as COLREGs rule 14 has it, where a point on the centre line would ask
only for braking, into a standstill.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from flotilla.common.kernel import kernel
from flotilla.common.plant.model import VesselParams, VesselState
from flotilla.common.safety.qp import Row
from flotilla.common.safety.sensing import Contact

Vec2 = tuple[float, float]
CLEARANCE_EPS = 0.02  # eps of (S7), m: D_q's smoothing where two vessels share a heading


class PointMotion(NamedTuple):
    """The look-ahead point (S1) and (S2): position, velocity, drift acceleration (map frame)
    and the input matrix R(theta) B, by rows."""

    q: Vec2
    qd: Vec2
    a: Vec2
    b_row1: Vec2
    b_row2: Vec2
    theta: float
    omega: float
    fw: float  # the yaw rate's drift (eq. 1): omega' = fw + tau2


class Clearance(NamedTuple):
    """D_q of one contact's point, and its first and second derivatives in the heading
    difference theta - theta_j (S7; zero for an obstacle)."""

    value: float
    slope: float = 0.0
    curve: float = 0.0


@kernel
def point_motion(p: VesselParams, s: VesselState, bx: float, by: float) -> PointMotion:
    """(S1) and (S2) for the vessel in state s, its point at b = [bx, by]."""
    m11, m22, m33, d11, d22, d33 = p
    _, _, th, vx, vy, w = s
    fx = (m22 / m11) * vy * w - (d11 / m11) * vx
    fy = -(m11 / m22) * vx * w - (d22 / m22) * vy
    fw = ((m11 - m22) / m33) * vx * vy - (d33 / m33) * w
    c, sn = math.cos(th), math.sin(th)
    w1, w2 = vx - w * by, vy + w * bx
    a1 = fx - fw * by - w * w2
    a2 = fy + fw * bx + w * w1
    return PointMotion(
        (s.x + c * bx - sn * by, s.y + sn * bx + c * by),
        (c * w1 - sn * w2, sn * w1 + c * w2),
        (c * a1 - sn * a2, sn * a1 + c * a2),
        (c, -c * by - sn * bx),  # R B = [[c, -c by - s bx], [s, -s by + c bx]]
        (sn, -sn * by + c * bx),
        th,
        w,
        fw,
    )


@kernel
def vessel_clearance(distance: float, b2: float, dtheta: float) -> Clearance:
    """(S7): the clearance two vessels' points need for their positions to keep `distance`,
    |b|^2 = b2, headings dtheta apart, smooth in dtheta (CLEARANCE_EPS)."""
    e2 = CLEARANCE_EPS * CLEARANCE_EPS
    c, sn = math.cos(dtheta), math.sin(dtheta)
    root = math.sqrt(e2 + 2.0 * b2 * (1.0 - c))
    slope = b2 * sn / root
    return Clearance(distance + root, slope, (b2 * c - slope * slope) / root)


@kernel
def contact_point(c: Contact, bx: float, by: float) -> tuple[Vec2, Vec2, Vec2]:
    """The contact's point, its velocity and the acceleration this vessel assumes of it: a
    vessel's look-ahead point (S1), an obstacle's centre. A vessel that yields (runs the same
    filter) takes its own share: none is assumed. One that does not (the leader) is taken to
    hold its speed and turn rate, as its sensed velocity and turn rate say (an AIS report's
    speed, course and rate of turn): p'' = omega x p', and its point turns with it (S2)."""
    if not c.vessel:
        return (c.x, c.y), (c.vx, c.vy), (0.0, 0.0)
    co, sn = math.cos(c.theta), math.sin(c.theta)
    w = c.omega
    rx, ry = co * bx - sn * by, sn * bx + co * by  # R b
    accel = (0.0, 0.0)
    if not c.yields:
        accel = (-w * c.vy - w * w * rx, w * c.vx - w * w * ry)
    return (c.x + rx, c.y + ry), (c.vx - w * ry, c.vy + w * rx), accel


@kernel
def barrier(own: PointMotion, q: Vec2, qd: Vec2, clearance: Clearance, dw: float
            ) -> tuple[float, float]:
    """h and h' of one contact's point (S3): the points' distance beyond D_q and its rate,
    the headings' difference turning at dw."""
    dx, dy = own.q[0] - q[0], own.q[1] - q[1]
    d = math.sqrt(dx * dx + dy * dy)
    rate = (dx * (own.qd[0] - qd[0]) + dy * (own.qd[1] - qd[1])) / d
    return d - clearance.value, rate - clearance.slope * dw


@kernel
def barrier_row(own: PointMotion, q: Vec2, qd: Vec2, qdd: Vec2, clearance: Clearance,
                dw: float, share: float, gamma: float) -> Row:
    """(S4) as a row a . tau <= b of the filter's program: the contact's point accelerating
    at qdd, the headings' difference turning at dw (the contact's turn rate held)."""
    dx, dy = own.q[0] - q[0], own.q[1] - q[1]
    ex, ey = own.qd[0] - qd[0], own.qd[1] - qd[1]
    d = math.sqrt(dx * dx + dy * dy)
    nx, ny = dx / d, dy / d
    rate = nx * ex + ny * ey  # d'
    h, hd = barrier(own, q, qd, clearance, dw)
    rest = share * ((ex * ex + ey * ey - rate * rate) / d - clearance.curve * dw * dw
                    + 2.0 * gamma * hd + gamma * gamma * h)
    r1, r2 = own.b_row1, own.b_row2
    return (-(nx * r1[0] + ny * r2[0]), -(nx * r1[1] + ny * r2[1]) + clearance.slope,
            rest + nx * (own.a[0] - qdd[0]) + ny * (own.a[1] - qdd[1])
            - clearance.slope * own.fw)
