"""A run under an operator's commands, replayed (common/mission/replay.py, `--commands`): the
commanded scenario is the scenario without commands, a refused scripted command changes
nothing, the records a script makes replay it bit for bit, an abort ends the run, the fleet
settles after each command; `simulate --commands` and lockstep `run --commands` agree to 1e-9."""

from __future__ import annotations

import json
import math
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flotilla.common.formation.graph import LEADER
from flotilla.common.mission.commands import (
    Abort,
    Command,
    Formation,
    Hold,
    Record,
    Resume,
    Speed,
    Waypoints,
    format_records,
    parse_records,
    parse_script,
)
from flotilla.common.mission.plan import Accepted, apply, start
from flotilla.common.mission.replay import (
    Refusal,
    abort_step,
    commanded,
    fleet_of,
    mission_of,
    script_records,
)
from flotilla.common.results.metrics import edge_series, fleet_metrics
from flotilla.common.scenario.message_bounds import bounds_of
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate
from flotilla.common.wire.messages import StateMessage
from flotilla.launch.inputs.scenario_file import COMMANDS_DIR, read_toml
from tests.cli_helpers import flotilla, to_toml
from tests.conftest import scenario_data

Script = tuple[tuple[float, Command], ...]
COLUMN = Formation({1: (-3.0, 0.0), 2: (-6.0, 0.0), 3: (-9.0, 0.0), 4: (-12.0, 0.0)}, 8.0)


def short(name: str, duration: float) -> Scenario:
    return parse_scenario(scenario_data(name) | {"duration": duration}, name)


@pytest.fixture(scope="module")
def line() -> Scenario:
    """straight_line for 20 s: room for a speed change, a hold, a resume and a formation
    change, with the safety filter off (every sensing instant would be a barrier in lockstep,
    and the slots are what is tested)."""
    data = scenario_data("straight_line") | {"duration": 20.0, "safety": {"filter": False}}
    return parse_scenario(data, "straight_line")


MISSION: Script = ((4.0, Speed(0.6)), (8.0, Hold()), (12.0, Resume()), (14.0, COLUMN))


def rows_table(rows: list[StateMessage]) -> np.ndarray:
    return np.array([(m.step, m.vessel, *m.pose, *m.nu) for m in rows])


# --- the fleet and the commanded scenario -------------------------------------------------


def test_fleet_of_holds_the_reference_model_every_type_and_the_initial_slots() -> None:
    sc = short("mixed_fleet", 10.0)
    fleet = fleet_of(sc)
    assert fleet.dt == sc.dt and fleet.changes == sc.formation_changes
    lead = fleet.vessels[0]
    assert (lead.params, lead.tau1_max, lead.tau2_max) == (
        sc.reference_model, sc.gains.tau1_max, sc.gains.tau2_max)
    types = {sc.limits_of(v) for v in sc.formation.followers}
    assert {(v.params, v.tau1_max, v.tau2_max) for v in fleet.vessels} == {
        (lead.params, lead.tau1_max, lead.tau2_max), *types}
    assert len(fleet.vessels) == len({*types, (lead.params, lead.tau1_max, lead.tau2_max)})
    assert dict(fleet.slots) == {v: s for v, s in sc.formation.slots.items() if v != LEADER}
    assert fleet.slot_separation_m == sc.safety.safety_distance_m
    real = short("real_leader_current", 10.0)
    assert fleet_of(real).vessels[0].params == real.reference_model


def test_without_records_the_commanded_scenario_is_the_scenario(line: Scenario) -> None:
    assert commanded(line, ()) is line
    # and a Mission with no command is its path, bit for bit, in every engine's hands
    sc = replace(line, duration=3.0)
    as_mission = replace(sc, leader=replace(sc.leader, path=mission_of(sc, ())))
    assert np.array_equal(rows_table(simulate(as_mission)), rows_table(simulate(sc)))


def test_a_commanded_scenario_holds_its_mission_its_schedule_and_its_bounds() -> None:
    sc = short("survey_formations", 200.0)
    own = sc.formation_changes
    assert len(own) == 2
    far = Waypoints(((48.0, -400.0),))
    records, refusals = script_records(sc, ((5.0, far), (10.0, COLUMN)))
    assert refusals == () and len(records) == 2
    c = commanded(sc, records)
    # the scenario's own changes and the commanded one, once each, in time order
    assert len(c.formation_changes) == 3
    assert [ch.at_s for ch in c.formation_changes] == sorted(ch.at_s for ch in c.formation_changes)
    assert all(o in c.formation_changes for o in own)
    assert [ch.name for ch in c.formation_changes].count("command") == 1
    assert c.schedule.slot(1, math.inf)[0] == (-3.0, 0.0)
    # the plausibility bounds sample the re-planned path: it heads south, 140 m in the run
    assert bounds_of(c).y[0] < bounds_of(sc).y[0] - 100.0
    # a commanded scenario goes through a process pool whole (pickled)
    back = pickle.loads(pickle.dumps(c))
    for t in (0.0, 7.0, 60.0, 150.0):
        assert back.leader.path.at(t) == c.leader.path.at(t)


def test_an_accepted_abort_ends_the_run_at_its_step(line: Scenario) -> None:
    records, refusals = script_records(line, ((5.0, Abort()), (6.0, Speed(0.5))))
    assert [r.step for r in records] == [500]
    assert len(refusals) == 1 and "aborted" in refusals[0].reason
    c = commanded(line, records)
    assert c.duration == 5.0 and c.steps == 500
    rows = simulate(c)
    assert max(m.step for m in rows) == 500


def test_an_abort_at_step_0_ends_the_run_where_it_starts(line: Scenario) -> None:
    """An abort at t = 0 is accepted for step 0 (a script has no lead): the commanded run is
    its initial poses alone, one row a vessel, and the metrics of that one instant are whole
    (finite errors, no settle time: the fleet starts off its slots)."""
    records, refusals = script_records(line, ((0.0, Abort()), (0.0, Hold()), (3.0, Speed(0.5))))
    assert [(r.step, r.command) for r in records] == [(0, Abort())] and abort_step(records) == 0
    assert [r.index for r in refusals] == [1, 2] and all("aborted" in r.reason for r in refusals)
    c = commanded(line, records)
    assert c.duration == 0.0 and c.steps == 0
    rows = simulate(c)
    assert sorted((m.step, m.vessel) for m in rows) == [(0, v) for v in sorted(c.formation.vessels)]
    m = fleet_metrics(c.formation, rows, c.metrics.tolerance_m, c.metrics.final_window_s,
                      c.schedule)
    assert set(m.edges) == {s.name for s in edge_series(c.formation, rows, c.schedule)}
    assert all(math.isfinite(e.final_error_m) and e.final_error_m == e.max_error_m
               for e in m.edges.values())
    assert m.settle_time_s is None and not m.converged


# --- scripts ------------------------------------------------------------------------------


def test_refused_scripted_commands_change_nothing(line: Scenario) -> None:
    bad: Script = ((3.0, Speed(40.0)), (5.0, Formation({9: (0.0, 3.0)}, 5.0)),
                   (6.0, Resume()), (30.0, Hold()))
    records, refusals = script_records(line, bad)
    assert records == ()
    reasons = [r.reason for r in refusals]
    assert "too fast" in reasons[0] and "no follower 9" in reasons[1]
    assert "not holding" in reasons[2] and "after the run's end" in reasons[3]
    assert commanded(line, records) is line
    # among accepted ones, the same: the records are those of the script without them
    mixed = tuple(sorted((*MISSION, *bad[:3]), key=lambda p: p[0]))
    assert script_records(line, mixed)[0] == script_records(line, MISSION)[0]


def test_a_script_is_decided_in_time_order_its_refusals_keyed_as_in_the_file(
    line: Scenario
) -> None:
    """script_records takes the script in the file's order (parse_script) and decides it in
    time order, the file's order at one time; each refusal holds its place in the file."""
    as_written: Script = ((12.0, Resume()), (3.0, Speed(40.0)), (4.0, Speed(0.6)),
                          (8.0, Hold()), (30.0, Hold()), (14.0, COLUMN), (8.0, Hold()))
    records, refusals = script_records(line, as_written)
    assert records == script_records(line, MISSION)[0]
    assert [(r.index, r.key, r.at_s) for r in refusals] == [
        (1, "command[1]", 3.0), (6, "command[6]", 8.0), (4, "command[4]", 30.0)]
    assert "already holding" in refusals[1].reason
    assert Refusal(0, 0.0, Hold(), "late").key == "command"  # made by no script


def test_a_script_is_checked_from_the_heading_a_live_leader_would_know(line: Scenario) -> None:
    """script_records' records are those of a live leader: apply() with the feasibility walk
    at each step, from the reference's heading there."""
    records, _ = script_records(line, MISSION)
    assert [(r.step, r.command) for r in records] == [
        (round(at / line.dt), c) for at, c in MISSION]
    m = start(fleet_of(line), line.leader.path)  # type: ignore[arg-type]
    for r in records:
        out = apply(m, r.command, r.step)
        assert isinstance(out, Accepted) and out.step == r.step
        m = out.mission
    assert m == commanded(line, records).leader.path


def test_records_of_a_script_replay_it_bit_for_bit(line: Scenario) -> None:
    records, _ = script_records(line, MISSION)
    again = parse_records(format_records(records))
    assert again == records
    a, b = simulate(commanded(line, records)), simulate(commanded(line, again))
    assert np.array_equal(rows_table(a), rows_table(b))


def test_the_bundled_scripted_mission_is_accepted_whole() -> None:
    sc = short("survey", 200.0)
    script = parse_script(read_toml(COMMANDS_DIR / "survey_mission.toml"))
    records, refusals = script_records(sc, script)
    assert refusals == () and len(records) == len(script) == 4


# --- the fleet settles after each command ---------------------------------------------------


def settling(sc: Scenario, records: tuple[Record, ...], tolerance: float = 0.01
             ) -> list[tuple[str, float, float | None]]:
    """After each command: the worst edge error until the next, and how long after the
    command every edge is back under `tolerance` for good (None: not before the next)."""
    c = commanded(sc, records)
    series = edge_series(c.formation, simulate(c), c.schedule)
    t = series[0].t
    err = np.max([s.position for s in series], axis=0)
    starts = [r.at_s for r in records]
    out = []
    for r, a, b in zip(records, starts, [*starts[1:], np.inf], strict=True):
        m = (t >= a - 1e-9) & (t < b - 1e-9)
        tt, ee = t[m], err[m]
        above = np.nonzero(ee >= tolerance)[0]
        back = 0.0 if len(above) == 0 else (
            None if above[-1] == len(ee) - 1 else float(tt[above[-1] + 1] - a))
        out.append((type(r.command).__name__, float(ee.max()), back))
    return out


@pytest.mark.slow
def test_the_fleet_settles_under_a_centimetre_after_each_command() -> None:
    """The bundled survey_mission on the survey: a speed change, a hold, a resume and a
    formation change. Measured: the first three never take an edge above 0.1 mm (a hold is a
    smooth stop along a straight course, and the followers stop with the leader in their
    slots); the formation change, 20 s long, peaks at 1.8 m mid-change and is back under
    1 cm 24 s after it began."""
    sc = short("survey", 200.0)
    records, _ = script_records(sc, parse_script(read_toml(COMMANDS_DIR /
                                                           "survey_mission.toml")))
    got = settling(sc, records)
    assert [name for name, _, _ in got] == ["Speed", "Hold", "Resume", "Formation"]
    for name, worst, back in got[:3]:
        assert worst < 1e-3 and back == 0.0, (name, worst)
    _, worst, back = got[3]
    assert back is not None and back < 30.0, (worst, back)


# --- the command line -----------------------------------------------------------------------


def write_script(path: Path, script: list[dict[str, object]]) -> Path:
    path.write_text(to_toml({"command": script}))
    return path


SCRIPT = [
    {"at_s": 4.0, "kind": "speed", "speed": 0.6},
    {"at_s": 8.0, "kind": "hold"},
    {"at_s": 12.0, "kind": "resume"},
    {"at_s": 14.0, "kind": "formation", "duration_s": 6.0,
     "slots": {"1": [-3.0, 0.0], "2": [-6.0, 0.0], "3": [-9.0, 0.0], "4": [-12.0, 0.0]}},
    {"at_s": 15.0, "kind": "speed", "speed": 40.0},  # refused: too fast
]


LINE_CHANGES = {"duration": 40.0, "safety": {"filter": False}}  # room to settle after all


def line_file(tmp_path: Path) -> Path:
    path = tmp_path / "line.toml"
    path.write_text(to_toml(scenario_data("straight_line") | LINE_CHANGES))
    return path


@pytest.mark.parametrize(("name", "text", "says"), [
    ("missing.toml", None, "no such commands file"),
    ("bad.toml", "[[command]\n", "not valid TOML"),
    ("kind.toml", '[[command]]\nat_s = 1.0\nkind = "jump"\n', "command[0].kind"),
    ("at.toml", '[[command]]\nkind = "hold"\n', "command[0].at_s: missing value"),
    ("speed.toml", '[[command]]\nat_s = 1.0\nkind = "speed"\nspeed = -1.0\n',
     "command[0].speed"),
    ("empty.toml", "", "--commands {path}: command: no commands: a scripted mission is one "
     "or more [[command]] tables"),
    ("none.toml", "# the mission, to come\n", "command: no commands:"),
    ("bad.jsonl", '{"step": 1, "at_s": 0.01, "command": {"kind": "hold"}}\n{"step": 1\n',
     "line 2: not JSON"),
    ("late.jsonl", '{"step": 10, "at_s": 0.1, "command": {"kind": "hold"}}\n'
     '{"step": 5, "at_s": 0.05, "command": {"kind": "resume"}}\n', "line 2.step"),
    ("slot.jsonl", '{"step": 10, "at_s": 0.1, "command": {"kind": "formation", '
     '"slots": {"9": [0, 3]}, "duration_s": 5}}\n', "records[0]: does not replay"),
    ("commands.txt", "hold\n", "expected a scripted mission (.toml)"),
])
def test_bad_commands_files_exit_2_with_one_line(
    tmp_path: Path, name: str, text: str | None, says: str
) -> None:
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    r = flotilla("simulate", str(line_file(tmp_path)), "--commands", str(path),
                 "--out", str(tmp_path / "run"))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    says = says.format(path=path)
    assert len(lines) == 1 and says in lines[0] and str(path) in lines[0], lines
    assert not (tmp_path / "run" / "metrics.json").exists()


def test_simulate_with_commands_records_them_and_lists_them(tmp_path: Path) -> None:
    """SCRIPT with its refused command first in the file: decided in time order, and its line
    names it by its key in the file (command[0]), as every bad-input line does."""
    scenario = line_file(tmp_path)
    script = write_script(tmp_path / "mission.toml", [SCRIPT[4], *SCRIPT[:4]])
    out = tmp_path / "run"
    r = flotilla("simulate", str(scenario), "--commands", str(script), "--out", str(out),
                 "--engine", "scalar")
    assert r.returncode == 0, r.stderr
    refusal, = r.stderr.strip().splitlines()
    assert refusal.startswith(f"flotilla simulate: {script}: command[0] (at 15 s, speed 40 m/s): "
                              "refused: 40 m/s is too fast"), refusal
    assert "commands (scripted" in r.stdout and "4 accepted, 1 refused" in r.stdout
    for what in ("step     400  t =     4.00 s  speed 0.6 m/s", "step     800", "hold",
                 "resume", "formation 1 -> (-3, 0)"):
        assert what in r.stdout, what
    records = parse_records((out / "commands.jsonl").read_text())
    assert [r.step for r in records] == [400, 800, 1200, 1400]
    doc = json.loads((out / "metrics.json").read_text())
    c = doc["commands"]
    assert [a["step"] for a in c["accepted"]] == [400, 800, 1200, 1400]
    assert c["accepted"][0]["command"] == {"kind": "speed", "speed": 0.6}
    assert len(c["refused"]) == 1 and c["refused"][0]["at_s"] == 15.0
    assert c["refused"][0]["key"] == "command[0]"
    # the run's own records replay it: the same trajectory, bit for bit
    again = tmp_path / "again"
    r = flotilla("simulate", str(scenario), "--commands", str(out / "commands.jsonl"),
                 "--out", str(again), "--engine", "scalar")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert "commands (recorded" in r.stdout and "4 accepted" in r.stdout
    assert (again / "trajectory.csv").read_bytes() == (out / "trajectory.csv").read_bytes()


def test_simulate_an_abort_at_step_0_writes_the_results_of_that_step(tmp_path: Path) -> None:
    """`simulate --commands` of an abort at t = 0: the run ends where it starts, with every
    result of it (one trajectory row a vessel, metrics.json complete, the figures), and a
    command after it refused, keyed as in the file."""
    scenario = line_file(tmp_path)
    script = write_script(tmp_path / "abort.toml", [{"at_s": 0.0, "kind": "abort"},
                                                    {"at_s": 1.0, "kind": "hold"}])
    out = tmp_path / "run"
    r = flotilla("simulate", str(scenario), "--commands", str(script), "--out", str(out),
                 "--plot")
    assert r.returncode == 1, r.stderr  # not converged: the fleet starts off its slots
    assert "Traceback" not in r.stderr, r.stderr
    refusals = [ln for ln in r.stderr.splitlines() if ln.startswith("flotilla simulate:")]
    assert refusals == [f"flotilla simulate: {script}: command[1] (at 1 s, hold): refused: "
                        "the mission was aborted: nothing more can change it"], r.stderr
    assert "0 steps of 0.01 s" in r.stdout and "NOT converged" in r.stdout
    assert "1 accepted, 1 refused" in r.stdout
    rows = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    assert list(rows["t"]) == [0.0] * 5 and sorted(rows["vessel"]) == [0, 1, 2, 3, 4]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["complete"] is True and doc["steps"] == 0 and doc["duration"] == 0.0
    assert doc["settle_time_s"] is None and doc["converged"] is False
    assert len(doc["edges"]) == 5 and all(
        math.isfinite(e["final_error_m"]) and e["final_error_m"] == e["max_error_m"]
        and e["settle_time_s"] is None for e in doc["edges"].values())
    assert doc["final_error_m"] == max(e["final_error_m"] for e in doc["edges"].values())
    assert [a["step"] for a in doc["commands"]["accepted"]] == [0]
    assert [c["key"] for c in doc["commands"]["refused"]] == ["command[1]"]
    for name in ("errors.png", "paths.png", "recording.rrd", "commands.jsonl"):
        assert (out / name).stat().st_size > 0, name
    assert parse_records((out / "commands.jsonl").read_text()) == (
        Record(0, 0.0, Abort()),)


@pytest.mark.slow
def test_lockstep_with_commands_equals_simulate_with_commands(tmp_path: Path) -> None:
    """A speed change, a hold, a resume and a formation change (and a refused command), as
    processes in lockstep: every process replays the records the launcher wrote, and the run
    equals `simulate --commands` to 1e-9."""
    from tests.test_fleet_processes import assert_equal_to_reference

    scenario = line_file(tmp_path)
    script = write_script(tmp_path / "mission.toml", SCRIPT)
    out = tmp_path / "run"
    r = flotilla("run", str(scenario), "--commands", str(script), "--out", str(out),
                 "--quiet", "--viewer", "none", "--clock", "lockstep", timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{script}: command[4] (at 15 s, speed 40 m/s): refused: " in r.stderr
    assert "4 accepted, 1 refused" in r.stdout
    sc = parse_scenario(scenario_data("straight_line") | LINE_CHANGES, "straight_line")
    records = parse_records((out / "commands.jsonl").read_text())
    assert len(records) == 4
    c = commanded(sc, records)
    assert len(c.formation_changes) == 1
    assert_equal_to_reference(out, simulate(c), sc.dt)
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["mode"] == "lockstep" and len(doc["commands"]["accepted"]) == 4
