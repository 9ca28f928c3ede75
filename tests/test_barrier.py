"""The look-ahead point and its barrier (common.safety.barrier) against finite differences
of eq. 1 integrated by RK4: (S1)-(S2) the point's motion, (S7) the clearance, and (S4) the
row, whose slack must be h'' + 2 gamma h' + gamma^2 h along the real motion."""

from __future__ import annotations

import math
import random

import pytest

from flotilla.common.plant.model import VesselParams, VesselState, rk4_step
from flotilla.common.safety.barrier import (
    CLEARANCE_EPS,
    barrier,
    barrier_row,
    contact_point,
    point_motion,
    vessel_clearance,
)
from flotilla.common.safety.sensing import Contact

P = VesselParams()
B = (0.2, -0.05)  # ahead, to starboard
H = 1e-3  # the finite differences' step (s)


def point(s: VesselState) -> tuple[float, float]:
    """(S1) written out here: the body-frame point b in the map frame."""
    c, sn = math.cos(s.theta), math.sin(s.theta)
    return (s.x + c * B[0] - sn * B[1], s.y + sn * B[0] + c * B[1])


def random_state(rng: random.Random) -> VesselState:
    return VesselState(rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-4, 4),
                       rng.uniform(-0.5, 1.5), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1))


def along(s: VesselState, tau1: float, tau2: float, t: float) -> VesselState:
    """The vessel t seconds on (t < 0: before), inputs held, eq. 1 by RK4 in small steps."""
    n = 20
    for _ in range(n):
        s = rk4_step(P, s, tau1, tau2, 0.0, t / n)
    return s


@pytest.mark.parametrize("seed", range(20))
def test_the_point_moves_as_s2_says(seed: int) -> None:
    rng = random.Random(seed)
    s, tau1, tau2 = random_state(rng), rng.uniform(-5, 5), rng.uniform(-2, 2)
    m = point_motion(P, s, *B)
    before, now, after = (point(along(s, tau1, tau2, t)) for t in (-H, 0.0, H))
    assert m.q == pytest.approx(now, abs=1e-12)
    for k in range(2):
        velocity = (after[k] - before[k]) / (2 * H)
        accel = (after[k] - 2 * now[k] + before[k]) / (H * H)
        row = (m.b_row1, m.b_row2)[k]
        assert m.qd[k] == pytest.approx(velocity, abs=1e-5)
        assert m.a[k] + row[0] * tau1 + row[1] * tau2 == pytest.approx(accel, abs=1e-4)


def test_the_input_matrix_is_invertible_by_the_lookahead() -> None:
    """det(R B) = b_x: the point is fully actuated (S2)."""
    m = point_motion(P, VesselState(0, 0, 0.7, 1, 0, 0), *B)
    det = m.b_row1[0] * m.b_row2[1] - m.b_row1[1] * m.b_row2[0]
    assert det == pytest.approx(B[0], rel=1e-12)


@pytest.mark.parametrize("dtheta", [0.0, 0.3, -1.2, 2.9, math.pi])
def test_the_clearance_bounds_the_points_offset_smoothly(dtheta: float) -> None:
    """(S7): D_q - D bounds |R b - R_j b| = 2 |b| |sin(dtheta / 2)| from above, by at most eps,
    and its slope and curvature are its derivatives."""
    b2 = B[0] ** 2 + B[1] ** 2
    c = vessel_clearance(0.5, b2, dtheta)
    offset = 2 * math.sqrt(b2) * abs(math.sin(dtheta / 2))
    assert offset <= c.value - 0.5 <= offset + CLEARANCE_EPS + 1e-12
    lo, hi = vessel_clearance(0.5, b2, dtheta - H), vessel_clearance(0.5, b2, dtheta + H)
    assert c.slope == pytest.approx((hi.value - lo.value) / (2 * H), abs=1e-6)
    assert c.curve == pytest.approx((hi.value - 2 * c.value + lo.value) / H**2, abs=1e-4)


def circling(c: Contact, t: float) -> Contact:
    """A vessel that holds its speed and turn rate, t seconds on: on a circle, its velocity
    along its heading (what contact_point assumes of a vessel that does not yield)."""
    speed = math.hypot(c.vx, c.vy)
    th = c.theta + c.omega * t
    if c.omega == 0:
        x, y = c.x + speed * math.cos(c.theta) * t, c.y + speed * math.sin(c.theta) * t
    else:
        r = speed / c.omega
        x = c.x + r * (math.sin(th) - math.sin(c.theta))
        y = c.y - r * (math.cos(th) - math.cos(c.theta))
    return c._replace(x=x, y=y, vx=speed * math.cos(th), vy=speed * math.sin(th), theta=th)


@pytest.mark.parametrize("seed", range(20))
def test_the_row_is_the_barrier_condition_along_the_motion(seed: int) -> None:
    """For a contact that does not yield (share 1), circling: the row's slack b - a . tau is
    h'' + 2 gamma h' + gamma^2 h, h = |q - q_j| - D_q(theta - theta_j), by finite differences
    of the two vessels' real motions."""
    rng = random.Random(100 + seed)
    s, tau1, tau2, gamma = random_state(rng), rng.uniform(-5, 5), rng.uniform(-2, 2), 3.0
    th = rng.uniform(-4, 4)
    speed = rng.uniform(0.1, 1.0)
    other = Contact(7, True, False, s.x + rng.uniform(1, 3), s.y + rng.uniform(-2, 2),
                    speed * math.cos(th), speed * math.sin(th), th, rng.uniform(-0.8, 0.8), 0.0,
                    0.0)
    b2 = B[0] ** 2 + B[1] ** 2

    def h(t: float) -> float:
        own, c = along(s, tau1, tau2, t), circling(other, t)
        q, _, _ = contact_point(c, *B)
        p = point(own)
        return (math.hypot(p[0] - q[0], p[1] - q[1])
                - vessel_clearance(0.5, b2, own.theta - c.theta).value)

    m = point_motion(P, s, *B)
    q, qd, qdd = contact_point(other, *B)
    clr = vessel_clearance(0.5, b2, s.theta - other.theta)
    a1, a2, b = barrier_row(m, q, qd, qdd, clr, s.omega - other.omega, 1.0, gamma)
    h0, h1, h2 = h(0.0), (h(H) - h(-H)) / (2 * H), (h(H) - 2 * h(0.0) + h(-H)) / H**2
    assert barrier(m, q, qd, clr, s.omega - other.omega) == pytest.approx((h0, h1), abs=1e-5)
    assert b - a1 * tau1 - a2 * tau2 == pytest.approx(h2 + 2 * gamma * h1 + gamma**2 * h0,
                                                       abs=2e-3)


def test_a_vessel_that_yields_is_assumed_no_acceleration() -> None:
    c = Contact(2, True, True, 1.0, 0.0, 0.5, 0.0, 0.0, 0.7, 0.0, 0.0)
    assert contact_point(c, *B)[2] == (0.0, 0.0)
    assert contact_point(c._replace(yields=False), *B)[2] != (0.0, 0.0)
