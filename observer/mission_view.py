"""The operator's mission in Rerun (issue 22, part 5): each command on the timeline, and the
leader's plan ahead of it. What is shown is made by common.mission.timeline; this sends it.

Entities:
    mission/commands   each command at its effective step (rr.TextLog): an accepted one INFO,
                       its text as the run's summary prints it (`speed 0.5 m/s`); a scripted
                       mission's refused one WARN, at the step it was for, with its reason
    map/plan           the leader's reference from the step over the next PLAN_AHEAD_S (to the
                       run's end): at step 0, at each accepted command's step, where the
                       leader is going after it, and every PLAN_REFRESH_S between them, from
                       the mission known there (each row stands until the next;
                       common.mission.timeline.plans)

Nothing is logged until the run has a command: a run without one records what it always did.
What it sees: a replay's commands all at once (simulate --commands, a lockstep run's recording
from its logs), whose plans are all drawn at once to the run's end; and live (the observer,
`live`), the commands the run was started with, the leader's announcements as the observer
takes them and its mission state (observer.process asks for it at the start and when an
announcement's index shows a gap: state()), and the time, the latest step of the fleet's
telemetry (advance()), up to which the refreshes are drawn as it goes on: the same rows as a
replay's, from the observer's first step on. Live the observer sees only accepted commands: the
leader answers a refusal to the operator alone, and announces nothing. An announcement beyond
a gap is entered on the timeline at once, its plan when the state has filled the gap; a
command the state brings after the refreshes it changes were drawn has them drawn again (the
later row at a step is the one a viewer shows). Only a command that does not replay on the
mission (not this run's) stops the plans.

Its rows are few (a few a minute at most, and the refreshes: 12 a minute) and sent at once,
not buffered with the fleet's.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np
import rerun as rr

from flotilla.common.mission.commands import CommandError, Record
from flotilla.common.mission.live import initial_mission
from flotilla.common.mission.plan import Mission
from flotilla.common.mission.replay import Refusal
from flotilla.common.mission.timeline import (
    Entry,
    Row,
    accepted_entry,
    entries,
    initial,
    missions,
    plan_ahead,
    plans,
    refresh_every,
    refreshes,
)
from flotilla.common.scenario.scenario import Scenario
from flotilla.observer.rerun_log import FleetLogger, time_columns

COMMANDS_PATH = "mission/commands"
PLAN_PATH = "map/plan"
PLAN_RGB = (0, 170, 120)  # green, apart from every vessel's colour and the grey reference
# refreshes drawn at most by one advance() (a take of the observer's, every 0.2 s): a few ms of
# plan_ahead, so that one that catches up (the first command an hour into a run: 720 of them)
# spreads them over its takes, 40 a second, rather than stalling one
CATCH_UP = 8


class MissionView:
    """The mission entities of one recording's streams (the module docstring). `live`: the
    observer's, whose plan is refreshed as time goes on (advance); else every refresh to the
    run's end is drawn with the replayed commands."""

    def __init__(self, scenario: Scenario, recs: Sequence[rr.RecordingStream],
                 live: bool = False) -> None:
        self.recs = list(recs)
        self.dt = scenario.dt
        self.end_s = scenario.duration
        self.last_step = scenario.steps
        self.live = live
        self.every = refresh_every(scenario.dt)
        # the mission the scenario holds (its --commands' records in it), which live ones extend
        self.mission: Mission | None = initial_mission(scenario)
        self.known: list[Row] = [(0, initial(self.mission))]  # each mission and its step
        self.count = 0  # records taken: the index the next announcement must have
        self.pending: dict[int, Record] = {}  # entered, beyond a gap: waiting for the state
        self.started = False  # its static styles and the plan at step 0 are logged
        self.since: int | None = None  # live: the first refresh step the observer draws
        self.drawn = -1  # live: the refreshes are drawn up to this step
        self.now = -1  # live: the latest step of the fleet's telemetry

    @property
    def wants_state(self) -> bool:
        """Whether the leader's mission state is needed: an announcement's index showed a gap."""
        return bool(self.pending) and self.mission is not None

    def replayed(self, records: tuple[Record, ...], refusals: tuple[Refusal, ...] = ()) -> None:
        """The commands the scenario was commanded with (its mission made of `records`), and a
        script's refused ones."""
        if not records and not refusals:
            return
        first = self.known[0][1]
        self.known = [(0, first), *zip((r.step for r in records), missions(first, records),
                                       strict=True)]
        self._start()
        rows = self.known[1:] if self.live else plans(first, records, self.last_step,
                                                      self.every)[1:]
        self._send(entries(records, refusals, self.last_step), rows)
        self.count = len(records)

    def announced(self, index: int, record: Record) -> None:
        """An accepted command announced live, `index` its place in the mission's state."""
        if index < self.count or index in self.pending:  # one already taken (again)
            return
        if self.mission is None:  # lost: entered alone
            self._send([accepted_entry(record)], [])
            self.count = index + 1
            return
        self.pending[index] = record
        self._send([accepted_entry(record)], [])
        self._take()
        if self.pending and self.mission is not None and len(self.pending) == 1:
            print(f"observer: missed announced commands {self.count} to {index - 1}; asking "
                  "the leader for the mission state", file=sys.stderr)

    def state(self, records: tuple[Record, ...]) -> None:
        """The leader's mission state (every accepted command, the scenario's --commands
        first): those not taken yet are entered, and the plans drawn from them."""
        if self.mission is None:
            return
        fresh = {i: r for i, r in enumerate(records) if i >= self.count and i not in self.pending}
        self._send([accepted_entry(r) for r in fresh.values()], [])
        self.pending |= fresh
        self._take()

    def advance(self, step: int) -> None:
        """Live: the fleet is at `step` (the latest a vessel's telemetry holds); the plan's
        refreshes up to it are drawn, CATCH_UP at most a call (the rest at the next ones). The
        first is the last at or before the step the observer first saw: it does not draw the
        plans of a run's past, the commands' own excepted."""
        if not self.live:
            return
        if self.since is None:
            self.since = step // self.every * self.every
            self.drawn = self.since - 1
        self.now = max(self.now, min(step, self.last_step))
        if not self.started or self.mission is None:
            return  # nothing is drawn before a command: from `since` once one comes
        hi = min(self.now, self.drawn + CATCH_UP * self.every)
        if hi > self.drawn:
            self._send([], refreshes(self.known, self.drawn + 1, hi, self.every))
            self.drawn = hi

    def _take(self) -> None:
        """The pending records that follow on the last taken, in order: the missions after
        them, and their plans (and, live, the refreshes already drawn that they change)."""
        new: list[Record] = []
        while self.count in self.pending:
            new.append(self.pending.pop(self.count))
            self.count += 1
        if not new or self.mission is None:
            return
        self._start()
        try:
            after = list(missions(self.mission, tuple(new), self.count - len(new)))
        except CommandError as exc:  # not this run's mission: no plan can follow
            self._lost(f"an accepted command does not replay: {exc}")
            return
        rows = list(zip((r.step for r in new), after, strict=True))
        self.known += rows
        self.mission = after[-1]
        self._send([], rows)
        if self.since is not None and new[0].step <= self.drawn:
            # refreshes drawn before the command was known (its announcement or the state came
            # late): advance() draws them again at the same steps, and a viewer shows the later
            self.drawn = max(new[0].step, self.since) - 1
            self.advance(self.now)

    def _lost(self, why: str) -> None:
        self.mission = None
        self.pending.clear()
        print(f"observer: {why}; the leader's plan is not drawn from here on", file=sys.stderr)

    def _start(self) -> None:
        """The styles, and the plan at step 0 (of the mission before any command), once."""
        if self.started:
            return
        self.started = True
        for rec in self.recs:
            rec.log(PLAN_PATH, rr.LineStrips2D.from_fields(
                colors=[PLAN_RGB], radii=0.05, labels=["plan"], show_labels=True,
                draw_order=28.0,  # under the hulls (30), over the reference and the trails
            ), static=True)
        self._send([], self.known[:1])

    def _send(self, shown: list[Entry], plans: list[Row]) -> None:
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
                 refusals: tuple[Refusal, ...] = (), live: bool = False) -> MissionView:
    """The mission view of `logger`'s recording (each of its streams), the commands its
    scenario was commanded with logged; `live`: the observer's (MissionView)."""
    view = MissionView(logger.scenario, [s.rec for s in logger.streams], live)
    view.replayed(records, refusals)
    return view
