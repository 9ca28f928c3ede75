"""A follower's estimate of what its model misses: the water current and the matched
disturbances (docs/method.md, section 7).

The estimator sees what the controller sees of the vessel itself: its heading (a compass), its
body velocity over ground (GNSS/INS), its acceleration (an IMU) and the inputs it applied. It
never sees a position, nor the current.

In a current V (map frame) the controller's model is eq. 1 in the velocity through the water,
nu_r = nu - nu_c with nu_c = R(theta)^T V (Fossen's relative-velocity form). Its unactuated
sway equation then differs from eq. 1 in still water by a term linear in the current:

    vy' - fy(nu) = (m11/m22 - 1) omega u_c + (d22/m22) v_c = phi . V,
    phi = R(theta) [(m11/m22 - 1) omega, d22/m22]                             (C1)

The current is read from the sway equation alone: it is the one no input reaches, the one the
heading must answer, while the surge equation would also read a thrust error or a surge
disturbance as a current and turn the heading to meet it. (C1) gives the component of V along
phi at each step; phi turns with the vessel, so in a turn the whole current is seen, and on a
straight leg the component across the track, the one that needs a heading. The estimate
follows the normalised gradient of (C1)'s squared error: a first-order low-pass of time
constant T along phi, in the map frame, where a current is constant and needs no lag to be
followed by a vessel that turns.

What is left of the surge and yaw equations' residuals, with the current estimate in the
model, is the matched disturbance b = [b_x, b_w] (the along-track current on a straight leg, a
thrust error, wind), low-passed with the same T (C2). The controller adds b to its model's
drift terms: the inputs, which reach those equations, cancel it.

Whatever else the sway model misses (a wrong mass or damping, wind) enters (C1) and is read as
an equivalent current: the estimate is what makes the model's sway right.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from flotilla.common.kernel import kernel
from flotilla.common.plant.model import Vec3, VesselParams

Vec2 = tuple[float, float]


class DisturbanceEstimate(NamedTuple):
    """The current V (map frame, m/s) and the matched accelerations b_x, b_w (C1, C2)."""

    current: Vec2 = (0.0, 0.0)
    surge: float = 0.0
    yaw: float = 0.0


NO_ESTIMATE = DisturbanceEstimate()


@kernel
def sway_regressor(model: VesselParams, theta: float, omega: float) -> Vec2:
    """phi of (C1): the sway residual is phi . V."""
    m11, m22, _, _, d22, _ = model
    pu, pv = (m11 / m22 - 1.0) * omega, d22 / m22
    c, s = math.cos(theta), math.sin(theta)
    return (c * pu - s * pv, s * pu + c * pv)


@kernel
def body_current(theta: float, current: Vec2) -> Vec2:
    """nu_c = R(theta)^T V: the current in the body frame, [u_c, v_c]."""
    c, s = math.cos(theta), math.sin(theta)
    return (c * current[0] + s * current[1], -s * current[0] + c * current[1])


@kernel
def drift_in_current(model: VesselParams, theta: float, nu: Vec3, current: Vec2) -> Vec3:
    """The drift terms [fx, fy, fw] of eq. 1 in the current: nu' = f + [tau1, 0, tau2] with
    f(nu) = eq. 1's drift at nu_r = nu - R^T V, plus nu_c' = [w v_c, -w u_c, 0]."""
    m11, m22, m33, d11, d22, d33 = model
    vx, vy, w = nu
    uc, vc = body_current(theta, current)
    ur, vr = vx - uc, vy - vc
    return (
        (m22 / m11) * vr * w - (d11 / m11) * ur + w * vc,
        -(m11 / m22) * ur * w - (d22 / m22) * vr - w * uc,
        ((m11 - m22) / m33) * ur * vr - (d33 / m33) * w,
    )


@kernel
def update_estimate(
    model: VesselParams,
    est: DisturbanceEstimate,
    theta: float,
    nu: Vec3,
    tau: Vec2,
    accel: Vec3,
    dt: float,
    time_constant: float,
    current: bool = True,
) -> DisturbanceEstimate:
    """The estimate after one step, from the step's measured nu' = accel under the applied
    inputs tau (time_constant 0: no estimate, the controller's model is eq. 1 in still water;
    current False: the matched disturbances alone, the water taken as still)."""
    if time_constant <= 0.0:
        return DisturbanceEstimate((0.0, 0.0), 0.0, 0.0)  # NO_ESTIMATE
    g = dt / (time_constant + dt)
    fx, fy, fw = drift_in_current(model, theta, nu, est.current)
    p1, p2 = sway_regressor(model, theta, nu[2])
    step = g * (accel[1] - fy) / (p1 * p1 + p2 * p2) if current else 0.0  # fy: phi . V
    return DisturbanceEstimate(
        (est.current[0] + step * p1, est.current[1] + step * p2),
        est.surge + g * (accel[0] - fx - tau[0] - est.surge),
        est.yaw + g * (accel[2] - fw - tau[1] - est.yaw),
    )
