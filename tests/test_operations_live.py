"""An operator commands a running realtime fleet (issue 22, docs/operations.md): one `flotilla
run` of the paper's fleet on a straight line, started on its slots, that a test thread sends
a refused speed, a refused slot, a speed, a hold, a resume and a formation change, and one
command from a vessel's certificate; every answer checked as it comes, and after the run the
record (commands.jsonl) and the formation's convergence after each command, measured against
the slots as the run's own commands moved them."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flotilla.common.mission.commands import Formation, Hold, Resume, Speed, parse_records
from flotilla.common.mission.replay import commanded
from flotilla.common.mission.wire import Answer
from flotilla.common.results.metrics import edge_series
from flotilla.common.scenario.parse import parse_scenario
from flotilla.launch.operator import NoAnswer, Operator, run_connection
from flotilla.launch.results.files import read_trajectory
from tests.cli_helpers import ROOT, to_toml
from tests.conftest import scenario_data

pytestmark = [pytest.mark.slow, pytest.mark.serial]

DURATION_S = 32.0
SETTLED_M = 0.01  # the issue's: errors back under 1 cm after each command
WIDER = {1: (3.5, 3.5), 2: (-3.5, 3.5), 3: (-3.5, -3.5), 4: (3.5, -3.5)}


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


def wait_for_steps(run: Path, launcher: subprocess.Popen[str]) -> float:
    """When the fleet started stepping (every vessel's log begun), on this clock."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        assert launcher.poll() is None, launcher.communicate()
        logs = [run / "vessels" / f"{v}.msgs" for v in range(5)]
        if (run / "operator.json").exists() and all(
                p.exists() and p.stat().st_size > 0 for p in logs):
            return time.monotonic()
        time.sleep(0.05)
    raise AssertionError("the fleet did not start stepping")


def test_an_operator_commands_a_running_realtime_fleet(tmp_path: Path) -> None:
    scenario_file = tmp_path / "operations_live.toml"
    scenario_file.write_text(to_toml(on_slots()))
    run = tmp_path / "run"
    launcher = subprocess.Popen(
        [sys.executable, "-m", "flotilla.launch", "run", str(scenario_file), "--clock",
         "realtime", "--out", str(run), "--quiet", "--viewer", "none"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    answers: list[tuple[str, Answer]] = []
    try:
        began = wait_for_steps(run, launcher)

        def at(t: float) -> None:  # t s into the run, roughly (start-up is a few steps)
            time.sleep(max(0.0, began + t - time.monotonic()))

        with Operator(run, name="test") as op:
            at(1.0)
            too_fast = op.send(Speed(50.0))
            assert not too_fast.accepted and "too fast" in (too_fast.reason or ""), too_fast
            stranger = op.send(Formation({9: (0.0, 9.0)}, 3.0))
            assert not stranger.accepted and "no follower 9" in (stranger.reason or "")
            for t, command in ((2.0, Speed(0.5)), (6.0, Hold()), (12.0, Resume()),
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
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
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
