"""The observer: the one process that subscribes to the whole fleet and talks to Rerun.

It records DIR/recording.rrd and, given a viewer's gRPC address, streams to it live. Vessels
never import rerun; the observer only listens to their `telemetry` keys (congestion control
DROP, no flow control), so a slow or absent viewer never slows a vessel down. It listens to
the leader's announcements of accepted commands too (mission/accepted), and shows each on the
timeline with the leader's new plan (observer.mission_view), refreshed as the fleet's telemetry
says time goes on. It asks the leader's mission/state (StateAsk) at its start, again every
ASK_EVERY_S until the leader has answered once, and whenever an announcement's index shows a
gap (as agents.mission_follow does): an observer that starts late, or misses an announcement,
still holds every accepted command. The reply arrives in a Zenoh thread, which only queues it
for the main loop.

Each telemetry payload is a batch of messages, of any size. Zenoh's callback only queues the
payload; every TAKE_EVERY_S the main loop reads what has arrived into columns
(observer.telemetry_columns) and a record (common.results.record) and hands it to the logger,
which sends chunks of seconds to the file and of a fraction of a second to a live viewer. What
it holds is bounded by those spans, however long the run.
"""

from __future__ import annotations

import gc
import json
import os
import queue
import resource
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from flotilla.agents import atomic_file, transport
from flotilla.agents.usage import peak_rss_mb
from flotilla.common.mission.commands import CommandError, Record
from flotilla.common.mission.replay import Refusal
from flotilla.common.mission.state import decode_state
from flotilla.common.mission.wire import decode_announcement
from flotilla.common.results.record import RunRecord
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire import keys
from flotilla.common.wire.messages import MessageError
from flotilla.observer.mission_view import MissionView, show_mission
from flotilla.observer.rerun_log import FleetLogger, close_recording, open_recording
from flotilla.observer.ros2_bridge import Ros2Bridge
from flotilla.observer.telemetry_columns import TelemetryColumns
from flotilla.observer.telemetry_record import TelemetryRecords

# as long as a live viewer's chunk of the map (rerun_log.LIVE_CHUNK_S), since taking more often
# sends a viewer nothing sooner, while each take costs a millisecond or two whatever it holds
TAKE_EVERY_S = 0.2
ASK_EVERY_S = 1.0  # between two asks for the mission state, until the leader answers one
RECORDING = "recording.rrd"


class Ingest:
    """Telemetry payloads in, the logger fed: everything of the observer but Zenoh."""

    def __init__(self, scenario: Scenario, logger: FleetLogger,
                 mission: MissionView | None = None) -> None:
        self.scenario = scenario
        self.logger = logger
        self.mission = mission
        self.bad_announcements = 0
        fm = scenario.formation
        links = [(e.follower, e.neighbour) for e in fm.edges]
        self.decoder = TelemetryColumns(links)
        self.records = TelemetryRecords(fm.vessels, links)
        self.last_step = np.full(len(self.records.vessels), -1, dtype=np.int64)

    @property
    def bad(self) -> int:
        """Payloads that broke the schema (MessageError), left out."""
        return self.decoder.bad

    def payload(self, data: bytes) -> None:
        """Take a payload; its messages are read with the others at the next log()."""
        self.decoder.add(data)

    def state(self, data: bytes) -> None:
        """Take the leader's mission state (the reply to StateAsk); one that breaks the
        schema is left out, counted with the bad announcements."""
        if self.mission is None:
            return
        try:
            records = decode_state(data.decode()).records
        except (CommandError, UnicodeDecodeError):
            self.bad_announcements += 1
            return
        self.mission.state(records)

    def announcement(self, data: bytes) -> None:
        """Show an accepted command the leader announced; one that breaks the schema is left
        out, counted."""
        if self.mission is None:
            return
        try:
            a = decode_announcement(data)
        except MessageError:
            self.bad_announcements += 1
            return
        self.mission.announced(a.index, a.record)

    def log(self) -> RunRecord:
        """Log what has arrived since the last call; return it. The mission's plan is drawn up
        to the latest step a vessel has sent (MissionView.advance)."""
        if not len(self.decoder):
            block = RunRecord.empty(self.records.vessels)
        else:
            block = self.records.record(self.decoder.take())
        if len(block):
            self.logger.log(block)
            latest = np.where(block.present, block.steps[:, None], -1).max(axis=0)
            np.maximum(self.last_step, latest, out=self.last_step)
        if self.mission is not None and (now := int(self.last_step.max())) >= 0:
            self.mission.advance(now)
        return block

    def complete(self) -> bool:
        """Every vessel's last step has been seen."""
        return bool((self.last_step >= self.scenario.steps).all())

    def summary(self, viewer: str | None) -> dict[str, object]:
        return {
            "logged": {str(v): n for v, n in sorted(self.logger.logged_by_vessel().items())},
            "bad_messages": self.bad,
            "other_vessels_messages": self.records.ignored,
            "bad_announcements": self.bad_announcements,
            "viewer": viewer,
        }


class StateAsk:
    """The leader's mission/state, asked on `session` from the main loop (one query at a time);
    each reply's payload is queued in `replies`, from Zenoh's thread, for the loop to take."""

    def __init__(self, session: zenoh.Session, fleet: str,
                 replies: queue.SimpleQueue[bytes]) -> None:
        self.session = session
        self.key = keys.mission_state_key(fleet)
        self.replies = replies
        self.answered = False  # the leader has answered once
        self.asked_at = -float("inf")
        self._asking = False

    def ask(self, now: float | None = None) -> None:
        """Ask, unless a query is already out."""
        if self._asking:
            return
        self._asking = True
        self.asked_at = time.monotonic() if now is None else now

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                self.answered = True
                self.replies.put(reply.ok.payload.to_bytes())

        def on_done() -> None:
            self._asking = False

        try:
            self.session.get(self.key, zenoh.handlers.Callback(on_reply, on_done))
        except zenoh.ZError:  # the session closed
            self._asking = False

    def tick(self, wanted: bool) -> None:
        """Between two takes: ask if `wanted` (a gap), or if the leader has not answered yet,
        ASK_EVERY_S after the last ask."""
        now = time.monotonic()
        if wanted or (not self.answered and now - self.asked_at >= ASK_EVERY_S):
            self.ask(now)


@dataclass(frozen=True)
class ObserverOptions:
    scenario: Scenario
    fleet: str
    out: Path
    zenoh: transport.ZenohOptions
    viewer_url: str | None = None
    exit_with_parent: int | None = None
    ros2: bool = False  # publish the ROS 2 view (observer/ros2_bridge.py)
    # the commands the scenario was commanded with (--commands), and a script's refused ones
    commands: tuple[Record, ...] = ()
    refusals: tuple[Refusal, ...] = ()


def observe(o: ObserverOptions) -> int:
    """Record the fleet until every vessel's last step has been seen, or SIGTERM / SIGINT."""
    o.out.mkdir(parents=True, exist_ok=True)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if o.exit_with_parent is not None:
        parent = o.exit_with_parent

        def watch() -> None:
            while not stop.wait(0.2):
                if os.getppid() != parent:
                    stop.set()

        threading.Thread(target=watch, daemon=True).start()

    # no footer: Rerun would hold its index of every chunk for as long as the run (rerun_log)
    logger = open_recording(o.scenario, o.out / RECORDING, o.viewer_url, footer=False)
    mission = show_mission(logger, o.commands, o.refusals, live=True)
    ingest = Ingest(o.scenario, logger, mission)
    inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    announced: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    states: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    bridge: Ros2Bridge | None = None
    try:
        with transport.session_scope(o.zenoh) as session:
            transport.subscribe(
                session, keys.telemetry_key(o.fleet, "*"), lambda _k, payload: inbox.put(payload)
            )
            # a few a minute, reliable: taken with the telemetry, in the main loop
            transport.subscribe(
                session, keys.accepted_key(o.fleet), lambda _k, payload: announced.put(payload)
            )
            # the commands accepted before it started (and, later, any it missed)
            asker = StateAsk(session, o.fleet, states)
            asker.ask()
            if o.ros2:
                bridge = Ros2Bridge(session, o.scenario, o.fleet)
                print(f"observer: ROS 2 view on {keys.ros2_prefix(o.fleet)}/<topic>",
                      file=sys.stderr, flush=True)
            token = transport.declare_token(session, keys.observer_key(o.fleet))
            # as in a vessel process (agents/process.py): what start-up made lives for the
            # whole run, and the collector's passes need not walk it every few takes
            gc.freeze()
            # woken every TAKE_EVERY_S, not by every payload: at 100 vessels a wake-up per
            # payload (thread switch, GIL hand-over) cost more than decoding it
            next_log = time.monotonic() + TAKE_EVERY_S
            while not stop.wait(max(0.0, next_log - time.monotonic())):
                next_log = time.monotonic() + TAKE_EVERY_S
                _drain(inbox, ingest.payload)
                _drain(announced, ingest.announcement)
                _drain(states, ingest.state)
                asker.tick(mission.wants_state)
                block = ingest.log()
                if bridge is not None and len(block):
                    bridge.publish(block)
                if ingest.complete():
                    break
            token.undeclare()
            # stopped: what has already arrived is still recorded
            _drain(inbox, ingest.payload)
            _drain(announced, ingest.announcement)
            _drain(states, ingest.state)
    finally:
        ingest.log()
        viewer_took_all = close_recording(logger)
        usage = resource.getrusage(resource.RUSAGE_SELF)
        doc = {
            **ingest.summary(o.viewer_url),
            **({"ros2_published": bridge.published} if bridge is not None else {}),
            "cpu_s": round(usage.ru_utime + usage.ru_stime, 3),
            "max_rss_mb": round(peak_rss_mb(), 1),
        }
        atomic_file.write_text(o.out / "observer.json", json.dumps(doc, indent=2) + "\n")
    print(
        f"observer: recorded {sum(logger.logged_by_vessel().values())} messages to "
        f"{o.out / RECORDING}",
        file=sys.stderr,
    )
    if not viewer_took_all:
        # the recording and observer.json are written; Rerun would hold the exit until the
        # viewer reads (rerun-io/rerun#12620)
        print("observer: the viewer is not reading; leaving without it", file=sys.stderr)
        sys.stderr.flush()
        os._exit(0)
    return 0


def _drain(inbox: queue.SimpleQueue[bytes], take: Callable[[bytes], None]) -> None:
    """Hand every payload queued to `take`."""
    while True:
        try:
            payload = inbox.get_nowait()
        except queue.Empty:
            return
        take(payload)
