"""A run under an operator's commands, replayed: the commanded scenario, a derived Scenario that
every engine and run mode runs unchanged (issue 22, "Replayable").

What it sees: a parsed Scenario and the accepted commands with their effective steps (the
Records of a run's commands.jsonl), or a scripted mission (commands.parse_script: timed
commands, not yet checked). What it makes:

- fleet_of(scenario): the Fleet a plan is checked against (the reference's model and every
  vessel type's limits, the followers' initial slots, the scenario's own formation changes);
- script_records(scenario, script): a scripted mission turned into Records, taken in time
  order (the file's order at one time), each command applied at step round(at_s / dt) with the
  feasibility check a live leader makes, from the heading the reference has there; a refused
  command changes nothing (as live) and comes back with its reason and its place in the script
  (the file's command[n]: the key a line about it names);
- commanded(scenario, records): the scenario whose leader path is the Mission the records make
  (state.rebuild, no check: they were accepted), whose formation changes are the mission's
  schedule (the scenario's own and the commanded ones, once each), and which, where an abort
  was accepted, ends at the abort's effective step.

An abort, live, has every vessel hold with no thrust and the run end with its results; in a
replay the run simply ends at the abort's step (its results are those up to there), so no
engine needs to know what an abort is. A scripted formation change takes effect at its own
at_s (lead 0: every process knows the script from the start, where a live leader must leave
the network time to carry it), after any change still under way.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from flotilla.common.control.reference import Path, advance_heading
from flotilla.common.formation.graph import LEADER
from flotilla.common.mission.commands import (
    Abort,
    Command,
    Formation,
    GoTo,
    Hold,
    Record,
    Resume,
    Speed,
    Waypoints,
    kind_name,
)
from flotilla.common.mission.plan import (
    Accepted,
    Fleet,
    Mission,
    VesselLimits,
    apply,
    start,
)
from flotilla.common.mission.state import MissionState, rebuild
from flotilla.common.scenario.scenario import Scenario


@dataclass(frozen=True, slots=True)
class Refusal:
    """A scripted command that was refused (it changed nothing): the step it was for (its
    at_s), why, and where it is in the script."""

    step: int
    at_s: float
    command: Command
    reason: str
    index: int | None = None
    """Its place in the script as written (the file's command[index]); None: no script's."""

    @property
    def key(self) -> str:
        """The key path of the command in its file: `command[4]`."""
        return "command" if self.index is None else f"command[{self.index}]"


def fleet_of(scenario: Scenario) -> Fleet:
    """What a plan of `scenario`'s leader is checked against: vessels[0] the reference's own
    model (a real leader's type, else [model] with [controller]'s limits), then each other
    vessel type of the fleet once (the least agile decides); the followers' initial slots; the
    scenario's own formation changes; slots no closer than the safety distance."""
    model, tau1, tau2 = (scenario.limits_of(LEADER) if scenario.leader.vessel is not None else
                         (scenario.model, scenario.gains.tau1_max, scenario.gains.tau2_max))
    vessels = [VesselLimits(model, tau1, tau2, "the leader")]
    seen = {(model, tau1, tau2)}
    for v in scenario.formation.followers:
        limits = scenario.limits_of(v)
        if limits not in seen:
            seen.add(limits)
            vessels.append(VesselLimits(*limits, f"vessel {v} ({scenario.hull_of(v).name})"))
    slots = tuple(sorted((v, xy) for v, xy in scenario.formation.slots.items() if v != LEADER))
    return Fleet(scenario.dt, tuple(vessels), slots, scenario.formation_changes,
                 slot_separation_m=scenario.safety.safety_distance_m)


def scenario_path(scenario: Scenario) -> Path:
    """The scenario file's own leader path, which commands re-plan; a scenario that is already
    commanded has none of its own (replay its records on the scenario it was made of)."""
    path = scenario.leader.path
    if not isinstance(path, Path):
        raise ValueError(f"scenario {scenario.name!r} is already commanded: its commands are "
                         "replayed on the scenario it was made of")
    return path


def mission_of(scenario: Scenario, records: tuple[Record, ...]) -> Mission:
    """The Mission the accepted `records` make of the scenario's path (state.rebuild: their
    plans as they were accepted, no check; a record that does not replay raises CommandError)."""
    return rebuild(fleet_of(scenario), scenario_path(scenario), MissionState(records))


def commanded(scenario: Scenario, records: tuple[Record, ...]) -> Scenario:
    """`scenario` as its accepted commands `records` made it (the module docstring); with no
    records, the scenario itself."""
    if not records:
        return scenario
    return with_mission(scenario, mission_of(scenario, records), records)


def with_mission(scenario: Scenario, mission: Mission, records: tuple[Record, ...]) -> Scenario:
    """`scenario` under `mission`: the leader's path is the mission, the formation changes its
    schedule's, and where `records` hold an abort the run ends at its step."""
    out = replace(scenario, leader=replace(scenario.leader, path=mission),
                  formation_changes=mission.formation_schedule().changes)
    end = abort_step(records)
    if end is not None and end < scenario.steps:
        out = replace(out, duration=end * scenario.dt)
    return out


def abort_step(records: tuple[Record, ...]) -> int | None:
    """The effective step of the accepted abort, if there is one (nothing is accepted after
    it: plan.apply refuses every later command)."""
    return next((r.step for r in records if isinstance(r.command, Abort)), None)


def script_records(scenario: Scenario, script: tuple[tuple[float, Command], ...]
                   ) -> tuple[tuple[Record, ...], tuple[Refusal, ...]]:
    """The scripted mission `script` ((at_s, command) in the file's order, commands.
    parse_script) as a live leader would have decided it: in time order (stable: the file's
    order at one time), each command at step round(at_s / dt), checked (plan.apply) from the
    reference's heading at that step, walked on from theta0 under the mission accepted so far
    (what the leader knows then). The accepted commands as Records, and the refused ones, each
    with its index in `script`."""
    dt, model = scenario.dt, scenario.reference_model
    mission = start(fleet_of(scenario), scenario_path(scenario))
    theta, walked = scenario.leader.theta0, 0
    records: list[Record] = []
    refusals: list[Refusal] = []
    for index, (at_s, command) in sorted(enumerate(script), key=lambda item: item[1][0]):
        step = round(at_s / dt)
        if step > scenario.steps:
            refusals.append(Refusal(step, at_s, command, f"at_s = {at_s:g} s is after the "
                                    f"run's end (duration = {scenario.duration:g} s)", index))
            continue
        for k in range(walked, step):  # the mission so far is the whole run's up to `step`
            theta = advance_heading(model, mission, theta, k * dt, dt)
        walked = max(walked, step)
        out = apply(mission, command, step, heading=theta)
        if isinstance(out, Accepted):
            mission = out.mission
            records.append(Record(out.step, out.step * dt, command, out.radius_scale))
        else:
            refusals.append(Refusal(step, at_s, command, out.reason, index))
    return tuple(records), tuple(refusals)


def describe(command: Command) -> str:
    """A command in a few words, for a run's summary: `speed 0.5 m/s`, `hold`, `formation
    1 -> (0, 3), 2 -> (0, 6) over 10 s`."""
    kind = kind_name(command)
    if isinstance(command, Speed):
        return f"{kind} {command.speed:g} m/s"
    if isinstance(command, GoTo):
        return f"{kind} ({command.x:g}, {command.y:g})"
    if isinstance(command, Waypoints):
        n = len(command.points)
        extra = [f"at {command.speed:g} m/s"] if command.speed is not None else []
        extra += [f"turn radius {command.turn_radius:g} m"] if command.turn_radius else []
        how = "appended" if command.append else "in place of the mission's"
        return f"{kind} {n} point{'s' if n > 1 else ''} {how}" + "".join(f", {e}" for e in extra)
    if isinstance(command, Formation):
        slots = ", ".join(f"{v} -> ({x:g}, {y:g})" for v, (x, y) in command.slots)
        return f"{kind} {slots} over {command.duration_s:g} s"
    assert isinstance(command, Hold | Resume | Abort)
    return kind
