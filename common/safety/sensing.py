"""What a vessel senses of the vessels and obstacles around it, as a radar or AIS would.

At every sensing instant (each `period` steps; rate_hz of [sensing]) a vessel takes one sample
of every vessel and charted obstacle within range_m of it (a virtual leader is a reference,
not a hull: no one senses it; a real leader is a vessel, one that does not yield: its filter
is off): the contact's position and, for a
vessel, its velocity over ground, heading and turn rate (what an AIS report carries), each
position and velocity with its own seeded Gaussian noise, and each sample lost with probability
`dropout`, and known to the vessel latency_ms after its instant. Nothing beyond the range is
sensed. Between samples a contact is extrapolated at its
sensed velocity (Contact.at); a contact not sensed again for timeout_s is forgotten.

The filter (common.safety.filter) uses only differences of positions and velocities: what a
relative sensor measures, plus the vessel's own navigation. A sample is held as the contact's
map position because a vessel process hears its neighbours' presence in map coordinates, as an
AIS receiver does.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import NamedTuple

from flotilla.common.kernel import kernel
from flotilla.common.plant.model import VesselState

OBSTACLE = -1  # Contact.vessel of a charted obstacle


@dataclass(frozen=True, slots=True)
class SensingConfig:
    """[sensing]: range (m), rate (Hz), noise (standard deviations, m and m/s), the chance that
    a sample is lost, how long an unsensed contact is kept (s), the seed of the noise, and the
    latency (ms) after which a sample is known to the vessel (a radar's scan and tracking, an
    AIS report's way over the air)."""

    range_m: float = 5.0
    rate_hz: float = 10.0
    noise_m: float = 0.0
    noise_mps: float = 0.0
    dropout: float = 0.0
    timeout_s: float = 1.0
    seed: int = 0
    latency_ms: float = 0.0

    def period_steps(self, dt: float) -> int:
        """Steps between two sensing instants (at least one)."""
        return max(1, round(1.0 / (self.rate_hz * dt)))

    @property
    def noisy(self) -> bool:
        return self.noise_m > 0.0 or self.noise_mps > 0.0 or self.dropout > 0.0


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A charted static obstacle: a circle of radius_m about (x, y)."""

    x: float
    y: float
    radius_m: float


class Contact(NamedTuple):
    """One sensed vessel or obstacle as of its sample at time t (s): its map position, velocity
    over ground, heading and turn rate (zero for an obstacle), and the radius it needs beyond a
    vessel's own safety distance (an obstacle's radius; 0 for a vessel)."""

    ident: int  # the vessel's id, or OBSTACLE - k for obstacle k
    vessel: bool
    yields: bool  # whether it runs the same filter and takes its share (a follower)
    x: float
    y: float
    vx: float
    vy: float
    theta: float
    omega: float
    radius: float
    t: float


@kernel
def contact_at(c: Contact, now: float) -> Contact:
    """The contact extrapolated from its sample to `now` at its sensed velocity and turn rate."""
    h = now - c.t
    return Contact(c.ident, c.vessel, c.yields, c.x + h * c.vx, c.y + h * c.vy, c.vx, c.vy,
                   c.theta + h * c.omega, c.omega, c.radius, c.t)


@kernel
def vessel_contact(vessel: int, yields: bool, s: VesselState, t: float,
                   noise: tuple[float, float, float, float]) -> Contact:
    """Vessel `vessel` in state `s` as sensed at time t, with the sample's noise (dx, dy, dvx,
    dvy) added: its velocity over ground is R(theta) [vx, vy] (eq. 1's kinematics)."""
    c, sn = math.cos(s.theta), math.sin(s.theta)
    return Contact(vessel, True, yields, s.x + noise[0], s.y + noise[1],
                   c * s.vx - sn * s.vy + noise[2], sn * s.vx + c * s.vy + noise[3],
                   s.theta, s.omega, 0.0, t)


@kernel
def obstacle_contact(k: int, x: float, y: float, radius: float, t: float,
                     noise: tuple[float, float, float, float]) -> Contact:
    """Obstacle k as sensed at time t (its velocity sensed as the noise alone)."""
    return Contact(OBSTACLE - k, False, False, x + noise[0], y + noise[1], noise[2], noise[3],
                   0.0, 0.0, radius, t)


@kernel
def in_range(own: VesselState, x: float, y: float, radius: float, range_m: float) -> bool:
    """Whether a point (an obstacle's edge, radius > 0) is within the sensing range."""
    dx, dy = x - own.x, y - own.y
    return math.sqrt(dx * dx + dy * dy) - radius <= range_m


NO_NOISE = (0.0, 0.0, 0.0, 0.0)


def sample_noise(cfg: SensingConfig, observer: int, ident: int, instant: int
                 ) -> tuple[float, float, float, float] | None:
    """The noise of observer's sample of contact `ident` at sensing instant `instant` (dx, dy,
    dvx, dvy), or None where that sample is lost: the same in every process and engine."""
    if not cfg.noisy:
        return NO_NOISE
    rng = random.Random(f"flotilla-sensing/{cfg.seed}/{observer}/{ident}/{instant}")
    if rng.random() < cfg.dropout:
        return None
    return (rng.gauss(0.0, cfg.noise_m), rng.gauss(0.0, cfg.noise_m),
            rng.gauss(0.0, cfg.noise_mps), rng.gauss(0.0, cfg.noise_mps))
