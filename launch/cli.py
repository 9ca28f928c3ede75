"""The `flotilla` command: one entry point, a subcommand per way of running a fleet.

Exit codes: 0 the formation converged, 1 it did not, 2 bad input (scenario, arguments).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from common.config import ScenarioError
from launch import (
    generate_cmd,
    merge,
    observe_cmd,
    process_cmds,
    run_cmd,
    simulate_cmd,
    sweep_cmd,
    view_cmd,
)
from launch.errors import UsageError

EXIT_CONVERGED, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT = 0, 1, 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flotilla",
        description="Decentralized sliding-mode formation control of underactuated surface "
        "vessels: simulate a fleet, or run it as one OS process per vessel over Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    simulate_cmd.add_parser(sub)
    run_cmd.add_parser(sub)
    process_cmds.add_parsers(sub)
    observe_cmd.add_parser(sub)
    view_cmd.add_parsers(sub)
    sweep_cmd.add_parser(sub)
    merge.add_parser(sub)
    generate_cmd.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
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
