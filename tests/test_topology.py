"""Who listens where and who dials whom (common/network/topology.py), and the command lines the
launcher makes of it (launch/fleet/process_argv.py), checked against the argv `flotilla run`
built before the topology was its own function."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import pytest

from flotilla.agents import transport
from flotilla.common.network import access
from flotilla.common.network.placement import Placement, one_host, parse_placement
from flotilla.common.network.topology import ZenohSession, topology
from flotilla.common.scenario.scenario import Scenario
from flotilla.launch.cli import build_parser
from flotilla.launch.fleet.launch_config import LaunchConfig, launch_config
from flotilla.launch.fleet.process_argv import (
    config_file,
    launcher_options,
    observer_argv,
    router_argv,
    vessel_argv,
    zenoh_argv,
)
from flotilla.launch.security.credentials import Credentials

# one host: the launcher, the observer, the router, then the vessels 0..4 in the paper's order
PORTS = list(range(20000, 20008))
# link = "tcp": the argv as it was (a fleet file's default link, QUIC, changes only each
# endpoint's scheme: tests/test_placement.py)
TWO_HOSTS: dict[str, Any] = {
    "port": 17000,
    "lease_ms": 4000,
    "link": "tcp",
    "hosts": {
        "alpha": {"address": "10.0.0.1", "vessels": [0, 1]},
        "bravo": {"address": "10.0.0.2", "vessels": [2, 3, 4]},
    },
}


def loopback(paper: Scenario, mode: str = "peer") -> Placement:
    return one_host(paper.formation, PORTS, mode, True)


def test_peer_mode_on_one_host_follows_the_graph(paper: Scenario) -> None:
    topo = topology(loopback(paper), paper.formation, "peer", False, paper.formation.order)
    launcher, observer = "tcp/127.0.0.1:20000", "tcp/127.0.0.1:20001"
    assert topo.router is None
    assert topo.launcher == ZenohSession("peer", listen=(launcher,))
    assert topo.observer == ZenohSession("peer", (observer,), (launcher,))
    assert list(topo.vessels) == list(paper.formation.order)
    for v, s in topo.vessels.items():
        port = {0: 20003, 1: 20004, 2: 20005, 3: 20006, 4: 20007}
        assert s.mode == "peer"
        assert s.listen == (f"tcp/127.0.0.1:{port[v]}",)
        neighbours = [f"tcp/127.0.0.1:{port[j]}" for j in paper.formation.in_neighbours(v)]
        if v != 0 and 0 not in paper.formation.in_neighbours(v):  # to hear mission/accepted
            neighbours.append(f"tcp/127.0.0.1:{port[0]}")
        assert s.connect == (*neighbours, observer, launcher)
    # the paper's graph: 1 and 3 follow the leader, 2 follows 1, 4 follows 2 and 3
    assert topo.vessels[4].connect[:2] == ("tcp/127.0.0.1:20005", "tcp/127.0.0.1:20006")
    assert topo.vessels[0].connect == (observer, launcher)


def test_router_mode_makes_every_process_a_client_of_the_router(paper: Scenario) -> None:
    placement = loopback(paper, "router")
    topo = topology(placement, paper.formation, "router", True, paper.formation.order)
    client = ZenohSession("client", connect=("tls/127.0.0.1:20002",))
    assert topo.router == "tls/127.0.0.1:20002"
    assert topo.launcher == topo.observer == client
    assert dict(topo.vessels) == {v: client for v in paper.formation.order}


def test_two_hosts_each_vessel_on_its_host_the_launcher_on_the_coordinator(
    paper: Scenario,
) -> None:
    placement = parse_placement(TWO_HOSTS, paper.formation)
    bravo = topology(placement, paper.formation, "peer", True, [2, 3, 4])
    assert list(bravo.vessels) == [2, 3, 4]  # only this host's vessels
    assert bravo.vessels[2] == ZenohSession(
        "peer",
        ("tls/10.0.0.2:17012",),
        ("tls/10.0.0.1:17011", "tls/10.0.0.1:17010", "tls/10.0.0.1:17001",
         "tls/10.0.0.1:17000"),
    )
    assert bravo.vessels[4].connect[:2] == ("tls/10.0.0.2:17012", "tls/10.0.0.2:17013")
    assert bravo.launcher.listen == ("tls/10.0.0.1:17000",)
    assert bravo.observer.listen == ("tls/10.0.0.1:17001",)
    router = topology(placement, paper.formation, "router", True, [0, 1])
    assert router.router == "tls/10.0.0.1:17002"
    assert router.vessels[1] == ZenohSession("client", connect=("tls/10.0.0.1:17002",))
    no_observer = parse_placement(TWO_HOSTS | {"observer": False}, paper.formation)
    lone = topology(no_observer, paper.formation, "peer", True, [4])
    assert "tls/10.0.0.1:17001" not in lone.vessels[4].connect


@pytest.mark.parametrize("mode", ["peer", "router"])
def test_tls_picks_tls_endpoints_and_tcp_otherwise(paper: Scenario, mode: str) -> None:
    placement = loopback(paper, mode)

    def endpoints(tls: bool) -> list[str]:
        topo = topology(placement, paper.formation, mode, tls, paper.formation.order)
        sessions = [*topo.vessels.values(), topo.launcher, topo.observer]
        out = [ep for s in sessions for ep in (*s.listen, *s.connect)]
        return out + ([topo.router] if topo.router else [])

    assert all(ep.startswith("tls/127.0.0.1:") for ep in endpoints(True))
    assert all(ep.startswith("tcp/127.0.0.1:") for ep in endpoints(False))
    assert [ep[4:] for ep in endpoints(True)] == [ep[4:] for ep in endpoints(False)]


def test_an_unknown_mode_is_refused(paper: Scenario) -> None:
    with pytest.raises(ValueError, match="unknown Zenoh mode 'client'"):
        topology(loopback(paper), paper.formation, "client", True, [0])


# -- the launcher's command lines, as `flotilla run` built them before ------------------------


def config(
    tmp_path: Path, placement: Placement, host: str, clock: str, *more: str
) -> LaunchConfig:
    """The configuration `flotilla run paper` builds, on ``placement`` as ``host``, with the
    paths of the argv below."""
    argv = ["run", "paper", "--clock", clock, "--out", str(tmp_path), "--force", *more]
    argv += ["--fleet", "paper-1", "--delay", "0.05", "--viewer", "none"]
    args = build_parser("run").parse_args(argv)
    return dataclasses.replace(
        launch_config(args),
        scenario_path=Path("/scn/paper.toml"),
        out=Path("/out"),
        zenoh_mode=placement.zenoh,
        placement=placement,
        host=host,
    )


CREDENTIALS = {
    s: Credentials(s, Path(f"/secrets/{s}.json5"))
    for s in ["leader", "vessel-1", "vessel-2", "vessel-3", "vessel-4", "launcher", "observer",
              "router"]
}


def launcher_argv(launch: LaunchConfig) -> dict[str, Any]:
    """Every command line (and the launcher's own options) the launcher makes for ``launch``."""
    placement, lease = launch.placement, launch.placement.lease_ms
    topo = topology(
        placement, launch.scenario.formation, launch.zenoh_mode, True, launch.local_vessels
    )
    vessels = {
        v: vessel_argv(
            launch, v, zenoh_argv(s, config_file(CREDENTIALS, access.subject(v)), lease)
        )
        for v, s in topo.vessels.items()
    }
    observer = zenoh_argv(topo.observer, config_file(CREDENTIALS, access.OBSERVER), lease)
    own = launcher_options(topo.launcher, config_file(CREDENTIALS, access.LAUNCHER), lease)
    router = None
    if topo.router is not None:
        router = router_argv(topo.router, config_file(CREDENTIALS, access.ROUTER))
    return {"vessels": vessels, "observer": observer, "launcher": own, "router": router}


def before(vessel: int, clock: str, zenoh: list[str]) -> list[str]:
    """A vessel's command line as the launcher wrote it before the split."""
    cmd = ["leader"] if vessel == 0 else ["vessel", "--id", str(vessel)]
    return [
        *cmd, "/scn/paper.toml", "--clock", clock, "--fleet", "paper-1", "--out", "/out",
        "--exit-with-parent", str(os.getpid()), "--schedule", "staggered",
        *(["--await-start"] if clock == "lockstep" else []),
        "--config", f"/secrets/{access.subject(vessel)}.json5", *zenoh, "--delay", "0.05",
    ]


def test_the_paper_fleets_argv_on_one_host_is_unchanged(paper: Scenario, tmp_path: Path) -> None:
    got = launcher_argv(config(tmp_path, loopback(paper), "local", "realtime"))
    ep = "tls/127.0.0.1:"
    links = {
        0: [],
        1: ["--connect", f"{ep}20003"],
        2: ["--connect", f"{ep}20004", "--connect", f"{ep}20003"],  # and the leader (issue 22:
        3: ["--connect", f"{ep}20003"],  # every follower hears the accepted commands)
        4: ["--connect", f"{ep}20005", "--connect", f"{ep}20006", "--connect", f"{ep}20003"],
    }
    for v in range(5):
        zenoh = [
            "--listen", f"{ep}{20003 + v}", *links[v],
            "--connect", f"{ep}20001", "--connect", f"{ep}20000",
        ]
        assert got["vessels"][v] == before(v, "realtime", zenoh)
    assert got["observer"] == [
        "--config", "/secrets/observer.json5",
        "--listen", f"{ep}20001", "--connect", f"{ep}20000",
    ]
    assert got["launcher"] == transport.ZenohOptions(
        "peer", (f"{ep}20000",), (), Path("/secrets/launcher.json5"), None
    )
    assert got["router"] is None


def test_the_paper_fleets_argv_in_router_mode_across_hosts_is_unchanged(
    paper: Scenario, tmp_path: Path
) -> None:
    placement = parse_placement(TWO_HOSTS | {"zenoh": "router"}, paper.formation)
    router, lease = "tls/10.0.0.1:17002", ["--lease-ms", "4000"]
    client = ["--mode", "client", "--connect", router, *lease]
    alpha = launcher_argv(config(tmp_path, placement, "alpha", "lockstep"))
    assert alpha["router"] == ["router", "--config", "/secrets/router.json5", "--listen", router]
    assert alpha["vessels"] == {v: before(v, "lockstep", client) for v in (0, 1)}
    assert alpha["observer"] == ["--config", "/secrets/observer.json5", *client]
    assert alpha["launcher"] == transport.ZenohOptions(
        "client", (), (router,), Path("/secrets/launcher.json5"), 4000
    )
    bravo = launcher_argv(config(tmp_path, placement, "bravo", "lockstep"))
    assert bravo["vessels"] == {v: before(v, "lockstep", client) for v in (2, 3, 4)}


def test_the_paper_fleets_argv_in_peer_mode_across_hosts_is_unchanged(
    paper: Scenario, tmp_path: Path
) -> None:
    placement = parse_placement(TWO_HOSTS, paper.formation)
    bravo = launcher_argv(config(tmp_path, placement, "bravo", "lockstep"))
    last = ["--connect", "tls/10.0.0.1:17001", "--connect", "tls/10.0.0.1:17000"]
    leader = ["--connect", "tls/10.0.0.1:17010"]  # mission/accepted (issue 22)
    lease = ["--lease-ms", "4000"]
    assert bravo["vessels"][4] == before(4, "lockstep", [
        "--listen", "tls/10.0.0.2:17014",
        "--connect", "tls/10.0.0.2:17012", "--connect", "tls/10.0.0.2:17013", *leader, *last,
        *lease,
    ])
    assert bravo["vessels"][2] == before(2, "lockstep", [
        "--listen", "tls/10.0.0.2:17012", "--connect", "tls/10.0.0.1:17011", *leader, *last,
        *lease,
    ])


def test_an_insecure_run_passes_no_config_and_the_observer_its_viewer(
    paper: Scenario, tmp_path: Path
) -> None:
    launch = config(tmp_path, loopback(paper), "local", "realtime", "--insecure", "--ros2")
    assert not launch.secure
    topo = topology(launch.placement, paper.formation, "peer", False, [0])
    assert config_file(None, "leader") is None
    zenoh = zenoh_argv(topo.observer, config_file(None, access.OBSERVER), None)
    assert observer_argv(launch, zenoh, "rerun+http://127.0.0.1:9876/proxy") == [
        "observe", "/scn/paper.toml", "--fleet", "paper-1", "--out", "/out",
        "--exit-with-parent", str(os.getpid()),
        "--listen", "tcp/127.0.0.1:20001", "--connect", "tcp/127.0.0.1:20000",
        "--connect-viewer", "rerun+http://127.0.0.1:9876/proxy", "--ros2",
    ]
