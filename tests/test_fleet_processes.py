"""The fleet as real OS processes over real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flotilla.agents.vessel_log import read_stats
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate
from flotilla.common.wire import keys
from flotilla.common.wire.messages import Diagnostics, StateMessage
from flotilla.launch.results.files import read_trajectory
from tests.cli_helpers import ROOT, flotilla, to_toml, variant
from tests.conftest import scenario_data

pytestmark = pytest.mark.slow


def _table(rows: list[StateMessage]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    ordered = sorted(rows, key=lambda m: (m.step, m.vessel))
    ids = np.array([(m.step, m.vessel) for m in ordered])
    nan = (np.nan,) * (len(Diagnostics._fields) - 1)  # every float: tau, z, s, estimate, crab
    values = np.array(
        [(*m.pose, *m.nu, *((*m.diagnostics[:6], *m.diagnostics[7:]) if m.diagnostics else nan))
         for m in ordered]
    )
    laws = [m.diagnostics.law if m.diagnostics else "" for m in ordered]
    return ids, values, laws


def assert_equal_to_reference(run_dir: Path, rows: list[StateMessage], dt: float) -> None:
    """Every trajectory column of the run equals the reference to 1e-9."""
    got_ids, got, got_laws = _table(read_trajectory(run_dir / "trajectory.csv", dt))
    ref_ids, ref, ref_laws = _table(rows)
    assert np.array_equal(got_ids, ref_ids)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    assert np.nanmax(np.abs(got - ref)) <= 1e-9
    assert got_laws == ref_laws


def test_lockstep_paper_equals_the_reference(
    tmp_path: Path, paper: Scenario, paper_rows: list[StateMessage]
) -> None:
    r = flotilla("run", "paper", "--out", str(tmp_path), "--quiet", "--viewer", "none", "--plot")
    assert r.returncode == 0, r.stderr
    assert_equal_to_reference(tmp_path, paper_rows, paper.dt)
    for name in ("recording.rrd", "errors.png", "paths.png", "scenario.toml"):
        assert (tmp_path / name).stat().st_size > 1000, name
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["mode"] == "lockstep" and doc["converged"] and doc["complete"]

    # the Zenoh links are the communication graph and every follower's to the leader (the
    # operator's accepted commands), and a follower hears its in-neighbours' state only
    for v in paper.formation.followers:
        stats = read_stats(tmp_path, v)
        assert stats is not None
        heard = {int(k) for k in stats["received_from"]}
        assert heard == set(paper.formation.in_neighbours(v)), v
        # + the launcher's (no observer in lockstep); a vessel waits for its link to the
        # leader no more than for the launcher's, and may have looked before it came up
        graph = {*paper.formation.in_neighbours(v), *paper.formation.out_neighbours(v)}
        assert len(graph) + 1 <= stats["zenoh_peers"] <= len(graph | {0}) + 1, v


def test_lockstep_large_fleet_equals_the_reference(tmp_path: Path) -> None:
    # 20 of its 40 s, the safety filter on: fourteen vessels sensing each other's presence.
    # No recording: the trajectory comes from the vessels' logs either way, and a lockstep
    # recording is checked in test_lockstep_paper_equals_the_reference
    sc = parse_scenario(scenario_data("large_fleet") | {"duration": 20.0}, "large_fleet")
    path = variant(tmp_path, "large_fleet", duration=20.0)
    r = flotilla("run", str(path), "--out", str(tmp_path / "run"), "--quiet", "--no-recording",
                 timeout=300)
    assert r.returncode in (0, 1), r.stderr
    assert_equal_to_reference(tmp_path / "run", simulate(sc), sc.dt)


def test_router_mode_lockstep_equals_the_reference(tmp_path: Path) -> None:
    path = variant(tmp_path, "paper", duration=3.0)
    sc = parse_scenario(scenario_data("paper") | {"duration": 3.0})
    r = flotilla("run", str(path), "--zenoh", "router", "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 1, r.stderr  # 3 s is too short to converge: exit 1, honestly
    assert_equal_to_reference(tmp_path / "run", simulate(sc), sc.dt)


def test_lockstep_in_a_current_and_wind_equals_the_reference(tmp_path: Path) -> None:
    """paper_current (the default law, current, gusts) and the mixed fleet (three hull types,
    CyberShip II's full plant), shortened: every process feels the same sea as the reference."""
    # the safety filter off: the sea is what is tested here, presence in tests/test_presence.py
    for name, duration in (("paper_current", 30.0), ("mixed_fleet", 20.0)):
        changes = {"duration": duration, "safety": {"filter": False}}
        sc = parse_scenario(scenario_data(name) | changes)
        path = variant(tmp_path, name, **changes)
        out = tmp_path / name
        r = flotilla("run", str(path), "--out", str(out), "--quiet", "--no-recording",
                     timeout=300)  # the trajectory comes from the vessels' logs either way
        assert r.returncode in (0, 1), r.stderr
        assert_equal_to_reference(out, simulate(sc), sc.dt)


@pytest.mark.serial
def test_realtime_paper_converges_and_follows_a_formation_change(tmp_path: Path) -> None:
    """The paper's fleet in realtime, its square becoming a line abreast from 12 s over 10 s
    (one run for both: each realtime run is 30 s of the suite's wall clock): it converges,
    every link's ages and every vessel's stats are reported, the observer keeps up with the
    fleet at 100 Hz (it recorded nearly every message), and the fleet ends in the line, the
    metrics measuring it against the slots as they moved."""
    line = {"1": [0.0, 3.0], "2": [0.0, 6.0], "3": [0.0, -3.0], "4": [0.0, -6.0]}
    path = variant(tmp_path, "paper", formation_change=[
        {"at_s": 12.0, "duration_s": 10.0, "slots": line}
    ])
    out = tmp_path / "run"
    r = flotilla("run", str(path), "--clock", "realtime", "--out", str(out), "--quiet",
                 "--viewer", "none")
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["mode"] == "realtime" and doc["converged"] and doc["complete"]
    assert doc["final_error_m"] < 0.05
    assert set(doc["links"]) == {"1<-0", "2<-1", "3<-0", "4<-2", "4<-3"}
    for link in doc["links"].values():
        assert link["n"] > 2900 and 0 < link["p50_ms"] <= link["p99_ms"] <= link["max_ms"]
    assert set(doc["vessels"]) == {"0", "1", "2", "3", "4"}
    assert "age p50" in r.stdout and "deadline misses" in r.stdout
    from tests.rrd_helpers import temporal_rows

    seen = json.loads((out / "observer.json").read_text())["logged"]
    rows = temporal_rows(out / "recording.rrd")
    for v in range(5):
        assert seen[str(v)] >= 0.99 * 3001, seen
        assert rows[f"/map/vessels/{v}"] == seen[str(v)]
    assert rows["/links/4_from_3/age_ms"] > 2900
    last = {m.vessel: m.pose for m in read_trajectory(out / "trajectory.csv", 0.01)
            if m.step == 3000}
    for v, slot in line.items():
        rel = np.array(last[int(v)][:2]) - np.array(last[0][:2])
        assert np.allclose(rel, slot, atol=0.05), v


def test_lockstep_survey_with_formation_changes_equals_the_reference(tmp_path: Path) -> None:
    """The waypoint mission and its two formation changes, as processes: equal to simulate."""
    # the safety filter off: the moving slots are what is tested here, presence in
    # tests/test_presence.py (with it on, every sensing instant is a fleet-wide barrier).
    # 210 of its 300 s: the second change ends at 202 s, the fleet is back under the 0.1 m
    # tolerance from 189.7 s on (measured; 0.001 mm at 210 s), so the run still converges.
    # No recording: the trajectory comes from the vessels' logs either way
    off = {"safety": {"filter": False}, "duration": 210.0}
    sc = parse_scenario(scenario_data("survey_formations") | off, "survey_formations")
    assert len(sc.formation_changes) == 2
    assert all(c.at_s + c.duration_s < sc.duration for c in sc.formation_changes)
    path = variant(tmp_path, "survey_formations", **off)
    r = flotilla("run", str(path), "--out", str(tmp_path / "run"), "--quiet", "--no-recording",
                 timeout=300)
    assert r.returncode == 0, r.stderr
    assert_equal_to_reference(tmp_path / "run", simulate(sc), sc.dt)


# -- lifetimes -----------------------------------------------------------------------------


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def start_run(out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "flotilla.launch",
         "run", "paper", "--out", str(out), "--quiet", *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_until_stepping(out: Path, launcher: subprocess.Popen[str]) -> dict[str, int]:
    """The run's pids, once every vessel has written its first messages."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        assert launcher.poll() is None, launcher.communicate()
        pids_file = out / "processes.json"
        if pids_file.exists():
            logs = [out / "vessels" / f"{v}.msgs" for v in range(5)]
            if all(p.exists() and p.stat().st_size > 0 for p in logs):
                return json.loads(pids_file.read_text())
        time.sleep(0.1)
    raise AssertionError("the fleet did not start stepping")


def wait_gone(pids: list[int], timeout: float) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = [p for p in pids if alive(p)]
        if not left:
            return []
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


def test_no_process_survives_a_killed_launcher(tmp_path: Path) -> None:
    launcher = start_run(tmp_path, "--clock", "realtime")
    try:
        pids = wait_until_stepping(tmp_path, launcher)
        children = [p for name, p in pids.items() if name != "launcher"]
        assert len(children) == 6  # leader, 4 followers, observer
        launcher.kill()
        launcher.wait()
        assert wait_gone(children, timeout=5.0) == []
    finally:
        launcher.kill()
        launcher.communicate()
        for p in [
            p
            for n, p in json.loads((tmp_path / "processes.json").read_text()).items()
            if n != "launcher"
        ]:
            if alive(p):
                os.kill(p, signal.SIGKILL)


def test_a_crashed_vessel_is_reported_by_id(tmp_path: Path) -> None:
    launcher = start_run(tmp_path, "--clock", "realtime")
    try:
        pids = wait_until_stepping(tmp_path, launcher)
        os.kill(pids["vessel-3"], signal.SIGKILL)
        _, err = launcher.communicate(timeout=20)
        assert launcher.returncode == 3
        assert f"vessel 3 (pid {pids['vessel-3']}) killed by SIGKILL; stopping the rest" in err
        assert wait_gone(list(pids.values()), timeout=5.0) == []
        # nothing recorded before the crash is lost
        assert (tmp_path / "trajectory.csv").exists()
        doc = json.loads((tmp_path / "metrics.json").read_text())
        assert not doc["complete"] and not doc["converged"]
        assert int(doc["rows_per_vessel"]["3"]) > 0
    finally:
        launcher.kill()


def test_sigterm_stops_everything_cleanly(tmp_path: Path) -> None:
    launcher = start_run(tmp_path, "--clock", "realtime")
    try:
        pids = wait_until_stepping(tmp_path, launcher)
        launcher.send_signal(signal.SIGTERM)
        _, err = launcher.communicate(timeout=20)
        assert launcher.returncode == 128 + signal.SIGTERM
        assert "SIGTERM: stopping every vessel" in err
        assert wait_gone(list(pids.values()), timeout=5.0) == []
        for v in range(1, 5):  # each vessel ended by closing its session, not by being killed
            assert (
                "stopped: received SIGTERM"
                in (tmp_path / "vessels" / f"vessel-{v}.stderr").read_text()
            )
    finally:
        launcher.kill()


# -- bad input -----------------------------------------------------------------------------


def test_unknown_vessel_id(tmp_path: Path) -> None:
    r = flotilla("vessel", "paper", "--id", "9", "--out", str(tmp_path))
    assert r.returncode == 2
    assert "--id 9: no such follower in scenario 'paper' (followers: 1, 2, 3, 4)" in r.stderr
    r = flotilla("vessel", "paper", "--id", "0", "--out", str(tmp_path))
    assert r.returncode == 2 and "is the leader" in r.stderr


def test_scenario_errors_through_run(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(to_toml(scenario_data("paper") | {"dt": -0.01}))
    r = flotilla("run", str(bad), "--out", str(tmp_path / "out"))
    assert r.returncode == 2
    assert "dt: -0.01 is out of range: must be within [0.0001, 1] s" in r.stderr
    assert not (tmp_path / "out").exists()


def test_a_port_already_taken(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = flotilla(
            "vessel",
            "paper",
            "--id",
            "1",
            "--out",
            str(tmp_path),
            "--listen",
            f"tcp/127.0.0.1:{port}",
            timeout=30,
        )
    assert r.returncode == 2
    assert f"cannot listen on tcp/127.0.0.1:{port}: address already in use" in r.stderr


def test_bad_fleet_name(tmp_path: Path) -> None:
    r = flotilla("run", "paper", "--fleet", "a/b", "--out", str(tmp_path))
    assert r.returncode == 2 and "fleet name 'a/b'" in r.stderr


# -- by hand -------------------------------------------------------------------------------


def test_processes_started_by_hand_drop_bad_messages(tmp_path: Path, hand_fleet: Any) -> None:
    """A leader and one follower started by hand; garbage on the follower's input is dropped
    and counted, and the run still equals the reference."""
    sc = hand_fleet.pair(duration=2.0)
    path = hand_fleet.path
    hand_fleet.follower()
    garbage = hand_fleet.rogue_publisher(hand_fleet.follower_port, keys.state_key("byhand", 0))
    for _ in range(5):
        garbage.put(b"\x93not a state message")
    time.sleep(0.3)
    hand_fleet.leader()
    hand_fleet.finish()
    stats = read_stats(tmp_path, 1)
    assert stats is not None and stats["bad_messages"] == 5
    from flotilla.agents.vessel_log import read_log

    got = sorted(read_log(tmp_path, 0) + read_log(tmp_path, 1), key=lambda m: (m.step, m.vessel))
    ref = simulate(sc)
    assert [(m.step, m.vessel, m.pose, m.nu) for m in got] == [
        (m.step, m.vessel, m.pose, m.nu) for m in ref
    ]
    # `flotilla merge` turns the hand-started vessels' logs into the run's files
    r = flotilla("merge", str(path), str(tmp_path))
    assert r.returncode == 1, r.stderr  # 2 s: too short to converge
    assert "wrote" in r.stdout and "1<-0" in r.stdout
    assert_equal_to_reference(tmp_path, ref, sc.dt)
    assert json.loads((tmp_path / "metrics.json").read_text())["complete"]
