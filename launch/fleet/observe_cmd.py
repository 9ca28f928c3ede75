"""`flotilla observe`: the command line of the observer process (observer/process.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from flotilla.agents import transport
from flotilla.launch.errors import UsageError
from flotilla.launch.fleet import ros2_live
from flotilla.launch.inputs.commands_file import add_commands_argument, apply_commands_argument
from flotilla.launch.inputs.flags import MAX_PID, add_lease_argument, count, out_dir
from flotilla.launch.inputs.scenario_file import load_scenario
from flotilla.launch.inputs.sea_flags import add_sea_arguments, apply_sea_arguments


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "observe",
        help="record a running fleet to Rerun (and stream it to a viewer)",
        description="Subscribe to every vessel's telemetry and log it to DIR/recording.rrd and, "
        "with --connect-viewer, live to a Rerun viewer. Ends when every vessel's last step "
        "has been seen, or on SIGTERM / Ctrl-C.",
    )
    p.add_argument("scenario", help="scenario file, or the name of a bundled one")
    p.add_argument("--fleet", default=None, help="fleet name (default: the scenario's name)")
    p.add_argument("--out", type=out_dir, default=None, help="run directory (default runs/NAME)")
    p.add_argument(
        "--connect-viewer",
        default=None,
        metavar="URL",
        help="a viewer's gRPC address, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    ros2_live.add_argument(p)
    p.add_argument("--exit-with-parent", type=count(1, MAX_PID), default=None,
                   help=argparse.SUPPRESS)
    transport.add_zenoh_arguments(p)
    add_lease_argument(p)
    add_sea_arguments(p)  # the recording shows the run's sea
    add_commands_argument(p)  # and its commanded slots and path
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    scenario = apply_sea_arguments(load_scenario(args.scenario, check_reference=False), args)
    scenario, commands = apply_commands_argument(scenario, args, "observe")
    # here, not at module level: every `flotilla` process imports this module, and vessel
    # processes must not pay for rerun (about 0.8 s and 90 MB)
    from flotilla.observer.process import ObserverOptions, observe

    zenoh = transport.options_from_args(args)
    warning = transport.insecure_warning(zenoh)
    if warning:
        print(f"flotilla observe: {warning}", file=sys.stderr, flush=True)
    try:
        return observe(
            ObserverOptions(
                scenario,
                args.fleet or scenario.name,
                args.out or Path("runs") / scenario.name,
                zenoh,
                args.connect_viewer,
                args.exit_with_parent,
                args.ros2,
                commands=() if commands is None else commands.records,
                refusals=() if commands is None else commands.refusals,
            )
        )
    except transport.TransportError as exc:
        raise UsageError(str(exc)) from None
