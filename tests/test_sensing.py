"""What a vessel senses (common.safety.sensing, and Follower's sensor): range, noise, loss,
latency and timeout, the same draws in every process."""

from __future__ import annotations

import math
import statistics

import pytest

from flotilla.common.plant.model import VesselState
from flotilla.common.safety.sensing import (
    NO_NOISE,
    OBSTACLE,
    Contact,
    SensingConfig,
    contact_at,
    in_range,
    sample_noise,
    vessel_contact,
)
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.simulation.vessels import make_follower
from tests.conftest import scenario_data

AT_REST = VesselState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_a_vessel_is_sensed_with_its_velocity_over_ground() -> None:
    s = VesselState(1.0, 2.0, math.pi / 2, 0.5, 0.1, 0.2)
    c = vessel_contact(3, True, s, 4.0, NO_NOISE)
    assert (c.x, c.y, c.theta, c.omega, c.t) == (1.0, 2.0, math.pi / 2, 0.2, 4.0)
    assert (c.vx, c.vy) == pytest.approx((-0.1, 0.5))  # R(theta) [vx, vy]


def test_a_contact_is_extrapolated_at_its_sensed_velocity() -> None:
    c = Contact(2, True, True, 1.0, 1.0, 0.5, -0.25, 0.0, 0.1, 0.0, 10.0)
    later = contact_at(c, 10.4)
    assert (later.x, later.y, later.theta, later.t) == pytest.approx((1.2, 0.9, 0.04, 10.0))


def test_the_range_counts_to_an_obstacle_s_edge() -> None:
    assert in_range(AT_REST, 3.0, 4.0, 0.0, 5.0) and not in_range(AT_REST, 3.0, 4.1, 0.0, 5.0)
    assert in_range(AT_REST, 3.0, 4.1, 0.2, 5.0)


def test_noise_and_loss_are_seeded_and_as_configured() -> None:
    cfg = SensingConfig(noise_m=0.05, noise_mps=0.2, dropout=0.3, seed=4)
    draws = [sample_noise(cfg, 1, 2, k) for k in range(4000)]
    assert draws == [sample_noise(cfg, 1, 2, k) for k in range(4000)]  # the same everywhere
    assert draws != [sample_noise(cfg, 2, 1, k) for k in range(4000)]  # each link its own
    kept = [d for d in draws if d is not None]
    assert 1 - len(kept) / len(draws) == pytest.approx(0.3, abs=0.03)
    assert statistics.pstdev(d[0] for d in kept) == pytest.approx(0.05, rel=0.06)
    assert statistics.pstdev(d[3] for d in kept) == pytest.approx(0.2, rel=0.06)
    assert abs(statistics.fmean(d[1] for d in kept)) < 0.005
    assert sample_noise(SensingConfig(), 1, 2, 7) == NO_NOISE


def follower(**sensing: float):
    data = scenario_data("crossing")
    data["sensing"] = sensing
    data["obstacle"] = [{"center": [-3.0, 6.0], "radius_m": 0.5}]
    return make_follower(parse_scenario(data), 1)


def test_a_sample_is_known_after_the_latency_and_forgotten_after_the_timeout() -> None:
    f = follower(latency_ms=100.0, timeout_s=0.5)
    f.sense_vessel(2, VesselState(-2.0, 3.0, 0.0, 0.0, 0.0, 0.0), 0)
    assert f.sensed(0.09) == []
    assert [c.ident for c in f.sensed(0.1)] == [2]
    assert [c.ident for c in f.sensed(0.5)] == [2]  # its age counts from when it was taken
    assert f.sensed(0.51) == []


def test_out_of_range_the_contact_is_gone_and_the_leader_is_no_contact() -> None:
    f = follower()
    f.sense_vessel(2, VesselState(-2.0, 3.0, 0.0, 0.0, 0.0, 0.0), 0)
    f.sense_vessel(0, VesselState(-3.5, 3.0, 0.0, 0.0, 0.0, 0.0), 0)  # virtual: not a hull
    f.sense_obstacles(0)  # 3 m away, within the 5 m range
    assert [c.ident for c in f.sensed(0.0)] == [OBSTACLE, 2]
    f.sense_vessel(2, VesselState(4.0, 3.0, 0.0, 0.0, 0.0, 0.0), 10)  # 7 m away
    assert [c.ident for c in f.sensed(0.1)] == [OBSTACLE]


def test_a_lost_sample_keeps_the_last() -> None:
    f = follower(dropout=0.99)
    f.contacts[2] = Contact(2, True, True, -2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    lost = next(k for k in range(1, 100) if sample_noise(f.setup.sensing, 1, 2, k) is None)
    f.sense_vessel(2, VesselState(-2.5, 3.0, 0.0, 0.0, 0.0, 0.0), lost)
    assert f.contacts[2].x == -2.0


def test_only_a_sensing_instant_is_sensed_at() -> None:
    f = follower(rate_hz=5.0)
    assert [k for k in range(45) if f.senses_at(k)] == [0, 20, 40]
    data = scenario_data("paper")  # the paper's method: no filter, no sensing
    assert not make_follower(parse_scenario(data), 1).senses_at(0)
