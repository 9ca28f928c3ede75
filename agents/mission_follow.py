"""A follower's share of a live mission (issue 22): the leader's accepted commands, taken up
between two steps, so that the whole fleet runs one formation.

What it sees: the announcements on flotilla/<fleet>/mission/accepted (the leader's reliable
puts, kept in a ring polled once a step), and the leader's mission/state queryable, asked at
the start (a follower restarted after a formation change comes back in the new formation),
again every ASK_EVERY steps until the leader has answered once, and whenever an
announcement's index says one was missed. The first ask may find no leader to answer it: at a
fleet's start it always does (the leader declares its queryable only after its first plan,
which imports scipy), and a restarted follower's may go out before its link to the leader
carries the queryable; asked once only, that follower would run the old formation to the end.
The reply arrives in a Zenoh thread, which only leaves it for the step loop: nothing waits for
it.

What it changes, at a step boundary, in its Follower: the formation schedule
(Follower.reschedule: the scenario's changes and the accepted formation changes, replayed as
the leader accepted them, common.mission.live.running) and the plausibility bounds of its
view. The leader's re-planned path is not replayed here: evaluating a plan imports scipy and
builds its polynomials, which the first time stalls a realtime follower's step loop for many
steps, and a follower never needs the path itself, only bounds on it. So once a path command
is accepted, the position box grows by what any accepted plan could reach: the fleet's top
feasible speed (live.top_speed, from the surge limit apply() enforces) over the whole run
(live.widened), beside the scenario's own REACH_MARGIN_M; the speed bound is at least
POSE_MARGIN times that speed. Arithmetic on the bounds, no import, and generous, as every
plausibility bound is (common.scenario.message_bounds); formation changes alone keep the
bounds exact. docs/operations.md ("How it runs", "Cost") has the figures.

An accepted abort: the run ends at its step (the loop's last step), as the leader's does.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable

import zenoh

from flotilla.agents import transport
from flotilla.common.control.follower import Follower
from flotilla.common.mission import live
from flotilla.common.mission.commands import CommandError, Formation, Record
from flotilla.common.mission.plan import Mission
from flotilla.common.mission.replay import abort_step
from flotilla.common.mission.state import MissionState, decode_state
from flotilla.common.mission.wire import decode_announcement
from flotilla.common.scenario.message_bounds import bounds_of
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire import keys
from flotilla.common.wire.messages import MessageError

ANNOUNCEMENTS = 64  # ring of announcements between two steps: a few a minute arrive
ASK_EVERY = 10  # steps between two asks for the mission state until the leader answers one


class MissionFollow:
    """Follower `follower`'s live mission on `session` (the module docstring). `known`: the
    records the scenario was commanded with (--commands), the first of the leader's."""

    def __init__(self, session: zenoh.Session, fleet: str, scenario: Scenario,
                 follower: Follower, known: tuple[Record, ...] = ()) -> None:
        self.session = session
        self.scenario = scenario
        self.follower = follower
        self.known = len(known)
        self.base: Mission = live.initial_mission(scenario)
        self.records: tuple[Record, ...] = ()  # the live ones, after the known
        self.bad = 0
        self._state_key = keys.mission_state_key(fleet)
        self._sub = transport.subscribe_latest(session, keys.accepted_key(fleet), ANNOUNCEMENTS)
        self._answer: MissionState | None = None
        self._asking = False
        self._answered = False  # whether the leader has answered a state query yet
        self._ask()

    def _ask(self) -> None:
        """Ask the leader for the mission state; its reply is kept for the next step."""
        if self._asking:
            return
        self._asking = True

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is None:
                return
            try:
                self._answer = decode_state(reply.ok.payload.to_bytes().decode())
                self._answered = True
            except (CommandError, UnicodeDecodeError) as exc:
                self._dropped("mission state", exc)

        def on_done() -> None:
            self._asking = False

        with contextlib.suppress(zenoh.ZError):
            self.session.get(self._state_key, zenoh.handlers.Callback(on_reply, on_done))

    def _dropped(self, kind: str, exc: Exception) -> None:
        self.bad += 1
        if self.bad <= 3:
            print(f"vessel {self.follower.vessel}: dropped a bad {kind}: {exc}", file=sys.stderr)

    def between(self, step: int) -> int | None:
        if not self._answered and step % ASK_EVERY == 0:
            self._ask()
        have = self.known + len(self.records)
        new: list[Record] = []
        for payload in transport.take_payloads(self._sub):
            try:
                a = decode_announcement(payload)
            except MessageError as exc:
                self._dropped("announcement", exc)
                continue
            if a.index == have + len(new):
                new.append(a.record)
            elif a.index > have + len(new):  # one was missed: the state has them all
                self._ask()
        answer, self._answer = self._answer, None
        if answer is not None and len(answer.records) > have + len(new):
            new = list(answer.records[have:])
        if new:
            self._take(tuple(new))
        return abort_step(self.records)

    def _take(self, new: tuple[Record, ...]) -> None:
        records = (*self.records, *new)
        changes = tuple(r for r in records if isinstance(r.command, Formation))
        try:  # the formation changes alone: a follower has no use for the leader's plans
            mission = live.extend(self.base, changes, self.known)
        except CommandError as exc:  # not this run's mission: keep the one it has
            self._dropped("mission", exc)
            return
        self.records = records
        running = live.running(self.scenario, mission, ())
        self.follower.reschedule(None if running.schedule.static else running.schedule)
        if any(not isinstance(r.command, Formation) for r in records):
            self.follower.view.bounds = live.widened(bounds_of(running), mission.fleet,
                                                     self.scenario.duration)
        else:
            self.follower.view.bounds = bounds_of(running)

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()


def hosted(fleet: str, scenario: Scenario, follower: Follower, known: tuple[Record, ...]
           ) -> Callable[[zenoh.Session], MissionFollow]:
    """The hook factory agents.process.run_process calls with the follower's session."""

    def make(session: zenoh.Session) -> MissionFollow:
        return MissionFollow(session, fleet, scenario, follower, known)

    return make
