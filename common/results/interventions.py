"""The safety filter's interventions: how often, for how long and for which contact each
follower's filter (common.safety.filter) changed its formation controller's inputs.

What it sees: a run's columns (common.results.record). Every follower message's diagnostics
carry the filter's status (0 passed on, 1 active, 2 fallback: its program had no solution and
a relaxed one was solved) and the contact whose constraint bound (a vessel's id, the leader's
0 included; obstacle k as -1 - k; NO_CONTACT where none did: the vessel's own way or input
limits alone; meaningless where the status is 0). A message is active where its status is
above 0; an intervention is a run of a vessel's consecutive active messages (a message
missing from the record neither ends nor begins one); a vessel's time active is its active
messages times dt, and per contact the active messages whose constraint was that contact's
(an active message of NO_CONTACT counts for none).

Fed a block of steps at a time, in step order (InterventionTracker.add), so that a run's
diagnostics are never all held; the result does not depend on how the steps are cut. Pure:
numpy, no I/O.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from flotilla.common.results.record import DIAGNOSTICS, NO_LAW, RunRecord
from flotilla.common.safety.filter import FALLBACK, NO_CONTACT, PASS
from flotilla.common.safety.sensing import OBSTACLE

STATUS = DIAGNOSTICS.index("safety_status")
CONTACT = DIAGNOSTICS.index("safety_contact")
IDENTS = 2.0**31  # a contact's ident is within +-this


def contact_name(vessel: int, contact: int) -> str:
    """A contact as `vessel` saw it: "1-2" (vessel 1's contact 2), "obstacle 0"."""
    if contact < 0:
        return f"obstacle {OBSTACLE - contact}"
    return f"{vessel}-{contact}"


def seen_by(vessel: int, contact: int) -> str:
    """A contact and the vessel that saw it, in a list of the fleet's: "1-2", "3-obstacle 0"."""
    name = contact_name(vessel, contact)
    return name if contact >= 0 else f"{vessel}-{name}"


class FilterCounts(NamedTuple):
    """Of a vessel's (or the fleet's) messages: those with the filter's status, those active,
    the interventions (runs of active messages), the fallback messages."""

    steps: int = 0
    active_steps: int = 0
    interventions: int = 0
    fallback_steps: int = 0

    @property
    def active_fraction(self) -> float:
        return self.active_steps / self.steps if self.steps else 0.0


@dataclass(frozen=True, slots=True)
class VesselInterventions:
    """One follower's filter over the run: its counts, and per contact the active messages
    whose binding constraint was that contact's (most first, then by ident)."""

    vessel: int
    counts: FilterCounts
    contacts: tuple[tuple[int, int], ...]  # (contact ident, active steps)


@dataclass(frozen=True, slots=True)
class Interventions:
    """Every follower's filter over the run (those with the filter's status in some message),
    and the fleet's totals."""

    dt: float
    vessels: tuple[VesselInterventions, ...]

    @property
    def counts(self) -> FilterCounts:
        """The fleet's: the sums of its vessels' (steps: vessel-steps)."""
        if not self.vessels:
            return FilterCounts()
        return FilterCounts._make(map(sum, zip(*(v.counts for v in self.vessels), strict=True)))

    def contacts(self) -> list[tuple[int, int, int]]:
        """(vessel, contact ident, active steps) of every vessel's contacts, most first (then
        by vessel, then by contact)."""
        out = [(v.vessel, c, n) for v in self.vessels for c, n in v.contacts]
        return sorted(out, key=lambda x: (-x[2], x[0], x[1]))


class InterventionTracker:
    """The interventions of `vessels`' filters, fed records of consecutive steps in step
    order (add); result() at any point is that of the steps given so far."""

    def __init__(self, vessels: Sequence[int], dt: float) -> None:
        self.vessels = tuple(vessels)
        self.dt = dt
        nv = len(self.vessels)
        self._steps = np.zeros(nv, dtype=np.int64)
        self._active = np.zeros(nv, dtype=np.int64)
        self._runs = np.zeros(nv, dtype=np.int64)
        self._fallback = np.zeros(nv, dtype=np.int64)
        self._last_active = np.zeros(nv, dtype=bool)  # each vessel's last message given
        self._contacts: Counter[tuple[int, int]] = Counter()  # (column, ident) -> steps

    def add(self, record: RunRecord) -> None:
        if record.vessels != self.vessels:
            raise ValueError(f"record of vessels {record.vessels}, expected {self.vessels}")
        if len(record.steps) == 0:
            return
        status = record.diagnostics[:, :, STATUS]
        has = record.present & (record.law != NO_LAW) & np.isfinite(status)
        active = has & (status > PASS)
        latest = _latest_rows(has)
        before = np.vstack([np.full((1, len(self.vessels)), -1), latest[:-1]])
        # whether each message's predecessor (its vessel's, the blocks before included) was
        previous = _active_at(active, before, self._last_active)
        self._steps += has.sum(axis=0)
        self._active += active.sum(axis=0)
        self._runs += (active & ~previous).sum(axis=0)
        self._fallback += (has & (status >= FALLBACK)).sum(axis=0)
        self._last_active = _active_at(active, latest[-1], self._last_active)
        r, c = np.nonzero(active)
        ident = record.diagnostics[r, c, CONTACT]
        # a float of the message's: NaN names no contact, nor NO_CONTACT (the filter bound
        # the vessel's own way or limits alone)
        known = (np.abs(ident) < IDENTS) & (ident != NO_CONTACT)
        if known.any():
            pairs = np.stack([c[known], np.rint(ident[known]).astype(np.int64)])
            keys, counts = np.unique(pairs, axis=1, return_counts=True)
            self._contacts.update(
                {(int(k[0]), int(k[1])): int(n)
                 for k, n in zip(keys.T.tolist(), counts.tolist(), strict=True)}
            )

    def result(self) -> Interventions:
        per_column: dict[int, list[tuple[int, int]]] = {}
        for (col, ident), n in self._contacts.items():
            per_column.setdefault(col, []).append((ident, n))
        vessels = tuple(
            VesselInterventions(
                v,
                FilterCounts(int(self._steps[c]), int(self._active[c]), int(self._runs[c]),
                             int(self._fallback[c])),
                tuple(sorted(per_column.get(c, []), key=lambda x: (-x[1], x[0]))),
            )
            for c, v in enumerate(self.vessels)
            if self._steps[c] > 0
        )
        return Interventions(self.dt, vessels)


def _latest_rows(has: np.ndarray) -> np.ndarray:
    """(S, V): each vessel's latest row up to row r whose message has the filter's status
    (-1: none in the block)."""
    rows = np.arange(len(has))[:, None]
    return np.maximum.accumulate(np.where(has, rows, -1), axis=0)


def _active_at(active: np.ndarray, rows: np.ndarray, otherwise: np.ndarray) -> np.ndarray:
    """Whether each vessel's message at `rows` (of _latest_rows' shape, or one of its rows)
    was active; `otherwise` (per vessel) where the row is -1."""
    cols = np.arange(active.shape[1])
    return np.where(rows >= 0, active[np.maximum(rows, 0), cols], otherwise)


def interventions(record: RunRecord, dt: float) -> Interventions:
    """The interventions of a whole record's followers (see InterventionTracker)."""
    tracker = InterventionTracker(record.vessels, dt)
    tracker.add(record)
    return tracker.result()
