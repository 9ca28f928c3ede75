"""What `flotilla run` is told: the launch's configuration, fixed before any process starts,
and the one function that builds it from the command line, checking every input (a bad one
is one line, UsageError: exit code 2)."""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from pathlib import Path

from flotilla.agents import transport
from flotilla.common.network.placement import Placement, one_host
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire import keys
from flotilla.launch.errors import UsageError
from flotilla.launch.fleet import ros2_live
from flotilla.launch.inputs.commands_file import Commands, apply_commands_argument, write_records
from flotilla.launch.inputs.hosts_file import check_host, load_placement
from flotilla.launch.inputs.network_flags import (
    apply_network_arguments,
    network_argv,
    with_budget,
)
from flotilla.launch.inputs.scenario_file import keep_with_run, load_scenario, resolve
from flotilla.launch.inputs.sea_flags import apply_sea_arguments, sea_argv
from flotilla.launch.results.run_dir import RUN_FILES, claim
from flotilla.launch.viewing.viewer import default_viewer


@dataclass(frozen=True)
class LaunchConfig:
    """Everything about a launch that is decided before any process starts."""

    scenario: Scenario  # with the network and sea flags applied
    scenario_path: Path  # absolute: every process reads the scenario from there
    clock: str  # "lockstep" or "realtime"
    out: Path
    fleet: str  # the fleet's name in the Zenoh keys
    zenoh_mode: str  # "peer" or "router"
    # the fleet file's, or one host's loopback on ports drawn free as the run starts
    placement: Placement
    host: str  # which host of the placement this launcher runs ("local" on one host)
    keys: Path | None  # across hosts: this host's credentials; None: made for this run, or none
    secure: bool
    quiet: bool
    plot: bool
    recording: bool
    viewer_kind: str  # "native", "web" or "none"
    viewer_url: str | None  # --connect-viewer: a viewer already running
    ros2: bool
    schedule: str
    network_argv: tuple[str, ...]  # the network flags, handed on to every vessel
    sea_argv: tuple[str, ...] = ()  # the sea flags, likewise
    fail_on_violation: bool = False  # exit 4 where two vessels came too close
    # --commands: what was replayed (the scenario is the commanded one), and the flag every
    # process is handed, naming the records written in DIR (a script decided once, here)
    commands: Commands | None = None
    commands_argv: tuple[str, ...] = ()

    @property
    def coordinator(self) -> bool:
        """Whether this launcher starts the fleet (and runs the observer): on one host, always;
        across hosts, only on the fleet file's coordinator."""
        return self.placement.coordinator == self.host

    @property
    def local_vessels(self) -> list[int]:
        return list(self.placement.hosts[self.host].vessels)

    @property
    def observed(self) -> bool:
        """Whether an observer process runs: on the coordinator, if the fleet file places one
        and the run wants one."""
        return self.coordinator and self.placement.observer and _wants_observer(
            self.clock, self.recording, self.viewer_kind, self.viewer_url, self.ros2
        )


def _wants_observer(
    clock: str, recording: bool, viewer_kind: str, viewer_url: str | None, ros2: bool
) -> bool:
    """In realtime, to record; in lockstep, only to feed a live viewer or the ROS 2 view (the
    recording is made from the logs at the end)."""
    wants_view = viewer_kind != "none" or viewer_url is not None
    return recording and (clock == "realtime" or wants_view or ros2)


def launch_config(args: argparse.Namespace) -> LaunchConfig:
    """The launch that `flotilla run`'s arguments describe, every input checked; then the run
    directory claimed (an earlier run's files removed with --force, refused without) and, on
    one host, the ports drawn."""
    scenario = apply_network_arguments(load_scenario(args.scenario), args)
    scenario = apply_sea_arguments(scenario, args)
    placement, host = _placement_from_args(args, scenario)
    if placement is not None and placement.max_kbit_s is not None and args.max_kbit_s is None:
        # the fleet file's budget, handed on to the vessels as the flag would be
        args.max_kbit_s = placement.max_kbit_s
        scenario = with_budget(scenario, args.max_kbit_s, f"{args.hosts}: max_kbit_s")
    # read (and a script decided) before the run directory is claimed: FILE may be DIR's own
    scenario, commands = apply_commands_argument(scenario, args, "run")
    fleet = args.fleet or (placement.fleet if placement else None)
    # one host: a fleet name of its own, so that two runs on one machine never mix; across
    # hosts, every host must say the same name
    fleet = fleet or (scenario.name if placement else f"{scenario.name}-{os.getpid()}")
    try:
        keys.check_fleet(fleet)
    except ValueError as exc:
        raise UsageError(f"--fleet: {exc}") from None
    process_faults = sorted({f.kind for f in scenario.faults if f.kind in ("kill", "freeze")})
    if process_faults and args.clock != "realtime":
        raise UsageError(
            f"fault kinds {', '.join(process_faults)} act on processes on the wall "
            "clock: run them with --clock realtime (cuts work in both clocks)"
        )
    if process_faults and placement is not None:
        raise UsageError(
            f"fault kinds {', '.join(process_faults)} are played by one launcher on its own "
            "processes: across hosts, kill or stop the vessel's process on its host by hand"
        )
    if args.no_recording and (args.viewer not in (None, "none") or args.connect_viewer):
        raise UsageError("--no-recording runs no observer, so there is nothing to view: "
                         "leave out --viewer and --connect-viewer")
    ros2_live.check(args)
    out: Path = args.out or Path("runs") / scenario.name
    # the vessels' logs append: an earlier run's are removed (with --force), never mixed in
    claim(out, RUN_FILES, args.force, vessels=True, source=resolve(args.scenario))
    (out / "vessels").mkdir(exist_ok=True)
    keep_with_run(args.scenario, out)
    commands_argv = () if commands is None else (
        "--commands", str(write_records(out, commands).resolve()))
    zenoh_mode = placement.zenoh if placement else (args.zenoh or "peer")
    viewer_kind = "none" if args.connect_viewer else (args.viewer or default_viewer())
    recording = not args.no_recording
    if placement is None:
        wants = _wants_observer(args.clock, recording, viewer_kind, args.connect_viewer, args.ros2)
        n = len(scenario.formation.order)
        placement = one_host(scenario.formation, transport.free_tcp_ports(n + 3), zenoh_mode, wants)
    return LaunchConfig(
        scenario=scenario,
        scenario_path=resolve(args.scenario).resolve(),
        clock=args.clock,
        out=out,
        fleet=fleet,
        zenoh_mode=zenoh_mode,
        placement=placement,
        host=host,
        keys=args.keys,
        secure=not args.insecure,
        fail_on_violation=args.fail_on_violation,
        quiet=args.quiet,
        plot=args.plot,
        recording=recording,
        viewer_kind=viewer_kind,
        viewer_url=args.connect_viewer,
        ros2=args.ros2,
        schedule=args.schedule,
        network_argv=tuple(network_argv(args)),
        sea_argv=tuple(sea_argv(args)),
        commands=commands,
        commands_argv=commands_argv,
    )


def _placement_from_args(
    args: argparse.Namespace, scenario: Scenario
) -> tuple[Placement | None, str]:
    """The fleet file's placement and this host's name; (None, "local") on one host."""
    if args.hosts is None:
        for flag, value in (("--host", args.host), ("--keys", args.keys)):
            if value is not None:
                raise UsageError(f"{flag} places this host in a fleet file: give --hosts FILE")
        return None, "local"
    placement = load_placement(args.hosts, scenario.formation)
    host = check_host(placement, args.host, args.hosts)
    if args.zenoh is not None and args.zenoh != placement.zenoh:
        raise UsageError(
            f"--zenoh {args.zenoh}: {args.hosts} says zenoh = {placement.zenoh!r}, and every "
            "host must agree: set it in the file"
        )
    if args.insecure and args.keys is not None:
        raise UsageError("--insecure runs without credentials: leave out --keys")
    if args.insecure and placement.link == "quic":
        raise UsageError(
            f"--insecure: {args.hosts} says link = \"quic\", which is always TLS and needs "
            "the fleet's credentials: set link = \"tcp\" there for an insecure fleet"
        )
    if not args.insecure and args.keys is None:
        raise UsageError(
            f"--hosts: a fleet across hosts needs this host's credentials: make them once with "
            f"`flotilla keys SCENARIO --hosts {args.hosts} --out DIR`, copy DIR/{host} here "
            "and pass --keys DIR/" + host + " (or --insecure on a closed network)"
        )
    return placement, host
