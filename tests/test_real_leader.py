"""A real leader vessel ([leader] kind = "vessel", common.control.tracking): it tracks its
reference, in still water and in a current; the followers converge on what it actually does;
its plant is a vessel's; the scenario key is validated; the processes equal simulate."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flotilla.agents.vessel_log import read_stats
from flotilla.common.control.tracking import REFERENCE
from flotilla.common.formation.graph import LEADER
from flotilla.common.plant.model import VesselState
from flotilla.common.plant.plant import HullPlant
from flotilla.common.results.leader_tracking import leader_tracking
from flotilla.common.safety.filter import NO_CONTACT
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.scenario.table import ScenarioError
from flotilla.common.simulation.fleet import simulate
from flotilla.common.simulation.plan import unsupported
from flotilla.common.simulation.vessels import (
    LeaderStepper,
    follower_setup,
    leader_setup,
    make_follower,
    make_leader,
)
from flotilla.common.wire.messages import StateMessage
from flotilla.launch.results.files import (
    approach_document,
    run_approach,
    run_leader_tracking,
    run_metrics,
)
from flotilla.leader.vessel import VesselLeader
from tests.cli_helpers import flotilla, to_toml
from tests.conftest import scenario_data


def _with_leader(name: str, **leader: Any) -> dict[str, Any]:
    data = copy.deepcopy(scenario_data(name))
    data["leader"].update(leader)
    return data


def _real(name: str, **leader: Any) -> Scenario:
    return parse_scenario(_with_leader(name, kind="vessel", **leader), name)


def tracking_errors(sc: Scenario, rows: list[StateMessage]) -> tuple[np.ndarray, np.ndarray]:
    """t and |p_0 - p_r| of every step: vessel 0's recorded position against its reference,
    walked here on its own (LeaderStepper)."""
    ref, theta = LeaderStepper(sc), sc.leader.theta0
    t, err = [], []
    for m in (m for m in rows if m.vessel == LEADER):
        r = ref.message(m.step, theta)
        t.append(m.t)
        err.append(math.hypot(m.pose[0] - r.pose[0], m.pose[1] - r.pose[1]))
        theta = ref.next_heading(m.step, theta)
    return np.array(t), np.array(err)


@pytest.fixture(scope="module")
def current() -> tuple[Scenario, list[StateMessage]]:
    sc = parse_scenario(scenario_data("real_leader_current"), "real_leader_current")
    return sc, simulate(sc)


def test_the_virtual_leader_stays_the_default(paper: Scenario) -> None:
    assert paper.leader.kind == "virtual" and paper.leader.vessel is None
    assert unsupported(paper) is None  # still compiled


def test_in_still_water_the_leader_converges_on_its_reference_and_the_fleet_on_it() -> None:
    """From the paper's q0(0) = [0, 0, 0], 0.36 m off the circle's start (0.2, 0.3), at rest."""
    sc = _real("paper", pose=[0.0, 0.0, 0.0])
    rows = simulate(sc)
    t, err = tracking_errors(sc, rows)
    assert err[0] == pytest.approx(math.hypot(0.2, 0.3), abs=1e-9)
    assert err[t >= t[-1] - 5.0].max() < 1e-4  # eq. 1 exactly, a feasible reference
    m = run_metrics(sc, rows)
    assert m.converged and m.final_error_m < 0.005


def test_in_a_current_the_leader_tracks_its_reference_crabbing(
    current: tuple[Scenario, list[StateMessage]],
) -> None:
    sc, rows = current
    t, err = tracking_errors(sc, rows)
    last = t >= t[-1] - 5.0
    assert err.max() > 0.3 and err[last].max() < 0.01
    # its heading is not the reference's: the crab the estimated current asks for (C3)
    ref, theta, crab = LeaderStepper(sc), sc.leader.theta0, []
    for m in (m for m in rows if m.vessel == LEADER):
        r = ref.message(m.step, theta)
        theta = ref.next_heading(m.step, theta)
        assert m.diagnostics is not None
        if m.t >= t[-1] - 5.0:
            crab.append((math.remainder(m.pose[2] - r.pose[2], math.tau), m.diagnostics.crab))
    off = np.array(crab)
    assert np.abs(off[:, 0]).max() > 0.05  # a heading of its own...
    assert np.abs(off[:, 0] - off[:, 1]).max() < 0.02  # ...which is the crab it publishes


def test_the_results_measure_the_leaders_tracking_as_walked_here(
    current: tuple[Scenario, list[StateMessage]],
) -> None:
    """common.results.leader_tracking, what metrics.json's `leader_tracking` holds, is the
    error tracking_errors measures. Measured over the 30 s: 973 mm at the start, under the
    0.1 m tolerance from 4.49 s, 5.03 mm over the last 5 s."""
    sc, rows = current
    t, err = tracking_errors(sc, rows)
    got = leader_tracking(sc, rows)
    assert got is not None
    assert np.array_equal(got.series.t, t) and np.abs(got.series.position - err).max() < 1e-12
    m = got.metrics
    assert m == run_leader_tracking(sc, rows)
    assert m.final_error_m == pytest.approx(err[t >= t[-1] - 5.0 - 1e-9].max(), rel=1e-12)
    assert m.final_error_m < 0.006 and m.max_error_m == pytest.approx(err.max(), rel=1e-12)
    assert m.settle_time_s is not None and 4.0 < m.settle_time_s < 5.0


def test_in_a_current_the_followers_converge_on_the_real_leader(
    current: tuple[Scenario, list[StateMessage]],
) -> None:
    sc, rows = current
    m = run_metrics(sc, rows)
    assert m.converged and m.final_error_m < 0.02
    assert m.settle_time_s is not None and m.settle_time_s < 25.0


def test_the_followers_hear_the_leaders_actual_state_not_the_reference() -> None:
    """Follower 1's view holds, as vessel 0's message, the leader's plant state of that step
    (its q' is R(theta) nu of it), not the reference, while the leader converges on it."""
    sc = _real("paper", pose=[0.0, 0.0, 0.0])
    leader, follower = make_leader(sc), make_follower(sc, 1)
    ref, theta = LeaderStepper(sc), sc.leader.theta0
    for k in range(200):
        state = leader.follower.mem.state
        m = leader.message(k)
        assert (m.vessel, m.pose, m.nu) == (LEADER, state[:3], state[3:])
        c, s = math.cos(state.theta), math.sin(state.theta)
        assert m.qd[0] == pytest.approx(c * state.vx - s * state.vy, abs=1e-12)
        assert m.qd[1] == pytest.approx(s * state.vx + c * state.vy, abs=1e-12)
        r = ref.message(k, theta)
        assert math.hypot(m.pose[0] - r.pose[0], m.pose[1] - r.pose[1]) > 0.05
        follower.receive(m, k * sc.dt)
        f = follower.step(k, k * sc.dt)
        assert follower.view.links[LEADER].newest == m
        leader.advance(m)
        follower.advance(f)
        theta = ref.next_heading(k, theta)
    assert leader.reference_message(200).vessel == REFERENCE  # its own in-edge, not vessel 0


def test_the_leaders_plant_is_a_followers_of_the_same_type() -> None:
    """The same hull in the same water, under the same inputs, moves the same: vessel 0's plant
    and follower 1's (both the [model] vessel; no gusts, which are each vessel's own)."""
    data = _with_leader("real_leader_current", kind="vessel")
    del data["wind"]
    sc = parse_scenario(data)
    lead, other = leader_setup(sc).plant, follower_setup(sc, 1).plant
    rng = np.random.default_rng(3)
    assert isinstance(lead, HullPlant)  # a hull in a current, not eq. 1 in still water
    for _ in range(20):
        state = VesselState(*(float(v) for v in rng.uniform(-1.0, 1.0, 6)))
        tau1, tau2 = (float(v) for v in rng.uniform(-2.0, 2.0, 2))
        assert lead.derivative(state, tau1, tau2, 1.0) == other.derivative(state, tau1, tau2, 1.0)
        assert lead.step(state, tau1, tau2, 1.0, sc.dt) == other.step(state, tau1, tau2, 1.0,
                                                                        sc.dt)


def test_with_no_thrust_the_leader_drifts_with_the_current() -> None:
    """Physics, checked against the water itself: a hull left with no thrust in a current of
    0.1 m/s towards 60 degrees ends up moving over ground with the water."""
    data = _with_leader("real_leader_current", kind="vessel")
    del data["wind"]
    sc = parse_scenario(data)
    setup = leader_setup(sc)
    s = VesselState(0.0, 0.0, 0.3, 0.0, 0.0, 0.0)
    for k in range(3000):
        s = setup.plant.step(s, 0.0, 0.0, k * sc.dt, sc.dt)
    c, sn = math.cos(s.theta), math.sin(s.theta)
    over_ground = (c * s.vx - sn * s.vy, sn * s.vx + c * s.vy)
    want = (0.1 * math.cos(math.radians(60.0)), 0.1 * math.sin(math.radians(60.0)))
    assert over_ground == pytest.approx(want, abs=1e-6)


def test_a_late_or_restarted_leader_keeps_its_reference_on_time() -> None:
    """Steps held over (late) or drifted through (down) move the reference on as on-time steps
    do: the next step tracks the same reference sample."""
    sc = _real("paper")
    on_time = VesselLeader.from_scenario(sc)
    for k in range(40):
        m = on_time.step(k, k * sc.dt)
        on_time.advance(m)
    for stepped in ("hold_over", "resume"):
        b = VesselLeader.from_scenario(sc)
        last = b.step(0, 0.0)
        b.advance(last)
        between = getattr(b, stepped)(last, 40)
        assert [m.step for m in between] == list(range(1, 40))
        assert b.leader.theta == on_time.leader.theta
        assert b.leader.reference_message(40) == on_time.leader.reference_message(40)
    assert {m.diagnostics.law for m in between if m.diagnostics} == {"down"}


@pytest.mark.parametrize(
    ("leader", "key", "message"),
    [
        ({"kind": "boat"}, "leader.kind", "'boat' is not one of virtual, vessel"),
        ({"type": "cybership2"}, "leader.type", "only a real leader has one"),
        ({"pose": [0.0, 0.0, 0.0]}, "leader.pose", "only a real leader has one"),
        ({"disturbance": {"kind": "none"}}, "leader.disturbance", "only a real leader"),
        ({"kind": "vessel", "velocity": [0.5, 0.0, 0.0]}, "leader.velocity", "with leader.pose"),
        ({"kind": "vessel", "type": "nope"}, "leader.type", "unknown vessel type 'nope'"),
        ({"kind": "vessel", "pose": [0.0, 1e9, 0.0]}, "leader.pose[1]", "out of range"),
        ({"kind": "vessel", "colour": "red"}, "leader.colour", "unknown key"),
    ],
)
def test_bad_leader_keys_are_refused_in_one_line(leader: dict[str, Any], key: str,
                                                 message: str) -> None:
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(_with_leader("paper", **leader))
    assert exc.value.key == key and message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_a_bad_leader_kind_exits_2_through_the_command_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(to_toml(_with_leader("paper", pose=[0.0, 0.0, 0.0])))
    r = flotilla("simulate", str(path), "--out", str(tmp_path / "out"))
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().count("\n") == 0 and "leader.pose" in r.stderr


def test_a_real_leader_of_another_type_tracks_a_reference_of_its_own_model() -> None:
    """The reference's heading is eq. 3 with the tracking vessel's own model (a reference
    feasible for it): a 2 m USV leading the mixed fleet's survey."""
    sc = parse_scenario(_with_leader("mixed_fleet", kind="vessel", type="usv2m"))
    assert sc.leader.vessel is not None and sc.leader.vessel.hull.name == "usv2m"
    assert sc.reference_model != sc.model
    assert leader_setup(sc).model == sc.reference_model


def lockstep_run(tmp_path: Path, data: dict[str, Any]) -> Path:
    """`flotilla run` (lockstep processes) of the scenario `data`: its run directory (exit 0,
    or 1 where the fleet has not converged by the end)."""
    path = tmp_path / "scenario.toml"
    path.write_text(to_toml(data))
    out = tmp_path / "run"
    r = flotilla("run", str(path), "--out", str(out), "--quiet", "--viewer", "none",
                 timeout=300)
    assert r.returncode in (0, 1), r.stderr
    return out


@pytest.mark.slow
def test_lockstep_processes_with_a_real_leader_equal_the_reference(tmp_path: Path) -> None:
    from tests.test_fleet_processes import assert_equal_to_reference

    data = scenario_data("real_leader_current") | {"duration": 3.0}
    sc = parse_scenario(data)
    out = lockstep_run(tmp_path, data)  # exit 1: not converged in 3 s
    rows = simulate(sc)
    assert_equal_to_reference(out, rows, sc.dt)
    # the merged run's results measure the leader's tracking as simulate's do
    doc = json.loads((out / "metrics.json").read_text())
    want = run_leader_tracking(sc, rows)
    assert want is not None and doc["leader_tracking"] == {
        "settle_time_s": want.settle_time_s,  # None: not settled in 3 s
        "final_error_m": pytest.approx(want.final_error_m, rel=1e-12),
        "max_error_m": pytest.approx(want.max_error_m, rel=1e-12),
    }
    lead = [m for m in rows if m.vessel == LEADER]
    assert all(m.diagnostics is not None for m in lead)  # a vessel's message, not a reference's


# -- the followers sense a real leader (common.safety; docs/method.md, section 9.3) ----------

# straight_line's leader (along +x at 0.875 m/s from (0.2, 0.3)) and one follower started 2.7 m
# ahead of it and to its left, heading south across its path to a slot 3 m to its right: with
# the filter off it runs into the leader (0.033 m centre to centre at 4.4 s, the hulls over
# each other); the leader does not yield.
CROSSING_FOLLOWER = {"id": 1, "slot": [2.0, -3.0], "pose": [2.5, 3.0, -math.pi / 2],
                     "neighbours": [0]}


def leader_crossing(duration: float = 20.0, kind: str = "vessel",
                    filter_on: bool = True) -> dict[str, Any]:
    data = copy.deepcopy(scenario_data("straight_line"))
    data["leader"]["kind"] = kind
    data |= {"duration": duration, "follower": [dict(CROSSING_FOLLOWER)],
             "safety": {"filter": filter_on}}
    return data


def _closest(sc: Scenario, rows: list[StateMessage]) -> dict[str, Any]:
    return approach_document(run_approach(sc, rows))


def test_the_followers_keep_clear_of_a_real_leader_which_does_not_yield() -> None:
    """Filter off: 0.033 m (hulls over each other). On: 0.707 m, and the follower still
    converges (13.5 s, against 11.0 s off). The leader's own run is the same either way: it
    senses no one and does not filter, so the reference the follower tracks is unchanged."""
    on_sc, off_sc = (parse_scenario(leader_crossing(filter_on=f)) for f in (True, False))
    on, off = simulate(on_sc, "scalar"), simulate(off_sc, "scalar")
    safety = on_sc.safety.safety_distance_m
    near_on, near_off = _closest(on_sc, on), _closest(off_sc, off)
    assert list(near_on["pairs"]) == list(near_off["pairs"]) == ["0-1"]  # vessel 0 is a hull
    assert near_off["pairs"]["0-1"]["distance_m"] < 0.05 and near_off["violation_count"] == 1
    assert near_on["pairs"]["0-1"]["distance_m"] > safety + 0.15
    assert near_on["violation_count"] == 0
    filtered = [m.diagnostics for m in on if m.vessel == 1 and m.diagnostics is not None
                and m.diagnostics.safety_status != 0]
    # the leader its one contact (NO_CONTACT: the row that keeps the vessel making way)
    assert filtered and {d.safety_contact for d in filtered} - {NO_CONTACT} == {LEADER}
    assert all(m.diagnostics is not None and m.diagnostics.safety_status == 0
               for m in on if m.vessel == LEADER)  # the leader does not filter...
    lead_on = [m for m in on if m.vessel == LEADER]
    assert lead_on == [m for m in off if m.vessel == LEADER]  # ... nor yield
    m = run_metrics(on_sc, on)
    assert m.converged and m.settle_time_s is not None and m.settle_time_s < 15.0


def test_a_virtual_leader_is_still_sensed_by_no_one() -> None:
    """The same start behind the virtual leader: it is a reference, not a hull, and the
    follower's run is the one it has with the filter off."""
    on_sc, off_sc = (parse_scenario(leader_crossing(kind="virtual", filter_on=f))
                     for f in (True, False))
    on, off = simulate(on_sc), simulate(off_sc)
    assert _closest(on_sc, on)["pairs"] == {}  # one hull: no pair
    for a, b in zip(on, off, strict=True):
        assert (a.pose, a.nu) == (b.pose, b.nu)
    assert all(m.diagnostics is None or m.diagnostics.safety_status == 0 for m in on)


@pytest.mark.slow
def test_lockstep_processes_sense_a_real_leader_as_simulate_does(tmp_path: Path) -> None:
    """The crossing above, cut just after the pass (at 4.5 s): the leader publishes its
    presence at every sensing instant and the follower senses it, to 1e-9 of simulate."""
    from tests.test_fleet_processes import assert_equal_to_reference

    data = leader_crossing(duration=5.0)
    sc = parse_scenario(data)
    out = lockstep_run(tmp_path, data)
    rows = simulate(sc, "scalar")
    assert_equal_to_reference(out, rows, sc.dt)
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["closest_approach"] == _closest(sc, rows)
    assert doc["closest_approach"]["violation_count"] == 0
    instants = sc.steps // sc.safety.sensing.period_steps(sc.dt) + 1
    lead, follower = read_stats(out, LEADER), read_stats(out, 1)
    assert lead is not None and follower is not None
    assert lead["presence"]["sent"] == instants and lead["presence"]["received"] == {}
    assert follower["presence"]["received"][str(LEADER)] >= instants
    assert follower["bad_messages"] == 0
