"""[safety], [sensing] and [[obstacle]]: how close vessels may come, the filter that keeps
them apart (common.safety.filter), what each vessel senses, and the charted obstacles.

Parsing is pure; every error names its key path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from flotilla.common.safety.filter import FilterParams
from flotilla.common.safety.sensing import Obstacle, SensingConfig
from flotilla.common.scenario.scenario import (
    HULL_RADIUS_M,
    SAFETY_MARGIN_M,
    FollowerConfig,
    SafetyConfig,
)
from flotilla.common.scenario.table import ScenarioError, Table, boolean, check_count

FILTER = FilterParams()


def parse_safety(safety: Table, sensing: Table, raw_obstacles: Any) -> SafetyConfig:
    hull = safety.number("hull_radius_m", HULL_RADIUS_M)
    distance = safety.number("safety_distance_m", 2 * hull + SAFETY_MARGIN_M)
    if distance < 2 * hull:
        raise ScenarioError(
            safety.key("safety_distance_m"),
            f"{distance} m is below two hull radii ({2 * hull:g} m): hulls could touch unflagged",
        )
    sense = _parse_sensing(sensing)
    if sense.range_m < distance:
        raise ScenarioError(
            sensing.key("range_m"), f"{sense.range_m:g} m is shorter than the safety distance "
            f"({distance:g} m): a vessel would sense a contact only once it is too close",
        )
    f = FilterParams(
        on=boolean(safety, "filter", True),
        distance=distance,
        hull_radius=hull,
        lookahead=safety.number("lookahead_m", FILTER.lookahead),
        starboard=safety.number("starboard_m", FILTER.starboard),
        gamma=safety.number("barrier_rate", FILTER.gamma),
        share=safety.number("share", FILTER.share),
        surge_weight=safety.number("surge_weight", FILTER.surge_weight),
        yaw_weight=safety.number("yaw_weight", FILTER.yaw_weight),
        stale_accel=safety.number("stale_accel_mps2", FILTER.stale_accel),
        deflection=safety.number("deflection", FILTER.deflection),
        margin=2.0 * sense.noise_m,  # two standard deviations of the sensed positions
    )
    safety.done()
    return SafetyConfig(hull, distance, f, sense, _parse_obstacles(raw_obstacles))


def _parse_sensing(t: Table) -> SensingConfig:
    d = SensingConfig()
    out = SensingConfig(
        t.number("range_m", d.range_m),
        t.number("rate_hz", d.rate_hz),
        t.number("noise_m", d.noise_m),
        t.number("noise_mps", d.noise_mps),
        t.number("dropout", d.dropout),
        t.number("timeout_s", d.timeout_s),
        t.integer("seed", d.seed),
        t.number("latency_ms", d.latency_ms),
    )
    if out.dropout >= 1.0:
        raise ScenarioError(t.key("dropout"), "1 loses every sample: nothing would be sensed")
    t.done()
    return out


def _parse_obstacles(raw: Any) -> tuple[Obstacle, ...]:
    if not isinstance(raw, list):
        raise ScenarioError("obstacle", "expected [[obstacle]] tables")
    check_count(raw, "obstacle")
    out = []
    for k, r in enumerate(raw):
        t = Table(r, f"obstacle[{k}]")
        x, y = t.vector("center", 2)
        out.append(Obstacle(x, y, t.number("radius_m", field="obstacle.radius_m")))
        t.done()
    return tuple(out)


def check_starts(safety: SafetyConfig, followers: Mapping[int, FollowerConfig]) -> None:
    """No vessel may start on an obstacle (its hull overlapping the obstacle's circle)."""
    for k, o in enumerate(safety.obstacles):
        for v, f in followers.items():
            gap = math.hypot(f.initial.x - o.x, f.initial.y - o.y) - o.radius_m
            if gap < safety.hull_radius_m:
                raise ScenarioError(
                    f"obstacle[{k}]", f"vessel {v} starts on it: its start ({f.initial.x:g}, "
                    f"{f.initial.y:g}) is {gap:.3g} m from the obstacle's edge, within its hull "
                    f"radius {safety.hull_radius_m:g} m",
                )
