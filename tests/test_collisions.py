"""The bundled encounters with the safety filter on (docs/safety.md): no pair of followers
closer than the safety distance, the formation still made; and without the filter, the same
fleets collide. Both engines: the compiled kernel runs the filter as the vessels do."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from flotilla.common.control import follower as follower_module
from flotilla.common.results.metrics import fleet_metrics
from flotilla.common.results.record import merge_tracks
from flotilla.common.scenario.montecarlo import PoseBox, draw_initial_poses
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario, with_initial_poses
from flotilla.common.simulation.batch import batch_tracks
from flotilla.common.simulation.fleet import simulate, simulate_records
from flotilla.common.wire.messages import StateMessage
from tests.cli_helpers import flotilla, variant
from tests.conftest import scenario_data

D = 0.5  # the bundled scenarios' safety distance


def scenario(name: str, **tables: Any) -> Scenario:
    data = scenario_data(name)
    for table, values in tables.items():
        if isinstance(values, dict):
            data.setdefault(table, {}).update(values)
        else:
            data[table] = values
    return parse_scenario(data, name)


def unfiltered(name: str) -> Scenario:
    return scenario(name, safety={"filter": False})


def closest_followers(sc: Scenario, msgs: list[StateMessage]) -> float:
    """The smallest distance between two followers over the run."""
    pose = merge_tracks([r.track for r in simulate_records(sc)]).pose[:, 1:, :2]
    del msgs
    d = np.linalg.norm(pose[:, :, None, :] - pose[:, None, :, :], axis=-1)
    n = d.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return float(d.min())


def by_step(msgs: list[StateMessage]) -> list[Mapping[int, StateMessage]]:
    out: dict[int, dict[int, StateMessage]] = {}
    for m in msgs:
        out.setdefault(m.step, {})[m.vessel] = m
    return [out[k] for k in sorted(out)]


def metrics(sc: Scenario, msgs: list[StateMessage]):
    m = sc.metrics
    return fleet_metrics(sc.formation, msgs, m.tolerance_m, m.final_window_s,
                         None if sc.schedule.static else sc.schedule)


@pytest.mark.parametrize("name", ["crossing", "head_on", "column_reversal"])
def test_without_the_filter_these_fleets_collide(name: str) -> None:
    sc = unfiltered(name)
    assert closest_followers(sc, simulate(sc)) < D


def test_crossing_keeps_clear_and_settles_within_a_third_more_time() -> None:
    sc, off = scenario("crossing"), unfiltered("crossing")
    on_msgs, off_msgs = simulate(sc), simulate(off)
    assert closest_followers(sc, on_msgs) >= D
    on, bare = metrics(sc, on_msgs), metrics(off, off_msgs)
    assert on.converged and on.final_error_m < 0.01
    assert on.settle_time_s <= 1.3 * bare.settle_time_s


def test_head_on_both_turn_to_starboard_pass_port_to_port_and_converge() -> None:
    sc = scenario("head_on")
    msgs = simulate(sc)
    steps = by_step(msgs)
    assert closest_followers(sc, msgs) >= D and metrics(sc, msgs).converged
    # the filter's change to the yaw input over the encounter: to starboard (clockwise)
    for v in (1, 2):
        turn = sum(s[v].diagnostics.safety_tau2 for s in steps[:1000])  # type: ignore[union-attr]
        assert turn < 0.0
    closest = min(steps, key=lambda s: math.dist(s[1].pose[:2], s[2].pose[:2]))
    for own, other in ((closest[1], closest[2]), (closest[2], closest[1])):
        th = own.pose[2]
        port = (-math.sin(th) * (other.pose[0] - own.pose[0])
                + math.cos(th) * (other.pose[1] - own.pose[1]))
        assert port > 0.0  # the other on its port side: port to port
        assert own.nu[0] > 0.0  # making way, not reversing


def test_a_column_reversed_into_an_echelon_keeps_clear() -> None:
    sc = scenario("column_reversal")
    msgs = simulate(sc)
    assert closest_followers(sc, msgs) >= D and metrics(sc, msgs).converged


def test_the_survey_clears_its_buoy_and_closes_up_after() -> None:
    sc = scenario("survey_buoy")
    (buoy,) = sc.safety.obstacles
    msgs = simulate(sc)
    m = metrics(sc, msgs)
    assert m.converged and m.final_error_m < 0.01
    clearance = min(math.dist(r.pose[:2], (buoy.x, buoy.y)) - buoy.radius_m
                    for r in msgs if r.vessel != 0)
    assert clearance >= D - sc.safety.hull_radius_m  # its hull and the margin from the edge
    blind = scenario("survey_buoy", safety={"filter": False})
    assert min(math.dist(r.pose[:2], (buoy.x, buoy.y)) - buoy.radius_m
               for r in simulate(blind) if r.vessel != 0) < 0.0  # over the buoy


def test_random_starts_in_a_small_box_keep_clear_and_converge() -> None:
    """Monte Carlo, 100 draws in a 4 m x 4 m box (crossing's fleet, 45 s): every draw
    converges; a draw that starts with every pair beyond the safety distance keeps them
    within 2 cm of it (docs/safety.md has the 200-draw figures)."""
    sc = scenario("crossing")
    sc = parse_scenario({**scenario_data("crossing"), "duration": 45.0}, "crossing")
    box = PoseBox(-2.0, 2.0, -2.0, 2.0, -math.pi, math.pi)
    draws = [with_initial_poses(sc, p)
             for p in draw_initial_poses(sorted(sc.followers), box, seed=0, draws=100)]
    clear, converged = [], 0
    for track in batch_tracks(draws):
        converged += fleet_metrics(sc.formation, track, 0.1, 5.0).converged
        p = track.pose[:, 1:, :2]
        d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)
        d[:, np.arange(4), np.arange(4)] = np.inf
        if d[0].min() >= D:
            clear.append(float(d.min()))
    assert converged == 100
    assert len(clear) > 50 and min(clear) >= D - 0.02


def test_the_estimate_is_given_the_inputs_the_filter_applied(monkeypatch: pytest.MonkeyPatch
                                                             ) -> None:
    """The current estimate reads the sway residual under the inputs the vessel applied, the
    filter's, not the controller's: it does not wind up against the filter."""
    seen: list[tuple[float, float, float, float]] = []
    measure = follower_module.measure

    def recording(model, gains, mem, tau1, tau2, d, dt, psi):  # type: ignore[no-untyped-def]
        seen.append((tau1, tau2, 0.0, 0.0))
        return measure(model, gains, mem, tau1, tau2, d, dt, psi)

    monkeypatch.setattr(follower_module, "measure", recording)
    sc = scenario("head_on", current={"speed": 0.05, "towards_deg": 60.0})
    msgs = [m for m in simulate(sc, "scalar") if m.vessel != 0]
    assert len(seen) == len(msgs)
    changed = 0
    for (tau1, tau2, _, _), m in zip(seen, msgs, strict=True):
        d = m.diagnostics
        assert d is not None and (tau1, tau2) == (d.tau1, d.tau2)
        changed += d.safety_tau1 != 0.0 or d.safety_tau2 != 0.0
    assert changed > 100


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"safety": {"hull_radius_m": 0.3, "safety_distance_m": 0.5}},
         "safety.safety_distance_m: 0.5 m is below two hull radii"),
        ({"sensing": {"range_m": 0.4}},
         "sensing.range_m: 0.4 m is shorter than the safety distance (0.5 m)"),
        ({"obstacle": [{"center": [-2.9, 3.0], "radius_m": 0.3}]},
         "obstacle[0]: vessel 1 starts on it"),
        ({"obstacle": [{"center": [0.0, 0.0]}]}, "obstacle[0].radius_m: missing value"),
        ({"sensing": {"dropout": 1.0}}, "sensing.dropout: 1 loses every sample"),
    ],
)
def test_a_safety_table_that_cannot_work_is_refused_in_one_line(
    tmp_path: Any, changes: dict[str, Any], message: str
) -> None:
    path = variant(tmp_path, "crossing", **changes)
    out = flotilla("simulate", str(path), "--out", str(tmp_path / "run"))
    assert out.returncode == 2
    (line,) = out.stderr.strip().splitlines()
    assert message in line, line
    assert not (tmp_path / "run").exists()
