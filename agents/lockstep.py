"""The lockstep clock: deterministic, as fast as the machine allows, equal to `flotilla simulate`.

- A vessel computes step k only from its in-neighbours' step-k messages.
- Batching: while a vessel can go on (its inputs are there and its consumers let it), it keeps
  its messages and sends them in one batch of up to BATCH_MAX; it sends what it has as soon as it
  would wait. A fleet that runs ahead of real time then pays Zenoh's cost per batch, not per step.
- Flow control: a vessel computes step k only once every out-neighbour has reported consuming
  step k - WINDOW (on its `progress` key), so nothing runs more than WINDOW steps ahead of the
  vessels that consume it, however long the run. A consumer reports -1 ("subscribed, ready")
  until its producers' first messages arrive, so that no producer publishes into the void.
- State streams use congestion control BLOCK: every step's message is needed exactly once.
- Nothing is assumed delivered: a consumer that waits repeats where it is, and a producer held by
  flow control re-sends the messages its slowest consumer has not reported (it keeps the last
  WINDOW + PROGRESS_EVERY of them). Zenoh may deliver a sample before it has processed a newly
  declared subscription; this makes the start, and any loss, harmless. Duplicates are dropped.
- A producer lingers at the end until its consumers report the last step.

Presence (agents.presence), where the vessels sense each other: as in the reference
(common.simulation.fleet.sense_each_other), a follower senses, before it computes a sensing
instant k, the presence of instant k of every other follower and of a real leader, and the
charted obstacles, with its own state at k (the virtual leader is sensed by no one; a real one
senses no one, but publishes its presence and answers asks for it as a follower does).
- A follower publishes its presence of instant k as it reaches step k, before it waits for
  anything. A presence of k depends only on the states at k, which depend on step k - 1: no
  follower waits for one that waits for it, and none runs more than one sensing period ahead
  of the slowest.
- Presence is DROP and assumed lost like the rest. A follower waiting at an instant repeats
  where it is on its progress key (as it does for its inputs), and hears every other's: one
  whose presence it lacks though it has reported reaching the instant (a presence goes out
  before its sender waits, and so before its report) must have been lost, and it asks that one
  for it again (key `asks`), as often as it repeats where it is. The others' slowness costs no
  traffic: only what was lost is asked for. Each follower keeps its last few presences to send
  again. The first plausible copy stays, duplicates are dropped.
- A real leader waits for no presence: it runs ahead as flow control lets it, so a follower
  takes its presence from further ahead (AHEAD_LIMIT more steps) and it keeps enough of its
  own to send again.
- Ends: a vessel lingers until every follower that senses it has reported the last sensing
  instant, and
  repeats its own last step meanwhile, so that the others stop lingering too. A follower whose
  liveliness token goes away (its process ended, or died) is no longer waited for: it is
  sensed no more, and said so.
"""

from __future__ import annotations

import queue
import sys
import time
from collections import deque
from collections.abc import Callable

from flotilla.agents import transport
from flotilla.agents.shell import STALL_REPORT_S, Shell
from flotilla.common.formation.graph import LEADER
from flotilla.common.wire import keys
from flotilla.common.wire.messages import (
    MessageError,
    Progress,
    StateMessage,
    decode_batch,
    decode_progress,
    encode_batch,
    encode_progress,
)
from flotilla.common.wire.presence import Presence, PresenceAsk, decode_ask, encode_ask

WINDOW = 400  # steps a producer may run ahead of its slowest consumer
BATCH_MAX = 100  # messages sent in one batch at most
PROGRESS_EVERY = 100  # steps between progress reports (a batch's worth)
READY_REPEAT_S = 0.1  # how often a waiting consumer repeats where it is
RESEND_AFTER_S = 0.05  # a producer held this long re-sends what its consumers lack
LINGER_S = 10.0  # at the end, how long a producer waits for its consumers to finish
# Payloads waiting to be taken, at most: a fleet in lockstep queues a few batches per key (flow
# control bounds what is in flight), a flooding publisher would grow the queue without end. The
# excess is dropped on arrival and counted (reason "inbox_full"); a real batch dropped so is
# sent again (the producer re-sends what its consumers have not reported).
INBOX_MAX = 10_000
# How far a producer's step can be ahead of the step its consumer computes: the window, plus
# the steps between two progress reports, plus a batch in flight
AHEAD_LIMIT = WINDOW + PROGRESS_EVERY + BATCH_MAX
# Presence: a follower's own last presences kept to be sent again, and how many sensing
# periods ahead of a follower's step another's presence may be (one, and some slack)
PRESENCE_KEPT = 4
PRESENCE_AHEAD = 2


class Lockstep:
    def __init__(self, shell: Shell) -> None:
        self.sh = shell
        o = shell.o
        pres = self.presence = shell.presence
        # Callback subscriptions: a waiting vessel must wake as soon as its inputs arrive.
        self.inbox: queue.SimpleQueue[tuple[str, int, bytes]] = queue.SimpleQueue()
        # progress: of the consumers of its state (flow control) and, with presence, of every
        # other follower (which may wait for this one's presence)
        heard = () if pres is None else pres.heard  # whose presence it senses
        hearers = () if pres is None else pres.hearers  # who sense its own, and may ask for it
        reporting = dict.fromkeys((*o.out_neighbours, *heard, *hearers))
        shell.subs += [
            transport.subscribe(shell.session, keys.state_key(o.fleet, j), self._into("state"))
            for j in shell.s.in_neighbours
        ] + [
            transport.subscribe(
                shell.session, keys.progress_key(o.fleet, j), self._into("progress")
            )
            for j in reporting
        ] + [
            transport.subscribe(shell.session, keys.presence_key(o.fleet, j),
                                self._into("presence"))
            for j in heard
        ] + [
            transport.subscribe(shell.session, keys.ask_key(o.fleet, j), self._into("ask"))
            for j in hearers
        ]
        ask = keys.ask_key(o.fleet, o.vessel)
        self.ask_pub = (
            None if pres is None else transport.declare_presence_publisher(shell.session, ask)
        )
        self.liveliness = (
            transport.poll_liveliness(shell.session, keys.alive_key(o.fleet, "*"))
            if pres is not None else None
        )
        if self.liveliness is not None:
            shell.subs.append(self.liveliness)
        self.up: set[int] = set()  # vessels whose token was seen
        self.gone: set[int] = set()  # ... and went away since: not waited for
        # by instant, by vessel: the presences not yet sensed
        self.presences: dict[int, dict[int, Presence]] = {}
        # this vessel's own last presences (instant, payload), to send again: the others are
        # at most one period behind a follower, a few more are kept should a report be late;
        # a real leader may be as far ahead as flow control lets it
        kept = PRESENCE_KEPT
        if pres is not None and o.vessel == LEADER:
            kept += AHEAD_LIMIT // pres.period + PRESENCE_AHEAD
        self.sent_presence: deque[tuple[int, bytes]] = deque(maxlen=kept)
        self.pending: dict[int, dict[int, StateMessage]] = {}
        self.inputs = len(shell.s.in_neighbours)
        self.next_step = 0  # messages of earlier steps are duplicates
        self.history: deque[tuple[int, bytes]] = deque(maxlen=WINDOW + PROGRESS_EVERY + 2)
        self.unsent: list[bytes] = []
        self.progress: dict[int, int] = {}
        # the last step the consumers' reports let this vessel compute (flow control)
        self.allowed = -1 if o.out_neighbours else o.steps

    def _into(self, kind: str) -> Callable[[str, bytes], None]:
        def on_sample(key: str, payload: bytes) -> None:
            vessel = keys.vessel_of(key)
            if self.inbox.qsize() >= INBOX_MAX:
                if kind == "state":
                    self.sh.reject(vessel, "inbox_full")
                elif kind == "presence" and self.presence is not None:
                    self.presence.reject(vessel, "inbox_full")
                return
            self.inbox.put((kind, vessel, payload))

        return on_sample

    # -- receiving -------------------------------------------------------------------------

    def _take(self, kind: str, vessel: int, payload: bytes) -> None:
        sh = self.sh
        try:
            if kind == "state":
                batch = decode_batch(payload)
                if any(m.vessel != vessel for m in batch):
                    sh.dropped("state", MessageError(
                        f"a message of another vessel on vessel {vessel}'s key"), vessel,
                        "wrong_vessel")
                    return
                sh.received_from[vessel] = sh.received_from.get(vessel, 0) + len(batch)
                pending, first = self.pending, self.next_step
                for m in batch:
                    if m.step < first:
                        continue  # a duplicate (a re-send) of a step already taken
                    reason = self._implausible(m, first)
                    if reason is not None:
                        sh.bad += 1
                        sh.reject(vessel, reason)
                        continue
                    # the first plausible copy of a step stays: re-sends are the same message,
                    # and a forged one arriving later does not replace it
                    pending.setdefault(m.step, {}).setdefault(vessel, m)
            elif kind == "presence":
                self._take_presence(vessel, payload)
            elif kind == "ask":
                self._answer(vessel, decode_ask(payload))
            else:
                p = decode_progress(payload)
                self.progress[vessel] = max(self.progress.get(vessel, -2), p.step)
                out = sh.o.out_neighbours
                if vessel in out and all(c in self.progress for c in out):
                    self.allowed = min(self.progress[c] for c in out) + WINDOW
        except MessageError as exc:
            sh.dropped(kind, exc, vessel if kind == "state" else None)

    def _take_presence(self, vessel: int, payload: bytes) -> None:
        pres = self.presence
        assert pres is not None
        ahead = PRESENCE_AHEAD * pres.period + (AHEAD_LIMIT if vessel == LEADER else 0)
        p = pres.take(vessel, payload, self.next_step, ahead)
        if p is not None and p.step >= self.next_step:  # else a re-send of an instant sensed
            # the first plausible copy stays, as for state messages
            self.presences.setdefault(p.step, {}).setdefault(vessel, p)

    def _answer(self, vessel: int, ask: PresenceAsk) -> None:
        """Follower `vessel` lacks presences of instant ask.step: send this vessel's again, if
        it is asked for and kept."""
        if ask.vessel != vessel:
            raise MessageError(f"an ask of vessel {ask.vessel} on vessel {vessel}'s key")
        if self.presence is None or self.sh.o.vessel not in ask.missing:
            return
        for instant, data in self.sent_presence:
            if instant == ask.step:
                self.presence.resend(data)
                return

    def _keep_presence(self, step: int, data: bytes | None) -> None:
        if data is not None:
            self.sent_presence.append((step, data))

    def _sense(self, step: int) -> None:
        """Every other vessel's presence of instant `step` (the followers', a real leader's),
        in the fleet's order (the gone ones' are not there)."""
        assert self.presence is not None
        have = self.presences.pop(step, {})
        for j in self.presence.heard:
            if j in have:
                self.presence.sense(have[j])

    def _implausible(self, m: StateMessage, first: int) -> str | None:
        """Why a message must not wait in `pending` (common.link.plausibility), or None. Checked
        here, not only in the view: a message kept for a later step would otherwise hold its
        slot (or, of a step far ahead, memory) until then."""
        if m.step > first + AHEAD_LIMIT:
            return "future"  # flow control keeps every producer closer than that
        view = getattr(self.sh.s, "view", None)
        bounds = view.bounds if view is not None else None
        return bounds.problem(m) if bounds is not None else None

    def _drain(self, timeout: float) -> None:
        """Take everything queued, waiting up to `timeout` for the first item."""
        try:
            item = self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait()
            while True:
                self._take(*item)
                item = self.inbox.get_nowait()
        except queue.Empty:
            pass
        self.sh.stop.check()

    # -- sending ---------------------------------------------------------------------------

    def _send(self, batch: list[bytes], telemetry: bool) -> None:
        for i in range(0, len(batch), BATCH_MAX):
            payload = encode_batch(batch[i : i + BATCH_MAX])
            self.sh.state_pub.put(payload)
            if telemetry:
                self.sh.telemetry_pub.put(payload)

    def _flush(self) -> None:
        if self.unsent:
            self._send(self.unsent, telemetry=True)
            self.unsent = []

    def _resend(self) -> None:
        """Publish again every kept message that some consumer has not reported (to the
        consumers only: an observer has had them, or lost them for good)."""
        lowest = min((self.progress.get(c, -2) for c in self.sh.o.out_neighbours), default=0)
        self._send([data for step, data in self.history if step > lowest], telemetry=False)

    # -- waiting ---------------------------------------------------------------------------

    def _consumers_allow(self, step: int) -> bool:
        if step > self.allowed:
            return False
        if step == 0 and self.sh.o.out_neighbours:
            # a consumer's "ready" can arrive before its subscription is in force
            return transport.has_subscribers(self.sh.state_pub)
        return True

    def _inputs_ready(self, step: int) -> bool:
        # pending holds in-neighbours' messages only (their keys are all it subscribes to)
        return len(self.pending.get(step, ())) == self.inputs

    def _sensed_ready(self, step: int) -> bool:
        """Whether every heard vessel's presence of `step` is here, where it is an instant
        this vessel senses at (those gone are not waited for)."""
        pres = self.presence
        if pres is None or not pres.senses(step):
            return True
        have = self.presences.get(step, {})
        return all(j in have or j in self.gone for j in pres.heard)

    def _ready(self, step: int) -> bool:
        return (self._inputs_ready(step) and self._sensed_ready(step)
                and self._consumers_allow(step))

    def _ask(self, step: int) -> None:
        """Ask again for the presences of `step` that must have been lost: of the vessels
        heard that have reported reaching it."""
        if self.ask_pub is None or self._sensed_ready(step):
            return
        assert self.presence is not None
        have, gone, progress = self.presences.get(step, {}), self.gone, self.progress
        lost = tuple(j for j in self.presence.heard
                     if j not in have and j not in gone and progress.get(j, -2) >= step - 1)
        if lost:
            self.ask_pub.put(encode_ask(PresenceAsk(self.sh.o.vessel, step, lost)))

    def _watch_liveliness(self) -> None:
        """Note the vessels whose token went away after it was seen: ended, or dead."""
        if self.liveliness is None:
            return
        for key, up in transport.take_liveliness(self.liveliness):
            v = keys.vessel_of(key)
            if up:
                self.up.add(v)
            elif v in self.up and v not in self.gone and v != self.sh.o.vessel:
                self.gone.add(v)
                if self.presence is not None and v in self.presence.heard:
                    print(f"vessel {self.sh.o.vessel}: vessel {v} is gone (its process ended): "
                          "not sensed any more", file=sys.stderr)

    def _wait(self, step: int) -> None:
        waited_since = time.monotonic()
        next_report = waited_since + STALL_REPORT_S
        next_ready = 0.0 if step == 0 else waited_since + READY_REPEAT_S
        next_resend = waited_since + RESEND_AFTER_S
        while not self._ready(step):
            now = time.monotonic()
            self._watch_liveliness()
            waits = not (self._inputs_ready(step) and self._sensed_ready(step))
            if waits and now >= next_ready:
                self.sh.progress_pub.put(encode_progress(Progress(step - 1)))
                self._ask(step)
                next_ready = now + READY_REPEAT_S
            if not self._consumers_allow(step) and now >= next_resend:
                self._resend()
                next_resend = now + RESEND_AFTER_S
            if now >= next_report:
                print(
                    f"vessel {self.sh.o.vessel}: {now - waited_since:.0f} s at step {step}, "
                    f"{self._waiting_for(step)}",
                    file=sys.stderr,
                )
                next_report = now + STALL_REPORT_S
            self._drain(0.02)

    def _waiting_for(self, step: int) -> str:
        have = self.pending.get(step, {})
        missing = [j for j in self.sh.s.in_neighbours if j not in have]
        slow = [c for c in self.sh.o.out_neighbours if self.progress.get(c, -2) < step - WINDOW]
        parts = []
        if missing:
            parts.append(f"waiting for step {step} of vessel(s) {missing}")
        if not self._sensed_ready(step):
            assert self.presence is not None
            seen = self.presences.get(step, {})
            unseen = [j for j in self.presence.heard if j not in seen and j not in self.gone]
            parts.append(f"waiting for the presence at step {step} of vessel(s) {unseen}")
        if slow:
            parts.append(f"waiting for vessel(s) {slow} to catch up")
        return "; ".join(parts)

    def _done(self) -> bool:
        """Whether the consumers took the last step and, with presence, every follower still
        up that senses this vessel has sensed the last instant (it may ask for it again)."""
        o, pres = self.sh.o, self.presence
        last_step = self.sh.last_step
        if not all(self.progress.get(c, -2) >= last_step for c in o.out_neighbours):
            return False
        if pres is None:
            return True
        last = pres.last_instant(last_step)
        return all(self.progress.get(c, -2) >= last or c in self.gone for c in pres.hearers)

    def _linger(self) -> None:
        """Wait for the consumers to take the last step, so that nothing is cut off in flight;
        with presence, saying meanwhile that this vessel is done (its report at the last step
        may have been lost, and every other vessel lingers for it)."""
        o = self.sh.o
        deadline = time.monotonic() + LINGER_S
        next_resend = time.monotonic() + RESEND_AFTER_S
        next_report = time.monotonic() + READY_REPEAT_S
        while not self._done():
            now = time.monotonic()
            if now > deadline:
                print(f"vessel {o.vessel}: consumers did not report the last step",
                      file=sys.stderr)
                return
            if now >= next_resend:
                self._resend()
                next_resend = now + RESEND_AFTER_S
            if self.presence is not None and now >= next_report:
                self.sh.progress_pub.put(encode_progress(Progress(self.sh.last_step)))
                next_report = now + READY_REPEAT_S
            self._watch_liveliness()
            self._drain(0.02)

    # -- the loop --------------------------------------------------------------------------

    def run(self) -> None:
        sh, o = self.sh, self.sh.o
        sh.wait_start()
        pres = self.presence
        for k in range(o.steps + 1):
            if k > sh.last_step:  # an abort ended the run (agents.shell.StepHook)
                break
            if pres is not None:
                self._keep_presence(k, pres.before_step(k))
            if not self._ready(k):
                self._drain(0.0)
                if not self._ready(k):
                    self._flush()  # about to wait: what we have is what they wait for
                    self._wait(k)
            now = k * o.dt
            if pres is not None and pres.senses(k):
                self._sense(k)
            for j, m in self.pending.pop(k, {}).items():
                sh.receive(j, m, now)
            msg = sh.s.step(k, now, time.time())
            self.next_step = k + 1
            data = sh.record(msg)
            self.history.append((k, data))
            self.unsent.append(data)
            if len(self.unsent) >= BATCH_MAX:
                self._flush()
            if k < sh.last_step:
                sh.s.advance(msg)
                sh.between(k)
            if k % PROGRESS_EVERY == 0 or k == sh.last_step:
                sh.report(k)
        self._flush()
        self._linger()


def run_lockstep(shell: Shell) -> None:
    Lockstep(shell).run()
