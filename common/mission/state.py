"""The mission state a follower that missed commands needs when it comes back: the accepted
commands with the steps they took effect, from which the Mission and the formation schedule
are rebuilt deterministically (the same plans, bit for bit: plan.apply without its check)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from flotilla.common.control.reference import Path
from flotilla.common.mission.commands import CommandError, Record, format_record, record_of
from flotilla.common.mission.plan import Accepted, Fleet, Mission, apply, start


@dataclass(frozen=True, slots=True)
class MissionState:
    """Every accepted command, in order, with its effective step."""

    records: tuple[Record, ...] = ()

    def with_record(self, record: Record) -> MissionState:
        return MissionState((*self.records, record))


def rebuild(fleet: Fleet, path: Path, state: MissionState) -> Mission:
    """The mission the accepted commands made of the scenario's `path`. A formation change is
    re-applied at its own effective step, with no lead (it was accepted with it)."""
    return extend(start(fleet, path), state.records)


def extend(mission: Mission, records: tuple[Record, ...], first: int = 0) -> Mission:
    """`mission` with the accepted `records` after it, replayed as they were accepted (their
    steps and radius scales, no feasibility walk); CommandError naming records[first + n] if
    one does not replay (the records are not this mission's)."""
    for n, r in enumerate(records, first):
        out = apply(mission, r.command, r.step, replay=r.radius_scale)
        if not isinstance(out, Accepted) or out.step != r.step:
            problem = out.reason if not isinstance(out, Accepted) else f"takes effect at {out.step}"
            raise CommandError(f"records[{n}]", f"does not replay: {problem}")
        mission = out.mission
    return mission


def encode_state(state: MissionState) -> str:
    """The state as one JSON document (the leader's queryable answers it)."""
    return "[" + ",".join(format_record(r) for r in state.records) + "]"


def decode_state(text: str) -> MissionState:
    try:
        data: Any = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CommandError("state", f"not JSON: {exc.msg} at column {exc.colno}") from None
    if not isinstance(data, list):
        raise CommandError("state", "expected an array of records")
    out: list[Record] = []
    for n, item in enumerate(data):
        out.append(record_of(item, f"state[{n}]", out[-1] if out else None))
    return MissionState(tuple(out))
