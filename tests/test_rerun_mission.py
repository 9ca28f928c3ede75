"""The operator's mission in the recording (issue 22, part 5): each command on the timeline at its
effective step (mission/commands), the refused ones of a script too, and the leader's plan
ahead (map/plan) at the start, at each accepted command and every PLAN_REFRESH_S between them,
as the leader knew it then (common/mission/timeline.py, observer/mission_view.py); live, the
observer draws the refreshes as the fleet's telemetry goes on, and fills a gap in the
announcements from the leader's mission state."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flotilla.common.mission.commands import Hold, Record, Speed, parse_records
from flotilla.common.mission.plan import Mission
from flotilla.common.mission.replay import Refusal, describe, mission_of, script_records
from flotilla.common.mission.state import MissionState, encode_state
from flotilla.common.mission.timeline import (
    PLAN_AHEAD_S,
    PLAN_REFRESH_S,
    PLAN_SPACING_S,
    entries,
    initial,
    known_at,
    missions,
    plan_ahead,
    refresh_every,
    refreshes,
)
from flotilla.common.mission.timeline import plans as planned
from flotilla.common.mission.wire import Announcement, encode_announcement
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire.messages import StateMessage, encode, encode_batch
from tests.cli_helpers import flotilla
from tests.conftest import scenario_data
from tests.rrd_helpers import temporal_rows, temporal_values, verify
from tests.test_mission_replay import LINE_CHANGES, MISSION, SCRIPT, line_file, write_script

ACCEPTED_STEPS = [400, 800, 1200, 1400]  # SCRIPT's four accepted commands; 1500 is refused
EVERY = 500  # PLAN_REFRESH_S at the line's dt (0.01 s)


@pytest.fixture(scope="module")
def line() -> Scenario:
    """The scenario of tests.test_mission_replay's line_file: straight_line for 40 s."""
    return parse_scenario(scenario_data("straight_line") | LINE_CHANGES, "straight_line")


# --- the pure part ----------------------------------------------------------------------------


def test_the_plan_is_the_reference_ahead_to_the_horizon_or_the_end(line: Scenario) -> None:
    path = line.leader.path
    xy = plan_ahead(path, 2.0, line.duration)
    assert len(xy) == round(PLAN_AHEAD_S / PLAN_SPACING_S) + 1
    assert xy[0] == pytest.approx(path.at(2.0).p) and xy[-1] == pytest.approx(path.at(32.0).p)
    near_end = plan_ahead(path, line.duration - 1.0, line.duration)
    assert near_end[-1] == pytest.approx(path.at(line.duration).p)
    assert len(near_end) == round(1.0 / PLAN_SPACING_S) + 1
    at_end = plan_ahead(path, line.duration, line.duration)
    assert len(at_end) == 2 and (at_end[0] == at_end[1]).all()


def test_each_mission_is_what_the_leader_knew_after_that_command(line: Scenario) -> None:
    records, _ = script_records(line, MISSION)
    whole = mission_of(line, records)
    after = list(missions(initial(whole), records))
    assert len(after) == len(records)
    # the last is the whole mission; the first (a speed change) knows nothing of the hold
    for t in (3.0, 9.0, 16.0, 30.0):
        assert after[-1].at(t).p == whole.at(t).p
    speed, hold = records[0].step * line.dt, records[1].step * line.dt
    assert after[0].at(hold - 1.0).p == whole.at(hold - 1.0).p
    assert math.dist(after[0].at(hold + 10.0).p, whole.at(hold + 10.0).p) > 1.0
    assert after[0].at(speed - 1.0).p == initial(whole).at(speed - 1.0).p


def test_the_plan_is_refreshed_between_commands_from_the_mission_known_there(
    line: Scenario,
) -> None:
    assert refresh_every(line.dt) == EVERY == round(PLAN_REFRESH_S / line.dt)
    records, _ = script_records(line, MISSION)
    first = initial(mission_of(line, records))
    after = list(missions(first, records))
    known = [(0, first), *zip((r.step for r in records), after, strict=True)]
    assert known_at(known, 399) is first and known_at(known, 400) is after[0]
    assert known_at(known, 1399) is after[2] and known_at(known, 10**6) is after[3]
    # every multiple of EVERY from lo to hi, both included, none at a command's own step
    assert [s for s, _ in refreshes(known, 1, 1000, EVERY)] == [500, 1000]
    assert [s for s, _ in refreshes(known, 500, 500, EVERY)] == [500]
    assert refreshes(known, 501, 999, EVERY) == []
    at_command = [(0, first), (500, after[0])]
    assert [s for s, _ in refreshes(at_command, 0, 1500, EVERY)] == [1000, 1500]
    rows = planned(first, records, line.steps, EVERY)
    assert [s for s, _ in rows] == [0, 400, 500, 800, 1000, 1200, 1400, 1500, 2000, 2500, 3000,
                                    3500, 4000]
    for step, mission in rows:  # each from the commands at or before its step, and only them
        assert mission == known_at(known, step)
        assert mission == mission_of(line, tuple(r for r in records if r.step <= step)), step
    # deterministic: the same records, the same plans, bit for bit
    again = planned(initial(mission_of(line, records)), records, line.steps, EVERY)
    for (s1, m1), (s2, m2) in zip(rows, again, strict=True):
        assert s1 == s2
        assert (plan_ahead(m1, s1 * line.dt, line.duration)
                == plan_ahead(m2, s2 * line.dt, line.duration)).all()


def test_entries_are_in_step_order_refusals_at_the_last_step_at_most() -> None:
    records = (Record(100, 1.0, Speed(0.5)), Record(300, 3.0, Hold()))
    refusals = (Refusal(300, 3.0, Speed(40.0), "too fast"), Refusal(9000, 90.0, Hold(), "late"))
    got = entries(records, refusals, 2000)
    assert [(e.step, e.refused) for e in got] == [(100, False), (300, False), (300, True),
                                                  (2000, True)]
    assert got[0].text == "speed 0.5 m/s" and got[2].text == "refused: speed 40 m/s: too fast"


# --- the recordings ---------------------------------------------------------------------------


def texts(rrd: Path) -> list[tuple[int, str, str]]:
    text = temporal_values(rrd, "/mission/commands", "TextLog:text")
    level = dict(temporal_values(rrd, "/mission/commands", "TextLog:level"))
    return [(s, t[0], level[s][0]) for s, t in text]


def plans(rrd: Path) -> dict[int, np.ndarray]:
    rows = temporal_values(rrd, "/map/plan", "LineStrips2D:strips")
    assert all(len(strips) == 1 for _, strips in rows)  # one polyline a row
    return {s: np.array(strips[0]) for s, strips in rows}


def assert_plans_are_the_leaders(got: dict[int, np.ndarray], sc: Scenario,
                                 records: tuple[Record, ...], since: int = 0) -> None:
    """At 0, at each record's step and at each multiple of EVERY from `since` on, the plan
    of the mission the records at or before the step make (mission_of: not the view's)."""
    commands = {r.step for r in records}
    refreshed = set(range(-(-since // EVERY) * EVERY, sc.steps + 1, EVERY)) - commands - {0}
    assert sorted(got) == sorted({0} | commands | refreshed)
    for step in sorted(got):
        mission: Mission = mission_of(sc, tuple(r for r in records if r.step <= step))
        expected = plan_ahead(mission, step * sc.dt, sc.duration)
        assert got[step] == pytest.approx(expected, abs=1e-4), step  # float32 in the file


def test_simulate_with_commands_shows_them_and_the_plans(tmp_path: Path, line: Scenario) -> None:
    out = tmp_path / "run"
    r = flotilla("simulate", str(line_file(tmp_path)), "--commands",
                 str(write_script(tmp_path / "mission.toml", SCRIPT)), "--out", str(out),
                 "--engine", "scalar")
    assert r.returncode == 0, r.stderr
    rrd = out / "recording.rrd"
    assert verify(rrd).returncode == 0
    records = parse_records((out / "commands.jsonl").read_text())
    assert [rec.step for rec in records] == ACCEPTED_STEPS
    shown = texts(rrd)
    assert [(s, lvl) for s, _, lvl in shown] == [(400, "INFO"), (800, "INFO"), (1200, "INFO"),
                                                 (1400, "INFO"), (1500, "WARN")]
    assert [t for _, t, _ in shown[:4]] == [describe(rec.command) for rec in records]
    assert shown[0][1] == "speed 0.6 m/s" and shown[3][1].startswith("formation 1 -> (-3, 0)")
    assert shown[4][1].startswith("refused: speed 40 m/s: ") and "too fast" in shown[4][1]
    got = plans(rrd)
    assert_plans_are_the_leaders(got, line, records)
    # the plan at the hold comes to rest: its last points are one
    held = got[800]
    assert math.dist(held[-1], held[-2]) < 1e-6
    # at the start, at each command and between them: a plan ahead of the leader to the end
    assert temporal_rows(rrd)["/map/plan"] == 1 + 4 + 8
    assert max(got) == line.steps


def test_a_run_without_commands_shows_none(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = flotilla("simulate", str(line_file(tmp_path)), "--out", str(out), "--engine", "scalar")
    assert r.returncode == 0, r.stderr
    rows = temporal_rows(out / "recording.rrd")
    assert "/map/plan" not in rows and "/mission/commands" not in rows


def leader_telemetry(sc: Scenario, lo: int, hi: int) -> bytes:
    """A batch of the leader's messages, one every ten steps from lo to hi: all the observer
    needs to know the time."""
    zero = (0.0, 0.0, 0.0)
    return encode_batch([encode(StateMessage(0, k, k * sc.dt, 0.0, zero, zero, zero, zero, zero,
                                             None)) for k in range(lo, hi + 1, 10)])


def plan_rows(rrd: Path) -> list[int]:
    """The steps of every row of the plan, in step order, a step drawn again as often."""
    return [s for s, _ in temporal_values(rrd, "/map/plan", "LineStrips2D:strips")]


def test_the_observer_shows_the_announced_commands(tmp_path: Path, line: Scenario) -> None:
    """Live: the leader's announcements, as the observer's Ingest takes them (no Zenoh): each
    entered once, a repeated one dropped, a bad one counted; one beyond a gap entered at once
    and the gap filled from the leader's mission state; the plan refreshed as the leader's
    telemetry says time goes on, those drawn before the state came drawn again."""
    from flotilla.observer.mission_view import show_mission
    from flotilla.observer.process import Ingest
    from flotilla.observer.rerun_log import close_recording, open_recording

    records, _ = script_records(line, MISSION)
    assert [r.step for r in records] == ACCEPTED_STEPS
    rrd = tmp_path / "recording.rrd"
    logger = open_recording(line, rrd)
    view = show_mission(logger, live=True)
    ingest = Ingest(line, logger, view)
    ingest.payload(leader_telemetry(line, 0, 600))
    ingest.log()  # no command yet: nothing drawn
    for index in (0, 1, 1):  # the second again: taken once
        ingest.announcement(encode_announcement(Announcement(index, records[index])))
    ingest.announcement(b"\x93not an announcement")
    ingest.announcement(encode_announcement(Announcement(3, records[3])))  # 2 missed
    assert view.wants_state and view.count == 2
    ingest.log()  # at 600: the refresh at 500
    ingest.payload(leader_telemetry(line, 610, 2600))
    ingest.log()  # 1000 to 2500, from what it knows: the speed change and the hold
    assert view.drawn == 2600
    ingest.state(b"\xff not a state")
    ingest.state(encode_state(MissionState(records)).encode())
    assert not view.wants_state and view.count == 4
    ingest.payload(leader_telemetry(line, 2610, line.steps))
    for _ in range(3):
        ingest.log()
    close_recording(logger)
    assert ingest.bad_announcements == 2
    shown = texts(rrd)
    assert [(s, t) for s, t, _ in shown] == [(r.step, describe(r.command)) for r in records]
    assert plan_rows(rrd) == [0, 400, 500, 800, 1000, 1200, 1400, 1500, 1500, 2000, 2000,
                              2500, 2500, 3000, 3500, 4000]
    assert_plans_are_the_leaders(plans(rrd), line, records)  # the later row at each step


def test_an_observer_that_starts_late_takes_the_mission_state(
    tmp_path: Path, line: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """It starts at 22 s: the state holds the four commands, which it enters and draws the
    plans of, and the refreshes from the last one at or before its first step (2000) on, at
    most CATCH_UP a take (2 here: the rest at the next takes)."""
    from flotilla.observer import mission_view
    from flotilla.observer.process import Ingest
    from flotilla.observer.rerun_log import close_recording, open_recording

    monkeypatch.setattr(mission_view, "CATCH_UP", 2)
    records, _ = script_records(line, MISSION)
    rrd = tmp_path / "recording.rrd"
    logger = open_recording(line, rrd)
    view = mission_view.show_mission(logger, live=True)
    ingest = Ingest(line, logger, view)
    ingest.payload(leader_telemetry(line, 2200, 2200))
    ingest.log()
    assert view.since == 2000 and view.drawn == 1999  # no command yet: nothing drawn
    ingest.state(encode_state(MissionState(records)).encode())
    assert view.drawn == 2200  # the refresh at 2000, at once
    ingest.payload(leader_telemetry(line, 2210, line.steps))
    drawn = []
    for _ in range(3):
        ingest.log()
        drawn.append(view.drawn)
    assert drawn == [2200 + 2 * EVERY, line.steps, line.steps]
    close_recording(logger)
    assert [s for s, _, _ in texts(rrd)] == ACCEPTED_STEPS
    assert_plans_are_the_leaders(plans(rrd), line, records, since=2000)
    assert plan_rows(rrd) == [0, *ACCEPTED_STEPS, 2000, 2500, 3000, 3500, 4000]


@pytest.mark.slow
def test_a_lockstep_run_with_commands_shows_them(tmp_path: Path, line: Scenario) -> None:
    """Its recording is made from the vessels' logs after the run (launch/results/merge.py):
    the same commands and plans as simulate's, the script's refusal among them."""
    out = tmp_path / "run"
    r = flotilla("run", str(line_file(tmp_path)), "--commands",
                 str(write_script(tmp_path / "mission.toml", SCRIPT)), "--out", str(out),
                 "--quiet", "--viewer", "none", "--clock", "lockstep", timeout=300)
    assert r.returncode == 0, r.stderr
    rrd = out / "recording.rrd"
    records = parse_records((out / "commands.jsonl").read_text())
    shown = texts(rrd)
    assert [s for s, _, _ in shown] == [*ACCEPTED_STEPS, 1500] and shown[-1][2] == "WARN"
    assert_plans_are_the_leaders(plans(rrd), line, records)
