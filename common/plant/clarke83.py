"""A linear maneuvering model from a hull's main dimensions: Clarke, Gedling and Hine (1983).

D. Clarke, P. Gedling and G. Hine, "The application of manoeuvring criteria in hull design
using linear theory", Trans. RINA 125 (1983), pp. 45-68: regressions of the linear sway and yaw
derivatives on L, B, T and C_b from rotating-arm and planar-motion model tests of monohull
ships. Fossen restates the formulas (Handbook of Marine Craft Hydrodynamics and Motion
Control, 2nd ed., Wiley 2021; `clarke83` in his Python Vehicle Simulator). With S = pi (T/L)^2,
the nondimensional derivatives (prime system I) are
    Y_v.' = -S (1 + 0.16 C_b B/T - 5.1 (B/L)^2)     Y_v' = -S (1 + 0.4 C_b B/T)
    Y_r.' = -S (0.67 B/L - 0.0033 (B/T)^2)          Y_r' = -S (-1/2 + 2.2 B/L - 0.08 B/T)
    N_v.' = -S (1.1 B/L - 0.041 B/T)                N_v' = -S (1/2 + 2.4 T/L)
    N_r.' = -S (1/12 + 0.017 C_b B/T - 0.33 B/L)    N_r' = -S (1/4 + 0.039 B/T - 0.56 B/L)
and dimensional by 1/2 rho L^(2+k) for the added masses and 1/2 rho L^(1+k) U for the
damping, k the number of yaw indices (Fossen 2021, Appendix D). Surge is not in Clarke et al.:
as Fossen does, X_u. = -0.1 m and X_u = -(m - X_u.) / T_surge for a chosen time constant.

The rigid body is the displaced water: m = rho C_b L B T, I_z = m (r_z^2 + x_g^2) about the
origin. The sway-yaw added mass is not symmetric in general (Y_r. != N_v.): M carries both
m23 = m x_g - Y_r. and m32 = m x_g - N_v.; hull.Hull takes their mean, as Fossen's m2c
symmetrizes M. The damping is that of one speed U (it is proportional to U, and zero at rest),
and it holds the whole linear hydrodynamic force at that speed, including the linearized
added-mass Coriolis (Munk) terms.

The regressions are for monohull ships (L/B about 4 to 8, B/T about 2 to 4): outside that
they can give a negative added mass, or a negative total inertia (clarke83_problems says).
"""

from __future__ import annotations

import math
from typing import NamedTuple

RHO_WATER = 1025.0  # kg/m^3, sea water, as Fossen's clarke83


class Clarke83(NamedTuple):
    """M = [[m11, 0, 0], [0, m22, m23], [0, m32, m33]], D = [[d11, 0, 0], [0, d22, d23],
    [0, d32, d33]] at the cruise speed, and the displaced mass and yaw inertia (SI units)."""

    mass_kg: float
    iz_kgm2: float
    m11: float
    m22: float
    m23: float
    m32: float
    m33: float
    d11: float
    d22: float
    d23: float
    d32: float
    d33: float


def clarke83(
    length: float,
    beam: float,
    draft: float,
    block_coefficient: float,
    cruise_speed: float,
    xg: float,
    r_z: float,
    *,
    surge_time_constant_s: float,
    rho: float = RHO_WATER,
) -> Clarke83:
    """The linear model of a hull L x B x T with block coefficient C_b at cruise speed U,
    centre of gravity x_g forward of the origin and yaw radius of gyration r_z."""
    for name, value in (
        ("length", length),
        ("beam", beam),
        ("draft", draft),
        ("block_coefficient", block_coefficient),
        ("cruise_speed", cruise_speed),
        ("r_z", r_z),
        ("surge_time_constant_s", surge_time_constant_s),
        ("rho", rho),
    ):
        if not (value > 0.0 and math.isfinite(value)):
            raise ValueError(f"clarke83: {name} = {value!r} must be > 0")
    if not math.isfinite(xg):
        raise ValueError(f"clarke83: xg = {xg!r} must be finite")
    el, b, t, cb, u = length, beam, draft, block_coefficient, cruise_speed
    m = rho * cb * el * b * t
    iz = m * r_z * r_z + m * xg * xg
    s = math.pi * (t / el) ** 2
    bl = b / el
    bt = b / t
    yvd = -s * (1.0 + 0.16 * cb * bt - 5.1 * bl * bl)
    yrd = -s * (0.67 * bl - 0.0033 * bt * bt)
    nvd = -s * (1.1 * bl - 0.041 * bt)
    nrd = -s * (1.0 / 12.0 + 0.017 * cb * bt - 0.33 * bl)
    yv = -s * (1.0 + 0.4 * cb * bt)
    yr = -s * (-0.5 + 2.2 * bl - 0.08 * bt)
    nv = -s * (0.5 + 2.4 * t / el)
    nr = -s * (0.25 + 0.039 * bt - 0.56 * bl)
    q = 0.5 * rho
    x_udot = -0.1 * m
    return Clarke83(
        mass_kg=m,
        iz_kgm2=iz,
        m11=m - x_udot,
        m22=m - q * el**3 * yvd,
        m23=m * xg - q * el**4 * yrd,
        m32=m * xg - q * el**4 * nvd,
        m33=iz - q * el**5 * nrd,
        d11=(m - x_udot) / surge_time_constant_s,
        d22=-q * el**2 * u * yv,
        d23=-q * el**3 * u * yr,
        d32=-q * el**3 * u * nv,
        d33=-q * el**4 * u * nr,
    )


def clarke83_problems(c: Clarke83) -> list[str]:
    """What is unphysical in a Clarke model, one line each: a total inertia or a diagonal
    damping that is not positive, or a sway-yaw inertia that is not positive definite."""
    out = [
        f"{name} = {getattr(c, name):.6g} must be > 0"
        for name in ("m11", "m22", "m33", "d11", "d22", "d33")
        if not getattr(c, name) > 0.0
    ]
    m23 = 0.5 * (c.m23 + c.m32)
    if not out and c.m22 * c.m33 - m23 * m23 <= 0.0:
        out.append(f"m23 = {m23:.6g}: the sway-yaw inertia is not positive definite")
    return out
