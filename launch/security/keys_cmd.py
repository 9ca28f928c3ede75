"""`flotilla keys`: the credentials of a fleet started by hand, on one host or several.

The same files as `flotilla run` makes for itself in DIR/.secrets: a CA, a certificate and key
per process, and each process's Zenoh config (mutual TLS, the fleet's access control). Copy a
process's three files (its .json5, .pem and .key, plus ca.pem) to its host, keep them 0600, and
start it with `--config FILE.json5` and tls/ endpoints.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from flotilla.common.network import access
from flotilla.common.network.placement import Placement
from flotilla.common.wire import keys
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.hosts_file import load_placement
from flotilla.launch.inputs.scenario_file import load_scenario
from flotilla.launch.security.credentials import (
    CA_FILE,
    OPERATOR_DIR,
    CredentialsError,
    write_fleet,
)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "keys",
        help="make the certificates and Zenoh configs of a fleet started by hand",
        description="Write DIR (it must not exist; mode 0700) with a new certificate authority, "
        "a certificate and private key (0600) per process of the scenario's fleet, and a Zenoh "
        "config per process: TLS links only, mutual authentication, and access control from "
        "the communication graph (a vessel publishes only its own keys and subscribes only to "
        "its in-neighbours'). Start each process with --config DIR/<name>.json5.",
    )
    p.add_argument("scenario", help="scenario file, or the name of a bundled one")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="directory to create")
    p.add_argument(
        "--fleet", default=None, help="fleet name in the Zenoh keys (default: the scenario's name)"
    )
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME=ADDR",
        help="the address (IP or DNS name) other processes dial to reach process NAME "
        "(leader, vessel-<id>, observer, launcher, router); repeatable; default 127.0.0.1",
    )
    p.add_argument(
        "--install-dir",
        type=Path,
        default=None,
        metavar="PATH",
        help="where the files will be on every host (the configs name their key files by "
        "absolute path; default: DIR)",
    )
    p.add_argument(
        "--hosts",
        type=Path,
        default=None,
        metavar="FILE",
        help="fleet file (see `flotilla run --hosts`): addresses, router and observer from it, "
        "and a directory per host, DIR/<host>, with only that host's keys",
    )
    p.add_argument("--no-observer", action="store_true", help="no observer in this fleet")
    p.add_argument(
        "--router", action="store_true", help="vessels are clients of a router (flotilla router)"
    )
    p.add_argument(
        "--ros2",
        action="store_true",
        help="the observer publishes the ROS 2 view (flotilla observe --ros2), and ros2.json5 "
        "is the config of a zenoh-bridge-ros2dds that reads it",
    )
    p.set_defaults(handler=run)


def _hosts(pairs: list[str], known: set[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for pair in pairs:
        name, sep, addr = pair.partition("=")
        if not sep or not addr.strip():
            raise UsageError(f"--host {pair!r}: expected NAME=ADDR, e.g. vessel-1=10.0.0.2")
        if name not in known:
            names = ", ".join(sorted(known))
            raise UsageError(f"--host {pair!r}: no process {name!r} (one of {names})")
        out[name] = addr.strip()
    return out


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario, check_reference=False)
    placement = None
    if args.hosts is not None:
        for flag, given in (("--host", args.host), ("--router", args.router),
                            ("--no-observer", args.no_observer)):
            if given:
                raise UsageError(f"{flag}: with --hosts, the fleet file says it")
        placement = load_placement(args.hosts, scenario.formation)
    try:
        fleet = keys.check_fleet(args.fleet or (placement and placement.fleet) or scenario.name)
    except ValueError as exc:
        raise UsageError(f"--fleet: {exc}") from None
    observed = placement.observer if placement else not args.no_observer
    router = placement.zenoh == "router" if placement else args.router
    presence = scenario.safety.filter.on  # the vessels sense each other
    grants = access.grants(scenario.formation, fleet, observed, router, args.ros2, presence)
    known = {g.subject for g in grants}
    hosts = _hosts(args.host, known)
    if args.out.exists():
        raise UsageError(f"--out {args.out}: exists (credentials are never written over)")
    if not args.out.parent.is_dir():
        raise UsageError(f"--out {args.out}: no directory {args.out.parent}")
    try:
        creds = write_fleet(
            args.out, scenario.formation, fleet, observed, router, hosts, args.install_dir,
            placement, ros2=args.ros2, presence=presence,
        )
    except CredentialsError as exc:
        raise UsageError(f"--hosts {args.hosts}: {exc}") from None
    if placement is not None:
        _print_hosts(args, placement, fleet)
        return 0
    where = (args.install_dir or args.out).absolute()
    print(f"wrote {args.out}/: {CA_FILE} and, for each of {', '.join(sorted(creds))}:")
    print("  NAME.json5 (its Zenoh config), NAME.pem (certificate), NAME.key (private key, 0600)")
    print(f"install each process's three files and {CA_FILE} in {where}/ on its host, e.g. "
          f"for vessel 1 of fleet {fleet!r}:")
    print(
        f"  flotilla vessel {args.scenario} --id 1 --fleet {fleet} --config "
        f"{where}/vessel-1.json5 --listen tls/<its address>:<port> "
        "--connect tls/<each in-neighbour's address>:<port>"
    )
    print("operator.json5 is the operator's: the one certificate that may command the fleet "
          "(flotilla command; docs/operations.md)")
    return 0


def _print_hosts(args: argparse.Namespace, placement: Placement, fleet: str) -> None:
    print(f"wrote {args.out}/: a directory per host, each with {CA_FILE} and its processes' "
          "NAME.json5, NAME.pem, NAME.key (0600):")
    for name in placement.hosts:
        there = (args.install_dir or args.out / name).absolute()
        listens = ", ".join(
            f"{who} {placement.endpoint(who, True)}" for who in placement.subjects_on(name)
        )
        print(f"  {args.out / name}/ -> {there}/ on host {name}: {listens}")
        print(
            f"    then on {name}: flotilla run {args.scenario} --hosts {args.hosts} "
            f"--host {name} --keys {there} --fleet {fleet} --clock realtime"
        )
    print(f"  {args.out / OPERATOR_DIR}/: the operator's credentials, the one certificate that "
          f"may command the fleet: flotilla command {args.hosts} --scenario {args.scenario} "
          f"--keys {args.out / OPERATOR_DIR} speed V (docs/operations.md)")
