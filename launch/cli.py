"""The `flotilla` command: one entry point, a subcommand per way of running a fleet.

Exit codes: 0 the formation converged, 1 it did not, 2 bad input (scenario, arguments), 3 a
vessel process failed (`run`), 4 two vessels came closer than the safety distance (where asked
with --fail-on-violation: launch.inputs.flags.EXIT_SAFETY_VIOLATION), 130 interrupted.
`command` has its own: 0 accepted, 1 refused, 2 bad input, 3 no answer.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from flotilla.common.scenario.table import ScenarioError
from flotilla.launch.errors import UsageError

EXIT_CONVERGED, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT = 0, 1, 2

# The module that defines each subcommand, in the order of `flotilla --help`.
COMMANDS = {
    "simulate": "flotilla.launch.studies.simulate_cmd",
    "run": "flotilla.launch.fleet.run_cmd",
    "vessel": "flotilla.launch.fleet.process_cmds",
    "leader": "flotilla.launch.fleet.process_cmds",
    "router": "flotilla.launch.fleet.process_cmds",
    "keys": "flotilla.launch.security.keys_cmd",
    "command": "flotilla.launch.fleet.command_cmd",
    "observe": "flotilla.launch.fleet.observe_cmd",
    "view": "flotilla.launch.viewing.view_cmd",
    "plot": "flotilla.launch.viewing.view_cmd",
    "sweep": "flotilla.launch.studies.sweep_cmd",
    "merge": "flotilla.launch.results.merge",
    "export": "flotilla.launch.results.export_cmd",
    "generate": "flotilla.launch.studies.generate_cmd",
}


class OneLineParser(argparse.ArgumentParser):
    """argparse, with its errors on one line (`flotilla run: error: argument --delay: ...`)
    as every other bad input: the usage it would print is what --help is for."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Every subcommand; or, given one, only the module that defines it: a vessel process
    (a hundred of them start at once) then imports what it runs and nothing else."""
    parser = OneLineParser(
        prog="flotilla",
        description="Decentralized sliding-mode formation control of underactuated surface "
        "vessels: simulate a fleet, or run it as one OS process per vessel over Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = [COMMANDS[command]] if command in COMMANDS else dict.fromkeys(COMMANDS.values())
    for name in modules:
        module = importlib.import_module(name)
        add = module.add_parsers if hasattr(module, "add_parsers") else module.add_parser
        add(sub)
    return parser


def compile_cache_dir() -> str:
    """Where numba keeps the compiled kernel (common.simulation.compiled adds a directory per
    kernel source): $NUMBA_CACHE_DIR if set, else the user's cache, ~/.cache/flotilla/numba."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.environ.get("NUMBA_CACHE_DIR") or os.path.join(base, "flotilla", "numba")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    os.environ["NUMBA_CACHE_DIR"] = compile_cache_dir()  # read when numba is imported
    parser = build_parser(argv[0] if argv else None)
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except (ScenarioError, UsageError) as exc:
        print(f"flotilla {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"flotilla {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output went away (`flotilla ... | head`): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
