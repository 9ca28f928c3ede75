"""Vessel types and the sea in a scenario (common/scenario/sea.py), the estimate of the current
(common/control/disturbance_estimate.py), and the figures of docs/sea.md, shortened."""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from flotilla.common.control.controller import ControllerParams
from flotilla.common.control.disturbance_estimate import (
    NO_ESTIMATE,
    drift_in_current,
    sway_regressor,
    update_estimate,
)
from flotilla.common.plant.current import Current
from flotilla.common.plant.hull import top_speed
from flotilla.common.plant.model import PAPER_PARAMS
from flotilla.common.plant.plant import Eq1Plant, HullPlant
from flotilla.common.plant.plant_error import error_factors, perturbed
from flotilla.common.plant.vessel_types import CYBERSHIP2, PAPER, USV2M
from flotilla.common.results.metrics import fleet_metrics
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario, with_current
from flotilla.common.scenario.table import ScenarioError
from flotilla.common.simulation.fleet import simulate
from flotilla.common.simulation.vessels import follower_setup
from tests.conftest import scenario_data


def data_of(name: str, **top: Any) -> dict[str, Any]:
    d = copy.deepcopy(scenario_data(name))
    d.update(top)
    return d


def metrics(sc: Scenario):
    return fleet_metrics(sc.formation, simulate(sc), sc.metrics.tolerance_m,
                         sc.metrics.final_window_s)


# --- types ------------------------------------------------------------------------------------


def test_a_follower_without_a_type_is_the_model_vessel_on_eq1s_fast_path() -> None:
    sc = parse_scenario(scenario_data("paper"))
    assert all(f.hull is PAPER for f in sc.followers.values())
    setup = follower_setup(sc, 1)
    assert isinstance(setup.plant, Eq1Plant) and setup.gains == sc.gains
    assert setup.model == PAPER_PARAMS


def test_each_follower_gets_its_types_nominal_model_limits_and_gains() -> None:
    sc = parse_scenario(scenario_data("mixed_fleet"))
    types = {v: f.hull.name for v, f in sc.followers.items()}
    assert types == {1: "usv2m", 2: "cybership2", 3: "paper", 4: "usv2m"}
    cs2 = follower_setup(sc, 2)
    assert isinstance(cs2.plant, HullPlant) and cs2.plant.hull is CYBERSHIP2
    assert cs2.model == (25.8, 33.8, 2.76, CYBERSHIP2.d11, CYBERSHIP2.d22, CYBERSHIP2.d33)
    assert cs2.gains.tau1_max == pytest.approx(2.0 / 25.8)
    assert cs2.gains.tau2_max == pytest.approx(1.5 / 2.76)
    assert cs2.gains.kappa == 24.5 and cs2.gains.k2 == sc.gains.k2  # its own, over the fleet's
    usv = follower_setup(sc, 1)
    assert usv.gains.kappa == sc.gains.kappa == 1.0
    assert usv.gains.tau1_max == pytest.approx(USV2M.surge_force_max_n / USV2M.m11)


def test_a_scenario_type_starts_from_a_bundled_one() -> None:
    d = data_of("paper", vessel_types={"heavy": {"base": "usv2m", "m11": 110.0}})
    d["follower"][0]["type"] = "heavy"
    sc = parse_scenario(d)
    hull = sc.followers[1].hull
    assert (hull.name, hull.m11, hull.m22) == ("heavy", 110.0, USV2M.m22)


def test_the_plant_error_is_seeded_per_vessel_and_within_its_bound() -> None:
    a, b = error_factors(0.3, 7, 1), error_factors(0.3, 7, 2)
    assert a == error_factors(0.3, 7, 1) and a != b
    assert all(0.7 <= f <= 1.3 for f in (*a.values(), *b.values()))
    hull = perturbed(CYBERSHIP2, 0.3, 7, 1)
    assert hull.m11 == pytest.approx(CYBERSHIP2.m11 * a["m11"])
    assert hull.y_vv == pytest.approx(CYBERSHIP2.y_vv * a["y_vv"])
    assert hull.length_m == CYBERSHIP2.length_m  # the vessel's size is not the model's
    assert perturbed(CYBERSHIP2, 0.0, 7, 1) is CYBERSHIP2


@pytest.mark.parametrize(
    ("change", "key", "words"),
    [
        (lambda d: d["follower"][1].update(type="dinghy"), "follower[1].type",
         "unknown vessel type 'dinghy'"),
        (lambda d: d.update(vessel_types={"x": {"base": "usv2m", "m11": -3.0}}),
         "vessel_types.x.m11", "out of range"),
        (lambda d: d.update(vessel_types={"x": {"base": "usv2m", "m23": 500.0}}),
         "vessel_types.x", "m23"),
        (lambda d: d.update(vessel_types={"paper": {"m11": 2.0}}), "vessel_types.paper",
         "bundled type"),
        (lambda d: d.update(current={"speed": 6.0}), "current.speed",
         "faster than vessel 1 (paper) can make way against"),
        (lambda d: d.update(plant={"error": 0.95}), "plant.error", "out of range"),
        (lambda d: d.update(wind={"speed": 2.0, "gust_speed": 3.0}), "wind.gust_speed",
         "more than the mean wind"),
        (lambda d: d["controller"].update(dinghy={"k1": 2.0}), "controller.dinghy",
         "unknown vessel type"),
        (lambda d: d["controller"].update(paper={"tau1_max": 2.0}),
         "controller.paper.tau1_max", "its hull's"),
    ],
)
def test_bad_sea_and_types_are_refused_by_key(change, key: str, words: str) -> None:
    d = copy.deepcopy(scenario_data("paper"))
    change(d)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(d)
    assert err.value.key == key and words in err.value.problem, str(err.value)


def test_the_least_agile_type_decides_the_reference() -> None:
    survey = copy.deepcopy(scenario_data("survey"))
    survey["follower"][0]["type"] = "cybership2"
    with pytest.raises(ScenarioError) as err:  # 0.75 m/s: more than CyberShip II can make
        parse_scenario(survey)
    assert err.value.key == "leader" and "vessel 1 (cybership2)" in err.value.problem
    survey["leader"]["speed"] = 0.3  # slow enough, but its U-turns are too tight for it
    with pytest.raises(ScenarioError) as err:
        parse_scenario(survey)
    assert err.value.key == "leader.turn_radius"
    assert "vessel 1 (cybership2)" in err.value.problem and "2 N" in err.value.problem
    mixed = copy.deepcopy(scenario_data("mixed_fleet"))
    mixed["current"] = {"speed": 0.35}  # 0.3 m/s against 0.35 m/s: 0.65 m/s, more than 0.58
    with pytest.raises(ScenarioError) as err:
        parse_scenario(mixed)
    assert err.value.key == "leader" and f"{top_speed(CYBERSHIP2):.3g} m/s" in err.value.problem


# --- the estimate -----------------------------------------------------------------------------


def test_one_step_of_the_estimate_moves_it_along_the_sway_regressor_by_its_gain() -> None:
    """An independent computation of (C1): a vessel turning in a known current measures the
    sway acceleration (C0) gives; one step from no estimate moves the estimate along phi by
    g (phi . V) / |phi|^2, and an exact estimate stays put."""
    model, theta, nu, current = PAPER_PARAMS, 0.7, (0.8, -0.05, 0.9), (0.06, -0.08)
    m11, m22, _, _, d22, _ = model
    c, s = math.cos(theta), math.sin(theta)
    uc, vc = c * current[0] + s * current[1], -s * current[0] + c * current[1]
    ur, vr = nu[0] - uc, nu[1] - vc
    sway = -(m11 / m22) * ur * nu[2] - (d22 / m22) * vr - nu[2] * uc  # (C0) by hand
    accel = (0.0, sway, 0.0)
    dt, tc = 0.01, 1.0
    g = dt / (tc + dt)
    est = update_estimate(model, NO_ESTIMATE, theta, nu, (0.0, 0.0), accel, dt, tc)
    phi = np.array(sway_regressor(model, theta, nu[2]))
    want = g * (phi @ np.array(current)) / (phi @ phi) * phi
    assert est.current == pytest.approx(tuple(want), abs=1e-15)
    exact = NO_ESTIMATE._replace(current=current)
    fx, _, fw = drift_in_current(model, theta, nu, current)
    at_rest = update_estimate(model, exact, theta, nu, (0.1, 0.2),
                              (fx + 0.1, sway, fw + 0.2), dt, tc)
    assert at_rest.current == pytest.approx(current, abs=1e-15)
    assert abs(at_rest.surge) < 1e-15 and abs(at_rest.yaw) < 1e-15


def test_the_estimate_converges_to_the_unknown_current() -> None:
    """On the paper's circle, every follower's estimate ends within 2 mm/s of the current."""
    sc = parse_scenario(scenario_data("paper_current"))
    sc = dataclasses.replace(sc, sea=dataclasses.replace(sc.sea, wind=None))
    true = sc.sea.current.velocity(0.0)
    last = {m.vessel: m for m in simulate(sc) if m.diagnostics is not None}
    for v, m in last.items():
        d = m.diagnostics
        assert d is not None
        assert math.dist((d.current_x, d.current_y), true) < 2e-3, (v, d)


# --- the figures of docs/sea.md, shortened ----------------------------------------------------


@pytest.mark.parametrize("towards", range(0, 360, 45))
def test_the_default_law_holds_the_papers_fleet_in_a_current_from_anywhere(towards: int) -> None:
    paper = parse_scenario(scenario_data("paper"))
    sc = with_current(dataclasses.replace(paper, gains=ControllerParams()), Current(0.1, towards))
    m = metrics(sc)
    assert m.converged and m.final_error_m < 0.01, m


def test_the_papers_law_does_not() -> None:
    sc = with_current(parse_scenario(scenario_data("paper")), Current(0.1, 45.0))
    m = metrics(sc)
    assert not m.converged and m.final_error_m > 0.3, m


def test_paper_current_converges_in_current_and_wind() -> None:
    """The gusts (4 +- 2 m/s) leave some 1 cm: the estimate follows them with its 1 s lag."""
    m = metrics(parse_scenario(scenario_data("paper_current")))
    assert m.converged and m.final_error_m < 0.02, m


def test_the_mixed_fleet_settles_on_its_first_leg() -> None:
    """All three types, CyberShip II's full coupled plant under its diagonal controller among
    them: every edge under 1 cm over the last 10 s of the first 150 s (the first leg)."""
    d = data_of("mixed_fleet", duration=150.0)
    d["metrics"] = {"tolerance_m": 0.1, "final_window_s": 10.0}
    m = metrics(parse_scenario(d))
    assert m.converged and m.final_error_m < 0.01, m
