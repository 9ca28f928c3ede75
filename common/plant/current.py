"""An ocean current in the map frame: uniform in space, steady or slowly swinging in time.

The hull (hull.py) sees the current only as its map-frame velocity V_c(t) = [Vx, Vy] and its
time derivative; what a vessel feels is the water's velocity relative to its own. The direction
is where the water flows TOWARDS, measured like theta: from +x, counter-clockwise, in degrees
(Fossen's u_c = V_c cos(beta_c - psi), v_c = V_c sin(beta_c - psi) with beta_c the direction of
the current's velocity vector; Fossen, Handbook of Marine Craft Hydrodynamics and Motion
Control, 2nd ed., Wiley 2021, ch. 10, ocean currents).

A variation is one slow sinusoid, a tidal stream in miniature:
    speed(t)     = speed (1 + a sin(2 pi t / period + phase))
    direction(t) = towards + b sin(2 pi t / period + phase)
with a < 1 so that the speed never reverses, and b in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec2 = tuple[float, float]


@dataclass(frozen=True, slots=True)
class CurrentVariation:
    """The slow swing of a current: speed fraction a in [0, 1), direction swing b (degrees)."""

    period_s: float
    speed_fraction: float = 0.0
    swing_deg: float = 0.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        if not (self.period_s > 0.0 and math.isfinite(self.period_s)):
            raise ValueError(f"current variation: period_s = {self.period_s!r} must be > 0")
        if not 0.0 <= self.speed_fraction < 1.0:
            raise ValueError(
                f"current variation: speed_fraction = {self.speed_fraction!r} must be in [0, 1)"
            )
        if not 0.0 <= self.swing_deg < 180.0:
            raise ValueError(
                f"current variation: swing_deg = {self.swing_deg!r} must be in [0, 180)"
            )
        if not math.isfinite(self.phase):
            raise ValueError(f"current variation: phase = {self.phase!r} must be finite")


@dataclass(frozen=True, slots=True)
class Current:
    """speed_m_s towards towards_deg (map frame), optionally varying; NO_CURRENT is still water."""

    speed_m_s: float = 0.0
    towards_deg: float = 0.0
    variation: CurrentVariation | None = None

    def __post_init__(self) -> None:
        if not (self.speed_m_s >= 0.0 and math.isfinite(self.speed_m_s)):
            raise ValueError(f"current: speed_m_s = {self.speed_m_s!r} must be >= 0")
        if not math.isfinite(self.towards_deg):
            raise ValueError(f"current: towards_deg = {self.towards_deg!r} must be finite")

    @property
    def peak_speed_m_s(self) -> float:
        """The largest speed the current reaches: what a vessel must be able to beat."""
        a = self.variation.speed_fraction if self.variation is not None else 0.0
        return self.speed_m_s * (1.0 + a)

    def velocity(self, t: float) -> Vec2:
        """V_c(t) = speed(t) [cos direction(t), sin direction(t)]."""
        speed, direction, _, _ = self._polar(t)
        return (speed * math.cos(direction), speed * math.sin(direction))

    def rate(self, t: float) -> Vec2:
        """dV_c/dt, analytic: speed' [cos, sin] + speed direction' [-sin, cos]."""
        speed, direction, speed_rate, turn_rate = self._polar(t)
        c = math.cos(direction)
        s = math.sin(direction)
        return (speed_rate * c - speed * turn_rate * s, speed_rate * s + speed * turn_rate * c)

    def _polar(self, t: float) -> tuple[float, float, float, float]:
        """speed, direction (rad) and their time derivatives at t."""
        direction = math.radians(self.towards_deg)
        v = self.variation
        if v is None or self.speed_m_s == 0.0:
            return self.speed_m_s, direction, 0.0, 0.0
        w = 2.0 * math.pi / v.period_s
        arg = w * t + v.phase
        sn = math.sin(arg)
        cs = math.cos(arg)
        b = math.radians(v.swing_deg)
        return (
            self.speed_m_s * (1.0 + v.speed_fraction * sn),
            direction + b * sn,
            self.speed_m_s * v.speed_fraction * w * cs,
            b * w * cs,
        )


NO_CURRENT = Current()
