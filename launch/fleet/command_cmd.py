"""`flotilla command`: one command to a running fleet's leader, and its answer in one line
(docs/operations.md; the session is launch.operator's).

Exit codes: 0 accepted, 1 refused, 2 bad input (an argument, a file, a value: one line naming
it), 3 no answer (no leader answered in time, or none could be reached).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from flotilla.agents.transport import TransportError
from flotilla.common.mission.commands import Command, CommandError, decode
from flotilla.common.wire import keys
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.hosts_file import load_placement
from flotilla.launch.inputs.scenario_file import TomlFileError, load_scenario, read_toml
from flotilla.launch.operator import (
    TIMEOUT_S,
    Connection,
    NoAnswer,
    Operator,
    describe,
    fleet_connection,
    run_connection,
)

EXIT_ACCEPTED, EXIT_REFUSED, EXIT_NO_ANSWER = 0, 1, 3


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "command",
        help="send a command to a running fleet (the operator's): waypoints, speed, goto, "
        "hold, resume, formation, abort",
        description="Send one command to the leader of a running fleet and print its answer: "
        "accepted (with the step it takes effect) or refused (with the reason). Exit 0 "
        "accepted, 1 refused, 2 bad input, 3 no answer. Only the fleet's operator "
        "certificate may command it (docs/operations.md).",
    )
    p.add_argument("target", type=Path, metavar="RUN_DIR_OR_FLEET",
                   help="the directory of a `flotilla run` going on on this host, or a fleet "
                   "file (`--hosts`; then --scenario and --keys)")
    p.add_argument("--scenario", default=None, help="with a fleet file: the fleet's scenario")
    p.add_argument("--keys", type=Path, default=None, metavar="DIR",
                   help="with a fleet file: the operator's credentials (`flotilla keys "
                   "--hosts`'s DIR/operator)")
    p.add_argument("--fleet", default=None,
                   help="with a fleet file: the fleet's name (default: the file's, else the "
                   "scenario's name)")
    p.add_argument("--timeout", type=float, default=TIMEOUT_S, metavar="S",
                   help=f"how long to wait for the answer (default {TIMEOUT_S:g} s)")
    p.add_argument("--name", default=None, help="the operator's name in the leader's log "
                   "(default: your login)")
    kinds = p.add_subparsers(dest="kind", required=True, metavar="COMMAND")
    kinds.add_parser("waypoints", help="new waypoints: FILE (TOML) has points = [[x, y], ...] "
                     "and may say append = true, speed, turn_radius").add_argument(
                         "file", type=Path, metavar="FILE")
    kinds.add_parser("speed", help="travel at V m/s").add_argument("speed", type=float,
                                                                   metavar="V")
    goto = kinds.add_parser("goto", help="go to (X, Y) and hold there")
    goto.add_argument("x", type=float, metavar="X")
    goto.add_argument("y", type=float, metavar="Y")
    kinds.add_parser("hold", help="come smoothly to rest and hold")
    kinds.add_parser("resume", help="resume the mission after a hold")
    kinds.add_parser("formation", help="new slots: FILE (TOML) has duration_s and a [slots] "
                     "table, e.g. 1 = [-5.0, 5.0]").add_argument("file", type=Path,
                                                                 metavar="FILE")
    kinds.add_parser("abort", help="end the mission: every vessel holds, the run ends")
    p.set_defaults(handler=run)


def command_of(args: argparse.Namespace) -> Command:
    """The command the arguments say, checked as a commands file's (CommandError, UsageError:
    one line naming the problem)."""
    kind = args.kind
    if kind in ("waypoints", "formation"):
        try:
            data = read_toml(args.file, f"{kind} file")
        except TomlFileError as exc:
            raise UsageError(str(exc)) from None
        if data.get("kind", kind) != kind:
            raise UsageError(f"{args.file}: kind = {data['kind']!r}, but this is a {kind} "
                             "command")
        try:
            return decode({**data, "kind": kind}, "")
        except CommandError as exc:
            raise UsageError(f"{args.file}: {exc}") from None
    fields = {"speed": {"speed": getattr(args, "speed", None)},
              "goto": {"x": getattr(args, "x", None), "y": getattr(args, "y", None)}}
    return decode({"kind": kind, **fields.get(kind, {})}, "")


def connection_of(args: argparse.Namespace) -> Connection:
    """Where the fleet is: a run directory's connection, or a fleet file's with --keys."""
    target: Path = args.target
    if target.is_dir():
        for flag in ("scenario", "keys", "fleet"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag}: a run directory says it; it is for a fleet file")
        return run_connection(target)
    if not target.is_file():
        raise UsageError(f"{target}: no such run directory or fleet file")
    if args.scenario is None or args.keys is None:
        raise UsageError(f"{target}: a fleet file needs --scenario (the fleet's) and --keys "
                         "(the operator's credentials)")
    scenario = load_scenario(args.scenario, check_reference=False)
    placement = load_placement(target, scenario.formation)
    fleet = args.fleet or placement.fleet or scenario.name
    try:
        keys.check_fleet(fleet)
    except ValueError as exc:
        raise UsageError(f"--fleet: {exc}") from None
    return fleet_connection(placement, fleet, args.keys)


def run(args: argparse.Namespace) -> int:
    if not args.timeout > 0:
        raise UsageError(f"--timeout {args.timeout:g}: expected a positive number of seconds")
    command = command_of(args)
    connection = connection_of(args)
    try:
        with Operator(connection, args.name, args.timeout) as operator:
            answer = operator.send(command)
    except (NoAnswer, TransportError) as exc:
        print(f"flotilla command: no answer: {exc}", file=sys.stderr)
        return EXIT_NO_ANSWER
    print(describe(command, answer))
    return EXIT_ACCEPTED if answer.accepted else EXIT_REFUSED
