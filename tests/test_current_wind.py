"""The current (common/plant/current.py), the wind (wind.py) and the environment that carries
them to a hull (environment.py)."""

import math

import numpy as np
import pytest

from flotilla.common.plant.current import NO_CURRENT, Current, CurrentVariation
from flotilla.common.plant.disturbance import ConstantDisturbance
from flotilla.common.plant.environment import CALM, Environment
from flotilla.common.plant.model import VesselState
from flotilla.common.plant.vessel_types import USV2M
from flotilla.common.plant.wind import (
    CN_RANGE,
    CX_RANGE,
    CY_RANGE,
    NO_WIND,
    RHO_AIR,
    Gusts,
    Wind,
    Windage,
    wind_force,
)

AT_REST = VesselState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
WINDAGE = Windage(
    frontal_area_m2=1.0, lateral_area_m2=2.0, length_overall_m=3.0, c_x=0.7, c_y=0.8, c_n=0.1
)


def test_a_steady_current_flows_towards_its_direction() -> None:
    c = Current(0.5, 90.0)
    assert c.velocity(12.0) == pytest.approx((0.0, 0.5), abs=1e-15)
    assert c.rate(12.0) == (0.0, 0.0)
    assert Current(0.2, 225.0).velocity(0.0) == pytest.approx(
        (-0.2 / math.sqrt(2), -0.2 / math.sqrt(2))
    )
    assert NO_CURRENT.velocity(3.0) == (0.0, 0.0)
    assert NO_CURRENT.rate(3.0) == (0.0, 0.0)


def test_a_varying_current_swings_and_its_rate_is_the_derivative() -> None:
    variation = CurrentVariation(period_s=60.0, speed_fraction=0.5, swing_deg=20.0, phase=0.7)
    c = Current(0.4, 30.0, variation)
    # at 2 pi t / period + phase = pi / 2 the speed and the direction are at their peaks
    t_peak = (math.pi / 2 - 0.7) * 60.0 / (2 * math.pi)
    v = c.velocity(t_peak)
    assert math.hypot(*v) == pytest.approx(0.6)
    assert math.degrees(math.atan2(v[1], v[0])) == pytest.approx(50.0)
    assert c.peak_speed_m_s == pytest.approx(0.6)
    h = 1e-4
    for t in np.linspace(0.0, 120.0, 37):
        fd = np.subtract(c.velocity(t + h), c.velocity(t - h)) / (2 * h)
        np.testing.assert_allclose(c.rate(t), fd, rtol=1e-6, atol=1e-10)
        assert 0.2 - 1e-12 <= math.hypot(*c.velocity(t)) <= 0.6 + 1e-12


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"speed_m_s": -0.1}, "speed_m_s"),
        ({"speed_m_s": math.nan}, "speed_m_s"),
        ({"towards_deg": math.inf}, "towards_deg"),
    ],
)
def test_a_bad_current_is_refused_in_one_line(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field) as e:
        Current(**kwargs)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"period_s": 0.0}, "period_s"),
        ({"period_s": 10.0, "speed_fraction": 1.0}, "speed_fraction"),
        ({"period_s": 10.0, "speed_fraction": -0.1}, "speed_fraction"),
        ({"period_s": 10.0, "swing_deg": 180.0}, "swing_deg"),
    ],
)
def test_a_bad_variation_is_refused_in_one_line(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field) as e:
        CurrentVariation(**kwargs)
    assert "\n" not in str(e.value)


def test_head_wind_by_hand() -> None:
    """10 m/s blowing towards 180 deg onto a hull at rest heading 0 deg: the air comes over the
    bow. Body wind u_w = -10, so u_rw = 0 - (-10) = 10, v_rw = 0, gamma_rw = 0, and
    X = -1/2 rho_a V^2 c_x A_F = -0.5 x 1.225 x 100 x 0.7 x 1.0 = -42.875 N (astern); Y = N = 0."""
    f = wind_force(Wind(10.0, 180.0).velocity(0.0), AT_REST, WINDAGE)
    assert f == pytest.approx((-42.875, 0.0, 0.0), abs=1e-12)


def test_beam_wind_by_hand() -> None:
    """10 m/s blowing towards 90 deg (+y: coming from the hull's starboard side, leaving to
    port) onto a hull at rest heading 0: v_w = 10, v_rw = -10, gamma_rw = -atan2(-10, 0) =
    90 deg, so Y = 1/2 rho_a V^2 c_y A_L = 61.25 x 0.8 x 2.0 = 98.0 N towards +y (downwind),
    X = -61.25 c_x cos 90 = 0 and N = 61.25 c_n sin 180 A_L L = 0."""
    f = wind_force(Wind(10.0, 90.0).velocity(0.0), AT_REST, WINDAGE)
    assert f == pytest.approx((0.0, 98.0, 0.0), abs=1e-12)
    # the same wind on a hull heading 90 deg is a wind from astern: pushed ahead, +c_x
    heading_north = VesselState(0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
    f = wind_force(Wind(10.0, 90.0).velocity(0.0), heading_north, WINDAGE)
    assert f == pytest.approx((42.875, 0.0, 0.0), abs=1e-12)


def test_a_wind_on_the_bow_pushes_downwind_and_turns_the_bow_away() -> None:
    """From 45 deg on the port bow (blowing towards -135 deg relative to the bow): gamma_rw = -45
    deg, Y = 61.25 c_y sin(-45) A_L < 0 (to starboard, downwind), N = 61.25 c_n sin(-90) A_L L
    = -36.75 N m (clockwise: the bow falls off to starboard, away from the wind)."""
    f = wind_force(Wind(10.0, -135.0).velocity(0.0), AT_REST, WINDAGE)
    q = 0.5 * RHO_AIR * 100.0
    assert f[0] == pytest.approx(-q * 0.7 * math.cos(math.radians(-45)) * 1.0)
    assert f[1] == pytest.approx(q * 0.8 * math.sin(math.radians(-45)) * 2.0)
    assert f[2] == pytest.approx(-36.75)


def test_still_air_resists_a_moving_hull() -> None:
    moving = VesselState(0.0, 0.0, 1.0, 3.0, 0.0, 0.0)
    f = wind_force(NO_WIND.velocity(0.0), moving, WINDAGE)
    assert f == pytest.approx((-0.5 * RHO_AIR * 9.0 * 0.7 * 1.0, 0.0, 0.0), abs=1e-12)
    # the same relative wind, whichever way the air and the hull move over ground
    f2 = wind_force(Wind(3.0, 180.0).velocity(0.0), AT_REST, WINDAGE)
    assert f2 == pytest.approx(f, abs=1e-12)


def test_fossens_coefficient_ranges() -> None:
    assert CX_RANGE == (0.50, 0.90)
    assert CY_RANGE == (0.70, 0.95)
    assert CN_RANGE == (0.05, 0.20)


def test_gusts_are_bounded_and_deterministic_per_seed_and_vessel() -> None:
    g = Gusts.seeded(2.0, 10.0, seed=7, vessel=3)
    assert g == Gusts.seeded(2.0, 10.0, seed=7, vessel=3)
    assert g != Gusts.seeded(2.0, 10.0, seed=7, vessel=4)
    assert g != Gusts.seeded(2.0, 10.0, seed=8, vessel=3)
    wind = Wind(5.0, 30.0, g)
    ts = np.linspace(0.0, 2000.0, 20001)
    speeds = np.array([g.speed(t) for t in ts])
    swings = np.array([g.direction_deg(t) for t in ts])
    assert np.abs(speeds).max() <= 2.0
    assert np.abs(swings).max() <= 10.0
    assert np.abs(speeds).max() > 0.8  # they do blow
    for t in ts[::500]:
        vx, vy = wind.velocity(t)
        assert math.hypot(vx, vy) == pytest.approx(5.0 + g.speed(t))
        heading = math.degrees(math.atan2(vy, vx))
        assert heading == pytest.approx(30.0 + g.direction_deg(t))
    assert wind.velocity(123.4) == Wind(5.0, 30.0, Gusts.seeded(2.0, 10.0, 7, 3)).velocity(123.4)


def test_a_bad_wind_is_refused_in_one_line() -> None:
    for make, field in [
        (lambda: Wind(-1.0), "speed_m_s"),
        (lambda: Wind(1.0, gusts=Gusts.seeded(2.0, 0.0, 1, 1)), "speed_amplitude_m_s"),
        (lambda: Gusts(speed_amplitude_m_s=-1.0), "speed_amplitude_m_s"),
        (lambda: Gusts(direction_amplitude_deg=200.0), "direction_amplitude_deg"),
    ]:
        with pytest.raises(ValueError, match=field) as e:
            make()
        assert "\n" not in str(e.value)


def test_the_environment_carries_its_parts() -> None:
    s = VesselState(0.0, 0.0, 0.3, 1.0, 0.1, 0.0)
    assert CALM.current_velocity(5.0) == (0.0, 0.0)
    assert CALM.current_rate(5.0) == (0.0, 0.0)
    assert CALM.wind_force(USV2M, 5.0, s) == (0.0, 0.0, 0.0)  # no air at all
    assert CALM.delta(5.0) == (0.0, 0.0, 0.0)
    env = Environment(
        current=Current(0.3, 10.0),
        wind=Wind(6.0, 250.0),
        disturbance=ConstantDisturbance((0.1, 0.0, -0.1)),
    )
    assert env.current_velocity(1.0) == Current(0.3, 10.0).velocity(1.0)
    assert env.wind_force(USV2M, 1.0, s) == wind_force(
        Wind(6.0, 250.0).velocity(1.0), s, USV2M.windage
    )
    assert env.delta(1.0) == (0.1, 0.0, -0.1)
    # still air is not no air: a moving hull feels it
    assert Environment(wind=NO_WIND).wind_force(USV2M, 0.0, s)[0] < 0.0
