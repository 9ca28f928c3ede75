"""The 3-DOF hull model (common/plant/hull.py): against independent matrix code, its own RK4
trajectories, eq. 1, a hand-computed current, drift, and passivity."""

import dataclasses
import math
import random

import numpy as np
import pytest

from flotilla.common.plant.current import Current, CurrentVariation
from flotilla.common.plant.disturbance import ConstantDisturbance, SinusoidalDisturbance
from flotilla.common.plant.environment import CALM, Environment
from flotilla.common.plant.hull import (
    Hull,
    from_params,
    hull_derivative,
    hull_rk4_step,
    nominal,
    top_speed,
)
from flotilla.common.plant.model import PAPER_PARAMS, VesselState, derivative, rk4_step
from flotilla.common.plant.vessel_types import CYBERSHIP2, PAPER, USV2M, VESSEL_TYPES
from flotilla.common.plant.wind import Gusts, Wind

# a coupled, nonlinear, passive hull unlike any bundled one
COUPLED = Hull(
    name="coupled",
    m11=3.0,
    m22=4.5,
    m23=0.4,
    m33=1.2,
    d11=2.0,
    d22=6.0,
    d23=0.7,
    d32=-0.3,
    d33=1.5,
    x_uu=-0.8,
    x_uuu=-0.3,
    y_vv=-4.0,
    y_rv=-0.5,
    y_vr=-0.6,
    y_rr=-0.2,
    n_vv=0.4,
    n_rv=0.1,
    n_vr=-0.05,
    n_rr=-0.9,
    length_m=0.8,
    beam_m=0.3,
    surge_force_max_n=6.0,
    yaw_moment_max_nm=1.0,
    frontal_area_m2=0.02,
    lateral_area_m2=0.06,
)
HULLS = [*VESSEL_TYPES.values(), COUPLED]
IDS = [h.name for h in HULLS]


def random_state(rng: random.Random, h: Hull) -> VesselState:
    u = top_speed(h)
    return VesselState(
        rng.uniform(-5, 5),
        rng.uniform(-5, 5),
        rng.uniform(-4, 4),
        rng.uniform(-0.5 * u, u),
        rng.uniform(-0.3 * u, 0.3 * u),
        rng.uniform(-1.0, 1.0),
    )


def matrix_derivative(h, s, force, moment, current, current_rate, wind, delta) -> np.ndarray:
    """M^-1 (tau + tau_wind - C(nu_r) nu_r - D(nu_r) nu_r) + nu_c' + delta, in matrices: the
    3-DOF case of Fossen's m2c for C, Skjetne et al.'s D(nu)."""
    psi = s.theta
    rot = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    nu = np.array([s.vx, s.vy, s.omega])
    nu_c = np.zeros(3)
    nu_c[:2] = rot.T @ np.array(current)
    nu_r = nu - nu_c
    m = np.array([[h.m11, 0, 0], [0, h.m22, h.m23], [0, h.m23, h.m33]])
    c = np.zeros((3, 3))
    c[0, 2] = -m[1, 1] * nu_r[1] - m[1, 2] * nu_r[2]
    c[1, 2] = m[0, 0] * nu_r[0]
    c[2, 0] = -c[0, 2]
    c[2, 1] = -c[1, 2]
    ur, vr, r = np.abs(nu_r)
    d = np.array(
        [
            [h.d11 - h.x_uu * ur - h.x_uuu * nu_r[0] ** 2, 0, 0],
            [0, h.d22 - h.y_vv * vr - h.y_rv * r, h.d23 - h.y_vr * vr - h.y_rr * r],
            [0, h.d32 - h.n_vv * vr - h.n_rv * r, h.d33 - h.n_vr * vr - h.n_rr * r],
        ]
    )
    tau = np.array([force, 0.0, moment]) + np.array(wind)
    nu_r_dot = np.linalg.solve(m, tau - c @ nu_r - d @ nu_r)
    skew = np.array([[0.0, -1.0], [1.0, 0.0]])  # R' = r R S
    nu_c_dot = np.zeros(3)
    nu_c_dot[:2] = (s.omega * rot @ skew).T @ np.array(current) + rot.T @ np.array(current_rate)
    eta_dot = np.zeros(3)
    eta_dot[:2] = rot @ nu[:2]
    eta_dot[2] = nu[2]
    return np.concatenate([eta_dot, nu_r_dot + nu_c_dot + np.array(delta)])


@pytest.mark.parametrize("h", HULLS, ids=IDS)
def test_derivative_matches_independent_matrix_code(h: Hull) -> None:
    rng = random.Random(f"matrix/{h.name}")
    for _ in range(200):
        s = random_state(rng, h)
        force = rng.uniform(-1, 1) * h.surge_force_max_n
        moment = rng.uniform(-1, 1) * h.yaw_moment_max_nm
        current = (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
        rate = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05))
        f, n = h.surge_force_max_n, h.yaw_moment_max_nm
        wind = (rng.uniform(-f, f), rng.uniform(-f, f), rng.uniform(-n, n))
        delta = (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1))
        got = np.array(hull_derivative(h, s, force, moment, current, rate, wind, delta))
        want = matrix_derivative(h, s, force, moment, current, rate, wind, delta)
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


def test_relative_form_equals_ground_form_for_a_constant_current() -> None:
    """Fossen's property on irrotational constant currents, checked on an independent split
    M = M_RB + M_A: M_RB nu' + C_RB(nu) nu + M_A nu_r' + C_A(nu_r) nu_r + D(nu_r) nu_r = tau,
    with C_RB in its velocity-dependent form (it depends on u and v, not only on r)."""
    m, xg, iz = 2.0, 0.1, 0.5
    a11, a22, a23, a33 = 0.3, 1.5, 0.2, 0.4
    h = dataclasses.replace(
        COUPLED, m11=m + a11, m22=m + a22, m23=m * xg + a23, m33=iz + a33, name="split"
    )
    m_rb = np.array([[m, 0, 0], [0, m, m * xg], [0, m * xg, iz]])
    m_a = np.array([[a11, 0, 0], [0, a22, a23], [0, a23, a33]])
    rng = random.Random("split")
    for _ in range(100):
        s = random_state(rng, h)
        current = (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
        force, moment = rng.uniform(-3, 3), rng.uniform(-1, 1)
        psi = s.theta
        rot = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
        nu = np.array([s.vx, s.vy, s.omega])
        u, v, r = nu
        nu_c = np.array([*(rot.T @ np.array(current)), 0.0])
        nu_r = nu - nu_c
        nu_c_dot = np.array([r * nu_c[1], -r * nu_c[0], 0.0])
        c_rb = np.array(
            [[0, 0, -m * (xg * r + v)], [0, 0, m * u], [m * (xg * r + v), -m * u, 0]]
        )
        urr, vrr, _ = nu_r
        c_a = np.array(
            [[0, 0, -a22 * vrr - a23 * r], [0, 0, a11 * urr], [a22 * vrr + a23 * r, -a11 * urr, 0]]
        )
        d = np.array(matrix_damping(h, nu_r))
        rhs = np.array([force, 0, moment]) - c_rb @ nu - c_a @ nu_r - d @ nu_r + m_a @ nu_c_dot
        nu_dot = np.linalg.solve(m_rb + m_a, rhs)
        got = hull_derivative(h, s, force, moment, current, (0.0, 0.0), (0, 0, 0), (0, 0, 0))
        np.testing.assert_allclose(got[3:], nu_dot, rtol=1e-10, atol=1e-10)


def matrix_damping(h: Hull, nu_r: np.ndarray) -> list[list[float]]:
    ur, vr, r = np.abs(nu_r)
    return [
        [h.d11 - h.x_uu * ur - h.x_uuu * nu_r[0] ** 2, 0, 0],
        [0, h.d22 - h.y_vv * vr - h.y_rv * r, h.d23 - h.y_vr * vr - h.y_rr * r],
        [0, h.d32 - h.n_vv * vr - h.n_rv * r, h.d33 - h.n_vr * vr - h.n_rr * r],
    ]


def busy_sea(h: Hull) -> Environment:
    return Environment(
        current=Current(0.3 * top_speed(h), 40.0, CurrentVariation(20.0, 0.5, 30.0, 0.3)),
        wind=Wind(8.0, 200.0, Gusts.seeded(3.0, 15.0, seed=4, vessel=1, max_frequency_hz=0.5)),
        disturbance=SinusoidalDisturbance((0.05, 0.03, 0.02), 0.2, (0.0, 1.0, 2.0)),
    )


@pytest.mark.parametrize("h", HULLS, ids=IDS)
def test_rk4_trajectory_moves_as_the_derivative_says(h: Hull) -> None:
    """Central differences of an RK4 trajectory are the derivative at its samples (O(dt^2))."""
    env = busy_sea(h)
    dt = 1e-3
    force, moment = 0.6 * h.surge_force_max_n, -0.3 * h.yaw_moment_max_nm
    s = VesselState(1.0, -2.0, 0.4, 0.5 * top_speed(h), 0.0, 0.2)
    states = [s]
    for k in range(3000):
        s = hull_rk4_step(h, s, force, moment, k * dt, dt, env)
        states.append(s)
    for k in range(1, 3000, 250):
        t = k * dt
        s = states[k]
        fd = (np.array(states[k + 1]) - np.array(states[k - 1])) / (2 * dt)
        want = hull_derivative(
            h,
            s,
            force,
            moment,
            env.current_velocity(t),
            env.current_rate(t),
            env.wind_force(h, t, s),
            env.delta(t),
        )
        scale = 1.0 + np.abs(want)
        assert np.all(np.abs(fd - np.array(want)) <= 1e-5 * scale), (k, fd, want)


def test_rk4_is_fourth_order() -> None:
    h, env = CYBERSHIP2, busy_sea(CYBERSHIP2)
    s0 = VesselState(0.0, 0.0, 0.3, 0.4, 0.05, 0.2)

    def run(dt: float, horizon: float = 4.0) -> np.ndarray:
        s = s0
        for k in range(round(horizon / dt)):
            s = hull_rk4_step(h, s, 1.5, -0.4, k * dt, dt, env)
        return np.array(s)

    ref = run(0.0025)
    e1 = np.abs(run(0.08) - ref).max()
    e2 = np.abs(run(0.04) - ref).max()
    assert 12.0 < e1 / e2 < 20.0  # 2^4 = 16


def test_without_coupling_it_is_eq_1() -> None:
    """m23 = d23 = d32 = 0, no nonlinear terms, no current or wind: eq. 1 with tau1 = force /
    m11 and tau2 = moment / m33, derivative and RK4 step alike."""
    h = from_params(
        PAPER_PARAMS,
        name="eq1",
        length_m=0.4,
        beam_m=0.2,
        surge_force_max_n=10.0,
        yaw_moment_max_nm=3.0,
        frontal_area_m2=0.01,
        lateral_area_m2=0.02,
    )
    assert nominal(h) == PAPER_PARAMS
    rng = random.Random("eq1")
    dist = SinusoidalDisturbance((0.2, 0.1, 0.3), 0.7, (0.1, 0.2, 0.3))
    env = Environment(disturbance=dist)
    for _ in range(500):
        s = random_state(rng, h)
        force, moment = rng.uniform(-8, 8), rng.uniform(-2, 2)
        t = rng.uniform(0, 50)
        delta = dist(t)
        got = hull_derivative(h, s, force, moment, (0.0, 0.0), (0.0, 0.0), (0, 0, 0), delta)
        want = derivative(PAPER_PARAMS, s, force / h.m11, moment / h.m33, delta)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        got_step = hull_rk4_step(h, s, force, moment, t, 0.01, env)
        want_step = rk4_step(PAPER_PARAMS, s, force / h.m11, moment / h.m33, t, 0.01, dist)
        np.testing.assert_allclose(got_step, want_step, rtol=0, atol=1e-12)
    # and along a trajectory
    s1 = s2 = VesselState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(1000):
        s1 = hull_rk4_step(h, s1, 4.0, 0.5, k * 0.01, 0.01, env)
        s2 = rk4_step(PAPER_PARAMS, s2, 4.0 / h.m11, 0.5 / h.m33, k * 0.01, 0.01, dist)
    np.testing.assert_allclose(s1, s2, rtol=0, atol=1e-10)


def test_current_by_hand() -> None:
    """The paper's hull at rest, heading 90 deg (along +y), in 0.1 m/s of current towards 0 deg
    (+x). In the body frame the current is nu_c = R(90)^T [0.1, 0, 0] = [0, -0.1, 0] (it comes
    in from the port side and leaves to starboard), so nu_r = nu - nu_c = [0, 0.1, 0]: through
    the water the hull moves sideways to port at 0.1 m/s. Sway damping then pushes it to
    starboard, with the current: v' = -d22 0.1 / m22 = -12.61 x 0.1 / 1.982 = -0.636226 m/s^2,
    which is +x on the map. No Coriolis (u_r = r = 0), no yaw (d32 = 0), no surge, and the pose
    does not move yet (the hull is at rest over ground)."""
    s = VesselState(0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
    d = hull_derivative(PAPER, s, 0.0, 0.0, (0.1, 0.0), (0.0, 0.0), (0, 0, 0), (0, 0, 0))
    assert d[:3] == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)
    assert d[3] == pytest.approx(0.0, abs=1e-15)
    assert d[4] == pytest.approx(-12.61 * 0.1 / 1.982, rel=1e-12)
    assert d[4] == pytest.approx(-0.636226, abs=1e-6)
    assert d[5] == pytest.approx(0.0, abs=1e-15)
    # CyberShip II the same way: sway v_r = 0.1 brings its nonlinear sway damping,
    # d22 = 0.88965 + 36.47287 x 0.1 = 4.537, and the yaw coupling d32 = -0.0313 - 3.95645 x 0.1
    # = -0.42695; force [0, -0.4537, 0.042695] through M^-1 (m23 = 1.0948)
    d = hull_derivative(CYBERSHIP2, s, 0.0, 0.0, (0.1, 0.0), (0.0, 0.0), (0, 0, 0), (0, 0, 0))
    fy, fn = -(0.88965 + 3.647287) * 0.1, (0.0313 + 0.395645) * 0.1
    det = 33.8 * 2.76 - 1.0948**2
    assert d[4] == pytest.approx((2.76 * fy - 1.0948 * fn) / det, rel=1e-12)
    assert d[5] == pytest.approx((33.8 * fn - 1.0948 * fy) / det, rel=1e-12)


@pytest.mark.parametrize(
    ("h", "horizon_s"),
    [(PAPER, 60.0), (CYBERSHIP2, 900.0), (USV2M, 60.0)],
    ids=["paper", "cybership2", "usv2m"],
)
def test_a_vessel_without_thrust_drifts_with_the_current(h: Hull, horizon_s: float) -> None:
    current = (0.2 * math.cos(math.radians(30)), 0.2 * math.sin(math.radians(30)))
    env = Environment(current=Current(0.2, 30.0))
    s = VesselState(0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
    dt = 0.05
    for k in range(round(horizon_s / dt)):
        s = hull_rk4_step(h, s, 0.0, 0.0, k * dt, dt, env)
    d = hull_derivative(h, s, 0.0, 0.0, current, (0.0, 0.0), (0, 0, 0), (0, 0, 0))
    assert d[0] == pytest.approx(current[0], abs=1e-4)
    assert d[1] == pytest.approx(current[1], abs=1e-4)
    assert s.omega == pytest.approx(0.0, abs=1e-4)


def kinetic_energy(h: Hull, s: VesselState) -> float:
    u, v, r = s.vx, s.vy, s.omega
    return 0.5 * (h.m11 * u * u + h.m22 * v * v + 2 * h.m23 * v * r + h.m33 * r * r)


@pytest.mark.parametrize("h", [PAPER, USV2M, COUPLED], ids=lambda h: h.name)
def test_a_passive_hull_left_alone_never_gains_energy(h: Hull) -> None:
    assert h.passive
    rng = random.Random(f"passive/{h.name}")
    for _ in range(10):
        s = random_state(rng, h)
        e = kinetic_energy(h, s)
        for k in range(400):
            s = hull_rk4_step(h, s, 0.0, 0.0, k * 0.01, 0.01, CALM)
            e_next = kinetic_energy(h, s)
            assert e_next <= e * (1 + 1e-12) + 1e-15
            e = e_next


def test_cybership2_can_gain_energy_unforced() -> None:
    """The identified CyberShip II damping is not passive (vessel_types.py): at v = 0.1 m/s,
    r = -0.19 rad/s through still water, nu^T D(nu) nu < 0, so dE/dt = -nu^T D nu > 0."""
    h = CYBERSHIP2
    assert not h.passive
    s = VesselState(0.0, 0.0, 0.0, 0.0, 0.1, -0.19)
    d = hull_derivative(h, s, 0.0, 0.0, (0.0, 0.0), (0.0, 0.0), (0, 0, 0), (0, 0, 0))
    m = np.array([[h.m11, 0, 0], [0, h.m22, h.m23], [0, h.m23, h.m33]])
    nu = np.array(s[3:])
    assert nu @ m @ np.array(d[3:]) > 0.0


@pytest.mark.parametrize("h", HULLS, ids=IDS)
def test_top_speed_balances_full_thrust(h: Hull) -> None:
    u = top_speed(h)
    s = VesselState(0.0, 0.0, 0.0, u, 0.0, 0.0)
    still = (0.0, 0.0)
    d = hull_derivative(h, s, h.surge_force_max_n, 0.0, still, still, (0, 0, 0), (0, 0, 0))
    assert d[3] == pytest.approx(0.0, abs=1e-12)
    assert d[0] == pytest.approx(u)


def test_a_constant_body_acceleration_is_added_as_in_eq_1() -> None:
    s = VesselState(0.0, 0.0, 0.2, 0.3, -0.1, 0.05)
    base = hull_derivative(USV2M, s, 10.0, 2.0, (0.1, 0.0), (0.0, 0.0), (0, 0, 0), (0, 0, 0))
    env = Environment(disturbance=ConstantDisturbance((0.1, -0.2, 0.3)))
    pushed = hull_derivative(
        USV2M, s, 10.0, 2.0, (0.1, 0.0), (0.0, 0.0), (0, 0, 0), env.delta(0.0)
    )
    np.testing.assert_allclose(np.subtract(pushed, base), (0, 0, 0, 0.1, -0.2, 0.3), atol=1e-15)
