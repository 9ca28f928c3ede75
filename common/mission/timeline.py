"""What a recording shows of an operator's mission, the pure part (issue 22, part 5): each
command as an entry at its step on the timeline, and the leader's plan ahead of it.

What it sees: the Mission a run starts from (a scenario's path, or the mission a scenario was
commanded with), the accepted commands with their effective steps (Records, in step order) and,
of a scripted mission, the refused ones (replay.Refusal). What it makes:

- entries(records, refusals, last_step): each accepted command as the summary prints it
  (replay.describe), at its effective step; each refused one at the step it was for, with its
  reason (one after the run's end at the last step: the timeline ends there);
- missions(start, records): the mission the leader had after each command, rebuilt from the
  one before it (state.extend: the plan as it was accepted), so that the plan drawn at a
  command's step is what the leader knew then, not what later commands made of it;
- plan_ahead(mission, t0, end_s): the reference's positions from t0 over PLAN_AHEAD_S (or to
  the run's end), the polyline a viewer draws ahead of the leader;
- refreshes(known, lo, hi, every) and plans(first, records, last_step, every): when the plan is
  drawn, and from which mission. At step 0 (the mission before any command) and at each
  accepted command's step (the mission after it), and between them at every multiple of
  `every` steps (refresh_every: PLAN_REFRESH_S) that is not a command's step, from the mission
  known there: the one after the last command whose step is at or before it (known_at). So the
  plan drawn never starts more than PLAN_REFRESH_S behind the leader, and a recording that
  knows every command (a replay) and the live observer, which draws the rows as time goes on,
  draw the same rows: they depend on the records alone, not on when they arrived.

All of it is deterministic: the same records give the same rows, bit for bit.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from flotilla.common.control.reference import PathLike
from flotilla.common.mission.commands import Record
from flotilla.common.mission.plan import Mission, start
from flotilla.common.mission.replay import Refusal, describe
from flotilla.common.mission.state import extend

PLAN_AHEAD_S = 30.0
"""How far ahead of a command the plan is drawn: a few turns of any bundled mission."""
PLAN_SPACING_S = 0.25
"""The plan's points, this far apart in time: 121 over PLAN_AHEAD_S, finer than any turn."""
PLAN_REFRESH_S = 5.0
"""How often the plan is drawn again between commands. 5 s keeps at least 25 s of it (5/6 of
PLAN_AHEAD_S) ahead of the leader at any time, where the plan of a command 30 s old shows none;
a row costs one plan_ahead (121 evaluations of the plan's polynomials, about a millisecond, in
the observer's loop of TAKE_EVERY_S = 0.2 s) and 1 KB of recording: 12 a minute, 720 KB an
hour. Finer would add rows that differ by a few metres of a plan already drawn."""


@dataclass(frozen=True, slots=True)
class Entry:
    """A command on the timeline: its step, its text, whether it was refused."""

    step: int
    text: str
    refused: bool = False


def accepted_entry(record: Record) -> Entry:
    return Entry(record.step, describe(record.command))


def entries(records: tuple[Record, ...], refusals: tuple[Refusal, ...], last_step: int
            ) -> list[Entry]:
    """The accepted commands and the refused ones, in step order (at one step the accepted
    first), none after `last_step`."""
    out = [accepted_entry(r) for r in records]
    out += [Entry(min(r.step, last_step), f"refused: {describe(r.command)}: {r.reason}", True)
            for r in refusals]
    return sorted(out, key=lambda e: (e.step, e.refused))


def initial(mission: Mission) -> Mission:
    """The mission before any command of those `mission` was made with: its scenario's path."""
    return start(mission.fleet, mission.base)


def missions(first: Mission, records: tuple[Record, ...], index: int = 0) -> Iterator[Mission]:
    """The mission after each of `records` (accepted after `first`; `index` the first one's
    place in the mission's state, for the error of one that does not replay)."""
    mission = first
    for n, record in enumerate(records, index):
        mission = extend(mission, (record,), n)
        yield mission


def plan_ahead(path: PathLike, t0: float, end_s: float, ahead_s: float = PLAN_AHEAD_S,
               spacing_s: float = PLAN_SPACING_S) -> np.ndarray:
    """(n, 2): the reference's positions `path.at(t).p` from t0 to min(t0 + ahead_s, end_s),
    every spacing_s and at that end; two points at least (the same one if t0 is the end)."""
    t1 = max(t0, min(t0 + ahead_s, end_s))
    n = max(1, math.ceil((t1 - t0) / spacing_s - 1e-9))
    return np.array([path.at(float(t)).p for t in np.linspace(t0, t1, n + 1)], dtype=float)


Row = tuple[int, Mission]
"""A plan drawn: the step it is drawn at, the mission it is drawn from."""


def refresh_every(dt: float, refresh_s: float = PLAN_REFRESH_S) -> int:
    """The steps between two refreshes of the plan (one at least)."""
    return max(1, round(refresh_s / dt))


def known_at(known: Sequence[Row], step: int) -> Mission:
    """The mission known at `step`: of `known` (in step order, the first at step 0 or before),
    the last one at or before `step`."""
    i = bisect_right(known, step, key=lambda row: row[0]) - 1
    if i < 0:
        raise ValueError(f"no mission is known at step {step}: the first is at {known[0][0]}")
    return known[i][1]


def refreshes(known: Sequence[Row], lo: int, hi: int, every: int) -> list[Row]:
    """The plan's refreshes from `lo` to `hi` (both included): at each multiple of `every` steps
    there that is no step of `known` (whose own rows are drawn there), the mission known
    there."""
    own = {step for step, _ in known}
    first = -(-max(lo, 0) // every) * every
    return [(s, known_at(known, s)) for s in range(first, hi + 1, every) if s not in own]


def plans(first: Mission, records: tuple[Record, ...], last_step: int, every: int) -> list[Row]:
    """Every plan a recording that knows all of `records` (accepted after `first`) draws, in
    step order: at 0 from `first`, at each record's step from the mission after it, and the
    refreshes between them up to `last_step`."""
    known: list[Row] = [(0, first), *zip((r.step for r in records), missions(first, records),
                                         strict=True)]
    rows = known + refreshes(known, 0, last_step, every)
    return sorted(rows, key=lambda row: row[0])  # stable: one step's commands in their order
