"""The command lines of the processes `flotilla run` starts (after `python -m flotilla.launch`)
and the launcher's own Zenoh options: the fleet's topology (common/network/topology.py) as
flags, with each process's Zenoh config file (its credentials) and the session lease."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from flotilla.agents import transport
from flotilla.common.formation.graph import LEADER
from flotilla.common.network.topology import ZenohSession
from flotilla.launch.fleet.launch_config import LaunchConfig
from flotilla.launch.security.credentials import Credentials


def config_file(credentials: Mapping[str, Credentials] | None, subject: str) -> Path | None:
    """The Zenoh config file of process ``subject``; None in an insecure run (``credentials``
    None)."""
    return None if credentials is None else credentials[subject].config


def zenoh_argv(session: ZenohSession, config: Path | None, lease_ms: int | None) -> list[str]:
    """A process's Zenoh flags: its config file, its mode (peer, every process's default, goes
    unsaid), where it listens, whom it dials and its session lease."""
    return [
        *([] if config is None else ["--config", str(config)]),
        *([] if session.mode == "peer" else ["--mode", session.mode]),
        *(arg for ep in session.listen for arg in ("--listen", ep)),
        *(arg for ep in session.connect for arg in ("--connect", ep)),
        *([] if lease_ms is None else ["--lease-ms", str(lease_ms)]),
    ]


def launcher_options(
    session: ZenohSession, config: Path | None, lease_ms: int | None
) -> transport.ZenohOptions:
    """The launcher's own session, the same as a child's flags would say."""
    return transport.ZenohOptions(session.mode, session.listen, session.connect, config, lease_ms)


def _child_of(launch: LaunchConfig) -> list[str]:
    """What every vessel and the observer are told of the run: the fleet's name, the run
    directory, and the launcher's pid (they exit with it)."""
    pid = str(os.getpid())
    return ["--fleet", launch.fleet, "--out", str(launch.out), "--exit-with-parent", pid]


def vessel_argv(launch: LaunchConfig, vessel: int, zenoh: list[str]) -> list[str]:
    cmd = ["leader"] if vessel == LEADER else ["vessel", "--id", str(vessel)]
    return [
        *cmd,
        str(launch.scenario_path),
        "--clock",
        launch.clock,
        *_child_of(launch),
        "--schedule",
        launch.schedule,
        *(["--await-start"] if launch.clock == "lockstep" else []),
        *zenoh,
        *launch.network_argv,
        *launch.sea_argv,
        *launch.commands_argv,
    ]


def observer_argv(launch: LaunchConfig, zenoh: list[str], viewer_url: str | None) -> list[str]:
    return [
        "observe",
        str(launch.scenario_path),
        *_child_of(launch),
        *zenoh,
        *([] if viewer_url is None else ["--connect-viewer", viewer_url]),
        *(["--ros2"] if launch.ros2 else []),
        *launch.sea_argv,
        *launch.commands_argv,
    ]


def router_argv(endpoint: str, config: Path | None) -> list[str]:
    """The router's command line; the fleet file's lease_ms goes to the vessels and the
    observer only, not to the router."""
    return ["router", *([] if config is None else ["--config", str(config)]), "--listen", endpoint]
