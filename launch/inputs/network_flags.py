"""Network impairment flags shared by `simulate`, `run`, `vessel`, `leader` and `sweep`.

They override the scenario's [network] defaults for every link (per-link tables keep their own
values for what the flag does not set).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from flotilla.common.link.send_rate import budget_problem
from flotilla.common.scenario.bounds import SEED
from flotilla.common.scenario.scenario import Scenario, with_network
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.flags import count, field_flag


def add_network_arguments(p: argparse.ArgumentParser, processes: bool = False) -> None:
    """The flags; with `processes` (commands that start vessel processes) the link budget."""
    g = p.add_argument_group("network impairments (every link; override the scenario)")
    g.add_argument(
        "--delay",
        type=field_flag("delay_ms"),
        default=None,
        metavar="MS",
        help="constant delay per message, ms (lockstep: rounded to whole steps)",
    )
    g.add_argument(
        "--jitter",
        type=field_flag("jitter_ms"),
        default=None,
        metavar="MS",
        help="uniform extra delay on [0, MS] per message",
    )
    g.add_argument(
        "--loss",
        type=field_flag("loss"),
        default=None,
        metavar="P",
        help="probability that a message is lost",
    )
    g.add_argument(
        "--compensate",
        choices=("on", "off"),
        default=None,
        help="predict each neighbour forward by its message's age",
    )
    if processes:
        g.add_argument(
            "--max-kbit-s",
            type=field_flag("max_kbit_s"),
            default=None,
            metavar="KBIT",
            help="realtime: the most each vessel's state stream may take on one link, kbit/s "
            "on the air (the sender lowers its rate to fit)",
        )
    g.add_argument(
        "--net-seed",
        type=count(0, SEED),
        default=None,
        metavar="S",
        help="seed of the impairments (same seed, same faults)",
    )


def network_argv(args: argparse.Namespace) -> list[str]:
    """The same flags, to hand on to the vessel processes."""
    out: list[str] = []
    for flag, value in (
        ("--delay", args.delay),
        ("--jitter", args.jitter),
        ("--loss", args.loss),
        ("--compensate", args.compensate),
        ("--max-kbit-s", getattr(args, "max_kbit_s", None)),
        ("--net-seed", args.net_seed),
    ):
        if value is not None:
            out += [flag, str(value)]
    return out


def apply_network_arguments(scenario: Scenario, args: argparse.Namespace) -> Scenario:
    """The flags' values, already held by argparse to the fields' ranges (flag_checks); a
    budget too thin for the state stream is a UsageError."""
    compensate = None if args.compensate is None else args.compensate == "on"
    out = with_network(scenario, args.delay, args.jitter, args.loss, compensate, args.net_seed)
    budget = getattr(args, "max_kbit_s", None)
    return out if budget is None else with_budget(out, budget, "--max-kbit-s")


def with_budget(scenario: Scenario, max_kbit_s: float, where: str) -> Scenario:
    """The scenario with a link budget (from `where`: a flag, a fleet file's field), or a
    UsageError naming `where` if the budget cannot carry the state stream."""
    problem = budget_problem(max_kbit_s, scenario.network.policy.lost_after_s)
    if problem is not None:
        raise UsageError(f"{where}: {problem}")
    return replace(scenario, network=replace(scenario.network, max_kbit_s=max_kbit_s))
