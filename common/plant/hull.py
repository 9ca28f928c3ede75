"""The 3-DOF maneuvering model in Fossen's relative-velocity form, with current and wind.

    eta' = R(psi) nu
    M nu_r' + C(nu_r) nu_r + D(nu_r) nu_r = tau + tau_wind,   nu_r = nu - nu_c

(Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, 2nd ed., Wiley 2021:
ch. 6, maneuvering theory, and ch. 10, ocean currents.) The state is eq. 1's VesselState: the
pose [x, y, psi] and the body velocity OVER GROUND nu = [u, v, r]. The hull sees the water
only through the current's map-frame velocity V_c = [Vx, Vy] and its rate; in the body frame
    nu_c = R(psi)^T [Vx, Vy, 0] = [u_c, v_c, 0]
    nu_c' = [r v_c, -r u_c, 0] + R(psi)^T [Vx', Vy', 0]
and nu' = nu_r' + nu_c'. For an irrotational constant current the form is exact: the rigid-body
Coriolis vector is linear in the linear velocity at a given r (it can be parametrized
independently of it), so M_RB nu' + C_RB(nu) nu = M_RB nu_r' + C_RB(nu_r) nu_r, Fossen's
property on irrotational constant currents; added mass and damping act on nu_r by nature. For a
slowly varying current M nu_c' is the Froude-Krylov and added-mass force of accelerating water
on a floating hull (displaced mass = mass): an approximation, good while the current's period is
long against the hull's time constants.

The model's matrices (surge, sway, yaw; M = M_RB + M_A symmetric):
    M   = [[m11, 0, 0], [0, m22, m23], [0, m23, m33]]   m11 = m - X_u',  m22 = m - Y_v',
                                                        m23 = m x_g - Y_r' (= m x_g - N_v'),
                                                        m33 = I_z - N_r'
    C(nu) nu = [-(m22 v + m23 r) r, m11 u r, (m22 v + m23 r) u - m11 u v]
               (C_RB + C_A for this M, skew-symmetric: Fossen 2021, ch. 3, and the 3-DOF
               case of m2c in his Python Vehicle Simulator)
    D(nu) = [[d11(u), 0, 0], [0, d22(v,r), d23(v,r)], [0, d32(v,r), d33(v,r)]]
with the linear part D_L (d11 = -X_u, d22 = -Y_v, d23 = -Y_r, d32 = -N_v, d33 = -N_r) and the
nonlinear terms of Skjetne, Smogeli and Fossen (2004), "A nonlinear ship manoeuvering model:
identification and adaptive control with experiments for a model ship", Modeling,
Identification and Control 25(1), the CyberShip II model, in their signs:
    d11(u)   = -X_u - X_|u|u |u| - X_uuu u^2
    d22(v,r) = -Y_v - Y_|v|v |v| - Y_|r|v |r|       d23(v,r) = -Y_r - Y_|v|r |v| - Y_|r|r |r|
    d32(v,r) = -N_v - N_|v|v |v| - N_|r|v |r|       d33(v,r) = -N_r - N_|v|r |v| - N_|r|r |r|
Sway has no actuator (underactuated): tau = [force, 0, moment]. delta is eq. 1's bounded
disturbance, a body acceleration added to nu'. With m23 = d23 = d32 = 0, no nonlinear terms,
no current and no wind, this is eq. 1 with tau1 = force / m11 and tau2 = moment / m33.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import NamedTuple, Protocol

from flotilla.common.kernel import kernel
from flotilla.common.plant.current import Vec2
from flotilla.common.plant.model import Vec3, VesselParams, VesselState
from flotilla.common.plant.wind import Windage, wind_force

Derivative = tuple[float, float, float, float, float, float]

# the middle of Fossen's ranges for ships (wind.py): the default where nothing better is known
DEFAULT_WIND_CX = 0.70
DEFAULT_WIND_CY = 0.825
DEFAULT_WIND_CN = 0.125


@dataclass(frozen=True, slots=True, kw_only=True)
class Hull:
    """One vessel type: inertia, damping, size, actuator limits, windage (SI units).

    m11, m22, m23, m33: M = M_RB + M_A (kg, kg m, kg m^2).
    d11, d22, d23, d32, d33: linear damping D_L (kg/s, kg m/s, kg m^2/s).
    x_uu ... n_rr: Skjetne et al.'s X_|u|u, X_uuu, Y_|v|v, Y_|r|v, Y_|v|r, Y_|r|r, N_|v|v,
        N_|r|v, N_|v|r, N_|r|r: hydrodynamic derivatives, negative where they damp.
    length_m: length overall (drawing, proximity, and L_oa of the wind moment); beam_m.
    surge_force_max_n, yaw_moment_max_nm: the actuators' limits, |force| and |moment|.
    frontal_area_m2, lateral_area_m2, wind_cx, wind_cy, wind_cn: windage (wind.py).
    cruise_speed_m_s: a typical transit speed through the water; 0 where none is given.
    """

    name: str
    m11: float
    m22: float
    m33: float
    d11: float
    d22: float
    d33: float
    length_m: float
    beam_m: float
    surge_force_max_n: float
    yaw_moment_max_nm: float
    frontal_area_m2: float
    lateral_area_m2: float
    m23: float = 0.0
    d23: float = 0.0
    d32: float = 0.0
    x_uu: float = 0.0
    x_uuu: float = 0.0
    y_vv: float = 0.0
    y_rv: float = 0.0
    y_vr: float = 0.0
    y_rr: float = 0.0
    n_vv: float = 0.0
    n_rv: float = 0.0
    n_vr: float = 0.0
    n_rr: float = 0.0
    wind_cx: float = DEFAULT_WIND_CX
    wind_cy: float = DEFAULT_WIND_CY
    wind_cn: float = DEFAULT_WIND_CN
    cruise_speed_m_s: float = 0.0

    def __post_init__(self) -> None:
        problems = hull_problems(self)
        if problems:
            raise ValueError(f"hull {self.name!r}: {problems[0]}")

    @property
    def windage(self) -> Windage:
        return Windage(
            self.frontal_area_m2,
            self.lateral_area_m2,
            self.length_m,
            self.wind_cx,
            self.wind_cy,
            self.wind_cn,
        )

    @property
    def passive(self) -> bool:
        """D_L + D_L^T > 0: unforced in still water, the kinetic energy 1/2 nu^T M nu cannot
        grow while the linear damping dominates (C is skew-symmetric and does no work), and at
        any speed if the only nonlinear terms are the self-damping x_uu, x_uuu, y_vv, n_rr."""
        return (
            self.d11 > 0.0
            and self.d22 > 0.0
            and 4.0 * self.d22 * self.d33 > (self.d23 + self.d32) ** 2
        )


_POSITIVE = (
    "m11",
    "m22",
    "m33",
    "d11",
    "d22",
    "d33",
    "length_m",
    "beam_m",
    "surge_force_max_n",
    "yaw_moment_max_nm",
    "frontal_area_m2",
    "lateral_area_m2",
)
# quadratic and cubic self-damping must damp (<= 0 in Skjetne's signs): d11(u) then grows with
# |u|, the steady top speed is unique, and a fast hull does not run away
_NOT_POSITIVE = ("x_uu", "x_uuu", "y_vv", "n_rr")


def hull_problems(h: Hull) -> list[str]:
    """What is physically wrong with h, one line each (empty: nothing).

    Required: every number finite; masses, diagonal damping, sizes, limits and areas > 0; M
    positive definite; the linear model stable at rest (the sway-yaw block of M^-1 D_L has
    eigenvalues with positive real parts). Not required: passivity (Hull.passive), which the
    identified CyberShip II model does not have (vessel_types.py).
    """
    out: list[str] = []
    for f in fields(h):
        value = getattr(h, f.name)
        if isinstance(value, float | int) and not math.isfinite(value):
            out.append(f"{f.name} = {value!r} must be finite")
    if out:
        return out
    out += [f"{n} = {getattr(h, n)!r} must be > 0" for n in _POSITIVE if not getattr(h, n) > 0.0]
    out += [f"{n} = {getattr(h, n)!r} must be <= 0" for n in _NOT_POSITIVE if getattr(h, n) > 0.0]
    for n in ("wind_cx", "wind_cy", "wind_cn", "cruise_speed_m_s"):
        if getattr(h, n) < 0.0:
            out.append(f"{n} = {getattr(h, n)!r} must be >= 0")
    if out:
        return out
    det_m = h.m22 * h.m33 - h.m23 * h.m23
    if det_m <= 0.0:
        out.append(
            f"m23 = {h.m23!r}: M is not positive definite (m22 m33 - m23^2 = {det_m:.6g} <= 0)"
        )
        return out
    det_d = h.d22 * h.d33 - h.d23 * h.d32
    trace = (h.m33 * h.d22 - h.m23 * (h.d23 + h.d32) + h.m22 * h.d33) / det_m
    if det_d <= 0.0 or trace <= 0.0:
        out.append(
            f"d23 = {h.d23!r}, d32 = {h.d32!r}: sway and yaw are unstable at rest"
            f" (det D = {det_d:.6g}, trace M^-1 D = {trace:.6g}; both must be > 0)"
        )
    if h.cruise_speed_m_s > 0.0 and h.cruise_speed_m_s > top_speed(h):
        out.append(
            f"cruise_speed_m_s = {h.cruise_speed_m_s!r} exceeds the top speed {top_speed(h):.6g}"
        )
    return out


def nominal(h: Hull) -> VesselParams:
    """The diagonal eq. 1 parameters a controller uses: the diagonals of M and D_L."""
    return VesselParams(h.m11, h.m22, h.m33, h.d11, h.d22, h.d33)


def as_eq1(h: Hull) -> Hull:
    """The hull with its couplings and nonlinear damping taken out: eq. 1 of its diagonal
    parameters, with its size, limits and windage."""
    return replace(h, **dict.fromkeys(_BEYOND_EQ1, 0.0))  # type: ignore[arg-type]


_BEYOND_EQ1 = ("m23", "d23", "d32", "x_uu", "x_uuu", "y_vv", "y_rv", "y_vr", "y_rr", "n_vv",
               "n_rv", "n_vr", "n_rr")


def from_params(
    p: VesselParams,
    *,
    name: str,
    length_m: float,
    beam_m: float,
    surge_force_max_n: float,
    yaw_moment_max_nm: float,
    frontal_area_m2: float,
    lateral_area_m2: float,
    cruise_speed_m_s: float = 0.0,
) -> Hull:
    """Eq. 1's model as a Hull: diagonal M and D, no coupling, no nonlinear damping."""
    return Hull(
        name=name,
        m11=p.m11,
        m22=p.m22,
        m33=p.m33,
        d11=p.d11,
        d22=p.d22,
        d33=p.d33,
        length_m=length_m,
        beam_m=beam_m,
        surge_force_max_n=surge_force_max_n,
        yaw_moment_max_nm=yaw_moment_max_nm,
        frontal_area_m2=frontal_area_m2,
        lateral_area_m2=lateral_area_m2,
        cruise_speed_m_s=cruise_speed_m_s,
    )


def top_speed(h: Hull) -> float:
    """The steady speed through the water at full surge force: d11(u) u = surge_force_max_n.

    d11(u) u = d11 u - X_|u|u u^2 - X_uuu u^3 is increasing and convex for u > 0 (X_|u|u,
    X_uuu <= 0), so Newton's method from the linear answer F / d11, which lies above the root,
    descends monotonically onto it.
    """
    f = h.surge_force_max_n
    u = f / h.d11
    if h.x_uu == 0.0 and h.x_uuu == 0.0:
        return u
    for _ in range(100):
        g = h.d11 * u - h.x_uu * u * u - h.x_uuu * u * u * u - f
        dg = h.d11 - 2.0 * h.x_uu * u - 3.0 * h.x_uuu * u * u
        step = g / dg
        u -= step
        if abs(step) <= 1e-15 * u:
            break
    return u


@kernel
def hull_derivative(
    h: Hull,
    s: VesselState,
    force: float,
    moment: float,
    current: Vec2,
    current_rate: Vec2,
    wind: Vec3,
    delta: Vec3,
) -> Derivative:
    """d/dt [x, y, psi, u, v, r]: the model above, with the current's map-frame velocity and
    rate, the wind's body-frame [X, Y, N] and eq. 1's body acceleration delta."""
    _, _, th, u, v, r = s
    c = math.cos(th)
    sn = math.sin(th)
    vx, vy = current
    ax, ay = current_rate
    u_c = c * vx + sn * vy
    v_c = -sn * vx + c * vy
    ur = u - u_c
    vr = v - v_c
    au = abs(ur)
    av = abs(vr)
    ar = abs(r)
    d11 = h.d11 - h.x_uu * au - h.x_uuu * ur * ur
    d22 = h.d22 - h.y_vv * av - h.y_rv * ar
    d23 = h.d23 - h.y_vr * av - h.y_rr * ar
    d32 = h.d32 - h.n_vv * av - h.n_rv * ar
    d33 = h.d33 - h.n_vr * av - h.n_rr * ar
    # the generalized force tau + tau_wind - C(nu_r) nu_r - D(nu_r) nu_r
    sway_momentum = h.m22 * vr + h.m23 * r
    fx = force + wind[0] + sway_momentum * r - d11 * ur
    fy = wind[1] - h.m11 * ur * r - d22 * vr - d23 * r
    fn = moment + wind[2] - (sway_momentum - h.m11 * vr) * ur - d32 * vr - d33 * r
    # M^-1: surge alone, sway and yaw by the 2x2 inverse
    det = h.m22 * h.m33 - h.m23 * h.m23
    return (
        u * c - v * sn,
        u * sn + v * c,
        r,
        fx / h.m11 + r * v_c + c * ax + sn * ay + delta[0],
        (h.m33 * fy - h.m23 * fn) / det - r * u_c - sn * ax + c * ay + delta[1],
        (h.m22 * fn - h.m23 * fy) / det + delta[2],
    )


class Surroundings(Protocol):
    """What a hull's integrator asks of its sea at time t (environment.Environment is one)."""

    def sea_at(self, t: float) -> SeaAt: ...


class SeaAt(NamedTuple):
    """A hull's sea at one instant: the current's map-frame velocity and rate, the wind's
    map-frame velocity (with_wind False: no air at all, as eq. 1 has it) and eq. 1's delta."""

    current: Vec2
    current_rate: Vec2
    wind: Vec2
    with_wind: bool
    rho_air: float
    delta: Vec3


def hull_rk4_step(
    h: Hull,
    s: VesselState,
    force: float,
    moment: float,
    t: float,
    dt: float,
    environment: Surroundings,
) -> VesselState:
    """One classical RK4 step over [t, t + dt] with force and moment held over the step.

    The sea is a function of time alone, so the two midpoint stages share one evaluation; the
    wind's force depends on the heading and velocity and is taken per stage."""
    e = environment
    return hull_rk4_stages(h, h.windage, s, force, moment, dt, e.sea_at(t),
                           e.sea_at(t + 0.5 * dt), e.sea_at(t + dt))


@kernel
def hull_derivative_in(
    h: Hull, windage: Windage, s: VesselState, force: float, moment: float, sea: SeaAt
) -> Derivative:
    """hull_derivative in the sea `sea`, the wind's force on the hull at s taken from it."""
    wind = wind_force(sea.wind, s, windage, sea.rho_air) if sea.with_wind else (0.0, 0.0, 0.0)
    return hull_derivative(h, s, force, moment, sea.current, sea.current_rate, wind, sea.delta)


@kernel
def hull_rk4_stages(
    h: Hull,
    windage: Windage,
    s: VesselState,
    force: float,
    moment: float,
    dt: float,
    sea1: SeaAt,
    sea_half: SeaAt,
    sea4: SeaAt,
) -> VesselState:
    """hull_rk4_step in the sea at the step's start, midpoint and end."""
    h2 = 0.5 * dt
    x, y, th, u, v, r = s
    k1 = hull_derivative_in(h, windage, s, force, moment, sea1)
    s2 = VesselState(x + h2 * k1[0], y + h2 * k1[1], th + h2 * k1[2], u + h2 * k1[3],
                     v + h2 * k1[4], r + h2 * k1[5])
    k2 = hull_derivative_in(h, windage, s2, force, moment, sea_half)
    s3 = VesselState(x + h2 * k2[0], y + h2 * k2[1], th + h2 * k2[2], u + h2 * k2[3],
                     v + h2 * k2[4], r + h2 * k2[5])
    k3 = hull_derivative_in(h, windage, s3, force, moment, sea_half)
    s4 = VesselState(x + dt * k3[0], y + dt * k3[1], th + dt * k3[2], u + dt * k3[3],
                     v + dt * k3[4], r + dt * k3[5])
    k4 = hull_derivative_in(h, windage, s4, force, moment, sea4)
    g = dt / 6.0
    return VesselState(
        x + g * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
        y + g * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
        th + g * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        u + g * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        v + g * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
        r + g * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
    )
