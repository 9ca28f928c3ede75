"""One vessel's sea: the current, the wind and eq. 1's bounded disturbance, evaluated at t.

What hull.hull_rk4_step asks of its surroundings (hull.Surroundings): the current's map-frame
velocity and rate, the wind's body-frame force on a given hull in a given state, and delta.
Every part is a deterministic function of time (and of the state, for the wind), so every
process that steps a vessel feels the same sea at the same time.

wind = None leaves the air out altogether, as eq. 1 does: a hull's damping identified from runs
through still air holds whatever air resistance there was. A Wind, even wind.NO_WIND (still
air), brings Fossen's relative-wind force, which a moving hull feels as air resistance.
"""

from __future__ import annotations

from dataclasses import dataclass

from flotilla.common.plant.current import NO_CURRENT, Current, Vec2
from flotilla.common.plant.disturbance import Disturbance, NoDisturbance
from flotilla.common.plant.hull import Hull, SeaAt, Surroundings
from flotilla.common.plant.model import Vec3, VesselState
from flotilla.common.plant.wind import RHO_AIR, Wind, wind_force

NO_DISTURBANCE = NoDisturbance()


@dataclass(frozen=True, slots=True)
class Environment:
    current: Current = NO_CURRENT
    wind: Wind | None = None
    disturbance: Disturbance = NO_DISTURBANCE
    rho_air: float = RHO_AIR

    def current_velocity(self, t: float) -> Vec2:
        return self.current.velocity(t)

    def current_rate(self, t: float) -> Vec2:
        return self.current.rate(t)

    def wind_force(self, hull: Hull, t: float, s: VesselState) -> Vec3:
        if self.wind is None:
            return (0.0, 0.0, 0.0)
        return wind_force(self.wind.velocity(t), s, hull.windage, self.rho_air)

    def delta(self, t: float) -> Vec3:
        return self.disturbance(t)

    def sea_at(self, t: float) -> SeaAt:
        """Everything above at t, as values (hull.hull_rk4_stages takes them so)."""
        wind = (0.0, 0.0) if self.wind is None else self.wind.velocity(t)
        return SeaAt(self.current_velocity(t), self.current_rate(t), wind,
                     self.wind is not None, self.rho_air, self.delta(t))


CALM = Environment()
_CONFORMS: Surroundings = CALM  # mypy holds Environment to what hull_rk4_step asks of it
