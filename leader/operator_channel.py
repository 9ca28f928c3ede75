"""The leader's side of the operator channel (issue 22): the command and mission-state
queryables, the accepted commands' announcements, and commands.jsonl (the run's record).

What it sees: queries on flotilla/<fleet>/mission/command (only the operator's reach it: access
control, common.network.access) and on flotilla/<fleet>/mission/state (the followers'). What
it does with a command is not its business: ``decide(command)`` says, returning the Record of
an accepted command (its effective step and time) or plan.Refused; the leader's loop supplies
it (plan.apply on its mission, at the step it is at).

Threads. Zenoh calls ``_on_command`` in one of its own threads, which only queues the query
with its arrival time and returns: it never blocks a Zenoh thread, and decides nothing. The
leader's step loop calls :meth:`serve` between two steps (it costs one queue look when nothing
waits): each queued query, in arrival order, is decoded, decided, and, if accepted, recorded,
announced and answered, all in the loop's own thread, so a command takes effect at a step
boundary the loop chose, and the same commands at the same steps make the same mission
(deterministic). A query that waited more than ANSWER_WITHIN_S (the loop was stalled) is
refused without being decided: the operator, whose own timeout is longer, hears that nothing
changed, and never a command that took effect after it gave up. A retried request (same
operator and request id) gets the first answer again and is not decided twice.

An accepted command is written to commands.jsonl first (appended, flushed: a process that dies
after the answer loses nothing of it; fsync is left out, a power cut is not a process's death
and the step loop must not wait for a disk), then put for the followers, then answered.

The state queryable is answered in Zenoh's callback itself (a query's reply is the one Zenoh
call meant for it; it waits for nothing): the accepted records so far, an immutable snapshot,
whatever the step loop is doing (in lockstep the leader may be waiting for the very follower
that asks).
"""

from __future__ import annotations

import contextlib
import queue
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import IO

import zenoh

from flotilla.common.mission.commands import Command, Record, format_record, parse_records
from flotilla.common.mission.plan import Refused
from flotilla.common.mission.state import MissionState, encode_state
from flotilla.common.mission.wire import (
    Announcement,
    Answer,
    accepted,
    decode_request,
    encode_announcement,
    encode_answer,
    refused,
)
from flotilla.common.wire import keys
from flotilla.common.wire.messages import MessageError

COMMANDS_JSONL = "commands.jsonl"
ANSWER_WITHIN_S = 2.0  # the operator waits longer (launch.operator.TIMEOUT_S)
QUEUE = 64  # commands waiting for the step loop; more are refused at once
REMEMBERED = 256  # answers kept for retried requests

Decide = Callable[[Command], Record | Refused]


def recorded_state(run_dir: Path) -> MissionState:
    """The accepted commands commands.jsonl holds (none if there is no file): where a leader
    that restarts takes up its mission."""
    path = run_dir / COMMANDS_JSONL
    if not path.is_file():
        return MissionState()
    return MissionState(parse_records(path.read_text(encoding="utf-8")))


class OperatorChannel:
    """Serve the operator's commands on ``session`` for ``fleet``; records go to
    ``run_dir/commands.jsonl``, appended after the records of ``state`` (the mission so far)."""

    def __init__(self, session: zenoh.Session, fleet: str, decide: Decide, run_dir: Path,
                 state: MissionState | None = None) -> None:
        self.fleet = fleet
        self.decide = decide
        self.state = state or MissionState()
        self.refused_late = 0
        self._queue: queue.Queue[tuple[float, zenoh.Query]] = queue.Queue(QUEUE)
        self._answered: OrderedDict[tuple[str, int], Answer] = OrderedDict()
        self._record: IO[str] = open(run_dir / COMMANDS_JSONL, "a", encoding="utf-8")  # noqa: SIM115
        self._command_key = keys.command_key(fleet)
        self._state_key = keys.mission_state_key(fleet)
        # reliable and blocking: a follower that misses an accepted command would run another
        # formation; these are a few a minute, never enough to hold anything back
        self._accepted = session.declare_publisher(
            keys.accepted_key(fleet),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_LOW,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._queryables = [
            session.declare_queryable(self._command_key, self._on_command, complete=True),
            session.declare_queryable(self._state_key, self._on_state, complete=True),
        ]

    # -- Zenoh's threads ---------------------------------------------------------------------

    def _on_command(self, query: zenoh.Query) -> None:
        try:
            self._queue.put_nowait((time.monotonic(), query))
        except queue.Full:
            self._reply(query, refused(0, f"{QUEUE} commands are already waiting for the "
                                          "leader: nothing changed; send it again later"))

    def _on_state(self, query: zenoh.Query) -> None:
        with contextlib.suppress(zenoh.ZError):  # the session closed
            query.reply(self._state_key, encode_state(self.state).encode())
        query.drop()

    # -- the step loop's thread --------------------------------------------------------------

    def serve(self) -> int:
        """Decide every command waiting, in arrival order; how many there were."""
        n = 0
        while True:
            try:
                arrived, query = self._queue.get_nowait()
            except queue.Empty:
                return n
            n += 1
            self._reply(query, self._answer(query, time.monotonic() - arrived))

    def _answer(self, query: zenoh.Query, waited: float) -> Answer:
        payload = query.payload
        try:
            request = decode_request(b"" if payload is None else payload.to_bytes())
        except MessageError as exc:
            return refused(0, f"bad request: {exc}")
        key = (request.operator, request.request_id)
        if key in self._answered:
            return self._answered[key]
        if waited > ANSWER_WITHIN_S:
            self.refused_late += 1
            return refused(request.request_id, f"the leader took {waited:.1f} s to come to "
                           "it (its step loop was held up): nothing changed; send it again")
        out = self.decide(request.command)
        if isinstance(out, Refused):
            answer = refused(request.request_id, out.reason)
        else:
            self._accept(out)
            answer = accepted(request.request_id, out)
        self._answered[key] = answer
        if len(self._answered) > REMEMBERED:
            self._answered.popitem(last=False)
        return answer

    def _accept(self, record: Record) -> None:
        index = len(self.state.records)
        self.state = self.state.with_record(record)
        self._record.write(format_record(record) + "\n")
        self._record.flush()
        self._accepted.put(encode_announcement(Announcement(index, record)))

    def _reply(self, query: zenoh.Query, answer: Answer) -> None:
        with contextlib.suppress(zenoh.ZError):  # the session closed, or the querier left
            query.reply(self._command_key, encode_answer(answer))
        query.drop()

    def close(self) -> None:
        """Stop serving: the queryables go, the commands still waiting are refused."""
        for q in self._queryables:
            with contextlib.suppress(zenoh.ZError):
                q.undeclare()
        while True:
            try:
                _, query = self._queue.get_nowait()
            except queue.Empty:
                break
            self._reply(query, refused(0, "the leader is stopping: nothing changed"))
        self._record.close()
