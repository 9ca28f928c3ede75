"""The safety filter (common.safety.filter) in closed loop on eq. 1: it keeps its contacts
clear, within the input limits, turns to starboard head on, does not make a vessel reverse,
falls back where nothing is feasible, and otherwise passes the controller's inputs on."""

from __future__ import annotations

import math
import random

import pytest

from flotilla.common.plant.model import VesselParams, VesselState, rk4_step
from flotilla.common.safety.filter import (
    FALLBACK,
    PASS,
    FilterParams,
    clearance,
    safety_filter,
)
from flotilla.common.safety.sensing import NO_NOISE, Contact, obstacle_contact, vessel_contact

P = VesselParams()
F = FilterParams(on=True)
LIMITS = (5.0, 2.0)
DT = 0.01


def cruise(s: VesselState, speed: float = 1.0) -> tuple[float, float]:
    """A nominal controller that drives straight ahead at `speed`, holding its heading."""
    return (P.d11 / P.m11 * speed + 2.0 * (speed - s.vx), -2.0 * s.omega)


def run(states: list[VesselState], obstacles: list[tuple[float, float, float]], seconds: float,
        f: FilterParams = F):
    """Every vessel cruising, each through its filter with every other (and each obstacle) as
    a contact sensed exactly at every step. Yields the states and outputs of each step."""
    for k in range(round(seconds / DT)):
        t = k * DT
        outs = []
        for i, s in enumerate(states):
            contacts: list[Contact] = [vessel_contact(j, True, o, t, NO_NOISE)
                                       for j, o in enumerate(states) if j != i]
            contacts += [obstacle_contact(n, x, y, r, t, NO_NOISE)
                         for n, (x, y, r) in enumerate(obstacles)]
            outs.append(safety_filter(P, f, *LIMITS, s, contacts, t, *cruise(s)))
        yield states, outs
        states = [rk4_step(P, s, o.tau1, o.tau2, t, DT) for s, o in zip(states, outs, strict=True)]


def distance(a: VesselState, b: VesselState) -> float:
    return math.hypot(a.x - b.x, a.y - b.y)


def test_off_or_alone_the_inputs_pass_on_unchanged() -> None:
    s = VesselState(0, 0, 0, 1, 0, 0)
    other = [vessel_contact(2, True, VesselState(0.6, 0, math.pi, 1, 0, 0), 0.0, NO_NOISE)]
    assert safety_filter(P, FilterParams(), *LIMITS, s, other, 0.0, 1.3, -0.2) == (
        1.3, -0.2, PASS, 0, safety_filter(P, F, *LIMITS, s, [], 0.0, 0.0, 0.0).binding)
    assert safety_filter(P, F, *LIMITS, s, [], 0.0, 1.3, -0.2)[:3] == (1.3, -0.2, PASS)


def test_head_on_both_turn_to_starboard_and_pass_port_to_port() -> None:
    a, b = VesselState(-4, 0, 0.0, 1, 0, 0), VesselState(4, 0, math.pi, 1, 0, 0)
    closest, first_turns, sides = math.inf, None, None
    for (sa, sb), outs in run([a, b], [], 8.0):
        d = distance(sa, sb)
        if first_turns is None and all(o.status != PASS for o in outs):
            first_turns = [o.tau2 for o in outs]
        if d < closest:
            closest = d
            # the other's side in each vessel's body frame: y > 0 is port
            sides = [-math.sin(s.theta) * (o.x - s.x) + math.cos(s.theta) * (o.y - s.y)
                     for s, o in ((sa, sb), (sb, sa))]
        assert all(abs(o.tau1) <= 5.0 + 1e-9 and abs(o.tau2) <= 2.0 + 1e-9 for o in outs)
    assert closest >= F.distance
    assert first_turns is not None and all(t < 0 for t in first_turns)  # starboard: clockwise
    assert sides is not None and all(y > 0 for y in sides)
    assert sb.x < sa.x  # they passed


@pytest.mark.parametrize("seed", range(25))
def test_two_vessels_on_colliding_courses_keep_the_safety_distance(seed: int) -> None:
    """Random encounters, each vessel aimed at the other's path: from a start outside each
    other's clearance, no step closer than the safety distance."""
    rng = random.Random(seed)
    a = VesselState(0, 0, rng.uniform(-0.5, 0.5), rng.uniform(0.3, 1.2), 0, 0)
    bearing = rng.uniform(-math.pi, math.pi)
    r = rng.uniform(3, 5)
    heading = bearing + math.pi + rng.uniform(-0.6, 0.6)  # towards the other, roughly
    b = VesselState(r * math.cos(bearing), r * math.sin(bearing), heading,
                    rng.uniform(0.3, 1.2), 0, 0)
    worst = min(distance(sa, sb) for (sa, sb), _ in run([a, b], [], 10.0))
    assert worst >= F.distance - 1e-3


def test_a_buoy_ahead_is_passed_clear_and_to_port() -> None:
    """A vessel cruising straight at a buoy goes round it, the buoy on its port side, never
    within its hull plus the margin of the buoy's edge, and never reversing."""
    buoy = (5.0, 0.02, 0.3)
    worst, least_surge, side = math.inf, math.inf, 0.0
    for (s,), _ in run([VesselState(0, 0, 0, 1, 0, 0)], [buoy], 12.0):
        gap = math.hypot(s.x - buoy[0], s.y - buoy[1]) - buoy[2]
        if gap < worst:
            worst, side = gap, -math.sin(s.theta) * (buoy[0] - s.x) + math.cos(s.theta) * (
                buoy[1] - s.y)
        least_surge = min(least_surge, s.vx)
    assert worst >= F.distance - F.hull_radius - 1e-3
    assert side > 0 and least_surge > 0.0
    assert s.x > buoy[0] + 1.0  # it went on past


def test_nothing_feasible_falls_back_within_the_limits() -> None:
    """Started between two buoys that both overlap it: no input keeps both clear; the least
    violation of the barriers, inside the input limits."""
    s = VesselState(0, 0, 0, 0.5, 0, 0)
    buoys = [obstacle_contact(n, 0.2, y, 0.3, 0.0, NO_NOISE) for n, y in enumerate((0.4, -0.4))]
    out = safety_filter(P, F, *LIMITS, s, buoys, 0.0, *cruise(s))
    assert out.status == FALLBACK
    assert abs(out.tau1) <= 5.0 + 1e-9 and abs(out.tau2) <= 2.0 + 1e-9


def test_a_stale_contact_is_given_a_wider_berth() -> None:
    """The clearance grows with a sample's age by a_max age^2 / 2 (and the sensor's margin)."""
    c = vessel_contact(2, True, VesselState(1.6, 0.3, math.pi, 1, 0, 0), 0.0, NO_NOISE)
    fresh, stale = clearance(F, c, 0.0, 0.0), clearance(F, c, 0.0, 0.3)
    assert stale.value - fresh.value == pytest.approx(0.5 * F.stale_accel * 0.09)
    noisy = clearance(F._replace(margin=0.04), c, 0.0, 0.0)
    assert noisy.value - fresh.value == pytest.approx(0.04)
