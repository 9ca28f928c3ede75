"""Vessel model (eq. 1) and its fixed-step RK4 integrator.

Scalar floats and tuples instead of numpy: a vessel step is a few hundred flops, where numpy's
per-call overhead would dominate. The functions marked @kernel are part of the one kernel
(common.kernel): interpreted in a vessel process, compiled for the batch engine.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from flotilla.common.kernel import kernel

Vec3 = tuple[float, float, float]
DisturbanceFn = Callable[[float], Vec3]


class VesselParams(NamedTuple):
    """Inertia m11, m22, m33 and damping d11, d22, d33 of eq. 1 (all > 0)."""

    m11: float = 1.612
    m22: float = 1.982
    m33: float = 1.035
    d11: float = 1.436
    d22: float = 12.61
    d33: float = 0.864


PAPER_PARAMS = VesselParams()


class VesselState(NamedTuple):
    """Pose q = [x, y, theta] (inertial, theta unwrapped) and body velocity nu = [vx, vy, omega]."""

    x: float
    y: float
    theta: float
    vx: float
    vy: float
    omega: float

    @property
    def pose(self) -> Vec3:
        return (self.x, self.y, self.theta)


def no_disturbance(_t: float) -> Vec3:
    return (0.0, 0.0, 0.0)


@kernel
def derivative(
    p: VesselParams, s: VesselState, tau1: float, tau2: float, delta: Vec3
) -> tuple[float, float, float, float, float, float]:
    """Right-hand side of eq. 1: d/dt [x, y, theta, vx, vy, omega]."""
    m11, m22, m33, d11, d22, d33 = p
    _, _, th, vx, vy, w = s
    c = math.cos(th)
    sn = math.sin(th)
    return (
        vx * c - vy * sn,
        vx * sn + vy * c,
        w,
        (m22 / m11) * vy * w - (d11 / m11) * vx + delta[0] + tau1,
        -(m11 / m22) * vx * w - (d22 / m22) * vy + delta[1],
        ((m11 - m22) / m33) * vx * vy - (d33 / m33) * w + delta[2] + tau2,
    )


def rk4_step(
    p: VesselParams,
    s: VesselState,
    tau1: float,
    tau2: float,
    t: float,
    dt: float,
    disturbance: DisturbanceFn = no_disturbance,
) -> VesselState:
    """One classical RK4 step of eq. 1 over [t, t + dt] with the inputs held over the step.
    The two midpoint stages share one evaluation of the disturbance (a function of time)."""
    return rk4_stages(p, s, tau1, tau2, dt, disturbance(t), disturbance(t + 0.5 * dt),
                      disturbance(t + dt))


@kernel
def rk4_stages(
    p: VesselParams,
    s: VesselState,
    tau1: float,
    tau2: float,
    dt: float,
    delta1: Vec3,
    delta_half: Vec3,
    delta4: Vec3,
) -> VesselState:
    """rk4_step under the disturbance's values at the step's start, midpoint and end.

    Written out by hand, stage by stage: this is the hot loop of every simulation, and a
    helper per stage costs a call and a tuple each time.
    """
    m11, m22, m33, d11, d22, d33 = p
    ax = m22 / m11
    bx = d11 / m11
    ay = m11 / m22
    by = d22 / m22
    aw = (m11 - m22) / m33
    bw = d33 / m33
    cos, sin = math.cos, math.sin
    x, y, th, vx, vy, w = s
    h = 0.5 * dt
    dx1, dy1, dw1 = delta1
    dxh, dyh, dwh = delta_half
    dx4, dy4, dw4 = delta4

    c, sn = cos(th), sin(th)
    x1 = vx * c - vy * sn
    y1 = vx * sn + vy * c
    u1 = ax * vy * w - bx * vx + dx1 + tau1
    v1 = -ay * vx * w - by * vy + dy1
    r1 = aw * vx * vy - bw * w + dw1 + tau2

    th2, vx2, vy2, w2 = th + h * w, vx + h * u1, vy + h * v1, w + h * r1
    c, sn = cos(th2), sin(th2)
    x2 = vx2 * c - vy2 * sn
    y2 = vx2 * sn + vy2 * c
    u2 = ax * vy2 * w2 - bx * vx2 + dxh + tau1
    v2 = -ay * vx2 * w2 - by * vy2 + dyh
    r2 = aw * vx2 * vy2 - bw * w2 + dwh + tau2

    th3, vx3, vy3, w3 = th + h * w2, vx + h * u2, vy + h * v2, w + h * r2
    c, sn = cos(th3), sin(th3)
    x3 = vx3 * c - vy3 * sn
    y3 = vx3 * sn + vy3 * c
    u3 = ax * vy3 * w3 - bx * vx3 + dxh + tau1
    v3 = -ay * vx3 * w3 - by * vy3 + dyh
    r3 = aw * vx3 * vy3 - bw * w3 + dwh + tau2

    th4, vx4, vy4, w4 = th + dt * w3, vx + dt * u3, vy + dt * v3, w + dt * r3
    c, sn = cos(th4), sin(th4)
    x4 = vx4 * c - vy4 * sn
    y4 = vx4 * sn + vy4 * c
    u4 = ax * vy4 * w4 - bx * vx4 + dx4 + tau1
    v4 = -ay * vx4 * w4 - by * vy4 + dy4
    r4 = aw * vx4 * vy4 - bw * w4 + dw4 + tau2

    g = dt / 6.0
    return VesselState(
        x + g * (x1 + 2.0 * x2 + 2.0 * x3 + x4),
        y + g * (y1 + 2.0 * y2 + 2.0 * y3 + y4),
        th + g * (w + 2.0 * w2 + 2.0 * w3 + w4),
        vx + g * (u1 + 2.0 * u2 + 2.0 * u3 + u4),
        vy + g * (v1 + 2.0 * v2 + 2.0 * v3 + v4),
        w + g * (r1 + 2.0 * r2 + 2.0 * r3 + r4),
    )


def drift(
    p: VesselParams,
    s: VesselState,
    t: float,
    duration: float,
    dt: float,
    disturbance: DisturbanceFn = no_disturbance,
) -> VesselState:
    """The plant left to itself with no thrust for `duration` (a vessel whose computer is down)."""
    steps = max(0, round(duration / dt))
    for k in range(steps):
        s = rk4_step(p, s, 0.0, 0.0, t + k * dt, dt, disturbance)
    return s


def body_acceleration(
    p: VesselParams, s: VesselState, tau1: float, tau2: float, delta: Vec3
) -> Vec3:
    """Body-frame acceleration of the centre of mass a = [vx' - w vy, vy' + w vx, w'] (eq. 1)."""
    d = derivative(p, s, tau1, tau2, delta)
    return (d[3] - s.omega * s.vy, d[4] + s.omega * s.vx, d[5])


@kernel
def rotate(theta: float, v: Vec3) -> Vec3:
    """R(theta) v, eq. 6."""
    c = math.cos(theta)
    sn = math.sin(theta)
    return (c * v[0] - sn * v[1], sn * v[0] + c * v[1], v[2])


def inertial_velocity(s: VesselState) -> Vec3:
    """q' = R(theta) nu."""
    return rotate(s.theta, (s.vx, s.vy, s.omega))


def inertial_motion(
    p: VesselParams, s: VesselState, tau1: float, tau2: float, delta: Vec3
) -> tuple[Vec3, Vec3]:
    """q' = R(theta) nu and q'' = R(theta) a under eq. 1: the same numbers as
    inertial_velocity(s) and rotate(theta, body_acceleration(...))."""
    return motion_of(s, derivative(p, s, tau1, tau2, delta))


@kernel
def motion_of(
    s: VesselState, d: tuple[float, float, float, float, float, float]
) -> tuple[Vec3, Vec3]:
    """q' and q'' from a plant's d/dt [x, y, theta, vx, vy, omega] at s, from one evaluation
    of the plant (its first three components are q'): what a vessel publishes of its own
    motion each step."""
    xd, yd, w, dvx, dvy, dw = d
    _, _, th, vx, vy, _ = s
    a1 = dvx - w * vy
    a2 = dvy + w * vx
    c = math.cos(th)
    sn = math.sin(th)
    return (xd, yd, w), (c * a1 - sn * a2, sn * a1 + c * a2, dw)
