"""The time warp: a mission's speed along its course, as the course time phi(t).

The leader is at course.at(phi(t)) (course: the path's geometry, travelled at its nominal speed
when phi' = 1). A speed change, a hold and a resume change phi alone, never the geometry: the
rate r = phi' ramps from its value to the new one over a ramp of duration T, r being a
polynomial of degree 7 that matches r and its first three derivatives at both ends (phi is
then C4, and so is the position, by the chain rule below); from a steady rate the ramp is the
septic smoothstep of common.formation.changes. After its last ramp the rate is constant.

Chain rule (Faa di Bruno) for p(t) = c(phi(t)), c^(n) the course's derivatives at phi:
    p'    = c' r
    p''   = c'' r^2 + c' r'
    p'''  = c''' r^3 + 3 c'' r r' + c' r''
    p'''' = c'''' r^4 + 6 c''' r^2 r' + c'' (3 r'^2 + 4 r r'') + c' r'''

Stopping, and the heading at rest (eqs. 2-3). On a straight course along direction psi at speed
U(t) = |p'|, write the heading as theta = psi + e. Then vx0 = U cos e, vy0 = -U sin e, and the
path's acceleration U' along psi gives sin(theta) x'' - cos(theta) y'' = U' sin e, so eq. 2 reads

    theta' = e' = tan(e) (U'/U + d22/m22) / k,        k = m11/m22 - 1,

and sin e obeys d ln|sin e| / dt = (U'/U + d22/m22) / k, whence

    sin e(t) = sin e(t0) * (U(t)/U(t0))^(1/k) * exp((d22/m22) (t - t0) / k).

So e = 0 (the heading along the line) is invariant: a leader that comes to rest on a straight
course with its heading along it has theta' = 0 throughout, and its heading at rest is the
course's direction. Off it, with m22 > m11 (k < 0, the paper's vessel: 1/k = -5.4, and
(d22/m22)/k = -34 1/s) the drift decays at |d22/(m22 k)| while the speed falls slower than
d22/m22 relatively, and grows like U^(1/k) when it falls faster: at the very end of a ramp,
where U ~ (t_stop - t)^4. The two together scale a residual drift by
[(U0/U) exp(-(d22/m22) T)]^(1/|k|) over a ramp of T seconds from U0, which stays below 1 as
long as U > U0 exp(-(d22/m22) T): for the paper's vessel 1e-11 U0 after a ramp of 4 s, far
below reference.REST_SPEED, from which the heading is held (theta0' = 0, the limit above;
reference.leader_sample and advance_heading, for a path whose `rests` is True). At rest every
derivative of the path is exactly zero (r = 0), so sampling and advancing never raise. A hold
on a course that is not straight is straightened first (common.mission.course.straighten).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

Rates = tuple[float, float, float, float, float]
"""phi, r = phi', r', r'', r''' at one instant."""

_SMOOTHSTEP_PEAK = 35.0 / 16.0  # max of the septic smoothstep's slope: sigma'(1/2) = 140/64


def _horner1(c: tuple[float, ...], s: float) -> float:
    out = 0.0
    for k in c:
        out = out * s + k
    return out


@dataclass(frozen=True, slots=True)
class Ramp:
    """From `start` on, over `duration` s, the rate moves to `rate`; then it holds it.

    coefficients: phi and its derivatives 1..4 as polynomials in s = t - start (power basis,
    highest degree first); end: phi at start + duration."""

    start: float
    duration: float
    rate: float
    coefficients: tuple[tuple[float, ...], ...]
    end: float

    def rates(self, t: float) -> Rates:
        s = t - self.start
        if s >= self.duration:
            return (self.end + self.rate * (s - self.duration), self.rate, 0.0, 0.0, 0.0)
        c = self.coefficients
        return (_horner1(c[0], s), _horner1(c[1], s), _horner1(c[2], s), _horner1(c[3], s),
                _horner1(c[4], s))


def ramp(start: float, state: Rates, rate: float, duration: float) -> Ramp:
    """The ramp from `state` (phi, r, r', r'', r''' at `start`) to a steady `rate`."""
    from scipy.interpolate import BPoly, PPoly

    phi, r0, r1, r2, r3 = state
    bp = BPoly.from_derivatives([0.0, duration], [[r0, r1, r2, r3], [rate, 0.0, 0.0, 0.0]])
    position = PPoly.from_bernstein_basis(bp).antiderivative()
    position.c[-1, 0] += phi
    coefficients = tuple(
        tuple(float(x) for x in position.derivative(n).c[:, 0]) for n in range(5)
    )
    end = _horner1(coefficients[0], duration)
    return Ramp(start, duration, rate, coefficients, end)


@dataclass(frozen=True, slots=True)
class Warp:
    """phi(t): t itself before the first ramp, then each ramp from its start (ramps in time
    order, each from the state the warp had there)."""

    ramps: tuple[Ramp, ...] = ()

    def rates(self, t: float) -> Rates:
        ramps = self.ramps
        if not ramps or t < ramps[0].start:
            return (t, 1.0, 0.0, 0.0, 0.0)
        return ramps[bisect_right([r.start for r in ramps], t) - 1].rates(t)

    @property
    def final_rate(self) -> float:
        """The rate after the last ramp."""
        return self.ramps[-1].rate if self.ramps else 1.0

    @property
    def settled(self) -> float:
        """When the last ramp ends (-inf for the identity)."""
        return self.ramps[-1].start + self.ramps[-1].duration if self.ramps else -math.inf

    def cut(self, start: float) -> Warp:
        """This warp without the ramps that would start from `start` on (a command replaces
        what was planned after it)."""
        return Warp(tuple(r for r in self.ramps if r.start < start))

    def then(self, start: float, rate: float, duration: float) -> Warp:
        """This warp up to `start`, then a ramp from its state there to `rate` (ramps that
        would have started from then on are dropped: a new command replaces them)."""
        kept = tuple(r for r in self.ramps if r.start < start)
        return Warp((*kept, ramp(start, Warp(kept).rates(start), rate, duration)))

    def when(self, phi: float, t_from: float) -> float:
        """The first time from t_from at which the course time reaches phi (inf if never):
        phi(t) is nondecreasing, so bisection finds it, deterministically."""
        if self.rates(t_from)[0] >= phi:
            return t_from
        hi, step = t_from, 1.0
        for _ in range(64):
            hi = t_from + step
            if self.rates(hi)[0] >= phi:
                break
            step *= 2.0
        else:
            return math.inf
        lo = t_from
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if self.rates(mid)[0] >= phi:
                hi = mid
            else:
                lo = mid
        return hi


def ramp_duration(speed_change: float, top_speed: float, room: float, shortest: float) -> float:
    """How long a smoothstep ramp of the speed by `speed_change` must take (s).

    Along a straight course eq. 1's surge is vx' = tau1 - (d11/m11) vx, so the reference's
    tau1 = vx' + (d11/m11) vx; the smoothstep's acceleration peaks at 35/16 |dV| / T. `room`
    is what the surge limit leaves at the ramp's top speed, share * tau1_max - (d11/m11) V
    (plan.surge_room); the ramp takes at least `shortest`."""
    if room <= 0.0:
        return math.inf
    return max(shortest, _SMOOTHSTEP_PEAK * abs(speed_change) / room)


def stop_distance(rate: float, duration: float) -> float:
    """Course time a smoothstep stop from a steady `rate` covers: rate * T / 2 (the septic
    smoothstep is symmetric about its middle, so its mean is 1/2)."""
    return 0.5 * rate * duration
