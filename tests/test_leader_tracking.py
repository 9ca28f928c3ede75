"""A real leader's tracking of its reference in a run's results (common.results.leader_tracking):
the error of a hand-built track whose leader is off its reference by a known amount, against
the commanded reference, none for a virtual leader, and metrics.json's `leader_tracking` and the
summary's `leader` row of a `flotilla simulate` run."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flotilla.common.formation.graph import LEADER
from flotilla.common.mission.commands import Hold
from flotilla.common.mission.replay import commanded, script_records
from flotilla.common.results.leader_tracking import TRACKING_EDGE, leader_tracking
from flotilla.common.results.record import Track
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.vessels import LeaderStepper
from flotilla.launch.results.files import read_record, summary_table
from flotilla.launch.results.merge import report
from flotilla.launch.studies.simulate_cmd import simulate_to
from tests.conftest import scenario_data


def _data(name: str, duration: float, **leader: Any) -> dict[str, Any]:
    data = copy.deepcopy(scenario_data(name))
    data["leader"].update(leader)
    data["duration"] = duration
    return data


def _real(name: str, duration: float) -> Scenario:
    return parse_scenario(_data(name, duration, kind="vessel"), name)


def _reference(sc: Scenario) -> np.ndarray:
    """q_r of every step 0 .. steps, walked on its own as the leader walks it (LeaderStepper)."""
    ref, theta, out = LeaderStepper(sc), sc.leader.theta0, []
    for k in range(sc.steps + 1):
        out.append(ref.message(k, theta).pose)
        theta = ref.next_heading(k, theta)
    return np.array(out)


def _track(sc: Scenario, leader_pose: np.ndarray, present: np.ndarray | None = None) -> Track:
    """A track of every step whose leader is at `leader_pose` (the followers at the origin)."""
    steps = np.arange(sc.steps + 1)
    n, v = len(steps), len(sc.formation.vessels)
    pose = np.zeros((n, v, 3))
    pose[:, sc.formation.vessels.index(LEADER)] = leader_pose
    shown = np.ones((n, v), dtype=bool)
    if present is not None:
        shown[:, sc.formation.vessels.index(LEADER)] = present
    t = np.where(shown, (steps * sc.dt)[:, None], np.nan)
    return Track(sc.formation.vessels, steps, shown, t, pose)


def test_a_leader_off_its_reference_by_a_known_amount_has_that_error() -> None:
    """0.5 m (0.3, -0.4) and 0.2 rad (a turn round: wrapped) off until t = 1 s, then 0.03 m
    and -0.1 rad; some steps missing (the reference walks on over them)."""
    sc = _real("paper", 8.0)
    q_r = _reference(sc)
    t = np.arange(sc.steps + 1) * sc.dt
    early = t < 1.0 - 1e-9
    off = np.where(early[:, None], [0.3, -0.4, 0.2 + math.tau], [0.03, 0.0, -0.1])
    present = np.ones(len(t), dtype=bool)
    present[150:160] = False
    got = leader_tracking(sc, _track(sc, q_r + off, present))
    assert got is not None
    s = got.series
    assert s.name == TRACKING_EDGE == "0<-r"
    assert np.array_equal(s.t, t[present])
    want = np.where(early, 0.5, 0.03)[present]
    assert np.abs(s.position - want).max() < 1e-12
    assert np.abs(s.heading - np.where(early, 0.2, -0.1)[present]).max() < 1e-9
    m = got.metrics  # tolerance 0.1 m: settled from t = 1 s; the last 5 s are all 0.03 m
    assert m.settle_time_s == pytest.approx(1.0, abs=1e-12)
    assert m.final_error_m == pytest.approx(0.03, abs=1e-12)
    assert m.max_error_m == pytest.approx(0.5, abs=1e-12)


def test_the_tracking_is_against_the_commanded_reference() -> None:
    """A hold at t = 2 s: a leader on the commanded reference has no error against the scenario
    it was commanded to (replay.commanded), and a large one against the scenario's own path."""
    sc = _real("straight_line", 6.0)
    records, refused = script_records(sc, ((2.0, Hold()),))
    assert records and not refused
    held = commanded(sc, records)
    track = _track(held, _reference(held))
    on = leader_tracking(held, track)
    assert on is not None and on.metrics.max_error_m < 1e-12
    assert on.metrics.settle_time_s == 0.0
    off = leader_tracking(sc, track)
    assert off is not None and off.metrics.final_error_m > 1.0
    assert off.metrics.settle_time_s is None


def test_a_virtual_leader_has_no_tracking(tmp_path: Path) -> None:
    sc = parse_scenario(_data("paper", 1.0), "paper")
    assert leader_tracking(sc, Track.empty(sc.formation.vessels)) is None
    doc = simulate_to(sc, tmp_path, recording=False, engine="scalar").doc
    assert "leader_tracking" in doc and doc["leader_tracking"] is None
    assert json.loads((tmp_path / "metrics.json").read_text())["leader_tracking"] is None
    assert not any(line.split()[:1] == ["leader"] for line in summary_table(doc).splitlines())


def test_simulate_reports_the_real_leaders_tracking(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """real_leader_current, 8 s, its final error over the last 2 s: simulate's metrics.json
    `leader_tracking` is the error of vessel 0's recorded positions (trajectory.csv) against
    its reference walked on its own, and simulate's summary says it in its `leader` row."""
    data = _data("real_leader_current", 8.0)
    data["metrics"]["final_window_s"] = 2.0
    sc = parse_scenario(data, "real_leader_current")
    report(simulate_to(sc, tmp_path, recording=False).doc, tmp_path, False)
    lt = json.loads((tmp_path / "metrics.json").read_text())["leader_tracking"]
    record = read_record(tmp_path / "trajectory.csv", sc.dt, sc.formation.vessels)
    q0 = record.track.pose[:, sc.formation.vessels.index(LEADER)]
    err = np.hypot(*(q0 - _reference(sc))[:, :2].T)
    t = record.track.steps * sc.dt
    final = float(err[t >= t[-1] - 2.0 - 1e-9].max())
    above = [k for k in range(len(err)) if not err[k] < sc.metrics.tolerance_m]
    assert lt["final_error_m"] == pytest.approx(final, rel=1e-12)
    assert lt["max_error_m"] == pytest.approx(float(err.max()), rel=1e-12)
    assert lt["settle_time_s"] == pytest.approx(t[above[-1] + 1], abs=1e-9)
    # measured: 973 mm at the start (0.36 m off the circle, at rest), under the 0.1 m
    # tolerance from 4.49 s, 8.4 mm over 6-8 s (5.0 mm over the last 5 s of the whole 30 s)
    assert lt["final_error_m"] < 0.01 and lt["max_error_m"] > 0.9
    assert 4.0 < lt["settle_time_s"] < 5.0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.split()[:1] == ["leader"]]
    assert len(rows) == 1
    assert f"{lt['final_error_m'] * 1000:.3f} mm" in rows[0] and TRACKING_EDGE in rows[0]
