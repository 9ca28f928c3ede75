"""What a vessel's state message may physically say, derived from the scenario: the checks a
receiver applies to every message before it touches its view of the fleet.

A message that parses (common.messages) is finite, but finite is not plausible: 1e308 in a pose
is finite, and a step of 2**63 is a non-negative integer. Bounds (all generous: they must never
reject a real message, only ones no vessel of the scenario could send):

- positions: within a box around the scenario's reach, the leader's path (over the run)
  plus the largest slot distance (formation changes included) plus the farthest initial pose,
  grown by REACH_MARGIN_M on every side;
- linear speeds, accelerations and jerks: POSE_MARGIN times the largest of the leader path's
  (sampled) and of what the actuators can give (tau1_max / d11 for speed, tau1_max / m11 for
  acceleration; the paper's unlimited actuators fall back to the floors below); a jerk is a
  backward difference of accelerations, so at most 2 a_max / dt;
- angular rates, accelerations, jerks: likewise from tau2_max / d33 and tau2_max / m33, with
  floors of their own (the leader's heading is not actuator-limited); the heading (unwrapped)
  within what that turn rate allows over the run;
- time: t == step * dt (within STEP_TOLERANCE of a step), the step within the run's [0, steps];
- realtime, the sender's wall clock: a message sent when its step was due on the run's schedule
  and not after the receiver's now, within CLOCK_SKEW_S (clock_problem);
- steps against the receiver's clock: a message's step at most AHEAD_STEPS beyond the
  receiver's own step (the realtime schedule staggers vessels within one period, and lockstep
  hands a vessel only the step it computes), so that no single message, however large its step,
  is trusted for good: a step of 2**63 is rejected, and the next real message is taken.

Every check names its reason (REASONS); the receiver counts rejections per link and reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from common.messages import StateMessage
from common.reference import Path, WaypointPath

if TYPE_CHECKING:  # common.config imports this module's users: no import at run time
    from common.config import Scenario

POSE_MARGIN = 10.0  # derived bounds are multiplied by this
REACH_MARGIN_M = 1000.0  # added around the scenario's reach on every side
SPEED_FLOOR = 20.0  # m/s or rad/s: the least bound on any speed
ACCEL_FLOOR = 100.0  # m/s^2: the least bound on a linear acceleration
# rad/s^2: the least bound on an angular acceleration. Not the actuators': the leader's heading
# law pulls its heading onto the path's at the start, 186 rad/s^2 in paper.toml's first step.
TURN_ACCEL_FLOOR = 1e4
STEP_TOLERANCE = 1e-6  # of a step: how far t may be from step * dt
AHEAD_STEPS = 5  # how far a message's step may be beyond the receiver's own
PATH_SAMPLES = 500  # points of the leader's path sampled for its extent and rates

# The start time a launcher sends: a little ahead of its now (a margin per vessel), repeated
# until shortly after. Far off either way it is a forgery or a broken clock: a start of 1e300
# overflowed every vessel's step arithmetic.
START_AHEAD_S = 600.0
START_BEHIND_S = 10.0

# realtime: how far two vessels' clocks may disagree (NTP keeps hosts within milliseconds)
CLOCK_SKEW_S = 0.5

REASONS = ("position", "velocity", "acceleration", "jerk", "time", "step", "future", "clock")


@dataclass(frozen=True, slots=True)
class Bounds:
    """The limits a state message must stay within (see the module docstring)."""

    dt: float
    steps: int
    x: tuple[float, float]
    y: tuple[float, float]
    heading: float  # |theta| at most
    speed: float  # m/s, any linear component of nu or q'
    turn_rate: float  # rad/s
    accel: float  # m/s^2
    turn_accel: float  # rad/s^2
    jerk: float  # m/s^3
    turn_jerk: float  # rad/s^3

    def state_problem(self, s: tuple[float, float, float, float, float, float]) -> str | None:
        """Why a vessel state [x, y, theta, vx, vy, omega] is not plausible, or None."""
        x, y, th, vx, vy, w = s
        # written as `not (inside)`, so that NaN, which fails every comparison, is outside too
        if not (self.x[0] <= x <= self.x[1] and self.y[0] <= y <= self.y[1]
                and -self.heading <= th <= self.heading):
            return "position"
        v = self.speed
        if not (-v <= vx <= v and -v <= vy <= v and -self.turn_rate <= w <= self.turn_rate):
            return "velocity"
        return None

    def problem(self, m: StateMessage) -> str | None:
        """The first reason (one of REASONS but "future" and "clock") why `m` is implausible,
        or None. Every message received goes through this: comparisons inline, no calls."""
        if not 0 <= m.step <= self.steps:
            return "step"
        if not abs(m.t - m.step * self.dt) <= STEP_TOLERANCE * self.dt:
            return "time"
        (x, y, th), (vx, vy, w) = m.pose, m.nu
        if not (self.x[0] <= x <= self.x[1] and self.y[0] <= y <= self.y[1]
                and -self.heading <= th <= self.heading):
            return "position"
        v, r = self.speed, self.turn_rate
        (a, b, c), (d, e, f) = m.qd, m.qdd
        if not (-v <= vx <= v and -v <= vy <= v and -r <= w <= r
                and -v <= a <= v and -v <= b <= v and -r <= c <= r):
            return "velocity"
        v, r = self.accel, self.turn_accel
        if not (-v <= d <= v and -v <= e <= v and -r <= f <= r):
            return "acceleration"
        v, r = self.jerk, self.turn_jerk
        a, b, c = m.qddd
        if not (-v <= a <= v and -v <= b <= v and -r <= c <= r):
            return "jerk"
        return None


def check(bounds: Bounds, m: StateMessage, own_step: int) -> str | None:
    """Why a receiver at step `own_step` must not take `m`, or None: `bounds.problem`, then a
    step too far ahead of the receiver's own ("future")."""
    reason = bounds.problem(m)
    if reason is None and m.step > own_step + AHEAD_STEPS:
        return "future"
    return reason


def clock_problem(m: StateMessage, start: float, dt: float, wall: float) -> str | None:
    """Realtime: "clock" if `m` was not sent when its step was due on the run's schedule, or
    was sent after `wall` (the receiver's now), each within CLOCK_SKEW_S; else None. A step k is
    due at start + phase + k dt with the phase within one period, and a vessel more than a
    period late skips to the step due (agents.realtime), so it is sent within
    [start + k dt, start + (k + 2) dt]."""
    due = start + m.step * dt
    if not (due - CLOCK_SKEW_S <= m.sent_wall <= due + 2.0 * dt + CLOCK_SKEW_S
            and m.sent_wall <= wall + CLOCK_SKEW_S):
        return "clock"
    return None


def start_problem(start: float, now: float) -> str | None:
    """Why a start time received at wall-clock `now` is not plausible, or None."""
    if not now - START_BEHIND_S <= start <= now + START_AHEAD_S:
        return (f"start {start!r} is not within {START_BEHIND_S:.0f} s before and "
                f"{START_AHEAD_S:.0f} s after this vessel's clock ({now:.3f})")
    return None


def _limit(value: float, denominator: float) -> float:
    """An actuator's limit over a model coefficient; 0 (no contribution) when unlimited."""
    return value / denominator if math.isfinite(value) else 0.0


def _path_reach(path: Path, duration: float) -> tuple[list[float], list[float], float, float]:
    """Points the leader's path reaches over the run (enough to bound its extent), and its
    largest speed and acceleration. A waypoint path is bounded from its geometry, not sampled:
    evaluating it builds its polynomials, which imports scipy (0.75 s at every follower's
    start); its turns reach at most 1.6 times its speed and a curvature of 2.2 / R
    (common.reference.WaypointPath), and after its last waypoint it goes straight on."""
    if isinstance(path, WaypointPath):
        r = path.radius if math.isfinite(path.radius) and path.radius > 0.0 else 0.0
        grow = r + path.speed * max(0.0, duration - path.end_time)
        xs = [x + d for x, _ in path.waypoints for d in (-grow, grow)]
        ys = [y + d for _, y in path.waypoints for d in (-grow, grow)]
        speed = 2.0 * path.speed
        return xs, ys, speed, (2.2 * speed * speed / r if r > 0.0 else 0.0)  # no turn: none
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
