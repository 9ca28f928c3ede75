"""`flotilla run`: the fleet as one OS process per vessel, over Zenoh, started for you.

The launcher starts the leader and every follower (and, with --zenoh router, a router), watches
them, and when they are done merges their own logs into the same trajectory.csv and
metrics.json as `flotilla simulate`. It never steps a vessel itself.

A run, top-down: its configuration from the command line (launch_config.py), the run's
credentials, the fleet's Zenoh topology (common/network/topology.py) as each process's flags
(process_argv.py), the router, the observer (observer_start.py) and the vessels started
(fleet_state.py), the watch until they end (watch.py, with the scripted faults of faults.py),
then the results.
"""

from __future__ import annotations

import argparse
import shutil
import signal
import socket
import sys
import time
from collections.abc import Mapping
from contextlib import nullcontext
from pathlib import Path
from typing import Any

from flotilla.agents import transport
from flotilla.agents.vessel_log import log_path
from flotilla.common.network import access
from flotilla.common.network.placement import ZENOH_MODES
from flotilla.common.network.topology import topology
from flotilla.common.wire import keys
from flotilla.launch.errors import UsageError
from flotilla.launch.fleet import ros2_live
from flotilla.launch.fleet.clock_server import ClockServer
from flotilla.launch.fleet.faults import FaultScript
from flotilla.launch.fleet.fleet_state import Child, FleetState
from flotilla.launch.fleet.launch_config import LaunchConfig, launch_config
from flotilla.launch.fleet.live_commands import run_commands
from flotilla.launch.fleet.observer_start import finish_observer, start_observer
from flotilla.launch.fleet.process_argv import (
    config_file,
    launcher_options,
    router_argv,
    vessel_argv,
    zenoh_argv,
)
from flotilla.launch.fleet.process_cmds import add_schedule_argument
from flotilla.launch.fleet.watch import UP_TIMEOUT_S, Watch
from flotilla.launch.inputs.commands_file import add_commands_argument, commands_document
from flotilla.launch.inputs.flags import add_fail_on_violation_argument, verdict_exit
from flotilla.launch.inputs.network_flags import add_network_arguments
from flotilla.launch.inputs.sea_flags import add_sea_arguments
from flotilla.launch.operator import Connection, leader_endpoint, write_connection
from flotilla.launch.results.files import violated
from flotilla.launch.results.merge import merge_run, report
from flotilla.launch.results.run_dir import add_force_argument
from flotilla.launch.security.credentials import (
    Credentials,
    CredentialsError,
    host_credentials,
    write_fleet,
)
from flotilla.launch.viewing.viewer import VIEWERS

SECRETS = ".secrets"  # DIR/.secrets: the run's certificates, keys and Zenoh configs (0700)
ROUTER_LISTEN_TIMEOUT_S = 20.0  # our own router; another host's may be started later: UP_TIMEOUT_S


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run the fleet as one OS process per vessel over Zenoh",
        description="Start the leader and one process per follower, exchanging state over "
        "Zenoh on loopback (mutual TLS with per-run certificates, access control from the "
        "graph; see --insecure), wait for the end, and write DIR/trajectory.csv and "
        "DIR/metrics.json. Exit code 0 converged, 1 not converged, 2 bad input, "
        "3 a vessel process failed, 4 (with --fail-on-violation) two vessels came closer than "
        "the safety distance.",
    )
    p.add_argument("scenario", help="scenario file, or the name of a bundled one")
    add_fail_on_violation_argument(p)
    p.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep (deterministic, as fast as possible, equals `simulate`) or "
        "realtime (every vessel on the wall clock at dt)",
    )
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/NAME)")
    p.add_argument(
        "--fleet",
        default=None,
        help="fleet name in the Zenoh keys (default: scenario name and launcher pid)",
    )
    p.add_argument(
        "--zenoh",
        choices=ZENOH_MODES,
        default=None,
        help="peer: every vessel listens on its own endpoint and connects to its "
        "in-neighbours (the links are the graph); router: a router process, vessels "
        "as clients (default peer; with --hosts, the fleet file says)",
    )
    g = p.add_argument_group("one fleet across several hosts (docs/several-machines.md)")
    g.add_argument(
        "--hosts",
        type=Path,
        default=None,
        metavar="FILE",
        help="fleet file placing the vessels on hosts, with each host's address; start "
        "only this host's processes (--host)",
    )
    g.add_argument("--host", default=None, metavar="NAME", help="which host of FILE this is")
    g.add_argument(
        "--keys",
        type=Path,
        default=None,
        metavar="DIR",
        help="with --hosts: this host's credentials, from `flotilla keys --hosts FILE` "
        "(required unless --insecure)",
    )
    p.add_argument(
        "--viewer",
        choices=VIEWERS,
        default=None,
        help="native: spawn the Rerun viewer; web: serve the web viewer on 127.0.0.1 "
        "and print its URL; none: only record DIR/recording.rrd (default: native "
        "where a display exists, otherwise none)",
    )
    p.add_argument(
        "--connect-viewer",
        default=None,
        metavar="URL",
        help="stream to a Rerun viewer already running at this gRPC address "
        "(e.g. rerun+http://127.0.0.1:9876/proxy) instead of starting one",
    )
    p.add_argument("--plot", action="store_true", help="write DIR/errors.png and DIR/paths.png")
    p.add_argument(
        "--no-recording",
        action="store_true",
        help="no observer process, no DIR/recording.rrd and no live view (trajectory.csv and "
        "metrics.json come from the vessels' own logs either way)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    add_force_argument(p)
    p.add_argument(
        "--insecure",
        action="store_true",
        help="plain TCP, no authentication, no access control: any process on the host can "
        "join the fleet, read it and steer it (for debugging only; default: mutual TLS with "
        "per-run certificates and access control from the graph)",
    )
    add_schedule_argument(p)
    add_network_arguments(p, processes=True)
    add_sea_arguments(p)
    add_commands_argument(p)
    ros2_live.add_argument(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    launch = launch_config(args)
    if not launch.secure:
        print(
            "flotilla run: WARNING: --insecure: plain TCP, no authentication, no access "
            "control; any process on this host can read and steer the fleet",
            file=sys.stderr,
            flush=True,
        )
    state = FleetState(launch.out)
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(sig: int, _frame: object) -> None:
        state.stop_signal = sig

    for s in previous:
        signal.signal(s, on_signal)
    secrets = launch.out / SECRETS
    try:
        return _run(launch, state, _credentials(launch, secrets))
    finally:
        state.stop_all()
        if launch.secure and launch.keys is None:
            # the run's keys die with it: nothing can join a fleet that no longer exists
            shutil.rmtree(secrets, ignore_errors=True)
        if state.viewer is not None and state.viewer.kind == "web":
            state.viewer.stop()  # a native viewer is the user's window: it stays
        for s, h in previous.items():
            signal.signal(s, h)


def _credentials(launch: LaunchConfig, secrets: Path) -> Mapping[str, Credentials] | None:
    """Every local process's credentials (None: an insecure run): across hosts, this host's
    from --keys; on one host, made for this run in ``secrets``."""
    if not launch.secure:
        return None
    if launch.keys is not None:
        try:
            credentials = host_credentials(launch.keys, launch.placement, launch.host, launch.fleet)
        except CredentialsError as exc:
            raise UsageError(str(exc)) from None
        bridge_config = launch.keys / f"{access.ROS2}.json5"
        if launch.ros2 and launch.coordinator and not bridge_config.exists():
            raise UsageError(
                f"--ros2: {launch.keys} has no ROS 2 view's credentials: make the keys with "
                "`flotilla keys --hosts FILE --ros2`"
            )
        return credentials
    shutil.rmtree(secrets, ignore_errors=True)  # a killed run's: its CA is worthless
    try:
        return write_fleet(
            secrets,
            launch.scenario.formation,
            launch.fleet,
            launch.observed,
            launch.zenoh_mode == "router",
            ros2=launch.ros2,
            presence=launch.scenario.safety.filter.on,
        )
    except OSError as exc:  # e.g. a DIR/.secrets left that is not ours to remove
        raise UsageError(f"cannot write the run's credentials in {secrets}: {exc}") from None


def _run(
    launch: LaunchConfig, state: FleetState, credentials: Mapping[str, Credentials] | None
) -> int:
    """This host's part of the run: the topology as flags, the router (router mode), the
    launcher's own session (on the coordinator), the observer and the vessels; the watch; the
    exit code."""
    sc = launch.scenario
    local = launch.local_vessels
    lease_ms = launch.placement.lease_ms
    topo = topology(launch.placement, sc.formation, launch.zenoh_mode, launch.secure, local,
                    presence=sc.safety.filter.on)
    vessel_zenoh = {
        v: zenoh_argv(s, config_file(credentials, access.subject(v)), lease_ms)
        for v, s in topo.vessels.items()
    }
    if launch.coordinator and launch.keys is None:
        # for `flotilla command DIR`: whom the operator dials, with the run's operator keys
        # (across hosts the operator's are elsewhere: `flotilla keys --hosts`'s DIR/operator)
        routed = launch.zenoh_mode == "router"
        write_connection(launch.out, Connection(
            launch.fleet, (leader_endpoint(launch.placement, routed, launch.secure),),
            config_file(credentials, access.OPERATOR)))
    if topo.router is not None:
        router = None
        if launch.coordinator:
            config = config_file(credentials, access.ROUTER)
            router = state.spawn("router", None, router_argv(topo.router, config))
        # a client cannot wait for its router in the background: it is up before them
        # a quic/ router is probed with a session: this host's launcher's credentials, or on
        # another host (which holds only its own processes' keys) one of its vessels'
        if launch.coordinator or local:
            prober = access.LAUNCHER if launch.coordinator else access.subject(min(local))
            _wait_listening(state, topo.router, router, config_file(credentials, prober))
    # the launcher's own session: only the coordinator's launcher has one
    own = None
    if launch.coordinator:
        own = launcher_options(topo.launcher, config_file(credentials, access.LAUNCHER), lease_ms)

    with transport.session_scope(own) if own is not None else nullcontext() as session:
        start_pub = None
        if session is not None:
            transport.subscribe(session, keys.progress_key(launch.fleet, "*"), state.on_progress)
            transport.watch_liveliness(session, keys.alive_key(launch.fleet, "*"), state.on_alive)
            transport.watch_liveliness(session, keys.observer_key(launch.fleet), state.on_observer)
            start_pub = session.declare_publisher(keys.start_key(launch.fleet))
            if launch.clock == "realtime":  # the fleet's clock is this launcher's: served by
                # a thread of its own (which holds it) until the session closes
                ClockServer(session, launch.fleet, sc.formation.order, sc.dt)
        elif not launch.quiet:
            print(
                f"host {launch.host}: vessels {', '.join(map(str, local))}; the start and the "
                f"progress are on host {launch.placement.coordinator}",
                file=sys.stderr,
                flush=True,
            )
        if launch.observed:
            # one host: DIR/.secrets; across hosts: the coordinator's --keys directory
            launcher_config = config_file(credentials, access.LAUNCHER)
            secrets = launcher_config.parent if launcher_config is not None else None
            observer_config = config_file(credentials, access.OBSERVER)
            observer_zenoh = zenoh_argv(topo.observer, observer_config, lease_ms)
            start_observer(launch, state, observer_zenoh, secrets)
        for v in local:
            state.spawn(access.subject(v), v, vessel_argv(launch, v, vessel_zenoh[v]))
        state.write_pids()
        faults = FaultScript(
            sc.faults, state, lambda v: vessel_argv(launch, v, vessel_zenoh[v]), launch.quiet
        )
        failed = Watch(launch, state, faults, list(sc.formation.order), start_pub).run()
        if failed is None and state.stop_signal is None:
            finish_observer(state)
    if state.stop_signal is not None:
        name = signal.Signals(state.stop_signal).name
        print(f"flotilla run: {name}: stopping every vessel", file=sys.stderr)
        state.stop_all()
        _write_results(launch, state.started, faults.log, partial=True)
        return 128 + state.stop_signal
    if failed is not None:
        who = "the router" if failed.vessel is None else f"vessel {failed.vessel}"
        print(
            f"flotilla run: {who} (pid {failed.proc.pid}) {failed.describe_exit()}; "
            "stopping the rest",
            file=sys.stderr,
        )
        state.stop_all()
        _write_results(launch, state.started, faults.log, partial=True)
        return 3
    return _write_results(launch, state.started, faults.log, partial=False)


def _wait_listening(
    state: FleetState, endpoint: str, router: Child | None, probe_config: Path | None
) -> None:
    """Wait for the router to accept connections: ours (``router``), or, on another host of
    the fleet, the coordinator's, which may be started after this one (so wait longer). A
    ``tcp/`` or ``tls/`` one by a TCP connect; a ``quic/`` one (UDP) by opening a client
    session with ``probe_config``, the credentials of a process of this host."""
    timeout = ROUTER_LISTEN_TIMEOUT_S if router is not None else UP_TIMEOUT_S
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if router is not None and router.proc.poll() is not None:
            raise UsageError(f"the router {router.describe_exit()}")
        if state.stop_signal is not None:
            return
        if _listening(endpoint, probe_config):
            return
        time.sleep(0.05)
    raise UsageError(f"the router did not listen on {endpoint} within {timeout:.0f} s")


def _listening(endpoint: str, probe_config: Path | None) -> bool:
    if endpoint.startswith("quic/"):
        return transport.answers(endpoint, probe_config)
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
            return True
    except OSError:
        return False


def _write_results(
    launch: LaunchConfig, started: float, fault_log: list[dict[str, Any]], partial: bool
) -> int:
    missing = [v for v in launch.scenario.formation.order if not log_path(launch.out, v).exists()]
    if len(launch.placement.hosts) > 1 and missing:
        return _host_done(launch, missing, partial)
    extra: dict[str, Any] = {"zenoh": launch.zenoh_mode, "secure": launch.secure}
    if launch.scenario.faults:
        extra["faults"] = fault_log
    # and the operator's, accepted live: the slots they moved, an abort's end
    scenario, commands = run_commands(launch.scenario, launch.out, launch.commands)
    if commands is not None:
        extra["commands"] = commands_document(commands, scenario.dt)
    # lockstep outruns any observer: its recording is written whole from the vessels' logs
    from_logs = launch.recording and launch.clock == "lockstep"
    doc = merge_run(
        scenario,
        launch.out,
        launch.clock,
        extra,
        started,
        recording=from_logs,
        partial=partial,
        commands=commands,
    )
    if doc is None:
        return 3
    report(doc, launch.out, launch.plot and not partial)
    if partial:
        return 3
    return verdict_exit(bool(doc["converged"]), violated(doc), launch.fail_on_violation)


def _host_done(launch: LaunchConfig, missing: list[int], partial: bool) -> int:
    """One host of several: its vessels' logs are here, the others' on their hosts; the run's
    results are merged once they are gathered in one place."""
    here = ", ".join(map(str, launch.local_vessels))
    print(
        f"host {launch.host}: vessels {here} done; their logs are in {launch.out / 'vessels'}. "
        f"Gather every host's DIR/vessels/ into one DIR (vessels {', '.join(map(str, missing))} "
        f"ran elsewhere), then: flotilla merge {launch.scenario_path} DIR"
        + "".join(f" {a}" for a in (*launch.network_argv, *launch.sea_argv,
                                      *launch.commands_argv)),
        file=sys.stderr,
    )
    return 3 if partial else 0
