"""The leader process's live mission (issue 22): the operator channel on its session, served
once a step, each command decided on the Mission in force (common.mission.live.decide) and,
accepted, swapped into the leader's reference from its effective step on.

What it sees: the leader's session, its stepper (the virtual leader or the real one: both
give the reference's heading at the next step and take a new path, leader.virtual and
leader.vessel), the scenario it runs (the scenario file's, or one commanded by --commands,
whose `known` records are the first of commands.jsonl) and its run directory. What it does
between two steps (agents.shell.StepHook): serve the channel; after an accepted abort, tell
the loop that the run ends at the abort's step.

The channel's record (commands.jsonl) is rewritten at the start with the records the run
starts from (none, or --commands'), so a run directory used again holds this run's commands
alone; a leader that resumes (--resume) takes up the mission its commands.jsonl holds.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import zenoh

from flotilla.agents import atomic_file
from flotilla.common.control.reference import PathLike
from flotilla.common.link.plausibility import Bounds
from flotilla.common.mission import live
from flotilla.common.mission.commands import Abort, Command, Hold, Record, format_records
from flotilla.common.mission.plan import Mission, Refused
from flotilla.common.mission.state import MissionState
from flotilla.common.scenario.message_bounds import bounds_of
from flotilla.common.scenario.scenario import Scenario
from flotilla.leader.operator_channel import COMMANDS_JSONL, OperatorChannel, recorded_state


class Steerable(Protocol):
    """A leader whose reference can change path (leader.virtual, leader.vessel)."""

    @property
    def heading(self) -> float: ...

    def follow(self, path: PathLike, bounds: Bounds) -> None: ...


class MissionControl:
    """The leader's side of a live mission, hosted on its session (the module docstring)."""

    def __init__(self, session: zenoh.Session, fleet: str, scenario: Scenario,
                 leader: Steerable, out: Path, known: tuple[Record, ...] = (),
                 resume: bool = False) -> None:
        self.scenario = scenario
        self.leader = leader
        self.lead_s = live.formation_lead_s(scenario.network.policy.lost_after_s)
        state = recorded_state(out) if resume else MissionState(known)
        if not resume:
            atomic_file.write_text(out / COMMANDS_JSONL, format_records(known))
        self.known = len(known)
        self.mission: Mission = live.extend(live.initial_mission(scenario),
                                            state.records[self.known:], self.known)
        self.next_step = 0
        self.end: int | None = None
        if state.records[self.known:]:
            self._steer(state.records)
        # a first plan imports scipy and builds its polynomials (0.4-0.9 s): here, before the
        # first step, not in the step loop at the first command
        live.decide(scenario, self.mission, Hold(), 0, leader.heading, self.lead_s, None)
        self.channel = OperatorChannel(session, fleet, self.decide, out, state)

    def decide(self, command: Command) -> Record | Refused:
        """The channel's decision (in the step loop's thread, between two steps)."""
        records = self.channel.state.records
        out = live.decide(self.scenario, self.mission, command, self.next_step,
                          self.leader.heading, self.lead_s, records[-1] if records else None)
        if isinstance(out, Refused):
            return out
        self.mission, record = out
        self._steer((*records, record))
        if isinstance(command, Abort):
            self.end = record.step
        return record

    def _steer(self, records: tuple[Record, ...]) -> None:
        running = live.running(self.scenario, self.mission, records)
        self.leader.follow(self.mission, bounds_of(running))

    def between(self, step: int) -> int | None:
        self.next_step = step + 1
        self.channel.serve()
        return self.end

    def close(self) -> None:
        self.channel.close()


def hosted(fleet: str, scenario: Scenario, leader: Steerable, out: Path,
           known: tuple[Record, ...], resume: bool, insecure: bool
           ) -> Callable[[zenoh.Session], MissionControl]:
    """The hook factory agents.process.run_process calls with the leader's session."""
    if insecure:
        print("flotilla leader: the operator channel is open to anyone on the network "
              "(--insecure): any process may command this fleet", file=sys.stderr, flush=True)

    def make(session: zenoh.Session) -> MissionControl:
        return MissionControl(session, fleet, scenario, leader, out, known, resume)

    return make
