"""The decentralized sliding-mode formation controller (eqs. 5-21) as a pure function.

A follower's controller sees only its own heading (a compass) and body velocity, and per
in-neighbour j the relative pose q_i - q_j (what a relative-position sensor measures) and j's
inertial velocity, acceleration and jerk (what j communicates). It never sees a global position.

Part of the kernel (common.kernel): interpreted in a vessel process, compiled for the batch
engine, from this one source. "Not yet known" is NaN here, not None.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

from flotilla.common.control.disturbance_estimate import (
    NO_ESTIMATE,
    DisturbanceEstimate,
    body_current,
    drift_in_current,
)
from flotilla.common.control.reference import PathDerivatives, sway_heading_rates
from flotilla.common.kernel import kernel
from flotilla.common.plant.model import Vec3, VesselParams

EquivalentControl = Literal["exact", "paper"]
LawSwitch = Literal["own", "reference"]
HeadingReference = Literal["neighbours", "own"]
Vec2 = tuple[float, float]
Law = Literal["sliding", "hybrid"]
MIN_SURGE_AUTHORITY = 1e-9
TAU = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class ControllerParams:
    """Gains (eqs. 5, 13, 15, 19) and the practical guards (docs/method.md, section 5.8).

    boundary_layer: phi of sign(s) -> clip(s / phi, -1, 1); 0 is the paper's pure sign().
    singularity_eps: |omega| below which the hybrid law s = z1 replaces eq. 19.
    tau1_max, tau2_max: actuator limits; math.inf is the paper's (no limit).
    jerk_filter_s: time constant of the low-pass on the published backward-difference jerk;
        0 publishes the raw difference.
    equivalent_control: "exact" solves s' = -k1 sat(s) for tau1 with the true coefficient;
        "paper" uses the paper's ds/dz1 = -omega and a backward difference for psi' (eq. 18).
    kappa: the hybrid branch's yaw surface s3 = z3 + kappa z2 (docs/method.md, section 5.1):
        the vessel turns towards its slot where the reference goes straight; 0 is the paper's
        law (13), which leaves the lateral error z2 uncontrolled there.
    wrap_heading: the heading error of each neighbour taken within [-pi, pi] (what a relative
        heading sensor gives) rather than unwrapped as the paper has it: a vessel that has turned
        a full circle relative to its neighbour need not turn it back. With kappa > 0 it must:
        unwrapped, s3 = 0 balances a 2 pi heading error against a lateral error of
        2 pi lambda3 / (kappa lambda2), a stable false equilibrium (seen in Monte Carlo draws;
        docs/method.md, section 5.2).
    law_switch: what picks the hybrid law. "own": the paper's |omega_i| < singularity_eps;
        "reference": the reference's turn rate |sum_j w_ij omega_j| < singularity_eps, which
        is what the formation does rather than what the vessel does while it corrects (it is
        zero at rest and swings through zero on every correction). Either way the surge law
        also needs a hold on s: where its coefficient |alpha| m22/m11 (the vessel's own
        |omega_i| for lambda1 = lambda2) is below singularity_eps the hybrid law applies, and
        the blend goes by the lesser of the two.
    heading_reference: what the yaw law steers the heading to. "neighbours": the weighted
        heading of the in-neighbours, the paper's q~_3 (5); "own": the leader's heading,
        handed on, plus the crab the estimated current asks of the vessel's own model
        (own_heading_target; docs/method.md, section 7.5). In a current only "own" is a
        heading the vessel can hold on its slot.
    estimate_current: whether the estimate includes the current (False: the matched
        disturbances alone, for a hull whose sway regressor is too weak to read a current).
    estimate_time_constant_s: the low-pass of the estimate
        (common.control.disturbance_estimate); 0: none, the model is eq. 1 in still water.
    min_water_speed: below this speed of the slot through the water (m/s) eq. 3 is
        ill-conditioned and "own" falls back to the neighbours' heading, blended back in
        over one more min_water_speed.
    """

    lambdas: Vec3 = (2.0, 2.0, 2.0)
    k1: float = 1.0
    k2: float = 1.0
    c: float = 1.0
    equivalent_control: EquivalentControl = "exact"
    boundary_layer: float = 0.05
    singularity_eps: float = 0.1
    tau1_max: float = 5.0
    tau2_max: float = 2.0
    jerk_filter_s: float = 0.02
    kappa: float = 1.0
    switch_blend: float = 0.2
    law_switch: LawSwitch = "reference"
    wrap_heading: bool = True
    heading_reference: HeadingReference = "own"
    estimate_time_constant_s: float = 1.0
    estimate_current: bool = True
    min_water_speed: float = 0.05


class NeighbourInput(NamedTuple):
    """What follower i knows of in-neighbour j: w_ij, l_ij, q_i - q_j and j's q', q'', q'''."""

    weight: float
    offset: Vec3
    relative_pose: Vec3
    qd: Vec3
    qdd: Vec3
    qddd: Vec3
    age: float = 0.0  # of j's message (s): in realtime, or over a delayed link
    crab: Vec3 = (0.0, 0.0, 0.0)  # j's own crab and its two rates (0 for the leader)


class OwnHeading(NamedTuple):
    """The memory of heading_reference = "own": eq. 3's feasible heading for the slot through
    the estimated current, and the same through still water, both with the vessel's model
    (NaN: not started)."""

    in_current: float
    in_still_water: float


NO_OWN_HEADING = OwnHeading(math.nan, math.nan)


class HeadingTarget(NamedTuple):
    """The heading the yaw law steers to at this step, its first two derivatives, and the crab
    in it (heading_reference = "own"; docs/method.md, section 7.5)."""

    theta: float
    omega: float
    domega: float
    crab: Vec3 = (0.0, 0.0, 0.0)  # gamma, gamma', gamma'': the vessel's feasible heading in
    # the current less in still water (of the neighbours: their weighted crab)
    blend: float = 0.0  # how much of the crab applies (0 where the slot barely moves)
    rates: Vec2 = (0.0, 0.0)  # the generators' heading rates, in the current and in still water
    own: OwnHeading = NO_OWN_HEADING  # the memory for the next step


class ControlOutput(NamedTuple):
    tau1: float
    tau2: float
    z1: float
    z2: float
    z3: float
    s: float
    law: Law
    psi: float
    heading: HeadingTarget


@kernel
def saturate(x: float, phi: float) -> float:
    """sign(x) with a boundary layer of half-width phi (phi = 0: the pure sign)."""
    if phi <= 0.0:
        return (x > 0.0) - (x < 0.0)
    return clip(x / phi, 1.0)


@kernel
def clip(x: float, limit: float) -> float:
    """max(-limit, min(limit, x)), written as comparisons (the same result, NaN included):
    the builtins cost several times more, and the controller clips four times a step."""
    x = x if x < limit else limit
    return x if x > -limit else -limit


@kernel
def control(
    model: VesselParams,
    gains: ControllerParams,
    theta: float,
    nu: Vec3,
    neighbours: Sequence[NeighbourInput],
    dt: float,
    prev_psi: float = math.nan,
    estimate: DisturbanceEstimate = NO_ESTIMATE,
    own_heading: OwnHeading = NO_OWN_HEADING,
) -> ControlOutput:
    """tau1, tau2 for follower i (eqs. 5, 10-13, 15, 18-19) and its diagnostics.

    prev_psi is psi of the previous step (NaN: none), used only by the paper's equivalent
    control.
    estimate is what the vessel has estimated of the current V and of the matched disturbances
    (common.control.disturbance_estimate): the model's drift terms are eq. 1 in the velocity
    through the water nu - R(theta)^T V, plus the matched disturbances.
    own_heading is the vessel's own target heading (heading_reference = "own"), carried from
    the previous step's output heading.own; NO_OWN_HEADING: start at the neighbours'.
    """
    vx, vy, w = nu
    l1, l2, l3 = gains.lambdas
    m11, m22, _, _, d22, _ = model
    c = math.cos(theta)
    sn = math.sin(theta)

    # Weighted sums over Omega_i (eq. 5): q~_i, Q', Q'', Q'''.
    qt1 = qt2 = qt3 = 0.0
    qd1 = qd2 = qd3 = 0.0
    qa1 = qa2 = qa3 = 0.0
    qj1 = qj2 = 0.0
    # Q' and Q'' as of now, each message moved on by its age (the own heading target's inputs)
    nd1 = nd2 = na1 = na2 = 0.0
    c1 = c2 = c3 = 0.0
    wrap = gains.wrap_heading
    for wt, off, rel, qd, qdd, qddd, age, crab in neighbours:
        qt1 += wt * (rel[0] - off[0])
        qt2 += wt * (rel[1] - off[1])
        qt3 += wt * (math.remainder(rel[2] - off[2], TAU) if wrap else rel[2] - off[2])
        qd1 += wt * qd[0]
        qd2 += wt * qd[1]
        qd3 += wt * qd[2]
        qa1 += wt * qdd[0]
        qa2 += wt * qdd[1]
        qa3 += wt * qdd[2]
        qj1 += wt * qddd[0]
        qj2 += wt * qddd[1]
        a2 = 0.5 * age * age
        nd1 += wt * (qd[0] + age * qdd[0] + a2 * qddd[0])
        nd2 += wt * (qd[1] + age * qdd[1] + a2 * qddd[1])
        na1 += wt * (qdd[0] + age * qddd[0])
        na2 += wt * (qdd[1] + age * qddd[1])
        c1 += wt * (crab[0] + age * crab[1] + a2 * crab[2])
        c2 += wt * (crab[1] + age * crab[2])
        c3 += wt * crab[2]

    heading = HeadingTarget(
        theta - qt3, qd3, qa3, (0.0, 0.0, 0.0), 0.0, (0.0, 0.0), NO_OWN_HEADING
    )
    if gains.heading_reference == "own":
        heading = own_heading_target(
            model, gains, own_heading,
            HeadingTarget(theta - qt3, qd3, qa3, (c1, c2, c3), 0.0, (0.0, 0.0), NO_OWN_HEADING),
            (nd1, nd2), (na1, na2), (qj1, qj2), estimate.current, dt,
        )
        qt3 = theta - heading.theta
        if wrap:
            qt3 = math.remainder(qt3, TAU)

    # q~'_i = R(theta_i) nu_i - Q'
    et1 = c * vx - sn * vy - qd1
    et2 = sn * vx + c * vy - qd2
    et3 = w - heading.omega
    # z_i = R^T (q~' + Lambda q~)   (5)
    e1 = et1 + l1 * qt1
    e2 = et2 + l2 * qt2
    z1 = c * e1 + sn * e2
    z2 = -sn * e1 + c * e2
    z3 = et3 + l3 * qt3

    # R^T Q'' and R^T Lambda q~' (first two components).
    rq1 = c * qa1 + sn * qa2
    rq2 = -sn * qa1 + c * qa2
    lq1 = l1 * et1
    lq2 = l2 * et2
    rl1 = c * lq1 + sn * lq2
    rl2 = -sn * lq1 + c * lq2

    # The model's drift terms: vx' = fx + tau1, vy' = fy (unactuated), w' = fw + tau2: eq. 1
    # in the estimated current, with the estimated matched disturbances (docs/method.md,
    # section 7; no estimate: eq. 1 as it stands).
    fx, fy, fw = drift_in_current(model, theta, nu, estimate.current)
    fx += estimate.surge
    fw += estimate.yaw
    uc, vc = body_current(theta, estimate.current)
    ur = vx - uc

    # psi_i = g2, which no input reaches (12).
    psi = (fy + w * vx) - rq2 + rl2

    # tau1 realising a given u1 = g1 by the feedback transformation (10).
    tau1_offset = w * vy + rq1 - rl1 - fx
    # tau2 realising a given u2 = g3 by the feedback transformation (11).
    tau2_offset = heading.domega - l3 * et3 - fw

    turn = abs(w if gains.law_switch == "own" else qd3) - gains.singularity_eps
    if turn < 0.0:
        return _hybrid(gains, tau1_offset, tau2_offset, w, z1, z2, z3, psi, heading)
    # Yaw: u2 = -k2 sign(z3) (13).
    tau2 = clip(-gains.k2 * saturate(z3, gains.boundary_layer) + tau2_offset, gains.tau2_max)
    dw = fw + tau2
    s = -w * z1 + psi + gains.c * z2  # (15)
    target = -gains.k1 * saturate(s, gains.boundary_layer)
    if gains.equivalent_control == "exact":
        # s' = alpha tau1 + beta. Differentiating s' (below) by tau1 gives alpha in closed form:
        # for lambda1 = lambda2 it is -(m11/m22) w, not the paper's -w (docs/method.md, 4.6).
        alpha = -(m11 / m22) * w + (l2 - l1) * sn * c
        # The surge law's hold on s as a turn rate, |alpha| m22/m11 (|w| for lambda1 =
        # lambda2). Below singularity_eps, tau1 = (target - beta) / alpha is +-tau1_max with
        # the sign of alpha, which flips as the vessel's own w swings through zero: the hybrid
        # law takes over there, as the paper's own switch has it (docs/method.md, 4.10).
        authority = abs(alpha) * (m22 / m11) - gains.singularity_eps
        if not abs(alpha) > MIN_SURGE_AUTHORITY or authority < 0.0:
            # tau1 has no hold on s: the surge law is singular here as at w = 0.
            return _hybrid(gains, tau1_offset, tau2_offset, w, z1, z2, z3, psi, heading)
        # beta = s'(tau1 = 0) = -w' z1 - w z1' + psi' + c z2', with vx' = fx.
        a1 = fx - w * vy
        a2 = fy + w * vx
        u1 = a1 - rq1 + rl1
        # vy'' from fy above, with ur' = vx' - w vc, vr' = vy' + w uc, uc' = w vc
        ddvy = (
            -(m11 / m22) * ((fx - w * vc) * w + ur * dw)
            - (d22 / m22) * (fy + w * uc)
            - dw * uc
            - w * w * vc
        )
        # third derivative of q_i in the body frame, 2nd component: a2' + w a1,
        # with a2' = vy'' + w' vx + w vx'
        jerk2 = ddvy + dw * vx + w * fx + w * a1
        # [R^T Lambda q~''_i]_2 with q~''_i = R a - Q''
        qdd1 = c * a1 - sn * a2 - qa1
        qdd2 = sn * a1 + c * a2 - qa2
        rlq2 = -sn * l1 * qdd1 + c * l2 * qdd2
        dpsi = -w * u1 + jerk2 - (-sn * qj1 + c * qj2) + rlq2
        beta = -dw * z1 - w * (w * z2 + u1) + dpsi + gains.c * (-w * z1 + psi)
        tau1 = (target - beta) / alpha
    else:
        # Paper's (18)-(19): ds/dz1 = -w, ds/dz2 = c, ds/dt = -w' z1 + psi' (backward diff).
        authority = abs(w) - gains.singularity_eps  # (19)'s hold on s, as in the exact form
        if not abs(w) > MIN_SURGE_AUTHORITY or authority < 0.0:
            # (19) divides by the vessel's own w: singular at w = 0 as the exact form is at
            # alpha = 0, which law_switch = "reference" reaches whenever the reference turns
            # and the vessel does not (at rest, at the start)
            return _hybrid(gains, tau1_offset, tau2_offset, w, z1, z2, z3, psi, heading)
        dpsi = 0.0 if math.isnan(prev_psi) else (psi - prev_psi) / dt
        ds_dt = -dw * z1 + dpsi
        u1 = (target - gains.c * (-w * z1 + psi) - ds_dt) / (-w) - w * z2
        tau1 = u1 + tau1_offset
    tau1 = clip(tau1, gains.tau1_max)
    # blended in by the lesser of the reference's turn and the surge law's hold on s
    turn = authority if authority < turn else turn
    if turn < gains.switch_blend:
        # Past the threshold the sliding law takes over gradually: the inputs stay continuous.
        h = _hybrid(gains, tau1_offset, tau2_offset, w, z1, z2, z3, psi, heading)
        r = turn / gains.switch_blend
        b = r * r * (3.0 - 2.0 * r)
        tau1, tau2 = h.tau1 + b * (tau1 - h.tau1), h.tau2 + b * (tau2 - h.tau2)
    return ControlOutput(tau1, tau2, z1, z2, z3, s, "sliding", psi, heading)


@kernel
def _hybrid(
    gains: ControllerParams,
    tau1_offset: float,
    tau2_offset: float,
    w: float,
    z1: float,
    z2: float,
    z3: float,
    psi: float,
    heading: HeadingTarget,
) -> ControlOutput:
    """The hybrid law where the surge law is singular: s = z1, u1 = -k1 sign(z1) (the paper's),
    and yaw on s3 = z3 + kappa z2 (docs/method.md, 5.1): with z2' = -w z1 + psi (eq. 9),
    u2 = -k2 sign(s3) - kappa (-w z1 + psi) makes s3' = -k2 sign(s3). kappa = 0 is (13)."""
    k = gains.kappa
    tau1 = -gains.k1 * saturate(z1, gains.boundary_layer) + tau1_offset
    u2 = -gains.k2 * saturate(z3 + k * z2, gains.boundary_layer) - k * (-w * z1 + psi)
    tau2 = clip(u2 + tau2_offset, gains.tau2_max)
    return ControlOutput(clip(tau1, gains.tau1_max), tau2, z1, z2, z3, z1, "hybrid", psi, heading)


@kernel
def own_heading_target(
    model: VesselParams,
    gains: ControllerParams,
    own: OwnHeading,
    neighbours: HeadingTarget,
    qd: Vec2,
    qdd: Vec2,
    qjerk: Vec2,
    current: Vec2,
    dt: float,
) -> HeadingTarget:
    """The vessel's target heading in the current (docs/method.md, section 7.5).

    The slot moves with Q' = sum_j w_ij q_j' over ground, Q' - V through the water. Eq. 3 with
    the vessel's own model gives the heading at which its unactuated sway equation holds on the
    slot, integrated twice from the same inputs: through the estimated current, and through
    still water (C3). Their difference gamma is the crab the current asks for. The target is
    the neighbours' heading less their own crab (they hand it on, moved on here by their
    message's age), plus gamma. In still water every crab is zero and the target is the
    paper's. The two integrations see the same neighbour data, so what that data's delay, loss
    or jitter does to eq. 3 (which amplifies Q'' by 1 / ((1 - m11/m22) vx)) cancels in gamma,
    as does the lag of the published jerk in gamma''. Where the slot barely moves through the
    water eq. 3 is singular: gamma is blended out, and the integrations restart from the
    neighbours' heading less their crab."""
    c = neighbours.crab
    still = HeadingTarget(
        neighbours.theta - c[0], neighbours.omega - c[1], neighbours.domega - c[2],
        (0.0, 0.0, 0.0), 0.0, (0.0, 0.0), NO_OWN_HEADING,
    )
    if math.isnan(own.in_current):
        own = OwnHeading(still.theta, still.theta)
    water = (qd[0] - current[0], qd[1] - current[1])
    over_ground = qd
    u0 = gains.min_water_speed
    speed = min(_forward(own.in_current, water), _forward(own.in_still_water, over_ground))
    if not speed > u0:
        restart = still.theta + dt * still.omega
        return HeadingTarget(still.theta, still.omega, still.domega, still.crab, still.blend,
                             still.rates, OwnHeading(restart, restart))
    rv = sway_heading_rates(
        model, own.in_current, PathDerivatives(_ZERO, water, qdd, qjerk, _ZERO)
    )
    r0 = sway_heading_rates(
        model, own.in_still_water, PathDerivatives(_ZERO, over_ground, qdd, qjerk, _ZERO)
    )
    r = min(1.0, speed / u0 - 1.0)
    blend = r * r * (3.0 - 2.0 * r)
    crab = blend * (own.in_current - own.in_still_water)
    crab_rate = blend * (rv.w - r0.w)
    crab_accel = blend * (rv.dw - r0.dw)
    h = 0.5 * dt * dt
    return HeadingTarget(
        still.theta + crab,
        still.omega + crab_rate,
        still.domega + crab_accel,
        (crab, crab_rate, crab_accel),
        blend,
        (rv.w, r0.w),
        OwnHeading(own.in_current + dt * rv.w + h * rv.dw,
                   own.in_still_water + dt * r0.w + h * r0.dw),
    )


_ZERO: Vec2 = (0.0, 0.0)


@kernel
def _forward(theta: float, v: Vec2) -> float:
    """The component of v along the heading theta."""
    return math.cos(theta) * v[0] + math.sin(theta) * v[1]


class JerkFilter(NamedTuple):
    """Memory of the published jerk estimate: last q'' (NaN: none yet) and the filtered jerk."""

    last_qdd: Vec3
    jerk: Vec3


JERK_FILTER_START = JerkFilter((math.nan, math.nan, math.nan), (0.0, 0.0, 0.0))


@kernel
def update_jerk(mem: JerkFilter, qdd: Vec3, dt: float, time_constant: float) -> JerkFilter:
    """Backward difference of q'' over the last step, through a first-order low-pass."""
    last = mem.last_qdd
    if math.isnan(last[0]):
        return JerkFilter(qdd, mem.jerk)
    g = dt / (time_constant + dt)
    j1, j2, j3 = mem.jerk
    a1, a2, a3 = qdd
    b1, b2, b3 = last
    return JerkFilter(
        qdd,
        (
            j1 + g * ((a1 - b1) / dt - j1),
            j2 + g * ((a2 - b2) / dt - j2),
            j3 + g * ((a3 - b3) / dt - j3),
        ),
    )
