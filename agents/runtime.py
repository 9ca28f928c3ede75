"""The shell every vessel process runs, leader or follower: Zenoh, the two clocks, the log.

The step itself is pure (`common.vessel`, behind a `Stepper`); this module only moves messages
between Zenoh and the stepper, keeps time, and records.

Lockstep protocol (deterministic; equals `flotilla simulate`):
- A vessel computes step k only from its in-neighbours' step-k messages.
- Flow control: a vessel publishes step k only once every out-neighbour has reported consuming
  step k - WINDOW (on its `progress` key), so nothing runs more than WINDOW steps ahead of the
  vessels that consume it, however long the run. A consumer reports -1 ("subscribed, ready") until
  its producers' first messages arrive, so that no producer publishes into the void.
- State streams use congestion control BLOCK: every step's message is needed exactly once.
- Nothing is assumed delivered: a consumer that waits repeats where it is, and a producer held by
  flow control re-sends the messages its slowest consumer has not reported (it keeps the last
  WINDOW + PROGRESS_EVERY of them). Zenoh may deliver a sample before it has processed a newly
  declared subscription; this makes the start, and any loss, harmless. Duplicates are dropped.
- A producer lingers at the end until its consumers report the last step.

Realtime: every vessel steps on the wall clock at dt from a common start time, using the latest
message it has from each in-neighbour; state streams use congestion control DROP.
"""

from __future__ import annotations

import os
import queue
import resource
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Set
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import zenoh

from agents import transport
from agents.vessel_log import FLUSH_EVERY, VesselLog, write_stats
from common import keys
from common.messages import (
    MessageError,
    RuntimeInfo,
    StateMessage,
    decode_batch,
    decode_float,
    decode_int,
    encode,
    encode_batch,
    encode_int,
)
from common.stats import Histogram

Clock = Literal["lockstep", "realtime"]

WINDOW = 200  # lockstep: steps a producer may run ahead of its slowest consumer
PROGRESS_EVERY = 25  # lockstep: steps between progress reports
READY_REPEAT_S = 0.1  # lockstep: how often a waiting consumer repeats where it is
RESEND_AFTER_S = 0.05  # lockstep: a producer held this long re-sends what its consumers lack
STALL_REPORT_S = 5.0  # report a wait this long on stderr (and again every as long)
LINGER_S = 10.0  # at the end, how long a producer waits for its consumers to finish
STOP_GRACE_S = 3.0  # after a stop request, how long before the process exits regardless
START_WAIT_S = 120.0  # realtime: how long to wait for a start time
# realtime: behind the clock by more than this, the vessel was down (frozen); a shorter lag is a
# loaded machine, and the steps are computed late (deadline misses) instead
CATCH_UP_S = 0.5


class Stepper(Protocol):
    """One vessel's pure step, as the runtime drives it (common.vessel.Follower, or the leader).

    Times `now` are the vessel's own clock in seconds since the run's start: step * dt in
    lockstep, the wall clock minus the start time in realtime.
    """

    @property
    def vessel(self) -> int: ...

    @property
    def in_neighbours(self) -> tuple[int, ...]: ...

    def receive(self, msg: StateMessage, now: float) -> None:
        """An in-neighbour's message reached the vessel at `now`."""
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


class Stopped(Exception):
    """A stop was requested (signal, or the launching process went away)."""


@dataclass
class Stop:
    """Stop requests from signals and from the parent watchdog, checked by the main loop."""

    event: threading.Event = field(default_factory=threading.Event)
    reason: str = ""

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
    a wait in progress ends at once (a flag alone was seen to be missed under load)."""

    def on_signal(sig: int, _frame: object) -> None:
        reason = stop.reason if stop.event.is_set() else f"received {signal.Signals(sig).name}"
        stop.request(reason)
        raise Stopped(reason)

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, on_signal)
    if parent is not None:

        def watch() -> None:
            while not stop.event.wait(0.2):
                if os.getppid() != parent:
                    stop.request(f"launcher (pid {parent}) went away")
                    os.kill(os.getpid(), signal.SIGTERM)  # into the main thread's handler
                    return

        threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


class Inbox:
    """Everything arriving from Zenoh, handed from Zenoh's threads to the main loop."""

    def __init__(self) -> None:
        self.q: queue.SimpleQueue[tuple[str, int, bytes]] = queue.SimpleQueue()
        self.bad = 0

    def callback(self, kind: str) -> Callable[[str, bytes], None]:
        def on_sample(key: str, payload: bytes) -> None:
            self.q.put((kind, keys.vessel_of(key) if kind != "start" else -1, payload))

        return on_sample

    def get(self, timeout: float) -> tuple[str, int, bytes] | None:
        try:
            return self.q.get(timeout=timeout) if timeout > 0 else self.q.get_nowait()
        except queue.Empty:
            return None


class VesselProcess:
    """Runs one Stepper under one clock, over one Zenoh session."""

    def __init__(
        self, opts: ProcessOptions, stepper: Stepper, session: zenoh.Session, stop: Stop
    ) -> None:
        self.o = opts
        self.s = stepper
        self.session = session
        self.stop = stop
        self.inbox = Inbox()
        self.log = VesselLog(opts.out, opts.vessel, 1 if opts.clock == "realtime" else FLUSH_EVERY)
        lock = opts.clock == "lockstep"
        self.state_pub = transport.declare_state_publisher(
            session, keys.state_key(opts.fleet, opts.vessel), block=lock
        )
        self.telemetry_pub = transport.declare_state_publisher(
            session, keys.telemetry_key(opts.fleet, opts.vessel)
        )
        self.progress_pub = session.declare_publisher(keys.progress_key(opts.fleet, opts.vessel))
        self.subs = [
            transport.subscribe(
                session, keys.state_key(opts.fleet, j), self.inbox.callback("state")
            )
            for j in stepper.in_neighbours
        ] + [
            transport.subscribe(
                session, keys.progress_key(opts.fleet, j), self.inbox.callback("progress")
            )
            for j in opts.out_neighbours
        ]
        if opts.clock == "realtime" and opts.start_at is None:
            self.subs.append(
                transport.subscribe(
                    session, keys.start_key(opts.fleet), self.inbox.callback("start")
                )
            )
        self.pending: dict[int, dict[int, StateMessage]] = {}
        self.next_step = 0  # lockstep: messages of earlier steps are duplicates
        self.history: deque[tuple[int, bytes]] = deque(maxlen=WINDOW + PROGRESS_EVERY + 2)
        self.progress: dict[int, int] = {}
        self.start_wall: float | None = opts.start_at
        self.ages = {j: Histogram() for j in stepper.in_neighbours}
        self.deadline_misses = 0
        self.worst_overrun = 0.0
        self.first_step_wall: float | None = None
        self.received_from: dict[int, int] = {}
        self.peers: set[str] = set()  # every Zenoh peer linked at some progress report
        self.alive: set[int] = set()
        self.statuses: dict[int, str] = {}
        self.events: list[dict[str, object]] = []  # neighbour status changes, for the record
        self.down_steps = 0
        self.last_msg: StateMessage | None = None
        self.subs += [
            transport.watch_liveliness(session, keys.alive_key(opts.fleet, j), self._on_alive)
            for j in stepper.in_neighbours
        ]
        self.token = transport.declare_token(session, keys.alive_key(opts.fleet, opts.vessel))

    def _on_alive(self, key: str, up: bool) -> None:
        # a set update from Zenoh's thread: the main loop reads a consistent copy
        (self.alive.add if up else self.alive.discard)(keys.vessel_of(key))

    # -- receiving -------------------------------------------------------------------------

    def _take(self, item: tuple[str, int, bytes]) -> None:
        kind, vessel, payload = item
        try:
            if kind == "state":
                for m in decode_batch(payload):
                    self.received_from[m.vessel] = self.received_from.get(m.vessel, 0) + 1
                    if m.vessel != vessel:
                        raise MessageError(
                            f"message of vessel {m.vessel} on vessel {vessel}'s key"
                        )
                    if self.o.clock == "lockstep":
                        if m.step >= self.next_step:
                            self.pending.setdefault(m.step, {})[vessel] = m
                    else:
                        self.s.receive(m, time.time() - (self.start_wall or time.time()))
            elif kind == "progress":
                self.progress[vessel] = max(self.progress.get(vessel, -2), decode_int(payload))
            elif kind == "start" and self.start_wall is None:
                self.start_wall = decode_float(payload)
        except MessageError as exc:
            self.inbox.bad += 1
            if self.inbox.bad <= 3:
                print(
                    f"vessel {self.o.vessel}: dropped a bad {kind} message: {exc}", file=sys.stderr
                )

    def _drain(self, timeout: float) -> None:
        """Take everything queued, waiting up to `timeout` for the first item."""
        item = self.inbox.get(timeout)
        while item is not None:
            self._take(item)
            item = self.inbox.get(0.0)
        self.stop.check()

    # -- lockstep --------------------------------------------------------------------------

    def _consumers_allow(self, step: int) -> bool:
        if step == 0 and self.o.out_neighbours and not transport.has_subscribers(self.state_pub):
            return False  # a consumer's "ready" can arrive before its subscription is in force
        return all(self.progress.get(c, -2) >= step - WINDOW for c in self.o.out_neighbours)

    def _inputs_ready(self, step: int) -> bool:
        have = self.pending.get(step, {})
        return all(j in have for j in self.s.in_neighbours)

    def _wait_lockstep(self, step: int) -> None:
        waited_since = time.monotonic()
        next_report = waited_since + STALL_REPORT_S
        next_ready = 0.0 if step == 0 else waited_since + READY_REPEAT_S
        next_resend = waited_since + RESEND_AFTER_S
        while not (self._inputs_ready(step) and self._consumers_allow(step)):
            now = time.monotonic()
            if self.s.in_neighbours and not self._inputs_ready(step) and now >= next_ready:
                self.progress_pub.put(encode_int(step - 1))
                next_ready = now + READY_REPEAT_S
            if not self._consumers_allow(step) and now >= next_resend:
                self._resend()
                next_resend = now + RESEND_AFTER_S
            if now >= next_report:
                print(
                    f"vessel {self.o.vessel}: {now - waited_since:.0f} s at step {step}, "
                    f"{self._waiting_for(step)}",
                    file=sys.stderr,
                )
                next_report = now + STALL_REPORT_S
            self._drain(0.02)

    def _resend(self) -> None:
        """Publish again every kept message that some consumer has not reported."""
        lowest = min((self.progress.get(c, -2) for c in self.o.out_neighbours), default=0)
        for step, data in self.history:
            if step > lowest:
                self.state_pub.put(data)

    def _waiting_for(self, step: int) -> str:
        have = self.pending.get(step, {})
        missing = [j for j in self.s.in_neighbours if j not in have]
        slow = [c for c in self.o.out_neighbours if self.progress.get(c, -2) < step - WINDOW]
        parts = []
        if missing:
            parts.append(f"waiting for step {step} of vessel(s) {missing}")
        if slow:
            parts.append(f"waiting for vessel(s) {slow} to catch up")
        return "; ".join(parts)

    def run_lockstep(self) -> None:
        for k in range(self.o.steps + 1):
            self._wait_lockstep(k)
            wall = time.time()
            now = k * self.o.dt
            for m in self.pending.pop(k, {}).values():
                self.s.receive(m, now)
            msg = self.s.step(k, now, wall)
            self.next_step = k + 1
            self._publish(msg)
            if k % PROGRESS_EVERY == 0 or k == self.o.steps:
                self._report(k)
            if k < self.o.steps:
                self.s.advance(msg)
        self._linger()

    def _linger(self) -> None:
        """Wait for the consumers to take the last step, so that nothing is cut off in flight."""
        deadline = time.monotonic() + LINGER_S
        next_resend = time.monotonic() + RESEND_AFTER_S
        while not all(self.progress.get(c, -2) >= self.o.steps for c in self.o.out_neighbours):
            now = time.monotonic()
            if now > deadline:
                print(
                    f"vessel {self.o.vessel}: consumers did not report the last step",
                    file=sys.stderr,
                )
                return
            if now >= next_resend:
                self._resend()
                next_resend = now + RESEND_AFTER_S
            self._drain(0.02)

    # -- realtime --------------------------------------------------------------------------

    def _wait_start(self) -> float:
        deadline = time.monotonic() + START_WAIT_S
        while self.start_wall is None:
            if time.monotonic() > deadline:
                raise Stopped(f"no start time received in {START_WAIT_S:.0f} s")
            self._drain(0.05)
        return self.start_wall

    def run_realtime(self) -> None:
        start = self._wait_start()
        dt = self.o.dt
        k = self._resume(start) if self.o.resume else 0
        while k <= self.o.steps:
            slot = start + k * dt
            self._drain(max(0.0, slot - time.time()))
            while time.time() < slot:  # queue items woke us early: wait out the slot
                self._drain(max(0.0, slot - time.time()))
            behind = int((time.time() - start) / dt) - k
            if behind * dt > CATCH_UP_S:
                # frozen (SIGSTOP) or starved: the boat drifted on meanwhile, with no thrust
                k = self._carry_over(self.last_msg, k + behind)
                continue
            wall = time.time()
            now = wall - start
            msg = self.s.step(k, now, wall, set(self.alive))
            ages = tuple(
                (j, now - self.s.view.links[j].newest.t)  # type: ignore[attr-defined]
                for j in self.s.in_neighbours
                if self.s.view.links[j].newest is not None  # type: ignore[attr-defined]
            )
            for j, age in ages:
                self.ages[j].add(age)
            self._note_statuses(now)
            msg = msg._replace(runtime=RuntimeInfo(self.deadline_misses, ages))
            self._publish(msg)
            if k % PROGRESS_EVERY == 0 or k == self.o.steps:
                self._report(k)
            if k < self.o.steps:
                self.s.advance(msg)
            overrun = time.time() - (slot + dt)
            if overrun > 0:
                self.deadline_misses += 1
                self.worst_overrun = max(self.worst_overrun, overrun)
            k += 1

    def _note_statuses(self, now: float) -> None:
        view = getattr(self.s, "view", None)
        if view is None:
            return
        for j in self.s.in_neighbours:
            st = view.status(j, now, self.alive)
            if self.statuses.get(j) != st:
                self.events.append({"neighbour": j, "status": st, "t": round(now, 4)})
                self.statuses[j] = st

    def _carry_over(self, last: StateMessage | None, step: int) -> int:
        """Record the steps the vessel was down for, as its plant drifted, and go on at `step`."""
        if last is None:
            return step
        rows = self.s.resume(last, min(step, self.o.steps + 1))
        for m in rows:
            self.log.append(encode(m))
        self.down_steps += len(rows)
        return min(step, self.o.steps + 1)

    def _resume(self, start: float) -> int:
        """After a crash: the last message in this vessel's own log is its durable state."""
        from agents.vessel_log import read_log

        mine = read_log(self.o.out, self.o.vessel)
        self.last_msg = mine[-1] if mine else None
        if self.last_msg is None:
            return 0
        now_step = int((time.time() - start) / self.o.dt) + 1
        print(f"vessel {self.o.vessel}: resuming from step {self.last_msg.step} at step "
              f"{now_step}", file=sys.stderr)
        return self._carry_over(self.last_msg, now_step)

    def _report(self, step: int) -> None:
        self.progress_pub.put(encode_int(step))
        if step % (10 * PROGRESS_EVERY) == 0:
            self.peers.update(str(z) for z in self.session.info.peers_zid())

    def _publish(self, msg: StateMessage) -> None:
        self.last_msg = msg
        if self.first_step_wall is None:
            self.first_step_wall = time.time()
        data = encode(msg)
        batch = encode_batch([data])
        if self.o.clock == "lockstep":
            self.history.append((msg.step, batch))
        self.state_pub.put(batch)
        self.telemetry_pub.put(batch)
        self.log.append(data)

    def run(self) -> None:
        try:
            if self.o.clock == "lockstep":
                self.run_lockstep()
            else:
                self.run_realtime()
        finally:
            self.log.close()
            write_stats(
                self.o.out,
                self.o.vessel,
                {
                    "vessel": self.o.vessel,
                    "clock": self.o.clock,
                    "bad_messages": self.inbox.bad,
                    "first_step_wall": self.first_step_wall,
                    "start_wall": self.start_wall,
                    "deadline_misses": self.deadline_misses,
                "down_steps": self.down_steps,
                "neighbour_events": self.events,
                "links": {
                    f"{self.o.vessel}<-{j}": vars(c)
                    for j, c in getattr(getattr(self.s, "view", None), "counters", {}).items()
                },
                    "worst_overrun_ms": round(self.worst_overrun * 1000.0, 3),
                    "rerun_imported": "rerun" in sys.modules,
                "cpu_s": round(sum(resource.getrusage(resource.RUSAGE_SELF)[:2]), 3),
                    "max_rss_mb": round(
                        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1
                    ),
                    "received_from": {str(v): n for v, n in sorted(self.received_from.items())},
                    "zenoh_peers": len(self.peers),
                    "link_age": {
                        f"{self.o.vessel}<-{j}": h.summary_ms() for j, h in self.ages.items()
                    },
                },
            )


def run_process(opts: ProcessOptions, stepper: Stepper) -> int:
    """Open the session, run, close. Returns the process exit code."""
    stop = Stop()
    install_stop_handlers(stop, opts.exit_with_parent)
    try:
        with transport.session_scope(opts.zenoh) as session:
            VesselProcess(opts, stepper, session, stop).run()
    except Stopped as exc:
        print(f"vessel {opts.vessel}: stopped: {exc}", file=sys.stderr)
        return 143
    return 0
