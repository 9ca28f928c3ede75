"""How often a realtime vessel sends its state: as often as its step when the links carry it,
less when they are full, never more than the link's budget allows (pure).

What the code sees. Each receiver keeps a window on each in-neighbour (:class:`Hearing`): how
many of the messages sent arrived (the compact message's sequence number says how many were
sent), their bytes, and how long they took beyond the quickest so far (the one-way delay less
its running minimum, so that the two clocks' offset drops out: the queue the messages met; the
median of the period's, so that one late step of the receiver is not read as a queue). Every
REPORT_EVERY_S it tells the sender (a :class:`LinkReport`). The sender (:class:`SendRate`) takes
the worst of its receivers' reports:

- a queue above QUEUE_FULL_S (a thin link: its queue fills before it drops; below it, what
  a few datagrams bunched on a 64 kbit/s link wait for each other), or a period in which none
  of SEVERAL messages sent arrived, is a link carrying less than is offered: the rate is cut to
  DECREASE of itself and to at most DRAIN of what that receiver was delivered, so that the
  queue drains; at most every other report period, so that the queue the last cut left has
  time to drain before it is read again;
- a receiver silent for SILENT_S is a link that carries nothing (cut, or so full that the
  reports are lost): the same cut; a receiver whose process has ended (its alive token gone)
  is not waited for;
- a period without a report from every receiver that is up keeps the rate as it is: growth
  is paid for by reports, as TCP's window by ACKs. At the start the first messages take a
  while to arrive (the sessions' handshakes): a rate grown on the clock alone had overrun a
  thin link before its first report came back, and stalled a QUIC connection for seconds;
- otherwise the rate grows: by half of itself per report until the first cut (a slow start
  from min_hz, as TCP's: a sender that began at its step rate on a thin link would fill the
  link's queues with seconds of samples before the first report), and again after a
  silence; after a queue, by INCREASE_HZ: an increase of 8 Hz a second, a fraction of what
  a 64 kbit/s link carries (rate_bounds), so that a sender probes a thin link's limit over
  seconds rather than overrun it every report; and by a quarter of that within a
  factor PLATEAU either side of the rate at which its link last filled (as CUBIC lingers near
  its last window).

Loss alone does not lower the rate. Independent loss (a fade, interference) takes the same
share of any rate: sending less then only makes the newest state older (its expected age grows
as the period over the share delivered). A link that is lossy because it is full shows a queue
first, and that is what the rate answers.

The rate stays within [min_hz, cap_hz]: cap_hz is the step rate, or less where a budget
`max_kbit_s` per link says so (on-air bytes: the message and WIRE_OVERHEAD_BYTES per datagram);
min_hz is MESSAGES_PER_LOST messages per lost_after_s, so that a receiver never takes a slow
sender for a lost one. Between messages the receiver predicts the sender forward by its age
(common.link.neighbours): the rate trades age for bytes, and the prediction is what makes the
trade cheap. A forged report can lower a vessel's rate to min_hz, never stop it or raise it.
"""

from __future__ import annotations

import math
import statistics
import struct
from collections.abc import Set
from typing import NamedTuple

from flotilla.common.wire.compact import COMPACT_BYTES

REPORT_EVERY_S = 0.25
QUEUE_FULL_S = 0.05
SILENT_S = 1.0
SEVERAL = 4  # messages sent in a report period: that none arrived then says the link is full
DECREASE = 0.7
DRAIN = 0.85
SLOW_START = 1.5
INCREASE_HZ = 2.0
PLATEAU = 0.9  # within this factor of the rate the link last filled at: a quarter of INCREASE_HZ
MESSAGES_PER_LOST = 4
# IPv4 (20) + UDP (8) + a QUIC short header and its AEAD tag (about 30) + Zenoh's frame, key
# id and QoS (about 20): measured on the lab's links in docs/real-links.md
WIRE_OVERHEAD_BYTES = 80
# The delay's minimum forgets this fast (s per s): faster than the two clocks can move apart,
# each slewed by its clock sync at up to 5 ms a second (common.network.clock.MAX_SLEW), so that
# a correction is not read as a growing queue. A queue that stood still for seconds would fade
# from the reports as fast; a link's queue does not stand: each cut drains it, and the drained
# link's delay is the minimum again.
BASE_RISE_S_PER_S = 1e-2


class LinkReport(NamedTuple):
    """What a receiver heard of one sender in a report period."""

    received: int  # messages that arrived
    sent: int  # messages the sender sent in the period, by their sequence numbers
    queue_s: float  # the median delay beyond the running minimum
    bytes: int  # their payload bytes

    @property
    def loss(self) -> float:
        return 0.0 if self.sent <= 0 else max(0.0, 1.0 - self.received / self.sent)


_REPORT = struct.Struct("<BIIfI")
REPORT_VERSION = 1


def encode_report(r: LinkReport) -> bytes:
    return _REPORT.pack(REPORT_VERSION, r.received, r.sent, r.queue_s, r.bytes)


def decode_report(data: bytes) -> LinkReport:
    """A report, or ValueError naming what is wrong with it."""
    if len(data) != _REPORT.size:
        raise ValueError(f"a link report has {_REPORT.size} bytes, not {len(data)}")
    version, received, sent, queue, nbytes = _REPORT.unpack(data)
    if version != REPORT_VERSION:
        raise ValueError(f"link report version {version}, expected {REPORT_VERSION}")
    if not (math.isfinite(queue) and queue >= 0.0):
        raise ValueError(f"link report queue {queue!r}: not a delay")
    return LinkReport(received, sent, queue, nbytes)


class Hearing:
    """A receiver's window on one sender's messages (see the module docstring)."""

    def __init__(self) -> None:
        self.base = math.inf  # the quickest one-way delay so far (clock offset included)
        self.base_at = 0.0
        self.last_seq: int | None = None  # the newest sequence number heard
        self.reported_seq: int | None = None  # ... at the last report
        self.received = 0
        self.bytes = 0
        self.delays: list[float] = []  # the window's one-way delays

    def heard(self, seq: int, sent_wall: float, arrived_wall: float, nbytes: int) -> None:
        delay = arrived_wall - sent_wall
        if delay < self.base:
            self.base, self.base_at = delay, arrived_wall
        self.delays.append(delay)
        self.received += 1
        self.bytes += nbytes
        if self.last_seq is None or seq > self.last_seq:
            self.last_seq = seq

    def report(self, now_wall: float) -> LinkReport | None:
        """The window's report, and a new window; None before the first message."""
        if self.last_seq is None:
            return None
        first = self.reported_seq if self.reported_seq is not None else -1
        queue = 0.0 if not self.delays else max(0.0, statistics.median(self.delays) - self.base)
        r = LinkReport(self.received, self.last_seq - first, queue, self.bytes)
        self.reported_seq = self.last_seq
        self.received, self.bytes, self.delays = 0, 0, []
        # the minimum rises slowly, so that a drifting clock is not read as a growing queue
        self.base += BASE_RISE_S_PER_S * max(0.0, now_wall - self.base_at)
        self.base_at = now_wall
        return r


def rate_bounds(dt: float, lost_after_s: float, max_kbit_s: float | None) -> tuple[float, float]:
    """(min_hz, cap_hz) of a sender stepping at dt whose receivers take it for lost after
    lost_after_s, on links of max_kbit_s each (None: no budget)."""
    step_hz = 1.0 / dt
    cap = step_hz
    if max_kbit_s is not None:
        cap = min(cap, max_kbit_s * 125.0 / on_air_bytes())
    floor = min(step_hz, MESSAGES_PER_LOST / lost_after_s)
    return floor, max(floor, cap)


def floor_kbit_s(lost_after_s: float) -> float:
    """The least a link budget may be: the slowest rate (MESSAGES_PER_LOST per lost_after_s)
    of compact messages on the air."""
    return MESSAGES_PER_LOST / lost_after_s * on_air_bytes() / 125.0


def budget_problem(max_kbit_s: float, lost_after_s: float) -> str | None:
    """Why a link budget cannot carry a state stream its receivers keep for alive, or None."""
    floor = floor_kbit_s(lost_after_s)
    if max_kbit_s < floor:
        return (f"{max_kbit_s:g} kbit/s is below the {floor:.1f} kbit/s of "
                f"{MESSAGES_PER_LOST} state messages per lost_after_s ({lost_after_s:g} s), "
                "the slowest a receiver takes for alive")
    return None


def on_air_bytes() -> int:
    """What one compact state message costs a link, headers included."""
    return COMPACT_BYTES + WIRE_OVERHEAD_BYTES


class SendRate:
    """A sender's rate (Hz) and which steps it sends (see the module docstring)."""

    def __init__(self, dt: float, receivers: tuple[int, ...], min_hz: float,
                 cap_hz: float) -> None:
        self.dt = dt
        self.min_hz, self.cap_hz = min_hz, cap_hz
        self.rate = min_hz
        self.probing = True  # no cut yet: the slow start
        self.peak = math.inf  # the rate at which the link last filled
        self.credit = 1.0  # the first step is sent
        self.heard_at = {r: math.nan for r in receivers}  # nan: not yet (the start)
        self.latest: dict[int, LinkReport] = {}
        self.cut_at = -math.inf
        self.started = math.nan

    @property
    def period(self) -> int:
        """Steps between two messages at the current rate, as the receivers are told it: 1
        only at the step rate, so that a receiver predicts every message of a sender that
        skips any (a sender at 95 Hz said 1, and its receivers switched between using its
        messages as they are and predicting them: a jump of the message's age times its speed,
        which the sliding law turned into chatter)."""
        return max(1, math.ceil(1.0 / (self.rate * self.dt) - 1e-9))

    def due(self) -> bool:
        """Whether this step's message goes out (called once per step)."""
        send = self.credit >= 1.0 - 1e-9
        if send:
            self.credit -= 1.0
        self.credit += self.rate * self.dt  # below 2: a step adds at most one message's worth
        return send

    def hear(self, receiver: int, report: LinkReport, now: float) -> None:
        if receiver in self.heard_at:
            self.heard_at[receiver] = now
            self.latest[receiver] = report

    def update(self, now: float, alive: Set[int] | None = None) -> float:
        """The rate after a report period ending at `now` (wall clock, s). A receiver not in
        `alive` (its token went away: its process ended) is silent for want of a process, not
        of a link: it does not cut the rate the others get (None: every receiver is up)."""
        if math.isnan(self.started):
            self.started = now
        # nothing arrived: a sign only where several were sent (at the floor, two a period,
        # both lost to a fade is no queue)
        expected = self.rate * REPORT_EVERY_S
        full = [r for r in self.latest.values()
                if r.queue_s > QUEUE_FULL_S or (r.received == 0 and expected >= SEVERAL)]
        silent = any(
            now - (self.started if math.isnan(at) else at) > SILENT_S
            for r, at in self.heard_at.items() if alive is None or r in alive
        )
        live = [r for r in self.heard_at if alive is None or r in alive]
        unheard = any(r not in self.latest for r in live)
        self.latest = {}
        if full or silent:
            if now - self.cut_at >= REPORT_EVERY_S * 1.5:
                delivered = min((r.received / REPORT_EVERY_S for r in full), default=math.inf)
                if full:
                    self.peak = self.rate
                self.rate = max(self.min_hz, min(self.rate * DECREASE, DRAIN * delivered))
                self.cut_at = now
                # a queue: probe up slowly from here; silence (a cut): from here, but as at the
                # start, since what the link carries once back is unknown
                self.probing = bool(silent and not full)
        elif unheard:
            pass  # no word from a receiver this period: nothing says its link carried more
        elif self.probing:
            self.rate = min(self.cap_hz, self.rate * SLOW_START)
        else:
            near = PLATEAU * self.peak < self.rate + INCREASE_HZ <= self.peak / PLATEAU
            self.rate = min(self.cap_hz, self.rate + INCREASE_HZ * (0.25 if near else 1.0))
        return self.rate
