"""`--commands FILE`, of `simulate`, `run`, `leader`, `vessel`, `observe` and `merge`: a run
under an operator's commands, replayed (docs/missions.md, "Scripted commands and replay").

FILE is a run's commands.jsonl (its accepted commands with their effective steps, replayed as
they are, unchecked: they were checked when accepted), or a scripted mission (`.toml`,
[[command]] tables with at_s), which is decided here as a live leader would (common.mission.
replay.script_records): each refusal is one line on stderr, and the run goes on without it.
Either way the scenario becomes the commanded one (replay.commanded), which every engine and
process runs unchanged. A file that cannot be read, or that is no commands file, is one line
naming it and the key at fault (UsageError: exit code 2).

`flotilla run` decides a script once, before any process starts, writes the records to
DIR/commands.jsonl and hands every process that file (commands_argv): no process walks the
feasibility check again, and all of them build the same mission bit for bit.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flotilla.agents import atomic_file
from flotilla.common.mission.commands import (
    Record,
    encode,
    format_records,
    parse_records,
    parse_script,
)
from flotilla.common.mission.replay import Refusal, commanded, describe, script_records
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.scenario.table import ScenarioError
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.scenario_file import COMMANDS_DIR, TomlFileError, read_toml, resolve
from flotilla.leader.operator_channel import COMMANDS_JSONL

SCRIPT_SUFFIX = ".toml"
RECORDS_SUFFIXES = (".jsonl", ".json")


@dataclass(frozen=True)
class Commands:
    """A commands file, read and decided: the accepted commands (their Records) and, of a
    script, the refused ones."""

    source: Path
    scripted: bool
    records: tuple[Record, ...]
    refusals: tuple[Refusal, ...] = ()


def add_commands_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--commands",
        default=None,
        metavar="FILE",
        help="replay the operator's commands: a run's commands.jsonl (as accepted), or a "
        "scripted mission (.toml, [[command]] tables with at_s, checked as a live leader "
        "would: a refused command changes nothing), or the name of a bundled one "
        "(survey_mission)",
    )


def read_commands(path: Path, scenario: Scenario) -> tuple[Scenario, Commands]:
    """The commanded scenario and FILE's commands: a script decided (script_records), or the
    records of a commands.jsonl; UsageError naming FILE and the key at fault if it is neither,
    or if a record does not replay on `scenario`."""
    try:
        if path.suffix == SCRIPT_SUFFIX:
            script = parse_script(read_toml(path, "commands file"))
            commands = Commands(path, True, *script_records(scenario, script))
        elif path.suffix in RECORDS_SUFFIXES:
            commands = Commands(path, False, parse_records(_read_text(path)))
        else:
            raise UsageError(f"--commands {path}: expected a scripted mission ({SCRIPT_SUFFIX}) "
                             f"or a run's {COMMANDS_JSONL} ({', '.join(RECORDS_SUFFIXES)})")
        return commanded(scenario, commands.records), commands
    except TomlFileError as exc:
        raise UsageError(f"--commands {exc}") from None
    except ScenarioError as exc:  # CommandError among them: the key path at fault
        raise UsageError(f"--commands {path}: {exc}") from None


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError(f"--commands {path}: no such commands file") from None
    except IsADirectoryError:
        raise UsageError(f"--commands {path}: is a directory, not a commands file") from None
    except UnicodeDecodeError as exc:
        raise UsageError(f"--commands {path}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise UsageError(f"--commands {path}: cannot read: {exc.strerror}") from None


def apply_commands_argument(
    scenario: Scenario, args: argparse.Namespace, command: str
) -> tuple[Scenario, Commands | None]:
    """The scenario under --commands (itself without it), and the commands read; a script's
    refusals printed, one line each, on stderr, naming the command's key in the file as every
    bad-input line does (`flotilla COMMAND: FILE: command[4] (at 15 s, speed 40 m/s): refused:
    REASON`)."""
    if args.commands is None:
        return scenario, None
    path = resolve(args.commands, COMMANDS_DIR)
    out, commands = read_commands(path, scenario)
    for r in commands.refusals:
        print(refusal_line(command, path, r), file=sys.stderr)
    return out, commands


def refusal_line(command: str, path: Path, r: Refusal) -> str:
    """One line (the reason's own line breaks folded) about a script's refused command."""
    reason = " ".join(r.reason.split())
    return (f"flotilla {command}: {path}: {r.key} (at {r.at_s:g} s, {describe(r.command)}): "
            f"refused: {reason}")


def write_records(out: Path, commands: Commands) -> Path:
    """DIR/commands.jsonl: the records the run replays (whole or not at all)."""
    path = out / COMMANDS_JSONL
    atomic_file.write_text(path, format_records(commands.records))
    return path


def commands_document(commands: Commands, dt: float) -> dict[str, Any]:
    """metrics.json's `commands`: the file replayed, each accepted command (its effective step
    and time, what it was) and each refused one (when, its key in the script, what, why)."""
    return {
        "source": str(commands.source),
        "scripted": commands.scripted,
        "accepted": [{"step": r.step, "t_s": r.step * dt, "what": describe(r.command),
                      "command": encode(r.command)} for r in commands.records],
        "refused": [{"step": r.step, "at_s": r.at_s, "key": r.key,
                     "what": describe(r.command), "reason": r.reason}
                    for r in commands.refusals],
    }
