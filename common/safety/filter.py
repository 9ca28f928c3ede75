"""The safety filter: between a follower's formation controller and its actuators.

What it sees: the vessel's own state and controller model (eq. 1), its input limits, and its
contacts (common.safety.sensing): the vessels and charted obstacles it sensed, each as of its
last sample. It never sees a neighbour's message nor the formation.

It changes the controller's inputs tau_nom as little as keeps every contact clear, in the
actuators' own scale (a full surge force weighs as a full yaw moment, times the weights):

    minimise   w_u ((tau1 - tau1_nom) / tau1_max)^2 + w_r ((tau2 - tau2_nom) / tau2_max)^2
    subject to (S4) for every contact (common.safety.barrier), |tau1| <= tau1_max,
               |tau2| <= tau2_max                                                  (S5)

solved exactly (common.safety.qp). A turn costs less than a change of speed by default
(w_u > w_r): the vessel keeps making way and steers round rather than stopping. A contact's
clearance grows with the age of its sample, by what it may have done since beyond the constant
velocity it is extrapolated with, a_max age^2 / 2, and by the sensor's margin.

Where (S5) has no solution (contacts on every side, or a start inside a clearance) the filter
falls back to the least uniform relaxation of the barrier rows that has one, each row moved by
the same distance in the scaled inputs, found by bisection: the inputs that violate the
barriers least, within the limits (status FALLBACK).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from flotilla.common.kernel import kernel
from flotilla.common.plant.model import VesselParams, VesselState
from flotilla.common.safety.barrier import (
    Clearance,
    barrier_row,
    contact_point,
    point_motion,
    vessel_clearance,
)
from flotilla.common.safety.qp import Row, satisfies, solve
from flotilla.common.safety.sensing import Contact, contact_at

PASS, ACTIVE, FALLBACK = 0, 1, 2  # FilterOutput.status
NO_CONTACT = -(1 << 30)  # FilterOutput.binding where no contact binds (vessels >= 0, obstacles < 0)
FALLBACK_ITERATIONS = 20


class FilterParams(NamedTuple):
    """The filter's settings ([safety] of a scenario): off passes the controller's inputs on."""

    on: bool = False
    distance: float = 0.5  # the safety distance between two vessels' positions (m)
    hull_radius: float = 0.2  # (m)
    lookahead: float = 0.2  # b_x (m)
    starboard: float = 0.05  # -b_y (m): the point's offset to starboard
    gamma: float = 3.0  # the barrier's rate (1/s, S3)
    share: float = 0.5  # of a vessel pair's condition each vessel takes
    surge_weight: float = 4.0  # w_u of (S5)
    yaw_weight: float = 1.0  # w_r of (S5)
    stale_accel: float = 5.0  # a_max of a stale contact's margin (m/s^2)
    deflection: float = 1.0  # kappa: how much of the acceleration a contact ahead blocks is
    # turned to starboard (give_way)
    margin: float = 0.0  # added to every clearance (m): the sensor's noise


class FilterOutput(NamedTuple):
    tau1: float
    tau2: float
    status: int  # PASS, ACTIVE or FALLBACK
    active: int  # barrier rows that hold with equality at the inputs
    binding: int  # the contact of the tightest of them, or NO_CONTACT


@kernel
def clearance(f: FilterParams, c: Contact, theta: float, age: float) -> Clearance:
    """D_q of contact c for a vessel heading theta (common.safety.barrier, S7), with the
    margin of its sample's age."""
    b2 = f.lookahead * f.lookahead + f.starboard * f.starboard
    stale = 0.5 * f.stale_accel * age * age + f.margin
    if c.vessel:
        return vessel_clearance(f.distance + stale, b2, theta - c.theta)
    return Clearance(c.radius + f.distance - f.hull_radius + math.sqrt(b2) + stale, 0.0, 0.0)


@kernel
def barrier_rows(model: VesselParams, f: FilterParams, s: VesselState, contacts: list[Contact],
                 now: float) -> list[Row]:
    """(S4) of every contact, extrapolated to `now`."""
    bx, by = f.lookahead, -f.starboard
    own = point_motion(model, s, bx, by)
    rows = [(0.0, 0.0, 0.0)]
    rows.pop()  # typed, empty
    for c in contacts:
        at = contact_at(c, now)
        q, qd, qdd = contact_point(at, bx, by)
        share = f.share if c.yields else 1.0
        rows.append(barrier_row(own, q, qd, qdd, clearance(f, at, s.theta, now - c.t),
                                s.omega - at.omega, share, f.gamma))
    return rows


@kernel
def way_row(model: VesselParams, s: VesselState, gamma: float) -> Row:
    """The vessel keeps making way: vx >= 0 as a barrier of relative degree one,
    vx' + gamma vx >= 0 with vx' = fx + tau1 (eq. 1)."""
    m11, m22, _, d11, _, _ = model
    fx = (m22 / m11) * s.vy * s.omega - (d11 / m11) * s.vx
    return (-1.0, 0.0, fx + gamma * s.vx)


@kernel
def limit_rows(rows: list[Row], tau1_max: float, tau2_max: float) -> list[Row]:
    """rows and the input limits as rows (an infinite limit is none)."""
    out = list(rows)
    if math.isfinite(tau1_max):
        out.append((1.0, 0.0, tau1_max))
        out.append((-1.0, 0.0, tau1_max))
    if math.isfinite(tau2_max):
        out.append((0.0, 1.0, tau2_max))
        out.append((0.0, -1.0, tau2_max))
    return out


@kernel
def relaxed(rows: list[Row], slack: float, w1: float, w2: float) -> list[Row]:
    """Each row moved by `slack` in the scaled inputs z = (sqrt(w1) tau1, sqrt(w2) tau2)."""
    out = [(0.0, 0.0, 0.0)]
    out.pop()
    for a1, a2, b in rows:
        out.append((a1, a2, b + slack * math.sqrt(a1 * a1 / w1 + a2 * a2 / w2)))
    return out


# the slack (m/s^2 of the point's acceleration, S4) below which a contact ahead starts to turn
# the aim: from nothing at this slack to all of it where the controller's inputs break (S4)
DEFLECTION_SLACK = 1.0


@kernel
def give_way(model: VesselParams, f: FilterParams, s: VesselState, contacts: list[Contact],
             rows: list[Row], now: float, tau1: float, tau2: float) -> tuple[float, float]:
    """The inputs the filter aims for: the controller's, with the acceleration they would
    drive the look-ahead point into a contact ahead turned to starboard (S6).

    A contact ahead on much the same heading blocks the way along the line between the two:
    the barrier (S4) then asks only for braking, and a follower whose slot lies beyond the
    other waits behind it for ever (a deadlock; so does one behind a static obstacle). The
    overtaking vessel keeps out of the way (COLREGs rule 13). For each contact whose constraint
    the controller's inputs come near to breaking (within DEFLECTION_SLACK), with u the unit
    vector from the point to the contact's and t = [u_y, -u_x] (u turned to starboard), the
    blocked part beta = max(0, u . q''_nom) of the point's acceleration (S2) is added along t,
    times kappa, the nearness to breaking (up to 1) and, for a vessel, how much its heading
    is this one's, max(0, cos(theta_j - theta)):

        q''_aim = q''_nom + kappa sum beta t,   tau_aim = tau_nom + (R B)^-1 kappa sum beta t  (S6)

    Projected onto the safe inputs, the push into the contact ahead becomes a turn round it.
    Head on (cos < 0) nothing is added: the look-ahead points' offset to starboard turns both
    vessels to starboard already (common.safety.barrier). Where nothing is blocked, the aim is
    the controller's own inputs."""
    bx, by = f.lookahead, -f.starboard
    own = point_motion(model, s, bx, by)
    r1, r2 = own.b_row1, own.b_row2
    ax = own.a[0] + r1[0] * tau1 + r1[1] * tau2  # q''_nom (S2)
    ay = own.a[1] + r2[0] * tau1 + r2[1] * tau2
    px, py = 0.0, 0.0
    for k in range(len(contacts)):
        a1, a2, b = rows[k]
        near = 1.0 - (b - a1 * tau1 - a2 * tau2) / DEFLECTION_SLACK
        if near <= 0.0:
            continue
        c = contact_at(contacts[k], now)
        along = abs(math.cos(c.theta - s.theta)) if c.vessel else 1.0
        if along == 0.0:
            continue
        q, _, _ = contact_point(c, bx, by)
        ux, uy = q[0] - own.q[0], q[1] - own.q[1]
        d = math.sqrt(ux * ux + uy * uy)
        ux, uy = ux / d, uy / d
        beta = max(0.0, ux * ax + uy * ay) * min(1.0, near) * along
        px += f.deflection * beta * uy
        py -= f.deflection * beta * ux
    det = r1[0] * r2[1] - r1[1] * r2[0]  # = bx
    return (tau1 + (r2[1] * px - r1[1] * py) / det, tau2 + (r1[0] * py - r2[0] * px) / det)


@kernel
def safety_filter(model: VesselParams, f: FilterParams, tau1_max: float, tau2_max: float,
                  s: VesselState, contacts: list[Contact], now: float, tau1: float,
                  tau2: float) -> FilterOutput:
    """(S5): the inputs nearest the controller's (tau1, tau2) that keep every contact clear."""
    if not f.on or len(contacts) == 0:
        return FilterOutput(tau1, tau2, PASS, 0, NO_CONTACT)
    rows = barrier_rows(model, f, s, contacts, now)
    aim1, aim2 = give_way(model, f, s, contacts, rows, now, tau1, tau2)
    if aim1 == tau1 and aim2 == tau2 and satisfies(rows, tau1, tau2):
        return FilterOutput(tau1, tau2, PASS, 0, NO_CONTACT)
    way = way_row(model, s, f.gamma)
    if satisfies([way], tau1, tau2):  # the filter does not make it reverse where it would not
        rows.append(way)
    s1 = tau1_max if math.isfinite(tau1_max) else 1.0
    s2 = tau2_max if math.isfinite(tau2_max) else 1.0
    w1, w2 = f.surge_weight / (s1 * s1), f.yaw_weight / (s2 * s2)
    tau1, tau2 = aim1, aim2
    sol = solve(tau1, tau2, w1, w2, limit_rows(rows, tau1_max, tau2_max))
    status = ACTIVE
    if not sol.feasible:
        lo, hi = 0.0, 1.0
        while not solve(tau1, tau2, w1, w2, limit_rows(relaxed(rows, hi, w1, w2), tau1_max,
                                                       tau2_max)).feasible:
            lo, hi = hi, 2.0 * hi
        for _ in range(FALLBACK_ITERATIONS):
            mid = 0.5 * (lo + hi)
            if solve(tau1, tau2, w1, w2, limit_rows(relaxed(rows, mid, w1, w2), tau1_max,
                                                    tau2_max)).feasible:
                hi = mid
            else:
                lo = mid
        rows = relaxed(rows, hi, w1, w2)
        sol = solve(tau1, tau2, w1, w2, limit_rows(rows, tau1_max, tau2_max))
        status = FALLBACK
    active, binding, tightest = 0, NO_CONTACT, math.inf
    for k in range(len(contacts)):
        a1, a2, b = rows[k]
        slack = b - a1 * sol.u1 - a2 * sol.u2
        if slack <= 1e-9 * (1.0 + abs(b) + abs(a1) + abs(a2)):
            active += 1
            if slack < tightest:
                tightest, binding = slack, contacts[k].ident
    return FilterOutput(sol.u1, sol.u2, status, active, binding)
