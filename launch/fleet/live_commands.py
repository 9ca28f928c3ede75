"""What a run's results are measured against once an operator has commanded it live: the
scenario as the leader's accepted commands made it (docs/operations.md).

What it sees: the scenario the launcher started the fleet with (the file's, or one commanded
by --commands, whose records the leader's commands.jsonl starts with) and the run directory's
commands.jsonl, which the leader appends each accepted command to. The metrics then measure
the followers against the slots as the commanded formation changes moved them, and a run an
abort ended is complete at the abort's step (common.mission.live.running).
"""

from __future__ import annotations

from pathlib import Path

from flotilla.common.mission import live
from flotilla.common.scenario.scenario import Scenario
from flotilla.launch.inputs.commands_file import Commands
from flotilla.leader.operator_channel import COMMANDS_JSONL, recorded_state


def run_commands(scenario: Scenario, out: Path, replayed: Commands | None
                 ) -> tuple[Scenario, Commands | None]:
    """The scenario under every command the leader accepted (`scenario` itself where it
    accepted none beyond those replayed), and those commands, for metrics.json."""
    records = recorded_state(out).records
    known = () if replayed is None else replayed.records
    if len(records) <= len(known):
        return scenario, replayed
    mission = live.extend(live.initial_mission(scenario), records[len(known):], len(known))
    commands = Commands(out / COMMANDS_JSONL, replayed is not None and replayed.scripted,
                        records, () if replayed is None else replayed.refusals)
    return live.running(scenario, mission, records), commands
