"""The realtime clock: every vessel steps on the wall clock at dt from a common start time.

- Step k of vessel i is due at start + phase_i + k dt. With the staggered schedule (the default)
  the phases follow the graph's topological order across the period, so that a vessel's
  in-neighbours have published step k before it computes its own, and a hundred processes do not
  all wake at the same instant; the aligned schedule gives every vessel phase 0.
- At its step a vessel takes what has arrived (polled subscriptions: no thread and no wake-up
  per message) and uses the newest message of each in-neighbour, as of that step.
- Late is not down. A vessel that wakes one or more whole periods late (a busy machine) does not
  compute the steps it missed: its plant moved on with the command it held, and those steps are
  recorded as such (law `late`); it computes the step that is due now, from what it knows now.
  Only a process that was stopped (SIGSTOP, told apart by the SIGCONT that wakes it) for longer
  than the lost threshold, or killed and restarted, is carried over as drifting with no thrust
  (law `down`).
- The clock: the start time and the schedule are on the coordinating launcher's clock. Each
  vessel measures its own against it (agents.clock_sync: NTP exchanges with the launcher) and
  steps, stamps and ages messages on the fleet's time, its own clock plus the correction
  (common.network.clock); a SIGCONT's time is on its own clock.
- State streams use congestion control DROP, in the compact layout (common.wire.compact);
  telemetry (the full messages) goes out in batches every TELEMETRY_EVERY steps.
- The send rate (common.link.send_rate): a vessel sends its state on the steps its rate picks
  (every step while its links carry it), and every REPORT_EVERY_S tells each in-neighbour what
  it heard of its stream; what its out-neighbours tell it sets its rate. Every step is logged,
  sent or not.
- Presence (agents.presence), where the vessels sense each other: each follower publishes it
  at its sensing instants, best effort, and senses what arrives as it arrives, at its
  step (the sensor's latency and the contacts' ages are the follower's: Follower.sensed);
  of each vessel only a presence newer than the last one sensed: a late older one is dropped.
"""

from __future__ import annotations

import signal
import sys
import time

from flotilla.agents import transport
from flotilla.agents.clock_sync import FleetClock
from flotilla.agents.shell import PROGRESS_EVERY_S, Shell
from flotilla.agents.vessel_log import read_log
from flotilla.common.link.neighbours import LOST
from flotilla.common.link.plausibility import AHEAD_STEPS, clock_problem
from flotilla.common.link.send_rate import (
    REPORT_EVERY_S,
    Hearing,
    SendRate,
    decode_report,
    encode_report,
    rate_bounds,
)
from flotilla.common.wire import keys
from flotilla.common.wire.compact import decode_compact, encode_compact
from flotilla.common.wire.messages import (
    MessageError,
    RuntimeInfo,
    StateMessage,
    encode_batch,
)

TELEMETRY_EVERY = 10  # steps per telemetry batch: the observer gets 10 Hz, not 100 Hz, of puts
LIVELINESS_EVERY = 5  # steps between looks at the neighbours' liveliness tokens
INBOX_PER_NEIGHBOUR = 64  # newest messages kept per in-neighbour between two steps
# The rate limit per in-neighbour key, a token bucket in payloads: a vessel publishes one per
# step, a little more after a delay burst lets several arrive at once. Whatever a flooding
# publisher sends, a step decodes at most RATE_BURST payloads per key (the newest); the excess
# is dropped and counted (reason "rate"). Zenoh's ring keeps the newest INBOX_PER_NEIGHBOUR.
RATE_PER_STEP = 2
RATE_BURST = 8
PRESENCE_RING = 4  # newest presences kept per vessel between two steps (one per instant)
REPORT_RING = 4  # newest link reports kept per out-neighbour between two report periods


class Realtime:
    def __init__(self, shell: Shell) -> None:
        self.sh = shell
        o, s = shell.o, shell.session
        self.inputs = {
            j: transport.subscribe_latest(s, keys.state_key(o.fleet, j), INBOX_PER_NEIGHBOUR)
            for j in shell.s.in_neighbours
        }
        # the tokens tell a lost in-neighbour from a late one, and an ended receiver from a
        # silent link (common.link.send_rate)
        self.liveliness = (
            transport.poll_liveliness(s, keys.alive_key(o.fleet, "*"))
            if shell.s.in_neighbours or o.out_neighbours else None
        )
        pres = shell.presence
        self.presences = {
            j: transport.subscribe_latest(s, keys.presence_key(o.fleet, j), PRESENCE_RING)
            for j in (() if pres is None else pres.heard)
        }
        self.sensed_step: dict[int, int] = {}  # per vessel, the instant last sensed
        shell.subs += [*self.inputs.values(), self.liveliness, *self.presences.values()]
        self.tokens = {j: float(RATE_BURST) for j in shell.s.in_neighbours}
        self.hearings = {j: Hearing() for j in shell.s.in_neighbours}
        self.report_pubs = {
            j: transport.declare_state_publisher(s, keys.hears_key(o.fleet, o.vessel, j))
            for j in shell.s.in_neighbours
        }
        self.reports = {
            r: transport.subscribe_latest(s, keys.hears_key(o.fleet, r, o.vessel), REPORT_RING)
            for r in o.out_neighbours
        }
        shell.subs += list(self.reports.values())
        self.rate = SendRate(o.dt, o.out_neighbours,
                             *rate_bounds(o.dt, o.lost_after_s, o.max_kbit_s))
        self.report_every = max(1, round(REPORT_EVERY_S / o.dt))
        self.progress_every = max(1, round(PROGRESS_EVERY_S / o.dt))
        self.alive: set[int] = set()
        self.statuses: dict[int, str] = {}
        self.telemetry: list[bytes] = []
        self.last: StateMessage | None = None
        self.start = 0.0  # the run's start on the wall clock, once known
        # the fleet's time (the launcher's clock); its threads, made here, block SIGCONT as
        # Zenoh's do (agents.process): the main thread must take it
        unblocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGCONT})
        try:
            self.clock = FleetClock(s, o.fleet, o.vessel)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, unblocked)
        shell.clock_stats = self.clock.stats

    # -- receiving -------------------------------------------------------------------------

    def _take(self, step: int, now: float, wall: float) -> None:
        """Everything that arrived since the last step, as of the step at `now`."""
        sh = self.sh
        for j, sub in self.inputs.items():
            payloads = transport.take_payloads(sub)
            tokens = min(float(RATE_BURST), self.tokens[j] + RATE_PER_STEP)
            allowed = int(tokens)
            if len(payloads) > allowed:
                sh.reject(j, "rate", len(payloads) - allowed)
                payloads = payloads[len(payloads) - allowed:] if allowed else []
            self.tokens[j] = tokens - len(payloads)
            dt = sh.o.dt
            for payload in payloads:
                try:
                    m, period, seq = decode_compact(payload, dt)
                except MessageError as exc:
                    sh.dropped("state", exc, j)
                    continue
                if m.vessel != j:
                    sh.dropped("state", MessageError(
                        f"a message of another vessel on vessel {j}'s key"), j, "wrong_vessel")
                    continue
                sh.received_from[j] = sh.received_from.get(j, 0) + 1
                if clock_problem(m, self.start, dt, wall) is not None:
                    sh.bad += 1
                    sh.reject(j, "clock")
                    continue
                if sh.receive(j, m, now, (period - 1) * dt) is None:
                    # what the link carried, late or repeated copies too; a message the view
                    # rejects as implausible (forged, or off the clock) must not move the
                    # sender's rate (its quickest delay, its sequence)
                    self.hearings[j].heard(seq, m.sent_wall, wall, len(payload))
                    sh.heard[j].add(m.step)
                    sh.heard_bytes[j] = sh.heard_bytes.get(j, 0) + len(payload)
        self._take_presences(step)
        if step % LIVELINESS_EVERY == 0:
            self._take_liveliness()
        if step % self.report_every == 0:
            self._exchange_reports(now, wall)

    def _exchange_reports(self, now: float, wall: float) -> None:
        """Tell each in-neighbour what this vessel heard of it; hear what the out-neighbours
        heard of this one, and set the send rate from it (common.link.send_rate)."""
        for j, hearing in self.hearings.items():
            report = hearing.report(wall)
            if report is not None:
                self.report_pubs[j].put(encode_report(report))
        for r, sub in self.reports.items():
            for payload in transport.take_payloads(sub):
                try:
                    self.rate.hear(r, decode_report(payload), wall)
                except ValueError as exc:
                    self.sh.dropped("link report", MessageError(str(exc)))
        rates = self.sh.rates
        if round(self.rate.update(wall, self.alive), 2) != (rates[-1][1] if rates else None):
            rates.append((round(now, 3), round(self.rate.rate, 2)))

    def _take_presences(self, step: int) -> None:
        """Sense every presence that arrived since the last step and is newer than the last
        one sensed of its vessel."""
        pres = self.sh.presence
        for j, sub in self.presences.items():
            assert pres is not None
            for payload in transport.take_payloads(sub):
                p = pres.take(j, payload, step, AHEAD_STEPS)
                if p is not None and p.step > self.sensed_step.get(j, -1):
                    self.sensed_step[j] = p.step
                    pres.sense(p)

    # -- recording -------------------------------------------------------------------------

    def _publish(self, msg: StateMessage) -> None:
        """Log the step's message; send it if the rate says so."""
        self._record(msg)
        if self.rate.due():
            sh = self.sh
            payload = encode_compact(msg, self.rate.period, len(sh.sent))
            sh.state_pub.put(payload)
            sh.sent.add(msg.step)
            sh.sent_bytes += len(payload)

    def _record(self, msg: StateMessage) -> bytes:
        """Log a step's message and queue it for the observers."""
        data = self.sh.record(msg)
        self.telemetry.append(data)
        if len(self.telemetry) >= TELEMETRY_EVERY:
            self._send_telemetry()
        self.last = msg
        return data

    def _send_telemetry(self) -> None:
        if self.telemetry:
            self.sh.telemetry_pub.put(encode_batch(self.telemetry))
            self.telemetry = []

    def _carry(self, step: int, down: bool) -> int:
        """Record the steps from the last one to `step` as the plant went through them: with no
        thrust (down) or with the last command held (late); carry on at `step`."""
        sh, last = self.sh, self.last
        assert last is not None
        step = min(step, sh.last_step + 1)  # none past the run's end, or an abort's step
        rows = sh.s.resume(last, step) if down else sh.s.hold_over(last, step)
        for m in rows:
            self._record(m)
        if down:
            sh.down_steps += len(rows)
        else:
            sh.late_steps += len(rows)
            sh.deadline_misses += len(rows)
        return step

    def _resume(self, start: float) -> int:
        """After a crash: the last message in this vessel's own log is its durable state."""
        o = self.sh.o
        mine = read_log(o.out, o.vessel)
        if not mine:
            return 0
        self.last = mine[-1]
        now_step = int((self.clock.now() - start - o.phase) / o.dt) + 1
        print(f"vessel {o.vessel}: resuming from step {self.last.step} at step {now_step}",
              file=sys.stderr)
        return self._carry(now_step, down=True)

    # -- the loop --------------------------------------------------------------------------

    def _note_statuses(self, now: float) -> None:
        """Record every change of an in-neighbour's status (the view's, as of this step)."""
        view = getattr(self.sh.s, "view", None)
        if view is None or view.statuses == self.statuses:
            return
        for j, st in view.statuses.items():
            if self.statuses.get(j) != st:
                self.sh.events.append({"neighbour": j, "status": st, "t": round(now, 4)})
        self.statuses = view.statuses

    def _ages(self, wall: float) -> tuple[tuple[int, float], ...]:
        """Age on the wall clock of each in-neighbour message the step used."""
        view = getattr(self.sh.s, "view", None)
        if view is None:
            return ()
        out = []
        for j in self.sh.s.in_neighbours:
            newest = view.links[j].newest
            if newest is not None and self.statuses.get(j) != LOST:
                age = wall - newest.sent_wall
                self.sh.ages[j].add(age)
                out.append((j, age))
        return tuple(out)

    def _ready(self) -> bool:
        """Whether the vessel may say it is ready: its in-neighbours' links are up and it knows
        the coordinator's clock (or has waited for it long enough: agents.clock_sync)."""
        return self._neighbours_up() and self.clock.ready()

    def _neighbours_up(self) -> bool:
        """Whether every in-neighbour's liveliness token has reached this vessel: their link
        (direct in peer mode, through the router in router mode) is up."""
        self._take_liveliness()
        return self.alive >= set(self.sh.s.in_neighbours)

    def _take_liveliness(self) -> None:
        if self.liveliness is not None:
            for key, up in transport.take_liveliness(self.liveliness):
                (self.alive.add if up else self.alive.discard)(keys.vessel_of(key))

    def run(self) -> None:
        sh, o = self.sh, self.sh.o
        start = self.start = sh.wait_start(ready=self._ready)
        base = start + o.phase
        k = self._resume(start) if o.resume else 0
        # when the previous step began, on this host's clock (Stop.continued_at's): a SIGCONT
        # since, a stop since
        previous = time.time()
        while k <= sh.last_step:
            due = base + k * o.dt
            pause = due - self.clock.now()
            if pause > 0:
                time.sleep(pause)
            own = time.time()
            wall = self.clock.fleet(own)  # the step's instant on the fleet's time
            behind = int((wall - base) / o.dt) - k
            if behind > 0 and self.last is not None:
                # whole periods late: the steps missed are history, the step due now is not
                sh.worst_overrun = max(sh.worst_overrun, wall - (due + o.dt))
                continued = sh.stop.continued_at
                stopped = continued is not None and continued > previous
                down = stopped and behind * o.dt > o.down_after_s
                k = self._carry(k + behind, down)
                if k > sh.last_step:
                    break
                due = base + k * o.dt
            previous = own
            self.clock.stepping = True
            now = k * o.dt
            self._take(k, now, wall)
            if sh.presence is not None:
                sh.presence.before_step(k)
            msg = sh.s.step(k, now, wall, self.alive)
            self._note_statuses(now)
            msg = StateMessage(*msg[:10], RuntimeInfo(sh.deadline_misses, self._ages(wall),
                                                      self.rate.rate))
            self._publish(msg)
            if k < sh.last_step:
                sh.s.advance(msg)
                sh.between(k)  # may end the run sooner (an abort)
            if k % self.progress_every == 0 or k == sh.last_step:
                sh.report(k)
            overrun = self.clock.now() - (due + o.dt)
            if overrun > 0:
                sh.deadline_misses += 1
                sh.worst_overrun = max(sh.worst_overrun, overrun)
            k += 1
        self._send_telemetry()


def run_realtime(shell: Shell) -> None:
    Realtime(shell).run()
