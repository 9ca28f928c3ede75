"""What a vessel's state message may physically say: the checks a receiver applies to every
message before it touches its view of the fleet.

A message that parses (common/wire/messages.py) is finite, but finite is not plausible: 1e308
in a pose is finite, and a step of 2**63 is a non-negative integer. The bounds on positions,
speeds, accelerations and jerks are derived from the scenario (common/scenario/message_bounds.py);
here they are applied, together with checks that need no scenario:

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

from dataclasses import dataclass

from flotilla.common.kernel import kernel
from flotilla.common.plant.model import Vec3
from flotilla.common.wire.messages import StateMessage

STEP_TOLERANCE = 1e-6  # of a step: how far t may be from step * dt
AHEAD_STEPS = 5  # how far a message's step may be beyond the receiver's own

# The start time a launcher sends: a little ahead of its now (a margin per vessel), repeated
# until shortly after. Far off either way it is a forgery or a broken clock: a start of 1e300
# overflowed every vessel's step arithmetic.
START_AHEAD_S = 600.0
START_BEHIND_S = 10.0

# realtime: how far two vessels' clocks may disagree (NTP keeps hosts within milliseconds)
CLOCK_SKEW_S = 0.5

REASONS = ("position", "velocity", "acceleration", "jerk", "time", "step", "future", "clock")
# the kernel's codes for them (state_reason, message_reason); NO_REASON: plausible
POSITION, VELOCITY, ACCELERATION, JERK, TIME, STEP = range(6)
NO_REASON = -1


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
        return _reason(state_reason(self, s))

    def problem(self, m: StateMessage) -> str | None:
        """The first reason (one of REASONS but "future" and "clock") why `m` is implausible,
        or None. Every message received goes through this."""
        return _reason(message_reason(self, m.step, m.t, m.pose, m.nu, m.qd, m.qdd, m.qddd))


def _reason(code: int) -> str | None:
    return None if code == NO_REASON else REASONS[code]


@kernel
def state_reason(b: Bounds, s: tuple[float, float, float, float, float, float]) -> int:
    """Bounds.state_problem as a code (NO_REASON or an index into REASONS)."""
    x, y, th, vx, vy, w = s
    # written as `not (inside)`, so that NaN, which fails every comparison, is outside too
    if not (b.x[0] <= x <= b.x[1] and b.y[0] <= y <= b.y[1] and -b.heading <= th <= b.heading):
        return POSITION
    v = b.speed
    if not (-v <= vx <= v and -v <= vy <= v and -b.turn_rate <= w <= b.turn_rate):
        return VELOCITY
    return NO_REASON


@kernel
def message_reason(
    b: Bounds, step: int, t: float, pose: Vec3, nu: Vec3, qd: Vec3, qdd: Vec3, qddd: Vec3
) -> int:
    """Bounds.problem as a code (NO_REASON or an index into REASONS): comparisons inline."""
    if not 0 <= step <= b.steps:
        return STEP
    if not abs(t - step * b.dt) <= STEP_TOLERANCE * b.dt:
        return TIME
    (x, y, th), (vx, vy, w) = pose, nu
    if not (b.x[0] <= x <= b.x[1] and b.y[0] <= y <= b.y[1] and -b.heading <= th <= b.heading):
        return POSITION
    v, r = b.speed, b.turn_rate
    (a, bb, c), (d, e, f) = qd, qdd
    if not (-v <= vx <= v and -v <= vy <= v and -r <= w <= r
            and -v <= a <= v and -v <= bb <= v and -r <= c <= r):
        return VELOCITY
    v, r = b.accel, b.turn_accel
    if not (-v <= d <= v and -v <= e <= v and -r <= f <= r):
        return ACCELERATION
    v, r = b.jerk, b.turn_jerk
    a, bb, c = qddd
    if not (-v <= a <= v and -v <= bb <= v and -r <= c <= r):
        return JERK
    return NO_REASON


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


