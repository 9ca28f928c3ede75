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
  the run's end), the polyline a viewer draws ahead of the leader.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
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
