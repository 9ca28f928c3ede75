"""How far a vessel's clock is from the coordinator's, and the time base a realtime vessel
steps on (pure).

A realtime fleet steps on one schedule, from the start time the coordinating launcher sends,
in the launcher's clock (agents.realtime). A host whose clock disagrees with the coordinator's
by s steps s early or late: its in-neighbours' messages reach it s older or younger than its
own step says, and its receivers see its steps s ahead or behind their own. What the schedule
tolerates between two clocks is AHEAD_STEPS steps (common.link.plausibility): a receiver more
than that behind its sender rejects the sender's messages as "future". Two hosts each within
half of it of the coordinator are within it of each other: ``tolerance_s``.

Each vessel measures its clock against the coordinator's by an NTP exchange (four timestamps:
t1 the vessel sends, t2 the coordinator receives, t3 it replies, t4 the vessel receives; an
``Exchange``). Each exchange gives an offset (coordinator minus vessel) and a round trip; the
true offset lies within half the round trip of the measured one, whatever the two one-way
delays are. ``estimate`` keeps the exchanges of the smallest round trips (the min-delay filter:
the others waited in a queue, one way or both) and fits a line through them, offset and drift.

``TimeBase`` is the correction a vessel applies: the smallest one the measurement allows (the
point of [offset - uncertainty, offset + uncertainty] nearest 0, so that a link whose two ways
differ, which no exchange can tell from an offset, moves no vessel that is not off), within
MAX_CORRECTION_S, applied whole the first time (if the vessel does not step yet) and slewed at
most MAX_SLEW after. A forged or delayed reply therefore moves a vessel's time base by at most
MAX_CORRECTION_S in all, and by at most MAX_SLEW per second once the vessel steps or has its
first estimate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from flotilla.common.link.plausibility import AHEAD_STEPS, CLOCK_SKEW_S
from flotilla.common.wire.clock import ClockReport

# The most a vessel shifts its time base: as far as a receiver already accepts a sender's clock
# to be off (plausibility.CLOCK_SKEW_S), so that no reply, honest or forged, makes a vessel's
# clock worse than what its receivers take. A host further off is corrected this far and warned
# of; the rest is a skew the schedule does not tolerate (docs/real-links.md, "Clocks").
MAX_CORRECTION_S = CLOCK_SKEW_S
# How fast the correction may change once applied (s per s): 5 ms per second, fifty times the
# drift of a poor quartz (100 ppm) and 50 us in a 10 ms step, so a step is never skipped or
# repeated for a correction.
MAX_SLEW = 5e-3
MAX_ROUND_TRIP_S = 1.0  # an exchange slower than this bounds nothing worth correcting
KEEP = 32  # the newest exchanges an estimate is made from
# the min-delay filter: the exchanges whose round trip is within this of the smallest
DELAY_MARGIN_S = 0.5e-3
DELAY_MARGIN = 0.5  # ... or within half of it, where the smallest is larger
DRIFT_SPAN_S = 10.0  # the drift is fitted over exchanges this far apart at least (else 0)


def tolerance_s(dt: float) -> float:
    """How far a host's clock may be from the coordinator's with no correction (s): half of
    AHEAD_STEPS steps, so that two such hosts are within AHEAD_STEPS steps of each other and
    no receiver rejects its sender's messages as "future" (25 ms at dt = 10 ms)."""
    return AHEAD_STEPS * dt / 2.0


@dataclass(frozen=True, slots=True)
class Exchange:
    """One NTP exchange: t1 and t4 on the vessel's clock, t2 and t3 on the coordinator's."""

    t1: float  # the request left the vessel
    t2: float  # it reached the coordinator
    t3: float  # the reply left the coordinator
    t4: float  # the reply reached the vessel

    @property
    def offset(self) -> float:
        """Coordinator minus vessel (s), exact when both ways take as long."""
        return ((self.t2 - self.t1) + (self.t3 - self.t4)) / 2.0

    @property
    def round_trip(self) -> float:
        """Time on the network, both ways (s): the coordinator's hold taken out."""
        return (self.t4 - self.t1) - (self.t3 - self.t2)

    @property
    def at(self) -> float:
        """The middle of the exchange on the vessel's clock."""
        return (self.t1 + self.t4) / 2.0


def exchange_problem(e: Exchange) -> str | None:
    """Why `e` cannot be an exchange that took place, or None: a time not finite, a reply before
    the request (on the vessel's clock) or before it reached the coordinator, a negative round
    trip or one above MAX_ROUND_TRIP_S."""
    if not all(math.isfinite(t) for t in (e.t1, e.t2, e.t3, e.t4)):
        return "a time is not finite"
    if e.t4 < e.t1 or e.t3 < e.t2:
        return "a reply before its request"
    if not 0.0 <= e.round_trip <= MAX_ROUND_TRIP_S:
        return f"round trip {e.round_trip * 1e3:.1f} ms outside [0, {MAX_ROUND_TRIP_S:g}] s"
    return None


@dataclass(frozen=True, slots=True)
class Estimate:
    """The coordinator's clock minus the vessel's: `offset` at vessel time `at`, changing by
    `drift` seconds per second; the true offset is within `uncertainty` of it (half the smallest
    round trip: NTP's bound, whatever the asymmetry); from `exchanges` exchanges, `used` of them
    in the fit."""

    offset: float
    uncertainty: float
    drift: float
    at: float
    exchanges: int
    used: int

    def offset_at(self, t: float) -> float:
        """The offset at vessel time `t`, the drift extrapolated."""
        return self.offset + self.drift * (t - self.at)


def good_exchanges(exchanges: Sequence[Exchange]) -> list[Exchange]:
    """The min-delay filter: the exchanges whose round trip is within DELAY_MARGIN_S, or
    DELAY_MARGIN of itself, of the smallest (the others waited somewhere, and their offsets err
    by up to half the wait)."""
    if not exchanges:
        return []
    best = min(e.round_trip for e in exchanges)
    limit = best + max(DELAY_MARGIN_S, DELAY_MARGIN * best)
    return [e for e in exchanges if e.round_trip <= limit]


def estimate(exchanges: Sequence[Exchange]) -> Estimate | None:
    """The offset and drift from the newest KEEP exchanges (each one checked by
    exchange_problem first); None without any.

    Through the good exchanges (good_exchanges) a least-squares line, offset against the
    exchanges' vessel times, where they span DRIFT_SPAN_S at least; else their mean offset, no
    drift. The estimate is given at the newest good exchange."""
    recent = list(exchanges)[-KEEP:]
    good = good_exchanges(recent)
    if not good:
        return None
    ts = [e.at for e in good]
    offsets = [e.offset for e in good]
    t_mean = sum(ts) / len(ts)
    o_mean = sum(offsets) / len(offsets)
    drift = 0.0
    if max(ts) - min(ts) >= DRIFT_SPAN_S and len(good) >= 3:
        sxx = sum((t - t_mean) ** 2 for t in ts)
        sxy = sum((t - t_mean) * (o - o_mean) for t, o in zip(ts, offsets, strict=True))
        drift = sxy / sxx
    at = max(ts)
    return Estimate(
        offset=o_mean + drift * (at - t_mean),
        uncertainty=min(e.round_trip for e in good) / 2.0,
        drift=drift,
        at=at,
        exchanges=len(recent),
        used=len(good),
    )


def smallest_correction(offset: float, uncertainty: float) -> float:
    """The point of [offset - uncertainty, offset + uncertainty] nearest 0: the least a vessel
    must shift its clock by for the measurement to hold, within +-MAX_CORRECTION_S."""
    c = math.copysign(max(0.0, abs(offset) - uncertainty), offset)
    return min(MAX_CORRECTION_S, max(-MAX_CORRECTION_S, c))


@dataclass
class TimeBase:
    """The correction a vessel adds to its own clock to step on the coordinator's.

    ``correct`` False: the vessel measures its clock but steps on its own (the correction stays
    0). The first estimate's correction is applied whole if it comes before the vessel steps;
    every later one, and a first one that comes once the vessel steps on its own clock (it
    waited for one in vain: agents.clock_sync), is approached at MAX_SLEW at most, from the
    vessel time of the last update: a running schedule never jumps."""

    correct: bool = True
    correction: float = 0.0  # s, added to the vessel's clock
    updated_at: float | None = None  # vessel time of the last update; None: no estimate yet
    lowest: float = math.inf  # the least and the most correction applied
    highest: float = -math.inf

    def update(self, own: float, est: Estimate | None, stepping: bool = False) -> float:
        """The correction at vessel time `own` given the latest estimate (None: none yet),
        `stepping` once the vessel's schedule runs."""
        if not self.correct:
            return self.correction
        if est is None:
            if stepping and self.updated_at is None:
                self.updated_at = own  # stepping uncorrected from here: slew from 0
            return self.correction
        target = smallest_correction(est.offset_at(own), est.uncertainty)
        if self.updated_at is None:
            self.correction = target
        else:
            room = MAX_SLEW * max(0.0, own - self.updated_at)
            self.correction += min(room, max(-room, target - self.correction))
        self.updated_at = own
        self.lowest = min(self.lowest, self.correction)
        self.highest = max(self.highest, self.correction)
        return self.correction


def warning(vessel: int, r: ClockReport, dt: float) -> str | None:
    """What a vessel's clock report calls for, or None: an offset measured beyond what the
    schedule tolerates (tolerance_s), corrected, or known too loosely to be (its uncertainty
    beyond the tolerance too: a slow link, or one whose two ways differ), or beyond
    MAX_CORRECTION_S. An offset measured within the tolerance calls for nothing, however
    loosely known: nothing says that clock is off."""
    tol = tolerance_s(dt)
    ms = 1e3
    side = "ahead of" if r.offset < 0 else "behind"
    said = (f"vessel {vessel}'s clock is {abs(r.offset) * ms:.1f} ms {side} the coordinator's "
            f"(+- {r.uncertainty * ms:.1f} ms)")
    why = (f"more than the {tol * ms:.0f} ms the realtime schedule tolerates between a host's "
           f"clock and the coordinator's (half of {AHEAD_STEPS} steps: further apart, a "
           "receiver rejects its sender's messages as future)")
    residual = abs(r.offset - r.correction)
    if abs(r.offset) > MAX_CORRECTION_S + tol:
        return (f"{said}: {why}; corrected by {abs(r.correction) * ms:.0f} ms at most "
                f"({MAX_CORRECTION_S * ms:.0f} ms, what a receiver accepts of a sender's "
                f"clock): {residual * ms:.0f} ms remain, and its links will reject messages; "
                "synchronise the hosts' clocks (chrony, docs/several-machines.md)")
    if abs(r.offset) > tol and r.uncertainty > tol:
        return (f"{said}: known too loosely to be corrected within the {tol * ms:.0f} ms the "
                "schedule tolerates (the round trip to the coordinator is "
                f"{2 * r.uncertainty * ms:.0f} ms), so corrected by what is certain only, "
                f"{abs(r.correction) * ms:.1f} ms; synchronise the hosts' clocks")
    if abs(r.offset) > tol:
        corrected = ("it steps on the coordinator's clock, corrected to "
                     f"{residual * ms:.1f} ms" if abs(r.correction) > 0 else
                     "it steps on its own clock, uncorrected")
        return f"{said}: {why}; {corrected}; synchronise the hosts' clocks (chrony)"
    return None
