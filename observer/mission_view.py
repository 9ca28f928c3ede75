"""The operator's mission in Rerun (issue 22, part 5): each command on the timeline, and the
leader's plan ahead of it. What is shown is made by common.mission.timeline; this sends it.

Entities:
    mission/commands   each command at its effective step (rr.TextLog): an accepted one INFO,
                       its text as the run's summary prints it (`speed 0.5 m/s`); a scripted
                       mission's refused one WARN, at the step it was for, with its reason
    map/plan           the leader's reference from the step over the next PLAN_AHEAD_S (to the
                       run's end): at step 0 and at each accepted command's step, where the
                       leader is going after it (each row stands until the next)

Nothing is logged until the run has a command: a run without one records what it always did.
What it sees: a replay's commands all at once (simulate --commands, a lockstep run's recording
from its logs, the observer of a run started with --commands), and live, the leader's
announcements as the observer takes them. Live the observer sees only accepted commands: the
leader answers a refusal to the operator alone, and announces nothing. An announcement whose
index says one was missed (the observer may subscribe to them, not ask for the mission state,
common.network.access) is still entered on the timeline, but the plans stop there: the mission
cannot be rebuilt without every command.

Its rows are few (a few a minute at most) and sent at once, not buffered with the fleet's.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np
import rerun as rr

from flotilla.common.mission import live
from flotilla.common.mission.commands import CommandError, Record
from flotilla.common.mission.plan import Mission
from flotilla.common.mission.replay import Refusal
from flotilla.common.mission.timeline import (
    Entry,
    accepted_entry,
    entries,
    initial,
    missions,
    plan_ahead,
)
from flotilla.common.scenario.scenario import Scenario
from flotilla.observer.rerun_log import FleetLogger, time_columns

COMMANDS_PATH = "mission/commands"
PLAN_PATH = "map/plan"
PLAN_RGB = (0, 170, 120)  # green, apart from every vessel's colour and the grey reference


class MissionView:
    """The mission entities of one recording's streams (the module docstring)."""

    def __init__(self, scenario: Scenario, recs: Sequence[rr.RecordingStream]) -> None:
        self.recs = list(recs)
        self.dt = scenario.dt
        self.end_s = scenario.duration
        self.last_step = scenario.steps
        # the mission the scenario holds (its --commands' records in it), which live ones extend
        self.mission: Mission | None = live.initial_mission(scenario)
        self.count = 0  # records taken: the index the next announcement must have
        self.started = False  # its static styles and the plan at step 0 are logged

    def replayed(self, records: tuple[Record, ...], refusals: tuple[Refusal, ...] = ()) -> None:
        """The commands the scenario was commanded with (its mission made of `records`), and a
        script's refused ones."""
        if not records and not refusals:
            return
        assert self.mission is not None
        first = initial(self.mission)
        plans = [(r.step, m) for r, m in zip(records, missions(first, records), strict=True)]
        self._start(first)
        self._send(entries(records, refusals, self.last_step), plans)
        self.count = len(records)

    def announced(self, index: int, record: Record) -> None:
        """An accepted command announced live, `index` its place in the mission's state."""
        if index < self.count:  # one already taken (its announcement again)
            return
        if self.mission is not None:
            self._start(self.mission)
        plans: list[tuple[int, Mission]] = []
        if index == self.count and self.mission is not None:
            try:
                self.mission = next(missions(self.mission, (record,), index))
                plans.append((record.step, self.mission))
            except CommandError as exc:  # not this run's mission: no plan can follow
                self._lost(f"the announced command {index} does not replay: {exc}")
        elif self.mission is not None:
            self._lost(f"missed announced commands {self.count} to {index - 1}")
        self._send([accepted_entry(record)], plans)
        self.count = index + 1

    def _lost(self, why: str) -> None:
        self.mission = None
        print(f"observer: {why}; the leader's plan is not drawn from here on", file=sys.stderr)

    def _start(self, first: Mission) -> None:
        """The styles, and the plan at step 0 (of the mission before any command), once."""
        if self.started:
            return
        self.started = True
        for rec in self.recs:
            rec.log(PLAN_PATH, rr.LineStrips2D.from_fields(
                colors=[PLAN_RGB], radii=0.05, labels=["plan"], show_labels=True,
                draw_order=28.0,  # under the hulls (30), over the reference and the trails
            ), static=True)
        self._send([], [(0, first)])

    def _send(self, shown: list[Entry], plans: list[tuple[int, Mission]]) -> None:
        strips = [plan_ahead(m, step * self.dt, self.end_s).astype(np.float32)
                  for step, m in plans]
        for rec in self.recs:
            if shown:
                rr.send_columns(
                    COMMANDS_PATH,
                    indexes=time_columns(np.array([e.step for e in shown]), self.dt),
                    columns=rr.TextLog.columns(
                        text=[e.text for e in shown],
                        level=[rr.TextLogLevel.WARN if e.refused else rr.TextLogLevel.INFO
                               for e in shown],
                    ),
                    recording=rec,
                )
            if plans:
                rr.send_columns(
                    PLAN_PATH,
                    indexes=time_columns(np.array([step for step, _ in plans]), self.dt),
                    columns=rr.LineStrips2D.columns(strips=strips).partition([1] * len(strips)),
                    recording=rec,
                )


def show_mission(logger: FleetLogger, records: tuple[Record, ...] = (),
                 refusals: tuple[Refusal, ...] = ()) -> MissionView:
    """The mission view of `logger`'s recording (each of its streams), the commands its
    scenario was commanded with logged."""
    view = MissionView(logger.scenario, [s.rec for s in logger.streams])
    view.replayed(records, refusals)
    return view
