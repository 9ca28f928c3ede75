"""What each link of a realtime run carried, from the two ends' own records (pure): the steps
the sender sent and the rate it sent them at, the steps the receiver heard and their bytes.

Nothing here is lost with the link: each vessel logs every step and keeps these counts
locally, so a merge after the run says which messages never arrived whatever the link did.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from flotilla.common.link.send_rate import on_air_bytes
from flotilla.common.results.steps import StepSet

MISSING_RANGES_SHOWN = 20  # of the steps that never arrived, the first ranges kept by name


def link_traffic(
    sent: Mapping[str, Any], heard: Mapping[str, Any], dt: float, duration_s: float
) -> dict[str, Any]:
    """One link's figures: `sent` is the sender's stats' "sent" ({"steps": ranges, "bytes",
    "rates": [[t, Hz], ...]}), `heard` the receiver's link entry ("heard_steps",
    "heard_bytes"). The run's last step is left out: the run ends with it, so no one waits
    for its message (a receiver may end before it arrives)."""
    last = round(duration_s / dt) - 1
    sent_steps = _within(sent.get("steps", []), last)
    heard_steps = _within(heard.get("heard_steps", []), last)
    missing = sent_steps.minus(heard_steps)
    rates: Sequence[Sequence[float]] = sent.get("rates", [])
    seconds = max(last, 1) * dt
    return {
        "sent": len(sent_steps),
        "heard": len(heard_steps),
        "missing": len(missing),
        "missing_steps": missing.ranges()[:MISSING_RANGES_SHOWN],
        "longest_silence_s": round(longest_silence(heard_steps, last, dt), 3),
        "rate_hz": round(len(sent_steps) / seconds, 2),
        "min_rate_hz": min((float(r[1]) for r in rates), default=None),
        "kbit_s": round(int(heard.get("heard_bytes", 0)) * 8e-3 / seconds, 2),
        "on_air_kbit_s": round(len(sent_steps) * on_air_bytes() * 8e-3 / seconds, 2),
    }


def _within(ranges: Sequence[Sequence[int]], last: int) -> StepSet:
    """The steps of `ranges` before the run's last, whatever a stats file says."""
    return StepSet([max(0, a), min(b, last - 1)] for a, b in ranges if a < last)


def longest_silence(heard: StepSet, last: int, dt: float) -> float:
    """The longest time (s) from one heard step to the next, from the run's start to its
    `last` step (whose message no one waits for): dt where every step before it was heard."""
    ranges = heard.ranges()
    edges = [-1, *(k for a, b in ranges for k in (a, b)), last]
    return max(edges[i + 1] - edges[i] for i in range(0, len(edges) - 1, 2)) * dt
