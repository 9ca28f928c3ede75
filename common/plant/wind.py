"""Wind in the map frame, and the force it puts on a hull above the waterline.

The wind is a mean speed and a direction, plus seeded gusts. The direction is where the air
blows TOWARDS, measured like theta and like the current (current.py): from +x,
counter-clockwise, in degrees. (Weather reports give where the wind comes FROM; that is this
direction plus 180 degrees.)

The hull sees only the relative wind: with the wind's velocity in the body frame
[u_w, v_w] = R(psi)^T V_w and the velocity over ground [u, v],
    u_rw = u - u_w,  v_rw = v - v_w,  V_rw^2 = u_rw^2 + v_rw^2,  gamma_rw = -atan2(v_rw, u_rw)
and the force is Fossen's coefficient model for ships (Fossen, Handbook of Marine Craft
Hydrodynamics and Motion Control, 2nd ed., Wiley 2021, ch. 10, wind forces and moments):
    tau_wind = 1/2 rho_a V_rw^2 [C_X(gamma_rw) A_F, C_Y(gamma_rw) A_L, C_N(gamma_rw) A_L L_oa]
    C_X = -c_x cos(gamma_rw),  C_Y = c_y sin(gamma_rw),  C_N = c_n sin(2 gamma_rw)
with c_x in [0.50, 0.90], c_y in [0.70, 0.95], c_n in [0.05, 0.20] for ships. gamma_rw = 0 is
a head wind (air coming over the bow): C_X = -c_x pushes the vessel astern. The formulas hold
unchanged in this x-forward, y-left, z-up frame as in Fossen's NED body frame: mirroring y
flips gamma_rw, sin(gamma_rw), sin(2 gamma_rw), Y and N together. c_n > 0 turns the bow away
from a wind on the bow (the centre of pressure lies forward of midships for bow winds), as in
Blendermann's C_N, which Fossen's MSS toolbox states in the same signs.

Gusts are a sum of sinusoids of seeded random frequency and phase, like RandomDisturbance
(disturbance.py): defined for every t, the same in every process, and bounded, since the
amplitudes of the components add up to the bound.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import NamedTuple

from flotilla.common.kernel import kernel
from flotilla.common.plant.current import Vec2
from flotilla.common.plant.model import Vec3, VesselState

RHO_AIR = 1.225  # kg/m^3, the ISA sea-level density
CX_RANGE = (0.50, 0.90)  # Fossen's ranges for ships (ch. 10)
CY_RANGE = (0.70, 0.95)
CN_RANGE = (0.05, 0.20)


class Windage(NamedTuple):
    """What the wind sees of a hull: projected areas, length overall, Fossen's coefficients."""

    frontal_area_m2: float
    lateral_area_m2: float
    length_overall_m: float
    c_x: float
    c_y: float
    c_n: float


def _sum_of_sines(
    amplitude: float, freqs: tuple[float, ...], phases: tuple[float, ...], t: float
) -> float:
    if amplitude == 0.0 or not freqs:
        return 0.0
    total = sum(math.sin(2.0 * math.pi * f * t + p) for f, p in zip(freqs, phases, strict=True))
    return amplitude / len(freqs) * total


@dataclass(frozen=True, slots=True)
class Gusts:
    """|speed gust| <= speed_amplitude_m_s and |direction gust| <= direction_amplitude_deg."""

    speed_amplitude_m_s: float = 0.0
    direction_amplitude_deg: float = 0.0
    speed_frequencies_hz: tuple[float, ...] = ()
    speed_phases: tuple[float, ...] = ()
    direction_frequencies_hz: tuple[float, ...] = ()
    direction_phases: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not (self.speed_amplitude_m_s >= 0.0 and math.isfinite(self.speed_amplitude_m_s)):
            raise ValueError(
                f"gusts: speed_amplitude_m_s = {self.speed_amplitude_m_s!r} must be >= 0"
            )
        if not 0.0 <= self.direction_amplitude_deg < 180.0:
            raise ValueError(
                f"gusts: direction_amplitude_deg = {self.direction_amplitude_deg!r} must be in"
                " [0, 180)"
            )
        if len(self.speed_frequencies_hz) != len(self.speed_phases) or len(
            self.direction_frequencies_hz
        ) != len(self.direction_phases):
            raise ValueError("gusts: each frequency needs one phase")

    @staticmethod
    def seeded(
        speed_amplitude_m_s: float,
        direction_amplitude_deg: float,
        seed: int,
        vessel: int,
        components: int = 6,
        max_frequency_hz: float = 0.2,
    ) -> Gusts:
        """Deterministic in (seed, vessel): each vessel feels its own gusts, the same each run.
        Frequencies from 0.01 Hz (a gust lasting minutes) to max_frequency_hz."""
        rng = random.Random(f"flotilla-wind/{seed}/{vessel}")

        def draw() -> tuple[tuple[float, ...], tuple[float, ...]]:
            freqs = tuple(rng.uniform(0.01, max_frequency_hz) for _ in range(components))
            phases = tuple(rng.uniform(0.0, 2.0 * math.pi) for _ in range(components))
            return freqs, phases

        sf, sp = draw()
        df, dp = draw()
        return Gusts(speed_amplitude_m_s, direction_amplitude_deg, sf, sp, df, dp)

    def speed(self, t: float) -> float:
        return _sum_of_sines(
            self.speed_amplitude_m_s, self.speed_frequencies_hz, self.speed_phases, t
        )

    def direction_deg(self, t: float) -> float:
        return _sum_of_sines(
            self.direction_amplitude_deg, self.direction_frequencies_hz, self.direction_phases, t
        )


NO_GUSTS = Gusts()


@dataclass(frozen=True, slots=True)
class Wind:
    """speed_m_s towards towards_deg (map frame), plus gusts no stronger than the mean wind."""

    speed_m_s: float = 0.0
    towards_deg: float = 0.0
    gusts: Gusts = NO_GUSTS

    def __post_init__(self) -> None:
        if not (self.speed_m_s >= 0.0 and math.isfinite(self.speed_m_s)):
            raise ValueError(f"wind: speed_m_s = {self.speed_m_s!r} must be >= 0")
        if not math.isfinite(self.towards_deg):
            raise ValueError(f"wind: towards_deg = {self.towards_deg!r} must be finite")
        # a gust may lull the wind to calm but not turn it round
        if self.gusts.speed_amplitude_m_s > self.speed_m_s:
            raise ValueError(
                f"wind: gusts.speed_amplitude_m_s = {self.gusts.speed_amplitude_m_s!r} must be"
                f" <= speed_m_s = {self.speed_m_s!r}"
            )

    def velocity(self, t: float) -> Vec2:
        """V_w(t) in the map frame."""
        speed = self.speed_m_s + self.gusts.speed(t)
        if speed == 0.0:
            return (0.0, 0.0)
        direction = math.radians(self.towards_deg + self.gusts.direction_deg(t))
        return (speed * math.cos(direction), speed * math.sin(direction))


NO_WIND = Wind()  # still air: a hull moving through it still feels the air's resistance


@kernel
def wind_force(
    wind_velocity: Vec2, s: VesselState, windage: Windage, rho_air: float = RHO_AIR
) -> Vec3:
    """Body-frame [X, Y, N] of the wind on a hull moving at s, from the relative wind."""
    c = math.cos(s.theta)
    sn = math.sin(s.theta)
    u_w = c * wind_velocity[0] + sn * wind_velocity[1]
    v_w = -sn * wind_velocity[0] + c * wind_velocity[1]
    u_rw = s.vx - u_w
    v_rw = s.vy - v_w
    q = 0.5 * rho_air * (u_rw * u_rw + v_rw * v_rw)
    if q == 0.0:
        return (0.0, 0.0, 0.0)
    gamma = -math.atan2(v_rw, u_rw)
    lateral = q * windage.lateral_area_m2
    return (
        -q * windage.c_x * math.cos(gamma) * windage.frontal_area_m2,
        lateral * windage.c_y * math.sin(gamma),
        lateral * windage.c_n * math.sin(2.0 * gamma) * windage.length_overall_m,
    )
