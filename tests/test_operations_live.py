"""An operator commands a running fleet (issue 22, docs/operations.md).

- One realtime `flotilla run` of the paper's fleet on a straight line, started on its slots,
  that a test thread sends a refused speed, a refused slot, a refused turn, new waypoints, a
  hold, a resume and a formation change, and one command from a vessel's certificate (no
  credentials at all: tests/test_operator_channel.py); every answer checked as it
  comes, and after the run the record (commands.jsonl) and the formation's convergence after
  each command, measured against the slots as the run's own commands moved them.
- An abort mid-run: accepted, every process ends at its step, the results end there, and
  nothing after it changes anything.
- A follower killed and restarted (the scenario's fault script) after a formation change
  comes back in the new formation.
- A lockstep fleet under a scripted mission (`run --commands`) and live commands: the run's
  commands.jsonl replayed by `flotilla simulate --commands` equals it to 1e-9.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flotilla.agents.vessel_log import read_log
from flotilla.common.mission.commands import (
    Abort,
    Formation,
    Hold,
    Resume,
    Speed,
    Waypoints,
    parse_records,
)
from flotilla.common.mission.replay import commanded
from flotilla.common.mission.wire import Answer
from flotilla.common.results.metrics import edge_series
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.simulation.fleet import simulate
from flotilla.launch.operator import NoAnswer, Operator, run_connection
from flotilla.launch.results.files import read_trajectory
from tests.cli_helpers import ROOT, flotilla, to_toml
from tests.conftest import scenario_data

# the realtime runs are on the wall clock (serial: one at a time, conftest.py); the lockstep one
# is not
pytestmark = pytest.mark.slow

DURATION_S = 32.0
SETTLED_M = 0.01  # the issue's: errors back under 1 cm after each command
WIDER = {1: (3.5, 3.5), 2: (-3.5, 3.5), 3: (-3.5, -3.5), 4: (3.5, -3.5)}
# new waypoints at 2 s: a turn of 20 degrees at 6 m, done before the hold (3 mm at most in
# simulate); a right angle on a 1.5 m radius asks the leader for more yaw moment than it may use
TURN = Waypoints(((6.0, 0.0), (20.0, 5.0)))
SHARP_TURN = Waypoints(((10.0, 0.0), (10.0, 20.0)), turn_radius=1.5)


def on_slots() -> dict[str, Any]:
    """straight_line, its followers started on their slots at the leader's speed: every
    error the run measures is a command's."""
    data = copy.deepcopy(scenario_data("straight_line"))
    data.update(name="operations_live", duration=DURATION_S)
    data["leader"]["start"] = [0.0, 0.0]
    for f in data["follower"]:
        f["pose"] = [f["slot"][0], f["slot"][1], 0.0]
        f["velocity"] = [data["leader"]["speed"], 0.0, 0.0]
    return data


def wait_for_steps(run: Path, launcher: subprocess.Popen[str], vessels: int = 5) -> float:
    """When the fleet started stepping (every vessel's log begun), on this clock."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        assert launcher.poll() is None, launcher.communicate()
        logs = [run / "vessels" / f"{v}.msgs" for v in range(vessels)]
        if (run / "operator.json").exists() and all(
                p.exists() and p.stat().st_size > 0 for p in logs):
            return time.monotonic()
        time.sleep(0.05)
    raise AssertionError("the fleet did not start stepping")


@contextlib.contextmanager
def launched(run: Path, *args: str) -> Iterator[subprocess.Popen[str]]:
    """`flotilla ARGS` (a run into `run`), its launcher in a process group of its own; at the
    end, whatever of it is left is ended: the launcher by its group (a SIGTERM first, which
    has it stop its vessels), then any process the run listed (DIR/processes.json: each in a
    session of its own) that outlived it, by its group."""
    launcher = subprocess.Popen(
        [sys.executable, "-m", "flotilla.launch", *args], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        yield launcher
    finally:
        if launcher.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(launcher.pid, signal.SIGTERM)
            try:
                launcher.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(launcher.pid, signal.SIGKILL)
                launcher.communicate()
        for pid in left_running(run):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)


def left_running(run: Path) -> list[int]:
    """The processes the run listed in DIR/processes.json (the launcher's children, the
    vessels restarted after a kill among them) that are still running: each one's pid is its
    process group's (the launcher starts each in a session of its own)."""
    try:
        doc = json.loads((run / "processes.json").read_text())
    except FileNotFoundError:
        return []
    left = []
    for name, pid in doc.items():
        if name == "launcher":
            continue
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...: a zombie ("Z") has ended; its group is its own
        state, _, pgrp = stat.rsplit(")", 1)[1].split()[:3]
        if state != "Z" and int(pgrp) == pid:
            left.append(pid)
    return left


def run_argv(scenario_file: Path, run: Path, clock: str = "realtime") -> tuple[str, ...]:
    return ("run", str(scenario_file), "--clock", clock, "--out", str(run), "--quiet",
            "--viewer", "none")


@pytest.mark.serial
def test_an_operator_commands_a_running_realtime_fleet(tmp_path: Path) -> None:
    scenario_file = tmp_path / "operations_live.toml"
    scenario_file.write_text(to_toml(on_slots()))
    run = tmp_path / "run"
    answers: list[tuple[str, Answer]] = []
    with launched(run, *run_argv(scenario_file, run)) as launcher:
        began = wait_for_steps(run, launcher)

        def at(t: float) -> None:  # t s into the run, roughly (start-up is a few steps)
            time.sleep(max(0.0, began + t - time.monotonic()))

        with Operator(run, name="test") as op:
            at(1.0)
            too_fast = op.send(Speed(50.0))
            assert not too_fast.accepted and "too fast" in (too_fast.reason or ""), too_fast
            stranger = op.send(Formation({9: (0.0, 9.0)}, 3.0))
            assert not stranger.accepted and "no follower 9" in (stranger.reason or "")
            sharp = op.send(SHARP_TURN)
            assert not sharp.accepted and "tau2_max" in (sharp.reason or ""), sharp
            for t, command in ((2.0, TURN), (11.0, Hold()), (14.0, Resume()),
                               (16.0, Formation(WIDER, 4.0))):
                at(t)
                answer = op.send(command)
                assert answer.accepted, answer
                answers.append((type(command).__name__, answer))
            # a vessel's certificate: its command never reaches the leader's queryable
            vessel = replace(run_connection(run), config=run / ".secrets" / "vessel-1.json5")
            with Operator(vessel, timeout_s=2.0) as impostor, pytest.raises(NoAnswer):
                impostor.send(Hold())
        out, err = launcher.communicate(timeout=DURATION_S + 60)
    assert launcher.returncode == 0, out + err
    assert "dropped" not in err, err  # no message rejected as implausible, live or not

    dt = 0.01
    records = parse_records((run / "commands.jsonl").read_text())
    assert [type(r.command).__name__ for r in records] == [k for k, _ in answers]
    for r, (_, a) in zip(records, answers, strict=True):
        assert (r.step, r.at_s) == (a.step, a.at_s) and a.at_s == pytest.approx(a.step * dt)
    formation = answers[-1][1]
    assert formation.step is not None and formation.step >= 100  # a second ahead, at least
    doc = json.loads((run / "metrics.json").read_text())
    assert doc["complete"] and len(doc["commands"]["accepted"]) == 4

    # converged after each: the largest edge error over the last second before the next
    # command (and the run's end) is under 1 cm, against the slots the commands moved
    sc = commanded(parse_scenario(on_slots()), records)
    series = edge_series(sc.formation, read_trajectory(run / "trajectory.csv", dt),
                         sc.schedule)
    t = series[0].t
    error = np.max(np.vstack([s.position for s in series]), axis=0)
    ends = [r.at_s for r in records[1:]] + [DURATION_S]
    figures = []
    for r, end in zip(records, ends, strict=True):
        window = (t >= r.at_s) & (t <= end)
        late = (t > end - 1.0) & (t <= end)
        figures.append((type(r.command).__name__, float(error[window].max()),
                        float(error[late].max())))
    print("peak and settled error after each command (m):", figures)
    for name, _, settled in figures:
        assert settled < SETTLED_M, (name, figures)


def wait_for_step(run: Path, launcher: subprocess.Popen[str], vessel: int,
                  step: int | None) -> None:
    """Until `vessel`'s log holds `step` (a lockstep vessel writes it every FLUSH_EVERY)."""
    assert step is not None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        assert launcher.poll() is None, launcher.communicate()
        log = read_log(run, vessel)
        if log and log[-1].step >= step:
            return
        time.sleep(0.05)
    raise AssertionError(f"vessel {vessel} did not reach step {step}")


def last_steps(run: Path, dt: float) -> dict[int, int]:
    """Each vessel's last step in trajectory.csv."""
    last: dict[int, int] = {}
    for m in read_trajectory(run / "trajectory.csv", dt):
        last[m.vessel] = max(last.get(m.vessel, -1), m.step)
    return last


# --- abort -------------------------------------------------------------------------------------

ABORT_RUN_S = 20.0
ABORT_AT_S = 3.0


@pytest.mark.serial
def test_an_abort_ends_a_realtime_run_at_its_step_with_its_results(tmp_path: Path) -> None:
    """An abort mid-run: accepted with its step (a lead ahead); a command after it, while the
    leader still steps towards it, is refused (nothing can change an aborted mission); every
    process ends at the abort's step, the results are those of the run up to it (complete
    there), and once the run has ended no leader answers at all: an operator already
    connected gets no answer, and `flotilla command DIR` says the run has ended (exit 2: its
    credentials went with it)."""
    data = on_slots() | {"duration": ABORT_RUN_S}
    scenario_file = tmp_path / "abort.toml"
    scenario_file.write_text(to_toml(data))
    run = tmp_path / "run"
    with launched(run, *run_argv(scenario_file, run)) as launcher:
        began = wait_for_steps(run, launcher)
        with Operator(run, name="test") as op:
            time.sleep(max(0.0, began + ABORT_AT_S - time.monotonic()))
            abort = op.send(Abort())
            assert abort.accepted and abort.step is not None, abort
            after = op.send(Hold())
            assert not after.accepted and "aborted" in (after.reason or ""), after
            out, err = launcher.communicate(timeout=ABORT_RUN_S + 60)
            op.timeout_s = 2.0
            with pytest.raises(NoAnswer):  # the leader is gone, and its queryable with it
                op.send(Hold())
        assert left_running(run) == []
    assert launcher.returncode == 0, out + err
    assert "stopped" not in err and "dropped" not in err, err  # every vessel ended its loop

    dt = 0.01
    end = abort.step
    assert abort.at_s == pytest.approx(end * dt)
    assert ABORT_AT_S < end * dt < ABORT_RUN_S  # a lead ahead of the command, before the end
    record, = parse_records((run / "commands.jsonl").read_text())
    assert isinstance(record.command, Abort) and (record.step, record.at_s) == (end, abort.at_s)
    # every vessel stepped up to the abort's step and no further
    assert last_steps(run, dt) == {v: end for v in range(5)}
    doc = json.loads((run / "metrics.json").read_text())
    assert doc["complete"] and doc["rows_per_vessel"] == {str(v): end + 1 for v in range(5)}
    assert [a["step"] for a in doc["commands"]["accepted"]] == [end]
    assert doc["commands"]["accepted"][0]["command"] == {"kind": "abort"}

    r = flotilla("command", str(run), "hold", timeout=60)
    assert r.returncode == 2 and "the run has ended" in r.stderr, r.stderr


# --- a follower restarted after a formation change ---------------------------------------------

RESTART_RUN_S = 25.0
CHANGE_SENT_S = 1.0  # the change takes effect a second later, over CHANGE_S
CHANGE_S = 2.0
KILLED = 3  # follows the leader; follower 4 follows it (and 2)
KILL_AT_S = 6.0  # simulated time: the change is over by then
DOWN_S = 1.5


@pytest.mark.serial
def test_a_follower_restarted_after_a_formation_change_comes_back_in_it(
        tmp_path: Path) -> None:
    """A formation change, then follower 3 killed and restarted (the scenario's fault script):
    the restarted process, which never heard the announcement, asks the leader's mission
    state and comes back to its new slot (the old one is 0.7 m away), and its out-neighbour
    with it: every edge's error against the commanded slots is under 1 cm at the end."""
    data = on_slots() | {"duration": RESTART_RUN_S}
    data["fault"] = [{"vessel": KILLED, "kind": "kill", "at_s": KILL_AT_S,
                      "duration_s": DOWN_S}]
    scenario_file = tmp_path / "restart.toml"
    scenario_file.write_text(to_toml(data))
    run = tmp_path / "run"
    with launched(run, *run_argv(scenario_file, run)) as launcher:
        began = wait_for_steps(run, launcher)
        with Operator(run, name="test") as op:
            time.sleep(max(0.0, began + CHANGE_SENT_S - time.monotonic()))
            change = op.send(Formation(WIDER, CHANGE_S))
            assert change.accepted and change.at_s is not None, change
        out, err = launcher.communicate(timeout=RESTART_RUN_S + 60)
        assert left_running(run) == []
    assert launcher.returncode == 0, out + err
    assert "dropped" not in err, err

    dt = 0.01
    doc = json.loads((run / "metrics.json").read_text())
    done = {f["what"]: f["t"] for f in doc["faults"] if f["vessel"] == KILLED}
    assert set(done) == {"kill", "restart"}, doc["faults"]
    # the change was over before the kill: the restarted process can only know of it by asking
    assert change.at_s + CHANGE_S < done["kill"], (change, done)
    assert doc["neighbours"][str(KILLED)]["down_steps"] > 0
    assert doc["complete"]

    records = parse_records((run / "commands.jsonl").read_text())
    assert [type(r.command) for r in records] == [Formation]
    base = parse_scenario(data)
    rows = read_trajectory(run / "trajectory.csv", dt)
    new = {s.name: s for s in edge_series(base.formation, rows,
                                          commanded(base, records).schedule)}
    old = {s.name: s for s in edge_series(base.formation, rows)}
    name = next(n for n in new if n.startswith(f"{KILLED}<-"))
    t = new[name].t
    back = t > done["restart"]
    last = t > RESTART_RUN_S - 1.0
    figures = {n: (float(s.position[back].max()), float(s.position[last].max()),
                   float(old[n].position[last].max())) for n, s in new.items()}
    print("after the restart: peak, last second's against the new slots, against the old:",
          figures)
    for n, (_, settled, _) in figures.items():
        assert settled < SETTLED_M, (n, figures)
    # and not by chance: the old slot of the restarted follower is far from where it is
    assert figures[name][2] > 0.5, figures


# --- a lockstep fleet, under a script and live commands ------------------------------------------

LOCKSTEP_RUN_S = 600.0  # lockstep outruns the wall clock: long enough to be commanded, and the
# abort ends it (at some 10-60 s of simulated time)
SCRIPTED = [{"at_s": 0.5, "kind": "speed", "speed": 0.7}]


def test_live_commands_to_a_lockstep_fleet_replay_equal_to_it(tmp_path: Path) -> None:
    """`flotilla run --commands SCRIPT --clock lockstep`, then sent a speed, a formation change
    and an abort as soon as it steps: each accepted at a step of its own; the record holds the
    script's command and then the live ones; before the live speed's step the leader is where
    the script alone had it, after it not; the run ends at the abort's step; and `flotilla
    simulate SCENARIO --commands DIR/commands.jsonl` equals the run to 1e-9."""
    from tests.test_fleet_processes import assert_equal_to_reference

    data = on_slots() | {"duration": LOCKSTEP_RUN_S, "safety": {"filter": False}}
    scenario_file = tmp_path / "lockstep.toml"
    scenario_file.write_text(to_toml(data))
    script = tmp_path / "script.toml"
    script.write_text(to_toml({"command": SCRIPTED}))
    run = tmp_path / "run"
    with launched(run, *run_argv(scenario_file, run, "lockstep"), "--commands",
                  str(script)) as launcher:
        wait_for_steps(run, launcher)
        with Operator(run, name="test") as op:
            answers = [op.send(c) for c in (Speed(0.5), Formation(WIDER, 2.0))]
            assert all(a.accepted for a in answers), answers
            # the abort once the leader is past the change's step: the change moves the
            # followers for the abort's lead at least
            wait_for_step(run, launcher, 0, answers[-1].step)
            answers.append(op.send(Abort()))
        out, err = launcher.communicate(timeout=300)
        assert left_running(run) == []
    assert all(a.accepted for a in answers), answers
    doc = json.loads((run / "metrics.json").read_text())
    # cut by the abort in the middle of the change: not converged, and the exit says so
    assert launcher.returncode == (0 if doc["converged"] else 1), out + err

    dt = 0.01
    records = parse_records((run / "commands.jsonl").read_text())
    assert [type(r.command) for r in records] == [Speed, Speed, Formation, Abort]
    assert records[0].step == 50  # the script's, decided before the start
    for r, a in zip(records[1:], answers, strict=True):
        assert (r.step, r.at_s) == (a.step, a.at_s)
    speed, change, abort = answers
    assert speed.step is not None and change.step is not None and abort.step is not None
    assert 50 < speed.step <= change.step
    assert change.step + 100 <= abort.step < round(LOCKSTEP_RUN_S / dt)
    assert last_steps(run, dt) == {v: abort.step for v in range(5)}
    assert doc["complete"] and len(doc["commands"]["accepted"]) == 4

    # the live speed took effect at its step: up to it the leader is the script's alone
    base = parse_scenario(data)
    scripted = replace(commanded(base, records[:1]), duration=abort.step * dt)
    alone = {m.step: m.pose for m in simulate(scripted) if m.vessel == 0}
    leader = {m.step: m.pose for m in read_trajectory(run / "trajectory.csv", dt)
              if m.vessel == 0}
    before = max(abs(leader[k][0] - alone[k][0]) for k in range(speed.step + 1))
    assert before <= 1e-9, before
    assert abs(leader[abort.step][0] - alone[abort.step][0]) > 0.01

    # the run's own record replays it
    again = tmp_path / "again"
    replay = flotilla("simulate", str(scenario_file), "--commands",
                      str(run / "commands.jsonl"), "--out", str(again), timeout=300)
    # the same verdict, and no command refused or left out
    assert replay.returncode == launcher.returncode and replay.stderr == "", replay.stderr
    assert_equal_to_reference(run, read_trajectory(again / "trajectory.csv", dt), dt)
