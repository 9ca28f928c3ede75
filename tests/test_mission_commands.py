"""Operator commands as plain data (common/mission/commands.py, state.py): strict parsing with
one-line errors naming the key path, round trips, the scripted file and commands.jsonl."""

from __future__ import annotations

import tomllib
from typing import Any

import pytest

from flotilla.common.mission.commands import (
    NO_COMMANDS,
    Abort,
    Command,
    CommandError,
    Formation,
    GoTo,
    Hold,
    Record,
    Resume,
    Speed,
    Waypoints,
    decode,
    encode,
    format_records,
    parse_records,
    parse_script,
)
from flotilla.common.mission.state import MissionState, decode_state, encode_state
from flotilla.common.scenario.table import ScenarioError

COMMANDS: list[Command] = [
    Waypoints(((1.0, 2.0), (3.5, -4.0))),
    Waypoints(((1.0, 2.0),), append=True, speed=0.7, turn_radius=6.0),
    Speed(1.25),
    GoTo(-10.0, 20.5),
    Hold(),
    Resume(),
    Formation({2: (0.0, 6.0), 1: (0.0, 3.0)}, 5.0),
    Abort(),
]


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: type(c).__name__)
def test_decode_of_encode_is_the_command(command: Command) -> None:
    assert decode(encode(command)) == command


@pytest.mark.parametrize(("data", "message"), [
    ({"kind": "speed", "speed": -1}, "commands[2].speed: -1 is out of range"),
    ({"kind": "speed"}, "commands[2].speed: missing value"),
    ({"kind": "fly"}, "commands[2].kind: 'fly' is not one of"),
    ({"kind": "goto", "x": 1}, "commands[2].y: missing value"),
    ({"kind": "hold", "x": 1}, "commands[2].x: unknown key"),
    ({"kind": "waypoints", "points": [[0, 0], [1]]}, "commands[2].points[1]: expected [x, y]"),
    ({"kind": "waypoints", "points": []}, "commands[2].points: expected a non-empty array"),
    ({"kind": "waypoints", "points": [[0, 0], [0, 0]]}, "commands[2].points[1]: repeats"),
    ({"kind": "waypoints", "points": [[0, 0]], "append": 1}, "commands[2].append: expected true"),
    ({"kind": "formation", "slots": {"0": [1, 2]}, "duration_s": 3},
     "commands[2].slots.0: the leader's slot"),
    ({"kind": "formation", "slots": {"a": [1, 2]}, "duration_s": 3},
     "commands[2].slots.a: expected a follower id"),
    ({"kind": "formation", "slots": {"1": [1, 2]}, "duration_s": 0},
     "commands[2].duration_s: 0 is out of range"),
    ([1, 2], "commands[2]: expected a table"),
])
def test_bad_command_data_gives_one_line_naming_its_key(data: Any, message: str) -> None:
    with pytest.raises(CommandError) as err:
        decode(data, "commands[2]")
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)
    assert isinstance(err.value, ScenarioError)  # the shell's exit-2 handling applies


SCRIPT = """
[[command]]
at_s = 30.0
kind = "hold"

[[command]]
at_s = 10.0
kind = "waypoints"
points = [[0.0, 0.0], [50.0, 20.0]]

[[command]]
at_s = 30.0
kind = "resume"

[[command]]
at_s = 40.0
kind = "formation"
duration_s = 4.0
slots = { 1 = [0.0, 3.0] }
"""


def test_a_script_is_read_in_the_files_order() -> None:
    """Item n is the file's command[n], the key a refusal names (replay.script_records takes
    them in time order: tests/test_mission_replay.py)."""
    timed = parse_script(tomllib.loads(SCRIPT))
    assert [(at, type(c).__name__) for at, c in timed] == [
        (30.0, "Hold"), (10.0, "Waypoints"), (30.0, "Resume"), (40.0, "Formation")]


@pytest.mark.parametrize(("text", "message"), [
    ("", f"command: {NO_COMMANDS}"),
    ("command = []\n", f"command: {NO_COMMANDS}"),
    ("# a mission to come\n", "command: no commands: a scripted mission is one or more "
     "[[command]] tables"),
    ("command = 1\n", "command: expected one or more [[command]] tables, got int 1"),
    ("[command]\nat_s = 1.0\nkind = 'hold'\n",
     "command: expected one or more [[command]] tables, got a table"),
    ("[[commands]]\nat_s = 1.0\nkind = 'hold'\n", "commands: unknown key"),
    ("[[command]]\nkind = 'hold'\n", "command[0].at_s: missing value"),
    ("[[command]]\nat_s = -1.0\nkind = 'hold'\n", "command[0].at_s: -1 is out of range"),
    ("[[command]]\nat_s = 1.0\nkind = 'speed'\nspeed = 'fast'\n",
     "command[0].speed: expected a number"),
    ("other = 1\n[[command]]\nat_s = 1.0\nkind = 'hold'\n", "other: unknown key"),
])
def test_a_bad_script_gives_one_line_naming_its_key(text: str, message: str) -> None:
    with pytest.raises(CommandError) as err:
        parse_script(tomllib.loads(text))
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


RECORDS = tuple(Record(10 * n, n * 1.0, c, 1.5 if n == 1 else 1.0)
                for n, c in enumerate(COMMANDS))


def test_commands_jsonl_and_the_state_round_trip() -> None:
    text = format_records(RECORDS)
    assert len(text.splitlines()) == len(RECORDS)
    assert parse_records(text) == RECORDS
    assert decode_state(encode_state(MissionState(RECORDS))).records == RECORDS


@pytest.mark.parametrize(("text", "message"), [
    ("{nope\n", "line 1: not JSON"),
    ('[1]\n', "line 1: expected an object"),
    ('{"step": -1, "at_s": 0, "command": {"kind": "hold"}}\n', "line 1.step: expected a step"),
    ('{"step": 1, "at_s": 0, "command": {"kind": "hold"}, "x": 1}\n', "line 1.x: unknown key"),
    ('{"step": 1, "at_s": 0, "command": {"kind": "speed", "speed": 0}}\n',
     "line 1.command.speed: 0 is out of range"),
    ('{"step": 5, "at_s": 0, "command": {"kind": "hold"}}\n'
     '{"step": 4, "at_s": 0, "command": {"kind": "resume"}}\n', "line 2.step: 4 is before"),
])
def test_a_bad_record_gives_one_line_naming_its_line(text: str, message: str) -> None:
    with pytest.raises(CommandError) as err:
        parse_records(text)
    assert str(err.value).startswith(message)
