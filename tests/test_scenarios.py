"""The paper's claims and the bundled scenarios, through the reference simulation."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from flotilla.common.results.metrics import edge_series, fleet_metrics
from flotilla.common.scenario.montecarlo import PoseBox, draw_initial_poses
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario, with_initial_poses
from flotilla.common.simulation.batch import batch_tracks
from flotilla.common.simulation.fleet import simulate
from flotilla.common.wire.messages import StateMessage
from tests.conftest import scenario_data


def metrics(sc: Scenario, rows: list[StateMessage] | None = None):
    return fleet_metrics(sc.formation, rows if rows is not None else simulate(sc), 0.1, 5.0)


def test_paper_scenario_converges(paper: Scenario, paper_rows: list[StateMessage]) -> None:
    m = metrics(paper, paper_rows)
    assert m.converged
    for name, e in m.edges.items():
        assert e.settle_time_s is not None and e.settle_time_s < 15.0, name
        assert e.final_error_m < 0.01, name
    # the square is reached: every follower at its slot relative to the leader
    last = {r.vessel: r.pose for r in paper_rows if r.step == paper.steps}
    for v, slot in paper.formation.slots.items():
        rel = np.array(last[v][:2]) - np.array(last[0][:2])
        assert np.allclose(rel, slot, atol=0.01), v


def test_paper_equivalent_control_also_converges(paper: Scenario) -> None:
    gains = dataclasses.replace(paper.gains, equivalent_control="paper")
    m = metrics(dataclasses.replace(paper, gains=gains))
    assert m.converged and m.final_error_m < 0.01


def test_straight_line_converges_laterally_from_metres_beside_the_slots() -> None:
    sc = parse_scenario(scenario_data("straight_line"))
    rows = simulate(sc)
    leader0 = np.array(rows[0].pose[:2])
    for v, f in sc.followers.items():  # several metres from their slots, sideways
        lateral = f.initial.y - (leader0[1] + sc.formation.slots[v][1])
        assert abs(lateral) >= 2.5, v
    followers = [r for r in rows if r.vessel != 0]
    # hybrid but where a follower's neighbour (itself a follower) turns while it corrects
    assert sum(r.diagnostics.law == "hybrid" for r in followers) / len(followers) > 0.8
    m = metrics(sc, rows)
    assert m.converged
    for name, e in m.edges.items():
        assert e.final_error_m < 0.01, name


def test_the_papers_hybrid_law_leaves_the_lateral_error_on_a_straight_line() -> None:
    """kappa = 0 (the paper's law): z2 is uncontrolled, the along-track error alone vanishes."""
    sc = parse_scenario(scenario_data("straight_line"))
    sc = dataclasses.replace(sc, gains=dataclasses.replace(sc.gains, kappa=0.0, law_switch="own"))
    rows = simulate(sc)
    for s in edge_series(sc.formation, rows):
        assert s.position.max() <= 1.1 * s.position[0], s.name  # bounded
    last = {r.vessel: r.pose for r in rows if r.step == sc.steps}
    lateral = []
    for e in sc.formation.edges:
        dx = last[e.follower][0] - last[e.neighbour][0] - e.offset[0]
        assert abs(dx) < 0.01, e.name
        lateral.append(abs(last[e.follower][1] - last[e.neighbour][1] - e.offset[1]))
    assert max(lateral) > 1.0


def test_two_hundred_random_starts_on_a_straight_line_all_converge() -> None:
    """Monte Carlo on the straight leader path: positions anywhere in a 10 m box around the
    slots, headings within +-1 rad of the path's; a batch (common.simulation.batch), as
    `flotilla simulate --monte-carlo` runs it."""
    sc = parse_scenario(scenario_data("straight_line"))
    box = PoseBox(-5.0, 5.0, -5.0, 5.0, -1.0, 1.0)
    draws = [with_initial_poses(sc, d)
             for d in draw_initial_poses(sorted(sc.followers), box, seed=9, draws=200)]
    converged = [fleet_metrics(sc.formation, track, 0.1, 5.0).converged
                 for track in batch_tracks(draws)]
    assert sum(converged) == 200


DISTURBANCES = [
    {"kind": "constant", "value": [0.5, 0.0, 0.5]},
    {"kind": "sinusoidal", "amplitude": [0.5, 0.0, 0.5], "frequency_hz": 0.5},
    {"kind": "random", "bound": [0.5, 0.02, 0.5], "seed": 7},
]


@pytest.mark.parametrize("dist", DISTURBANCES, ids=[d["kind"] for d in DISTURBANCES])
def test_matched_disturbances_below_the_gains_still_converge(dist) -> None:
    data = copy.deepcopy(scenario_data("paper"))
    data["disturbance"] = dist  # Delta = 0.5 < k1 = k2 = 1
    sc = parse_scenario(data)
    m = metrics(sc)
    assert m.converged, m
    assert m.final_error_m < 0.05  # the boundary layer leaves s ~ phi Delta / k


def test_twenty_random_initial_conditions_all_converge(paper: Scenario) -> None:
    draws = draw_initial_poses(sorted(paper.followers), PoseBox(), seed=2020, draws=20)
    tracks = batch_tracks([with_initial_poses(paper, d) for d in draws])
    assert all(fleet_metrics(paper.formation, t, 0.1, 5.0).converged for t in tracks)


def test_draws_are_seeded(paper: Scenario) -> None:
    a = draw_initial_poses([1, 2], PoseBox(), seed=3, draws=2)
    assert a == draw_initial_poses([1, 2], PoseBox(), seed=3, draws=2)
    assert a != draw_initial_poses([1, 2], PoseBox(), seed=4, draws=2)


def test_large_fleet_converges() -> None:
    sc = parse_scenario(scenario_data("large_fleet"))
    assert len(sc.followers) >= 10
    assert any(len(sc.formation.in_edges[v]) == 2 for v in sc.followers)
    m = metrics(sc)
    assert m.converged and m.final_error_m < 0.01


def test_a_chain_twenty_deep_converges() -> None:
    data = copy.deepcopy(scenario_data("paper"))
    data["duration"] = 40.0
    data["follower"] = [
        {
            "id": i,
            "slot": [-1.5 * i, 0.0],
            "pose": [-1.5 * i + 0.5, 0.8 * (-1) ** i, 0.0],
            "neighbours": [i - 1],
        }
        for i in range(1, 21)
    ]
    sc = parse_scenario(data)
    assert sc.formation.depth(20) == 20
    m = metrics(sc)
    assert m.converged and m.final_error_m < 0.01
