"""A study's runs against the safety distance: each run's closest approach (the smallest
distance between two of its vessels), whether it came closer than the scenario's safety
distance, and whether it started closer (at its first step: its initial poses); the study's
worst run and how many did either. What `simulate --monte-carlo` and `sweep` report per run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from flotilla.common.results.proximity import closest_approach, fleet_minimum
from flotilla.common.results.record import Track
from flotilla.common.scenario.scenario import Scenario

# a run's closeness, as it is kept per run (None for a run that did not run)
NOT_RUN: dict[str, Any] = {"closest_m": None, "closest_pair": None, "closest_t_s": None,
                           "violates": False, "start_closest_m": None, "starts_too_close": False}


def run_closeness(scenario: Scenario, track: Track) -> dict[str, Any]:
    """The run's closest approach (common.results.proximity: its closest pair, exact at any
    fleet size), whether it is closer than the safety distance, and the closest two vessels at
    the track's first step and whether they are. Hulls only: the virtual leader is none, a
    real one is."""
    track = track.hulls(scenario.leader.vessel is not None)
    safety = scenario.safety.safety_distance_m
    c = closest_approach(track, scenario.safety.hull_radius_m, safety, keep=1).closest
    first, _, _ = fleet_minimum(track.pose[:1, :, :2], track.present[:1])
    start = float(first[0]) if len(first) and math.isfinite(first[0]) else None
    if c is None:
        return {**NOT_RUN, "start_closest_m": start,
                "starts_too_close": start is not None and start < safety}
    return {
        "closest_m": c.distance_m,
        "closest_pair": c.name,
        "closest_t_s": c.t_s,
        "violates": c.distance_m < safety,
        "start_closest_m": start,
        "starts_too_close": start is not None and start < safety,
    }


def closeness_summary(runs: Sequence[Mapping[str, Any]], safety_distance_m: float
                      ) -> dict[str, Any]:
    """The study's worst closest approach (the run's index, its pair), and how many runs came
    closer than the safety distance and how many started closer."""
    measured = [(r["closest_m"], k) for k, r in enumerate(runs) if r["closest_m"] is not None]
    worst = min(measured, default=None)
    return {
        "safety_distance_m": safety_distance_m,
        "worst_closest_m": None if worst is None else worst[0],
        "worst_run": None if worst is None else worst[1],
        "worst_pair": None if worst is None else runs[worst[1]]["closest_pair"],
        "violating": sum(bool(r["violates"]) for r in runs),
        "starting_too_close": sum(bool(r["starts_too_close"]) for r in runs),
    }


def closeness_line(summary: Mapping[str, Any], runs: int, what: str) -> str:
    """The summary in a line: "closest approach: worst 0.312 m (draw 17, pair 1-2); 3 of 20
    draws came closer than the safety distance 0.5 m, 2 of them started closer"; `what` names
    a run ("draw")."""
    safety = summary["safety_distance_m"]
    if summary["worst_closest_m"] is None:
        return f"closest approach: no {what} ran"
    head = (f"closest approach: worst {summary['worst_closest_m']:.3f} m ({what} "
            f"{summary['worst_run']}, pair {summary['worst_pair']})")
    n, start = summary["violating"], summary["starting_too_close"]
    if n == 0:
        return f"{head}; no {what} came closer than the safety distance {safety:g} m"
    started = f", {start} of them started closer" if start else ", none started closer"
    return (f"{head}; TOO CLOSE: {n} of {runs} {what}s came closer than the safety distance "
            f"{safety:g} m{started}")


def any_violates(runs: Sequence[Mapping[str, Any]]) -> bool:
    return any(r["violates"] for r in runs)
