"""`flotilla leader`, `flotilla vessel`, `flotilla router`: one process each, startable by hand
on any machine; `flotilla run` only starts them for you."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from flotilla.agents import mission_follow, transport
from flotilla.agents.process import run_process
from flotilla.agents.shell import HookFactory, ProcessOptions, Stepper
from flotilla.common.formation.graph import LEADER
from flotilla.common.network.schedule import SCHEDULES, phase
from flotilla.common.scenario.bounds import MAX_VESSEL_ID
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.vessels import make_follower
from flotilla.common.wire import keys
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.commands_file import add_commands_argument, apply_commands_argument
from flotilla.launch.inputs.flags import MAX_PID, add_lease_argument, count, out_dir, start_time
from flotilla.launch.inputs.network_flags import add_network_arguments, apply_network_arguments
from flotilla.launch.inputs.scenario_file import load_scenario
from flotilla.launch.inputs.sea_flags import add_sea_arguments, apply_sea_arguments
from flotilla.launch.results.run_dir import add_force_argument, claim_vessel_log
from flotilla.leader import mission_control
from flotilla.leader.vessel import VesselLeader
from flotilla.leader.virtual import VirtualLeader


def _common_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario file, or the name of a bundled one")
    p.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep: step k from the neighbours' step-k messages (deterministic); "
        "realtime: step on the wall clock (default lockstep)",
    )
    p.add_argument(
        "--fleet",
        default=None,
        help="fleet name in the Zenoh keys flotilla/<fleet>/<id>/... "
        "(default: the scenario's name)",
    )
    p.add_argument(
        "--out",
        type=out_dir,
        default=None,
        help="run directory; the vessel writes DIR/vessels/<id>.* (default runs/NAME)",
    )
    p.add_argument(
        "--start-at",
        type=start_time,
        default=None,
        metavar="WHEN",
        help="realtime: wall-clock start, as Unix time or now+SECONDS "
        "(default: wait for the launcher's start message)",
    )
    p.add_argument("--exit-with-parent", type=count(1, MAX_PID), default=None,
                   help=argparse.SUPPRESS)
    p.add_argument("--await-start", action="store_true", help=argparse.SUPPRESS)
    p.add_argument(
        "--resume",
        action="store_true",
        help="realtime: carry on from this vessel's own log in DIR (after a crash); "
        "the plant drifted with no thrust while the process was down",
    )
    add_force_argument(p)
    add_schedule_argument(p)
    transport.add_zenoh_arguments(p)
    add_lease_argument(p)
    add_network_arguments(p, processes=True)
    add_sea_arguments(p)
    add_commands_argument(p)


def add_schedule_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--schedule",
        choices=SCHEDULES,
        default="staggered",
        help="realtime: staggered (each vessel steps at its own phase of the period, after its "
        "in-neighbours) or aligned (all at the same instants; default staggered)",
    )


def add_parsers(sub: Any) -> None:
    p = sub.add_parser(
        "vessel",
        help="run one follower vessel (plant + controller) as this process",
        description="One follower vessel: simulates its own plant, runs its own controller, "
        "subscribes to its in-neighbours' state and publishes its own over Zenoh.",
    )
    _common_arguments(p)
    p.add_argument(
        "--id", type=count(0, MAX_VESSEL_ID), required=True, help="the follower's vessel id"
    )
    p.set_defaults(handler=run_vessel)

    p = sub.add_parser(
        "leader",
        help="run the leader (vessel 0) as this process",
        description="The leader (vessel 0). Virtual (the default): publishes the feasible "
        "reference trajectory (eqs. 2-3) with its first three derivatives over Zenoh. A real "
        "leader ([leader] kind = \"vessel\"): a vessel with its own plant that tracks that "
        "reference and publishes its actual state.",
    )
    _common_arguments(p)
    p.set_defaults(handler=run_leader)

    p = sub.add_parser(
        "router",
        help="run a Zenoh router for a fleet whose vessels are clients",
        description="A Zenoh router: vessels started with --mode client --connect <its "
        "endpoint> exchange state through it. Runs until interrupted.",
    )
    transport.add_zenoh_arguments(p)
    add_lease_argument(p)
    p.set_defaults(handler=run_router)


def _options(args: argparse.Namespace, scenario: Scenario, vessel: int) -> ProcessOptions:
    try:
        fleet = keys.check_fleet(args.fleet or scenario.name)
    except ValueError as exc:
        raise UsageError(f"--fleet: {exc}") from None
    out = args.out or Path("runs") / scenario.name
    if not args.resume:
        claim_vessel_log(out, vessel, args.force)
    return ProcessOptions(
        vessel=vessel,
        fleet=fleet,
        clock=args.clock,
        steps=scenario.steps,
        dt=scenario.dt,
        out_neighbours=scenario.formation.out_neighbours(vessel),
        zenoh=transport.options_from_args(args),
        out=out,
        start_at=args.start_at,  # flag_checks.start_time: Unix time
        exit_with_parent=args.exit_with_parent,
        resume=args.resume,
        phase=phase(scenario.formation, vessel, scenario.dt, args.schedule),
        down_after_s=scenario.network.policy.lost_after_s,
        lost_after_s=scenario.network.policy.lost_after_s,
        max_kbit_s=scenario.network.max_kbit_s,
        await_start=args.await_start,
        sensing_period=sensing_period(scenario),
        vessels=scenario.formation.order,
    )


def sensing_period(scenario: Scenario) -> int:
    """Steps between two sensing instants, where the vessels sense each other (the safety
    filter is on); 0 where they do not, and no presence goes over Zenoh."""
    if not scenario.safety.filter.on:
        return 0
    return scenario.safety.sensing.period_steps(scenario.dt)


def _warn_if_insecure(opts: transport.ZenohOptions, command: str) -> None:
    warning = transport.insecure_warning(opts)
    if warning:
        print(f"flotilla {command}: {warning}", file=sys.stderr, flush=True)


def _run(opts: ProcessOptions, stepper: Stepper, hook: HookFactory | None = None) -> int:
    _warn_if_insecure(opts.zenoh, "leader" if opts.vessel == LEADER else "vessel")
    try:
        return run_process(opts, stepper, hook)
    except transport.TransportError as exc:
        raise UsageError(str(exc)) from None


def run_vessel(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario, check_reference=False)  # the leader's business
    scenario = apply_sea_arguments(apply_network_arguments(scenario, args), args)
    scenario, commands = apply_commands_argument(scenario, args, "vessel")  # its slots
    if args.id == LEADER:
        raise UsageError("--id 0 is the leader: run `flotilla leader` for it")
    if args.id not in scenario.followers:
        raise UsageError(
            f"--id {args.id}: no such follower in scenario {scenario.name!r} "
            f"(followers: {', '.join(map(str, sorted(scenario.followers)))})"
        )
    follower = make_follower(scenario, args.id, lockstep=args.clock == "lockstep")
    opts = _options(args, scenario, args.id)
    known = () if commands is None else commands.records  # and the operator's: live
    return _run(opts, follower, mission_follow.hosted(opts.fleet, scenario, follower, known))


def run_leader(args: argparse.Namespace) -> int:
    scenario = apply_sea_arguments(load_scenario(args.scenario), args)
    scenario, commands = apply_commands_argument(scenario, args, "leader")  # re-planned
    leader: Stepper
    if scenario.leader.vessel is None:
        leader = VirtualLeader.from_scenario(scenario)
    else:  # [leader] kind = "vessel"
        leader = VesselLeader.from_scenario(scenario)
    opts = _options(args, scenario, LEADER)
    known = () if commands is None else commands.records  # the operator's follow: live
    insecure = bool(transport.insecure_warning(opts.zenoh))
    return _run(opts, leader, mission_control.hosted(opts.fleet, scenario, leader, opts.out,
                                                     known, args.resume, insecure))


def run_router(args: argparse.Namespace) -> int:
    opts = dataclasses.replace(transport.options_from_args(args), mode="router")
    _warn_if_insecure(opts, "router")
    import signal
    import threading

    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    try:
        with transport.session_scope(opts):
            print(
                f"zenoh router listening on {', '.join(opts.listen) or '(config)'}",
                file=sys.stderr,
                flush=True,
            )
            done.wait()
    except transport.TransportError as exc:
        raise UsageError(str(exc)) from None
    return 0
