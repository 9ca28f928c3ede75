"""A live mission, the pure part: when a command received between two steps takes effect, the
leader's decision at that step, and what the accepted records make of a running scenario
(the leader's reference, the followers' formation schedule and plausibility bounds).

What it sees: the Mission in force, a command, the step the leader computes next and the
reference's heading there; or a scenario (the scenario file's, or one already commanded by
`--commands`) and the accepted records that came after it. The processes that host these
(leader.mission_control, agents.mission_follow) own the Zenoh side.

When a command takes effect (docs/operations.md, "When a command takes effect"):
- a path command (waypoints, speed, goto, hold, resume) PATH_MARGIN_S after the next step: the
  answer and the announcement go out between two steps, well before it, and the reference up
  to it is the old mission's (apply keeps every segment before its t_e), so nothing the
  leader already sent changes;
- a formation change and an abort formation_lead_s(lost_after_s) later: the announcement is a
  reliable put, on the wire in a few ms; the lead is what a follower may be silent for before
  its neighbours call it lost, twice, and at least FORMATION_LEAD_FLOOR_S. A follower that
  does not have it by then has lost its links and catches up from the mission state when
  they come back;
- never before the last record's step: commands.jsonl is in step order (commands.record_of),
  so a path command right after a formation change waits for the change's step.
"""

from __future__ import annotations

import math
from dataclasses import replace

from flotilla.common.control.reference import advance_heading
from flotilla.common.link.plausibility import Bounds
from flotilla.common.mission.commands import Abort, Command, Formation, Record
from flotilla.common.mission.plan import Fleet, Mission, Refused, apply, start
from flotilla.common.mission.replay import fleet_of, with_mission
from flotilla.common.mission.state import extend

__all__ = ["decide", "effective_step", "extend", "formation_lead_s", "initial_mission", "running",
           "top_speed", "widened"]
from flotilla.common.scenario.bounds import FIELDS
from flotilla.common.scenario.message_bounds import POSE_MARGIN
from flotilla.common.scenario.scenario import Scenario

PATH_MARGIN_S = 0.1
FORMATION_LEAD_FLOOR_S = 1.0


def formation_lead_s(lost_after_s: float) -> float:
    """How far ahead a formation change or an abort takes effect (the module docstring)."""
    return max(FORMATION_LEAD_FLOOR_S, 2.0 * lost_after_s)


def effective_step(command: Command, next_step: int, dt: float, lead_s: float,
                   last: Record | None) -> int:
    """The step `command`, received before `next_step`, is applied for (a formation change
    may still be put later by apply, after a change under way)."""
    ahead = lead_s if isinstance(command, Formation | Abort) else PATH_MARGIN_S
    step = next_step + math.ceil(ahead / dt - 1e-9)
    return step if last is None else max(step, last.step)


def decide(scenario: Scenario, mission: Mission, command: Command, next_step: int,
           heading: float, lead_s: float, last: Record | None
           ) -> tuple[Mission, Record] | Refused:
    """The leader's decision on `command` between two steps: the new mission and the record
    of the accepted command, or the refusal (`mission` unchanged). `heading` is the
    reference's at `next_step`, walked on under `mission` to the effective step, where the
    feasibility walk starts (as common.mission.replay.script_records does for a script)."""
    dt = scenario.dt
    step = effective_step(command, next_step, dt, lead_s, last)  # the lead is counted in it
    theta = heading
    if not isinstance(command, Formation):  # a formation change walks no heading
        for k in range(next_step, step):
            theta = advance_heading(scenario.reference_model, mission, theta, k * dt, dt)
    out = apply(mission, command, step, heading=theta)
    if isinstance(out, Refused):
        return out
    return out.mission, Record(out.step, out.step * dt, command, out.radius_scale)


def initial_mission(scenario: Scenario) -> Mission:
    """The mission a run starts from: a commanded scenario's own, else its path's."""
    path = scenario.leader.path
    return path if isinstance(path, Mission) else start(fleet_of(scenario), path)  # type: ignore[arg-type]


def running(scenario: Scenario, mission: Mission, records: tuple[Record, ...]) -> Scenario:
    """`scenario` as the live mission has made it: the leader's path is `mission`, the
    formation changes its schedule's, and where `records` hold an abort the run ends at its
    step (as common.mission.replay.commanded makes of a run's records)."""
    return with_mission(scenario, mission, records)


def top_speed(fleet: Fleet) -> float:
    """The fastest any accepted plan makes the leader go: on a straight course eq. 1's surge
    takes tau1 = (d11 / m11) v, and plan.apply refuses a speed where that leaves no room in
    the fleet's share of tau1_max (plan.surge_room); a command's speed is at most the
    commands' own bound (FIELDS["speed"]) where the actuators are unlimited."""
    most = FIELDS["speed"].high
    for v in fleet.vessels:
        most = min(most, fleet.share * v.tau1_max * v.params.m11 / v.params.d11)
    return most


def widened(bounds: Bounds, fleet: Fleet, duration: float) -> Bounds:
    """`bounds` (the scenario's) grown to hold the leader under any path the operator's
    accepted commands may give it: from anywhere in the scenario's box it goes at most
    top_speed for the whole run, so the box grows by that reach on every side, and the
    speed bound is at least POSE_MARGIN times it (a follower's own bounds: it need not
    re-plan the leader's path, agents.mission_follow)."""
    reach = top_speed(fleet) * duration
    return replace(bounds, x=(bounds.x[0] - reach, bounds.x[1] + reach),
                   y=(bounds.y[0] - reach, bounds.y[1] + reach),
                   speed=max(bounds.speed, POSE_MARGIN * top_speed(fleet)))
