"""The formation under network impairments (reference simulation = lockstep semantics)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from flotilla.common.formation.graph import LEADER, Formation
from flotilla.common.results.metrics import fleet_metrics
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario, with_network
from flotilla.common.simulation.fleet import simulate
from tests.conftest import scenario_data


def metrics(sc: Scenario):
    return fleet_metrics(sc.formation, simulate(sc), 0.1, 5.0)


def lags(formation: Formation, tau: float) -> dict[int, float]:
    """How far behind the leader each vessel steers when every link is tau late: a follower
    tracks the weighted mean of its neighbours' delayed poses, lag_i = tau + sum_j w_ij lag_j."""
    out = {LEADER: 0.0}
    for v in formation.followers:
        out[v] = tau + sum(e.weight * out[e.neighbour] for e in formation.in_edges[v])
    return out


def delay_bound(sc: Scenario, tau: float) -> dict[str, float]:
    """Steady edge error under a constant delay tau on the paper's circle: every vessel moves
    on a circle of radius r at rate w (a translate of the leader's), so two vessels whose lags
    differ by d are a chord 2 r sin(w d / 2) away from their desired offset."""
    r, w = sc.leader.path.radius, sc.leader.path.rate  # type: ignore[union-attr]
    lag = lags(sc.formation, tau)
    return {e.name: 2 * r * math.sin(w * abs(lag[e.follower] - lag[e.neighbour]) / 2)
            for e in sc.formation.edges}


def test_50ms_delay_converges_within_the_derived_bound(paper: Scenario) -> None:
    sc = with_network(paper, delay_ms=50)
    m = metrics(sc)
    bound = delay_bound(sc, 0.05)
    assert max(bound.values()) == pytest.approx(0.0655, abs=0.001)  # 4<-3: 1.5 tau behind
    assert m.converged
    for name, e in m.edges.items():
        # the delay, and nothing else, is the steady error: within 2 % (+0.5 mm) of the bound
        assert e.final_error_m <= 1.02 * bound[name] + 5e-4, name
        assert e.final_error_m >= 0.9 * bound[name], name


def test_compensation_removes_most_of_a_100ms_delay(paper: Scenario) -> None:
    without = metrics(with_network(paper, delay_ms=100))
    with_ = metrics(with_network(paper, delay_ms=100, compensate=True))
    assert without.final_error_m > 0.12
    assert with_.converged and with_.final_error_m < 0.02


@pytest.mark.parametrize("loss", [0.0, 0.3])
@pytest.mark.parametrize("delay_ms", [100.0, 200.0, 500.0])
def test_prediction_never_hurts_the_paper_s_fleet(
    paper: Scenario, delay_ms: float, loss: float
) -> None:
    """Each delay with and without 30 % loss (issue 21's table): compensated, the fleet
    converges to under 2 cm, and never ends further off than without compensation (the cubic
    Taylor expansion it replaced diverged at 500 ms, and at 100 ms with 30 % loss)."""
    without = metrics(with_network(paper, delay_ms=delay_ms, loss=loss, seed=0))
    with_ = metrics(with_network(paper, delay_ms=delay_ms, loss=loss, compensate=True, seed=0))
    assert with_.converged and with_.final_error_m < 0.02, with_
    assert with_.final_error_m <= without.final_error_m


@pytest.mark.parametrize("loss", [0.0, 0.3])
@pytest.mark.parametrize("jitter_ms", [0.0, 20.0])
def test_prediction_never_hurts_the_large_fleet(jitter_ms: float, loss: float) -> None:
    """large_fleet (14 vessels, 7 deep, a lemniscate whose turn rate passes through zero) at
    100 ms with and without 20 ms of jitter and 30 % loss (issue 21's table), its first 20 s
    (it settles by 13 s): compensated, it converges to under 5 cm (3-4 cm measured, as over
    the whole 40 s), where uncompensated it ends 14-25 cm off. The turning model of before,
    its jerk in place of the leader's and its yaw rate moved on by the followers' yaw inputs,
    ended 13-37 cm off over 40 s, worse than no compensation."""
    data = scenario_data("large_fleet")
    data["duration"] = 20.0
    fleet = parse_scenario(data)
    without, with_ = (
        metrics(with_network(fleet, 100.0, jitter_ms, loss, compensate=on, seed=0))
        for on in (False, True)
    )
    assert with_.converged and with_.final_error_m < 0.05, with_
    assert with_.final_error_m <= without.final_error_m


@pytest.mark.parametrize(
    ("label", "network"),
    [
        ("30% loss", {"loss": 0.3}),
        ("20 ms jitter", {"jitter": "uniform", "jitter_ms": 20.0}),
        ("bursts", {"burst": {"p_enter": 0.05, "p_exit": 0.3}}),
        ("duplicates and reordering", {"duplicate": 0.2, "reorder": 0.2, "reorder_ms": 30.0}),
        ("all at once", {"loss": 0.1, "jitter": "normal", "jitter_ms": 10.0,
                         "burst": {"p_enter": 0.02, "p_exit": 0.4}, "duplicate": 0.05}),
    ],
)
def test_impaired_links_still_converge_and_repeat(label: str, network: dict) -> None:
    data = copy.deepcopy(scenario_data("paper"))
    data["network"] = {**network, "seed": 11}
    sc = parse_scenario(data)
    rows = simulate(sc)
    m = fleet_metrics(sc.formation, rows, 0.1, 5.0)
    assert m.converged, (label, m.final_error_m)
    assert m.final_error_m < 0.05, label
    again = simulate(parse_scenario(data))
    assert [r.pose for r in again] == [r.pose for r in rows]  # same seed, same run
    data["network"]["seed"] = 12
    assert [r.pose for r in simulate(parse_scenario(data))] != [r.pose for r in rows]


def test_a_cut_off_vessel_is_held_then_rejoins() -> None:
    data = copy.deepcopy(scenario_data("paper"))
    # 40 s: the fleet settles again some 5 s after the cut ends, and the last edges to close
    # up (1 <- 0, 4 <- 2) are still within 2 cm of their slots at 30 s
    data["duration"] = 40.0
    data["fault"] = [{"vessel": 1, "kind": "cut", "at_s": 15.0, "duration_s": 3.0}]
    sc = parse_scenario(data)
    rows = simulate(sc)
    law = {(r.vessel, r.step): r.diagnostics.law for r in rows if r.diagnostics}
    # vessel 1 hears nothing from the leader: lost after 0.5 s, it holds until the cut ends
    assert law[(1, 1540)] == "sliding" and law[(1, 1560)] == "hold" and law[(1, 1790)] == "hold"
    assert law[(1, 1810)] == "sliding"
    # vessel 2 hears nothing from 1, and has no other neighbour: it holds too
    assert law[(2, 1560)] == "hold"
    # vessel 4 loses 2 only: re-weighted onto 3, it keeps steering
    assert law[(4, 1600)] == "sliding"
    m = fleet_metrics(sc.formation, rows, 0.1, 5.0)
    assert m.converged and m.final_error_m < 0.01  # rejoined by the end


def test_bad_network_values_name_the_key() -> None:
    from flotilla.common.scenario.table import ScenarioError

    for network, message in (
        ({"loss": 1.5}, r"network\.loss: 1.5 is out of range: must be within \[0, 1\]"),
        ({"jitter": "uniform"}, r"network\.jitter_ms: jitter 'uniform' needs jitter_ms > 0"),
        ({"link": [{"follower": 4, "neighbour": 1}]}, r"no edge 4<-1 in the graph"),
        ({"lost_after_s": 0.01}, r"network\.lost_after_s: must not be below stale_after_s"),
        ({"compensate": "yes"}, r"network\.compensate: expected true or false"),
    ):
        data = copy.deepcopy(scenario_data("paper"))
        data["network"] = network
        with pytest.raises(ScenarioError, match=message):
            parse_scenario(data)


def test_per_link_delay_only_affects_that_link(paper: Scenario) -> None:
    data = copy.deepcopy(scenario_data("paper"))
    data["network"] = {"link": [{"follower": 3, "neighbour": 0, "delay_ms": 100.0}]}
    sc = parse_scenario(data)
    m = metrics(sc)
    assert m.edges["3<-0"].final_error_m == pytest.approx(0.0874, abs=0.002)
    assert m.edges["1<-0"].final_error_m < 0.001
    assert np.isfinite(m.max_error_m)
