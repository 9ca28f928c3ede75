"""The clocks of a realtime run, as its summary and metrics.json tell them: each vessel's clock
against the coordinator's (what its stats say: agents.clock_sync), the correction it stepped
with, and a warning for every one further off than the schedule tolerates
(common.network.clock)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from flotilla.common.network.clock import MAX_CORRECTION_S, tolerance_s, warning
from flotilla.common.wire.clock import ClockReport

_FIGURES = ("offset_ms", "uncertainty_ms", "drift_ppm", "correction_ms", "correction_min_ms",
            "correction_max_ms", "first_reply_s")
_MEASURED = ("uncertainty_ms", "drift_ppm", "correction_ms")
_LARGEST = 1e9  # ms: a figure beyond this is not one a vessel wrote


def usable_clock(c: object) -> bool:
    """Whether a vessel's `clock_sync` stats have the types and ranges the summary reads (they
    come from other hosts' files: docs/several-machines.md)."""
    if not isinstance(c, dict) or not isinstance(c.get("corrected"), bool):
        return False
    counts = (c.get("exchanges"), c.get("bad_replies"))
    if not all(type(n) is int and 0 <= n <= 2**62 for n in counts):
        return False
    if c.get("offset_ms") is not None and any(c.get(k) is None for k in _MEASURED):
        return False  # a measured offset comes with what the summary prints beside it
    return all(
        x is None or (type(x) in (int, float) and math.isfinite(x) and abs(x) <= _LARGEST)
        for x in (c.get(k) for k in _FIGURES)
    )


def clock_summary(stats: Mapping[int, Mapping[str, Any]], dt: float) -> dict[str, Any]:
    """metrics.json's `clocks`: the tolerance and the correction's bound (ms), each vessel's
    `clock_sync` stats, the largest offset and the largest remainder after correction (ms,
    over the vessels that measured one), and the warnings (a vessel whose figures are not
    usable_clock is left out, and said to be)."""
    warnings = []
    vessels = {}
    for v, s in sorted(stats.items()):
        c = s.get("clock_sync")
        if c is None:
            continue
        if usable_clock(c):
            vessels[str(v)] = {k: c.get(k) for k in ("corrected", "exchanges", "bad_replies",
                                                     *_FIGURES)}
        else:
            warnings.append(f"vessel {v}'s clock figures are unusable: left out")
    offsets, residuals = [], []
    for name, c in vessels.items():
        if not c.get("exchanges") or c.get("offset_ms") is None:
            warnings.append(f"vessel {name} heard no coordinator's clock (none serves a fleet "
                            "started by hand): it stepped on its own, uncorrected")
            continue
        offset, correction = c["offset_ms"] / 1e3, (c.get("correction_ms") or 0.0) / 1e3
        offsets.append(abs(offset))
        residuals.append(abs(offset - correction))
        report = ClockReport(offset, (c.get("uncertainty_ms") or 0.0) / 1e3,
                             (c.get("drift_ppm") or 0.0) / 1e6, correction, int(c["exchanges"]))
        text = warning(int(name), report, dt)
        if text is not None:
            warnings.append(text)
    return {
        "tolerance_ms": round(tolerance_s(dt) * 1e3, 3),
        "max_correction_ms": round(MAX_CORRECTION_S * 1e3, 3),
        "largest_offset_ms": round(max(offsets) * 1e3, 3) if offsets else None,
        "largest_residual_ms": round(max(residuals) * 1e3, 3) if residuals else None,
        "vessels": vessels,
        "warnings": warnings,
    }


def clock_lines(doc: Mapping[str, Any]) -> list[str]:
    """The summary's lines of the run's clocks: one when every clock is within the tolerance,
    else one per vessel, then the warnings."""
    c = doc.get("clocks")
    if not c or not c["vessels"]:
        return []
    tol = c["tolerance_ms"]
    if not c["warnings"]:
        return [f"clocks: every vessel's within {c['largest_offset_ms']} ms of the "
                f"coordinator's (the schedule tolerates {tol:g} ms)"]
    out = [f"clocks (the coordinator's minus each vessel's; the schedule tolerates {tol:g} ms):"]
    for v, s in c["vessels"].items():
        if s.get("offset_ms") is None:
            out.append(f"  vessel {v}: no reply from the coordinator")
            continue
        out.append(
            f"  vessel {v}: {s['offset_ms']:+.1f} ms +- {s['uncertainty_ms']:.1f} ms, drift "
            f"{s['drift_ppm']:+.0f} ppm, corrected by {s['correction_ms']:+.1f} ms "
            f"({s['exchanges']} exchanges)"
        )
    out += [f"warning: {w}" for w in c["warnings"]]
    return out
