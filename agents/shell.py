"""The shell every vessel process runs, leader or follower: Zenoh, the clock, the log.

The step itself is pure (`common.control.follower`, behind a `Stepper`); the shell moves
messages between Zenoh and the stepper, keeps time and records. What both clocks share is here;
each clock's loop is a module of its own (`agents.lockstep`, `agents.realtime`).
"""

from __future__ import annotations

import math
import os
import resource
import signal
import sys
import threading
import time
from collections.abc import Callable, Set
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import zenoh

from flotilla.agents import transport
from flotilla.agents.presence import presence_channel
from flotilla.agents.usage import peak_rss_mb, thread_cpu
from flotilla.agents.vessel_log import FLUSH_EVERY, VesselLog, write_stats
from flotilla.common.link.plausibility import start_problem
from flotilla.common.results.stats import Histogram
from flotilla.common.results.steps import StepSet
from flotilla.common.wire import keys
from flotilla.common.wire.messages import (
    MessageError,
    Progress,
    StateMessage,
    decode_float,
    encode,
    encode_progress,
)

Clock = Literal["lockstep", "realtime"]

# realtime: between two progress reports. Each one costs its link a datagram and the ACK it
# asks for: on a 64 kbit/s radio, four a second to the launcher from every vessel were a tenth
# of the coordinator's link
PROGRESS_EVERY_S = 1.0
READY_REPEAT_S = 0.25  # between two "ready" reports before the start
STALL_REPORT_S = 5.0  # report a wait this long on stderr (and again every as long)
STOP_GRACE_S = 3.0  # after a stop request, how long before the process exits regardless
PEERS_EVERY = 10  # progress reports between looks at the linked Zenoh peers
START_WAIT_S = 120.0  # how long a vessel started by hand waits for the start
REALTIME_FLUSH_EVERY = 10  # realtime: steps between writes of the vessel's own log


class Stepper(Protocol):
    """One vessel's pure step, as the runtime drives it (common.control.follower.Follower, or
    the leader).

    Times `now` are the vessel's own simulated time in seconds since the run's start: the time
    of the step being computed.
    """

    @property
    def vessel(self) -> int: ...

    @property
    def in_neighbours(self) -> tuple[int, ...]: ...

    def receive(self, msg: StateMessage, now: float, gap_s: float = 0.0) -> str | None:
        """An in-neighbour's message reached the vessel at `now` (its sender waits `gap_s`
        longer than a step between two); why it was rejected, or None."""
        ...

    def step(self, step: int, now: float, wall: float = 0.0,
             alive: Set[int] | None = None) -> StateMessage:
        """The vessel's message of `step` (alive: in-neighbours whose token is up)."""
        ...

    def advance(self, msg: StateMessage) -> None:
        """Integrate over the step whose message is `msg`."""
        ...

    def resume(self, last: StateMessage, step: int) -> list[StateMessage]:
        """Pick up at `step` after being down since `last`; the messages of the steps between."""
        ...

    def hold_over(self, last: StateMessage, step: int) -> list[StateMessage]:
        """Steps last.step + 1 .. step - 1, which the process was too late to compute: the plant
        moved on with last's command held. Their messages."""
        ...


class StepHook(Protocol):
    """What a vessel process does between two steps besides stepping, on its own Zenoh session:
    the leader's operator channel (leader.mission_control), a follower's share of the mission
    (agents.mission_follow). Called in the step loop's thread, so whatever it changes in the
    stepper changes at a step boundary."""

    def between(self, step: int) -> int | None:
        """After step `step`, before the next: the run's last step where it is to end sooner
        than the scenario's (an accepted abort), else None."""
        ...

    def close(self) -> None: ...


HookFactory = Callable[[zenoh.Session], StepHook]


@dataclass(frozen=True)
class ProcessOptions:
    vessel: int
    fleet: str
    clock: Clock
    steps: int
    dt: float
    out_neighbours: tuple[int, ...]
    zenoh: transport.ZenohOptions
    out: Path
    start_at: float | None = None  # realtime: wall-clock start; None waits for the launcher's
    exit_with_parent: int | None = None  # the launcher's pid: exit if it goes away
    resume: bool = False  # realtime: carry on from this vessel's own log (after a crash)
    phase: float = 0.0  # realtime: offset of this vessel's steps within each period dt, s
    down_after_s: float = 0.5  # realtime: stopped (SIGSTOP) longer than this is down, not late
    await_start: bool = False  # lockstep: wait for the launcher's start (every vessel is up)
    # the vessels sense each other (agents.presence): every this many steps, 0 never (the
    # scenario's safety filter is off); and the fleet's vessels, in the formation's order
    sensing_period: int = 0
    vessels: tuple[int, ...] = ()
    # realtime: the send rate's bounds (common.link.send_rate): the receivers' lost threshold,
    # and the link budget
    lost_after_s: float = 0.5
    max_kbit_s: float | None = None


class Stopped(Exception):
    """A stop was requested (signal, or the launching process went away)."""


@dataclass
class Stop:
    """Stop requests from signals and from the parent watchdog, checked by the main loop; and
    when the process was last continued after a SIGSTOP."""

    event: threading.Event = field(default_factory=threading.Event)
    reason: str = ""
    continued_at: float | None = None

    def request(self, reason: str) -> None:
        if not self.event.is_set():
            self.reason = reason
            self.event.set()
            # A main loop blocked inside Zenoh (a BLOCK put to a dead link) cannot notice the
            # request: make sure the process still ends.
            t = threading.Timer(STOP_GRACE_S, _hard_exit, args=(reason,))
            t.daemon = True
            t.start()

    def check(self) -> None:
        if self.event.is_set():
            raise Stopped(self.reason)


def _hard_exit(reason: str) -> None:
    print(f"flotilla: {reason}; not stopped after {STOP_GRACE_S} s, exiting", file=sys.stderr)
    os._exit(3)


def install_stop_handlers(stop: Stop, parent: int | None) -> None:
    """Signals stop the main loop where it is: the handler raises Stopped in the main thread, so
    a wait in progress ends at once (a flag alone was seen to be missed under load). SIGCONT is
    noted: it tells a process that was stopped from one that was merely slow."""

    def on_signal(sig: int, _frame: object) -> None:
        reason = stop.reason if stop.event.is_set() else f"received {signal.Signals(sig).name}"
        stop.request(reason)
        raise Stopped(reason)

    def on_continue(_sig: int, _frame: object) -> None:
        stop.continued_at = time.time()

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, on_signal)
    signal.signal(signal.SIGCONT, on_continue)
    if parent is not None:

        def watch() -> None:
            while not stop.event.wait(0.2):
                if os.getppid() != parent:
                    stop.request(f"launcher (pid {parent}) went away")
                    os.kill(os.getpid(), signal.SIGTERM)  # into the main thread's handler
                    return

        threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


class Shell:
    """What a vessel process does whatever its clock: publish, record, report, count."""

    def __init__(
        self, opts: ProcessOptions, stepper: Stepper, session: zenoh.Session, stop: Stop
    ) -> None:
        self.o = opts
        self.s = stepper
        self.session = session
        self.stop = stop
        self.log = VesselLog(
            opts.out, opts.vessel, REALTIME_FLUSH_EVERY if opts.clock == "realtime" else FLUSH_EVERY
        )
        lock = opts.clock == "lockstep"
        self.state_pub = transport.declare_state_publisher(
            session, keys.state_key(opts.fleet, opts.vessel), block=lock
        )
        self.telemetry_pub = transport.declare_state_publisher(
            session, keys.telemetry_key(opts.fleet, opts.vessel)
        )
        self.progress_pub = session.declare_publisher(keys.progress_key(opts.fleet, opts.vessel))
        self.presence = presence_channel(
            session, opts.fleet, opts.dt, opts.sensing_period, opts.vessels, stepper
        )
        self.subs: list[Any] = []
        self.bad = 0
        # per in-neighbour, the payloads dropped before the view saw them, by reason
        # (malformed, wrong_vessel, rate); the view counts its own (common.link.plausibility)
        self.rejected: dict[int, dict[str, int]] = {j: {} for j in stepper.in_neighbours}
        self.fault_said = False
        self.received_from: dict[int, int] = {}
        # realtime, each in-neighbour's steps that arrived and their bytes; the steps this
        # vessel sent, their bytes, and its send rate (t, Hz) at every change (agents.realtime)
        self.heard = {j: StepSet() for j in stepper.in_neighbours}
        self.heard_bytes: dict[int, int] = {}
        self.sent = StepSet()
        self.sent_bytes = 0
        self.rates: list[tuple[float, float]] = []
        self.ages = {j: Histogram() for j in stepper.in_neighbours}
        self.deadline_misses = 0
        self.late_steps = 0
        self.down_steps = 0
        self.worst_overrun = 0.0
        self.first_step_wall: float | None = None
        self.first_step_cpu = 0.0  # CPU time used by then: start-up, not stepping
        self.start_wall: float | None = opts.start_at
        self.peers: set[str] = set()  # every Zenoh peer linked at some progress report
        self.events: list[dict[str, object]] = []  # neighbour status changes, for the record
        self.reports = 0
        # realtime: what the vessel knows of the coordinator's clock (agents.clock_sync)
        self.clock_stats: Callable[[], dict[str, Any]] | None = None
        waits = opts.start_at is None if opts.clock == "realtime" else opts.await_start
        self.start_sub = (
            transport.subscribe_latest(session, keys.start_key(opts.fleet), 1) if waits else None
        )
        self.token = transport.declare_token(session, keys.alive_key(opts.fleet, opts.vessel))
        self.hook: StepHook | None = None
        self.last_step = opts.steps  # sooner where an abort ends the run (StepHook)

    def between(self, step: int) -> None:
        """The hook's turn after step `step` (agents.realtime, agents.lockstep)."""
        if self.hook is not None:
            end = self.hook.between(step)
            if end is not None:
                self.last_step = min(self.last_step, max(end, step))

    def wait_start(self, ready: Callable[[], bool] | None = None) -> float:
        """The run's start on the wall clock: --start-at, or the launcher's start message, which
        it sends once every vessel is up (realtime: the time to start at; lockstep: go).
        ``ready``: once it says so, the vessel reports progress -1 ("ready"), again every
        READY_REPEAT_S, which the launcher waits for in realtime (launch.fleet.watch).

        A vessel its launcher started waits as long as the launcher lives: the launcher knows
        how long a fleet of its size may take to come up (launch.fleet.watch), and its going
        away ends the vessel (--exit-with-parent). One started by hand waits START_WAIT_S."""
        deadline = time.monotonic() + START_WAIT_S
        said = -math.inf
        while self.start_wall is None:
            now = time.monotonic()
            if ready is not None and now - said > READY_REPEAT_S and ready():
                self.report(-1)
                said = now
            if self.start_sub is None:
                return time.time()  # lockstep, started by hand: no one to wait for
            if self.o.exit_with_parent is None and now > deadline:
                raise Stopped(f"no start time received in {START_WAIT_S:.0f} s")
            for payload in transport.take_payloads(self.start_sub):
                try:
                    start = decode_float(payload)
                    problem = start_problem(start, time.time())
                    if problem is not None:
                        raise MessageError(problem)
                    self.start_wall = start
                except MessageError as exc:
                    self.dropped("start", exc)
            self.stop.check()
            time.sleep(0.005)
        return self.start_wall

    def dropped(self, kind: str, exc: MessageError, link: int | None = None,
                reason: str = "malformed") -> None:
        self.bad += 1
        if link is not None:
            self.reject(link, reason)
        if self.bad <= 3:
            print(f"vessel {self.o.vessel}: dropped a bad {kind} message: {exc}", file=sys.stderr)

    def reject(self, link: int, reason: str, n: int = 1) -> None:
        counts = self.rejected.setdefault(link, {})
        counts[reason] = counts.get(reason, 0) + n

    def receive(self, link: int, m: StateMessage, now: float, gap_s: float = 0.0) -> str | None:
        """Hand an in-neighbour's message to the stepper; a message the view rejects as
        implausible is a bad message too (the view counts it on its link, by reason). Why it
        was rejected, or None."""
        reason = self.s.receive(m, now, gap_s)
        if reason is not None:
            self.bad += 1
            if self.bad <= 3:
                print(f"vessel {self.o.vessel}: dropped an implausible state message of vessel "
                      f"{link} ({reason}): step {m.step}, pose {m.pose}", file=sys.stderr)
        return reason

    def record(self, msg: StateMessage) -> bytes:
        """Encode a step's message and append it to the vessel's own log."""
        if self.first_step_wall is None:
            self.first_step_wall = time.time()
            self.first_step_cpu = time.process_time()
        fault = getattr(self.s, "fault", None)
        if fault is not None and not self.fault_said:
            self.fault_said = True
            print(f"vessel {self.o.vessel}: stopped: {fault}", file=sys.stderr)
            self.events.append({"fault": fault, "t": round(msg.t, 4)})
        data = encode(msg)
        self.log.append(data)
        return data

    def report(self, step: int) -> None:
        self.progress_pub.put(encode_progress(Progress(step, self.deadline_misses)))
        self.reports += 1
        if self.reports % PEERS_EVERY == 1:
            self.peers.update(str(z) for z in self.session.info.peers_zid())

    def stats(self) -> dict[str, Any]:
        usage = resource.getrusage(resource.RUSAGE_SELF)
        view = getattr(self.s, "view", None)
        presence_bad = 0 if self.presence is None else self.presence.bad
        links = self._links(view)
        return {
            "vessel": self.o.vessel,
            "clock": self.o.clock,
            "phase_s": self.o.phase,
            "bad_messages": self.bad + presence_bad,
            "first_step_wall": self.first_step_wall,
            "start_wall": self.start_wall,
            "deadline_misses": self.deadline_misses,
            "late_steps": self.late_steps,
            "down_steps": self.down_steps,
            "worst_overrun_ms": round(self.worst_overrun * 1000.0, 3),
            "neighbour_events": self.events,
            "fault": getattr(self.s, "fault", None),
            "links": links,
            "rejected": sum(n for c in links.values() for n in c["rejected"].values())
            + presence_bad,
            "presence": None if self.presence is None else self.presence.stats(),
            "rerun_imported": "rerun" in sys.modules,
            "cpu_s": round(usage.ru_utime + usage.ru_stime, 3),
            "first_step_cpu_s": round(self.first_step_cpu, 3),
            "max_rss_mb": round(peak_rss_mb(), 1),
            "thread_cpu_s": thread_cpu(),
            "received_from": {str(v): n for v, n in sorted(self.received_from.items())},
            "sent": {"steps": self.sent.ranges(), "bytes": self.sent_bytes,
                     "rates": self.rates},
            "zenoh_peers": len(self.peers),
            "link_age": {f"{self.o.vessel}<-{j}": h.summary_ms() for j, h in self.ages.items()},
            "clock_sync": None if self.clock_stats is None else self.clock_stats(),
        }

    def _links(self, view: Any) -> dict[str, dict[str, Any]]:
        """Each in-link's counters, the view's and the runtime's rejections together."""
        out: dict[str, dict[str, Any]] = {}
        for j in self.s.in_neighbours:
            c = dict(vars(view.counters[j])) if view is not None else {}
            rejected = dict(c.get("rejected", {}))
            for reason, n in self.rejected.get(j, {}).items():
                rejected[reason] = rejected.get(reason, 0) + n
            c["rejected"] = rejected
            c["heard_steps"] = self.heard[j].ranges()
            c["heard_bytes"] = self.heard_bytes.get(j, 0)
            out[f"{self.o.vessel}<-{j}"] = c
        return out

    def close(self) -> None:
        self.log.close()
        write_stats(self.o.out, self.o.vessel, self.stats())
