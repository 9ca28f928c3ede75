"""Which rows of a vessel's log a merge keeps, and why it leaves the others out.

The decoder (common.wire.messages) already refuses what is not a message or not finite. A merge
also refuses what cannot be a row of this run: another vessel's id, a step outside the run, a
time that is not its step's, values no vessel of any scenario reaches (ABSURD), and a safety
filter's status or contact that is none of the run's: such a row would otherwise become an
extra step (the run would look incomplete), overflow the metrics to inf/NaN, or count the
filter's time for a contact that is not there.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from typing import Any

from flotilla.common.safety.filter import ACTIVE, FALLBACK, NO_CONTACT, PASS
from flotilla.common.safety.sensing import OBSTACLE
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire.messages import StateMessage

_STATUSES = frozenset({float(PASS), float(ACTIVE), float(FALLBACK)})
# |value| above this in any field of a row (m, m/s, rad, N, ...) is absurd: 1,000 km from the
# origin, or 1,000 km/s, is far beyond any scenario, and squares of it stay far from overflow
ABSURD = 1e6
WALL_MAX = 1e11  # a send time (s since 1970) beyond the year 5000 is not a clock's

OTHER_VESSEL = "another vessel's id"
STEP_OUT_OF_RUN = "step outside the run"
WRONG_TIME = "time not its step's"
ABSURD_VALUE = f"a value beyond {ABSURD:g}"
NON_FINITE = "non-finite value"


FILTER_FIELDS = "a filter status or contact not of the run"


def screen(
    scenario: Scenario, vessel: int, msgs: Iterable[StateMessage]
) -> tuple[list[StateMessage], Counter[str]]:
    """The rows of `vessel`'s log that can be rows of this run, and the others' count per
    reason."""
    kept: list[StateMessage] = []
    bad: Counter[str] = Counter()
    contacts = contact_idents(scenario)
    for m in msgs:
        why = _why_bad(scenario, vessel, m, contacts)
        if why is None:
            kept.append(m)
        else:
            bad[why] += 1
    return kept, bad


def contact_idents(scenario: Scenario) -> frozenset[float]:
    """What a row's safety_contact may be: a vessel of the fleet, an obstacle of the scenario
    (common.safety.sensing: OBSTACLE - k), or none (common.safety.filter.NO_CONTACT)."""
    obstacles = (OBSTACLE - k for k in range(len(scenario.safety.obstacles)))
    return frozenset(float(c) for c in (*scenario.formation.vessels, *obstacles, NO_CONTACT))


def _why_bad(
    scenario: Scenario, vessel: int, m: StateMessage, contacts: frozenset[float]
) -> str | None:
    if m.vessel != vessel:
        return OTHER_VESSEL
    if not 0 <= m.step <= scenario.steps:
        return STEP_OUT_OF_RUN
    if not abs(m.t - m.step * scenario.dt) <= scenario.dt / 2:
        return WRONG_TIME
    values: tuple[float, ...] = m.pose + m.nu + m.qd + m.qdd + m.qddd
    d = m.diagnostics
    if d is not None:
        # the filter's status and contact apart: codes, not measures
        values += tuple(d[:6]) + tuple(d[7:-2])
        if d.safety_status not in _STATUSES or d.safety_contact not in contacts:
            return FILTER_FIELDS
    # one sum and a min and max per row (a merge screens every row of every vessel): a NaN or
    # an infinity makes the sum non-finite, and so do only absurd finite values
    if not math.isfinite(sum(values)) and not all(map(math.isfinite, values)):
        return NON_FINITE
    if not -ABSURD <= min(values) <= max(values) <= ABSURD or not 0.0 <= m.sent_wall <= WALL_MAX:
        return ABSURD_VALUE
    return None


def _number(x: object) -> bool:
    return type(x) in (int, float) and math.isfinite(x)  # type: ignore[arg-type]


MAX_STEP = 1 << 40  # no run has more steps (common.scenario.bounds)
_COUNTS = ("deadline_misses", "late_steps", "down_steps", "worst_overrun_ms", "bad_messages")
_AGES = ("p50_ms", "p99_ms", "max_ms")


def usable_stats(s: dict[str, Any]) -> bool:
    """Whether a vessel's figures (DIR/vessels/<id>.json) have the types a merge reads."""
    ages = s.get("link_age", {})
    first = s.get("first_step_wall")
    return (
        s.get("clock") in ("lockstep", "realtime")
        and (first is None or _number(first))
        and all(_number(s.get(k, 0)) for k in _COUNTS)
        and isinstance(s.get("neighbour_events", []), list)
        and isinstance(s.get("links", {}), dict)
        and isinstance(ages, dict)
        and all(
            isinstance(a, dict) and all(a.get(k) is None or _number(a.get(k)) for k in _AGES)
            for a in ages.values()
        )
        and _sent(s.get("sent", {}))
        and all(isinstance(c, dict) and _ranges(c.get("heard_steps", []))
                and _count(c.get("heard_bytes", 0)) for c in s.get("links", {}).values())
    )


def _count(x: object) -> bool:
    return type(x) is int and x >= 0  # type: ignore[operator]


def _ranges(r: object) -> bool:
    """Step ranges as a vessel writes them (common.results.steps): [[first, last], ...]."""
    return isinstance(r, list) and all(
        isinstance(p, list) and len(p) == 2 and _count(p[0]) and _count(p[1]) and p[0] <= p[1]
        and p[1] <= MAX_STEP for p in r
    )


def _sent(d: object) -> bool:
    """A sender's record (agents.realtime): its steps, bytes and rates."""
    return isinstance(d, dict) and _ranges(d.get("steps", [])) and _count(d.get("bytes", 0)) \
        and isinstance(d.get("rates", []), list) and all(
            isinstance(r, list) and len(r) == 2 and _number(r[0]) and _number(r[1])
            for r in d.get("rates", []))


UNUSABLE_STATS = "figures file unusable"  # DIR/vessels/<id>.json: not the types usable_stats reads
