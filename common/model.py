"""Vessel model (eq. 1) and its fixed-step RK4 integrator.

Scalar floats and tuples instead of numpy: a vessel step is a few hundred flops, where numpy's
per-call overhead would dominate and the reference simulation would not reach 100x real time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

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


def derivative(
    p: VesselParams, s: VesselState, tau1: float, tau2: float, delta: Vec3
) -> tuple[float, float, float, float, float, float]:
    """Right-hand side of eq. 1: d/dt [x, y, theta, vx, vy, omega]."""
    c = math.cos(s.theta)
    sn = math.sin(s.theta)
    vx, vy, w = s.vx, s.vy, s.omega
    return (
        vx * c - vy * sn,
        vx * sn + vy * c,
        w,
        (p.m22 / p.m11) * vy * w - (p.d11 / p.m11) * vx + delta[0] + tau1,
        -(p.m11 / p.m22) * vx * w - (p.d22 / p.m22) * vy + delta[1],
        ((p.m11 - p.m22) / p.m33) * vx * vy - (p.d33 / p.m33) * w + delta[2] + tau2,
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

    Written out by hand: this is the hot loop of every simulation.
    """
    ax = p.m22 / p.m11
    bx = p.d11 / p.m11
    ay = p.m11 / p.m22
    by = p.d22 / p.m22
    aw = (p.m11 - p.m22) / p.m33
    bw = p.d33 / p.m33
    cos, sin = math.cos, math.sin

    def f(th: float, vx: float, vy: float, w: float, tk: float) -> tuple[float, ...]:
        dx, dy, dw = disturbance(tk)
        c = cos(th)
        sn = sin(th)
        return (
            vx * c - vy * sn,
            vx * sn + vy * c,
            w,
            ax * vy * w - bx * vx + dx + tau1,
            -ay * vx * w - by * vy + dy,
            aw * vx * vy - bw * w + dw + tau2,
        )

    x, y, th, vx, vy, w = s
    h = 0.5 * dt
    k1 = f(th, vx, vy, w, t)
    k2 = f(th + h * k1[2], vx + h * k1[3], vy + h * k1[4], w + h * k1[5], t + h)
    k3 = f(th + h * k2[2], vx + h * k2[3], vy + h * k2[4], w + h * k2[5], t + h)
    k4 = f(th + dt * k3[2], vx + dt * k3[3], vy + dt * k3[4], w + dt * k3[5], t + dt)
    g = dt / 6.0
    return VesselState(
        x + g * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
        y + g * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
        th + g * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        vx + g * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        vy + g * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
        w + g * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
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


def rotate(theta: float, v: Vec3) -> Vec3:
    """R(theta) v, eq. 6."""
    c = math.cos(theta)
    sn = math.sin(theta)
    return (c * v[0] - sn * v[1], sn * v[0] + c * v[1], v[2])


def inertial_velocity(s: VesselState) -> Vec3:
    """q' = R(theta) nu."""
    return rotate(s.theta, (s.vx, s.vy, s.omega))
