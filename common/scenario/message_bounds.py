"""The bounds of every state message of a run, derived from its scenario: what
common/link/plausibility.py checks each received message against.

All generous: they must never reject a real message, only ones no vessel of the scenario
could send.

- positions: within a box around the scenario's reach, the leader's path (over the run)
  plus the largest slot distance (formation changes included) plus the farthest initial pose
  (a real leader's among them),
  grown by REACH_MARGIN_M on every side;
- linear speeds, accelerations and jerks: POSE_MARGIN times the largest of the leader path's
  (sampled) and of what the actuators can give (tau1_max / d11 for speed, tau1_max / m11 for
  acceleration; the paper's unlimited actuators fall back to the floors below); a jerk is a
  backward difference of accelerations, so at most 2 a_max / dt;
- angular rates, accelerations, jerks: likewise from tau2_max / d33 and tau2_max / m33, with
  floors of their own (the leader's heading is not actuator-limited); the heading (unwrapped)
  within what that turn rate allows over the run.
"""

from __future__ import annotations

import math
from functools import lru_cache

from flotilla.common.control.reference import PathLike, WaypointPath
from flotilla.common.link.plausibility import Bounds
from flotilla.common.scenario.scenario import Scenario

POSE_MARGIN = 10.0  # derived bounds are multiplied by this


REACH_MARGIN_M = 1000.0  # added around the scenario's reach on every side


SPEED_FLOOR = 20.0  # m/s or rad/s: the least bound on any speed


ACCEL_FLOOR = 100.0  # m/s^2: the least bound on a linear acceleration


# rad/s^2: the least bound on an angular acceleration. Not the actuators': the leader's heading
# law pulls its heading onto the path's at the start, 186 rad/s^2 in paper.toml's first step.
TURN_ACCEL_FLOOR = 1e4


PATH_SAMPLES = 500  # points of the leader's path sampled for its extent and rates


def _limit(value: float, denominator: float) -> float:
    """An actuator's limit over a model coefficient; 0 (no contribution) when unlimited."""
    return value / denominator if math.isfinite(value) else 0.0


def _path_reach(path: PathLike, duration: float) -> tuple[list[float], list[float], float, float]:
    """Points the leader's path reaches over the run (enough to bound its extent), and its
    largest speed and acceleration. A waypoint path is bounded from its geometry, not sampled:
    evaluating it builds its polynomials, which imports scipy (0.75 s at every follower's
    start); its turns reach at most 1.6 times its speed and a curvature of 2.2 / R
    (common.control.reference.WaypointPath), and after its last waypoint it goes straight on.
    Any other path is sampled, a commanded run's Mission among them: its bounds follow the
    path as its commands re-planned it."""
    if isinstance(path, WaypointPath):
        r = path.radius if math.isfinite(path.radius) and path.radius > 0.0 else 0.0
        grow = r + path.speed * max(0.0, duration - path.end_time)
        xs = [x + d for x, _ in path.waypoints for d in (-grow, grow)]
        ys = [y + d for _, y in path.waypoints for d in (-grow, grow)]
        speed = 2.0 * path.speed
        return xs, ys, speed, (2.2 * speed * speed / r if r > 0.0 else 0.0)  # no turn: none
    try:  # a Mission with formation changes (their slots are dicts) is no key
        return _sampled_reach(path, duration)  # type: ignore[arg-type]
    except TypeError:  # a path that cannot be a key: sampled every time
        return _sampled_reach.__wrapped__(path, duration)


@lru_cache(maxsize=16)
def _sampled_reach(
    path: PathLike, duration: float
) -> tuple[list[float], list[float], float, float]:
    """_path_reach of a path sampled at PATH_SAMPLES points: kept for the paths last asked
    about, as every draw of a Monte Carlo asks about the same one."""
    xs, ys, v_path, a_path = [], [], 0.0, 0.0
    for n in range(PATH_SAMPLES + 1):
        d = path.at(duration * n / PATH_SAMPLES)
        xs.append(d.p[0])
        ys.append(d.p[1])
        v_path = max(v_path, math.hypot(*d.v))
        a_path = max(a_path, math.hypot(*d.a))
    return xs, ys, v_path, a_path


def bounds_of(scenario: Scenario) -> Bounds:
    """The bounds of every message of a run of `scenario` (see the module docstring)."""
    sc, model, gains = scenario, scenario.model, scenario.gains
    xs, ys, v_path, a_path = _path_reach(sc.leader.path, sc.duration)
    slots = [math.hypot(*s) for s in sc.formation.slots.values()]
    slots += [math.hypot(*s) for c in sc.formation_changes for s in c.slots.values()]
    starts = [f.initial for f in sc.followers.values()]
    lead = sc.leader.vessel
    if lead is not None and lead.initial is not None:  # a real leader off its reference
        starts.append(lead.initial)
    reach = max(slots, default=0.0) + REACH_MARGIN_M
    x0 = min([*xs, *(s.x for s in starts)]) - reach
    x1 = max([*xs, *(s.x for s in starts)]) + reach
    y0 = min([*ys, *(s.y for s in starts)]) - reach
    y1 = max([*ys, *(s.y for s in starts)]) + reach
    speed = max(SPEED_FLOOR, POSE_MARGIN * max(v_path, _limit(gains.tau1_max, model.d11)))
    accel = max(ACCEL_FLOOR, POSE_MARGIN * max(a_path, _limit(gains.tau1_max, model.m11)))
    turn_rate = max(SPEED_FLOOR, POSE_MARGIN * _limit(gains.tau2_max, model.d33))
    turn_accel = max(TURN_ACCEL_FLOOR, POSE_MARGIN * _limit(gains.tau2_max, model.m33))
    heading = max([abs(sc.leader.theta0), *(abs(s.theta) for s in starts)]) + 2 * math.pi
    return Bounds(
        dt=sc.dt,
        steps=sc.steps,
        x=(x0, x1),
        y=(y0, y1),
        heading=heading + turn_rate * sc.duration,
        speed=speed,
        turn_rate=turn_rate,
        accel=accel,
        turn_accel=turn_accel,
        jerk=2.0 * accel / sc.dt,
        turn_jerk=2.0 * turn_accel / sc.dt,
    )
