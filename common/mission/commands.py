"""An operator's commands: their types, read strictly from plain data (a dict as decoded from
JSON or TOML) and written back to it, the scripted commands file and the run's commands.jsonl.

Every problem raises CommandError (a ScenarioError: the shell's one-line, exit-2 handling
applies) naming its key path, e.g. `commands[2].speed: 0 is out of range: must be within
(0, 50] m/s`. decode(encode(c)) == c for every command.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from flotilla.common.formation.graph import LEADER
from flotilla.common.scenario.bounds import FIELDS
from flotilla.common.scenario.table import ScenarioError, Table, check_count, kind_of, number_in

Vec2 = tuple[float, float]


class CommandError(ScenarioError):
    """Command data that cannot be a command; `key` is the key path at fault."""


@dataclass(frozen=True, slots=True)
class Waypoints:
    """Go through `points`: in place of the mission's, or after its remaining ones (append);
    at `speed` (None: the mission's) turning on `turn_radius` (None: what the fleet can)."""

    points: tuple[Vec2, ...]
    append: bool = False
    speed: float | None = None
    turn_radius: float | None = None


@dataclass(frozen=True, slots=True)
class Speed:
    """Travel the mission at `speed` from now on."""

    speed: float


@dataclass(frozen=True, slots=True)
class GoTo:
    """Go to (x, y) and hold there."""

    x: float
    y: float


@dataclass(frozen=True, slots=True)
class Hold:
    """Come smoothly to rest, and hold there."""


@dataclass(frozen=True, slots=True)
class Resume:
    """From a hold, accelerate back to the mission speed along the mission that was held."""


@dataclass(frozen=True, slots=True)
class Formation:
    """Move these followers' slots ({vessel: (x, y)}) over duration_s."""

    slots: tuple[tuple[int, Vec2], ...]
    duration_s: float

    def __post_init__(self) -> None:
        if isinstance(self.slots, Mapping):  # a dict is welcome; kept sorted, hashable
            object.__setattr__(self, "slots", tuple(sorted(self.slots.items())))


@dataclass(frozen=True, slots=True)
class Abort:
    """End the mission: the reference comes to rest and holds; the shell stops thrust."""


Command = Waypoints | Speed | GoTo | Hold | Resume | Formation | Abort

KINDS: dict[str, type[Command]] = {
    "waypoints": Waypoints, "speed": Speed, "goto": GoTo, "hold": Hold, "resume": Resume,
    "formation": Formation, "abort": Abort,
}
_NAMES = {cls: name for name, cls in KINDS.items()}
MAX_WAYPOINTS = 10_000


def kind_name(command: Command) -> str:
    return _NAMES[type(command)]


def decode(data: Any, path: str = "command", extra: tuple[str, ...] = ()) -> Command:
    """A command from plain data: {"kind": ..., and the kind's fields}; `extra` keys are the
    caller's (read by it, e.g. at_s) and allowed."""
    try:
        t = Table(data, path)
    except ScenarioError as exc:
        raise CommandError(exc.key, exc.problem) from None
    t.seen.update(k for k in extra if k in t.data)
    try:
        kind = t.string("kind", choices=tuple(KINDS))
        command = _READERS[kind](t)
        t.done()
    except CommandError:
        raise
    except ScenarioError as exc:
        raise CommandError(exc.key, exc.problem) from None
    return command


def encode(command: Command) -> dict[str, Any]:
    """Plain data (JSON's and TOML's types) that decode() reads back to `command`."""
    out: dict[str, Any] = {"kind": kind_name(command)}
    if isinstance(command, Waypoints):
        out["points"] = [[x, y] for x, y in command.points]
        out["append"] = command.append
        if command.speed is not None:
            out["speed"] = command.speed
        if command.turn_radius is not None:
            out["turn_radius"] = command.turn_radius
    elif isinstance(command, Speed):
        out["speed"] = command.speed
    elif isinstance(command, GoTo):
        out["x"], out["y"] = command.x, command.y
    elif isinstance(command, Formation):
        out["slots"] = {str(v): [x, y] for v, (x, y) in command.slots}
        out["duration_s"] = command.duration_s
    return out


def _waypoints(t: Table) -> Waypoints:
    raw = t.raw("points")
    key = t.key("points")
    if not isinstance(raw, list) or not raw:
        raise CommandError(key, f"expected a non-empty array of [x, y] points, got {kind_of(raw)}")
    check_count(raw, key, MAX_WAYPOINTS)
    points = tuple(_point(p, f"{key}[{i}]") for i, p in enumerate(raw))
    for i in range(1, len(points)):
        if points[i] == points[i - 1]:
            raise CommandError(f"{key}[{i}]", f"repeats the point before it {points[i]}: a leg "
                               "needs a length")
    append = t.raw("append", False)
    if not isinstance(append, bool):
        raise CommandError(t.key("append"), f"expected true or false, got {kind_of(append)}")
    speed = t.number("speed") if t.has("speed") else None
    radius = t.number("turn_radius") if t.has("turn_radius") else None
    return Waypoints(points, append, speed, radius)


def _point(p: Any, key: str) -> Vec2:
    if not isinstance(p, list | tuple) or len(p) != 2:
        raise CommandError(key, f"expected [x, y], got {kind_of(p)}")
    x, y = (number_in(v, key, FIELDS["waypoints"]) for v in p)
    return (x, y)


def _goto(t: Table) -> GoTo:
    bound = FIELDS["waypoints"]
    return GoTo(number_in(t.raw("x"), t.key("x"), bound), number_in(t.raw("y"), t.key("y"), bound))


def _formation(t: Table) -> Formation:
    st = t.table("slots")
    if not st.data:
        raise CommandError(st.path, "expected at least one follower's new slot")
    slots: dict[int, Vec2] = {}
    for key in list(st.data):
        try:
            vessel = int(key)
        except ValueError:
            raise CommandError(st.key(key), "expected a follower id as the key") from None
        if vessel == LEADER:
            raise CommandError(st.key(key), "the leader's slot is the origin: it cannot move")
        if vessel < 0 or str(vessel) != str(key).strip():
            raise CommandError(st.key(key), "expected a follower id as the key")
        xy = st.vector(key, 2, field="slot")
        slots[vessel] = (xy[0], xy[1])
    st.done()
    duration = t.number("duration_s", field="change_duration_s")
    return Formation(tuple(sorted(slots.items())), duration)


_READERS: dict[str, Any] = {
    "waypoints": _waypoints,
    "speed": lambda t: Speed(t.number("speed")),
    "goto": _goto,
    "hold": lambda t: Hold(),
    "resume": lambda t: Resume(),
    "formation": _formation,
    "abort": lambda t: Abort(),
}


# --- the scripted commands file -----------------------------------------------------------


def _strict(read: Any) -> Any:
    """`read`, its ScenarioErrors (from Table and number_in) raised as CommandErrors."""
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        try:
            return read(*args, **kwargs)
        except CommandError:
            raise
        except ScenarioError as exc:
            raise CommandError(exc.key, exc.problem) from None
    wrapped.__doc__ = read.__doc__
    wrapped.__name__ = read.__name__
    return wrapped


NO_COMMANDS = "no commands: a scripted mission is one or more [[command]] tables"


def parse_script(data: Mapping[str, Any]) -> tuple[tuple[float, Command], ...]:
    """A scripted mission (TOML, a timed list like MOOS-IvP's uTimerScript): [[command]]
    tables, each with at_s and kind and the kind's fields, as (at_s, command) in the file's
    order: item n is the file's command[n], the key a refusal names (replay.script_records
    takes them in time order, the file's order at one time)."""
    return _parse_script(data)  # type: ignore[no-any-return]


@_strict
def _parse_script(data: Mapping[str, Any]) -> tuple[tuple[float, Command], ...]:
    top = Table(data, "")
    raw = top.raw("command", None)
    top.done()  # first: a misspelt [[commands]] is named as the unknown key it is
    if raw is None or raw == []:  # a file with no [[command]] table, or `command = []`
        raise CommandError("command", NO_COMMANDS)
    if not isinstance(raw, list):
        raise CommandError("command", f"expected one or more [[command]] tables, got "
                           f"{kind_of(raw)}")
    check_count(raw, "command")
    timed = []
    for n, item in enumerate(raw):
        command = decode(item, f"command[{n}]", extra=("at_s",))
        if "at_s" not in item:
            raise CommandError(f"command[{n}].at_s", "missing value")
        at = number_in(item["at_s"], f"command[{n}].at_s", FIELDS["at_s"])
        timed.append((at, command))
    return tuple(timed)


# --- the run's record: commands.jsonl -----------------------------------------------------


@dataclass(frozen=True, slots=True)
class Record:
    """An accepted command, with the step it took effect and that step's time."""

    step: int
    at_s: float
    command: Command
    radius_scale: float = 1.0
    """The multiple of the default turn radius its plan took (plan.Accepted)."""


def record_data(record: Record) -> dict[str, Any]:
    """A record as plain data, which record_of() reads back (a commands.jsonl line's object,
    and what the leader announces: common.mission.wire)."""
    data: dict[str, Any] = {"step": record.step, "at_s": record.at_s,
                            "command": encode(record.command)}
    if record.radius_scale != 1.0:
        data["radius_scale"] = record.radius_scale
    return data


def format_record(record: Record) -> str:
    """One line of commands.jsonl (no newline)."""
    return json.dumps(record_data(record), separators=(",", ":"))


def format_records(records: tuple[Record, ...]) -> str:
    return "".join(format_record(r) + "\n" for r in records)


def parse_records(text: str) -> tuple[Record, ...]:
    """commands.jsonl's text: one JSON object a line, steps in order (blank lines skipped)."""
    out: list[Record] = []
    for n, line in enumerate(text.splitlines()):
        if not line.strip():
            continue
        key = f"line {n + 1}"
        try:
            data = json.loads(line)
        except json.JSONDecodeError as exc:
            raise CommandError(key, f"not JSON: {exc.msg} at column {exc.colno}") from None
        out.append(record_of(data, key, out[-1] if out else None))
    return tuple(out)


def record_of(data: Any, key: str, before: Record | None = None) -> Record:
    """A Record from its plain data ({step, at_s, command[, radius_scale]}), after `before`."""
    return _record_of(data, key, before)  # type: ignore[no-any-return]


@_strict
def _record_of(data: Any, key: str, before: Record | None) -> Record:
    if not isinstance(data, Mapping):
        raise CommandError(key, f"expected an object, got {kind_of(data)}")
    t = Table(data, key)
    step = t.raw("step")
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise CommandError(t.key("step"), f"expected a step (an integer >= 0), got "
                           f"{kind_of(step)}")
    at = t.raw("at_s")
    if isinstance(at, bool) or not isinstance(at, int | float) or not math.isfinite(at):
        raise CommandError(t.key("at_s"), f"expected a time in s, got {kind_of(at)}")
    scale = t.raw("radius_scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not scale > 0:
        raise CommandError(t.key("radius_scale"), f"expected a positive number, got "
                           f"{kind_of(scale)}")
    command = decode(t.raw("command"), t.key("command"))
    t.done()
    if before is not None and step < before.step:
        raise CommandError(t.key("step"), f"{step} is before the record before's "
                           f"{before.step}: records are in step order")
    return Record(step, float(at), command, float(scale))
